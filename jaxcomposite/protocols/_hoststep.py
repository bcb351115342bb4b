"""One quasi-static step on the host minimiser: ``Context(minimiser="host")``.

The protocols of :mod:`jaxcomposite.protocols` (compression, pure and simple shear,
training, the jamming bisections) are host loops over :func:`apply`; with
``minimiser="host"`` each step is relaxed by :class:`jaxcomposite.minimize.Minimiser`
(trust-region Newton, sparse factorisation on the host: the path of the shear curves)
instead of the jitted FIRE + damped-Newton :func:`jaxcomposite.minimize.relax_core`. On a
CPU this is the faster path near jamming, where FIRE needs 1e4-2e5 iterations per step
(``python benchmarks/bench_jamming.py``: phi_J of the same configurations both ways). The
minimum satisfies the same criterion (:mod:`jaxcomposite.minimize`).

The step reports a :class:`jaxcomposite.minimize.RelaxInfo` like the device path:
``iterations`` counts FIRE iterations (the host's event descents and fallback),
``newton_steps`` the trust-region steps, ``force_evals`` the device evaluations, and the
force figures (mean and max |F_i|, f_s, the tolerance) are read at the final positions;
``result`` is ``successful`` or ``stalled``. A fresh minimiser per step: its sparsity
pattern is built once per step (milliseconds at N = 1024), its trust region starts anew.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..mechanics import _hessian as hs
from ..mechanics import _neighbors as nb
from ..mechanics._cell import deform
from ..mechanics._energy import energy
from ..minimize._host import Minimiser
from ..minimize._params import RelaxInfo
from ..minimize._relax import force_scale, tolerance
from ..minimize._results import RESULTS
from ._predict import predicted_deform

_predicted = jax.jit(predicted_deform, static_argnames=("method",))
_deform = jax.jit(deform)


@jax.jit
def _forces(state, pairs, p, u_floor):
    """(mean |F_i|, max |F_i|, f_s, tolerance) of ``state``: the RelaxInfo figures, the
    tolerance infinite for an (essentially) zero-energy state as on the device path."""
    n = state.positions.shape[0]
    b = hs.bonds(state, pairs, positions=state.positions)
    f = jnp.linalg.norm(hs.bond_forces(b, n), axis=-1)
    fs, ks = force_scale(state, pairs, state.positions)
    zero = energy(state, pairs) <= u_floor * n
    return jnp.mean(f), jnp.max(f), fs, jnp.where(
        zero, jnp.inf, tolerance(p, fs, ks, state.positions))


def host_step(state, nl, F, params, predict: bool, method: str):
    """Deform ``state`` by F (affine, or the tangent prediction with ``predict``) and relax
    it on the host. Returns (state, nl, RelaxInfo); the neighbour list is regrown by the
    minimiser when it overflows, so ``info.overflow`` is False."""
    n = state.positions.shape[0]
    pairs = nl.pairs if nl is not None else nb.all_pairs(n)
    start = _predicted(state, pairs, F, method) if predict else _deform(state, F)
    mini = Minimiser(params)
    start, nl, ok, steps = mini.relax(start, nl)
    st = mini.stats
    pairs = nl.pairs if nl is not None else nb.all_pairs(n)
    mf, fmax, fs, tol = jax.device_get(_forces(start, pairs, params, params.floor_for(start)))
    code = RESULTS.successful if ok else RESULTS.stalled
    info = RelaxInfo(
        iterations=np.int32(st["fire_iterations"] + st["fallback_iterations"]),
        force_evals=np.int32(st["evaluations"] + st["ray_evaluations"]),
        newton_steps=np.int32(steps), mean_force=mf, max_force=fmax, force_scale=fs,
        tolerance=tol, converged=np.bool_(ok), rebuilds=np.int32(0),
        overflow=np.bool_(False), result=np.int32(int(code)))
    return start, nl, info
