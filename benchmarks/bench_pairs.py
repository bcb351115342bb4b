"""Cost of one force evaluation vs N: dense all-pairs vs neighbour list; rebuild cost.

Paths (forces = -grad energy, jitted, warm, min of repeats; relaxed jammed-density random
packings are not needed for timing, so random positions at phi = 0.86 (2D) / 0.64 (3D)):

* ``smap.pair``  ``energy(state, None)``: jax-md all-pairs, O(N^2) time and memory;
* ``all_pairs``  ``energy(state, neighbors.all_pairs(N))``: smap.bond over N(N-1)/2 bonds;
* ``nl``         ``energy(state, nl.pairs)`` with ``nl = neighbors.allocate(..., skin=0.3)``;
* ``rebuild``    ``neighbors.rebuild`` at the allocated capacity (jitted; O(N^2) distance
                 test in row blocks) - paid whenever the skin check fires.

Dense paths are skipped where their N x N (x d) intermediates would exceed ~4 GB.

Run: python benchmarks/bench_pairs.py [--quick]
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np

import _common as C
from jaxcomposite import neighbors as nb
from jaxcomposite.energy import energy

MEM_LIMIT = 4e9


@jax.jit
def _force(state, pairs):
    return jax.grad(lambda r: energy(state, pairs, positions=r))(state.positions)


@jax.jit
def _force_dense(state):
    return jax.grad(lambda r: energy(state, None, positions=r))(state.positions)


_rebuild = jax.jit(nb.rebuild, static_argnames=("capacity", "block"))


def bench(n, dim, quick, rows):
    phi = 0.86 if dim == 2 else 0.64
    s = C.random_state(n, phi, seed=0, dim=dim)
    reps = 3 if quick else 5
    row = dict(dim=dim, n=n)
    # dense all-pairs: N^2 * d * 8 bytes several times over
    dense_bytes = 6.0 * n * n * dim * 8
    if dense_bytes < MEM_LIMIT:
        t, _, tc = C.timed(lambda: _force_dense(s), reps)
        row.update(pair_s=t)
        ap = nb.all_pairs(n)
        t, _, _ = C.timed(lambda: _force(s, ap), reps)
        row.update(allpairs_s=t)
        del ap
    t0 = time.perf_counter()
    nl = nb.allocate(s.positions, s.cell, s.diameters, skin=0.3)
    C.block(nl.pairs.idx)
    row.update(allocate_s=time.perf_counter() - t0, capacity=int(nl.pairs.idx.shape[0]),
               n_pairs=int(nl.n_pairs))
    t, _, _ = C.timed(lambda: _force(s, nl.pairs), reps)
    row.update(nl_s=t)
    cap = int(nl.pairs.idx.shape[0])
    t, _, _ = C.timed(lambda: _rebuild(s.positions, s.cell, s.diameters, 0.3, cap), 2)
    row.update(rebuild_s=t, rebuild_per_eval=t / row["nl_s"])
    if "pair_s" in row:
        row["pair_over_nl"] = row["pair_s"] / row["nl_s"]
    rows.append(row)
    C.log("  " + ", ".join(f"{k}={C.fmt(v)}" for k, v in row.items()))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="2D 256..4096, 3D 500..2000")
    args = ap.parse_args()
    if args.quick:
        plan = [(2, n) for n in (256, 1024, 4096)] + [(3, n) for n in (500, 2000)]
    else:
        plan = ([(2, n) for n in (256, 512, 1024, 2048, 4096, 8192, 16000)]
                + [(3, n) for n in (500, 1000, 2000, 4000)])
    rows = []
    for dim, n in plan:
        C.log(f"[d={dim} N={n}]")
        bench(n, dim, args.quick, rows)
    # crossover: smallest N where the neighbour list beats smap.pair
    cross = {}
    for dim in (2, 3):
        rr = [r for r in rows if r["dim"] == dim and "pair_s" in r]
        win = [r["n"] for r in rr if r["nl_s"] < r["pair_s"]]
        cross[dim] = min(win) if win else None
    md = [f"# bench_pairs ({'quick' if args.quick else 'full'})", "",
          "Warm wall time of one force evaluation (s). smap.pair = energy(state, None); "
          "all_pairs = smap.bond over all N(N-1)/2 pairs; nl = skin-0.3 neighbour list "
          "(capacity = 1.5 x pairs found). rebuild = one on-device list rebuild; "
          "'rebuild/eval' = rebuild cost in force evaluations. '-' = skipped (memory).", "",
          C.md_table(rows, [("dim", "d"), ("n", "N"), ("pair_s", "smap.pair s"),
                            ("allpairs_s", "all_pairs s"), ("nl_s", "nl s"),
                            ("pair_over_nl", "pair/nl"), ("n_pairs", "listed pairs"),
                            ("capacity", "capacity"), ("rebuild_s", "rebuild s"),
                            ("rebuild_per_eval", "rebuild/eval"),
                            ("allocate_s", "allocate s (incl. compile)")]),
          "", f"Crossover (smallest N measured where nl is faster than smap.pair): "
          f"2D {cross[2]}, 3D {cross[3]}."]
    C.write_results("pairs", {"rows": rows, "crossover": cross}, "\n".join(md), args.quick)


if __name__ == "__main__":
    main()
