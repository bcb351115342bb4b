"""Cost of one quasi-static shear curve: the code at 205e916 vs this checkout, side by side.

    python benchmarks/bench_curve.py --base /path/to/worktree@205e916 [--n 512]
        [--packings s0m8 s0m9] [--kappa 0 1e-7 1e-6] [--strain-max 0.2] [--only new|old]
        [--runs DIR] [--factor] [--reuse-only] [--tag NAME]

Every curve runs in its own process (``_curve_worker.py``, one core: OMP / XLA threads 1,
compile cache off), old with PYTHONPATH=--base and the committed curves' settings, new with
this checkout and its defaults, both from the state the committed result file
(data/state_point/n<N>/<packing>.h5) saved at
strain 0. Records are kept in --runs (default results/curve_runs/) and reused, so a long
old curve is run once; the table says when each record was made and the host's load then.
Columns: wall and CPU time per curve (compilation included), Newton steps and factorisations over
every strain step (discarded refinement substeps included), FIRE iterations, recorded
points, points per half decade of stress in the stiffening regime (from the first point with
a contact network, z_nr > 0, to 10x the stress at the first point with z_nr >= 2d), and
unconverged points. ``--factor`` adds the factorisation timings on the packing's Hessian.
Writes results/curve.json and results/curve.md.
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
ROOT = os.path.dirname(HERE)
RESULTS = os.path.join(HERE, "results")
KEY = "runs/phieq0.86_phi0.885_eps0_gprep0_train0x0_post0/s{seed}/k{k}/R"


def result_file(n, ptag):
    """The committed shear curves of packing ``ptag`` (data/state_point/, where the
    reproductions keep them)."""
    return os.path.join(ROOT, "data", "state_point", f"n{n}", f"{ptag}.h5")


def env_for(path):
    e = dict(os.environ, PYTHONPATH=path, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1",
             MKL_NUM_THREADS="1", JAXCOMPOSITE_CACHE="off",
             XLA_FLAGS="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")
    return e


def run_worker(code, tree, dst):
    """Run the Python source ``code`` in its own process on checkout ``tree`` (one thread,
    :func:`env_for`), from the folder of ``dst`` (``python -c`` puts the cwd first on
    sys.path, so away from any checkout), and return the JSON it wrote to ``dst``."""
    subprocess.run([sys.executable, "-c", code], env=env_for(tree), check=True,
                   cwd=os.path.dirname(dst), stdout=subprocess.DEVNULL)
    with open(dst) as f:
        return json.load(f)


def run_one(code, src, h5, key, out, strain_max):
    t0 = time.time()
    load = os.getloadavg()[0]
    cmd = [sys.executable, os.path.join(HERE, "_curve_worker.py"), h5, key, "--code", code,
           "--strain-max", str(strain_max), "--json", out + ".tmp"]
    subprocess.run(cmd, env=env_for(src), check=True)
    with open(out + ".tmp") as f:
        rec = json.load(f)
    rec.update(started_utc=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(t0)),
               load_at_start=load, load_at_end=os.getloadavg()[0])
    with open(out, "w") as f:
        json.dump(rec, f)
    os.remove(out + ".tmp")
    return rec


def stiffening_density(c, d=2):
    """(points per half decade, min points in one half-decade bin, half decades) between the
    first point with z_nr > 0 and the first point past 10x tau at z_nr >= 2d."""
    tau, z = np.asarray(c["tau"]), np.asarray(c["z_nr"])
    lo = np.nonzero(z > 0)[0]
    iso = np.nonzero(z >= 2 * d)[0]
    if not lo.size or not iso.size:
        return None
    a = int(lo[0])
    t_lo = tau[a]
    t_hi = 10 * tau[iso[0]]
    past = np.nonzero((tau >= t_hi) & (np.arange(tau.size) > iso[0]))[0]
    if not past.size or not t_lo > 0:
        return None
    b = int(past[0])
    seg = tau[a:b + 1]
    hd = 2 * np.log10(t_hi / t_lo)
    bins = np.floor(2 * np.log10(np.clip(seg, t_lo, t_hi) / t_lo)).astype(int)
    counts = np.bincount(bins[bins < int(np.ceil(hd))], minlength=max(int(np.floor(hd)), 1))
    full = counts[:max(int(np.floor(hd)), 1)]
    return dict(per_half_decade=float(seg.size / hd), min_bin=int(full.min()),
                half_decades=float(hd), strain_range=[float(c["strain"][a]),
                                                      float(c["strain"][b])])


def tau_before_drop(old, new):
    """max relative |tau_new - tau_old| at the old curve's strains before its first stress
    drop (new interpolated linearly in strain between its own points)."""
    so, to = np.abs(np.asarray(old["strain"])), np.asarray(old["tau"])
    sn, tn = np.abs(np.asarray(new["strain"])), np.asarray(new["tau"])
    drop = np.nonzero(np.diff(to) < 0)[0]
    end = int(drop[0]) + 1 if drop.size else to.size
    m = (so[:end] > 0) & (so[:end] <= sn.max())
    if not m.any():
        return None
    ti = np.interp(so[:end][m], sn, tn)
    return float(np.max(np.abs(ti - to[:end][m]) / np.maximum(np.abs(to[:end][m]), 1e-300)))


def factor_timings(h5, key):
    """ms per factorisation (+ solve) of each backend on the saved last state's Hessian."""
    import jax

    jax.config.update("jax_enable_x64", True)
    sys.path.insert(0, ROOT)
    import h5py

    import jaxcomposite as jc
    from jaxcomposite.mechanics import _hessian as hs
    from jaxcomposite.mechanics import _neighbors as nb
    from jaxcomposite.mechanics import _sparse

    with h5py.File(h5, "r") as f:
        g = f[key]["states"]
        st = jc.io.load_state(g[sorted(g, key=lambda s: int(s.split("_")[1]))[-1]])
    nl = nb.allocate(st.positions, st.cell, st.diameters)
    b = hs.bonds(st, nl.pairs)
    i, j, K = (np.asarray(x) for x in (b.i, b.j, b.K))
    on = np.any(K != 0, axis=(1, 2))
    n, d = st.positions.shape
    pat = _sparse.Pattern(n, d, np.stack([i[on], j[on]], 1))
    H = pat.assemble(pat.scatter(i[on], j[on]), K[on])
    H[pat.diag] += 1e-6 * np.mean(H[pat.diag])
    rhs = np.ones(n * d)
    out = {"nnz": pat.nnz}
    for be in ("superlu", "banded", "qdldl", "cholmod"):
        if (be == "qdldl" and not _sparse.have_qdldl()) or \
                (be == "cholmod" and not _sparse.have_cholmod()):
            continue
        fac = _sparse.factorisation(pat, be)
        fac.factor(H)
        t0 = time.perf_counter()
        for _ in range(20):
            fac.factor(H)
            fac.solve(rhs)
        out[be] = (time.perf_counter() - t0) / 20 * 1e3
        if be == "banded":
            out["bandwidth"] = fac.bw
    return out


def curve_rows(a, n, ptag, gmax):
    """Rows (old / new records, run where missing) of one packing at size n."""
    rows = []
    seed = ptag.split("m")[0][1:]
    h5 = result_file(n, ptag)
    for k in a.kappa:
        key = KEY.format(seed=seed, k=k)
        recs = {}
        for code, src in (("old", a.base), ("new", ROOT)):
            out = os.path.join(a.runs, f"{code}_n{n}_{ptag}_k{k}_g{gmax:g}.json")
            if os.path.exists(out):
                with open(out) as f:
                    recs[code] = json.load(f)
            elif a.only in (None, code) and src is not None and not a.reuse_only:
                recs[code] = run_one(code, src, h5, key, out, gmax)
        row = dict(n=n, packing=ptag, kappa_m=float(k), strain_max=gmax)
        for code, r in recs.items():
            row[code] = {q: r.get(q) for q in ("wall_s", "cpu_s", "newton_steps",
                                               "factorisations",
                                               "fire_iterations", "fallback_iterations",
                                               "points", "unconverged", "started_utc",
                                               "load_at_start", "load_at_end")}
            row[code]["stiffening"] = stiffening_density(r["curves"])
        if "old" in recs and "new" in recs:
            row["speedup"] = recs["old"]["wall_s"] / recs["new"]["wall_s"]
            if recs["old"].get("cpu_s") and recs["new"].get("cpu_s"):
                row["speedup_cpu"] = recs["old"]["cpu_s"] / recs["new"]["cpu_s"]
            row["tau_rel_diff_before_first_drop"] = tau_before_drop(recs["old"]["curves"],
                                                                    recs["new"]["curves"])
        if a.factor:
            row["factor_ms"] = factor_timings(h5, key)
        rows.append(row)
    return rows


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--base", default=None, help="worktree of the baseline commit (old code)")
    ap.add_argument("--n", type=int, nargs="+", default=[512],
                    help="sizes; a packing missing at a size is skipped")
    ap.add_argument("--packings", nargs="+", default=["s0m8"])
    ap.add_argument("--kappa", nargs="+", default=["0", "1e-07", "1e-06"])
    ap.add_argument("--strain-max", type=float, nargs="+", default=[0.2],
                    help="one per --n (or one for all)")
    ap.add_argument("--note", default="", help="a line appended to the table")
    ap.add_argument("--only", choices=("old", "new"), default=None)
    ap.add_argument("--runs", default=os.path.join(RESULTS, "curve_runs"))
    ap.add_argument("--factor", action="store_true")
    ap.add_argument("--reuse-only", action="store_true",
                    help="tabulate the records in --runs; run nothing")
    ap.add_argument("--tag", default="curve")
    a = ap.parse_args()
    os.makedirs(a.runs, exist_ok=True)
    rows = []
    smax = a.strain_max if len(a.strain_max) == len(a.n) else a.strain_max[:1] * len(a.n)
    for n, gmax in zip(a.n, smax):
        for ptag in a.packings:
            if os.path.exists(result_file(n, ptag)):
                rows += curve_rows(a, n, ptag, gmax)
    with open(os.path.join(RESULTS, f"{a.tag}.json"), "w") as f:
        json.dump(dict(args=vars(a), rows=rows), f, indent=1)
    md = table(rows) + (f"\n{a.note}\n" if a.note else "")
    with open(os.path.join(RESULTS, f"{a.tag}.md"), "w") as f:
        f.write(md)
    print(md)


def _fmt(r, k, spec="{:.0f}"):
    v = r.get(k) if r else None
    return "-" if v is None else spec.format(v)


def table(rows):
    out = ["# One shear curve: baseline (205e916) vs host trust-region path\n",
           "One core per curve (OMP/XLA threads 1), compilation included, each curve in its "
           "own process; load = the host's 1-min load average when the curve started (2 "
           "cores shared with other jobs: walls are upper bounds, the counts are exact).\n",
           "| N | packing | kappa_m | strain max | code | wall s | CPU s | Newton | factorisations "
           "| FIRE "
           "| points "
           "| pts / half dec. (min bin) | unconv. | load | speedup |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for row in rows:
        for code in ("old", "new"):
            r = row.get(code)
            if r is None:
                continue
            st = r.get("stiffening")
            dens = "-" if not st else f"{st['per_half_decade']:.1f} ({st['min_bin']})"
            fire = r.get("fire_iterations")  # new: event descents + fallback
            if code == "new":
                fire = (r.get("fire_iterations") or 0) + (r.get("fallback_iterations") or 0)
            sp = ""
            if code == "new" and "speedup" in row:
                sp = f"{row['speedup']:.1f}x wall" + (f", {row['speedup_cpu']:.1f}x CPU"
                                                      if "speedup_cpu" in row else "")
            out.append(f"| {row['n']} | {row['packing']} | {row['kappa_m']:g} | "
                       f"{row['strain_max']:g} | {code} | "
                       f"{_fmt(r, 'wall_s', '{:.1f}')} | {_fmt(r, 'cpu_s', '{:.1f}')} | "
                       f"{_fmt(r, 'newton_steps')} | "
                       f"{_fmt(r, 'factorisations')} | {fire if fire is not None else '-'} | "
                       f"{_fmt(r, 'points')} | {dens} | {_fmt(r, 'unconverged')} | "
                       f"{_fmt(r, 'load_at_start', '{:.1f}')} | {sp} |")
    diffs = [(r["packing"], r["kappa_m"], r["tau_rel_diff_before_first_drop"]) for r in rows
             if r.get("tau_rel_diff_before_first_drop") is not None]
    if diffs:
        out.append("\ntau of the new curve (interpolated linearly between its points) at the "
                   "old curve's strains before the old curve's first stress drop, max relative "
                   "difference: " + ", ".join(f"{p} kappa_m {k:g}: {v:.1e}" for p, k, v in diffs)
                   + " (interpolation error included; the same-strain check is "
                   "tests/test_host_newton.py).")
    fac = [(r["packing"], r["kappa_m"], r["factor_ms"]) for r in rows if "factor_ms" in r]
    if fac:
        out.append("\nFactorisation + solve, ms, on the last saved state's Hessian (+1e-6 "
                   "mean-diagonal shift): " + "; ".join(
                       f"{p} kappa_m {k:g}: " + ", ".join(f"{b} {v:.2f}" if isinstance(v, float)
                                                           else f"{b} {v}" for b, v in f.items())
                       for p, k, f in fac))
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    main()
