"""Jamming points of particle packings (kappa_m = 0): phi_J by compression and the
shear-jamming strain Gamma_SJ by quasi-static shear, both refined by bisection.

A packing *carries stress* when, after relaxation, its pressure exceeds ``p_tol`` and its
non-rattler contact number reaches the isostatic value z_iso = 2d (SPEC §3: "the strain
at which a sheared unjammed packing first carries stress (p > 0, z_nr reaching z_iso)").
Below jamming the minimiser drives the energy to zero (overlaps < 1e-12), so any
``p_tol`` well above round-off (default 1e-10 in units of eps_p/<D>^d) separates the two.

Bisection: the first coarse step that jams brackets the transition; the bracket
[last unjammed, first jammed] is halved ``n_bisect`` times, each trial restarting from the
last unjammed state (quasi-static history is kept: states are never taken back through a
jammed configuration).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from . import protocols as pr
from ._state import State
from .cell import packing_fraction, simple_shear


class JammingPoint(NamedTuple):
    value: float  # phi_J or Gamma_SJ (signed by the shear direction)
    bracket: tuple  # (last unjammed, first jammed)
    jammed_state: State | None  # the first jammed state found (None if never)
    history: dict  # coarse path: value, pressure, z_nr


def _jammed(state, nl, ctx, p_tol):
    r = pr._measure(state, pr._pairs(state, nl), method=ctx.method, with_G=False)
    d = state.positions.shape[-1]
    # Fix: a periodic packing of N_nr non-rattlers is rigid with N_c >= d (N_nr - 1) + 1
    # contacts (isostatic count incl. the global translations), i.e. z_nr >= 2d - (2d - 2) /
    # N_nr, which is below 2d at finite N. Requiring z_nr >= 2d exactly classified marginally
    # jammed states (p > 0, z_nr = 2d - (2d-2)/N_nr) as unjammed and overshot phi_J/Gamma_SJ.
    n_nr = state.positions.shape[0] - int(r.n_rattlers)
    z_iso = 2 * d - (2 * d - 2) / max(n_nr, 1)
    return (float(r.pressure) > p_tol) and (float(r.z_nr) >= z_iso - 1e-9), r


def shear_jamming_strain(state: State, direction: int = 1, ctx: pr.Context = pr.Context(),
                         dgamma: float = 2e-3, gamma_max: float = 1.0, n_bisect: int = 10,
                         p_tol: float = 1e-10) -> JammingPoint:
    """Gamma_SJ of a spring-free packing sheared quasi-statically in ``direction``.

    Returns ``value = nan`` if it does not jam up to ``gamma_max``, and ``0`` if it is
    already jammed at zero strain.
    """
    if state.springs.shape[0] and float(state.kappa_m) > 0:
        raise ValueError("state: Gamma_SJ is defined for particles only (kappa_m = 0)")
    if direction not in (1, -1):
        raise ValueError(f"direction: must be +1 or -1, got {direction}")
    if not 0 < dgamma < gamma_max:
        raise ValueError(f"dgamma: must lie in (0, gamma_max), got {dgamma}")
    d = state.positions.shape[-1]
    nl = pr.init_pairs(state, ctx)
    state, nl, _ = pr.apply(state, nl, jnp.eye(d), ctx)
    hist = {"strain": [], "pressure": [], "z_nr": []}
    jam, r = _jammed(state, nl, ctx, p_tol)
    if jam:
        return JammingPoint(0.0, (0.0, 0.0), state, hist)
    g = 0.0
    while g < gamma_max:
        new, nl2, _ = pr.apply(state, nl, simple_shear(direction * dgamma, d), ctx)
        jam, r = _jammed(new, nl2, ctx, p_tol)
        hist["strain"].append(direction * (g + dgamma))
        hist["pressure"].append(float(r.pressure))
        hist["z_nr"].append(float(r.z_nr))
        if jam:
            break
        state, nl, g = new, nl2, g + dgamma
    else:
        return JammingPoint(float("nan"), (g, float("nan")), None, _arr(hist))
    lo, hi, jammed_state = 0.0, dgamma, new  # offsets from the last unjammed state
    for _ in range(n_bisect):
        mid = 0.5 * (lo + hi)
        trial, nlt, _ = pr.apply(state, nl, simple_shear(direction * mid, d), ctx)
        jam, _ = _jammed(trial, nlt, ctx, p_tol)
        if jam:
            hi, jammed_state = mid, trial
        else:
            lo = mid
    return JammingPoint(direction * (g + 0.5 * (lo + hi)), (g + lo, g + hi), jammed_state,
                        _arr(hist))


def jamming_density(state: State, ctx: pr.Context = pr.Context(), dphi: float = 2e-3,
                    phi_max: float = 0.95, n_bisect: int = 10,
                    p_tol: float = 1e-10) -> JammingPoint:
    """phi_J of a packing compressed quasi-statically from its current density."""
    d = state.positions.shape[-1]
    if not 0 < dphi < 0.05:
        raise ValueError(f"dphi: must lie in (0, 0.05), got {dphi}")
    nl = pr.init_pairs(state, ctx)
    state, nl, _ = pr.apply(state, nl, jnp.eye(d), ctx)
    phi = float(packing_fraction(state.diameters, state.cell))
    hist = {"phi": [], "pressure": [], "z_nr": []}
    jam, _ = _jammed(state, nl, ctx, p_tol)
    if jam:
        return JammingPoint(phi, (phi, phi), state, hist)

    def to(s, nl_, target):
        cur = float(packing_fraction(s.diameters, s.cell))
        return pr.apply(s, nl_, (cur / target) ** (1.0 / d) * jnp.eye(d), ctx)

    while phi < phi_max:
        new, nl2, _ = to(state, nl, phi + dphi)
        jam, r = _jammed(new, nl2, ctx, p_tol)
        hist["phi"].append(phi + dphi)
        hist["pressure"].append(float(r.pressure))
        hist["z_nr"].append(float(r.z_nr))
        if jam:
            break
        state, nl, phi = new, nl2, phi + dphi
    else:
        return JammingPoint(float("nan"), (phi, float("nan")), None, _arr(hist))
    lo, hi, jammed_state = phi, phi + dphi, new
    for _ in range(n_bisect):
        mid = 0.5 * (lo + hi)
        trial, nlt, _ = to(state, nl, mid)
        jam, _ = _jammed(trial, nlt, ctx, p_tol)
        if jam:
            hi, jammed_state = mid, trial
        else:
            lo = mid
    return JammingPoint(0.5 * (lo + hi), (lo, hi), jammed_state, _arr(hist))


def _arr(h):
    return {k: np.asarray(v) for k, v in h.items()}
