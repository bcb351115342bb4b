"""Cost of one host Newton step on a real curve segment: checkouts side by side.

    python benchmarks/bench_newton_step.py --trees A=/path/a B=/path/b [--n 1024]
        [--packing s0m3] [--kappa 1e-07] [--strain-max 0.004] [--repeats 3]

Each tree runs :func:`jaxcomposite.protocols.shear_curve_host` (its defaults) from the state
the committed result file data/state_point/n<N>/<packing>.h5 saved at strain 0, to
--strain-max, twice in one process (one core: OMP / XLA threads 1, compile cache off): the
first call compiles, the second is timed (CPU seconds of the process). The trees alternate
(A B A B ...) for --repeats rounds, so the host's load falls on both alike. Reported per
tree: the median CPU seconds of the timed call, Newton steps, factorisations, evaluations,
CPU ms per Newton step, and the ratio to the first tree. Equal counts say the trees took
the same path. Writes results/newton_step.json and results/newton_step.md.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
from bench_curve import KEY, result_file, run_worker  # noqa: E402

WORKER = r"""
import json, os, sys, time
sys.path.insert(0, {here!r})
import jaxcomposite
assert os.path.dirname(os.path.dirname(jaxcomposite.__file__)) == {tree!r}, jaxcomposite.__file__
from _curve_worker import load_start
from jaxcomposite.protocols import shear_curve_host
st, d = load_start({h5!r}, {key!r})
out = []
for _ in range(2):
    c0 = time.process_time()
    c, _, _, stats = shear_curve_host(st, direction=d, strain_max={gmax}, return_stats=True)
    out.append(dict(stats, cpu_s=time.process_time() - c0))
json.dump(out, open({dst!r}, "w"))
"""


def run_tree(path, h5, key, gmax, dst):
    code = WORKER.format(here=HERE, h5=h5, key=key, gmax=gmax, dst=dst,
                         tree=os.path.realpath(path))
    return run_worker(code, path, dst)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trees", nargs="+", required=True, metavar="NAME=PATH")
    ap.add_argument("--n", type=int, default=1024)
    ap.add_argument("--packing", default="s0m3")
    ap.add_argument("--kappa", default="1e-07")
    ap.add_argument("--strain-max", type=float, default=0.004)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args(argv)
    trees = [t.split("=", 1) for t in a.trees]
    if any(len(t) != 2 or not os.path.isdir(t[1]) for t in trees):
        ap.error("--trees: each must be NAME=PATH to a checkout")
    h5 = result_file(a.n, a.packing)
    key = KEY.format(seed=int(a.packing[1:].split("m")[0]), k=a.kappa)
    runs = {name: [] for name, _ in trees}
    loads = []
    tmp = os.path.join(HERE, "results", "work")
    os.makedirs(tmp, exist_ok=True)
    for r in range(a.repeats):
        for name, path in trees:
            loads.append(os.getloadavg()[0])
            rec = run_tree(path, h5, key, a.strain_max, os.path.join(tmp, f"ns_{name}.json"))
            runs[name].append(rec)
            t = rec[1]
            print(f"round {r} {name}: {t['cpu_s']:.2f} CPU s, {t['newton_steps']} Newton, "
                  f"compile call {rec[0]['cpu_s']:.1f} s", file=sys.stderr, flush=True)
    rows, first = [], None
    for name, path in trees:
        timed = [rec[1] for rec in runs[name]]
        cpu = float(np.median([t["cpu_s"] for t in timed]))
        t = timed[0]
        row = dict(tree=name, path=path, cpu_s=cpu, cpu_s_all=[x["cpu_s"] for x in timed],
                   first_call_cpu_s=float(np.median([rec[0]["cpu_s"] for rec in runs[name]])),
                   newton_steps=t["newton_steps"], factorisations=t["factorisations"],
                   evaluations=t["evaluations"], points=t["points"],
                   ms_per_newton=1e3 * cpu / max(t["newton_steps"], 1))
        first = first or row
        row["speedup"] = first["cpu_s"] / cpu
        rows.append(row)
    meta = dict(command="python benchmarks/bench_newton_step.py " + " ".join(sys.argv[1:]),
                n=a.n, packing=a.packing, kappa=a.kappa, strain_max=a.strain_max,
                repeats=a.repeats, load_min=min(loads), load_max=max(loads),
                date=time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()))
    with open(os.path.join(HERE, "results", "newton_step.json"), "w") as f:
        json.dump(dict(meta, rows=rows), f, indent=1)
    md = [f"# One host Newton step: {a.n} particles, packing {a.packing}, kappa_m {a.kappa}, "
          f"strain 0 -> {a.strain_max}", "",
          f"Command: `{meta['command']}` ({meta['date']}; host load {meta['load_min']:.1f}-"
          f"{meta['load_max']:.1f}: the trees alternate, so both see it). Timed: the second "
          "call in the process (compiled), median of the rounds, CPU seconds.", "",
          "| tree | CPU s (median) | all rounds | first call (compiles) | Newton steps | "
          "factorisations | evaluations | points | CPU ms / Newton step | speedup |",
          "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        md.append(f"| {r['tree']} | {r['cpu_s']:.2f} | "
                  + ", ".join(f"{x:.2f}" for x in r["cpu_s_all"])
                  + f" | {r['first_call_cpu_s']:.1f} | {r['newton_steps']} | "
                    f"{r['factorisations']} | {r['evaluations']} | {r['points']} | "
                    f"{r['ms_per_newton']:.2f} | {r['speedup']:.2f}x |")
    with open(os.path.join(HERE, "results", "newton_step.md"), "w") as f:
        f.write("\n".join(md) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    main()
