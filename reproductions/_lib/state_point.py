"""Stiffening of packings prepared from long-equilibrated liquids: the paper's state point
(``experiment = "state_point"``).

Each ``[[set]]`` of the config takes the swap-MC chains of the equilibration experiment
(``chains/n<N>_phi<phi_eq>_s<seed>.npz`` under the data root) as the hard-sphere liquid at
phi_eq and shears one packing per liquid with the package's scan machinery: the liquid
enters :func:`jaxcomposite.scan.cached_packing` as the hard-sphere stage (compression to
phi, curing for every kappa_m), then :func:`jaxcomposite.scan.run_scan` shears it; one
result file per packing, ``<results>/<tag>.h5``, with ``<tag>.json`` naming the liquid it
came from (seed, production sweeps, tau_alpha, phi_J). The liquid itself is kept as
``liquids/n<N>_phieq<phi_eq>_<tag>.npz``, so a rerun from the committed data reproduces the
committed results.

Packings of a set (``packings``): ``"chain_end"`` = the chain's state (tag ``s<seed>``,
taken from its kept liquid file once one exists); ``"milestones"`` = every configuration
the chain kept at a milestone (tag ``s<seed>m<m>``) that lies >= ``n_tau`` tau_alpha into
production and >= ``spacing`` tau_alpha after the previous one taken, both in the chain's
final tau_alpha estimate; with ``spacing_tau = "milestone"`` (the default) the spacing is
judged in the tau_alpha the chain had when that milestone was measured instead, so that a
set does not change as its chain grows. The final estimate is the one of a chain with
>= ``final_after`` tau_alpha of production (the chain's own end, e.g. 4.5); a chain short of
that gives no packings yet. ``only`` restricts a set to some tags. With ``phi_j = true``
each packing's phi_J is measured from its liquid (quasi-static Hertz compression, bisected
to 2e-3 / 64; ~12 min of one core at N = 1024 with FIRE relaxations, a few with
``phi_j_minimiser = "host"``, :class:`jaxcomposite.protocols.Context`; the sidecar records
which, and how many relaxations ended unconverged) where its ``<tag>.json`` has none, written
there, given to the runs sheared after it and added to the runs already in its result file
(:meth:`jaxcomposite.io.ResultStore.annotate`; a value a run holds is kept). Then the summary of
:func:`stiffening.summarise` over the set's finished result files (an unfinished file is
left out, with a message).

A set may name its own ``phi_eq`` and ``phi`` (0: the config's), so that one config
holds a series (its chains are those of that phi_eq).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from jaxcomposite import io, scan
from jaxcomposite.plots import plot_results_file

from . import stiffening
from .common import Page, claim, log, options, rel
from .equilibration import analyse, load_chain, positions
from .memory import measure_sample

SET = dict(name=None, title=None, n=None, seeds=None, results=None, packings="milestones",
           n_tau=2.0, spacing=1.0, spacing_tau="milestone", final_after=0.0, only=[], scan={},
           order="seed", phi_j=False, phi_j_minimiser="device", packing_scan={}, phi_eq=0.0,
           phi=0.0)
TOP = dict(phi_eq=None, phi=None, chains="chains", liquids="liquids", scan=None, set=None)


def liquid_path(where, cfg, n, tag) -> Path:
    return where.data / cfg["liquids"] / f"n{n}_phieq{cfg['phi_eq']:g}_{tag}.npz"


def _estimate(d):
    """tau_alpha of a chain record: the late-half estimate, else (a chain too short for
    one) the all-origins estimate, which includes the ageing after growth and so is the
    smaller one."""
    r = analyse(d)
    late = float(r[4])
    tau = late if np.isfinite(late) else float(r[2])
    return dict(tau_alpha_late=late, tau_alpha=tau,
                tau_alpha_estimate="late half" if np.isfinite(late) else "all origins")


def candidates(seed, d, s):
    """[(tag, record, info)] of the packings one chain gives (module docstring)."""
    est = _estimate(d)
    if s["packings"] == "chain_end":
        prod = float(d["sweeps"])
        return [(f"s{seed}", d, dict(seed=seed, tag=f"s{seed}", production_sweeps=prod,
                                     production_over_tau=prod / est["tau_alpha"], **est))]
    if s["spacing_tau"] not in ("milestone", "final"):
        raise SystemExit(f"set {s['name']}: spacing_tau must be 'milestone' or 'final', "
                         f"got {s['spacing_tau']!r}")
    if float(d["sweeps"]) < s["final_after"] * est["tau_alpha"] or not np.isfinite(
            est["tau_alpha"]) and s["final_after"] > 0:
        return []  # the chain's tau_alpha estimate is not final yet
    out, last = [], -np.inf
    for m, ms in sorted(d["milestones"].items(), key=lambda kv: float(kv[1]["sweeps"])):
        sw = float(ms["sweeps"])
        tau = est["tau_alpha"] if s["spacing_tau"] == "final" else float(ms["tau_alpha"])
        if (f"state@{m}_s" not in d or sw < s["n_tau"] * est["tau_alpha"]
                or sw - last < s["spacing"] * tau):
            continue
        last = sw
        tag = f"s{seed}m{m}"
        rec = dict(D=d["D"], L=d["L"], s=d[f"state@{m}_s"], lab=d[f"state@{m}_lab"],
                   sweeps=np.float64(sw), milestones={m: ms})
        out.append((tag, rec, dict(seed=seed, tag=tag, production_sweeps=sw,
                                   production_over_tau=sw / est["tau_alpha"],
                                   phi_J=float(ms["phi_J"]), **est)))
    return out


def _kept_liquid(path):
    z = np.load(path, allow_pickle=False)
    d = {k: z[k] for k in z.files}
    d["milestones"] = json.loads(str(d["milestones"]))
    return d


def _spec(cfg, s, seed, info, tag=None):
    """The scan spec of one packing: the config's [scan], the set's, and the set's
    ``packing_scan[tag]`` (scan keys for that packing alone, e.g. a hard case)."""
    scan_keys = {**cfg["scan"], **s["scan"], **s.get("packing_scan", {}).get(tag, {})}
    return dict(scan_keys, dim=2, n=s["n"], samples=1, seed=seed,
                phi_eq=[cfg["phi_eq"]], phi=[cfg["phi"]],
                hs_sweeps=int(info["production_sweeps"]))


def _shear(cfg, s, where, tag, rec, info):
    """Shear one packing (resumes); its liquid and info files are written first."""
    res = where.data / s["results"]
    path, info_path = res / f"{tag}.h5", res / f"{tag}.json"
    if info_path.exists():
        info = json.loads(info_path.read_text())
    elif not info["production_over_tau"] >= s["n_tau"]:
        log(f"{s['name']} {tag}: {info['production_over_tau']:.2f} tau_alpha < "
            f"{s['n_tau']:g}: skipped")
        return
    res.mkdir(parents=True, exist_ok=True)
    lq = liquid_path(where, cfg, s["n"], tag)
    if not lq.exists():
        lq.parent.mkdir(parents=True, exist_ok=True)
        np.savez(lq, **{k: (json.dumps(v) if k == "milestones" else v) for k, v in rec.items()})
    info_path.write_text(json.dumps(info, indent=1) + "\n")
    spec = _spec(cfg, s, info["seed"], info, tag)
    unit = next(scan.units(scan.check_spec(spec)))
    liquid = (positions(rec), np.asarray(rec["D"]), np.eye(2) * float(rec["L"]))
    scan.cached_packing(str(path) + ".cache", unit.prep_key, unit.prep, progress=True,
                        hard_sphere=liquid)
    scan.run_scan(spec, str(path), progress=True, attrs=_provenance(info))


def _phi_j(s, where, tag, rec, info, annotate):
    """The packing's info with phi_J: from its ``<tag>.json`` if measured there, else
    measured now and written; with ``annotate`` also set on the runs of its finished result
    file that have none (module docstring)."""
    res = where.data / s["results"]
    info_path = res / f"{tag}.json"
    if info_path.exists():
        info = json.loads(info_path.read_text())
    if not np.isfinite(float(info.get("phi_J", np.nan))):
        log(f"{s['name']} {tag}: measuring phi_J")
        cell = np.eye(2) * float(rec["L"])
        r = measure_sample(positions(rec), np.asarray(rec["D"]), cell, None, float("inf"),
                           minimiser=s["phi_j_minimiser"])
        info = dict(info, phi_J=r["phi_J"], phi_J_bracket=r["phi_J_bracket"],
                    phi_J_unconverged=r["unconverged"], phi_J_minimiser=s["phi_j_minimiser"])
        res.mkdir(parents=True, exist_ok=True)
        info_path.write_text(json.dumps(info, indent=1) + "\n")
        log(f"  phi_J = {r['phi_J']:.5f} ({r['t_phiJ']:.0f} s)")
    if annotate:
        with io.open_results(res / f"{tag}.h5") as rs:
            for key in sorted(rs.finished_runs()):
                rs.annotate(key, {"phi_J": float(info["phi_J"])})
    return info


def _provenance(info):
    """Run attributes naming a packing's sample: the chain, the milestone (tau_alpha of
    production when it was kept; -1 for a chain's end state), the production sweeps, the
    chain's age in its final tau_alpha estimate and phi_J (nan where not measured)."""
    tag = info["tag"]
    return dict(chain_seed=int(info["seed"]), packing=tag,
                milestone=float(tag.partition("m")[2] or -1),
                sweeps=float(info["production_sweeps"]),
                tau_alpha_age=float(info["production_over_tau"]),
                phi_J=float(info.get("phi_J", np.nan)))


def run_set(cfg, s, where):
    """Shear the set's missing packings (unless summarising only), in ``order``: "seed"
    (every packing of a chain, then the next chain) or "milestone" (the first packing of
    every chain, then the second, ...: the most independent chains soonest). With
    ``where.part = (i, n)`` only every n-th packing of that order from the i-th on, so that
    n processes share a set (start them once the chains are complete: the split follows
    the packings that exist). Without ``part``, processes started side by side share the
    work too: each packing is claimed (:func:`common.claim`) by the first that reaches it."""
    todo = []
    for seed in s["seeds"]:
        if s["packings"] == "chain_end":
            lq = liquid_path(where, cfg, s["n"], f"s{seed}")
            d = _kept_liquid(lq) if lq.exists() else load_chain(
                where.data / cfg["chains"], s["n"], cfg["phi_eq"], seed)
        else:
            d = load_chain(where.data / cfg["chains"], s["n"], cfg["phi_eq"], seed)
        if d is None:
            log(f"{s['name']} seed {seed}: no chain (run reproductions/equilibration first)")
            continue
        todo += [(rank, seed, c) for rank, c in enumerate(candidates(seed, d, s))
                 if not s["only"] or c[0] in s["only"]]
    if s["order"] == "milestone":
        todo.sort(key=lambda t: (t[0], s["seeds"].index(t[1])))
    for k, (_, _, (tag, rec, info)) in enumerate(todo):
        if where.part is not None and k % where.part[1] != where.part[0]:
            continue
        path = where.data / s["results"] / f"{tag}.h5"
        with claim(where, f"{s['name']}_{tag}") as mine:
            if not mine:  # another process shears it
                log(f"{s['name']} {tag}: claimed by another process, skipped")
                continue
            done = path.exists() and scan.curves_done(path)[0] == scan.curves_done(path)[1]
            if s["phi_j"]:
                info = _phi_j(s, where, tag, rec, info, annotate=done)
            if not done:
                _shear(cfg, s, where, tag, rec, info)


def packing_order(path):
    """Sort key of a result file ``s<seed>[m<milestone>].h5``: seed, then milestone."""
    seed, _, m = Path(path).stem[1:].partition("m")
    return (int(seed), float(m or 0))


def finished_files(where, s):
    """[(path, info)] of the set's finished result files (by seed, then milestone);
    unfinished ones are named and left out."""
    out = []
    for path in sorted((where.data / s["results"]).glob("*.h5"), key=packing_order):
        if s["only"] and path.stem not in s["only"]:
            continue
        done, want = scan.curves_done(path)
        if done < want:
            log(f"{rel(path)}: {done} of {want} curves (unfinished): left out")
            continue
        info_path = path.with_suffix(".json")
        out.append((path, json.loads(info_path.read_text()) if info_path.exists() else {}))
    return out


def jamming_check(files, phi):
    """Per packing: phi_J (NaN where not measured) and whether its kappa_m = 0 curves start
    jammed (p > 0, z_nr >= 2d - 0.1 at Gamma = 0; None without such a curve); and the
    packings where phi_J < phi and jammed-at-rest disagree (a jammed packing must have
    phi_J <= phi)."""
    rows, odd = [], []
    for p, u in files:
        j = None
        for _, a, c in io.iter_runs(p):
            if float(a["kappa_m"]) == 0.0:
                j = bool(j) or (float(c["pressure"][0]) > 1e-12
                                and float(c["z_nr"][0]) >= 2 * int(a.get("dim", 2)) - 0.1)
        pj = float(u.get("phi_J", np.nan))
        rows.append((p, pj, j))
        if np.isfinite(pj) and j is not None and (pj < phi) != j:
            odd.append(p)
    return rows, odd


def _jamming_md(files, phi):
    rows, odd = jamming_check(files, phi)
    known = [(p, pj, j) for p, pj, j in rows if np.isfinite(pj) and j is not None]
    if not known:
        return "phi_J not measured yet for these packings."
    below = sum(pj < phi for _, pj, _ in known)
    jam = sum(bool(j) for _, _, j in known)
    return (f"phi_J measured for {len(known)} of {len(rows)} packings: {below} have phi_J < phi "
            f"= {phi:g}, {jam} start jammed at Gamma = 0 (kappa_m = 0); "
            + ("the two agree for every one." if not odd else "they disagree for "
               + ", ".join(f"`{rel(p)}`" for p in odd) + "."))


def _liquids_md(files):
    return "\n".join(
        f"- `{rel(p)}`: liquid {u.get('tag', p.stem)}, production "
        f"{u.get('production_sweeps', np.nan):.3g} sweeps = "
        f"{u.get('production_over_tau', np.nan):.1f} tau_alpha "
        f"({u.get('tau_alpha_estimate', 'late half')} estimate "
        f"{u.get('tau_alpha', u.get('tau_alpha_late', np.nan)):.3g} sweeps)"
        + (f", phi_J {u['phi_J']:.5f}" if "phi_J" in u else "") for p, u in files)


def run(cfg, where):
    cfg = options(cfg, TOP, "config.toml")
    md, payload, figs = [], {"sets": {}}, []
    for s in cfg["set"]:
        s = options(s, SET, f"config.toml [[set]] {s.get('name')}")
        if s["order"] not in ("seed", "milestone"):
            raise SystemExit(f"config.toml [[set]] {s['name']}: order must be 'seed' or "
                             f"'milestone', got {s['order']!r}")
        if s["packings"] not in ("chain_end", "milestones"):
            raise SystemExit(f"config.toml [[set]] {s['name']}: packings must be 'chain_end' "
                             f"or 'milestones', got {s['packings']!r}")
        # a set may name its own phi_eq and phi (0: the config's), e.g. a phi_eq series
        cfg_s = dict(cfg, **{k: s[k] for k in ("phi_eq", "phi") if s[k]})
        if not where.summarise_only:
            run_set(cfg_s, s, where)
        files = finished_files(where, s)
        if not files:
            log(f"{s['name']}: no finished result files")
            continue
        paths = [str(p) for p, _ in files]
        rows = stiffening.summarise(paths, 2)
        f_s = plot_results_file(paths, where.figure_dir(s["name"]))
        figs += f_s
        md += [f"### {s['title']}", "", stiffening.table(rows), "",
               f"Packings ({len(files)}; result file, the liquid it came from):", "",
               _liquids_md(files), "", _jamming_md(files, float(cfg_s["phi"])), "",
               " ".join(f"![{s['name']}: {Path(f).name}]({Path(f).relative_to(where.out)})"
                        for f in f_s), ""]
        payload["sets"][s["name"]] = dict(files=[rel(p) for p in paths],
                                          packings=[u for _, u in files], rows=rows)
    return Page("\n".join(md), payload, figs)
