"""Configuration and report of a relaxation: :class:`RelaxParams`, :class:`RelaxInfo`.

``RelaxParams`` is a frozen dataclass registered as a pytree: the choices that change the
program (``newton``, ``newton_method``, ``solver``, and FIRE's ``dt_start``, ``dt_max``, which
jax-md's ``fire_descent`` needs as concrete numbers) are static metadata, every other number
is a leaf. Jitted entry points take it as an ordinary argument, so a new tolerance or cap does
not recompile (only a new choice does).

Examples:
  >>> from jaxcomposite.minimize import RelaxParams
  >>> p = RelaxParams(atol=1e-12, newton_method="lm")
  >>> p.replace(rtol=1e-8).rtol
  1e-08
  >>> RelaxParams(max_iter=0)
  Traceback (most recent call last):
  ...
  ValueError: max_iter: must be an integer >= 1, got 0
"""

from __future__ import annotations

import dataclasses
import numbers
from typing import Any, NamedTuple

import jax

Array = Any

_FLOATS = ("atol", "rtol", "dt_start", "dt_max", "newton_rtol", "u_floor",
           "u_floor_springs", "newton_max_step", "lm_radius")
_INTS = ("max_iter", "newton_max", "lm_max")
# dt_start / dt_max are static: jax-md's fire_descent casts them to concrete scalars
_STATIC = ("newton", "solver", "newton_method", "dt_start", "dt_max")
_SOLVERS = ("auto", "dense", "cg", "sparse")
_METHODS = ("line", "lm")


@dataclasses.dataclass(frozen=True)
class RelaxParams:
    """Settings of :func:`~jaxcomposite.minimize.relax` (units: energy eps, length <D>).

    Attributes:
      atol: absolute force tolerance on mean_i |F_i| (the paper's 5e-13).
      rtol: relative tolerance, in units of the mean bond force f_s.
      max_iter: cap on FIRE iterations over the whole relaxation.
      dt_start, dt_max: FIRE's initial and largest time step (static).
      newton: polish with Newton stages (static).
      newton_rtol: FIRE hands over to Newton at mean |F| <= newton_rtol * f_s.
      newton_max: undamped Newton steps per ``"line"`` stage.
      solver: linear solver of the Newton steps, ``"auto" | "dense" | "cg" | "sparse"``
        (static; ``"sparse"`` is host SuperLU, damped stage only).
      u_floor, u_floor_springs: zero-energy rule, U/N below which a state counts as
        relaxed, without / with springs.
      newton_max_step: largest particle displacement of an undamped step.
      newton_method: ``"line"`` (line search) or ``"lm"`` (damped, trust region) (static).
      lm_max: damped-Newton steps per stage.
      lm_radius: largest trust radius (particle displacement per damped step).

    Numbers are checked when given as Python numbers (one line naming the field and its
    valid range); inside traced code the fields are arrays and are not checked.
    """

    atol: float = 5e-13
    rtol: float = 1e-9
    max_iter: int = 200_000
    dt_start: float = dataclasses.field(default=0.1, metadata=dict(static=True))
    dt_max: float = dataclasses.field(default=1.0, metadata=dict(static=True))
    newton: bool = dataclasses.field(default=True, metadata=dict(static=True))
    newton_rtol: float = 1e-3
    newton_max: int = 20
    solver: str = dataclasses.field(default="auto", metadata=dict(static=True))
    u_floor: float = 1e-20
    u_floor_springs: float = 1e-30
    newton_max_step: float = 0.05
    newton_method: str = dataclasses.field(default="line", metadata=dict(static=True))
    lm_max: int = 400
    lm_radius: float = 0.005

    def __post_init__(self):
        for name in _FLOATS:
            v = getattr(self, name)
            if isinstance(v, numbers.Real) and not isinstance(v, bool):
                if not v >= 0:
                    raise ValueError(f"{name}: must be a number >= 0, got {v!r}")
                object.__setattr__(self, name, float(v))
        for name in ("dt_start", "dt_max", "lm_radius", "newton_max_step"):
            v = getattr(self, name)
            if isinstance(v, float) and v <= 0:
                raise ValueError(f"{name}: must be > 0, got {v!r}")
        for name in _INTS:
            v = getattr(self, name)
            if isinstance(v, numbers.Real) and not isinstance(v, bool):
                if v != int(v) or v < 1:
                    raise ValueError(f"{name}: must be an integer >= 1, got {v!r}")
                object.__setattr__(self, name, int(v))
        if not isinstance(self.newton, bool):
            raise ValueError(f"newton: must be True or False, got {self.newton!r}")
        if self.newton_method not in _METHODS:
            raise ValueError(f"newton_method: must be 'lm' or 'line', got "
                             f"{self.newton_method!r}")
        if self.solver not in _SOLVERS:
            raise ValueError(f"solver: must be 'auto', 'dense', 'cg' or 'sparse', got "
                             f"{self.solver!r}")
        if self.solver == "sparse" and self.newton_method != "lm":
            raise ValueError("solver: 'sparse' (host SuperLU) serves the damped stage only;"
                             " use newton_method='lm' or solver 'auto' / 'dense' / 'cg'")

    def floor_for(self, state):
        """The zero-energy rule's U/N floor for ``state``: ``u_floor`` for particles only,
        ``u_floor_springs`` when it has springs."""
        return self.u_floor if state.springs.shape[-2] == 0 else self.u_floor_springs

    def replace(self, **changes) -> "RelaxParams":
        """A copy with ``changes`` applied (validated like the constructor)."""
        return dataclasses.replace(self, **changes)

    _replace = replace  # NamedTuple spelling, kept for existing scripts

    def _asdict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}


jax.tree_util.register_dataclass(
    RelaxParams,
    data_fields=[f.name for f in dataclasses.fields(RelaxParams) if f.name not in _STATIC],
    meta_fields=list(_STATIC))


class RelaxInfo(NamedTuple):
    """Report of one relaxation (scalars; a leading batch axis under ``vmap``).

    Attributes:
      iterations: FIRE iterations.
      force_evals: FIRE force evaluations plus Newton (force + Hessian) evaluations.
      newton_steps: Newton steps (undamped or damped).
      mean_force, max_force: mean_i |F_i| and max_i |F_i| at the end (eps/<D>).
      force_scale: f_s, mean |g_b| over the bonds that carry force.
      tolerance: the tolerance the state was judged by, min(atol, rtol f_s) with the
        round-off floor.
      converged: mean_force <= tolerance (or the zero-energy rule).
      rebuilds: neighbour-list rebuilds.
      overflow: the neighbour list overflowed.
      result: :class:`~jaxcomposite.minimize.RESULTS` code, why the relaxation stopped.
    """

    iterations: Array
    force_evals: Array
    newton_steps: Array
    mean_force: Array
    max_force: Array
    force_scale: Array
    tolerance: Array
    converged: Array
    rebuilds: Array
    overflow: Array
    result: Array
