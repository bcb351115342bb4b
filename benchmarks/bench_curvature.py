"""Negative curvature in the host trust-region Newton: the shifted step alone vs eigenvector line searches.

    python benchmarks/bench_curvature.py [--tags s100m2 s101m4.5] [--strain 0.003]

At kappa_m = 0 just above shear jamming (2D N = 1024, phi = 0.885, z_nr ~ 4, p ~ 1e-7)
the Hessian is indefinite at nearly every Newton step, and the steps of the host
minimiser (:mod:`jaxcomposite.minimize._host`) are those of the smallest shift
lam s that makes H + lam s I positive definite: they lean along the negative-curvature
directions, bounded by the trust radius. This benchmark measures whether using the
negative curvature explicitly pays (the Steihaug / More-Sorensen idea): v from a few
inverse iterations with the factorisation already in hand (they converge to H's lowest
eigenvector), and where v.Hv < 0 a line search along the descending sign of v from the
trust radius, doubling while U falls (energies only), taken when it ends lower than
the trust-region trial. Variants, side by side in one process on one thread:

* ``shifted``: the package's minimiser as it is;
* ``curvature``: the line search after every step that needed a shift;
* ``curvature-rejected``: only after a rejected trial (where the model failed);
* ``fire-100``: no line search, but a relaxation's descent handed to FIRE after 100
  Newton steps instead of 1000 (``Minimiser.fire_after``): FIRE where the trust region
  walks long descents.

Each continues the kappa_m = 0, R curve of a committed power packing from its state
saved at Gamma = 0.0096 (the last saved state, inside the stiffening regime) for
``--strain`` more strain on the power runs' schedule. Reported: CPU s, Newton steps,
factorisations, energy-only evaluations, line-search steps taken, points, and the
largest difference of tau from ``shifted`` at the strains both recorded, relative to
the largest |tau|. Writes results/curvature.json and .md.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import tomllib

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, HERE)
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false "
                      "intra_op_parallelism_threads=1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import h5py  # noqa: E402
import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

from jaxcomposite import io  # noqa: E402
from jaxcomposite.mechanics import _neighbors as nb  # noqa: E402
from jaxcomposite.minimize import _host  # noqa: E402
from jaxcomposite.protocols import _curve, shear_curve_host  # noqa: E402
from jaxcomposite.scan import check_spec, host_schedule  # noqa: E402

VARIANTS = ("shifted", "curvature", "curvature-rejected", "fire-100")
RUN = "runs/phieq0.86_phi0.885_eps0_gprep0_train0x0_post0/s{seed}/k0/R/states"


class CurvatureMinimiser(_host.Minimiser):
    """The host minimiser with a line search along the lowest eigenvector of H where it
    is negative (see the module docstring); ``when``: "shifted" or "rejected"."""

    when, iters = "shifted", 4

    def _alternative(self, state, nl, R, H, F, ev, evn, good, lam, radius, stale):
        if not lam > 0 or (self.when == "rejected" and good):
            return None
        n, d = R.shape
        act = H[self.pattern.diag].reshape(n, d).sum(1) > 0
        x = F / max(np.linalg.norm(F), 1e-300)
        for _ in range(self.iters):  # inverse iteration with the factorisation in hand
            x = _host._project(self.fac.solve(x), act, d)
            x /= max(np.linalg.norm(x), 1e-300)
        self.stats["nc_tries"] = self.stats.get("nc_tries", 0) + 1
        if not float(x @ self.pattern.matvec(H, x)) < 0:
            return None
        x = x if float(F @ x) >= 0 else -x
        x /= max(float(np.max(np.linalg.norm(x.reshape(n, d), axis=1))), 1e-300)
        pairs = nl.pairs if nl is not None else nb.all_pairs(n)
        best_t, best_u, t = 0.0, ev["U"], radius
        while t <= self.radius_max:
            Rt = R + t * x.reshape(n, d)
            if stale(Rt):
                break
            Ut = float(_host._energy_at(state, pairs, Rt))
            self.stats["ray_evaluations"] += 1
            if not Ut < best_u:
                break
            best_t, best_u, t = t, Ut, 2.0 * t
        target = evn["U"] if good else ev["U"]
        if best_t == 0.0 or not best_u < target - 1e-12 * abs(ev["U"]) - 4.0 * ev["u_err"]:
            return None
        self.stats["nc_steps"] = self.stats.get("nc_steps", 0) + 1
        Rt = R + best_t * x.reshape(n, d)
        return Rt, self._eval(state, nl, Rt), best_t


def start_state(tag):
    path = os.path.join(ROOT, "data", "power", "n1024", f"{tag}.h5")
    seed = int(tag[1:].split("m")[0])
    grp = RUN.format(seed=seed)
    with h5py.File(path, "r") as f:
        last = max(f[grp], key=lambda k: int(k.split("_")[1]))
    return io.load_state(path, f"{grp}/{last}"), f"{path}:{grp}/{last}"


def run_variant(variant, state, schedule, strain):
    cls = _host.Minimiser
    if variant == "fire-100":
        cls = type("M", (_host.Minimiser,), dict(fire_after=100))
    elif variant != "shifted":
        cls = type("M", (CurvatureMinimiser,), dict(when=variant.split("-")[-1]
                                                    if "-" in variant else "shifted"))
    _curve.Minimiser = cls
    try:
        c0 = time.process_time()
        curve, _, _, st = shear_curve_host(state, direction=1, schedule=schedule,
                                           strain_max=strain, save_at=(),
                                           return_stats=True)
        cpu = time.process_time() - c0
    finally:
        _curve.Minimiser = _host.Minimiser
    st = dict(st)
    return dict(cpu_s=cpu, newton_steps=st["newton_steps"],
                factorisations=st["factorisations"],
                energy_only=st.get("ray_evaluations", 0), nc_steps=st.get("nc_steps", 0),
                fire_iterations=st.get("fire_iterations", 0), points=len(curve["strain"]),
                unconverged=int(np.sum(~np.asarray(curve["converged"], bool))),
                strain=np.asarray(curve["strain"]).tolist(),
                tau=np.asarray(curve["tau"]).tolist())


def tau_difference(a, b):
    sa, sb = np.asarray(a["strain"]), np.asarray(b["strain"])
    common, ia, ib = np.intersect1d(np.round(sa, 12), np.round(sb, 12), return_indices=True)
    if not len(common):
        return float("nan")
    ta, tb = np.asarray(a["tau"])[ia], np.asarray(b["tau"])[ib]
    return float(np.max(np.abs(ta - tb)) / max(np.max(np.abs(ta)), 1e-300))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tags", nargs="+", default=["s100m2", "s101m4.5"])
    ap.add_argument("--strain", type=float, default=0.003)
    a = ap.parse_args(argv)
    if not 0 < a.strain <= 0.04:
        ap.error(f"--strain: must lie in (0, 0.04], got {a.strain}")
    with open(os.path.join(ROOT, "reproductions", "power_runs", "config.toml"), "rb") as f:
        schedule = host_schedule(check_spec(dict(tomllib.load(f)["scan"])))
    rows = []
    for tag in a.tags:
        state, src = start_state(tag)
        run_variant("shifted", state, schedule, 2e-5)  # compile once, outside the timings
        res = {v: run_variant(v, state, schedule, a.strain) for v in VARIANTS}
        for v in VARIANTS:
            r = res[v]
            r.update(tag=tag, start=src, variant=v,
                     tau_diff=tau_difference(res["shifted"], r),
                     load=os.getloadavg()[0])
            rows.append(r)
            print(f"{tag} {v}: cpu {r['cpu_s']:.1f} s, newton {r['newton_steps']}, "
                  f"nc steps {r['nc_steps']}, points {r['points']}", flush=True)
    write(rows, a)


def write(rows, a):
    out = os.path.join(HERE, "results")
    with open(os.path.join(out, "curvature.json"), "w") as f:
        json.dump(dict(strain=a.strain, rows=rows), f, indent=1)
    lines = [
        "# Negative curvature in the host Newton: the shifted step alone vs eigenvector "
        "line searches (and FIRE sooner)", "",
        f"Command: `python benchmarks/bench_curvature.py --tags {' '.join(a.tags)} "
        f"--strain {a.strain}`. Each row continues the kappa_m = 0, R curve of a committed "
        "N = 1024 power packing from its state at Gamma = 0.0096 (just above shear "
        f"jamming, z_nr ~ 4) for {a.strain} more strain; one process, one thread, "
        "variants in turn (2 shared cores: CPU seconds are the comparable column). "
        "tau diff: largest |tau - tau(shifted)| at the strains both recorded, over "
        "max |tau|.", "",
        "| packing | variant | CPU s | Newton steps | factorisations | energy-only evals "
        "| line-search steps | FIRE | points | unconverged | tau diff | CPU / shifted |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    base = {r["tag"]: r for r in rows if r["variant"] == "shifted"}
    for r in rows:
        lines.append(
            f"| {r['tag']} | {r['variant']} | {r['cpu_s']:.1f} | {r['newton_steps']} | "
            f"{r['factorisations']} | {r['energy_only']} | {r['nc_steps']} | "
            f"{r['fire_iterations']} | {r['points']} | {r['unconverged']} | "
            f"{r['tau_diff']:.1e} | {r['cpu_s'] / base[r['tag']]['cpu_s']:.2f} |")
    with open(os.path.join(out, "curvature.md"), "w") as f:
        f.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
