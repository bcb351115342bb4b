"""Energy minimisation: jax-md FIRE, polished by Newton steps on the assembled Hessian.

Convergence criterion (documented contract). With mean_F = (1/N) sum_i |F_i| and the
force scale f_s = mean |g_b| over the bonds that carry force (contacts and springs),

    converged  <=>  mean_F <= min(atol, rtol * f_s)       (atol = 5e-13, rtol = 1e-9)

plus two floors: never below the float64 round-off of the forces (:func:`tolerance`), and
an essentially zero-energy state (U/N <= ``u_floor``: 1e-20 for particles only, 1e-30
with springs) counts as relaxed. ``atol`` is the paper's absolute 5e-13 (Methods); the
relative part takes over when the forces themselves are tiny (kappa_m = 1e-7 networks at
small strain carry spring forces ~1e-11, which an absolute 5e-13 does not resolve).
``max_force`` is reported too.

Algorithm (each stage a ``lax.while_loop``, so it jits and vmaps):

0. Newton steps first (stage 2 below); if they stall, FIRE takes over, then Newton again.
1. FIRE (Bitzek et al., PRL 97, 170201 (2006)) from :func:`jax_md.minimize.fire_descent`,
   its step applied as given; its state is created here with float64 dt/alpha (jax-md's
   ``init`` stores them in the smallest dtype that holds the literal, e.g. float16). FIRE
   runs until mean_F <= switch * f_s (switch starts at newton_rtol), or convergence.
2. Newton, on the assembled Hessian (:mod:`jaxcomposite.mechanics`, dense or block-Jacobi
   CG). Default ``newton_method="line"``: the undamped step with a backtracking line search
   on the mean force (at most 5 halvings, ``newton_max`` steps per stage). ``"lm"``: damped
   (Levenberg-Marquardt) Newton with a trust-region ratio test, (H + lam) d = F with lam
   raised until H + lam is positive definite and every particle's step within
   ``lm_radius`` (0.005 <D>), up to ``lm_max`` steps per stage. It needs no FIRE where H is
   indefinite (saddles, contacts closing, the soft valleys of unjammed kappa_m <= 1e-6
   networks during shear jamming), where it is the more robust stage; where its dense
   factorisations grow expensive the line-search stage can be faster (timings in
   docs/benchmarks.md). Near a minimum both converge quadratically. A stage that ends unconverged
   makes the next FIRE stage go 10x closer (switch x 0.1), so the loop ends.

The neighbour list (if any) is checked against its skin at every FIRE iteration and
Newton step and rebuilt on device; a capacity overflow stops the loop, and the host
wrapper :func:`relax` reallocates and resumes. Non-convergence is returned in
:class:`RelaxInfo` (``converged=False`` and ``result``, a :class:`RESULTS` code naming the
reason), never hidden; ``relax(..., throw=True)`` raises it instead.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from . import _newton
from ._fire import fire_stage
from ._params import RelaxInfo, RelaxParams
from ._results import RelaxError, failure_message, result_code
from ..mechanics import _neighbors as nb
from ..mechanics._state import State
from ..mechanics._energy import Pairs, energy, hertz_pair, spring_bond
from ..mechanics._contacts import pair_vectors

Array = jnp.ndarray


def force_scale(state: State, pairs: Pairs, R: Array) -> tuple[Array, Array]:
    """(f_s, k_s): mean |g_b| and mean ||K_b|| over the bonds that carry force."""

    dr = pair_vectors(state, pairs, R)
    sig = 0.5 * (state.diameters[pairs.idx[:, 0]] + state.diameters[pairs.idx[:, 1]])
    with jax.numpy_dtype_promotion("standard"):
        g = jax.vmap(jax.grad(hertz_pair))(dr, sig, pairs.valid)
        K = jax.vmap(jax.hessian(hertz_pair))(dr, sig, pairs.valid)
    mags = [jnp.linalg.norm(g, axis=-1)]
    ks = [jnp.linalg.norm(K, axis=(-2, -1))]
    if state.springs.shape[-2]:
        sp = Pairs(state.springs, jnp.ones(state.springs.shape[:1], bool))
        drs = pair_vectors(state, sp, R)
        eps = state.kappa_m * state.spring_weights
        gs = jax.vmap(jax.grad(spring_bond))(drs, state.rest_lengths, eps)
        Ks = jax.vmap(jax.hessian(spring_bond))(drs, state.rest_lengths, eps)
        mags.append(jnp.linalg.norm(gs, axis=-1))
        ks.append(jnp.linalg.norm(Ks, axis=(-2, -1)))
    m = jnp.concatenate(mags)
    k = jnp.concatenate(ks)
    on = m > 0
    cnt = jnp.maximum(jnp.sum(on), 1).astype(m.dtype)
    return jnp.sum(m) / cnt, jnp.sum(jnp.where(on, k, 0.0)) / cnt


def tolerance(p: "RelaxParams", fs: Array, ks: Array, R: Array) -> Array:
    """min(atol, rtol f_s), but never below the round-off floor 16 eps |R|_max k_s.

    Forces are computed from positions quantised at eps |R| (eps = 2.2e-16), so they
    carry an error ~ eps |R| k_s that no minimiser can remove.
    """
    floor = 16.0 * jnp.finfo(R.dtype).eps * jnp.max(jnp.abs(R)) * ks
    return jnp.maximum(jnp.minimum(p.atol, p.rtol * fs), floor)


def _kit(state: State, use_nl: bool, p: RelaxParams, batch_axis: str | None) -> _newton.Kit:
    """The closures every stage of one relaxation of ``state`` shares."""
    n = state.positions.shape[0]
    d_max = jnp.max(state.diameters)

    def force_fn(R, pairs=None, scale=1.0, **unused):
        return -jax.grad(lambda r: energy(state, pairs, positions=r))(R) / scale

    def mean_max(F):
        m = jnp.linalg.norm(F, axis=-1)
        return jnp.mean(m), jnp.max(m)

    def shared(pred):
        """``pred`` of any member of the enclosing batch (itself without ``batch_axis``)."""
        if batch_axis is None:
            return pred
        return jax.lax.psum(pred.astype(jnp.int32), batch_axis) > 0

    def maybe_update(nl_, R, rebuilds):
        if not use_nl:
            return nl_, rebuilds
        stale = shared(nb.is_stale(nl_, R, state.cell, d_max))
        nl_ = jax.lax.cond(
            stale,
            lambda: nb.rebuild_like(nl_, R, state.cell, state.diameters),
            lambda: nl_,
        )
        # keep the carry's dtype (int64 under x64): an int32 here made lax.cond/while_loop
        # reject the carry, so relax with a neighbour list failed to trace (tests)
        rebuilds = jnp.asarray(rebuilds)
        return nl_, rebuilds + stale.astype(rebuilds.dtype)

    def pairs_(nl_):
        return nl_.pairs if use_nl else nb.all_pairs(n)

    def overflow_(nl_):
        return nl_.overflow if use_nl else jnp.asarray(False)

    # Zero-energy rule: a Hertz packing below jamming relaxes towards zero overlap only as a
    # power law (the contact stiffness ~ overlap^(1/2) vanishes), so it is accepted once
    # U/N <= u_floor (overlaps ~1e-8 <D>, pressure ~1e-12). With springs the floor is far
    # lower: spring networks at small strain legitimately store ~kappa_m * strain^2.
    u_floor = p.floor_for(state)

    def scale_tol(R, nl_):
        """(f_s, tolerance); an (essentially) zero-energy state counts as relaxed."""
        pr = pairs_(nl_)
        fs, ks = force_scale(state, pr, R)
        tol = tolerance(p, fs, ks, R)
        zero = energy(state, pr, positions=R) <= u_floor * n
        return fs, jnp.where(zero, jnp.inf, tol)

    return _newton.Kit(state, n, p, force_fn, mean_max, maybe_update, pairs_, overflow_,
                       shared, scale_tol, u_floor)


def _relax_core(state: State, nl, p: RelaxParams, batch_axis: str | None = None):
    """Relax ``state`` (see the module docstring); returns (state, nl, RelaxInfo).

    ``batch_axis``: the axis name of an enclosing :func:`jax.vmap` (e.g. ``"batch"`` in
    :mod:`jaxcomposite.protocols`). The neighbour list is then rebuilt for every member as soon
    as *any* member's list is stale: with one shared, unbatched predicate the rebuild stays
    a ``lax.cond``. Without it, vmap turns the per-member ``cond`` into a ``select`` that
    evaluates the rebuild for all members at every FIRE iteration (many times slower per
    member; docs/benchmarks.md). A rebuild of a list that is not stale changes only the
    order of summation (the contacts are the same), so batched and per-sample runs agree
    to round-off.
    """
    kit = _kit(state, nl is not None, p, batch_axis)
    mean_max, overflow_ = kit.mean_max, kit.overflow_
    R0 = state.positions
    # The start may already be outside the list's skin (an affine step, a predicted step):
    # check before the first Newton step uses the list.
    nl, rb0 = kit.maybe_update(nl, R0, jnp.asarray(0))
    fs0, tol0 = kit.scale_tol(R0, nl)
    newton_stage = _newton.lm_stage if p.newton_method == "lm" else _newton.line_stage

    def outer_cond(c):
        mf, _ = mean_max(c.F)
        return (mf > c.tol) & (c.it < p.max_iter) & ~overflow_(c.nl) & (c.switch > 1e-30)

    def outer_body(c):
        # Newton first (from a relaxed state + a small affine step it suffices), judged by
        # the tolerance of the state it starts from; the FIRE stage ends with the tolerance
        # of its own final state, which outer_cond then judges.
        if p.newton:
            c = newton_stage(kit, c)
        return jax.lax.cond(overflow_(c.nl), lambda c: c, lambda c: fire_stage(kit, c), c)

    # One force evaluation and one force scale per program site: the carry holds F = F(R)
    # and the (f_s, tolerance) of the state each stage starts from, so neither the loop
    # condition nor the next stage recomputes them (XLA compile time grows with the
    # number of such sites; every copy of the pair loop is compiled separately).
    zero = jnp.asarray(0)
    c0 = _newton.Carry(R0, kit.force_fn(R0, kit.pairs_(nl)), nl, zero, jnp.asarray(1), zero,
                       rb0, jnp.asarray(p.newton_rtol, jnp.float64), fs0, tol0)
    c = jax.lax.while_loop(outer_cond, outer_body, c0)
    mf, xf = mean_max(c.F)
    fs, tol = c.fs, c.tol
    tol_rep = jnp.where(jnp.isinf(tol), jnp.minimum(p.atol, p.rtol * fs), tol)  # report
    conv = mf <= tol
    ovf = overflow_(c.nl)
    info = RelaxInfo(c.it, c.ev, c.ns, mf, xf, fs, tol_rep, conv, c.rb, ovf,
                     result_code(conv, mf, ovf, c.it, p.max_iter))
    return state._replace(positions=c.R), c.nl, info


relax_core = jax.jit(_relax_core, static_argnames=("batch_axis",))


def relax(state: State, nl=None, params: RelaxParams | None = None, max_regrow: int = 8,
          throw: bool = False, **kwargs):
    """Minimise the energy of ``state`` (cell fixed). Host wrapper around the jitted core.

    Args:
      state: initial state; nl: a :class:`~jaxcomposite.mechanics.NeighborList` or None
        (all pairs); params: :class:`RelaxParams` (or pass its fields as keywords).
      max_regrow: how often an overflowing neighbour list is reallocated and the
        minimisation resumed.
      throw: raise :class:`RelaxError` (with the reason) if the state did not converge;
        by default the reason is only reported, in ``info.result``.
    Returns:
      (relaxed state, neighbour list, :class:`RelaxInfo`).

    Examples:
      >>> import numpy as np, jaxcomposite as jc
      >>> rng = np.random.default_rng(0)
      >>> st = jc.make_state(rng.uniform(0, 3.6, (16, 2)), np.ones(16), 3.6 * np.eye(2))
      >>> st, nl, info = jc.relax(st, atol=1e-12)
      >>> bool(info.converged), int(info.result)
      (True, 0)
    """
    p = params if params is not None else RelaxParams(**kwargs)
    total = None
    for _ in range(max_regrow + 1):
        state, nl, info = relax_core(state, nl, p)
        total = info if total is None else info._replace(
            iterations=total.iterations + info.iterations,
            force_evals=total.force_evals + info.force_evals,
            newton_steps=total.newton_steps + info.newton_steps,
            rebuilds=total.rebuilds + info.rebuilds,
        )
        if nl is None or not bool(info.overflow):
            break
        nl = nb.grow(nl, state.positions, state.cell, state.diameters)
    else:
        raise RelaxError("neighbour list kept overflowing after max_regrow = "
                         f"{max_regrow} reallocations; increase skin/slack")
    if throw:
        msg = failure_message(total)
        if msg is not None:
            raise RelaxError(msg)
    return state, nl, total
