"""History-dependent shear jamming against the liquid's density (``experiment = "phieq"``,
2D): phi_J of packings compressed from liquids equilibrated at phi_eq, their shear-jamming
strain Gamma_SJ at phi_sj, and the critical phi_eq,c above which a packing at phi_sj is
unjammed at rest.

For each phi_eq of ``[[series]]`` the chains ``seeds`` (event chains + swaps, resumable:
:func:`equilibration.advance`, files ``<chains>/n<N>_phi<phi_eq>_s<seed>.npz``) run until
their production covers ``milestone`` tau_alpha (late-half estimate); the configuration
kept there is then measured as in the memory experiment (:func:`memory.measure_sample`,
relaxations by ``minimiser``): phi_J by quasi-static Hertz compression, bisected;
compressed to phi_sj, the strain at which simple shear jams it (z_nr >= z_iso - 0.1,
bisected) in both directions, Gamma_SJ = 0 where phi_J <= phi_sj (jammed at rest). The
measurement is stored in the chain's milestone record, and a record measured by another
minimiser is measured again. One configuration per chain, so the chains are the
independent samples. Several processes share the work: a series' chains are advanced by
the process that claims them, each measurement by the one that claims it
(:func:`common.claim`).

Conventions (fixed before any number): per phi_eq the mean over chains of phi_J and of
Gamma_SJ (the mean of R and L per chain), standard errors by a bootstrap over chains
within each phi_eq (``n_boot`` resamples, seed 0); phi_eq,c is where the mean phi_J
crosses phi_sj, linear in phi_eq between the two series points that bracket it (NaN where
no pair brackets it), with the same bootstrap for its SE and 95 % interval. The trend of
Gamma_SJ above phi_eq,c is the least-squares slope of the mean Gamma_SJ against phi_eq over
the phi_eq whose mean phi_J exceeds phi_sj, bootstrapped alike; it agrees with the paper
when its 95 % interval lies above 0 (:func:`trend`).
"""

from __future__ import annotations

import json
import time
from types import SimpleNamespace

import numpy as np

from .common import Page, claim, log, md_table, options
from .equilibration import _key, advance, analyse, load_chain, positions, save_chain
from .memory import measure_sample

TOP = dict(chains="chains_ecmc", n=None, phi_sj=0.880, phi_test=0.885, dphi=2e-3,
           dgamma=2e-3, n_bisect=6, equil_sweeps=20000, hours=24.0, workers=2,
           sampler="ecmc", sampler_options={}, milestone=2.0, n_boot=2000,
           paper="Gamma_SJ grows with phi_eq above phi_eq,c", series=None,
           minimiser="host", compare=None)
SERIES = dict(phi_eq=None, seeds=None, chunk_sweeps=10000, max_sweeps=1e7)


def _namespace(cfg, e):
    """The settings :func:`equilibration.advance` reads, for one phi_eq."""
    keys = ("phi_sj", "phi_test", "dphi", "dgamma", "n_bisect", "equil_sweeps", "workers",
            "sampler", "sampler_options")
    return SimpleNamespace(**{k: cfg[k] for k in keys}, phi_eq=float(e["phi_eq"]),
                           n_tau=float(cfg["milestone"]), milestones=[cfg["milestone"]],
                           chunk_sweeps=int(e["chunk_sweeps"]), max_sweeps=e["max_sweeps"],
                           gamma_sj=True, phi_j=False)  # measured here: measure()


def _measured(cfg, r):
    return (r is not None and np.isfinite(r["phi_J"])
            and r.get("minimiser", "device") == cfg["minimiser"])


def measure(cfg, where, folder, n, phi_eq, seed):
    """Measure the configuration kept at the milestone of one chain (phi_J, Gamma_SJ R and
    L) unless its record holds a measurement by ``cfg["minimiser"]``; stored in the
    record. Returns the chain record (None if the chain has no file yet)."""
    k = _key(cfg["milestone"])
    d = load_chain(folder, n, phi_eq, seed)
    if d is None or k not in d["milestones"] or _measured(cfg, d["milestones"][k]):
        return d
    with claim(where, f"phieq{phi_eq:g}_s{seed}") as mine:
        if not mine:
            log(f"phi_eq {phi_eq:g} seed {seed}: measured by another process, skipped")
            return d
        d = load_chain(folder, n, phi_eq, seed)  # as the claim found it
        if _measured(cfg, d["milestones"][k]):
            return d
        pos = positions(d, cfg["milestone"])
        log(f"phi_eq {phi_eq:g} seed {seed}: measuring the configuration at {k} tau_alpha")
        r = measure_sample(pos, d["D"], np.eye(2) * float(d["L"]), cfg["phi_sj"],
                           cfg["phi_test"], cfg["dphi"], cfg["dgamma"], cfg["n_bisect"],
                           cfg["minimiser"])
        log(f"  {r}")
        d["milestones"][k].update(r)
        save_chain(folder, n, phi_eq, seed, d)
    return d


def sample_rows(cfg, e, recs):
    """One row per chain measured at the milestone: phi_eq, seed, tau_alpha, phi_J,
    Gamma_SJ (R, L and their mean)."""
    out = []
    for s, d in sorted(recs.items()):
        r = None if d is None else d["milestones"].get(_key(cfg["milestone"]))
        if not _measured(cfg, r):
            continue
        out.append(dict(phi_eq=float(e["phi_eq"]), seed=s, sweeps=float(r["sweeps"]),
                        tau_alpha=float(analyse(d)[4]), phi_J=float(r["phi_J"]),
                        gamma_R=float(r["gamma_SJ_R"]), gamma_L=float(r["gamma_SJ_L"]),
                        gamma_sj=0.5 * (float(r["gamma_SJ_R"]) + float(r["gamma_SJ_L"]))))
    return out


def crossing(phis, means, level):
    """The phi_eq where ``means`` (over increasing ``phis``) first crosses ``level``,
    linear between the bracketing points; NaN where none brackets it."""
    for k in range(len(phis) - 1):
        a, b = means[k] - level, means[k + 1] - level
        if np.isfinite(a) and np.isfinite(b) and a * b <= 0 and a != b:
            return float(phis[k] + (phis[k + 1] - phis[k]) * a / (a - b))
    return float("nan")


def summarise(rows, phi_sj, n_boot):
    """Per phi_eq: chains, mean +- bootstrap SE of phi_J and Gamma_SJ, fraction jammed at
    rest; and phi_eq,c with its bootstrap (resampling chains within each phi_eq)."""
    phis = sorted({r["phi_eq"] for r in rows})
    by = {p: [r for r in rows if r["phi_eq"] == p] for p in phis}
    rng = np.random.default_rng(0)
    boots = {p: rng.integers(0, len(by[p]), size=(n_boot, len(by[p]))) for p in phis}
    table, means_b, gammas_b = [], [], []
    for p in phis:
        pj = np.array([r["phi_J"] for r in by[p]])
        gs = np.array([r["gamma_sj"] for r in by[p]])
        bp, bg = pj[boots[p]].mean(1), gs[boots[p]].mean(1)
        means_b.append(bp)
        gammas_b.append(bg)
        table.append(dict(phi_eq=p, chains=len(pj), phi_J=f"{pj.mean():.5f} +- {bp.std():.5f}",
                          gamma_sj=f"{gs.mean():.4f} +- {bg.std():.4f}",
                          jammed=f"{np.mean(pj <= phi_sj):.2f}",
                          tau=f"{np.median([r['tau_alpha'] for r in by[p]]):.3g}",
                          phi_J_mean=float(pj.mean()), gamma_mean=float(gs.mean()),
                          phi_J_se=float(bp.std()), gamma_se=float(bg.std())))
    c = crossing(phis, [t["phi_J_mean"] for t in table], phi_sj)
    reps = np.array([crossing(phis, [m[i] for m in means_b], phi_sj) for i in range(n_boot)])
    fin = reps[np.isfinite(reps)]
    crit = dict(value=c, se=float(fin.std()) if fin.size else float("nan"),
                ci95=[float(x) for x in np.percentile(fin, [2.5, 97.5])] if fin.size
                else [float("nan")] * 2, n_finite=int(fin.size), n_boot=n_boot)
    crit["trend"] = trend(phis, table, gammas_b, phi_sj)
    return table, crit


def trend(phis, table, gammas_b, phi_sj):
    """The trend of Gamma_SJ with phi_eq above phi_eq,c: the least-squares slope of the mean
    Gamma_SJ against phi_eq over the phi_eq whose mean phi_J exceeds phi_sj (unjammed at
    rest on average), its bootstrap SE and 95 % interval (the same resamples as phi_eq,c);
    ``grows`` when that interval lies above 0. NaN (and ``grows`` None) with fewer than two
    such phi_eq."""
    k = [i for i, t in enumerate(table) if t["phi_J_mean"] > phi_sj]
    out = dict(phi_eq=[phis[i] for i in k], slope=float("nan"), se=float("nan"),
               ci95=[float("nan")] * 2, grows=None)
    if len(k) < 2:
        return out
    x = np.array([phis[i] for i in k])
    slope = np.polyfit(x, [table[i]["gamma_mean"] for i in k], 1)[0]
    reps = np.polyfit(x, np.array([gammas_b[i] for i in k]), 1)[0]
    tiny = 1e-12 * max(np.max(np.abs([gammas_b[i] for i in k])), 1e-300) / np.ptp(x)
    slope, reps = (0.0 if abs(slope) < tiny else slope), np.where(np.abs(reps) < tiny, 0.0, reps)
    lo, hi = np.percentile(reps, [2.5, 97.5])
    out.update(slope=float(slope), se=float(reps.std()), ci95=[float(lo), float(hi)],
               grows=bool(lo > 0), shrinks=bool(hi < 0))
    return out


COLS = [("phi_eq", "phi_eq"), ("chains", "chains"), ("tau", "tau_alpha (median, sweeps)"),
        ("phi_J", "phi_J (bootstrap SE)"), ("jammed", "fraction jammed at phi_sj"),
        ("gamma_sj", "Gamma_SJ at phi_sj, mean of R and L (bootstrap SE)")]


def figure(where, rows, table, crit, phi_sj):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(9, 3.6))
    x = [t["phi_eq"] for t in table]
    for k, (key, se, lab) in enumerate((("phi_J_mean", "phi_J_se", r"$\phi_J$"),
                                        ("gamma_mean", "gamma_se", r"$\Gamma_{SJ}$"))):
        ax[k].plot([r["phi_eq"] for r in rows],
                   [r["phi_J"] if k == 0 else r["gamma_sj"] for r in rows], ".", c="0.6")
        ax[k].errorbar(x, [t[key] for t in table], [t[se] for t in table], fmt="o-", c="C0")
        ax[k].set(xlabel=r"$\phi_{eq}$", ylabel=lab)
    ax[0].axhline(phi_sj, c="k", lw=0.6, ls=":")
    if np.isfinite(crit["value"]):
        for a in ax:
            a.axvline(crit["value"], c="C3", lw=0.8, ls="--")
    ax[1].set_title(rf"at $\phi$ = {phi_sj:g}", fontsize=9)
    fig.tight_layout()
    path = where.figure_dir("phieq.png")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _trend_md(t, paper):
    if t["grows"] is None:
        return (f"Trend of Gamma_SJ above phi_eq,c: undetermined (fewer than two phi_eq with "
                f"mean phi_J above phi_sj: {t['phi_eq']}).")
    verdict = ("agrees with" if t["grows"] else "contradicts" if t["shrinks"]
               else "does not resolve (the interval holds 0)")
    return (f"Trend of Gamma_SJ above phi_eq,c (phi_eq = {', '.join(f'{p:g}' for p in t['phi_eq'])}"
            f"): dGamma_SJ/dphi_eq = {t['slope']:.3g} +- {t['se']:.2g} (95 % [{t['ci95'][0]:.3g}, "
            f"{t['ci95'][1]:.3g}]): {verdict} the paper's statement ({paper}).")


def compare_phi_j(rows, folder, milestone, label):
    """phi_J of the same configurations measured elsewhere (``<folder>/s<seed>m<milestone>
    .json`` sidecars with ``phi_J``, e.g. the power runs'): one line, or '' if none."""
    pairs = []
    for r in rows:
        p = folder / f"s{r['seed']}m{milestone:g}.json"
        if p.exists():
            other = json.loads(p.read_text()).get("phi_J")
            if other is not None and np.isfinite(other):
                pairs.append((r["phi_J"], float(other)))
    if not pairs:
        return ""
    dd = np.array([a - b for a, b in pairs])
    return (f"The same configurations in `{label}` ({len(pairs)}; phi_J measured there "
            f"with FIRE relaxations): phi_J here minus there {dd.mean():+.5f} on average (SE "
            f"{dd.std(ddof=1) / np.sqrt(len(dd)) if len(dd) > 1 else float('nan'):.5f}), "
            f"|difference| up to {np.abs(dd).max():.5f}.")


def run(cfg, where):
    cfg = options(cfg, TOP, "config.toml")
    folder, n = where.data / cfg["chains"], int(cfg["n"])
    deadline = time.time() + 3600 * cfg["hours"]
    rows = []
    for e in cfg["series"]:
        e = options(e, SERIES, f"config.toml [[series]] phi_eq = {e.get('phi_eq')}")
        a = _namespace(cfg, e)
        if not where.summarise_only:
            with claim(where, f"chains_phieq{a.phi_eq:g}") as mine:
                if mine:
                    advance(a, folder, n, e["seeds"], deadline)
                else:
                    log(f"phi_eq {a.phi_eq:g}: chains advanced by another process")
            recs = {s: measure(cfg, where, folder, n, a.phi_eq, s) for s in e["seeds"]}
        else:
            recs = {s: load_chain(folder, n, a.phi_eq, s) for s in e["seeds"]}
        rows += sample_rows(cfg, e, recs)
    if not rows:
        raise SystemExit(f"phieq: no chain under {folder} has reached its milestone")
    table, crit = summarise(rows, cfg["phi_sj"], cfg["n_boot"])
    log(f"phieq: {len(rows)} chains at {len(table)} phi_eq, phi_eq,c = {crit['value']:.4f}")
    fig = figure(where, rows, table, crit, cfg["phi_sj"])
    md = [f"**phi_eq,c = {crit['value']:.4f} +- {crit['se']:.4f}** (the mean phi_J crosses "
          f"phi_sj = {cfg['phi_sj']:g}; 95 % interval [{crit['ci95'][0]:.4f}, "
          f"{crit['ci95'][1]:.4f}], {crit['n_finite']} of {crit['n_boot']} resamples "
          f"cross). The paper: {cfg['paper']}. N = {n}, {len(rows)} chains, one "
          f"configuration each at {cfg['milestone']:g} tau_alpha of production.", "",
          md_table(table, COLS), "", _trend_md(crit["trend"], cfg["paper"]), ""]
    if cfg["compare"]:
        md += [compare_phi_j(rows, where.data / cfg["compare"], cfg["milestone"],
                             f"data/{cfg['compare']}"), ""]
    md += [f"![phi_eq series]({fig.relative_to(where.out)})", ""]
    return Page("\n".join(md), dict(series=table, critical=crit, samples=rows), [fig])
