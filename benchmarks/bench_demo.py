"""Wall time of the demo scan (``jaxcomposite demo``'s embedded spec) per Newton stage.

    python benchmarks/bench_demo.py [--solvers lm line] [--work DIR]

Runs ``run_scan(DEMO_SPEC)`` once per solver, all solvers at the same time in separate
processes (one core each on the 2-core host, so the ratio is measured side by side):
``lm`` is the demo's own setting (damped Newton, no tangent predictor), ``line`` the
package default (line-search Newton, predictor on). Wall times include the hard-sphere
preparation and compilation. A solver whose ``DIR/<solver>/results.h5`` is complete and
whose ``wall.json`` exists is not rerun. Writes benchmarks/results/demo.{md,json}.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))
sys.path.insert(0, HERE)

SOLVERS = {"lm": dict(newton="lm", predict=False), "line": dict(newton="line", predict=True)}


def worker(solver: str, work: str) -> None:
    import jax

    jax.config.update("jax_enable_x64", True)
    from jaxcomposite.scan import DEMO_SPEC, run_scan

    out = os.path.join(work, solver, "results.h5")
    os.makedirs(os.path.dirname(out), exist_ok=True)
    t0 = time.perf_counter()
    run_scan(dict(DEMO_SPEC, **SOLVERS[solver]), out, progress=True)
    with open(os.path.join(work, solver, "wall.json"), "w") as f:
        json.dump(dict(wall_s=time.perf_counter() - t0, load=os.getloadavg()[0]), f)


def summary(solver: str, work: str) -> dict:
    from jaxcomposite import io

    d = os.path.join(work, solver)
    with open(os.path.join(d, "wall.json")) as f:
        w = json.load(f)
    runs = list(io.iter_runs(os.path.join(d, "results.h5")))
    curves = {k: {n: np.asarray(v, float) for n, v in c.items()} for k, _, c in runs}
    return dict(solver=solver, **SOLVERS[solver], wall_s=w["wall_s"], curves=len(runs),
                points=int(sum(len(c["tau"]) for c in curves.values())),
                unconverged=int(sum(a["n_unconverged"] for _, a, _ in runs)),
                tau_end={k: float(c["tau"][-1]) for k, c in curves.items()})


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--solvers", nargs="+", default=["lm", "line"], choices=sorted(SOLVERS))
    ap.add_argument("--work", default=os.path.join(HERE, "results", "work", "demo"))
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.worker:
        return worker(a.worker, a.work)
    env = dict(os.environ, JAX_ENABLE_X64="1")
    procs = []
    for s in a.solvers:
        if os.path.exists(os.path.join(a.work, s, "wall.json")):
            print(f"{s}: reusing {a.work}/{s}", file=sys.stderr)
            continue
        procs.append(subprocess.Popen([sys.executable, __file__, "--worker", s,
                                       "--work", a.work], env=env))
    if any(p.wait() for p in procs):
        raise SystemExit("a worker failed")
    from _common import md_table, write_results

    rows = [summary(s, a.work) for s in a.solvers]
    ref = rows[0]
    for r in rows:
        r["speedup_vs_" + a.solvers[-1]] = rows[-1]["wall_s"] / r["wall_s"]
        common = sorted(set(r["tau_end"]) & set(ref["tau_end"]))
        r["same_end_vs_" + ref["solver"]] = sum(
            abs(r["tau_end"][k] - ref["tau_end"][k]) <= 1e-9 * abs(ref["tau_end"][k])
            for k in common)
    cols = [("solver", "Newton stage"), ("predict", "predictor"), ("wall_s", "wall s"),
            ("speedup_vs_" + a.solvers[-1], f"speed-up vs {a.solvers[-1]}"),
            ("curves", "curves"), ("points", "points"), ("unconverged", "unconverged steps"),
            ("same_end_vs_" + ref["solver"], f"curves ending at {ref['solver']}'s tau (1e-9)")]
    md = ("# Demo scan wall time per Newton stage\n\n"
          "Command: `python benchmarks/bench_demo.py`. All solvers run at once in separate "
          "processes (one core each, 2-core host); preparation and compilation included. "
          "The two stages may end a curve in different minima (both converged), so only "
          "some curves end at the same stress.\n\n" + md_table(rows, cols))
    write_results("demo", dict(rows=rows), md, False)


if __name__ == "__main__":
    main()
