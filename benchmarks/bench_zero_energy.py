"""kappa_m = 0 curves through shear jamming: the schedule with and without reading
zero-energy states as unjammed (``Schedule.zero_energy_flat``), side by side.

    python benchmarks/bench_zero_energy.py [--packings s100m2 s101m2 s102m2]
        [--strain-max 0.015]

Before shear jamming a relaxed kappa_m = 0 packing is at zero energy (U/N at the
minimiser's floor), but the overlaps the relaxation leaves (~1e-8 <D>) count as contacts,
so z_nr flickers between 0 and ~3.6 from step to step. Read as a network, each flicker is an
event and the stress rule sees round-off tau: the steps shrink to ~1e-6. Each packing of the
power runs (data/power/n1024/<tag>.h5, the kappa_m = 0 R state at Gamma = 0) is sheared
with the power runs' schedule (common strains, stress_step) to --strain-max both ways, in
one process per packing (one core: OMP / XLA threads 1; the first call also compiles, so
the variants alternate in the order off, on, off and the two "off" runs must agree
exactly; the CPU seconds are those of the repeat and of "on"). Reported: points, points with G <= 0, Newton steps, factorisations, CPU seconds,
Gamma_SJ (first strain with z_nr >= z_iso - 0.1, the reproductions' definition), and the
largest relative difference of tau between the two variants on the common strains after
both have shear-jammed. Writes results/zero_energy.json and results/zero_energy.md.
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
import json, sys, time, tomllib
import numpy as np
sys.path.insert(0, {here!r})
from _curve_worker import load_start
from jaxcomposite.protocols import shear_curve_host
from jaxcomposite.scan import check_spec, host_schedule
spec = tomllib.load(open({cfg!r}, "rb"))["scan"]
sch = host_schedule(check_spec(dict(spec, curve="host")))
st, d = load_start({h5!r}, {key!r})
out = []
for flat in (False, True, False):
    c0 = time.process_time()
    c, _, _, stats = shear_curve_host(st, direction=d, schedule=sch._replace(
        zero_energy_flat=flat), strain_max={gmax}, save_at=(), return_stats=True)
    s, z, G, tau = (np.abs(c["strain"]), c["z_nr"], c["G"], c["tau"])
    sj = float(s[np.argmax(z >= 3.9)]) if np.any(z >= 3.9) else float("nan")
    out.append(dict(flat=flat, cpu_s=time.process_time() - c0, points=int(len(s)),
                    points_G0=int(np.sum(G <= 0)), gamma_sj=sj,
                    newton=int(stats["newton_steps"]), fact=int(stats["factorisations"]),
                    strain=s.tolist(), tau=tau.tolist()))
json.dump(out, open({dst!r}, "w"))
"""

KEY = "runs/phieq0.86_phi0.885_eps0_gprep0_train0x0_post0/s{seed}/k0/R"


def run_packing(tag, gmax, dst):
    seed = tag[1:].partition("m")[0]
    code = WORKER.format(here=HERE, cfg=os.path.join(ROOT, "reproductions", "power_runs",
                                                     "config.toml"),
                         h5=os.path.join(ROOT, "data", "power", "n1024", f"{tag}.h5"),
                         key=KEY.format(seed=seed), gmax=gmax, dst=dst)
    return run_worker(code, ROOT, dst)


def after_jamming(a, b):
    """Largest relative tau difference of two runs on the common strains both recorded
    after both reached Gamma_SJ (nan if none)."""
    import numpy as np

    g0 = max(a["gamma_sj"], b["gamma_sj"])
    sa, sb = np.asarray(a["strain"]), np.asarray(b["strain"])
    common, ia, ib = np.intersect1d(sa, sb, return_indices=True)
    keep = common > g0
    if not keep.any():
        return float("nan")
    ta, tb = np.asarray(a["tau"])[ia][keep], np.asarray(b["tau"])[ib][keep]
    return float(np.max(np.abs(ta - tb) / np.maximum(np.abs(tb), 1e-300)))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--packings", nargs="+", default=["s100m2", "s101m2", "s102m2"])
    ap.add_argument("--strain-max", type=float, default=0.015)
    ap.add_argument("--out", default=os.path.join(HERE, "results"))
    a = ap.parse_args(argv)
    if not 0 < a.strain_max <= 0.04:
        raise SystemExit(f"--strain-max: must lie in (0, 0.04], got {a.strain_max}")
    os.makedirs(os.path.join(a.out, "work"), exist_ok=True)
    rows = []
    for tag in a.packings:
        t0 = time.time()
        off, on, off2 = run_packing(tag, a.strain_max,
                                    os.path.join(a.out, "work", f"zero_energy_{tag}.json"))
        same = off["strain"] == off2["strain"] and off["tau"] == off2["tau"]
        for r in (off2, on):  # off2: the repeat, compiled like on
            rows.append(dict({k: v for k, v in r.items() if k not in ("strain", "tau")},
                             packing=tag, repeat_identical=same,
                             tau_after_sj=after_jamming(off2, on) if r is on else None))
        print(f"{tag}: {time.time() - t0:.0f} s", file=sys.stderr)
    head = ("| packing | zero_energy_flat | points | points with G <= 0 | Newton steps | "
            "factorisations | CPU s | Gamma_SJ | tau vs off after SJ (max rel.) |\n"
            "|---|---|---|---|---|---|---|---|---|")
    lines = [f"| {r['packing']} | {r['flat']} | {r['points']} | {r['points_G0']} | "
             f"{r['newton']} | {r['fact']} | {r['cpu_s']:.1f} | {r['gamma_sj']:.5f} | "
             + ("-" if r["tau_after_sj"] is None else f"{r['tau_after_sj']:.1e}") + " |"
             for r in rows]
    md = (f"# kappa_m = 0 curves through shear jamming: zero-energy states read as unjammed\n\n"
          f"Command: `python benchmarks/bench_zero_energy.py --packings {' '.join(a.packings)}"
          f" --strain-max {a.strain_max:g}` (2D N = 1024 power-run packings, kappa_m = 0, R, "
          f"the power runs' schedule; one core per process, CPU seconds of the second and "
          f"later calls on a shared host: upper bounds, the counts are exact). The repeat of "
          f"the 'off' run was identical: "
          f"{all(r['repeat_identical'] for r in rows)}.\n\n" + head + "\n" + "\n".join(lines)
          + "\n")
    with open(os.path.join(a.out, "zero_energy.json"), "w") as f:
        json.dump(rows, f, indent=1)
    with open(os.path.join(a.out, "zero_energy.md"), "w") as f:
        f.write(md)
    print(md)


if __name__ == "__main__":
    main()
