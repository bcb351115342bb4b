"""Long, resumable swap-MC equilibration at phi_eq and the jamming density of the
liquid along the way (``experiment = "equilibration"``, 2D): is a liquid equilibrated for
>= n_tau tau_alpha unjammed at phi = 0.885?

Each (N, seed) is one Markov chain (:func:`jaxcomposite.prepare.hard_sphere_liquids`:
growth, a short tuned equilibration, then production with the step frozen) advanced in
chunks of ``chunk_sweeps``; after every chunk the chain (``diagnostics.chain``, continued
exactly with ``start=``) and the unwrapped displacement of every particle since the
production start are saved atomically to ``<data>/<chains>/n<N>_phi<phi_eq>_s<seed>.npz``,
so an interrupted run resumes where it stopped and loses no finished chunk. The sampler is
the config's ``sampler`` / ``sampler_options`` (default the checkerboard swap kernel;
``"ecmc"``: event chains + swaps), ``workers`` host threads (0: every core).

Decorrelation: F_s(k = 2 pi / <D>, dt) with the centre-of-mass drift removed, averaged
over chunk boundaries as time origins; tau_alpha = the first lag where it falls below 1/e.
The first origins (right after growth) decorrelate faster than later ones (ageing), so
the criterion uses the origins of the run's second half: a chain is *equilibrated* once
its production covers ``n_tau`` of that tau_alpha. At each milestone (production =
m tau_alpha, m in ``milestones``) the current configuration is measured as in the memory
experiment: phi_J by quasi-static Hertz compression (bisected), Gamma_SJ at ``phi_sj`` in
both directions (unless ``gamma_sj = false``), and whether phi_J > ``phi_test`` (none of
it with ``phi_j = false``: ~3 min of one core per configuration at N = 1024); the
configuration is kept in the record (``state@<m>_s`` / ``state@<m>_lab``), so that the
state-point experiment can shear it.
"""

from __future__ import annotations

import json
import math
import os
import time
from types import SimpleNamespace

import numpy as np

from jaxcomposite.prepare import (HSChain, hard_sphere_liquids, sample_diameters,
                                  tau_alpha_from_fs)

from .common import Page, log, md_table, options
from .memory import measure_sample


def _key(m):
    """Milestone key: 1, 1.0 and "1.0" are the same milestone ("1")."""
    return f"{float(m):g}"


def chain_path(folder, n, phi_eq, seed):
    return folder / f"n{n}_phi{phi_eq:g}_s{seed}.npz"


def load_chain(folder, n, phi_eq, seed):
    """The chain record (dict of arrays, ``milestones`` a dict), or None."""
    p = chain_path(folder, n, phi_eq, seed)
    if not p.exists():
        return None
    z = np.load(p, allow_pickle=False)
    d = {k: z[k] for k in z.files}
    d["milestones"] = {_key(k): v for k, v in json.loads(str(d["milestones"])).items()}
    return d


def save_chain(folder, n, phi_eq, seed, d):
    """Atomic: write a temporary file, then rename it over the old one. Compressed: the
    unwrapped positions of the F_s record shrink by ~17 %, which keeps an N = 4096 chain
    under the data's 5 MB per file."""
    folder.mkdir(parents=True, exist_ok=True)
    p = chain_path(folder, n, phi_eq, seed)
    tmp = p.with_suffix(".tmp.npz")
    np.savez_compressed(tmp, **{k: (json.dumps(v) if k == "milestones" else v) for k, v in d.items()})
    os.replace(tmp, p)


def wilson(k, n, z=1.0):
    """Wilson score interval of a binomial fraction k/n (z = 1: ~68%); honest at small n
    and at k = 0 or n, where k/n +- sqrt(f(1-f)/n) collapses to a point.

    >>> [round(x, 3) for x in wilson(2, 2)]
    [0.667, 1.0]
    """
    f = k / n
    c = (f + z * z / (2 * n)) / (1 + z * z / n)
    h = z * math.sqrt(f * (1 - f) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return c - h, c + h


def fs_multi_origin(U, kvec):
    """F_s(lag) = < cos(k . (du_i - du_com)) > over particles, the d axes and all origins.

    U: (T, N, d) unwrapped displacement at T equally spaced times. Returns (T,) with
    F_s(0) = 1."""
    T = U.shape[0]
    out = np.ones(T)
    for m in range(1, T):
        du = U[m:] - U[:-m]
        du = du - du.mean(axis=1, keepdims=True)
        out[m] = float(np.mean(np.cos(kvec * du)))
    return out


def analyse(d):
    """F_s and tau_alpha of a chain's record (dict of arrays, see :func:`save`).

    Returns (lags, fs_all, tau_all, fs_late, tau_late, fs0, tau0): F_s averaged over all
    chunk boundaries as origins; over the origins in the second half of the run only
    (lags up to half the run: the liquid after any ageing transient; this is the
    tau_alpha the n_tau criterion uses); and from the production start (one origin)."""
    U = d["U"]
    T = U.shape[0]
    lags = np.arange(T) * float(d["sweeps"]) / max(T - 1, 1)
    k = 2.0 * math.pi / float(d["D"].mean())
    fs = fs_multi_origin(U, k)
    h = (T - 1) // 2
    fs_late = fs_multi_origin(U[h:], k) if T - h >= 2 else np.ones(1)
    du = U - U[:1]
    du = du - du.mean(axis=1, keepdims=True)
    fs0 = np.mean(np.cos(k * du), axis=(1, 2))
    return (lags, fs, tau_alpha_from_fs(lags, fs), fs_late,
            tau_alpha_from_fs(lags[:len(fs_late)], fs_late), fs0, tau_alpha_from_fs(lags, fs0))


def positions(d, milestone=None):
    """Cartesian positions (N, 2) of a chain record: its current configuration, or the one
    it kept at ``milestone`` (``state@<m>_s`` / ``state@<m>_lab``)."""
    k = "" if milestone is None else f"state@{_key(milestone)}_"
    s, lab = d[f"{k}s"], d[f"{k}lab"]
    pos = np.empty_like(s)
    pos[lab] = np.mod(s, 1.0) * float(d["L"])
    return pos


def _sampler(a):
    """Keyword arguments naming the sampler of the config (the checkerboard kernel shows a
    progress bar; the event-chain sampler has none)."""
    if a.sampler == "checkerboard":
        return dict(progress=True)
    return dict(sampler=a.sampler, sampler_options=dict(a.sampler_options) or None)


def advance(a, folder, n, seeds, deadline):
    """Advance the chains of one N until each covers n_tau tau_alpha (or max_sweeps, or
    the deadline); measure at milestones. Returns the per-seed records."""
    dias = {s: sample_diameters(s, n, 2) for s in seeds}
    recs = {s: load_chain(folder, n, a.phi_eq, s) for s in seeds}
    while True:
        todo = []
        for s in seeds:
            d = recs[s]
            if d is None:
                todo.append(s)
                continue
            r = analyse(d)
            # milestones: the late-half tau_alpha once it exists, else all origins (an
            # early, ageing-biased value, used only for the first milestones)
            tau_late = r[4]
            tau = tau_late if np.isfinite(tau_late) else r[2]
            prod = float(d["sweeps"])
            for m in a.milestones:  # measure milestones reached (also after a resume)
                if np.isfinite(tau) and prod >= m * tau and _key(m) not in d["milestones"]:
                    log(f"N={n} seed={s}: milestone {m} tau_alpha (prod {prod:.3g}, "
                          f"tau {tau:.3g}): " + ("measuring" if a.phi_j else "configuration kept"))
                    cell = np.eye(2) * float(d["L"])
                    r = measure_sample(positions(d), d["D"], cell,
                                       a.phi_sj if a.gamma_sj else None, a.phi_test,
                                       a.dphi, a.dgamma, a.n_bisect) if a.phi_j else \
                        dict(phi_J=float("nan"), unjammed_at_test=None,
                             gamma_SJ_R=float("nan"), gamma_SJ_L=float("nan"))
                    r.update(sweeps=prod, tau_alpha=tau, Z=float(np.mean(d["Z"][-5:])))
                    d["milestones"][_key(m)] = r
                    # the configuration itself, so that it can be sheared later
                    d[f"state@{_key(m)}_s"], d[f"state@{_key(m)}_lab"] = d["s"], d["lab"]
                    save_chain(folder, n, a.phi_eq, s, d)
                    log(f"  {r}")
            done = (np.isfinite(tau_late) and prod >= a.n_tau * tau_late
                    and all(_key(m) in d["milestones"] for m in a.milestones))
            if not done and prod < a.max_sweeps:
                todo.append(s)
        if not todo or time.time() > deadline:
            return recs
        fresh = [s for s in todo if recs[s] is None]
        if fresh:  # growth + tuned equilibration; the chain's production starts here
            res = hard_sphere_liquids(fresh, [dias[s] for s in fresh], a.phi_eq, 2,
                                      n_sweeps=1, n_equil_sweeps=a.equil_sweeps,
                                      workers=a.workers or None, **_sampler(a))
            for s, (pos, cell, dg) in zip(fresh, res, strict=True):
                ch = dg.chain
                recs[s] = dict(D=dias[s], L=np.float64(cell[0, 0]),
                               chunk_sweeps=np.int64(a.chunk_sweeps), U=np.zeros((1, n, 2)),
                               sweeps=np.float64(0.0), Z=np.zeros(0), acc=np.zeros((0, 2)),
                               wall=np.float64(0.0), moves=np.float64(0.0),
                               grow_sweeps=np.float64(dg.n_grow_sweeps),
                               equil_sweeps=np.float64(dg.n_equil_sweeps), milestones={},
                               s=ch.s, lab=ch.lab, delta=np.float64(ch.delta), rng=ch.rng)
                save_chain(folder, n, a.phi_eq, s, recs[s])
            continue
        t0 = time.perf_counter()
        res = hard_sphere_liquids(
            todo, [dias[s] for s in todo], a.phi_eq, 2, n_sweeps=a.chunk_sweeps,
            workers=a.workers or None, **_sampler(a),
            start=[HSChain(recs[s]["s"], recs[s]["lab"], float(recs[s]["delta"]),
                           recs[s]["rng"]) for s in todo])
        wall = time.perf_counter() - t0
        if a.sampler == "ecmc":  # one chain per worker thread: a chain's share of the call
            wall /= math.ceil(len(todo) / (a.workers or os.cpu_count() or 1))
        for s, (pos, cell, dg) in zip(todo, res, strict=True):
            d, ch = recs[s], dg.chain
            assert dg.n_overlaps == 0, (n, s)
            # unwrapped displacement over the chunk (each chunk moves a particle << L/2)
            du = (ch.s - d["s"]) - np.round(ch.s - d["s"])
            d.update(U=np.concatenate([d["U"], (d["U"][-1] + du * float(d["L"]))[None]]),
                     s=ch.s, lab=ch.lab, delta=np.float64(ch.delta), rng=ch.rng,
                     sweeps=np.float64(float(d["sweeps"]) + dg.sweeps[-1]),
                     Z=np.append(d["Z"], dg.z_mean),
                     acc=np.vstack([d["acc"], [dg.accept_displacement, dg.accept_swap]]),
                     wall=np.float64(float(d["wall"]) + wall),
                     moves=np.float64(float(d["moves"]) + dg.trial_moves))
            save_chain(folder, n, a.phi_eq, s, d)
            _, fs, tau, _, tau_late, _, _ = analyse(d)
            log(f"N={n} seed={s}: {float(d['sweeps']):.3g} sweeps, F_s(last lag) "
                  f"{fs[-1]:.3f}, tau_alpha {tau:.3g} (late half {tau_late:.3g}), "
                  f"Z {dg.z_mean:.2f}, chunk {wall:.0f} s, "
                  f"{dg.trial_moves / wall:.3g} moves/s (this sample)")


TOP = dict(phi_eq=None, chains="chains", phi_test=0.885, phi_sj=0.880, dphi=2e-3,
           dgamma=2e-3, n_bisect=6, equil_sweeps=20000, hours=24.0, workers=0, size=None,
           sampler="checkerboard", sampler_options={})
SIZE = dict(n=None, seeds=None, n_tau=10.0, chunk_sweeps=500_000, max_sweeps=2e8,
            milestones=[1, 3, 10], gamma_sj=True, phi_j=True)


def chain_row(n, s, d):
    """Summary of one chain record: production, tau_alpha (three estimates), Z, rates."""
    _, _, tau, _, tau_late, _, tau0 = analyse(d)
    return dict(n=n, seed=s, sweeps=float(d["sweeps"]), tau_alpha=tau,
                tau_alpha_late=tau_late, tau_alpha_from_start=tau0,
                prod_over_tau=float(d["sweeps"]) / tau_late,
                Z=float(np.mean(d["Z"][-5:])) if len(d["Z"]) else float("nan"),
                acc_swap=float(d["acc"][-1, 1]) if len(d["acc"]) else float("nan"),
                moves_per_s=float(d["moves"]) / max(float(d["wall"]), 1e-9),
                hours=float(d["wall"]) / 3600)


def milestone_rows(n, s, d):
    """One row per measured milestone of a chain."""
    out = []
    for m, r in sorted(d["milestones"].items(), key=lambda kv: float(kv[0])):
        g = 0.5 * (r["gamma_SJ_R"] + r["gamma_SJ_L"])
        out.append(dict(n=n, seed=s, m=m, sweeps=r["sweeps"], tau_alpha=r["tau_alpha"],
                        phi_J=f"{r['phi_J']:.5f}", unjammed=r["unjammed_at_test"],
                        gamma_sj=g if np.isfinite(g) else None,
                        kept=f"state@{m}_s" in d))
    return out


def configurations(recs, phi_test):
    """Markdown: per N, the milestone configurations >= 1 tau_alpha into production and
    >= 1 tau_alpha apart (the chain's final late-half estimate): how many are unjammed at
    phi_test, with a 68% Wilson interval; and the same over all after 1 tau_alpha."""
    configs, every = {}, {}
    for (n, s), d in sorted(recs.items()):
        tau_late = analyse(d)[4]
        last = 0.0
        for r in sorted(d["milestones"].values(), key=lambda r: float(r["sweeps"])):
            sw = float(r["sweeps"])
            if not np.isfinite(tau_late) or sw < tau_late or r["unjammed_at_test"] is None:
                continue  # too early, or phi_J not measured (phi_j = false)
            every.setdefault(n, []).append((s, sw / tau_late, r))
            if sw - last >= tau_late:
                last = sw
                configs.setdefault(n, []).append((s, sw / tau_late, r))
    md = ["| N | configurations | unjammed | unjammed fraction (68% Wilson interval) "
          "| phi_J mean | phi_J std | phi_J values (seed: production/tau_alpha) |",
          "|---|---|---|---|---|---|---|"]
    for n, cs in [(n, configs[n]) for n in sorted(configs)] + \
            [(f"{n}, all after 1 tau_alpha (not independent)", every[n]) for n in sorted(every)]:
        cs = sorted(cs, key=lambda t: (t[0], t[1]))
        pj = np.array([float(r["phi_J"]) for _, _, r in cs])
        k = sum(bool(r["unjammed_at_test"]) for _, _, r in cs)
        lo, hi = wilson(k, len(cs))
        md.append(f"| {n} | {len(cs)} | {k} | {k / len(cs):.2f} [{lo:.2f}, {hi:.2f}] | "
                  f"{pj.mean():.5f} | {pj.std(ddof=1) if pj.size > 1 else float('nan'):.5f} | "
                  + ", ".join(f"{float(r['phi_J']):.5f} (s{sd}: {m:.1f})" for sd, m, r in cs)
                  + " |")
    return "\n".join(md)


def figure(recs, cfg, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    for i, ((n, s), d) in enumerate(sorted(recs.items())):
        lags, fs, _, fs_late, tau_late, fs0, _ = analyse(d)
        ax[0].semilogx(lags[1:], fs[1:], "-", color=f"C{i}", label=f"N={n} seed {s}")
        ax[0].semilogx(lags[1:len(fs_late)], fs_late[1:], "--", color=f"C{i}")
        ax[0].semilogx(lags[1:], fs0[1:], ":", color=f"C{i}")
        for r in d["milestones"].values():
            ax[1].plot(float(r["sweeps"]) / tau_late, r["phi_J"], "o", color=f"C{i}")
    ax[0].axhline(math.exp(-1), c="k", lw=0.6, ls="--")
    ax[0].set(xlabel="lag (sweeps)", ylabel=r"$F_s(2\pi/\langle D\rangle)$",
              title=f"phi_eq = {cfg['phi_eq']}: origins all (solid), late half (dashed), "
                    "start (dotted)")
    ax[1].axhline(cfg["phi_test"], c="k", lw=0.6, ls=":")
    ax[1].set(xscale="log", xlabel=r"production / $\tau_\alpha$ (final late-half estimate)",
              ylabel=r"$\phi_J$", title="jamming density vs equilibration")
    ax[0].legend(fontsize=6)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run(cfg, where):
    cfg = options(cfg, TOP, "config.toml")
    folder = where.data / cfg["chains"]
    deadline = time.time() + 3600 * cfg["hours"]
    recs = {}
    for size in cfg["size"]:
        size = options(size, SIZE, f"config.toml [[size]] n = {size.get('n')}")
        a = SimpleNamespace(**{k: v for k, v in cfg.items() if k != "size"}, **size)
        a.milestones = sorted(set(a.milestones) | {a.n_tau})
        if where.summarise_only:
            got = {s: load_chain(folder, a.n, a.phi_eq, s) for s in a.seeds}
        else:
            got = advance(a, folder, a.n, a.seeds, deadline)
        recs.update({(a.n, s): d for s, d in got.items() if d is not None})
    if not recs:
        raise SystemExit(f"no chains under {folder}")
    rows = [chain_row(n, s, d) for (n, s), d in sorted(recs.items())]
    ms = [r for (n, s), d in sorted(recs.items()) for r in milestone_rows(n, s, d)]
    fig = where.figure_dir("equilibration.png")
    figure(recs, cfg, fig)
    cols = [("n", "N"), ("seed", "seed"), ("sweeps", "production sweeps"),
            ("tau_alpha", "tau_alpha (all origins)"), ("tau_alpha_late", "tau_alpha (late half)"),
            ("tau_alpha_from_start", "tau_alpha (from start)"),
            ("prod_over_tau", "production / tau_alpha (late half)"), ("Z", "Z"),
            ("acc_swap", "swap acc."), ("moves_per_s", "moves/s"), ("hours", "hours")]
    mcols = [("n", "N"), ("seed", "seed"), ("m", "milestone m (tau_alpha)"),
             ("sweeps", "sweeps"), ("tau_alpha", "tau_alpha then"), ("phi_J", "phi_J"),
             ("unjammed", f"unjammed at {cfg['phi_test']}"),
             ("gamma_sj", f"Gamma_SJ at {cfg['phi_sj']} (mean of R, L)"),
             ("kept", "configuration kept")]
    md = ["Chains:", "", md_table(rows, cols), "",
          "Milestones (measured when the production reached m tau_alpha, in the estimate of "
          "that moment):", "", md_table(ms, mcols), "",
          f"Configurations after >= 1 tau_alpha, each >= 1 tau_alpha after the previous one "
          f"counted (final late-half estimate), unjammed at phi = {cfg['phi_test']} "
          f"(phi_J > {cfg['phi_test']}):", "", configurations(recs, cfg["phi_test"]), "",
          f"![F_s and phi_J]({fig.relative_to(where.out)})"]
    return Page("\n".join(md), dict(chains=rows, milestones=ms), [fig])
