"""Structural memory of the preparation (``experiment = "memory"``, 2D): phi_J(phi_eq),
Gamma_SJ(phi_eq) and the fraction unjammed at phi_test.

For every ``[[table]]``: for each N, phi_eq and sample (seeds 0..samples-1), the
equilibrium hard-sphere liquid at phi_eq (swap Monte Carlo, ``hs_sweeps`` production
sweeps after the default growth and ``equil_sweeps`` of equilibration (0: the default);
the samples of one (N, phi_eq) run as one vmapped batch), switched to Hertz and then

* phi_J: quasi-static compression from phi_eq in steps of ``dphi``, the first jammed step
  bisected ``n_bisect`` times (:func:`jaxcomposite.protocols.jamming_density`; jammed =
  p > 1e-10 and z_nr at the isostatic count);
* Gamma_SJ at phi = ``phi_sj`` (if phi_J > phi_sj; else 0: jammed at rest): compression to
  phi_sj, then quasi-static simple shear in +x and -x in steps of ``dgamma`` up to 0.5, the
  first jammed step bisected (:func:`jaxcomposite.protocols.shear_jamming_strain`);
* unjammed at ``phi_test`` (the paper's 0.885): phi_J > phi_test.

Every finished sample is appended to the rows file (``rows`` under the data root) at
once, so an interrupted run resumes and loses nothing; the tables and figures are
computed from the rows.
"""

from __future__ import annotations

import json
import time

import numpy as np

from jaxcomposite import protocols
from jaxcomposite.mechanics import make_state
from jaxcomposite.prepare import hard_sphere_liquids, sample_diameters

from .common import Page, log, md_table, options


def key(r):
    return (int(r["n"]), float(r["phi_eq"]), int(r["seed"]), int(r["hs_sweeps"]),
            float(r.get("phi_sj", 0.0)), r.get("equil_sweeps"))


def measure_sample(pos, dia, cell, phi_sj, phi_test, dphi=2e-3, dgamma=2e-3, n_bisect=6,
                   minimiser="device"):
    """phi_J (compression, bisected) and, compressed to phi_sj, Gamma_SJ in both directions;
    ``minimiser``: the protocols' relaxation (:class:`jaxcomposite.protocols.Context`).
    ``unconverged`` counts the relaxations that missed the package's criterion."""
    s = make_state(pos, dia, cell)
    ctx = protocols.Context(minimiser=minimiser)
    t0 = time.perf_counter()
    jp = protocols.jamming_density(s, ctx, dphi=dphi, n_bisect=n_bisect)
    out = dict(phi_J=float(jp.value), phi_J_bracket=[float(x) for x in jp.bracket],
               unjammed_at_test=bool(jp.value > phi_test), t_phiJ=time.perf_counter() - t0,
               minimiser=minimiser)
    bad = jp.unconverged
    gs = {}
    if phi_sj is None:  # not asked for
        gs = {"R": float("nan"), "L": float("nan")}
    elif np.isfinite(jp.value) and jp.value > phi_sj:
        s2, _, h = protocols.compress(s, phi_sj, ctx)
        bad += int(np.sum(~h["converged"]))
        for direction, name in ((1, "R"), (-1, "L")):
            g = protocols.shear_jamming_strain(s2, direction, ctx, dgamma=dgamma,
                                               gamma_max=0.5, n_bisect=n_bisect)
            gs[name] = abs(float(g.value))
            bad += g.unconverged
    else:
        gs = {"R": 0.0, "L": 0.0}
    out.update(gamma_SJ_R=gs["R"], gamma_SJ_L=gs["L"], t_total=time.perf_counter() - t0,
               unconverged=int(bad))
    return out


def run_rows(a, rows_path):
    done = {}
    if rows_path.exists():
        for line in rows_path.read_text().splitlines():
            if line.strip():
                r = json.loads(line)
                done[key(r)] = r
    for n in a.n:
        for pe in a.phi_eq:
            seeds = [s for s in range(a.samples)
                     if (n, pe, s, a.hs_sweeps, a.phi_sj, a.equil_sweeps) not in done]
            if not seeds:
                continue
            dias = [sample_diameters(s, n, 2) for s in seeds]
            t0 = time.perf_counter()
            try:
                hs = hard_sphere_liquids(seeds, dias, pe, 2, n_sweeps=a.hs_sweeps,
                                     n_equil_sweeps=a.equil_sweeps)
            except RuntimeError:  # a sample whose growth stalls: run the others alone
                hs = []
                for s, dia in zip(seeds, dias):
                    try:
                        hs += hard_sphere_liquids([s], [dia], pe, 2, n_sweeps=a.hs_sweeps,
                                              n_equil_sweeps=a.equil_sweeps)
                    except RuntimeError as e:
                        hs.append(None)
                        r = dict(n=n, phi_eq=pe, seed=s, hs_sweeps=a.hs_sweeps,
                                 phi_sj=a.phi_sj, growth_failed=str(e))
                        done[key(r)] = r
                        with open(rows_path, "a") as f:
                            f.write(json.dumps(r) + "\n")
                        log(r)
            t_hs = (time.perf_counter() - t0) / len(seeds)
            for s, dia, res in zip(seeds, dias, hs):
                if res is None:
                    continue
                pos, cell, dg = res
                r = dict(n=n, phi_eq=pe, seed=s, hs_sweeps=a.hs_sweeps, phi_sj=a.phi_sj,
                         phi_test=a.phi_test, t_hs=t_hs, Z=dg.z_mean, Z_err=dg.z_err,
                         tau_alpha=dg.tau_alpha_sweeps, fs_end=float(dg.fs[-1]),
                         grow_sweeps=dg.n_grow_sweeps, equil_sweeps=a.equil_sweeps,
                         prod_over_tau=float(dg.sweeps[-1] / dg.tau_alpha_sweeps))
                r.update(measure_sample(pos, dia, cell, a.phi_sj, a.phi_test, a.dphi,
                                        a.dgamma, a.n_bisect))
                done[key(r)] = r
                with open(rows_path, "a") as f:
                    f.write(json.dumps(r, default=float) + "\n")
                log(r)
    return [r for r in done.values() if r["n"] in a.n and r["phi_eq"] in a.phi_eq
            and r["hs_sweeps"] == a.hs_sweeps and r["seed"] < a.samples
            and r.get("phi_sj") == a.phi_sj and r.get("equil_sweeps") == a.equil_sweeps]


def _se(x):
    """Standard error of the mean; NaN for fewer than two values."""
    return float(np.std(x, ddof=1) / np.sqrt(len(x))) if len(x) > 1 else float("nan")


def summarise(rows):
    out = []
    failed = [r for r in rows if "growth_failed" in r]
    rows = [r for r in rows if "growth_failed" not in r]
    for n in sorted({r["n"] for r in rows}):
        for pe in sorted({r["phi_eq"] for r in rows}):
            g = [r for r in rows if r["n"] == n and r["phi_eq"] == pe]
            nf = sum(1 for r in failed if r["n"] == n and r["phi_eq"] == pe)
            if not g:
                continue
            pj = np.array([r["phi_J"] for r in g])
            gsj = np.array([[r["gamma_SJ_R"], r["gamma_SJ_L"]] for r in g]).ravel()
            unj = np.array([r["unjammed_at_test"] for r in g], float)
            out.append(dict(n=n, phi_eq=pe, samples=len(g), growth_failed=nf,
                            phi_J=float(np.mean(pj)),
                            phi_J_se=_se(pj), phi_J_min=float(pj.min()), phi_J_max=float(pj.max()),
                            gamma_SJ=float(np.mean(gsj)), gamma_SJ_se=_se(gsj),
                            unjammed_frac=float(unj.mean()),
                            Z=float(np.mean([r["Z"] for r in g])),
                            fs_end=float(np.mean([r["fs_end"] for r in g])),
                            tau_alpha=float(np.nanmean([r["tau_alpha"] for r in g])),
                            prod_over_tau=float(np.nanmean([r.get("prod_over_tau", np.nan)
                                                            for r in g])),
                            t_sample=float(np.mean([r["t_total"] + r["t_hs"] for r in g]))))
    return out


def figure(rows, summ, a, path):
    rows = [r for r in rows if "growth_failed" not in r]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(13, 3.8))
    for i, n in enumerate(sorted({r["n"] for r in rows})):
        g = [r for r in rows if r["n"] == n]
        s = [x for x in summ if x["n"] == n]
        dx = 0.002 * (i - 0.5)
        ax[0].plot([r["phi_eq"] + dx for r in g], [r["phi_J"] for r in g], ".", alpha=0.5,
                   color=f"C{i}")
        ax[0].errorbar([x["phi_eq"] + dx for x in s], [x["phi_J"] for x in s],
                       [x["phi_J_se"] for x in s], marker="o", color=f"C{i}", label=f"N={n}")
        ax[1].errorbar([x["phi_eq"] + dx for x in s], [x["gamma_SJ"] for x in s],
                       [x["gamma_SJ_se"] for x in s], marker="s", color=f"C{i}", label=f"N={n}")
        ax[2].plot([x["phi_eq"] for x in s], [x["unjammed_frac"] for x in s], "o-",
                   color=f"C{i}", label=f"N={n}")
    ax[0].axhline(a.phi_test, ls=":", c="k", lw=0.8)
    ax[0].set(xlabel=r"$\phi_{eq}$", ylabel=r"$\phi_J$", title="jamming density (dots: samples)")
    ax[1].set(xlabel=r"$\phi_{eq}$", ylabel=r"$\Gamma_{SJ}$ (R and L)",
              title=rf"shear jamming at $\phi$ = {a.phi_sj}")
    ax[2].set(xlabel=r"$\phi_{eq}$", ylabel="fraction unjammed", ylim=(-0.05, 1.05),
              title=rf"unjammed at $\phi$ = {a.phi_test}")
    for x in ax:
        x.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


TOP = dict(rows="memory/rows.jsonl", table=None)
TABLE = dict(name=None, title=None, n=None, phi_eq=None, samples=3, hs_sweeps=20000,
             equil_sweeps=0, phi_sj=0.880, phi_test=0.885, dphi=2e-3, dgamma=2e-3,
             n_bisect=6)
COLS = [("n", "N"), ("phi_eq", "phi_eq"), ("samples", "samples"),
        ("growth_failed", "growth stalled"), ("phi_J", "phi_J"), ("phi_J_se", "SE"),
        ("phi_J_min", "min"), ("phi_J_max", "max"), ("gamma_SJ", "Gamma_SJ at phi_sj"),
        ("gamma_SJ_se", "SE"), ("unjammed_frac", "unjammed at phi_test"), ("Z", "Z (HS)"),
        ("fs_end", "F_s end"), ("tau_alpha", "tau_alpha (sweeps)"),
        ("prod_over_tau", "production / tau_alpha"), ("t_sample", "s / sample")]


def _done_rows(rows_path, a):
    """The rows of one table's samples (run, or read from the rows file)."""
    if not rows_path.exists():
        return []
    out = []
    for line in rows_path.read_text().splitlines():
        if line.strip():
            r = json.loads(line)
            if (r["n"] in a.n and r["phi_eq"] in a.phi_eq and r["hs_sweeps"] == a.hs_sweeps
                    and r["seed"] < a.samples and r.get("phi_sj") == a.phi_sj
                    and r.get("equil_sweeps") == a.equil_sweeps):
                out.append(r)
    return out


def run(cfg, where):
    from types import SimpleNamespace

    cfg = options(cfg, TOP, "config.toml")
    rows_path = where.file(cfg["rows"])
    md, payload, figs = [], {"tables": {}}, []
    for t in cfg["table"]:
        t = options(t, TABLE, f"config.toml [[table]] {t.get('name')}")
        a = SimpleNamespace(**t)
        a.equil_sweeps = a.equil_sweeps or None
        if where.summarise_only:
            rows = _done_rows(rows_path, a)
        else:
            rows_path.parent.mkdir(parents=True, exist_ok=True)
            rows = run_rows(a, rows_path)
        if not rows:
            log(f"{a.name}: no rows")
            continue
        summ = summarise(rows)
        fig = where.figure_dir(f"{a.name}.png")
        fig.parent.mkdir(parents=True, exist_ok=True)
        figure(rows, summ, a, fig)
        figs.append(fig)
        cols = [(k, h.replace("phi_sj", f"{a.phi_sj:g}").replace("phi_test", f"{a.phi_test:g}"))
                for k, h in COLS]
        md += [f"### {a.title}", "",
               f"N = {a.n}, phi_eq = {a.phi_eq}, {a.samples} samples, {a.hs_sweeps} production "
               f"sweeps" + (f" after {a.equil_sweeps} equilibration sweeps" if a.equil_sweeps
                            else "") + f"; steps dphi = {a.dphi:g}, dgamma = {a.dgamma:g}, "
               f"{a.n_bisect} bisections.", "", md_table(summ, cols), "",
               f"![{a.name}]({fig.relative_to(where.out)})", ""]
        payload["tables"][a.name] = dict(config=t, summary=summ, rows=rows)
    return Page("\n".join(md), payload, figs)
