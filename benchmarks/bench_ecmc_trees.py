"""Event-chain sampler on the N = 4096 power chains: checkouts side by side.

    python benchmarks/bench_ecmc_trees.py --trees A=/path/a B=/path/b [--sweeps 2000]
        [--seeds 200 201 202 203] [--repeats 2]

Each tree continues the chain data/chains_ecmc/n4096_phi0.86_s<seed>.npz (2D,
phi_eq = 0.86; copied once at the start) for --sweeps nominal sweeps (a whole number of event chains plus swaps, the
same cycles in every tree) in its own process on one thread, after a short warm-up call
(numba's compile or cache load). The trees alternate (A B A B ...) for --repeats rounds, so
the host's load falls on both alike. Reported per tree and chain: the cell grid's margin
a - sigma_max (<D>), kernel moves per nominal sweep (chain steps + swap trials, / N), CPU
seconds of the timed call (median of the rounds) and the ratio to the first tree. The moves
counted differ between trees only where their flight caps differ; equal positions at the
end say the trees made the same chain. Writes results/ecmc_trees.json and .md.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, HERE)
from bench_curve import run_worker  # noqa: E402

WORKER = r"""
import json, math, os, time
import numpy as np
import jaxcomposite
assert os.path.dirname(os.path.dirname(jaxcomposite.__file__)) == {tree!r}, jaxcomposite.__file__
from jaxcomposite.prepare import hard_sphere_liquids
from jaxcomposite.prepare._hs_types import HSChain
d = np.load({npz!r}, allow_pickle=False)
start = [HSChain(d["s"], d["lab"], float(d["delta"]), d["rng"])]
kw = dict(workers=1, sampler="ecmc", start=start)
hard_sphere_liquids([{seed}], [d["D"]], 0.86, 2, n_sweeps=20, **kw)  # compile / cache load
c0 = time.process_time()
pos, cell, dg = hard_sphere_liquids([{seed}], [d["D"]], 0.86, 2, n_sweeps={sweeps}, **kw)[0]
cpu = time.process_time() - c0
L = float(d["L"]); sig = float(d["D"].max()) / L; nc = math.floor(1.0 / sig / (1 + 1e-9))
json.dump(dict(cpu_s=cpu, moves=int(dg.trial_moves), n=len(d["D"]),
               margin=(1.0 / nc - sig) * L, end=np.asarray(dg.chain.s).ravel()[:64].tolist()),
          open({dst!r}, "w"))
"""


def run_tree(path, seed, sweeps, dst):
    npz = os.path.join(os.path.dirname(dst), f"ecmc_start_s{seed}.npz")
    code = WORKER.format(tree=os.path.realpath(path), npz=npz, seed=seed, sweeps=sweeps,
                         dst=dst)
    return run_worker(code, path, dst)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trees", nargs="+", required=True, metavar="NAME=PATH")
    ap.add_argument("--sweeps", type=int, default=2000)
    ap.add_argument("--seeds", type=int, nargs="+", default=[200, 201, 202, 203])
    ap.add_argument("--repeats", type=int, default=2)
    a = ap.parse_args(argv)
    trees = [t.split("=", 1) for t in a.trees]
    if any(len(t) != 2 or not os.path.isdir(t[1]) for t in trees):
        ap.error("--trees: each must be NAME=PATH to a checkout")
    if a.sweeps < 1 or a.repeats < 1:
        ap.error("--sweeps and --repeats: must be >= 1")
    tmp = os.path.join(HERE, "results", "work")
    os.makedirs(tmp, exist_ok=True)
    for seed in a.seeds:  # one start per chain for every tree and round (a chain may be running)
        shutil.copyfile(os.path.join(ROOT, "data", "chains_ecmc", f"n4096_phi0.86_s{seed}.npz"),
                        os.path.join(tmp, f"ecmc_start_s{seed}.npz"))
    runs, loads = {}, []
    for r in range(a.repeats):
        for seed in a.seeds:
            for name, path in trees:
                loads.append(os.getloadavg()[0])
                rec = run_tree(path, seed, a.sweeps, os.path.join(tmp, f"ecmc_{name}.json"))
                runs.setdefault((seed, name), []).append(rec)
                print(f"round {r} seed {seed} {name}: {rec['cpu_s']:.2f} CPU s, "
                      f"{rec['moves']:.3g} moves", file=sys.stderr, flush=True)
    rows = []
    for seed in a.seeds:
        first = None
        for name, path in trees:
            recs = runs[(seed, name)]
            cpu = float(np.median([x["cpu_s"] for x in recs]))
            row = dict(seed=seed, tree=name, path=path, margin=recs[0]["margin"],
                       moves_per_sweep=recs[0]["moves"] / recs[0]["n"] / a.sweeps,
                       cpu_s=cpu, cpu_s_all=[x["cpu_s"] for x in recs],
                       same_chain_as_first=None if first is None else bool(np.allclose(
                           recs[0]["end"], first["end"], rtol=0, atol=1e-9)),
                       end=recs[0]["end"])
            first = first or row
            row["speedup"] = first["cpu_s"] / cpu
            rows.append(row)
    meta = dict(command="python benchmarks/bench_ecmc_trees.py " + " ".join(sys.argv[1:]),
                sweeps=a.sweeps, repeats=a.repeats, load_min=min(loads), load_max=max(loads),
                date=time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()))
    with open(os.path.join(HERE, "results", "ecmc_trees.json"), "w") as f:
        json.dump(dict(meta, rows=[{k: v for k, v in r.items() if k != "end"} for r in rows]),
                  f, indent=1)
    md = [f"# Event-chain sampler, 2D N = 4096, phi_eq = 0.86: {a.sweeps} nominal sweeps per "
          "chain, checkouts side by side", "",
          f"Command: `{meta['command']}` ({meta['date']}; host load {meta['load_min']:.1f}-"
          f"{meta['load_max']:.1f}: the trees alternate, so both see it). CPU seconds of the "
          "timed call (one thread), median of the rounds; moves = chain steps + swap trials.",
          "", "| chain | a - sigma_max (<D>) | tree | moves / nominal sweep | CPU s (median) | "
          "all rounds | speedup | same chain as the first tree |",
          "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        same = "-" if r["same_chain_as_first"] is None else (
            "yes" if r["same_chain_as_first"] else "no (round-off grows chaotically)")
        md.append(f"| s{r['seed']} | {r['margin']:.2g} | {r['tree']} | "
                  f"{r['moves_per_sweep']:.3g} | {r['cpu_s']:.2f} | "
                  + ", ".join(f"{x:.2f}" for x in r["cpu_s_all"])
                  + f" | {r['speedup']:.2f}x | {same} |")
    with open(os.path.join(HERE, "results", "ecmc_trees.md"), "w") as f:
        f.write("\n".join(md) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    main()
