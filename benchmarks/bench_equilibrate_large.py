"""Wall seconds per tau_alpha at the large sizes, event-chain + swap sampler (``new``) and
the checkerboard kernel (``old``): 2D N = 4096 at phi_eq = 0.86, 3D N = 2000 (the paper's
size) at phi_eq = 0.643.

No equilibrated chain of these sizes exists, so ``new`` grows its own liquid (the package's
growth, then ``--equil`` sweeps) and runs production in records of ``--record`` sweeps until
``--hours`` have passed; tau_alpha is read from the late half of the production (F_s(k =
2 pi/<D>) = 1/e, centre of mass removed, averaged over all time origins of that half: the
late-half estimate of the equilibration reproduction), and from the whole production.
``old`` then continues the same chain for ``--old-sweeps`` sweeps (one time origin): its
rate, and tau_alpha if F_s falls below 1/e within the run, else the lower bound
tau_alpha > old sweeps with F_s at the end (the checkerboard kernel needs hours per
tau_alpha here). Where tau_alpha is out of reach of either run, the two are also compared
at equal decorrelation: the CPU seconds each needs for F_s to fall to the lowest level
both reach. One chain on one thread each: CPU seconds (``time.thread_time``) are what
a free core gives; wall seconds depend on the load, recorded.

The production is checkpointed to results/work/eq_large_<case>.npz after every ~60 s, and a
run with the same case continues it (the records and the random stream resume exactly).

Usage: python benchmarks/bench_equilibrate_large.py --case 2d4096|3d2000 [--hours 0.75]
       [--record 2000] [--equil 2000] [--old-sweeps 3e5] [--seed 0]
Writes benchmarks/results/equilibrate_large_<case>.{json,md}.
"""

from __future__ import annotations

import argparse
import math
import os
import time

import numpy as np

from _common import RESULTS, log, md_table, write_results
from bench_equilibrate_speed import DELTA, NEW, fs_all_origins
from jaxcomposite.prepare import _hs_fast as hf
from jaxcomposite.prepare import (HSChain, count_overlaps, hard_sphere_liquid,
                                  sample_diameters, tau_alpha_from_fs)

CASES = {"2d4096": dict(n=4096, d=2, phi=0.86), "3d2000": dict(n=2000, d=3, phi=0.643),
         "2d256": dict(n=256, d=2, phi=0.86)}  # 2d256: a quick check of the script
WORK = RESULTS / "work"


def _ckpt(case):
    return WORK / f"eq_large_{case}.npz"


def start(case, seed, equil):
    """(D, L, Work, records dict): the checkpoint if one exists, else a grown liquid."""
    c = CASES[case]
    o = hf.check_options(dict(NEW))
    if _ckpt(case).exists():
        z = np.load(_ckpt(case), allow_pickle=True)  # this script's own checkpoint
        D, L = z["D"], float(z["L"])
        w = hf.Work(z["s"], D[z["lab"]], z["lab"], D, L, z["rng"])
        rec = dict(U=list(z["U"]), sweeps=list(z["sweeps"]), moves=int(z["moves"]),
                   cpu=float(z["cpu"]), wall=float(z["wall"]), grow=z["grow"].item())
        w.u[:] = z["U"][-1] / L
        log(f"{case}: resumed at {rec['sweeps'][-1]:.3g} sweeps")
        return D, L, w, o, rec
    D = sample_diameters(seed, c["n"], c["d"])
    t0, c0 = time.perf_counter(), time.process_time()
    _, cell, dg = hard_sphere_liquid(seed, D, c["phi"], c["d"], n_sweeps=100,
                                     n_equil_sweeps=equil, sampler="ecmc", workers=1)
    L = float(cell[0, 0])
    ch = dg.chain
    w = hf.Work(ch.s, D[ch.lab], ch.lab, D, L, ch.rng)
    grow = dict(grow_sweeps=float(dg.n_grow_sweeps), equil_sweeps=float(dg.n_equil_sweeps),
                wall=time.perf_counter() - t0, cpu=time.process_time() - c0, Z=dg.z_mean)
    log(f"{case}: grown in {grow['wall']:.0f} s ({grow['grow_sweeps']:.3g} sweeps)")
    return D, L, w, o, dict(U=[np.zeros((c["n"], c["d"]), np.float32)], sweeps=[0.0],
                            moves=0, cpu=0.0, wall=0.0, grow=grow)


def save(case, D, L, w, rec):
    WORK.mkdir(parents=True, exist_ok=True)
    tmp = str(_ckpt(case)) + ".tmp.npz"
    np.savez(tmp, D=D, L=L, s=w.s, lab=w.lab, rng=w.rng, U=np.array(rec["U"]),
             sweeps=np.array(rec["sweeps"]), moves=rec["moves"], cpu=rec["cpu"],
             wall=rec["wall"], grow=np.array(rec["grow"], dtype=object))
    os.replace(tmp, _ckpt(case))


def produce(case, D, L, w, o, rec, hours, record):
    """Production records until ``hours`` of this call have passed."""
    n = len(D)
    blk = hf.cycles_for(record, n, o)
    t_end, t_save = time.time() + 3600 * hours, time.time() + 60
    while time.time() < t_end:
        t0, c0, m0 = time.perf_counter(), time.thread_time(), w.moves()
        w.advance(blk, o, DELTA)
        rec["wall"] += time.perf_counter() - t0
        rec["cpu"] += time.thread_time() - c0
        rec["moves"] += w.moves() - m0
        rec["U"].append((w.u * L).astype(np.float32))
        rec["sweeps"].append(rec["sweeps"][-1] + (w.moves() - m0) / n)
        if time.time() > t_save:
            save(case, D, L, w, rec)
            t_save = time.time() + 60
            log(f"{case}: {rec['sweeps'][-1]:.3g} sweeps, {len(rec['U'])} records")
    save(case, D, L, w, rec)


def old_run(case, D, L, w, seed, sweeps):
    c = CASES[case]
    ch = HSChain(w.s.copy(), w.lab.astype(np.int32), DELTA, w.rng.copy())
    c0 = time.process_time()
    pos, cell, dg = hard_sphere_liquid(seed, D, c["phi"], c["d"], n_sweeps=int(sweeps),
                                       start=[ch], workers=1)
    assert dg.n_overlaps == 0 and count_overlaps(pos, D, cell) == 0
    cpu = time.process_time() - c0
    tau = dg.tau_alpha_sweeps
    return dict(moves_per_s=dg.moves_per_second, moves_per_cpu_s=dg.moves_per_cpu_second,
                sweeps_run=float(sweeps), tau=tau, fs_end=float(dg.fs[-1]),
                lower_bound=bool(math.isnan(tau)), cpu_total=cpu,
                fs_t=np.asarray(dg.sweeps).tolist(), fs=np.asarray(dg.fs).tolist())


def first_below(t, fs, level):
    """The first time F_s(t) falls to ``level`` (linear between records); nan if never."""
    t, fs = np.asarray(t, float), np.asarray(fs, float)
    k = np.nonzero(fs <= level)[0]
    if not k.size or k[0] == 0:
        return float("nan") if not k.size else float(t[0])
    i = k[0]
    return float(t[i - 1] + (t[i] - t[i - 1]) * (fs[i - 1] - level) / (fs[i - 1] - fs[i]))


def equal_decorrelation(new, old, n):
    """Where tau_alpha is out of reach: the lowest F_s level both runs reach (new: late
    half, all origins; old: one origin), the sweeps each needs to fall to it and the CPU
    seconds that makes (sweeps x N / moves per CPU second)."""
    level = max(min(new["fs"]), min(old["fs"]))
    out = dict(level=level)
    for name, r in (("new", new), ("old", old)):
        sw = first_below(r["fs_t"], r["fs"], level)
        out[name] = dict(sweeps=sw, cpu_s=sw * n / r["moves_per_cpu_s"])
    out["ratio_cpu"] = out["old"]["cpu_s"] / out["new"]["cpu_s"]
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", choices=sorted(CASES), required=True)
    ap.add_argument("--hours", type=float, default=0.75)
    ap.add_argument("--record", type=float, default=2000.0)
    ap.add_argument("--equil", type=int, default=2000)
    ap.add_argument("--old-sweeps", type=float, default=3e5)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    c = CASES[a.case]
    D, L, w, o, rec = start(a.case, a.seed, a.equil)
    produce(a.case, D, L, w, o, rec, a.hours, a.record)
    assert count_overlaps(w.positions(), D, np.eye(c["d"]) * L) == 0
    U, sw = np.array(rec["U"], np.float64), np.array(rec["sweeps"])
    kvec = 2 * np.pi / D.mean()
    h = len(U) // 2
    t_all, f_all = fs_all_origins(U, sw, kvec)
    t_late, f_late = fs_all_origins(U[h:], sw[h:] - sw[h], kvec)
    new = dict(moves_per_s=rec["moves"] / rec["wall"], moves_per_cpu_s=rec["moves"] / rec["cpu"],
               run_sweeps=float(sw[-1]), tau_late=tau_alpha_from_fs(t_late, f_late),
               tau_all=tau_alpha_from_fs(t_all, f_all), fs_late_end=float(f_late[-1]),
               grow=rec["grow"], fs_t=t_late.tolist(), fs=f_late.tolist())
    log(f"{a.case}: old kernel, {a.old_sweeps:g} sweeps")
    old = old_run(a.case, D, L, w, a.seed, a.old_sweeps)
    n = c["n"]
    for r, tau in ((new, new["tau_late"]), (old, old["tau"] if not old["lower_bound"]
                                            else old["sweeps_run"])):
        r["sweeps_per_tau"] = tau
        r["wall_s_per_tau"] = tau * n / r["moves_per_s"]
        r["cpu_s_per_tau"] = tau * n / r["moves_per_cpu_s"]
    bound = ">= " if old["lower_bound"] else ""
    rows = [dict(sampler="old", **{k: old[k] for k in ("moves_per_s", "moves_per_cpu_s",
                                                       "sweeps_per_tau", "wall_s_per_tau",
                                                       "cpu_s_per_tau")}),
            dict(sampler="new", **{k: new[k] for k in ("moves_per_s", "moves_per_cpu_s",
                                                       "sweeps_per_tau", "wall_s_per_tau",
                                                       "cpu_s_per_tau")})]
    ratio = old["cpu_s_per_tau"] / new["cpu_s_per_tau"]
    eq = equal_decorrelation(new, old, n)
    md = "\n".join([
        f"# Seconds per tau_alpha, {c['d']}D N = {n}, phi_eq = {c['phi']}: event chains + "
        "swaps (new) vs the checkerboard kernel (old)", "",
        f"Command: `python benchmarks/bench_equilibrate_large.py --case {a.case} "
        f"--old-sweeps {a.old_sweeps:g}` (resumed with `--hours` until "
        f"{new['run_sweeps']:.3g} production sweeps of new; {os.cpu_count()} shared cores, "
        f"load {os.getloadavg()[0]:.1f} at the end). Seed {a.seed}; new grew its liquid in "
        f"{new['grow']['grow_sweeps']:.3g} sweeps ({new['grow']['wall']:.0f} s) and "
        f"equilibrated {new['grow']['equil_sweeps']:.3g} sweeps before production.", "",
        md_table(rows, [("sampler", "sampler"), ("moves_per_s", "moves/s (wall)"),
                        ("moves_per_cpu_s", "moves/CPU s"),
                        ("sweeps_per_tau", "sweeps / tau_alpha"),
                        ("wall_s_per_tau", "wall s / tau_alpha"),
                        ("cpu_s_per_tau", "CPU s / tau_alpha")]), "",
        f"- new: tau_alpha {new['tau_late']:.3g} sweeps from the late half (all origins), "
        f"{new['tau_all']:.3g} from the whole production (ageing shows as late > whole); "
        f"F_s at the end of the late half {new['fs_late_end']:.3f}.",
        f"- old: {old['sweeps_run']:.3g} sweeps from new's final state, F_s at the end "
        f"{old['fs_end']:.3f}; tau_alpha "
        + (f"> {old['sweeps_run']:.3g} sweeps (a lower bound: the old/new ratio below is "
           "one too)" if old["lower_bound"] else f"{old['tau']:.3g} sweeps") + ".",
        f"- old / new, CPU seconds per tau_alpha: {bound}{ratio:.3g}.",
        f"- equal decorrelation (the lowest F_s both runs reach, {eq['level']:.3f}): new "
        f"{eq['new']['sweeps']:.3g} sweeps ({eq['new']['cpu_s']:.3g} CPU s), old "
        f"{eq['old']['sweeps']:.3g} sweeps ({eq['old']['cpu_s']:.3g} CPU s); old / new "
        f"{eq['ratio_cpu']:.3g} (old from one time origin, new averaged over the late "
        "half's).", ""])
    write_results(f"equilibrate_large_{a.case}", dict(case=a.case, n=n, dim=c["d"],
                                                      phi_eq=c["phi"], seed=a.seed, old=old,
                                                      new=new, ratio_cpu=ratio,
                                                      ratio_is_lower_bound=old["lower_bound"],
                                                      equal_decorrelation=eq),
                  md, False)


if __name__ == "__main__":
    main()
