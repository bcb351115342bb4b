"""Inverse design of training protocols: gradients through quasi-static protocols.

The protocol (SPEC §4), with a fixed number of quasi-static steps per stage:

    packing -> [rescale to phi] -> [pure shear eps, n1 steps] -> [pre-shear Gamma_prep, n2]
      -> [cyclic training amplitude A: cycles x (A, -2A, A) in quarter steps]
      -> cure (springs on Voronoi neighbours, rest lengths = current distances, kappa_m,
         spring weights) -> [post-cure pure shear eps_post, n3]
      -> measurement: simple shear along ``strains`` in each direction (+1 R / -1 L),
         recording tau (signed by the direction) and G at every point.

theta = {phi, eps, gamma_prep, amplitude, kappa_m, eps_post} (scalars) plus optionally
``spring_weights`` (S, M) (a per-spring stiffness field on the cured topology).

Forward: a host loop of jitted, sample-vmapped steps (affine F_k(theta), then the minimiser
:func:`jaxcomposite.relax.relax_core`), keeping the converged positions (the tape).
Backward: the same steps in reverse, each a VJP of the step written with
:func:`jaxcomposite.implicit.at_minimum` (implicit adjoint H lambda = Q g, no minimiser
iterations differentiated) and of the observables tau, G = Born - Xi^T H^+ Xi
(:func:`jaxcomposite.implicit.pinv_solve`). The cure is differentiable through the positions
(rest lengths); the Voronoi topology is computed on the host and not differentiated.

Events (non-smooth points), detected at every step and returned with the gradient:
``contact_change`` (load-bearing contact set differs from the previous step),
``near_contact`` (a contact overlap or an active gap below ``1e-8``: the Hertz third
derivative ~ x^(-1/2) is singular there), ``unstable`` (lowest non-trivial Hessian
eigenvalue <= 0, dense eigvalsh for N d <= 600), ``not_converged``; at the cure,
a ValueError if the Voronoi springs exceed the padded capacity. Gradients are exact on smooth segments (no events).
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import _design_objectives as obj_
from . import hessian as hs
from . import implicit as im
from . import neighbors as nb
from ._state import State
from .cell import deform, packing_fraction, pure_shear, simple_shear, volume
from .contacts import contact_info, pair_vectors
from .relax import RelaxParams, relax_core
from .response import stress_tau_pressure

SCALARS = obj_.PARAMS
NEAR = 1e-8


class Protocol(NamedTuple):
    n_eps: int = 1
    n_prep: int = 1
    cycles: int = 0
    n_quarter: int = 1
    n_post: int = 1
    strains: tuple = (1e-4, 3e-4, 1e-3, 3e-3, 1e-2)
    directions: tuple = (1,)
    phi_step: bool = True


def _fl(st: State) -> dict:
    return {k: getattr(st, k) for k in im._FLOATS}


def _st(fl: dict, springs) -> State:
    return State(springs=springs, **fl)


def observables(st: State, pairs, method="dense"):
    """(tau, G, pressure) of a force-balanced state, differentiable (third derivatives)."""
    n = st.positions.shape[0]
    V = volume(st.cell)
    b = hs.bonds(st, pairs)
    _, tau, p = stress_tau_pressure(b, V)
    xi = hs.shear_xi(b, n)
    act = jax.lax.stop_gradient(im.active_set(st, pairs))
    u = im.pinv_solve(st, pairs, -xi, act, method=method)
    return jnp.stack([tau, hs.shear_born(b) / V + jnp.vdot(xi, u) / V, p])


def _diagnose(st: State, pairs, eig: bool):
    n = st.positions.shape[0]
    ci = contact_info(st, pairs)
    act = im.active_set(st, pairs)
    i, j = pairs.idx[:, 0], pairs.idx[:, 1]
    r = jnp.linalg.norm(pair_vectors(st, pairs), axis=-1)
    x = 1.0 - r / (0.5 * (st.diameters[i] + st.diameters[j]))
    both = pairs.valid & act[i] & act[j]
    bear = ci.in_contact & both
    keys = jnp.sort(jnp.where(bear, i * n + j, n * n))
    margin = jnp.min(jnp.where(both, jnp.abs(x), jnp.inf))
    lam = im.lowest_eigenvalue(st, pairs, act) if eig else jnp.asarray(jnp.nan)
    scale = jnp.mean(jnp.trace(hs.diagonal_blocks(hs.bonds(st, pairs), n), axis1=1, axis2=2))
    return keys, margin, lam / jnp.maximum(scale, 1e-300)


def _fwd_one(st, F, p, eig, obs, method):
    s0 = deform(st, F)
    s1, _, info = relax_core(s0, None, p)
    pairs = nb.all_pairs(st.positions.shape[0])
    o = observables(s1, pairs, method) if obs else jnp.zeros((3,))
    return s1.positions, info.converged, _diagnose(s1, pairs, eig), o


@partial(jax.jit, static_argnames=("p", "eig", "obs", "method"))
def _fwd(st, F, p, eig, obs, method):
    return jax.vmap(lambda s: _fwd_one(s, F, p, eig, obs, method))(st)


@partial(jax.jit, static_argnames=("cfg", "obs", "method"))
def _bwd(fl, springs, F, R, ct_fl, ct_o, cfg, obs, method):
    def one(fl, sp, R, ctf, cto):
        pairs = nb.all_pairs(R.shape[0])

        def f(fl, F):
            st = im.at_minimum(deform(_st(fl, sp), F), pairs, R, cfg)
            o = observables(st, pairs, method) if obs else jnp.zeros((3,))
            return _fl(st), o

        return jax.vjp(f, fl, F)[1]((ctf, cto))

    a, b = jax.vmap(one)(fl, springs, R, ct_fl, ct_o)
    return a, jnp.sum(b, axis=0)


def _cure_fl(fl, springs, mask, kappa, w):
    st = _st(fl, springs)
    l = jnp.linalg.norm(pair_vectors(st, nb.Pairs(springs, mask)), axis=-1)
    return {**fl, "rest_lengths": jnp.where(mask, l, 1.0), "kappa_m": kappa,
            "spring_weights": jnp.where(mask, w, 0.0)}


_cure_j = jax.jit(jax.vmap(_cure_fl, in_axes=(0, 0, 0, None, 0)))


@jax.jit
def _cure_vjp(fl, springs, mask, kappa, w, ct):
    f = jax.vmap(_cure_fl, in_axes=(0, 0, 0, None, 0))
    return jax.vjp(lambda a, k, ww: f(a, springs, mask, k, ww), fl, kappa, w)[1](ct)


def pre_Fs(theta, proto: Protocol, phi0, d):
    """Deformation gradients of the pre-cure steps, (K, d, d), differentiable in theta."""
    Fs = []
    if proto.phi_step:
        Fs.append((phi0 / theta["phi"]) ** (1.0 / d) * jnp.eye(d))
    lam = (1.0 - theta["eps"]) ** (1.0 / proto.n_eps)
    Fs += [pure_shear(1.0 - lam, d)] * proto.n_eps
    Fs += [simple_shear(theta["gamma_prep"] / proto.n_prep, d)] * proto.n_prep
    q = theta["amplitude"] / proto.n_quarter
    for _ in range(proto.cycles):
        Fs += [simple_shear(q, d)] * proto.n_quarter + [simple_shear(-q, d)] * (
            2 * proto.n_quarter) + [simple_shear(q, d)] * proto.n_quarter
    return jnp.stack(Fs)


def post_Fs(theta, proto: Protocol, direction, d):
    lam = (1.0 - theta["eps_post"]) ** (1.0 / proto.n_post)
    Fs = [pure_shear(1.0 - lam, d)] * proto.n_post
    s = np.concatenate([[0.0], proto.strains])
    Fs += [simple_shear(direction * float(g), d) for g in np.diff(s)]
    return jnp.stack(Fs)


def _stack(states):
    return jax.tree_util.tree_map(lambda *x: jnp.stack(x), *states)


def spring_capacity(n: int, d: int) -> int:
    """Padded spring count: 3N in 2D (exact for generic points), 9N in 3D (mean ~7.8N)."""
    return 3 * n if d == 2 else 9 * n


def pad_packs(packs: State) -> State:
    """Give uncured packings the padded (zero-weight) spring arrays of the cured state, so
    every step of the protocol has the same shapes (one compilation)."""
    S, n, d = packs.positions.shape
    m = spring_capacity(n, d)
    return packs._replace(springs=jnp.tile(jnp.asarray([[0, 1]], jnp.int64), (S, m, 1)),
                          rest_lengths=jnp.ones((S, m)), spring_weights=jnp.zeros((S, m)),
                          kappa_m=jnp.zeros((S,)))


def cure_topology(positions, cell, m_max=None):
    """Host: Voronoi springs of each sample padded to a common M, (S, M, 2) and mask."""
    from .prepare.cure import voronoi_neighbors

    sp = [voronoi_neighbors(np.asarray(r), np.asarray(c)) for r, c in zip(positions, cell)]
    m = max(len(s) for s in sp) if m_max is None else m_max
    out = np.tile(np.asarray([[0, 1]], np.int64), (len(sp), m, 1))
    mask = np.zeros((len(sp), m), bool)
    for k, s in enumerate(sp):
        if len(s) > m:
            raise ValueError(f"cure: {len(s)} springs exceed the capacity {m}")
        out[k, : len(s)] = s
        mask[k, : len(s)] = True
    return jnp.asarray(out), jnp.asarray(mask)


class Tape(NamedTuple):
    pre: list  # [(fl_prev, R)] per pre-cure step
    cure: tuple  # (fl_pre, springs, mask)
    post: dict  # direction -> [(fl_prev, R)]
    Fpre: object
    Fpost: dict


def _events(stage, k, diag, conv, prev_keys, track=None):
    keys, margin, lam = (np.asarray(a) for a in diag)
    if track is not None:
        track["min_margin"] = np.minimum(track["min_margin"], margin)
        track["min_lambda"] = np.fmin(track["min_lambda"], lam)
    ev = []
    for s in range(keys.shape[0]):
        kinds = []
        if prev_keys is not None and not np.array_equal(keys[s], prev_keys[s]):
            kinds.append("contact_change")
        if margin[s] < NEAR:
            kinds.append("near_contact")
        if np.isfinite(lam[s]) and lam[s] <= 1e-12:
            kinds.append("unstable")
        if not bool(np.asarray(conv)[s]):
            kinds.append("not_converged")
        if kinds:
            ev.append({"stage": stage, "step": k, "sample": s, "kinds": kinds,
                       "margin": float(margin[s]), "lambda_min": float(lam[s])})
    return ev, keys


def simulate(theta: dict, packs: State, proto: Protocol, p: RelaxParams = RelaxParams(),
             method="dense", eig=None):
    """Forward protocol on a batch of packings (leading sample axis). Returns
    (curves {tau, G, pressure: (S, n_dir, K)}, events, tape)."""
    d = packs.positions.shape[-1]
    n = packs.positions.shape[-2]
    eig = (n * d <= 600) if eig is None else eig
    phi0 = packing_fraction(packs.diameters[0], packs.cell[0])
    th = {k: jnp.asarray(v, jnp.float64) for k, v in theta.items()}
    Fpre = pre_Fs(th, proto, phi0, d)
    packs = pad_packs(packs) if packs.springs.shape[-2] == 0 else packs
    st, events, keys, pre = packs, [], None, []
    S = packs.positions.shape[0]
    track = {"min_margin": np.full(S, np.inf), "min_lambda": np.full(S, np.nan)}
    for k, F in enumerate(Fpre):
        R, conv, diag, _ = _fwd(st, F, p, eig, True, method)
        pre.append((_fl(st), R))
        ev, keys = _events("pre", k, diag, conv, keys, track)
        events += ev
        st = st._replace(positions=R, cell=jnp.einsum("ij,sjk->sik", F, st.cell))
    springs, mask = cure_topology(st.positions, st.cell, spring_capacity(n, d))
    M = mask.shape[1]
    w = th.get("spring_weights", jnp.ones((S, M)))
    if w.shape != (S, M):
        raise ValueError(f"spring_weights: expected shape {(S, M)}, got {w.shape}")
    fl_pre = _fl(st)
    flc = _cure_j(fl_pre, springs, mask, th["kappa_m"], w)
    cured = _st(flc, springs)
    curves = {"tau": [], "G": [], "pressure": []}
    post, Fpost = {}, {}
    for r in proto.directions:
        Fp = post_Fs(th, proto, r, d)
        st, rows, post[r], keys = cured, [], [], None
        for k, F in enumerate(Fp):
            R, conv, diag, o = _fwd(st, F, p, eig, True, method)
            post[r].append((_fl(st), R))
            ev, keys = _events(f"post{r:+d}", k, diag, conv, keys, track)
            events += ev
            rows.append(np.asarray(o))
            st = st._replace(positions=R, cell=jnp.einsum("ij,sjk->sik", F, st.cell))
        Fpost[r] = Fp
        rows = np.stack(rows[proto.n_post:], axis=1)  # (S, K, 3)
        curves["tau"].append(r * rows[..., 0])
        curves["G"].append(rows[..., 1])
        curves["pressure"].append(rows[..., 2])
    curves = {k: np.stack(v, axis=1) for k, v in curves.items()}
    curves.update(track)  # smallest |overlap| of active pairs / lowest relative eigenvalue
    tape = Tape(pre, (fl_pre, springs, mask), post, Fpre, Fpost)
    return curves, events, tape


def backward(theta, tape: Tape, proto: Protocol, ct_tau, ct_G, d, phi0,
             cfg: im.AdjointConfig, method="dense"):
    """Reverse pass: d(loss)/d theta from cotangents of the curves (S, n_dir, K)."""
    th = {k: jnp.asarray(v, jnp.float64) for k, v in theta.items()}
    fl_pre, springs, mask = tape.cure
    ct_cured = None
    ct_th = {k: jnp.zeros_like(v) for k, v in th.items()}
    for ir, r in enumerate(proto.directions):
        steps = tape.post[r]
        ctf = jax.tree_util.tree_map(jnp.zeros_like, steps[-1][0])
        ctF = []
        for k in range(len(steps) - 1, -1, -1):
            fl, R = steps[k]
            co = jnp.zeros((ctf["positions"].shape[0], 3))
            km = k - proto.n_post
            if km >= 0:
                co = co.at[:, 0].set(r * ct_tau[:, ir, km]).at[:, 1].set(ct_G[:, ir, km])
            ctf, cF = _bwd(fl, springs, tape.Fpost[r][k], R, ctf, co, cfg, True, method)
            ctF.append(cF)
        ctF = jnp.stack(ctF[::-1])
        g = jax.vjp(lambda t: post_Fs(t, proto, r, d), th)[1](ctF)[0]
        ct_th = jax.tree_util.tree_map(jnp.add, ct_th, g)
        ct_cured = ctf if ct_cured is None else jax.tree_util.tree_map(jnp.add, ct_cured, ctf)
    S, M = mask.shape
    w = th.get("spring_weights", jnp.ones((S, M)))
    ctf, ck, cw = _cure_vjp(fl_pre, springs, mask, th["kappa_m"], w, ct_cured)
    ct_th["kappa_m"] = ct_th["kappa_m"] + ck
    if "spring_weights" in th:
        ct_th["spring_weights"] = ct_th["spring_weights"] + cw
    ctF = []
    sp0 = jnp.tile(jnp.asarray([[0, 1]], jnp.int64), (S, M, 1))
    for k in range(len(tape.pre) - 1, -1, -1):
        fl, R = tape.pre[k]
        ctf, cF = _bwd(fl, sp0, tape.Fpre[k], R, ctf, jnp.zeros((S, 3)), cfg, True, method)
        ctF.append(cF)
    if ctF:
        g = jax.vjp(lambda t: pre_Fs(t, proto, phi0, d), th)[1](jnp.stack(ctF[::-1]))[0]
        ct_th = jax.tree_util.tree_map(jnp.add, ct_th, g)
    return ct_th


def value_and_grad(theta, packs, proto, objective, p=RelaxParams(), method="dense"):
    """(loss, grad dict, report) of the ensemble objective (see _design_objectives)."""
    curves, events, tape = simulate(theta, packs, proto, p, method)
    tau, G = jnp.asarray(curves["tau"]), jnp.asarray(curves["G"])
    loss, (ct_tau, ct_G) = jax.value_and_grad(
        lambda t, g: obj_.ensemble_loss(objective, t, g), argnums=(0, 1))(tau, G)
    d = packs.positions.shape[-1]
    phi0 = packing_fraction(packs.diameters[0], packs.cell[0])
    cfg = im.AdjointConfig(params=p, method=method)
    grad = backward(theta, tape, proto, ct_tau, ct_G, d, phi0, cfg, method)
    value = obj_.ensemble_observable(objective, tau, G)
    return float(loss), grad, {"events": events, "curves": curves, "observable": value,
                               "smooth": not events}


def load_design_spec(path) -> dict:
    """Read and validate a design TOML (errors name the key) before any work."""
    return obj_.load_spec_file(path)


from ._design_loop import design_loop, make_packs, resimulate, run_design  # noqa: E402

__all__ = ["Protocol", "simulate", "backward", "value_and_grad", "observables", "design_loop",
           "resimulate", "run_design", "load_design_spec", "make_packs", "pre_Fs", "post_Fs"]
