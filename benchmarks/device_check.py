"""Device check: what one accelerator does with the package's device paths, in one short run.

    python benchmarks/device_check.py [--budget-s 420] [--tiny] [--out FILE.json]

Records, on whatever backend jax finds (GPU when there is one):

* ``curves``: vmapped quasi-static shear (:func:`jaxcomposite.protocols.shear_curves`, the
  device path: FIRE + Newton stages in one jitted step, linear-response G every point) of
  a batch of B members at 2D N = 4096 and 16000, B in {8, 32, 64}; a member is one cured
  packing (random positions at phi = 0.90 relaxed, Voronoi springs) at its own kappa_m
  (log-spaced in [1e-7, 1e-5]); 6 strain points in [1e-6, 1e-4]. Reported per (N, B):
  compile + first call, the warm call, and points x members per warm second.
* ``mc``: hard-disk checkerboard swap Monte Carlo (:func:`jaxcomposite.prepare.hard_sphere_liquids`,
  the JAX kernel) at N = 16000, phi_eq = 0.70 (quick growth), batches of 1 and 8 chains:
  trial moves per second of production, per chain and in all.

Each case runs only while the time budget (``--budget-s``, default 7 minutes) lasts; a case
not started is recorded as skipped, so the file always says what was measured. ``--tiny``
(curves N = 64, B = 2; MC N = 128, 2 chains, 20 sweeps) runs the same code on a CPU in a
few minutes, most of it compilation: the test suite runs it so the script never rots.
Writes ``results/device_check_<backend>.json`` (``--out`` to choose) and prints it.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

import jax
import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import jaxcomposite as jc  # noqa: E402
from _common import TIGHT, random_state  # noqa: E402

FULL = dict(curve_sizes=(4096, 16000), batches=(8, 32, 64), mc_n=16000, mc_batches=(1, 8),
            mc_sweeps=200, points=6)
TINY = dict(curve_sizes=(64,), batches=(2,), mc_n=128, mc_batches=(2,), mc_sweeps=20, points=3)


def packing(n: int, seed: int = 0):
    """Random 2D positions at phi = 0.90 relaxed (Hertz), then cured at kappa_m = 1 (the
    batch sets each member's kappa_m)."""
    s = random_state(n, 0.90, seed, 2)
    ctx = jc.protocols.Context(params=TIGHT)
    s, _, info = jc.protocols.apply(s, jc.protocols.init_pairs(s, ctx), np.eye(2), ctx)
    return jc.prepare.cure(s, 1.0), bool(info.converged)


def curve_case(n: int, B: int, points: int) -> dict:
    base, relaxed = packing(n)
    batch = jc.protocols.with_kappas(base, np.geomspace(1e-7, 1e-5, B))
    strains = jc.protocols.log_schedule(1e-6, 1e-4, points - 1)
    t0 = time.perf_counter()
    c, _, _ = jc.protocols.shear_curves(batch, strains, 1)  # host arrays: synchronised
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    c, _, _ = jc.protocols.shear_curves(batch, strains, 1)
    warm = time.perf_counter() - t0
    conv = np.asarray(c["converged"], bool)
    return dict(n=n, batch=B, points=len(strains), first_call_s=first, warm_s=warm,
                points_members_per_s=len(strains) * B / warm, unconverged=int((~conv).sum()),
                start_relaxed=relaxed, G_finite=bool(np.all(np.isfinite(np.asarray(c["G"])))))


def mc_case(n: int, B: int, sweeps: int) -> dict:
    seeds = list(range(B))
    dias = [jc.prepare.sample_diameters(s, n, 2) for s in seeds]
    t0 = time.perf_counter()
    res = jc.prepare.hard_sphere_liquids(seeds, dias, 0.70, 2, n_sweeps=sweeps,
                                         n_equil_sweeps=sweeps // 4)
    wall = time.perf_counter() - t0
    rates = [float(dg.moves_per_second) for _, _, dg in res]
    return dict(n=n, batch=B, sweeps=sweeps, wall_s=wall, moves_per_s_per_chain=rates,
                moves_per_s_total=float(np.sum(rates)),
                overlaps=int(sum(dg.n_overlaps for _, _, dg in res)))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--budget-s", type=float, default=420.0,
                    help="start no case after this many seconds (default 420)")
    ap.add_argument("--tiny", action="store_true", help="tiny sizes (CPU, tests)")
    ap.add_argument("--out", default=None, help="JSON file (default results/"
                                                "device_check_<backend>.json)")
    a = ap.parse_args(argv)
    if not a.budget_s > 0:
        ap.error(f"--budget-s: must be > 0, got {a.budget_s}")
    cfg = TINY if a.tiny else FULL
    t_start = time.perf_counter()
    backend = jax.default_backend()
    out = dict(backend=backend, devices=[str(d) for d in jax.devices()],
               device_kind=jax.devices()[0].device_kind, tiny=a.tiny, budget_s=a.budget_s,
               host=platform.node(), jax=jax.__version__, jaxcomposite=jc.__version__,
               date=time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
               curves=[], mc=[], skipped=[])

    def run(kind, fn, *args):
        if time.perf_counter() - t_start > a.budget_s:
            out["skipped"].append(dict(kind=kind, args=list(args), why="time budget"))
            return
        try:
            rec = fn(*args)
        except Exception as e:  # a failure is a result too: record it and go on
            rec = dict(args=list(args), error=f"{type(e).__name__}: {e}")
        out[kind].append(rec)
        print(f"{kind} {args}: {rec}", file=sys.stderr, flush=True)

    for n in cfg["curve_sizes"]:
        for B in cfg["batches"]:
            run("curves", curve_case, n, B, cfg["points"])
    for B in cfg["mc_batches"]:
        run("mc", mc_case, cfg["mc_n"], B, cfg["mc_sweeps"])
    out["total_s"] = time.perf_counter() - t_start
    path = a.out or os.path.join(HERE, "results", f"device_check_{backend}.json")
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, "w") as f:
        json.dump(out, f, indent=1)
    print(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
