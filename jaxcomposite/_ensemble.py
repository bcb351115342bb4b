"""Ensemble statistics over samples: NaN-aware mean and standard error, and sample
averages of curves y_k(x) interpolated onto a common (log-spaced) grid.

Public names are re-exported by :mod:`jaxcomposite.analysis`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class EnsembleMean(NamedTuple):
    grid: np.ndarray
    mean: np.ndarray
    sem: np.ndarray  #: standard error of the mean, std(ddof=1)/sqrt(count)
    count: np.ndarray  #: samples covering each grid point


def mean_sem(values, axis=None):
    """NaN-aware (mean, standard error of the mean); sem is NaN with < 2 values."""
    v = np.asarray(values, float)
    n = np.sum(np.isfinite(v), axis=axis)
    with np.errstate(invalid="ignore", divide="ignore"):
        m = np.nansum(v, axis=axis) / n
        dev = v - (m if axis is None else np.expand_dims(m, axis))
        var = np.nansum(dev**2, axis=axis) / (n - 1)
        sem = np.where(n >= 2, np.sqrt(var / n), np.nan)
    m = np.where(n >= 1, m, np.nan)
    return (float(m), float(sem)) if axis is None else (m, sem)


def ensemble_mean(curves_x, curves_y, grid=None, log: bool = True, n_grid: int = 40,
                  logy: bool | None = None, min_count: int = 2):
    """Sample average of curves y_k(x) on a common grid.

    Each sample is sorted by x (duplicates merged), then interpolated onto the grid
    points inside its own [min x, max x] only (no extrapolation). With ``log`` the
    default grid is log-spaced between the smallest and largest x of all samples and
    interpolation is in log x (non-positive x dropped); ``logy`` (default: ``log``)
    interpolates log y (non-positive y dropped). The mean is the arithmetic mean of y.

    Returns:
        :class:`EnsembleMean` (grid, mean, sem, count); mean and sem are NaN where
        fewer than ``min_count`` (2) samples cover a grid point.
    """
    logy = log if logy is None else logy
    prepared = []
    for cx, cy in zip(curves_x, curves_y, strict=True):
        cx, cy = np.asarray(cx, float).ravel(), np.asarray(cy, float).ravel()
        ok = np.isfinite(cx) & np.isfinite(cy)
        ok &= (cx > 0) if log else True
        ok &= (cy > 0) if logy else True
        x = np.log10(cx[ok]) if log else cx[ok]
        y = np.log10(cy[ok]) if logy else cy[ok]
        if x.size:
            xu, inv = np.unique(x, return_inverse=True)
            yu = np.bincount(inv, weights=y) / np.bincount(inv)
            prepared.append((xu, yu))
    if grid is None:
        if not prepared:
            grid = np.empty(0)
        else:
            lo = min(p[0][0] for p in prepared)
            hi = max(p[0][-1] for p in prepared)
            grid = np.logspace(lo, hi, n_grid) if log else np.linspace(lo, hi, n_grid)
    grid = np.asarray(grid, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        g = np.log10(grid) if log else grid
    Y = np.full((len(prepared), grid.size), np.nan)
    for k, (xu, yu) in enumerate(prepared):
        inside = (g >= xu[0] - 1e-12) & (g <= xu[-1] + 1e-12)
        yi = np.interp(g[inside], xu, yu)
        Y[k, inside] = 10**yi if logy else yi
    count = np.sum(np.isfinite(Y), axis=0)
    mean, sem = mean_sem(Y, axis=0) if len(prepared) else (np.full(grid.size, np.nan),) * 2
    mean = np.where(count >= min_count, mean, np.nan)
    sem = np.where(count >= max(min_count, 2), sem, np.nan)
    return EnsembleMean(grid, mean, sem, count)
