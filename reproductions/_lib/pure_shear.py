"""The pure-shear threshold (the paper's Fig. 5a): the contact number at zero shear stress
and the stiffening exponent against a post-cure pure shear eps (``experiment =
"pure_shear"``; convention on ``reproductions/pure_shear/README.md``).

Reads the finished result files named in the config (``files``, glob patterns under the
data root), keeps the curves of one direction and kappa_m, and the packings (file stem)
that hold a finished curve at every ``eps`` of the config. Per eps: z0 = z_nr at Gamma = 0
(the relaxed state after the pure shear, before any simple shear), averaged over the
packings; the stiffening exponent of the power convention on the ensemble
(:func:`power.analyse`: ensemble curve at the common strains, largest window slope in the
stiffening regime, chain bootstrap). The threshold eps_c: where the ensemble mean z0(eps)
first exceeds z_iso, linear between the bracketing eps
(:func:`jaxcomposite.analysis.first_crossing`); its SE from the bootstrap over chains.
"""

from __future__ import annotations

import numpy as np

from jaxcomposite import analysis

from .common import Page, log, md_table, options
from .power import analyse, load_curves
from .power import matched as _matched

TOP = dict(files=None, eps=None, kappa_m=1e-7, direction="R", n=1024, paper_eps_c=0.0065)


def matched(curves, eps):
    """{eps: [curves in tag order]}, the tags and their chains: the packings holding a curve
    at every eps (:func:`power.matched`)."""
    return _matched(curves, "eps", eps, "pure_shear")


def z_at_rest(curve) -> float:
    """z_nr of the curve's first point, which must be at Gamma = 0."""
    if abs(float(curve["strain"][0])) > 0:
        raise SystemExit(f"{curve['file']} {curve['run']}: the first point is not at Gamma = 0")
    return float(curve["z_nr"][0])


def threshold(eps, z0, rows, z_iso):
    """eps where the mean z0 of the packings ``rows`` first exceeds z_iso (NaN: never)."""
    return analysis.first_crossing(eps, z0[:, rows].mean(axis=1), z_iso)


def _figure(where, eps, ens, z0, eps_c, b_c, alphas, z_iso):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 3, figsize=(15, 4.6))
    cols = plt.cm.plasma(np.linspace(0, 0.85, len(eps)))
    for e, col in zip(eps, cols):
        t = analysis.schedule_table(ens[e], schedule=np.asarray(ens[e][0]["schedule"]))
        m = analysis.table_mean(t)
        ok = (m.tau > 0) & (m.G > 0)
        ax[0].loglog(m.tau[ok], m.G[ok], "-", lw=1, color=col, label=f"eps = {e:g}")
        reg = analysis.stiffening_regime(m.tau, m.z_nr, z_iso=z_iso)
        if reg.reaches_iso:
            g = np.interp(np.log10(reg.tau_iso), np.log10(m.tau[ok]), np.log10(m.G[ok]))
            ax[0].annotate("", xy=(reg.tau_iso, 10**g), xytext=(reg.tau_iso, 10 ** (g + 0.5)),
                           arrowprops=dict(arrowstyle="->", color=col))
    ax[0].set(xlabel="tau~", ylabel="G~", title="ensemble curves (arrows: z_nr = z_iso)")
    ax[0].legend(fontsize=7)
    mz, sz = z0.mean(axis=1), z0.std(axis=1, ddof=1) / np.sqrt(z0.shape[1])
    ax[1].errorbar(eps, mz, sz, fmt="o-", capsize=3)
    ax[1].axhline(z_iso, color="k", lw=0.8, ls="--")
    if np.isfinite(eps_c):
        ax[1].axvspan(eps_c - b_c.sd, eps_c + b_c.sd, color="C1", alpha=0.3,
                      label=f"eps_c = {eps_c:.4f} +- {b_c.sd:.4f}")
        ax[1].legend(fontsize=8)
    ax[1].set(xlabel="eps (post-cure pure shear)", ylabel="z_nr at Gamma = 0",
              title="contact number at rest")
    a = np.array([x["alpha"] for x in alphas])
    se = np.array([x["boot"]["sd"] if x["boot"] else np.nan for x in alphas])
    ax[2].errorbar(eps, a, se, fmt="s-", capsize=3)
    for y in (1.5, 2 / 3):
        ax[2].axhline(y, color="k", lw=0.8, ls=":")
    ax[2].set(xlabel="eps", ylabel="alpha_max (ensemble, power convention)",
              title="stiffening exponent")
    fig.tight_layout()
    path = where.out / "figures" / "pure_shear.png"
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


COLS = [("eps", "eps"), ("z0", "z_nr at Gamma = 0 (SE)"), ("alpha", "alpha_max, ensemble (SE)"),
        ("per_curve", "alpha_max, mean of curves"), ("verdict", "verdict (power convention)"),
        ("tau_iso", "tau~ at z_iso (ensemble)")]


def run(cfg, where):
    cfg = options(cfg, TOP, "config.toml")
    eps = sorted(float(e) for e in cfg["eps"] or [])
    if len(eps) < 2 or any(e < 0 for e in eps):
        raise SystemExit("config.toml eps: need >= 2 pure shears >= 0")
    curves, left_out = load_curves(where, cfg["files"])
    curves = [dict(c, tag=c["file"].rsplit("/", 1)[-1][:-3]) for c in curves
              if c["direction"] == cfg["direction"] and c["n"] == cfg["n"]
              and c["kappa_m"] == float(cfg["kappa_m"])]
    ens, tags, chains = matched(curves, eps)
    z_iso = 2.0 * ens[eps[0]][0]["dim"]
    log(f"pure_shear: {len(tags)} packings of {len(set(chains))} chains at {len(eps)} eps")
    z0 = np.array([[z_at_rest(c) for c in ens[e]] for e in eps])  # (E, S)
    rows = list(range(len(tags)))
    eps_c = threshold(eps, z0, rows, z_iso)
    b_c = analysis.chain_bootstrap(lambda r: threshold(eps, z0, list(r), z_iso), rows, chains)
    b_z = [analysis.chain_bootstrap(lambda r, k=k: float(z0[k, list(r)].mean()), rows, chains)
           for k in range(len(eps))]
    alphas = [analyse(ens[e], z_iso)[0] for e in eps]
    table = [dict(eps=e, z0=f"{z0[k].mean():.3f} +- {b_z[k].sd:.3f}",
                  alpha=f"{a['alpha']:.2f} +- {a['boot']['sd'] if a['boot'] else np.nan:.2f}",
                  per_curve=a["per_curve"], verdict=a["verdict"], tau_iso=a["tau_iso"])
             for k, (e, a) in enumerate(zip(eps, alphas))]
    fig = _figure(where, eps, ens, z0, eps_c, b_c, alphas, z_iso)
    md = [f"**eps_c = {eps_c:.4f} +- {b_c.sd:.4f}** (z_nr at rest crosses z_iso = {z_iso:g}; "
          f"95 % interval [{b_c.ci95[0]:.4f}, {b_c.ci95[1]:.4f}], {b_c.n_finite} of "
          f"{len(b_c.replicas)} resamples cross); the paper: ~{cfg['paper_eps_c']:g}. "
          f"{len(tags)} packings of {len(set(chains))} chains, N = {cfg['n']}, kappa_m = "
          f"{cfg['kappa_m']:g}, direction {cfg['direction']}.", "",
          md_table(table, COLS), "", f"![pure shear]({fig.relative_to(where.out)})", "",
          "Packings: " + ", ".join(f"`{t}`" for t in tags) + ".", ""]
    if left_out:
        md += ["Left out (unfinished): " + ", ".join(left_out) + ".", ""]
    payload = dict(eps_c=eps_c, eps_c_se=b_c.sd, eps_c_ci95=list(b_c.ci95), eps=eps,
                   z0=z0.tolist(), packings=tags, chains=chains, per_eps=alphas,
                   left_out=left_out)
    return Page("\n".join(md), payload, [fig])
