"""Strain schedules of the measurement, with refinement where the response jumps.

A quasi-static shear curve is sampled on a schedule of accumulated strains (default
:func:`log_schedule`, log-spaced from ~1e-6 to 0.3). Near shear jamming, plastic events or
contact changes, G and z_nr change abruptly between two schedule points; :func:`walk`
then inserts the midpoint (recursively, up to ``Refine.depth`` halvings of the original
interval) so the curve resolves the change instead of jumping over it.

Rule (:func:`abrupt`), for consecutive accepted points a -> b (any batch member):

    |G_b - G_a| > g_rtol * max(|G_a|, |G_b|)    or    |z_b - z_a| > dz

where z is z_nr. A candidate point whose interval from the last accepted point satisfies
the rule is discarded and the interval halved; the state always advances from the last
*accepted* point, so the path is a finer quasi-static path, not a re-interpolation.

:class:`Schedule` is the other kind: strain steps placed by stress, decided point by point
by the host curve (:func:`jaxcomposite.protocols.shear_curve_host`, whose module docstring
states the rule), landing on given common strains.

Example:
    >>> from jaxcomposite.protocols import log_schedule
    >>> [float(x) for x in log_schedule(1e-4, 1e-2, 3)]
    [0.0, 0.0001, 0.001, 0.01]
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import numpy as np


def log_schedule(g_min: float = 1e-6, g_max: float = 0.3, n: int = 60) -> np.ndarray:
    """Default measurement strains: 0 then ``n`` log-spaced points in [g_min, g_max]."""
    if not 0 < g_min < g_max:
        raise ValueError(f"g_min, g_max: need 0 < g_min < g_max, got {g_min}, {g_max}")
    if int(n) != n or n < 1:
        raise ValueError(f"n: must be an integer >= 1, got {n}")
    return np.concatenate([[0.0], np.geomspace(g_min, g_max, int(n))])


def check_strains(strains) -> np.ndarray:
    """``strains`` as a float64 array, or ValueError unless 1-D, strictly increasing, >= 0."""
    strains = log_schedule() if strains is None else np.asarray(strains, np.float64)
    if strains.ndim != 1 or np.any(np.diff(strains) <= 0) or strains[0] < 0:
        raise ValueError("strains: must be a 1-D strictly increasing schedule >= 0")
    return strains


class Refine(NamedTuple):
    """Schedule refinement settings (``depth = 0``: none, the schedule as given).

    depth: maximal number of halvings of one schedule interval (cost <= 2^depth x).
    g_rtol: relative jump of G that triggers a halving.
    dz: jump of z_nr that triggers a halving (contact-set change).
    dgamma_min: intervals shorter than this are never halved.
    """

    depth: int = 0
    g_rtol: float = 0.5
    dz: float = 0.25
    dgamma_min: float = 1e-6

    def check(self) -> "Refine":
        if int(self.depth) != self.depth or not 0 <= self.depth <= 8:
            raise ValueError(f"refine.depth: must be an integer in [0, 8], got {self.depth}")
        if not self.g_rtol > 0:
            raise ValueError(f"refine.g_rtol: must be > 0, got {self.g_rtol}")
        if not self.dz > 0:
            raise ValueError(f"refine.dz: must be > 0, got {self.dz}")
        if not self.dgamma_min > 0:
            raise ValueError(f"refine.dgamma_min: must be > 0, got {self.dgamma_min}")
        return self


def abrupt(a: dict, b: dict, refine: Refine) -> bool:
    """True if G or z_nr jumps between rows ``a`` and ``b`` (scalars or batch arrays)."""
    Ga, Gb = np.asarray(a["G"], np.float64), np.asarray(b["G"], np.float64)
    za, zb = np.asarray(a["z_nr"], np.float64), np.asarray(b["z_nr"], np.float64)
    jump_g = np.abs(Gb - Ga) > refine.g_rtol * np.maximum(np.abs(Ga), np.abs(Gb))
    jump_z = np.abs(zb - za) > refine.dz
    return bool(np.any(jump_g | jump_z))


def walk(strains, carrier, advance: Callable, measure: Callable, refine: Refine = Refine(),
         on_point: Callable | None = None):
    """Advance along ``strains`` (refined where :func:`abrupt`), measuring every point.

    Args:
      strains: (L,) strictly increasing accumulated strains >= 0.
      carrier: whatever ``advance`` evolves (a state, or a (state, neighbours) tuple).
      advance: ``advance(carrier, g_from, g_to) -> carrier`` quasi-statically.
      measure: ``measure(carrier, g) -> row`` dict with at least ``G`` and ``z_nr``.
      refine: :class:`Refine`; ``on_point(g, row)`` is called for every accepted point.
    Returns:
      (rows, at): accepted rows in strain order, and ``at`` mapping each schedule index to
      (its row index in ``rows``, the carrier there) — e.g. for saving states.
    """
    refine = refine.check()
    strains = np.asarray(strains, np.float64)
    pending = [(float(g), 0, k) for k, g in enumerate(strains)][::-1]  # (g, depth, sched idx)
    rows, at = [], {}
    done, prev = 0.0, None
    first = True
    while pending:
        g, depth, k = pending.pop()
        new = advance(carrier, done, g) if (g > done or first) else carrier
        row = measure(new, g)
        if (prev is not None and depth < refine.depth and g - done > refine.dgamma_min
                and abrupt(prev, row, refine)):
            pending.append((g, depth + 1, k))
            pending.append((0.5 * (done + g), depth + 1, None))
            continue
        carrier, done, prev, first = new, g, row, False
        if k is not None:
            at[k] = (len(rows), carrier)
        rows.append(row)
        if on_point is not None:
            on_point(g, row)
    return rows, at


class Schedule(NamedTuple):
    """Stress-placed strain steps (see the module docstring); strains in absolute units.

    The rules are those of :func:`jaxcomposite.protocols.shear_curve_host` (its module
    docstring); ``stress_floor``: changes of tau are judged against
    max(|tau|, stress_floor p) (:meth:`stress_scale`; 0: |tau| alone).
    """

    strain_min: float = 1e-5
    strain_max: float = 0.2
    per_decade: float = 8.0
    stress_step: float = 0.1
    dgamma_max: float = 2e-3
    dgamma_min: float = 1e-8
    event_factor: float = 0.5
    dz: float = 0.25
    hard_steps: int = 100
    target_steps: int = 32
    predict_tol: float = 1.0
    max_halvings: int = 4
    common: tuple = ()
    zero_energy_flat: bool = True
    stress_floor: float = 0.1

    def __repr__(self) -> str:
        # stress_floor at 0 is left out, so that the fingerprints of host-curve
        # checkpoints (:mod:`jaxcomposite.protocols._checkpoint`, repr of the schedule)
        # written without the field stay valid
        fields = [(k, v) for k, v in self._asdict().items()
                  if not (k == "stress_floor" and v == 0.0)]
        return "Schedule(" + ", ".join(f"{k}={v!r}" for k, v in fields) + ")"

    def check(self) -> "Schedule":
        if not 0 < self.strain_min < self.strain_max:
            raise ValueError(f"strain_min, strain_max: need 0 < strain_min < strain_max, got "
                             f"{self.strain_min}, {self.strain_max}")
        for k in ("per_decade", "stress_step", "dgamma_max", "dgamma_min", "dz"):
            if not getattr(self, k) > 0:
                raise ValueError(f"schedule.{k}: must be > 0, got {getattr(self, k)}")
        for k in ("target_steps", "max_halvings"):
            if int(getattr(self, k)) != getattr(self, k) or getattr(self, k) < 0:
                raise ValueError(f"schedule.{k}: must be an integer >= 0, got "
                                 f"{getattr(self, k)}")
        if not 0 <= self.stress_floor <= 1:
            raise ValueError(f"schedule.stress_floor: must lie in [0, 1], got "
                             f"{self.stress_floor}")
        if not 0 < self.event_factor <= 1:
            raise ValueError(f"schedule.event_factor: must lie in (0, 1], got "
                             f"{self.event_factor}")
        if not self.dgamma_min <= self.dgamma_max:
            raise ValueError("schedule.dgamma_min: must be <= dgamma_max")
        c = np.asarray(self.common, np.float64)
        if c.ndim != 1 or np.any(c <= 0) or np.any(np.diff(c) <= 0):
            raise ValueError("schedule.common: must be strictly increasing strains > 0")
        return self._replace(common=tuple(float(x) for x in c))

    def land(self, g: float, dg: float) -> tuple[float, float | None]:
        """(dg, the common strain it lands on or None): a step from strain ``g`` shortened
        so that it does not pass the next strain of ``common`` (the strains every curve of
        an ensemble records, for averages at fixed strain), or lengthened by at most 25 %
        to reach it instead of leaving a sliver."""
        for c in self.common:
            if c > g * (1 + 1e-12) + 1e-300:
                return (c - g, c) if c - g <= 1.25 * dg else (dg, None)
        return dg, None

    def network(self, row: dict) -> float:
        """z_nr of the point ``row`` as the schedule reads it: 0 at a zero-energy state
        (``row["zero_energy"]``, U/N at or below the minimiser's floor) when
        ``zero_energy_flat``, since the contacts left there are the relaxation's residue
        (overlaps ~1e-8 <D>, G and tau at round-off) that appear and vanish from one step
        to the next before shear jamming; else z_nr."""
        if self.zero_energy_flat and row.get("zero_energy", False):
            return 0.0
        return float(row["z_nr"])

    def has_tangent(self, row: dict) -> bool:
        """Whether the point ``row`` has a tangent to predict along: a contact network
        (:meth:`network` > 0) or a positive modulus (springs). Without either (an unjammed
        state with kappa_m = 0: G = 0, tau and U the relaxation's residuals) the curve is
        flat."""
        return bool(self.network(row) > 0 or row["G"] > 0)

    def stress_scale(self, row: dict) -> float:
        """The stress against which changes of tau at ``row`` are judged:
        max(|tau|, stress_floor p). With stress_floor = 0, |tau| (scale-free through the
        decades of the stiffening regime); with stress_floor > 0 a jammed state whose
        shear stress has fallen far below its pressure (|tau| << p: a residual stress
        unloading, creep towards unjamming) is judged on the scale of p, where otherwise
        every rearrangement of ~|tau| would be an event and the steps would shrink
        without end."""
        return max(abs(row["tau"]), self.stress_floor * max(row.get("pressure", 0.0), 0.0))

    def surprise(self, a: dict, b: dict, dg: float, newton_steps: int) -> bool:
        """An event between points a and b (dg apart): tau off its tangent prediction
        tau_a + G_a dg by more than stress_step times :meth:`stress_scale` (|tau_a|; a
        stress drop, a contact change the tangent did not see), z_nr jumping by more than
        dz, or more than hard_steps Newton steps. Without a tangent at a
        (:meth:`has_tangent`) only the last two count."""
        off = self.has_tangent(a) and (abs(b["tau"] - (a["tau"] + a["G"] * dg))
                                       > self.stress_step * self.stress_scale(a))
        jump = abs(self.network(b) - self.network(a)) > self.dz
        return bool(off or jump or newton_steps > self.hard_steps)

    def next_step(self, g: float, row: dict, prev: dict | None, last_dg: float,
                  event: bool, last_steps: int = 0) -> float:
        """The strain step after the point ``row`` at strain ``g`` (``prev``: the one before;
        ``last_steps``: the Newton steps the last step took)."""
        if g <= 0:
            return self.strain_min
        if self.target_steps > 0 and last_dg > 0 and last_steps > 0 and self.has_tangent(row):
            # continuation step control (Allgower & Georg, Introduction to Numerical
            # Continuation Methods, sec. 6.1): scale the step towards target_steps Newton
            # corrector steps, by at most x1.5 / x0.5 per point. Not without a tangent:
            # relaxing a floppy state costs the same at any step size.
            f = float(np.clip(np.sqrt(self.target_steps / last_steps), 0.5, 1.5))
            grown = last_dg * f
        else:
            grown = np.inf
        dg = min(self.dgamma_max, g * (10.0 ** (1.0 / self.per_decade) - 1.0))
        slope = row["G"]
        if prev is not None and last_dg > 0:
            slope = max(slope, (row["tau"] - prev["tau"]) / last_dg)
        if self.network(row) > 0 and row["tau"] > 0 and slope > 0:
            dg = min(dg, self.stress_step * row["tau"] / slope)
        if event:
            dg = min(dg, self.event_factor * last_dg)
        return max(min(dg, grown), self.dgamma_min)

    def predicted_ok(self, U0: float, U_start: float, row: dict, dg: float,
                     volume: float) -> bool:
        """Whether the start of a step lies within ``predict_tol`` of the energy the tangent
        expects at the new minimum, U0 + V (tau dg + G dg^2 / 2): the excess over that, in
        units of the expected change |V (tau dg + G dg^2 / 2)| (floored at
        V stress_floor p dg, as :meth:`stress_scale`, and at the energy's round-off
        1e-12 U0 + 1e-300). Always true without a tangent at ``row``
        (:meth:`has_tangent`: nothing to predict)."""
        if not self.has_tangent(row):
            return True
        dU = volume * (row["tau"] * dg + 0.5 * row["G"] * dg * dg)
        floor = volume * self.stress_floor * max(row.get("pressure", 0.0), 0.0) * dg
        scale = max(abs(dU), floor, 1e-12 * abs(U0), 1e-300)
        return (U_start - (U0 + dU)) <= self.predict_tol * scale
