"""Quasi-static protocols as composable steps (SPEC §2, §4).

Quasi-static = affine step of cell and positions, then energy minimisation
(:func:`jaxcomposite.minimize.relax`) to the force tolerance; by default (``Context.predict``)
the minimiser starts from the tangent (linear-response) prediction of
:mod:`jaxcomposite.protocols` instead of the affine positions. (With the damped Newton stage,
``RelaxParams(newton_method="lm")``, prefer ``predict=False``: the prediction, up to 0.05 <D>
away, can put a plastic step's start in another basin than the one reached by descent
from the affine positions; it changed G by 1 % in the design re-simulation test.)
Every protocol here is a host loop over one jitted step function (:func:`step`), so a
whole strain path compiles once; the same step is vmapped over samples / kappa_m in
:mod:`jaxcomposite.scan`.

* :func:`compress`        isotropic compression to phi in small steps (from phi_eq);
* :func:`pure_shear`      pure shear by eps in steps of at most ``deps_max``;
* :func:`pre_shear`       unidirectional simple shear by Gamma_prep;
* :func:`cyclic_training` quasi-static cycles 0 -> +A -> -A -> 0, n times (or until the
  stroboscopic configuration stops changing);
* :func:`shear_curve`     the measurement: simple shear in direction +-1 along a strain
  schedule, recording at every schedule point tau, p, G, z_nr, n_rattlers, energy,
  U_na^2, mean/max force, solver residual and convergence (the result-file curves).

Non-convergence is recorded per step (``converged`` curve) and counted, never dropped.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..mechanics import _neighbors as nb
from ..mechanics._state import State
from ..mechanics._cell import deform, packing_fraction, pure_shear as pure_shear_F, simple_shear
from ._hoststep import host_step
from ._predict import predicted_deform
from ..minimize._relax import RelaxParams, relax_core
from ..mechanics._response import response
from ._schedule import Refine, check_strains, walk

CURVE_KEYS = ("strain", "tau", "pressure", "G", "z_nr", "n_rattlers", "energy", "U_na2",
              "mean_force")
EXTRA_KEYS = ("max_force", "solve_residual", "converged", "iterations", "newton_steps",
              "n_contacts", "born")


class Context(NamedTuple):
    """What a protocol needs besides the state: relax params, solver, pair handling."""

    params: RelaxParams = RelaxParams()
    method: str = "auto"
    dense_max: int = 128
    skin: float = 0.3
    predict: bool = True  # start each step from the tangent prediction (jaxcomposite.protocols)
    minimiser: str = "device"  # "host": trust-region Newton on the host (protocols._hoststep)


def _step(state: State, nl, F, p: RelaxParams, predict: bool = False, method: str = "auto",
          batch_axis: str | None = None):
    """Deform by F (affinely, or affine + tangent prediction) and relax.

    ``batch_axis``: name of the enclosing vmap axis, if any (see ``relax_core``)."""
    if predict:
        state = predicted_deform(state, _pairs(state, nl), F, method)
    else:
        state = deform(state, F)
    return relax_core(state, nl, p, batch_axis=batch_axis)


step = jax.jit(_step, static_argnames=("predict", "method", "batch_axis"))
_measure = jax.jit(response, static_argnames=("method", "with_G"))


def _pairs(state, nl):
    return nl.pairs if nl is not None else nb.all_pairs(state.positions.shape[0])


def init_pairs(state: State, ctx: Context):
    """Neighbour list for ``state`` (None: all pairs, below ``ctx.dense_max`` particles)."""
    if state.positions.shape[0] <= ctx.dense_max:
        return None
    return nb.allocate(state.positions, state.cell, state.diameters, skin=ctx.skin)


def apply(state: State, nl, F, ctx: Context):
    """One quasi-static step: affine F then relax; regrows an overflowing list.

    ``ctx.minimiser``: ``"device"`` (jitted FIRE + damped Newton, :func:`step`) or
    ``"host"`` (:func:`jaxcomposite.protocols._hoststep.host_step`)."""
    predict = ctx.predict
    if ctx.minimiser == "host":
        return host_step(state, nl, F, ctx.params, predict, ctx.method)
    if ctx.minimiser != "device":
        raise ValueError(f"minimiser: must be 'device' or 'host', got {ctx.minimiser!r}")
    for _ in range(8):
        new, nl2, info = step(state, nl, F, ctx.params, predict, ctx.method)
        if nl2 is None or not bool(info.overflow):
            return new, nl2, info
        nl = nb.grow(nl2, new.positions, new.cell, new.diameters)
        state, F = new, jnp.eye(state.positions.shape[-1])  # resume from where it stopped
        predict = False
    raise RuntimeError("neighbour list kept overflowing")


def _progress(total, desc, show):
    if not show:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, leave=False)


def compress(state: State, phi: float, ctx: Context = Context(), dphi_max: float = 2e-3,
             nl=None, progress: bool = False):
    """Quasi-static isotropic compression (or decompression) to packing fraction ``phi``.

    Steps of at most ``dphi_max`` in phi; each an affine rescaling + relaxation.
    Returns (state, nl, history) with history arrays phi, pressure, z_nr, converged.
    The final phi equals the target to round-off (the last factor is computed exactly).
    """
    if not 0 < phi < 1:
        raise ValueError(f"phi: must lie in (0, 1), got {phi}")
    d = state.positions.shape[-1]
    phi0 = float(packing_fraction(state.diameters, state.cell))
    n_steps = max(1, int(np.ceil(abs(phi - phi0) / dphi_max)))
    targets = np.linspace(phi0, phi, n_steps + 1)[1:]
    nl = init_pairs(state, ctx) if nl is None else nl
    hist = {"phi": [], "pressure": [], "z_nr": [], "converged": [], "iterations": []}
    bar = _progress(n_steps, "compress", progress)
    for t in targets:
        cur = float(packing_fraction(state.diameters, state.cell))
        lam = (cur / t) ** (1.0 / d)
        state, nl, info = apply(state, nl, lam * jnp.eye(d), ctx)
        r = _measure(state, _pairs(state, nl), method=ctx.method, with_G=False)
        hist["phi"].append(float(packing_fraction(state.diameters, state.cell)))
        hist["pressure"].append(float(r.pressure))
        hist["z_nr"].append(float(r.z_nr))
        hist["converged"].append(bool(info.converged))
        hist["iterations"].append(int(info.iterations))
        if bar is not None:
            bar.update(1)
            bar.set_postfix(phi=f"{t:.4f}", p=f"{float(r.pressure):.2e}")
    if bar is not None:
        bar.close()
    return state, nl, {k: np.asarray(v) for k, v in hist.items()}


def _path(state, nl, Fs, ctx, desc, progress):
    bar = _progress(len(Fs), desc, progress)
    conv = []
    for F in Fs:
        state, nl, info = apply(state, nl, F, ctx)
        conv.append(bool(info.converged))
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    return state, nl, np.asarray(conv)


def _split(total: float, dmax: float) -> np.ndarray:
    k = max(1, int(np.ceil(abs(total) / dmax)))
    return np.full(k, total / k)


def pure_shear(state: State, eps: float, ctx: Context = Context(), deps_max: float = 1e-3,
               nl=None, progress: bool = False):
    """Quasi-static pure shear by axial strain ``eps`` in [0, 1) (SPEC §2)."""
    if not 0 <= eps < 1:
        raise ValueError(f"eps: pure-shear strain must lie in [0, 1), got {eps}")
    d = state.positions.shape[-1]
    nl = init_pairs(state, ctx) if nl is None else nl
    if eps == 0:
        return state, nl, np.zeros(0, bool)
    # Compose in equal steps of the logarithmic strain so the product is exactly F(eps).
    lam = 1.0 - eps
    k = max(1, int(np.ceil(eps / deps_max)))
    step_eps = 1.0 - lam ** (1.0 / k)
    Fs = [pure_shear_F(step_eps, d)] * k
    return _path(state, nl, Fs, ctx, "pure shear", progress)


def pre_shear(state: State, gamma: float, ctx: Context = Context(), dgamma_max: float = 1e-3,
              nl=None, progress: bool = False):
    """Quasi-static unidirectional simple shear by ``gamma`` (either sign)."""
    d = state.positions.shape[-1]
    nl = init_pairs(state, ctx) if nl is None else nl
    if gamma == 0:
        return state, nl, np.zeros(0, bool)
    Fs = [simple_shear(g, d) for g in _split(gamma, dgamma_max)]
    return _path(state, nl, Fs, ctx, "pre-shear", progress)


def cyclic_training(state: State, amplitude: float, cycles: int, ctx: Context = Context(),
                    dgamma_max: float = 1e-3, until_stable: float | None = None, nl=None,
                    progress: bool = False):
    """Quasi-static cyclic shear training 0 -> +A -> -A -> 0, ``cycles`` times.

    ``until_stable``: stop early once the stroboscopic RMS displacement between
    consecutive cycles (in units of <D>) falls below this value. Returns
    (state, nl, history) with the stroboscopic displacements per cycle.
    """
    if amplitude < 0:
        raise ValueError(f"amplitude: must be >= 0, got {amplitude}")
    if cycles < 0 or int(cycles) != cycles:
        raise ValueError(f"cycles: must be an integer >= 0, got {cycles}")
    d = state.positions.shape[-1]
    nl = init_pairs(state, ctx) if nl is None else nl
    incs = np.concatenate([_split(amplitude, dgamma_max), _split(-2 * amplitude, dgamma_max),
                           _split(amplitude, dgamma_max)]) if amplitude > 0 else np.zeros(0)
    disp, conv = [], []
    for _ in range(int(cycles)):
        before = state.positions
        state, nl, c = _path(state, nl, [simple_shear(g, d) for g in incs], ctx, "train",
                             progress)
        conv.append(bool(np.all(c)))
        ds = np.asarray(state.positions - before)
        disp.append(float(np.sqrt(np.mean(np.sum(ds**2, axis=-1)))))
        if until_stable is not None and disp[-1] < until_stable:
            break
    return state, nl, {"stroboscopic_rms": np.asarray(disp), "converged": np.asarray(conv)}


def record(r, info, strain) -> dict:
    """One row of the result curves from a Response and a RelaxInfo."""
    return {
        "strain": strain, "tau": float(r.tau), "pressure": float(r.pressure), "G": float(r.G),
        "z_nr": float(r.z_nr), "n_rattlers": int(r.n_rattlers), "energy": float(r.energy),
        "U_na2": float(r.U_na2), "mean_force": float(r.mean_force),
        "max_force": float(r.max_force), "solve_residual": float(r.solve.residual),
        "converged": bool(info.converged) if info is not None else True,
        "iterations": int(info.iterations) if info is not None else 0,
        "newton_steps": int(info.newton_steps) if info is not None else 0,
        "n_contacts": int(r.n_contacts), "born": float(r.born),
    }


def shear_curve(state: State, strains=None, direction: int = 1, ctx: Context = Context(),
                dgamma_max: float = 2e-3, save_at=(), nl=None, progress: bool = False,
                refine: Refine = Refine()):
    """Quasi-static simple shear of ``state`` along ``strains`` (accumulated |Gamma|).

    Args:
      strains: increasing non-negative schedule (default :func:`log_schedule`); the
        increments between points are split into steps of at most ``dgamma_max``.
      direction: +1 (R, +x) or -1 (L, -x).
      save_at: schedule indices at which to keep the state.
      refine: :class:`jaxcomposite.protocols.Refine`; with ``depth > 0`` intervals across
        which G or z_nr jump are halved (the curves then hold the inserted points too).
    Returns:
      (curves dict of 1-D arrays: CURVE_KEYS + EXTRA_KEYS, [(row index, State)], final
      state). The strain curve is the signed accumulated strain direction * Gamma.
    """
    if direction not in (1, -1):
        raise ValueError(f"direction: must be +1 or -1, got {direction}")
    strains = check_strains(strains)
    refine = refine.check()
    d = state.positions.shape[-1]
    nl = init_pairs(state, ctx) if nl is None else nl
    bar = _progress(len(strains), "shear", progress)
    save_at = set(int(i) for i in save_at)

    def advance(carrier, g_from, g_to):
        st, nl_, _ = carrier
        iters = newton = 0
        ok = True
        incs = _split(g_to - g_from, dgamma_max) if g_to > g_from else [0.0]
        for inc in incs:  # inc = 0: make sure the first point is relaxed
            F = simple_shear(direction * inc, d) if inc else jnp.eye(d)
            st, nl_, info = apply(st, nl_, F, ctx)
            iters += int(info.iterations)
            newton += int(info.newton_steps)
            ok &= bool(info.converged)
        return st, nl_, (info, ok, iters, newton)

    def measure(carrier, g):
        st, nl_, (info, ok, iters, newton) = carrier
        r = _measure(st, _pairs(st, nl_), method=ctx.method, with_G=True)
        row = record(r, info, direction * g)
        row.update(converged=ok, iterations=iters, newton_steps=newton)
        return row

    def on_point(g, row):
        if bar is not None and g in sched:
            bar.update(1)
            bar.set_postfix(strain=f"{g:.2e}", tau=f"{row['tau']:.2e}", z=f"{row['z_nr']:.2f}")

    sched = set(float(g) for g in strains)
    rows, at = walk(strains, (state, nl, None), advance, measure, refine, on_point)
    if bar is not None:
        bar.close()
    saved = [(at[k][0], at[k][1][0]) for k in sorted(save_at) if k in at]
    final = at[len(strains) - 1][1][0]
    curves = {k: np.asarray([row[k] for row in rows]) for k in CURVE_KEYS + EXTRA_KEYS}
    return curves, saved, final
