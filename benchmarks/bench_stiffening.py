"""Physics reproduction at reduced size: stiffening exponents vs kappa_m (paper Fig. 4).

    python benchmarks/bench_stiffening.py [--n 256] [--samples 4] [--phi-eq 0.84]
                                          [--phi 0.86] [--quick]

Runs (or resumes) a scan with the package's own scan machinery, then reports per kappa_m:
alpha_max (largest exponent over half-decade stress windows, the paper's definition) per
sample and its ensemble mean +- standard error; the stress where z_nr crosses z_iso; the
peak of U_na^2 and the z_nr where it peaks; and the ratio G / (kappa_m U_na^2 / 2) below
z_iso (the paper's linear-network prediction). Writes
benchmarks/results/stiffening_<tag>.{json,md} and the figures of `jaxcomposite plot`.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

from jaxcomposite import analysis, io  # noqa: E402
from jaxcomposite.plots import plot_results_file  # noqa: E402
from jaxcomposite.scan import run_scan  # noqa: E402


def summarise(path, dim):
    by_k: dict = {}
    for key, attrs, c in io.iter_runs(path):
        by_k.setdefault(float(attrs["kappa_m"]), []).append(c)
    rows = []
    for k in sorted(by_k):
        alphas, t_iso, peaks, z_peak, ratio, unconv = [], [], [], [], [], 0
        for c in by_k[k]:
            tau = analysis.normalise(np.asarray(c["tau"]))
            G = analysis.normalise(np.asarray(c["G"]))
            z = np.asarray(c["z_nr"])
            una = np.asarray(c["U_na2"])
            unconv += int(np.sum(~np.asarray(c["converged"], bool))) if "converged" in c else 0
            ok = (tau > 0) & (G > 0)
            try:
                am = analysis.alpha_max(tau[ok], G[ok])
                alphas.append(am.alpha)
            except Exception:
                pass
            t_iso.append(analysis.crossing_stress(tau, z, 2 * dim))
            i = int(np.nanargmax(una))
            peaks.append(float(una[i]))
            z_peak.append(float(z[i]))
            if k > 0:
                below = ok & (z < 2 * dim) & (una > 0)
                if below.any():
                    pred = k * una[below] / 2
                    ratio.append(float(np.median(np.asarray(c["G"])[below] / pred)))
        am_mean, am_sem = analysis.mean_sem(np.asarray(alphas)) if alphas else (np.nan, np.nan)
        rows.append(dict(kappa_m=k, samples=len(by_k[k]), alpha_max=am_mean, alpha_sem=am_sem,
                         alphas=alphas, tau_iso=float(np.nanmean(t_iso)),
                         U_na2_peak=float(np.mean(peaks)), z_at_peak=float(np.mean(z_peak)),
                         G_over_kU2=float(np.mean(ratio)) if ratio else float("nan"),
                         unconverged_steps=unconv))
    return rows


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=256)
    ap.add_argument("--samples", type=int, default=4)
    ap.add_argument("--phi-eq", type=float, default=0.84)
    ap.add_argument("--phi", type=float, default=0.86)
    ap.add_argument("--hs-sweeps", type=int, default=20000)
    ap.add_argument("--points", type=int, default=40)
    ap.add_argument("--strain-min", type=float, default=1e-5)
    ap.add_argument("--strain-max", type=float, default=0.3)
    ap.add_argument("--dgamma-max", type=float, default=2e-3)
    ap.add_argument("--refine-depth", type=int, default=2)
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args()
    if a.quick:
        a.n, a.samples, a.hs_sweeps, a.points = 64, 2, 300, 12
    spec = dict(dim=2, n=a.n, samples=a.samples, phi_eq=[a.phi_eq], phi=[a.phi],
                kappa_m=[0.0, 1e-7, 1e-6, 1e-5], strain_min=a.strain_min,
                strain_max=a.strain_max, strain_points=a.points, hs_sweeps=a.hs_sweeps,
                dgamma_max=a.dgamma_max, refine_depth=a.refine_depth)
    tag = f"n{a.n}_s{a.samples}_phieq{a.phi_eq:g}_phi{a.phi:g}"
    out_dir = os.path.join(HERE, "results")
    work = os.path.join(out_dir, "work")
    os.makedirs(work, exist_ok=True)
    path = os.path.join(work, f"stiffening_{tag}.h5")
    t0 = time.perf_counter()
    run_scan(spec, path, progress=True)
    wall = time.perf_counter() - t0
    rows = summarise(path, 2)
    figs = plot_results_file(path, os.path.join(out_dir, f"stiffening_{tag}"))
    lines = [f"# Stiffening at reduced size ({tag}), wall {wall:.0f} s", "",
             "| kappa_m | samples | alpha_max (mean +- SE) | tau~ at z_iso | U_na2 peak | "
             "z_nr at peak | G/(kappa U_na2/2) below z_iso | unconverged steps |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['kappa_m']:g} | {r['samples']} | {r['alpha_max']:.2f} +- "
                     f"{r['alpha_sem']:.2f} | {r['tau_iso']:.2e} | {r['U_na2_peak']:.3g} | "
                     f"{r['z_at_peak']:.2f} | {r['G_over_kU2']:.2f} | {r['unconverged_steps']} |")
    md = "\n".join(lines)
    print(md)
    with open(os.path.join(out_dir, f"stiffening_{tag}.md"), "w") as f:
        f.write(md + "\n\nFigures: " + ", ".join(os.path.relpath(p, out_dir) for p in figs) + "\n")
    with open(os.path.join(out_dir, f"stiffening_{tag}.json"), "w") as f:
        json.dump(dict(spec=spec, wall_s=wall, rows=rows), f, indent=1, default=float)


if __name__ == "__main__":
    main()
