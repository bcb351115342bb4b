"""Implicit differentiation of relaxations and of pseudo-inverse solves.

At a converged minimum R*(theta) of U(R; theta) the force vanishes, grad_R U(R*, theta) = 0,
so on the complement of the zero modes (global translations of the active particles, free
rattlers; the projector Q of :mod:`jaxcomposite.linsolve`)

    dR*/dtheta = -H^+ d^2U/dR dtheta,        H = d^2U/dR^2 at R*.

Reverse mode (:func:`relax_implicit`, a :func:`jax.custom_vjp` around the jitted minimiser
:func:`jaxcomposite.relax.relax_core`): for a cotangent g = dL/dR* the adjoint system is
the same projected, symmetric system as the linear response,

    H lambda = Q g      (minimum norm, lambda in range(Q)),
    dL/dtheta = -lambda . d(grad_R U)/dtheta     (one VJP of the force),

solved with :func:`jaxcomposite.linsolve.solve` (dense LU or block-Jacobi CG) on the bonds
of the converged state. The zero-mode part (I - Q) g is passed to the *initial* positions:
a translation of the start translates the minimum, a free rattler stays where it started,
so the chain rule through an affine step R0 = F R_prev (cell -> F cell) is exact. The
FIRE/Newton iterations are never differentiated. theta is every float leaf of the
:class:`~jaxcomposite.State`: cell, diameters, rest lengths, kappa_m, spring weights (and
whatever they are computed from upstream).

:func:`pinv_solve` is u = (Q H Q)^+ Q b as a differentiable function of the state and b
(:func:`jax.lax.custom_linear_solve` with a symmetric matvec), d u = -H^+ dH u + H^+ db on
range(Q); it gives the derivatives of G = Born - Xi^T H^+ Xi (third energy derivatives).

The topology (contact pair list, springs, the active set) is fixed per relaxation and not
differentiated: objectives are piecewise smooth, see :mod:`jaxcomposite.design` for the
event detection.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import hessian as hs
from . import linsolve
from . import neighbors as nb
from ._state import State
from .contacts import contact_info
from .energy import Pairs, energy
from .relax import RelaxInfo, RelaxParams, relax_core
from .response import active_particles

Array = jnp.ndarray

_FLOATS = ("positions", "diameters", "cell", "rest_lengths", "kappa_m", "spring_weights")


class AdjointConfig(NamedTuple):
    """Static configuration of the implicit relaxation (hashable)."""

    params: RelaxParams = RelaxParams()
    method: str = "auto"  # linear solver of the adjoint system
    rtol: float = 1e-12


def _split(state: State):
    return {k: getattr(state, k) for k in _FLOATS}, state.springs


def _join(fl: dict, springs) -> State:
    return State(springs=springs, **fl)


def _zero_ct(x):
    x = jnp.asarray(x) if not hasattr(x, "dtype") else x
    if jnp.issubdtype(x.dtype, jnp.inexact):
        return jnp.zeros_like(x)
    return np.zeros(np.shape(x), dtype=jax.dtypes.float0)


def pairs_of(nl, n: int) -> Pairs:
    return nl.pairs if nl is not None else nb.all_pairs(n)


def active_set(state: State, pairs: Pairs) -> Array:
    """(N,) bool: particles outside the zero modes (non-rattlers or held by springs)."""
    return active_particles(state, contact_info(state, pairs).rattler)


def _zero_mode_part(g: Array, active: Array) -> Array:
    return g - linsolve.projector(active)(g)


def adjoint(state: State, pairs: Pairs, g: Array, method: str = "auto", rtol: float = 1e-12):
    """Solve H lambda = Q g at the (converged) ``state``; returns (lambda, active, SolveInfo)."""
    b = hs.bonds(state, pairs)
    act = active_set(state, pairs)
    lam, info = linsolve.solve(b, g, act, method=method, rtol=rtol)
    return lam, act, info


@partial(jax.custom_vjp, nondiff_argnums=(0,))
def _at_minimum(cfg, fl, aux, Rstar):
    return Rstar


def _at_minimum_fwd(cfg, fl, aux, Rstar):
    return Rstar, (fl, aux, Rstar)


def _at_minimum_bwd(cfg, res, g):
    fl, aux, R = res
    springs, pairs = aux
    st = _join({**fl, "positions": R}, springs)
    lam, act, _ = adjoint(st, pairs, g, cfg.method, cfg.rtol)

    def force_dot(f):
        s = _join({**f, "positions": R}, springs)
        gr = jax.grad(lambda r: energy(s, pairs, positions=r))(R)
        return jnp.vdot(gr, lam)

    ct = jax.tree_util.tree_map(jnp.negative, jax.grad(force_dot)(fl))
    ct["positions"] = _zero_mode_part(g, act)
    return ct, jax.tree_util.tree_map(_zero_ct, aux), jnp.zeros_like(R)


_at_minimum.defvjp(_at_minimum_fwd, _at_minimum_bwd)


def at_minimum(state: State, pairs: Pairs, Rstar: Array, cfg: AdjointConfig = AdjointConfig()):
    """``state`` with positions replaced by the minimum ``Rstar`` (found beforehand, e.g. by
    :func:`~jaxcomposite.relax.relax_core` from ``state.positions``), carrying the implicit
    derivative dR*/d(state floats). No minimisation is traced: use it to differentiate a
    protocol step whose forward relaxation ran elsewhere (a host loop of jitted steps).
    ``Rstar`` itself gets a zero cotangent; ``pairs`` must cover every contact at R*.
    """
    fl, springs = _split(state)
    R = _at_minimum(cfg, fl, (springs, pairs), jax.lax.stop_gradient(Rstar))
    return state._replace(positions=R)


def relax_implicit(state: State, nl=None, cfg: AdjointConfig = AdjointConfig()):
    """Minimise ``state`` (cell fixed) with an implicit-adjoint reverse derivative.

    Args:
      state: starting configuration; all its float leaves may be traced (differentiated).
      nl: a neighbour list (rebuilt on device as needed; no host regrowth: check
        ``info.overflow``) or None for all pairs.
      cfg: :class:`AdjointConfig` (relax params, adjoint solver, its tolerance).
    Returns:
      (relaxed state, neighbour list, :class:`~jaxcomposite.relax.RelaxInfo`); only the
      positions of the relaxed state carry the implicit derivative.
    Works under jit, vmap, scan and :func:`jax.grad` (reverse mode only).
    """
    sg = jax.tree_util.tree_map(jax.lax.stop_gradient, state)
    st2, nl2, info = relax_core(sg, nl, cfg.params)
    n = state.positions.shape[0]
    return at_minimum(state, pairs_of(nl2, n), st2.positions, cfg), nl2, info


def pinv_solve(state: State, pairs: Pairs, rhs: Array, active: Array, method: str = "auto",
               rtol: float = 1e-12) -> Array:
    """u = (Q H Q)^+ Q rhs, differentiable w.r.t. the state's float leaves and ``rhs``.

    The operator is A = Q H Q + (I - Q) (invertible on the whole space when the active
    particles are rigid); Q (the active set) is held fixed. Derivatives come from
    :func:`jax.lax.custom_linear_solve` (d u = A^-1 (d b - dA u)), so the forward solve
    (linsolve, dense or CG) is never differentiated.
    """
    Q = linsolve.projector(active)
    b = hs.bonds(state, pairs)
    b_const = jax.tree_util.tree_map(jax.lax.stop_gradient, b)
    act = jax.lax.stop_gradient(active)

    def mv(x):
        qx = Q(x)
        return Q(hs.matvec(b, qx)) + (x - qx)

    def solve(_mv, r):
        u, _ = linsolve.solve(b_const, r, act, method=method, rtol=rtol)
        return u + (r - Q(r))

    return jax.lax.custom_linear_solve(mv, Q(rhs), solve, symmetric=True)


def lowest_eigenvalue(state: State, pairs: Pairs, active: Array) -> Array:
    """Lowest eigenvalue of Q H Q on range(Q) (dense eigvalsh: small N only).

    Zero modes are lifted to a large value, so a result <= 0 means a non-trivial soft
    or unstable mode (a plastic instability / floppy mode).
    """
    n, d = state.positions.shape
    b = hs.bonds(state, pairs)
    H = hs.dense(b, n)
    Qf = linsolve.projector(active)
    qv = jax.vmap(lambda col: Qf(col.reshape(n, d)).reshape(-1), in_axes=1, out_axes=1)
    QHQ = qv(qv(H).T).T
    Qm = qv(jnp.eye(n * d, dtype=H.dtype))
    big = 1e3 * jnp.maximum(jnp.max(jnp.abs(jnp.diag(H))), 1e-300)
    A = 0.5 * (QHQ + QHQ.T) + big * (jnp.eye(n * d, dtype=H.dtype) - Qm)
    has = jnp.sum(active) > 1
    return jnp.where(has, jnp.linalg.eigvalsh(A)[0], jnp.inf)


__all__ = ["AdjointConfig", "relax_implicit", "at_minimum", "pinv_solve", "adjoint", "active_set",
           "lowest_eigenvalue", "pairs_of", "RelaxInfo"]
