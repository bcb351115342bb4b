"""Shear modulus G: speed against error of linear response, finite differences, jax-md.

Methods, all on the same state and the same candidate pairs (all pairs for N <= 512, a fresh
skin-0.3 neighbour list above), warm wall time (compile excluded, min of repeats):

* ``dense``      ``response(state, pairs, method='dense')`` (LU + 3 refinement steps;
                 skipped above N = 1024, i.e. N d > 2048: O((N d)^3));
* ``cg`` rtol    ``response(..., method='cg', rtol)``, block-Jacobi preconditioned CG;
* ``fd`` dGamma  central difference (tau(+dG) - tau(-dG)) / (2 dG), each side an affine
                 shear step re-relaxed with the package default (``relax``, Newton-first,
                 criterion min(5e-13, 1e-9 f_s)); time = 2 relaxations + 2 stress evaluations;
* ``jaxmd`` tol  ``jax_md.elasticity.athermal_moduli`` (tether 1e-12, unpreconditioned CG
                 with ``cg_tol``) on the same energy function and pairs; its C_xyxy is an
                 elastic constant of the *linear symmetric* strain (F = I + g(e_x e_y^T +
                 e_y e_x^T), C = (1/4) d^2W/dg^2, see its ``_convert_responses...``), not of
                 Green-Lagrange strain, so it is converted to dtau/dGamma of the pre-stressed
                 state with G = C_xyxy + (sigma_xx - 3 sigma_yy)/4
                 (``jaxcomposite.response.athermal_relation(strain='linear')``); the packings
                 here are jammed (stressed), so the pre-stress term matters.

Reference: CG at rtol 1e-14 restarted from its own solution (iterative refinement: each
restart recomputes the true residual) until the residual stops decreasing; for N <= 1024 it
is checked against the dense solve. Error = |G - G_ref| / |G_ref|.

States (2D, paper's size distribution): random positions at phi = 0.86 relaxed with Hertz
(jammed, kappa_m = 0), and that packing cured with kappa_m = 1e-7 and 1e-5 (springs at rest,
so it stays relaxed).

Run: python benchmarks/bench_response.py [--quick]
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

import _common as C
import jaxcomposite as jc
from jaxcomposite import hessian as hs
from jaxcomposite import linsolve
from jaxcomposite import relax_module as rx
from jaxcomposite import response_module as rs
from jaxcomposite.cell import volume
from jaxcomposite.energy import energy

resp = jax.jit(rs.response, static_argnames=("method", "with_G"))


@jax.jit
def _ref_step(state, pairs, x0, rtol):
    n, d = state.positions.shape
    b = hs.bonds(state, pairs)
    from jaxcomposite.contacts import contact_info

    ci = contact_info(state, pairs)
    act = rs.active_particles(state, ci.rattler)
    xi = hs.shear_xi(b, n)
    u, info = linsolve.solve_cg(b, -xi, act, rtol=rtol, x0=x0)
    G = hs.shear_born(b) / volume(state.cell) + jnp.vdot(xi, u) / volume(state.cell)
    return u, G, info.residual, info.iterations


def reference_G(state, pairs, restarts: int = 6):
    """Independent reference: the numpy pseudo-inverse of the full Hessian (rattler
    degrees of freedom included, translations as zero modes) for N <= 1024; above, CG at
    rtol 1e-14 with restarts."""
    n, d = state.positions.shape
    if n <= 1024:
        b = hs.bonds(state, pairs)
        H = np.asarray(hs.dense(b, n))
        xi = np.asarray(hs.shear_xi(b, n)).reshape(-1)
        V = float(volume(state.cell))
        Hp = np.linalg.pinv(H, rcond=1e-13, hermitian=True)
        G = (float(hs.shear_born(b)) - xi @ Hp @ xi) / V
        return float(G), float("nan"), 0
    u = jnp.zeros_like(state.positions)
    best = (None, np.inf, 0)
    its = 0
    for _ in range(restarts):
        u, G, res, it = _ref_step(state, pairs, u, 1e-14)
        its += int(it)
        if float(res) < best[1] * 0.9:
            best = (float(G), float(res), its)
        else:
            break
    return best


def jaxmd_fn(state, pairs, cg_tol):
    from jax_md import elasticity

    d = state.positions.shape[-1]

    def efn(R, perturbation=None, **kw):
        P = jnp.eye(d, dtype=jnp.float64) if perturbation is None else perturbation
        return energy(state, pairs, positions=R @ P.T, cell=P @ state.cell)

    emt = elasticity.athermal_moduli(efn, tether_strength=1e-12, cg_tol=cg_tol,
                                     check_convergence=True)

    @jax.jit
    def run(R, cell):
        with jax.numpy_dtype_promotion("standard"):
            Cm, conv = emt(R, cell)
        return Cm[0, d - 1, 0, d - 1], conv

    return run


def fd_G(state, nl, h):
    pairs = None
    taus = []
    for sgn in (1, -1):
        s, nl2, info = rx.relax(jc.shear(state, sgn * h), nl)
        pairs = nl2.pairs if nl2 is not None else jc.all_pairs(state.n)
        r = resp(s, pairs, method="cg", with_G=False)
        taus.append(r.tau)
        conv = bool(info.converged)
    return (taus[0] - taus[1]) / (2 * h), conv


def run_case(n, kappa, quick, rows):
    s = C.jammed(n, 0.86, seed=0)
    if kappa > 0:
        s = C.cured(s, kappa)
    pairs, nl = C.pairs_for(s)
    t0 = time.perf_counter()
    G_ref, res_ref, it_ref = reference_G(s, pairs)
    t_ref = time.perf_counter() - t0
    base = dict(n=n, kappa=kappa, G_ref=G_ref, ref_residual=res_ref)
    C.log(f"[N={n} kappa={kappa:g}] G_ref {G_ref:.12g} residual {res_ref:.2e} "
          f"({it_ref} CG its, {t_ref:.1f} s incl. compile)")

    def add(method, param, t, G, extra=None):
        err = abs(G - G_ref) / abs(G_ref)
        row = dict(base, method=method, param=param, wall=t, G=G, rel_err=err)
        row.update(extra or {})
        rows.append(row)
        C.log(f"  {method:6s} {str(param):8s} {t:9.4f} s  G {G:.12g}  err {err:.2e}  "
              f"{extra or ''}")

    reps = 2 if quick else 3
    if n <= 1024:
        t, r, _ = C.timed(lambda: resp(s, pairs, method="dense", rtol=1e-12), reps)
        add("dense", "-", t, float(r.G), dict(residual=float(r.solve.residual)))
    for rtol in (1e-6, 1e-8, 1e-10, 1e-12):
        t, r, _ = C.timed(lambda: resp(s, pairs, method="cg", rtol=rtol), reps)
        add("cg", rtol, t, float(r.G), dict(residual=float(r.solve.residual),
                                            iters=int(r.solve.iterations)))
    for h in ((1e-5, 1e-6) if quick else (1e-4, 1e-5, 1e-6, 1e-7)):
        t, (G, conv), _ = C.timed(lambda: fd_G(s, nl, h), 1)
        add("fd", h, t, float(G), dict(conv=conv))
    tols = (1e-10,) if quick else (1e-6, 1e-10)
    for tol in tols:
        fn = jaxmd_fn(s, pairs, tol)
        t1 = time.perf_counter()
        c, conv = C.block(fn(s.positions, s.cell))  # compile + first run
        t_first = time.perf_counter() - t1
        t, (c, conv), _ = C.timed(lambda: fn(s.positions, s.cell), 1 if t_first > 20 else 2,
                                  warm=False)
        r0 = resp(s, pairs, method="cg", with_G=False)
        G = float(rs.athermal_relation(r0.stress, c, strain="linear"))
        add("jaxmd", tol, t, G, dict(conv=bool(conv), C_xyxy=float(c)))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="N = 256 only, fewer parameters")
    ap.add_argument("--sizes", type=int, nargs="*", default=None)
    args = ap.parse_args()
    sizes = args.sizes or ([256] if args.quick else [256, 1024, 4096])
    kappas = (0.0, 1e-5) if args.quick else (0.0, 1e-7, 1e-5)
    rows = []
    t0 = time.perf_counter()
    for n in sizes:
        for k in kappas:
            run_case(n, k, args.quick, rows)
            C.log(f"  elapsed {time.perf_counter() - t0:.0f} s")

    # summary: fastest method with rel_err <= 1e-9 per case, and speed-up vs jax-md
    summ = []
    for n in sizes:
        for k in kappas:
            rr = [r for r in rows if r["n"] == n and r["kappa"] == k]
            good = [r for r in rr if r["rel_err"] <= 1e-9 and r["method"] in ("dense", "cg")]
            best = min(good, key=lambda r: r["wall"]) if good else None
            jm = [r for r in rr if r["method"] == "jaxmd"]
            jbest = min(jm, key=lambda r: r["rel_err"]) if jm else None
            fds = [r for r in rr if r["method"] == "fd"]
            fbest = min(fds, key=lambda r: r["rel_err"]) if fds else None
            summ.append(dict(
                n=n, kappa=k, G_ref=rr[0]["G_ref"],
                lr=f"{best['method']} {best['param']}" if best else "none",
                lr_wall=best["wall"] if best else None, lr_err=best["rel_err"] if best else None,
                fd=f"dG={fbest['param']}" if fbest else "-",
                fd_wall=fbest["wall"] if fbest else None,
                fd_err=fbest["rel_err"] if fbest else None,
                jm=f"tol={jbest['param']}" if jbest else "-",
                jm_wall=jbest["wall"] if jbest else None,
                jm_err=jbest["rel_err"] if jbest else None,
                speedup=(jbest["wall"] / best["wall"]) if (best and jbest) else None))
    md = [f"# bench_response ({'quick' if args.quick else 'full'})", "",
          "G of jammed 2D packings (phi = 0.86, kappa_m = 0) and their cured versions. "
          "Warm wall times (s); rel err against an independent reference (numpy pseudo-inverse of the full Hessian for N <= 1024, CG rtol 1e-14 above). "
          "`lr` = fastest package linear response with rel err <= 1e-9; `jax-md` = "
          "athermal_moduli on the same energy and pairs, converted with "
          "G = C_xyxy + (sigma_xx - 3 sigma_yy)/4; `fd` = best finite difference.", "",
          "## Summary (targets: rel err <= 1e-9, >= 10x faster than athermal_moduli at "
          "N >= 4096)", "",
          C.md_table(summ, [("n", "N"), ("kappa", "kappa_m"), ("G_ref", "G_ref"),
                            ("lr", "lr method"), ("lr_wall", "lr s"), ("lr_err", "lr err"),
                            ("jm", "jax-md"), ("jm_wall", "jax-md s"), ("jm_err", "jax-md err"),
                            ("speedup", "speed-up vs jax-md"), ("fd", "best fd"),
                            ("fd_wall", "fd s"), ("fd_err", "fd err")]),
          "", "## All runs", "",
          C.md_table(rows, [("n", "N"), ("kappa", "kappa_m"), ("method", "method"),
                            ("param", "rtol / dGamma / cg_tol"), ("wall", "wall s"),
                            ("G", "G"), ("rel_err", "rel err"), ("residual", "solve residual"),
                            ("iters", "CG its"), ("conv", "converged")])]
    if not args.quick:
        md += ["", "Skipped: dense above N = 1024 (O((N d)^3) time, (N d)^2 memory); "
               "N = 16000 (preparing the jammed packing and jax-md's unpreconditioned CG "
               "exceed the 15-minute budget on this 2-core machine)."]
    C.write_results("response", {"rows": rows, "summary": summ}, "\n".join(md), args.quick)


if __name__ == "__main__":
    main()
