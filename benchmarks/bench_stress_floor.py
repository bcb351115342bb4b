"""Jammed-at-rest kappa_m = 0 curves: the event test on |tau| alone vs max(|tau|, stress_floor p).

    python benchmarks/bench_stress_floor.py [--packings s110m3.2 s111m2 s102m4.5]
        [--strain-max 0.0012] [--floor 0.1]

A packing jammed after compression carries a residual shear stress. Where that stress
unloads (tau -> 0 while p stays finite) the host schedule, judging changes of tau against
|tau| (:meth:`jaxcomposite.protocols.Schedule.surprise`), reads every small rearrangement
as an event and halves its steps: the power runs' packing s110m3.2 (p = 8.6e-8,
tau = -2.9e-9 at Gamma = 0) needs ~1500 points to Gamma = 1.2e-3 and creeps on at
dGamma ~ 1e-7. ``Schedule.stress_floor`` judges them against max(|tau|, stress_floor p)
instead. Each packing (2D N = 1024, phi_eq = 0.86 -> phi = 0.885, kappa_m = 0, R: the
start state saved at Gamma = 0 in data/power/n1024/<tag>.h5, or, where that file is not
committed, the packing compressed from its liquid in data/liquids_ecmc as the power runs
do) is sheared with the power runs' schedule to --strain-max with stress_floor = 0, the
floor, and 0 again, in one process (one core; the first call also compiles, so the CPU
seconds are those of the repeat and of the floor; the two floor-0 runs must agree).
Reported: points, Newton steps, factorisations, CPU seconds, the smallest step, p and
tau at the end, and the largest difference of tau between the two rules on the common
strains both recorded, relative to max |tau|. Writes results/stress_floor.json and .md.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, HERE)
from bench_curve import run_worker  # noqa: E402

WORKER = r"""
import json, os, sys, time, tomllib
import numpy as np
sys.path.insert(0, {here!r}); sys.path.insert(0, {repro!r})
from _curve_worker import load_start
from jaxcomposite import scan
from jaxcomposite.protocols import shear_curve_host
cfg = tomllib.load(open({cfg!r}, "rb"))
sch = scan.host_schedule(scan.check_spec(dict(cfg["scan"], curve="host")))
try:
    st, d = load_start({h5!r}, {key!r})
except (OSError, KeyError):  # not committed: the packing as the power runs prepare it
    st = None
if st is None:
    import tempfile
    from _lib import state_point as sp
    rec = sp._kept_liquid({liquid!r})
    s = next(x for x in cfg["set"] if x["name"] == "n1024")
    spec = sp._spec(cfg, dict(s, scan={{}}), {seed}, dict(production_sweeps=1))
    unit = next(scan.units(scan.check_spec(spec)))
    liquid = (sp.positions(rec), np.asarray(rec["D"]), np.eye(2) * float(rec["L"]))
    packing = scan.cached_packing(tempfile.mkdtemp(), unit.prep_key, unit.prep,
                                  hard_sphere=liquid)
    from jaxcomposite.prepare import cure
    st, d = cure(packing, 0.0), 1
out = []
for floor in (0.0, {floor}, 0.0):
    c0 = time.process_time()
    c, _, _, stats = shear_curve_host(st, direction=d, schedule=sch._replace(
        stress_floor=floor), strain_max={gmax}, save_at=(), return_stats=True)
    s, tau, p = np.abs(c["strain"]), d * np.asarray(c["tau"]), np.asarray(c["pressure"])
    out.append(dict(floor=floor, cpu_s=time.process_time() - c0, points=int(len(s)),
                    newton=int(stats["newton_steps"]), fact=int(stats["factorisations"]),
                    min_step=float(np.min(np.diff(s)[1:])), p_end=float(p[-1]),
                    tau_start=float(tau[0]), tau_end=float(tau[-1]), p_start=float(p[0]),
                    strain=s.tolist(), tau=tau.tolist()))
json.dump(out, open({dst!r}, "w"))
"""

KEY = "runs/phieq0.86_phi0.885_eps0_gprep0_train0x0_post0/s{seed}/k0/R"


def run_packing(tag, gmax, floor, dst):
    seed = int(tag[1:].partition("m")[0])
    code = WORKER.format(
        here=HERE, repro=os.path.join(ROOT, "reproductions"),
        cfg=os.path.join(ROOT, "reproductions", "power_runs", "config.toml"),
        h5=os.path.join(ROOT, "data", "power", "n1024", f"{tag}.h5"),
        liquid=os.path.join(ROOT, "data", "liquids_ecmc", f"n1024_phieq0.86_{tag}.npz"),
        key=KEY.format(seed=seed), seed=seed, gmax=gmax, floor=floor, dst=dst)
    return run_worker(code, ROOT, dst)


def tau_difference(a, b):
    """Largest |tau_a - tau_b| on the strains both recorded, over max |tau_a|."""
    import numpy as np

    sa, sb = np.round(np.asarray(a["strain"]), 12), np.round(np.asarray(b["strain"]), 12)
    _, ia, ib = np.intersect1d(sa, sb, return_indices=True)
    ta, tb = np.asarray(a["tau"])[ia], np.asarray(b["tau"])[ib]
    return float(np.max(np.abs(ta - tb)) / max(float(np.max(np.abs(ta))), 1e-300))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--packings", nargs="+", default=["s110m3.2", "s111m2", "s102m4.5"])
    ap.add_argument("--strain-max", type=float, default=0.0012)
    ap.add_argument("--floor", type=float, default=0.1)
    ap.add_argument("--out", default=os.path.join(HERE, "results"))
    a = ap.parse_args(argv)
    if not 0 < a.strain_max <= 0.04:
        raise SystemExit(f"--strain-max: must lie in (0, 0.04], got {a.strain_max}")
    if not 0 < a.floor <= 1:
        raise SystemExit(f"--floor: must lie in (0, 1], got {a.floor}")
    os.makedirs(os.path.join(a.out, "work"), exist_ok=True)
    rows = []
    for tag in a.packings:
        t0 = time.time()
        off, on, off2 = run_packing(tag, a.strain_max, a.floor,
                                    os.path.join(a.out, "work", f"stress_floor_{tag}.json"))
        same = off["strain"] == off2["strain"] and off["tau"] == off2["tau"]
        for r in (off2, on):
            rows.append(dict({k: v for k, v in r.items() if k not in ("strain", "tau")},
                             packing=tag, repeat_identical=same,
                             tau_diff=tau_difference(off2, on) if r is on else None))
        print(f"{tag}: {time.time() - t0:.0f} s", file=sys.stderr)
    write(rows, a)


def write(rows, a):
    head = ("| packing | stress_floor | p, tau at Gamma = 0 | points | smallest step | "
            "Newton steps | factorisations | CPU s | p, tau at the end | "
            "tau vs floor 0 (common strains) |\n|---|---|---|---|---|---|---|---|---|---|")
    lines = [f"| {r['packing']} | {r['floor']:g} | {r['p_start']:.2e}, {r['tau_start']:.2e} "
             f"| {r['points']} | {r['min_step']:.1e} | {r['newton']} | {r['fact']} | "
             f"{r['cpu_s']:.1f} | {r['p_end']:.2e}, {r['tau_end']:.2e} | "
             + ("-" if r["tau_diff"] is None else f"{r['tau_diff']:.1e}") + " |"
             for r in rows]
    md = ("# Jammed-at-rest kappa_m = 0 curves: events judged against max(|tau|, "
          "stress_floor p)\n\n"
          f"Command: `python benchmarks/bench_stress_floor.py --packings "
          f"{' '.join(a.packings)} --strain-max {a.strain_max:g} --floor {a.floor:g}` "
          "(2D N = 1024 power-run packings jammed at Gamma = 0, kappa_m = 0, R, the power "
          "runs' schedule; one core per process, CPU seconds on a shared host: upper "
          "bounds, the counts are exact; tau along the shear). The repeat of the floor-0 "
          f"run was identical: {all(r['repeat_identical'] for r in rows)}.\n\n"
          + head + "\n" + "\n".join(lines) + "\n")
    with open(os.path.join(a.out, "stress_floor.json"), "w") as f:
        json.dump(rows, f, indent=1)
    with open(os.path.join(a.out, "stress_floor.md"), "w") as f:
        f.write(md)
    print(md)


if __name__ == "__main__":
    main()
