"""Scan specs: the defaults, the embedded demo spec, validation of every key
(:func:`check_spec`) and reading a TOML spec file (:func:`load_spec`). The keys, their
types and ranges are listed in the docstring of :mod:`jaxcomposite.scan`'s ``_scan``."""

from __future__ import annotations

import itertools
import os
import tomllib
from collections import Counter

import numpy as np

from ..prepare._pipeline import PrepareSpec, validate
from ..protocols._schedule import Refine, Schedule, log_schedule

DEFAULTS = dict(
    dim=2, n=256, samples=4, seed=0, phi_eq=[0.80], phi=[0.84], kappa_m=[0.0, 1e-6],
    pure_shear=[0.0], pre_shear=[0.0], train_amplitude=[0.0], train_cycles=0,
    post_pure_shear=[0.0], directions=[1], strain_min=1e-4, strain_max=0.3,
    strain_points=30, dgamma_max=2e-3, hs_sweeps=2000, save_states=[0, -1], refine_depth=2,
)

#: optional solver keys (defaults: RelaxParams.newton_method, Context.predict, "refine")
SOLVER_KEYS = ("newton", "predict", "curve")
#: optional schedule keys (defaults: Refine.g_rtol, Schedule.stress_step, no linear grid,
#: no states saved by contact number, zero-energy contacts read as a network)
SCHEDULE_KEYS = ("refine_g_rtol", "stress_step", "common_dgamma", "save_z",
                 "zero_energy_flat", "stress_floor")
#: the curve paths of the ``curve`` key
CURVES = ("refine", "host")

#: The embedded default of ``jaxcomposite demo``: a small 2D stiffening scan (4 curves),
#: relaxed with the damped Newton stage (sparse factorisations on CPU; timings in
#: benchmarks/results/demo.md).
#: phi = 0.84 lies below the jamming point of phi_eq = 0.80 packings at this N, so the
#: particles shear-jam during the measurement.
DEMO_SPEC = dict(DEFAULTS, n=128, samples=2, kappa_m=[0.0, 1e-6], strain_points=16,
                 strain_max=0.2, refine_depth=1, hs_sweeps=500, dgamma_max=5e-3,
                 newton="lm", predict=False)

_LISTS = ("phi_eq", "phi", "kappa_m", "pure_shear", "pre_shear", "train_amplitude",
          "post_pure_shear", "directions", "save_states")
_INTS = ("dim", "n", "samples", "seed", "train_cycles", "strain_points", "hs_sweeps",
         "refine_depth")
_FLOATS = ("strain_min", "strain_max", "dgamma_max")


def _check_host_keys(s: dict) -> None:
    """The optional keys of ``curve = "host"`` (stress_step, common_dgamma,
    zero_energy_flat, stress_floor, save_z): types and ranges, and that the curve is the
    host one."""
    for k, lo, hi in (("stress_step", 0.0, 1.0), ("common_dgamma", 0.0, 0.05)):
        v = s.get(k)
        if k in s and (isinstance(v, bool) or not isinstance(v, (int, float))
                       or not (lo < v <= hi or (k == "common_dgamma" and v == 0))):
            raise ValueError(f"scan spec: {k} must be a number in ({lo:g}, {hi:g}], got {v!r}")
        if k in s and s.get("curve", "refine") != "host":
            raise ValueError(f"scan spec: {k} applies to curve = \"host\" only")
    if "stress_floor" in s:
        v = s["stress_floor"]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v <= 1:
            raise ValueError(f"scan spec: stress_floor must be a number in [0, 1], got {v!r}")
        if s.get("curve", "refine") != "host":
            raise ValueError("scan spec: stress_floor applies to curve = \"host\" only")
    if "zero_energy_flat" in s:
        if not isinstance(s["zero_energy_flat"], bool):
            raise ValueError(f"scan spec: zero_energy_flat must be true or false, got "
                             f"{s['zero_energy_flat']!r}")
        if s.get("curve", "refine") != "host":
            raise ValueError("scan spec: zero_energy_flat applies to curve = \"host\" only")
    if "save_z" in s:
        v = s["save_z"]
        if (not isinstance(v, (list, tuple)) or not v or any(
                isinstance(x, bool) or not isinstance(x, (int, float)) or not 0 < x <= 12
                for x in v)):
            raise ValueError(f"scan spec: save_z must be a list of contact numbers in (0, 12], "
                             f"got {v!r}")
        if s.get("curve", "refine") != "host":
            raise ValueError("scan spec: save_z applies to curve = \"host\" only")
        s["save_z"] = [float(x) for x in v]


def check_spec(spec: dict) -> dict:
    """Fill defaults and validate every key; raise ValueError naming the key."""
    valid = set(DEFAULTS) | set(SOLVER_KEYS) | set(SCHEDULE_KEYS)
    unknown = sorted(set(spec) - valid)
    if unknown:
        raise ValueError(f"scan spec: unknown key(s) {unknown}; valid keys: {sorted(valid)}")
    s = dict(DEFAULTS, **spec)
    if "newton" in s and s["newton"] not in ("line", "lm"):
        raise ValueError(f"scan spec: newton must be 'line' or 'lm', got {s['newton']!r}")
    if "predict" in s and not isinstance(s["predict"], bool):
        raise ValueError(f"scan spec: predict must be true or false, got {s['predict']!r}")
    if "curve" in s and s["curve"] not in CURVES:
        raise ValueError(f"scan spec: curve must be one of {list(CURVES)}, got {s['curve']!r}")
    _check_host_keys(s)
    if "refine_g_rtol" in s:
        v = s["refine_g_rtol"]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 < v <= 2:
            raise ValueError(f"scan spec: refine_g_rtol must be a number in (0, 2], got {v!r}")
    for k in _INTS:
        if isinstance(s[k], bool) or not isinstance(s[k], int):
            raise ValueError(f"scan spec: {k} must be an integer, got {s[k]!r}")
    for k in _FLOATS:
        if isinstance(s[k], bool) or not isinstance(s[k], (int, float)):
            raise ValueError(f"scan spec: {k} must be a number, got {s[k]!r}")
    for k in _LISTS:
        v = s[k]
        if not isinstance(v, (list, tuple)):
            v = [v]
        if len(v) == 0 and k != "save_states":
            raise ValueError(f"scan spec: {k} must be a non-empty list")
        if any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in v):
            raise ValueError(f"scan spec: {k} must hold numbers, got {v!r}")
        s[k] = list(v)
        dup = sorted(x for x, c in Counter(map(float, v)).items() if c > 1)
        if dup:
            raise ValueError(f"scan spec: {k} holds a value twice ({dup}); each value once")
    if s["samples"] < 1:
        raise ValueError(f"scan spec: samples must be >= 1, got {s['samples']}")
    if any(d not in (1, -1) for d in s["directions"]):
        raise ValueError(f"scan spec: directions must be +1 or -1, got {s['directions']}")
    if any(not (np.isfinite(k) and k >= 0) for k in s["kappa_m"]):
        raise ValueError(f"scan spec: kappa_m values must be >= 0, got {s['kappa_m']}")
    if not 0 < s["strain_min"] < s["strain_max"] <= 2.0:
        raise ValueError("scan spec: need 0 < strain_min < strain_max <= 2, got "
                         f"{s['strain_min']}, {s['strain_max']}")
    if s["strain_points"] < 2:
        raise ValueError(f"scan spec: strain_points must be >= 2, got {s['strain_points']}")
    if not 0 <= s["refine_depth"] <= 8:
        raise ValueError(f"scan spec: refine_depth must lie in [0, 8], got {s['refine_depth']}")
    if not 0 < s["dgamma_max"] <= 0.05:
        raise ValueError(f"scan spec: dgamma_max must lie in (0, 0.05], got {s['dgamma_max']}")
    for pe, ph, ps, gp, ta, pp in itertools.product(
            s["phi_eq"], s["phi"], s["pure_shear"], s["pre_shear"], s["train_amplitude"],
            s["post_pure_shear"]):
        try:
            validate(_prep_spec(s, pe, ph, ps, gp, ta, pp, s["seed"]))
        except ValueError as e:
            raise ValueError(f"scan spec: {e}") from None
    return s


def schedule_refine(s: dict) -> Refine:
    """The :class:`~jaxcomposite.protocols.Refine` of a checked spec (refine_depth and the
    optional refine_g_rtol)."""
    return Refine(depth=s["refine_depth"], g_rtol=float(s.get("refine_g_rtol",
                                                              Refine().g_rtol)))


def common_strains(s: dict) -> np.ndarray:
    """The strains every curve of a checked spec records (> 0, increasing): the log
    schedule's (strain_min .. strain_max, strain_points) and, with ``common_dgamma`` > 0,
    every multiple of it below strain_max. With ``curve = "host"`` the stress-placed
    points of each curve lie between them."""
    g = log_schedule(s["strain_min"], s["strain_max"], s["strain_points"])[1:]
    h = float(s.get("common_dgamma", 0.0))
    if h > 0:
        lin = h * np.arange(1, int(np.floor(s["strain_max"] / h * (1 - 1e-12))) + 1)
        g = np.union1d(g, lin)
    return g


def host_schedule(s: dict):
    """The :class:`~jaxcomposite.protocols.Schedule` of a checked spec with
    ``curve = "host"`` (strain_min, strain_max, dgamma_max, stress_step, common strains),
    else None."""
    if s.get("curve", "refine") != "host":
        return None
    kw = dict(strain_min=float(s["strain_min"]), strain_max=float(s["strain_max"]),
              dgamma_max=float(s["dgamma_max"]), common=tuple(common_strains(s)))
    if "stress_step" in s:
        kw["stress_step"] = float(s["stress_step"])
    # absent: false, the schedule of the files written before the key existed
    kw["zero_energy_flat"] = bool(s.get("zero_energy_flat", False))
    # absent: 0, the event test of the files written before the key existed
    kw["stress_floor"] = float(s.get("stress_floor", 0.0))
    return Schedule(**kw).check()


EXAMPLE_SPEC = "examples/scan_n512_lm.toml"


def load_spec(path) -> dict:
    """Read and validate a TOML scan spec (keys at the top level or under [scan]).

    Raises FileNotFoundError / ValueError, one line naming ``SPEC`` and the file: missing,
    unreadable, not TOML, or empty (no ``[scan]`` table and no keys: an empty file would
    otherwise run the default scan), then the errors of :func:`check_spec`."""
    p = os.fspath(path)
    if not os.path.exists(p) or os.path.isdir(p):  # a pipe (<(...), /dev/stdin) is fine
        why = "is a directory" if os.path.isdir(p) else "does not exist"
        raise FileNotFoundError(f"SPEC: {p!r} {why}")
    try:
        with open(p, "rb") as f:
            raw = tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"SPEC: {p!r} is not valid TOML ({e})") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ValueError(f"SPEC: {p!r} cannot be read ({e})") from None
    raw = raw.get("scan", raw)
    if not isinstance(raw, dict) or not raw:
        raise ValueError(f"SPEC: {p!r} has no [scan] table (nor top-level scan keys); "
                         f"see {EXAMPLE_SPEC}")
    try:
        return check_spec(raw)
    except ValueError as e:
        raise ValueError(f"SPEC {p!r}: {e}") from None


def _prep_spec(s, pe, ph, ps, gp, ta, pp, seed) -> PrepareSpec:
    return PrepareSpec(dim=s["dim"], n=s["n"], phi_eq=pe, phi=ph, seed=seed, kappa_m=0.0,
                       pure_shear=ps, pre_shear=gp, train_amplitude=ta,
                       train_cycles=s["train_cycles"] if ta > 0 else 0, post_pure_shear=pp,
                       hs_sweeps=s["hs_sweeps"])
