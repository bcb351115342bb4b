"""phi_J by quasi-static compression: FIRE + damped Newton on the device vs the host
trust-region minimiser, side by side in one process.

    python benchmarks/bench_jamming.py [--seeds 301 302] [--phi-eq 0.8] [--n-bisect 6]

Each configuration is the one a chain of the phi_eq series kept at 2 tau_alpha
(``data/chains_ecmc/n1024_phi<phi_eq>_s<seed>.npz``, 2D N = 1024; the chain must have
reached that milestone), compressed from phi_eq in steps of 2e-3 and bisected
``--n-bisect`` times (:func:`jaxcomposite.protocols.jamming_density`) with
``Context(minimiser="device")`` and ``Context(minimiser="host")``. The first call of each
minimiser compiles on a small warm-up compression; the CPU seconds (the process's, XLA on
one thread) are those of the measured calls. Reported per configuration and minimiser: CPU seconds,
relaxations, unconverged relaxations (the package's criterion), phi_J and its bracket,
the pressure of the first jammed state. phi_J of the two may differ: the two minimisers
take different paths to different minima near jamming. Writes results/jamming.json, .md.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

for _k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_k, "1")  # one core: host factorisations and XLA alike
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false "
                      "intra_op_parallelism_threads=1")
HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, os.path.join(ROOT, "reproductions"))

import numpy as np  # noqa: E402

from _common import log, md_table, write_results  # noqa: E402
from _lib.equilibration import load_chain, positions  # noqa: E402
from jaxcomposite.mechanics import make_state  # noqa: E402
from jaxcomposite.protocols import Context, jamming_density  # noqa: E402
from jaxcomposite.protocols import _paths as pr  # noqa: E402


def configuration(phi_eq, seed, n=1024, milestone=2.0):
    d = load_chain(Path(ROOT) / "data" / "chains_ecmc", n, phi_eq, seed)
    if d is None or f"state@{milestone:g}_s" not in d:
        raise SystemExit(f"--seeds: chain {seed} at phi_eq {phi_eq} has no configuration "
                         f"kept at {milestone:g} tau_alpha")
    return make_state(positions(d, milestone), d["D"], np.eye(2) * float(d["L"]))


def one(state, minimiser, n_bisect):
    c0, w0 = time.process_time(), time.perf_counter()
    jp = jamming_density(state, Context(minimiser=minimiser), dphi=2e-3, n_bisect=n_bisect)
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    bisected = np.isfinite(jp.value) and jp.bracket[0] != jp.bracket[1]
    # the start, the march, the bisection
    relaxations = 1 + len(jp.history["converged"]) + (n_bisect if bisected else 0)
    p = float("nan")
    if jp.jammed_state is not None:
        p = float(pr._measure(jp.jammed_state, pr._pairs(jp.jammed_state, pr.init_pairs(
            jp.jammed_state, Context())), with_G=False).pressure)
    return dict(minimiser=minimiser, cpu_s=cpu, wall_s=wall, relaxations=relaxations,
                unconverged=int(jp.unconverged), phi_J=float(jp.value),
                bracket=[float(x) for x in jp.bracket], p_jammed=p)


def render(payload):
    """The Markdown page of a payload (results/jamming.json)."""
    a = payload
    shown = [dict(r, phi_J=f"{r['phi_J']:.5f}", dphi_J=f"{r['dphi_J']:+.5f}") for r in a["rows"]]
    return "\n".join([
        "# phi_J by compression, device (FIRE + damped Newton) vs host (trust-region Newton) "
        "relaxations", "",
        f"Command: `python benchmarks/bench_jamming.py --seeds {' '.join(map(str, a['seeds']))}"
        f" --phi-eq {a['phi_eq']:g} --n-bisect {a['n_bisect']}`. 2D N = 1024, the "
        f"configurations the phi_eq = {a['phi_eq']:g} chains kept at 2 tau_alpha, compressed "
        f"from phi_eq in steps of 2e-3, {a['n_bisect']} bisections; XLA and the host "
        f"factorisations on one thread, the process's CPU seconds after compilation (2 shared "
        f"cores, load {a['load']:.1f} at the end: wall seconds are upper bounds). Unconverged: "
        "relaxations that ended above the package's criterion (their states still classified).",
        "", md_table(shown, [("seed", "chain"), ("minimiser", "minimiser"), ("cpu_s", "CPU s"),
                             ("wall_s", "wall s"), ("cpu_ratio", "device / this CPU"),
                             ("relaxations", "relaxations"), ("unconverged", "unconverged"),
                             ("phi_J", "phi_J"), ("dphi_J", "minus device's"),
                             ("p_jammed", "p of the first jammed state")]), ""])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[301, 302])
    ap.add_argument("--phi-eq", type=float, default=0.8)
    ap.add_argument("--n-bisect", type=int, default=6)
    a = ap.parse_args()
    states = {s: configuration(a.phi_eq, s) for s in a.seeds}
    warm = states[a.seeds[0]]
    for m in ("device", "host"):  # compile both on a short compression far from phi_J
        pr.compress(warm, a.phi_eq + 4e-3, Context(minimiser=m))
    rows = []
    for s, st in states.items():
        for m in ("device", "host"):
            r = dict(seed=s, **one(st, m, a.n_bisect))
            log(r)
            rows.append(r)
    for r in rows:
        dev = next(x for x in rows if x["seed"] == r["seed"] and x["minimiser"] == "device")
        r["cpu_ratio"] = dev["cpu_s"] / r["cpu_s"]
        r["dphi_J"] = r["phi_J"] - dev["phi_J"]
    payload = dict(rows=rows, seeds=a.seeds, phi_eq=a.phi_eq, n_bisect=a.n_bisect,
                   load=os.getloadavg()[0])
    write_results("jamming", payload, render(payload), False)


if __name__ == "__main__":
    if sys.argv[1:] == ["--render"]:  # the page again from results/jamming.json
        import json

        from _common import RESULTS

        p = json.loads((RESULTS / "jamming.json").read_text())
        (RESULTS / "jamming.md").write_text(render(p) + "\n")
    else:
        main()
