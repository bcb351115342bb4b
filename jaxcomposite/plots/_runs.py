"""Reading the runs of a SPEC §6 result file into the curve families that the plotting
functions of :mod:`jaxcomposite.plots` take (``curves = {key: [run, ...]}``, a run being
a dict of 1-D float arrays named as the result-file datasets).

>>> runs = [("r0", {"kappa_m": 1e-6, "seed": 0}, {"tau": [1.0]}),
...         ("r1", {"kappa_m": 1e-6, "seed": 1}, {"tau": [2.0]}),
...         ("r2", {"kappa_m": 0.0, "seed": 0}, {"tau": [3.0]})]
>>> curves, _, _, dim = group_runs(runs)
>>> {k: len(v) for k, v in curves.items()}, dim
({0.0: 1, 1e-06: 2}, 2)
"""

from __future__ import annotations

import os

import h5py
import numpy as np

from ..io._schema import CURVES as CURVE_NAMES
from ._style import DIRECTION_LS, _is_num, param_label

__all__ = ["CURVE_NAMES", "read_runs", "group_runs"]

_REQUIRED = ("strain", "tau", "G")


def _attr(v):
    v = v.decode() if isinstance(v, bytes) else v
    if isinstance(v, np.ndarray):
        return tuple(v.ravel().tolist()) if v.size != 1 else _attr(v.item())
    return v.item() if isinstance(v, np.generic) else v


def _orient(cur):
    """Express tau and strain along the shear direction: a run whose median nonzero
    value is negative (an L run stored with lab-frame signs) is negated."""
    for n in ("tau", "strain"):
        v = cur.get(n)
        if v is not None:
            nz = v[np.isfinite(v) & (v != 0)]
            if nz.size and np.median(nz) < 0:
                cur[n] = -v
    return cur


def read_runs(path, orient: bool = True):
    """All runs of a SPEC §6 result file: list of (group name, attrs, curves) with the
    groups found at any depth (a run group holds at least strain, tau and G). With
    ``orient``, tau and strain of each run are made positive along its shear direction
    (see :func:`_orient`). A missing or non-HDF5 file raises ValueError naming it."""
    out = []

    def visit(name, obj):
        if isinstance(obj, h5py.Group) and all(
                n in obj and isinstance(obj[n], h5py.Dataset) for n in _REQUIRED):
            cur = {n: np.asarray(obj[n][()], float) for n in CURVE_NAMES if n in obj}
            cur = _orient(cur) if orient else cur
            out.append((name, {k: _attr(v) for k, v in obj.attrs.items()}, cur))

    try:
        f = h5py.File(path, "r")
    except FileNotFoundError:
        raise ValueError(f"{os.fspath(path)}: no such file") from None
    except OSError as e:
        raise ValueError(f"{os.fspath(path)}: not a readable HDF5 result file ({e})") from None
    with f:
        f.visititems(visit)
    return out


_PER_RUN = ("seed", "sample", "run_index", "written_utc", "host", "versions", "wall_s",
            "elapsed_s", "created", "n_unconverged", "cpu_s", "newton_steps", "factorisations",
            "fire_iterations",
            # where a sample came from (run_scan(attrs=...) in the reproductions)
            "chain_seed", "packing", "milestone", "sweeps", "tau_alpha_age", "phi_J")


def group_runs(runs, ignore=_PER_RUN):
    """Group ``read_runs`` output into families for the plotting functions.

    Runs are grouped by all attributes except ``ignore`` and ``version*`` ones
    (per-sample, diagnostic and provenance attributes: seed, n_unconverged, host,
    written_utc, ...), so that the samples of one parameter point are averaged. If only
    kappa_m varies, families are keyed by kappa_m; else by a label in words of the varying
    attributes (``$\\kappa_m$ = 1e-6, direction -``), coloured by kappa_m, L runs
    (direction -1) dashed.

    Returns:
        (curves, colour_values, linestyles, dim) ready for e.g. :func:`plot_stiffening`.
    """
    groups: dict = {}
    for _, attrs, cur in runs:
        key = tuple(sorted((k, v) for k, v in attrs.items()
                           if k not in ignore and not k.startswith("version")))
        groups.setdefault(key, []).append(cur)
    params = [dict(k) for k in groups]
    varying = sorted({n for p in params for n in p if any(q.get(n) != p.get(n)
                                                          for q in params)},
                     key=lambda n: (n != "kappa_m", n == "direction", n))
    dims = {p.get("dim") for p in params} - {None}
    dim = int(dims.pop()) if len(dims) == 1 else 2
    if varying in ([], ["kappa_m"]) and all(_is_num(p.get("kappa_m")) for p in params):
        curves = {float(p["kappa_m"]): g for p, g in zip(params, groups.values(), strict=True)}
        return dict(sorted(curves.items())), None, None, dim
    curves, cv, ls = {}, {}, {}

    def order(t):  # numbers by value, then the rest by text, attribute by attribute
        return tuple((0, float(v), "") if _is_num(v) else (1, 0.0, str(v))
                     for v in (t[0].get(n) for n in varying))

    for p, g in sorted(zip(params, groups.values(), strict=True), key=order):
        lbl = ", ".join(param_label(n, p.get(n)) for n in varying)
        curves[lbl] = g
        if _is_num(p.get("kappa_m")):
            cv[lbl] = float(p["kappa_m"])
        ls[lbl] = DIRECTION_LS.get(p.get("direction"), "-")
    return curves, cv, ls, dim
