"""Benchmark of the hard-sphere swap Monte Carlo (jaxcomposite.prepare.hardsphere).

1. Throughput: production trial moves per second (wall and process-CPU) vs N,
   2D at phi = 0.70 (N = 256, 1024, 4096) and 3D at phi = 0.50 (N = 512, 2000); these
   densities keep the (gap-limited) growth stage short; the per-move cost depends only
   weakly on density (the 2D N = 1024 rows of part 2 give it at phi_eq >= 0.80).
2. Equilibration, 2D N = 1024 (--quick: 256) at phi_eq = 0.80, 0.84, 0.86: sweeps and wall time to
   grow to phi_eq, equilibrate, and the production decorrelation: tau_alpha from the
   self-intermediate scattering function F_s(k = 2 pi / <D>) with the COM drift removed,
   the number of tau_alpha covered by the production, F_s at its end, Z = beta P / rho.

Usage:  python benchmarks/bench_hardsphere.py [--quick]
Writes benchmarks/results/hardsphere[_quick].{json,txt} and hardsphere[_quick]_fs.png.
The host has 2 CPU cores that may be shared: the load average is recorded with each row.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np

import jaxcomposite
from jaxcomposite.prepare.hardsphere import count_overlaps, eos_polydisperse, hard_sphere_liquid
from jaxcomposite.prepare.sizes import sample_diameters

HERE = os.path.dirname(os.path.abspath(__file__))


def run(dim, n, phi, n_sweeps, n_equil, seed=0, grow=200):
    D = sample_diameters(seed, n, dim)
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    pos, cell, dg = hard_sphere_liquid(seed, D, phi, dim, n_sweeps=n_sweeps,
                                       n_equil_sweeps=n_equil, grow_sweeps=grow)
    wall = time.perf_counter() - t0
    assert count_overlaps(pos, D, cell) == 0 and dg.n_overlaps == 0
    return D, dg, wall, load0


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="~1 minute version")
    args = ap.parse_args()
    q = args.quick
    tag = "hardsphere_quick" if q else "hardsphere"
    out = {"meta": {"jaxcomposite": jaxcomposite.__version__, "python": platform.python_version(),
                    "cpus": os.cpu_count(), "quick": q, "date": time.strftime("%Y-%m-%d %H:%M")},
           "throughput": [], "equilibration": []}
    lines = []
    res = os.path.join(HERE, "results")
    os.makedirs(res, exist_ok=True)

    def save():
        with open(os.path.join(res, tag + ".json"), "w") as f:
            json.dump(out, f, indent=1, default=float)
        with open(os.path.join(res, tag + ".txt"), "w") as f:
            f.write("\n".join(lines) + "\n")

    def say(s):
        print(s, flush=True)
        lines.append(s)

    say("== throughput (production, step frozen; includes the per-block host work)")
    say(f"{'dim':>3} {'N':>6} {'phi':>5} {'moves/s wall':>13} {'moves/s cpu':>12} "
        f"{'acc_d':>6} {'acc_s':>6} {'load':>5}")
    cases = [(2, 256, 0.70), (2, 1024, 0.70), (2, 4096, 0.70), (3, 512, 0.50), (3, 2000, 0.50)]
    for dim, n, phi in cases:
        ns = (100 if q else 600) if n <= 1024 else (40 if q else 200)
        D, dg, wall, load = run(dim, n, phi, ns, 50 if q else 200)
        row = dict(dim=dim, n=n, phi=phi, moves_per_s_wall=dg.moves_per_second,
                   moves_per_s_cpu=dg.moves_per_cpu_second, accept_displacement=dg.accept_displacement,
                   accept_swap=dg.accept_swap, production_sweeps=float(dg.sweeps[-1]),
                   total_wall_s=wall, load_avg_1min=load)
        out["throughput"].append(row)
        say(f"{dim:>3} {n:>6} {phi:>5.2f} {dg.moves_per_second:>13.3e} "
            f"{dg.moves_per_cpu_second:>12.3e} {dg.accept_displacement:>6.3f} "
            f"{dg.accept_swap:>6.3f} {load:>5.2f}")
        save()

    say("")
    n_eq = 256 if q else 1024
    say(f"== equilibration, 2D N={n_eq} (swap_fraction 0.2; sweeps = N trial moves)")
    say(f"{'phi_eq':>6} {'grow_sw':>8} {'grow_s':>7} {'equil_sw':>8} {'prod_sw':>8} {'wall_s':>7} "
        f"{'tau_a':>9} {'prod/tau':>8} {'Fs_end':>7} {'Z':>7} {'Z_SYH':>6} {'acc_s':>6}")
    budget = {0.80: (400, 200), 0.84: (400, 200), 0.86: (400, 200)} if q else \
        {0.80: (12000, 4000), 0.84: (12000, 4000), 0.86: (16000, 4000)}
    curves = {}
    for phi, (ns, ne) in budget.items():
        D, dg, wall, load = run(2, n_eq, phi, ns, ne)
        tau = dg.tau_alpha_sweeps
        row = dict(phi_eq=phi, grow_sweeps=dg.n_grow_sweeps, grow_seconds=float(dg.phase_seconds[0]),
                   equil_sweeps=dg.n_equil_sweeps, equil_seconds=float(dg.phase_seconds[1]),
                   production_sweeps=float(dg.sweeps[-1]), production_seconds=float(dg.phase_seconds[2]),
                   wall_s=wall, tau_alpha_sweeps=tau,
                   production_over_tau=float(dg.sweeps[-1] / tau) if np.isfinite(tau) else 0.0,
                   fs_end=float(dg.fs[-1]), z=dg.z_mean, z_err=dg.z_err,
                   z_syh=eos_polydisperse(phi, D, 2), accept_displacement=dg.accept_displacement,
                   accept_swap=dg.accept_swap, step=dg.step_size,
                   moves_per_s_wall=dg.moves_per_second, load_avg_1min=load)
        out["equilibration"].append(row)
        curves[phi] = (dg.sweeps, dg.fs, dg.msd)
        say(f"{phi:>6.2f} {dg.n_grow_sweeps:>8.0f} {dg.phase_seconds[0]:>7.1f} {dg.n_equil_sweeps:>8.0f} "
            f"{dg.sweeps[-1]:>8.0f} {wall:>7.1f} {tau:>9.1f} {row['production_over_tau']:>8.1f} "
            f"{dg.fs[-1]:>7.3f} {dg.z_mean:>7.2f} {row['z_syh']:>6.2f} {dg.accept_swap:>6.3f}")
        save()
    say("tau_a = nan: F_s stayed above 1/e during the production (decorrelation not reached);")
    say("grow_s includes the one-off JIT compilation.")

    save()
    with open(os.path.join(res, tag + ".json"), "w") as f:
        json.dump(out, f, indent=1, default=float)
    with open(os.path.join(res, tag + ".txt"), "w") as f:
        f.write("\n".join(lines) + "\n")
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(1, 2, figsize=(9, 3.6))
        for phi, (sw, fs, msd) in curves.items():
            ax[0].semilogx(sw, fs, label=f"phi_eq={phi}")
            ax[1].loglog(sw, msd, label=f"phi_eq={phi}")
        ax[0].axhline(np.exp(-1), color="k", lw=0.5)
        ax[0].set(xlabel="sweeps", ylabel="F_s(2 pi/<D>, t)")
        ax[1].set(xlabel="sweeps", ylabel="MSD / <D>^2")
        ax[0].legend()
        fig.tight_layout()
        fig.savefig(os.path.join(res, tag + "_fs.png"), dpi=120)
    except Exception as e:  # pragma: no cover - plotting is optional
        print("plot skipped:", e)


if __name__ == "__main__":
    main()
