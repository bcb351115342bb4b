"""The matrix-stiffness exponent beta of the collapse G~ = A tau~^(3/2), A ~ kappa_m^(-beta)
(``experiment = "beta"``; convention on ``reproductions/beta/README.md``).

Reads the finished result files named in the config (``files``: glob patterns under the
data root, e.g. the power runs' and the beta runs'), keeps the curves of one direction,
and the packings (file stem ``s<chain>m<milestone>``) that have a finished curve at every
``kappa_m`` of the config, so that every stiffness averages the same packings. Per
stiffness: the ensemble curve on the common schedule (:func:`jaxcomposite.analysis.table_mean`:
mean tau~, G~, z_nr where every sample's point counts), its stiffening regime
(:func:`jaxcomposite.analysis.stiffening_regime`: from the first contact network to the
z_iso crossing), and the prefactor A fitted there at alpha = 3/2 and with alpha free
(:func:`jaxcomposite.analysis.power_law_prefactor`); then beta from log A against
log kappa_m (:func:`jaxcomposite.analysis.stiffness_exponent`). Standard errors: the
bootstrap over chains of the power convention (:func:`jaxcomposite.analysis.chain_bootstrap`,
2000 resamples, every step recomputed on each resample).
"""

from __future__ import annotations

import numpy as np

from jaxcomposite import analysis

from .common import Page, log, md_table, options
from .power import load_curves, matched

TOP = dict(files=None, kappa_m=None, direction="R", n=1024, paper_beta=0.68)


def _tables(curves, kappas):
    """{kappa_m: ScheduleTable} over the matched packings (rows in ``tags`` order), the
    tags and their chains."""
    ens, tags, chains = matched(curves, "kappa_m", kappas, "beta")
    sched = ens[kappas[0]][0]["schedule"]
    if sched is None or any(c["schedule"] != sched for k in kappas for c in ens[k]):
        raise SystemExit("beta: the curves must share one host-path schedule (common strains)")
    tables = {k: analysis.schedule_table(ens[k], schedule=np.asarray(sched))
              for k in kappas}
    return tables, tags, chains


def _fit(table, rows, z_iso):
    """(EnsembleCurve, regime, Prefactor at 3/2, Prefactor with alpha free)."""
    ens = analysis.table_mean(table, rows)
    reg = analysis.stiffening_regime(ens.tau, ens.z_nr, z_iso=z_iso)
    lo = reg.tau_net
    hi = reg.tau_iso if reg.reaches_iso else reg.tau_hi
    if not (np.isfinite(lo) and np.isfinite(hi) and lo <= hi):
        nan = analysis.Prefactor(np.nan, np.nan, 0, np.nan)
        return ens, reg, nan._replace(alpha=1.5), nan
    return (ens, reg, analysis.power_law_prefactor(ens.tau, ens.G, lo, hi, 1.5),
            analysis.power_law_prefactor(ens.tau, ens.G, lo, hi, None))


def _statistics(tables, kappas, rows, z_iso):
    """Per kappa_m (log10 A at 3/2, alpha free, log10 A free) and beta (fixed, free)."""
    fits = [_fit(tables[k], rows, z_iso) for k in kappas]
    la = np.array([f[2].log10_A for f in fits])
    lf = np.array([f[3].log10_A for f in fits])
    out = {f"logA_{k:g}": a for k, a in zip(kappas, la)}
    out.update({f"alpha_{k:g}": f[3].alpha for k, f in zip(kappas, fits)})
    out["beta"] = analysis.stiffness_exponent(kappas, la).beta
    out["beta_free"] = analysis.stiffness_exponent(kappas, lf).beta
    return out, fits


def _figures(where, tables, kappas, fits, beta, z_iso):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 3, figsize=(15, 4.6))
    cols = plt.cm.viridis(np.linspace(0, 0.9, len(kappas)))
    for k, col, (ens, reg, f32, _) in zip(kappas, cols, fits):
        ok = (ens.tau > 0) & (ens.G > 0)
        ax[0].loglog(ens.tau[ok], ens.G[ok], ".-", ms=3, lw=0.8, color=col,
                     label=f"kappa_m = {k:g}")
        win = ok & (ens.tau >= reg.tau_net) & (ens.tau <= (reg.tau_iso if reg.reaches_iso
                                                             else reg.tau_hi))
        ax[0].loglog(ens.tau[win], ens.G[win], "o", ms=4, mfc="none", color=col)
        x = k ** -beta * ens.tau[win] ** 1.5
        ax[1].loglog(x, ens.G[win], "o", ms=4, color=col, label=f"{k:g}")
        ax[2].loglog([k], [10**f32.log10_A], "o", color=col)
    ax[0].set(xlabel="tau~ (ensemble mean)", ylabel="G~", title="ensemble curves (circles: fit window)")
    ax[0].legend(fontsize=7)
    xs = np.array(ax[1].get_xlim())
    a0 = 10 ** analysis.stiffness_exponent(
        kappas, [f[2].log10_A for f in fits]).log10_A0
    ax[1].loglog(xs, a0 * xs, "k--", lw=1, label="G~ = A0 x")
    ax[1].set(xlabel=f"kappa_m^(-beta) tau~^(3/2), beta = {beta:.3f}", ylabel="G~",
              title="collapse in the fit windows")
    ax[1].legend(fontsize=7)
    kk = np.array([min(kappas), max(kappas)])
    ax[2].loglog(kk, a0 * kk ** -beta, "k--", lw=1, label=f"A ~ kappa_m^-{beta:.3f}")
    ax[2].set(xlabel="kappa_m", ylabel="A (G~ = A tau~^(3/2))", title="prefactor")
    ax[2].legend(fontsize=8)
    fig.tight_layout()
    path = where.out / "figures" / "beta.png"
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return [path]


def _rows(kappas, fits, boots, tags):
    rows = []
    for k, (ens, reg, f32, ff) in zip(kappas, fits):
        b, ba = boots[f"logA_{k:g}"], boots[f"alpha_{k:g}"]
        rows.append(dict(kappa_m=k, packings=len(tags), tau_net=reg.tau_net,
                         tau_iso=reg.tau_iso, points=f32.n_points,
                         log10_A=f"{f32.log10_A:.3f} +- {b.sd:.3f}", rms=f32.rms,
                         alpha_free=f"{ff.alpha:.2f} +- {ba.sd:.2f}",
                         log10_A_free=ff.log10_A, lost=ens.n_lost))
    return rows


COLS = [("kappa_m", "kappa_m"), ("packings", "packings"), ("tau_net", "tau~ first network"),
        ("tau_iso", "tau~ at z_iso"), ("points", "points in window"),
        ("log10_A", "log10 A at alpha = 3/2 (bootstrap SE)"), ("rms", "rms of log10 G~"),
        ("alpha_free", "alpha free (SE)"), ("log10_A_free", "log10 A, alpha free"),
        ("lost", "schedule points lost")]


def run(cfg, where):
    cfg = options(cfg, TOP, "config.toml")
    kappas = [float(k) for k in cfg["kappa_m"] or []]
    if len(kappas) < 2 or any(not k > 0 for k in kappas):
        raise SystemExit("config.toml kappa_m: need >= 2 stiffnesses > 0")
    if cfg["direction"] not in ("R", "L"):
        raise SystemExit(f"config.toml direction: must be 'R' or 'L', got {cfg['direction']!r}")
    curves, left_out = load_curves(where, cfg["files"])
    curves = [dict(c, tag=c["file"].rsplit("/", 1)[-1][:-3]) for c in curves
              if c["direction"] == cfg["direction"] and c["n"] == cfg["n"]
              and c["kappa_m"] in kappas]
    z_iso = 2.0 * (curves[0]["dim"] if curves else 2)
    tables, tags, chains = _tables(curves, kappas)
    log(f"beta: {len(tags)} packings of {len(set(chains))} chains at {len(kappas)} kappa_m")
    rows = np.arange(len(tags))
    value, fits = _statistics(tables, kappas, rows, z_iso)
    boots = {}
    for name in value:
        boots[name] = analysis.chain_bootstrap(
            lambda r, name=name: _statistics(tables, kappas, np.asarray(r), z_iso)[0][name],
            list(rows), chains)
    b, bf = boots["beta"], boots["beta_free"]
    figs = _figures(where, tables, kappas, fits, value["beta"], z_iso)
    md = [f"**beta = {value['beta']:.3f} +- {b.sd:.3f}** (A at alpha = 3/2; 95 % interval "
          f"[{b.ci95[0]:.3f}, {b.ci95[1]:.3f}]), {value['beta_free']:.3f} +- {bf.sd:.3f} "
          f"(A with alpha free; [{bf.ci95[0]:.3f}, {bf.ci95[1]:.3f}]); the paper: "
          f"{cfg['paper_beta']:g}. {len(tags)} packings of {len(set(chains))} chains, N = "
          f"{cfg['n']}, direction {cfg['direction']}; bootstrap over chains "
          f"({b.n_finite} of {len(b.replicas)} resamples finite).", "",
          f"With alpha free the fitted exponent runs from {min(f[3].alpha for f in fits):.2f} "
          f"to {max(f[3].alpha for f in fits):.2f} over the stiffnesses; its A has units "
          "G~ / tau~^alpha, so the slope of that A on kappa_m compares like with like only "
          "where alpha is one value.", "",
          md_table(_rows(kappas, fits, boots, tags), COLS), "",
          f"![beta]({figs[0].relative_to(where.out)})", "",
          "Packings: " + ", ".join(f"`{t}`" for t in tags) + ".", ""]
    if left_out:
        md += ["Left out (unfinished): " + ", ".join(left_out) + ".", ""]
    payload = dict(beta=value["beta"], beta_se=b.sd, beta_ci95=list(b.ci95),
                   beta_free=value["beta_free"], beta_free_se=bf.sd,
                   beta_free_ci95=list(bf.ci95), packings=tags, chains=chains,
                   kappa_m=kappas, per_kappa=_rows(kappas, fits, boots, tags),
                   left_out=left_out)
    return Page("\n".join(md), payload, figs)
