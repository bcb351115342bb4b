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

from . import _paths as pr
from ..mechanics._state import State
from ..mechanics._cell import packing_fraction, simple_shear


class JammingPoint(NamedTuple):
    """A jamming point found by bisection along a quasi-static path.

    Attributes:
      value: phi_J (compression) or Gamma_SJ (shear jamming, signed by the direction).
      bracket: (last unjammed, first jammed) values of the path parameter.
      jammed_state: the first jammed :class:`~jaxcomposite.State` found (None if never).
      history: the coarse path, dict of lists ``value, pressure, z_nr, converged``.
      unconverged: how many relaxations of the march and the bisection ended unconverged
        (their states were still classified; a nonzero count says the point is uncertain).
    """

    value: float  # phi_J or Gamma_SJ (signed by the shear direction)
    bracket: tuple  # (last unjammed, first jammed)
    jammed_state: State | None  # the first jammed state found (None if never)
    history: dict  # coarse path: value, pressure, z_nr, converged
    unconverged: int = 0  # relaxations (march and bisection) that missed the criterion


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


def _march(state, nl, x, dx, x_max, advance, jammed, hist, key, label):
    """Coarse quasi-static march x -> x + dx (``advance(state, nl, x)``) while x < x_max.

    Appends ``label(x)`` (the control value reached) to ``hist[key]`` and the pressure and
    z_nr of every step to ``hist``. Returns (last unjammed state, its nl, its x, first
    jammed state or None if x_max was reached unjammed).
    """
    while x < x_max:
        new, nl2, info = advance(state, nl, x)
        jam, r = jammed(new, nl2)
        hist[key].append(label(x))
        hist["converged"].append(bool(info.converged))
        hist["pressure"].append(float(r.pressure))
        hist["z_nr"].append(float(r.z_nr))
        if jam:
            return state, nl, x, new
        state, nl, x = new, nl2, x + dx
    return state, nl, x, None


def _bisect(lo, hi, jammed_state, trial, jammed, n_bisect):
    """Halve the bracket [lo (unjammed), hi (jammed)] ``n_bisect`` times.

    ``trial(mid)`` deforms the last unjammed state to the control value ``mid`` (the
    coordinates of lo/hi are the caller's). Returns (lo, hi, first jammed state seen at hi,
    number of unconverged trials).
    """
    bad = 0
    for _ in range(n_bisect):
        mid = 0.5 * (lo + hi)
        state, nl, info = trial(mid)
        bad += not bool(info.converged)
        jam, _ = jammed(state, nl)
        if jam:
            hi, jammed_state = mid, state
        else:
            lo = mid
    return lo, hi, jammed_state, bad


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
    state, nl, info = pr.apply(state, nl, jnp.eye(d), ctx)
    hist = {"strain": [], "pressure": [], "z_nr": [], "converged": []}
    bad0 = int(not bool(info.converged))

    def jammed(s, nl_):
        return _jammed(s, nl_, ctx, p_tol)

    if jammed(state, nl)[0]:
        return JammingPoint(0.0, (0.0, 0.0), state, hist, bad0 + _missed(hist))

    def shear_by(s, nl_, g):
        return pr.apply(s, nl_, simple_shear(direction * g, d), ctx)

    state, nl, g, new = _march(state, nl, 0.0, dgamma, gamma_max,
                               lambda s, nl_, _: shear_by(s, nl_, dgamma), jammed, hist,
                               "strain", lambda g_: direction * (g_ + dgamma))
    if new is None:
        return JammingPoint(float("nan"), (g, float("nan")), None, _arr(hist),
                            bad0 + _missed(hist))
    # bracket in offsets from the last unjammed state
    lo, hi, jammed_state, bad = _bisect(0.0, dgamma, new, lambda m: shear_by(state, nl, m),
                                        jammed, n_bisect)
    return JammingPoint(direction * (g + 0.5 * (lo + hi)), (g + lo, g + hi), jammed_state,
                        _arr(hist), bad0 + bad + _missed(hist))


def jamming_density(state: State, ctx: pr.Context = pr.Context(), dphi: float = 2e-3,
                    phi_max: float = 0.95, n_bisect: int = 10,
                    p_tol: float = 1e-10) -> JammingPoint:
    """phi_J of a packing compressed quasi-statically from its current density."""
    d = state.positions.shape[-1]
    if not 0 < dphi < 0.05:
        raise ValueError(f"dphi: must lie in (0, 0.05), got {dphi}")
    nl = pr.init_pairs(state, ctx)
    state, nl, info = pr.apply(state, nl, jnp.eye(d), ctx)
    phi = float(packing_fraction(state.diameters, state.cell))
    hist = {"phi": [], "pressure": [], "z_nr": [], "converged": []}
    bad0 = int(not bool(info.converged))

    def jammed(s, nl_):
        return _jammed(s, nl_, ctx, p_tol)

    if jammed(state, nl)[0]:
        return JammingPoint(phi, (phi, phi), state, hist, bad0 + _missed(hist))

    def to(s, nl_, target):
        cur = float(packing_fraction(s.diameters, s.cell))
        return pr.apply(s, nl_, (cur / target) ** (1.0 / d) * jnp.eye(d), ctx)

    state, nl, phi, new = _march(state, nl, phi, dphi, phi_max,
                                 lambda s, nl_, x: to(s, nl_, x + dphi), jammed, hist,
                                 "phi", lambda x: x + dphi)
    if new is None:
        return JammingPoint(float("nan"), (phi, float("nan")), None, _arr(hist),
                            bad0 + _missed(hist))
    lo, hi, jammed_state, bad = _bisect(phi, phi + dphi, new, lambda m: to(state, nl, m),
                                        jammed, n_bisect)
    return JammingPoint(0.5 * (lo + hi), (lo, hi), jammed_state, _arr(hist),
                        bad0 + bad + _missed(hist))


def _missed(h):
    return int(len(h["converged"]) - sum(h["converged"]))


def _arr(h):
    return {k: np.asarray(v) for k, v in h.items()}
