"""The prefactor of the stiffening law and its matrix-stiffness exponent (the collapse
G~ = A tau~^(3/2), A ~ kappa_m^(-beta)).

In the stiffening regime of a composite the modulus follows a power law of the stress,
``G = A tau^alpha``; with the matrix stiffness kappa_m the prefactor moves as
``A ~ kappa_m^(-beta)``, so that ``G`` against ``kappa_m^(-beta) tau^(3/2)`` collapses the
curves of all stiffnesses onto one line. :func:`power_law_prefactor` fits A over a stress
window, at a fixed exponent (the collapse's 3/2: ``log A = < log G - alpha log tau >``) or
a free one (least squares of ``log G`` on ``log tau``); :func:`stiffness_exponent` fits
``log A = c - beta log kappa_m``. Logarithms are base 10. Public names are re-exported by
:mod:`jaxcomposite.analysis`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class Prefactor(NamedTuple):
    """A power law ``G = A tau^alpha`` fitted over a stress window
    (:func:`power_law_prefactor`).

    Fields:
      log10_A: log10 of the prefactor (units of G / tau^alpha; NaN: < 2 points).
      alpha: the exponent (the fixed one, or the fitted one).
      n_points: points of the window used.
      rms: root-mean-square residual of log10 G about the fit.
    """

    log10_A: float
    alpha: float
    n_points: int
    rms: float


def power_law_prefactor(tau, G, lo: float, hi: float, alpha: float | None = 1.5) -> Prefactor:
    """Fit ``G = A tau^alpha`` to the points with ``lo <= |tau| <= hi`` and ``G > 0``.

    Args:
        tau: ``(P,)`` shear stress (any unit; enters as |tau|).
        G: ``(P,)`` shear modulus at the same points (same unit as tau).
        lo, hi: the stress window (unit of tau), ``0 < lo <= hi``.
        alpha: the fixed exponent (``log A`` is the mean of ``log G - alpha log tau``),
            or None to fit it by least squares with A.
    Returns:
        :class:`Prefactor` (NaN fields with fewer than 2 points, or with a free alpha on a
        single stress).

    Examples:
        >>> tau = np.logspace(-8, -7, 6)
        >>> f = power_law_prefactor(tau, 3.0 * tau**1.5, 1e-8, 1e-7)
        >>> round(10**f.log10_A, 12), f.alpha, f.n_points
        (3.0, 1.5, 6)
        >>> g = power_law_prefactor(tau, 2.0 * tau**0.9, 1e-8, 1e-7, alpha=None)
        >>> round(g.alpha, 12), round(10**g.log10_A, 9)
        (0.9, 2.0)
    """
    t, g = np.abs(np.asarray(tau, float).ravel()), np.asarray(G, float).ravel()
    if t.size != g.size:
        raise ValueError(f"G: length {g.size} differs from tau's {t.size}")
    if not 0 < lo <= hi:
        raise ValueError(f"lo, hi: need 0 < lo <= hi, got {lo!r}, {hi!r}")
    m = np.isfinite(t) & np.isfinite(g) & (g > 0) & (t >= lo) & (t <= hi)
    x, y = np.log10(t[m]), np.log10(g[m])
    nan = Prefactor(np.nan, np.nan if alpha is None else float(alpha), int(m.sum()), np.nan)
    if x.size < 2:
        return nan
    if alpha is None:
        if np.ptp(x) == 0:
            return nan
        a, c = np.polyfit(x, y, 1)
    else:
        a = float(alpha)
        c = float(np.mean(y - a * x))
    rms = float(np.sqrt(np.mean((y - (c + a * x)) ** 2)))
    return Prefactor(float(c), float(a), int(x.size), rms)


class StiffnessExponent(NamedTuple):
    """``A ~ kappa_m^(-beta)`` fitted over the stiffnesses (:func:`stiffness_exponent`).

    Fields:
      beta: the exponent (minus the slope of log A on log kappa_m).
      log10_A0: intercept, log10 A at kappa_m = 1.
      n_points: stiffnesses used (finite A, kappa_m > 0).
    """

    beta: float
    log10_A0: float
    n_points: int


def stiffness_exponent(kappa_m, log10_A) -> StiffnessExponent:
    """Least squares of ``log10 A = log10 A0 - beta log10 kappa_m``.

    Args:
        kappa_m: ``(K,)`` matrix stiffnesses (> 0; others are left out).
        log10_A: ``(K,)`` log10 prefactors (:func:`power_law_prefactor`; NaN left out).
    Returns:
        :class:`StiffnessExponent` (NaN with fewer than 2 distinct stiffnesses).

    Examples:
        >>> k = np.array([1e-7, 1e-6, 1e-5])
        >>> r = stiffness_exponent(k, np.log10(5.0 * k**-0.68))
        >>> round(r.beta, 12), round(10**r.log10_A0, 9), r.n_points
        (0.68, 5.0, 3)
    """
    k, a = np.asarray(kappa_m, float).ravel(), np.asarray(log10_A, float).ravel()
    if k.size != a.size:
        raise ValueError(f"log10_A: length {a.size} differs from kappa_m's {k.size}")
    m = np.isfinite(k) & (k > 0) & np.isfinite(a)
    x, y = np.log10(k[m]), a[m]
    if np.unique(x).size < 2:
        return StiffnessExponent(np.nan, np.nan, int(x.size))
    s, c = np.polyfit(x, y, 1)
    return StiffnessExponent(float(-s), float(c), int(x.size))
