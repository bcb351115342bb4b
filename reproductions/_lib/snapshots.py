"""Contact-force networks and non-affine displacements where z_nr passes z_iso (the paper's
Fig. 4c; ``experiment = "snapshots"``).

One packing of the power runs (its kept liquid, compressed, cured and sheared exactly as
there: the state-point machinery with the config's ``[scan]``) is sheared once more with
``save_z``, so the result file holds the state of the first point with z_nr >= each level
of ``z_nr``. For each saved state the page lists strain, z_nr, tau~, G~ and U_na^2 as
re-measured from the state (:func:`jaxcomposite.protocols.measure_point`, the curve's own
measurement), and the figure draws, per level, the contact forces (line width ~ |f|,
springs not drawn) above the non-affine displacements of a strain step ``du`` magnified
``magnify`` times (the paper: 1e-4 and x500). Where the power runs hold the same packing's
curve, the page states the largest difference between the two curves (the same spec and
code give the same curve).
"""

from __future__ import annotations

import json

import h5py
import numpy as np

from jaxcomposite import io
from jaxcomposite.mechanics import _hessian as hs
from jaxcomposite.mechanics import _neighbors as nb
from jaxcomposite.minimize import Minimiser
from jaxcomposite.plots import plot_force_network, plot_nonaffine_field
from jaxcomposite.protocols import measure_point

from . import state_point
from .common import Page, log, md_table, options, rel

TOP = dict(phi_eq=None, phi=None, liquids="liquids", info=None, packing=None, n=None,
           results=None, z_nr=None, du=1e-4, magnify=500.0, compare=None, scan=None)


def _run_key(path, kappa):
    """The one run of a snapshots result file (kappa_m = ``kappa``, R)."""
    keys = [k for k, a, _ in io.iter_runs(str(path)) if float(a["kappa_m"]) == kappa]
    if len(keys) != 1:
        raise SystemExit(f"{rel(path)}: expected one run at kappa_m = {kappa:g}, found {keys}")
    return keys[0]


def _panel_data(state):
    """(row of measure_point, u_na (N, d), contact pairs (M, 2), |f| (M,)) of one state."""
    nl = nb.allocate(state.positions, state.cell, state.diameters)
    row, u = measure_point(state, nl, Minimiser())
    b = hs.bonds(state, nl.pairs)
    m = nl.pairs.idx.shape[0]  # contact candidates come first, springs after
    f = np.linalg.norm(np.asarray(b.g[:m]), axis=-1)
    on = np.asarray(nl.pairs.valid) & (f > 0)
    return row, u, np.asarray(nl.pairs.idx)[on], f[on]


def _compare(path, key, other):
    """Largest relative difference of tau between this curve and the same run in
    ``other`` (a power-runs file), on the strains both hold; None if it has no such run."""
    if other is None or not other.exists():
        return None
    g = f"runs/{key}"
    with h5py.File(path, "r") as a, h5py.File(other, "r") as b:
        if g not in b:
            return None
        sa, ta = a[g]["strain"][:], a[g]["tau"][:]
        sb, tb = b[g]["strain"][:], b[g]["tau"][:]
    common, ia, ib = np.intersect1d(sa, sb, return_indices=True)
    if not len(common):
        return None
    return dict(points=int(len(common)), of=int(len(sa)),
                max_rel_tau=float(np.max(np.abs(ta[ia] - tb[ib])
                                         / np.maximum(np.abs(tb[ib]), 1e-300))))


def _figure(where, panels, cfg):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    k = len(panels)
    fig, axes = plt.subplots(2, k, figsize=(4.6 * k, 9.4), squeeze=False)
    for c, p in enumerate(panels):
        st = p["state"]
        pos, dia, cell = (np.asarray(st.positions), np.asarray(st.diameters),
                          np.asarray(st.cell))
        plot_force_network(pos, dia, cell, p["pairs"], p["forces"], ax=axes[0, c], lw_max=1.6)
        axes[0, c].set_title(f"z_nr = {p['z_nr']:.3f} (>= {p['level']:g})\n"
                             f"Gamma = {p['strain']:.4g}", fontsize=9)
        plot_nonaffine_field(pos, cell, p["u_na"] * cfg["du"], ax=axes[1, c],
                             scale=cfg["magnify"])
        axes[1, c].set_title(f"u_na of dGamma = {cfg['du']:g} (x{cfg['magnify']:g})",
                             fontsize=9)
    fig.tight_layout()
    out = where.figure_dir(f"snapshots_{cfg['packing']}.png")
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def run(cfg, where) -> Page:
    cfg = options(cfg, TOP, "snapshots config")
    tag, n = cfg["packing"], int(cfg["n"])
    s = dict(name="snapshots", n=n, results=cfg["results"], scan={}, n_tau=0.0)
    path = where.data / cfg["results"] / f"{tag}.h5"
    if not where.summarise_only:
        lq = state_point.liquid_path(where, cfg, n, tag)
        info_src = where.data / cfg["info"] / f"{tag}.json"
        if not lq.exists() or not info_src.exists():
            raise SystemExit(f"snapshots: packing {tag}: needs {rel(lq)} and {rel(info_src)}")
        info = json.loads(info_src.read_text())
        state_point._shear(cfg, s, where, tag, state_point._kept_liquid(lq), info)
    if not path.exists():
        return Page(f"No result file yet ({rel(path)}): run without --summarise-only.", {})
    kappa = float(cfg["scan"]["kappa_m"][0])
    key = _run_key(path, kappa)
    r = io.read_run(str(path), key)
    z = np.asarray(r.curves["z_nr"])
    panels = []
    for level in cfg["z_nr"]:
        hit = np.flatnonzero(z >= level)
        step = int(hit[0]) if len(hit) else None
        st = dict(r.states).get(step)
        if st is None:
            log(f"snapshots: no saved state at z_nr >= {level:g}")
            continue
        row, u, pairs, f = _panel_data(st)
        panels.append(dict(level=level, step=step, strain=abs(float(r.curves["strain"][step])),
                           z_nr=row["z_nr"], tau=row["tau"], G=row["G"], U_na2=row["U_na2"],
                           contacts=int(len(pairs)), state=st, u_na=u, pairs=pairs, forces=f,
                           recorded_z=float(z[step])))
    cmp_ = _compare(path, key, where.data / cfg["compare"] / f"{tag}.h5"
                    if cfg["compare"] else None)
    figs = [_figure(where, panels, cfg)] if panels else []
    rows = [{k: v for k, v in p.items() if k not in ("state", "u_na", "pairs", "forces")}
            for p in panels]
    shown = [dict(r, z_nr=f"{r['z_nr']:.4f}", recorded_z=f"{r['recorded_z']:.4f}",
                  strain=f"{r['strain']:.5f}") for r in rows]
    md = [f"Packing `{tag}` (N = {n}), kappa_m = {kappa:g}, R; result file `{rel(path)}`.", "",
          md_table(shown, [("level", "z_nr level"), ("step", "row"), ("strain", "Gamma"),
                          ("recorded_z", "z_nr (curve)"), ("z_nr", "z_nr (re-measured)"),
                          ("tau", "tau~"), ("G", "G~"), ("U_na2", "U_na^2"),
                          ("contacts", "contacts")]), ""]
    if cmp_ is not None:
        md.append(f"Same run in `{cfg['compare']}/{tag}.h5`: {cmp_['points']} of "
                  f"{cmp_['of']} strains shared, largest relative difference of tau "
                  f"{cmp_['max_rel_tau']:.1e}.")
    md += ["", *[f"![snapshots]({f.relative_to(where.out)})" for f in figs]]
    return Page("\n".join(md), dict(packing=tag, n=n, kappa_m=kappa, result=rel(path),
                                    snapshots=rows, compare=cmp_), figs)
