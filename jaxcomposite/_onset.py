"""Where stiffening starts: the low-stress plateau G_0, the onset stress tau_c and strain
tau_c/G_0, and threshold crossings along a path (Gamma_SJ, the stress where z_nr reaches
z_iso). Paper: Fig. 2(d), Fig. 3(c), Fig. 5(a), Extended Data Fig. 3; SPEC §3.

Inputs are 1-D arrays along one quasi-static path, in any common unit. Public names are
re-exported by :mod:`jaxcomposite.analysis`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ._powerlaw import _loglog, _window_fits, alpha_max, power_law_fit


def plateau_modulus(tau, G, tol: float = 0.1, n_min: int = 3):
    """Low-stress plateau modulus G_0 (paper: "the shear modulus in the linear regime at
    low stresses", Fig. 2(d), Extended Data Fig. 3).

    Definition: sort the positive points by tau; grow the low-stress prefix of k points
    and fit log G vs log tau on it; the plateau is the longest prefix (k >= n_min) before
    the fitted slope first reaches |slope| >= ``tol``. G_0 = median of G on it. Fitting
    the prefix (rather than pointwise slopes) keeps noisy curves from ending the plateau
    spuriously. If even the first ``n_min`` points are not flat (no plateau resolved),
    G_0 is the median of those lowest-stress points.
    """
    x, y = _loglog(tau, G)
    if x.size == 0:
        return np.nan
    if x.size <= n_min:
        return float(10 ** np.median(y))
    ks = np.arange(n_min, x.size + 1)
    s = _window_fits(x, y, np.zeros_like(ks), ks)[0]
    bad = np.nonzero(~(np.abs(s) < tol))[0]
    if bad.size == 0:
        k = ks[-1]  # flat throughout
    elif bad[0] == 0:
        k = n_min  # no plateau resolved: fall back to the lowest-stress points
    else:
        k = ks[bad[0] - 1]
    return float(10 ** np.median(y[:k]))


def onset_stress(tau, G, G0: float | None = None, factor: float | None = None,
                 decades: float = 0.5, n_min: int = 4):
    """Onset stress tau_c of stiffening.

    Default (``factor=None``): tau_c is where the plateau line G = G_0 meets the steepest
    stiffening power law (the :func:`alpha_max` fit), tau_c = (G_0/A)^(1/alpha). This is
    the convention under which curves collapse as G/G_0 vs tau/tau_c onto a plateau and
    a power law through (1, 1) (Extended Data Fig. 3(a)); it is NaN when the fitted
    alpha_max < 0.1 (no stiffening). With ``factor`` given, tau_c is instead the stress
    at which G first exceeds factor*G_0 (log-log interpolation along sorted tau).
    """
    G0 = plateau_modulus(tau, G) if G0 is None else G0
    if factor is not None:
        x, y = _loglog(tau, G)
        return float(10 ** first_crossing(x, y, np.log10(factor * G0)))
    am = alpha_max(tau, G, decades, n_min)
    if not (am.alpha >= 0.1):
        return np.nan
    fit = power_law_fit(tau, G, am.tau_lo, am.tau_hi)
    return float(10 ** ((np.log10(G0) - fit.intercept) / fit.slope))


def onset_strain(tau, G, factor: float | None = None):
    """Onset strain tau_c / G_0 (Fig. 2(d) bottom, Fig. 3(c))."""
    G0 = plateau_modulus(tau, G)
    return onset_stress(tau, G, G0, factor) / G0


def first_crossing(strain, values, threshold: float):
    """Strain at which ``values`` first exceeds ``threshold`` (strictly), interpolated
    linearly between the bracketing steps; strain[0] if it starts above; NaN if never.

    Used for the shear-jamming strain Gamma_SJ (p > 0 or z_nr reaching z_iso, SPEC §3).

    Examples:
        >>> round(first_crossing([0.0, 0.1, 0.2, 0.3], [0.0, 0.0, 2.0, 3.0], 1.0), 12)
        0.15
    """
    s = np.asarray(strain, float).ravel()
    v = np.asarray(values, float).ravel()
    above = np.nonzero(v > threshold)[0]
    if above.size == 0:
        return np.nan
    i = above[0]
    if i == 0:
        return float(s[0])
    v0, v1 = v[i - 1], v[i]
    t = (threshold - v0) / (v1 - v0) if np.isfinite(v0) else 1.0
    return float(s[i - 1] + np.clip(t, 0.0, 1.0) * (s[i] - s[i - 1]))


def crossing_stress(tau, z_nr, z_iso: float = 4.0):
    """Stress at which z_nr first crosses z_iso = 2d from below along the path
    (Fig. 5(a) arrows), interpolating linearly in log tau between the two bracketing
    steps. Steps with tau <= 0 are skipped. NaN when z_nr never reaches z_iso or is
    already >= z_iso at the first stressed step (no crossing: pre-jammed).
    """
    tau = np.asarray(tau, float).ravel()
    z = np.asarray(z_nr, float).ravel()
    ok = (tau > 0) & np.isfinite(tau) & np.isfinite(z)
    tau, z = tau[ok], z[ok]
    reached = np.nonzero(z >= z_iso)[0]
    if reached.size == 0 or reached[0] == 0:
        return np.nan
    i = reached[0]
    t = (z_iso - z[i - 1]) / (z[i] - z[i - 1])
    x0, x1 = np.log10(tau[i - 1]), np.log10(tau[i])
    return float(10 ** (x0 + t * (x1 - x0)))


class NetworkRegime(NamedTuple):
    tau_net: float  #: stress at the first step with non-rattler contacts (z_nr > 0)
    z_net: float  #: z_nr at that step (frictionless networks form near z_iso at once)
    tau_iso: float  #: stress where z_nr crosses z_iso (interpolated, :func:`crossing_stress`)
    decades: float  #: log10(tau_iso / tau_net)
    alpha: float  #: secant exponent log(G_iso / G_net) / log(tau_iso / tau_net)
    alpha_pre: float  #: the same from the last step before the network formed


def network_regime(tau, G, z_nr, z_iso: float = 4.0):
    """Exponent of the regime between the contact network's formation and isostaticity.

    Below z_iso the paper's composites stiffen through the springs, G~ ~ kappa_m U_na^2
    (Fig. 4e), and the 3/2 regime ends where z_nr reaches z_iso. Along a path of an
    unjammed, cured packing, z_nr is 0 until the non-rattler contact network forms in one
    event (frictionless shear jamming is discontinuous: z_nr jumps to ~z_iso - 0.5), then
    rises to z_iso. This returns that regime's secant exponent,

        alpha = log(G(tau_iso) / G(tau_net)) / log(tau_iso / tau_net),

    with G(tau_iso) interpolated log-log between the steps bracketing the crossing. The
    window has no free threshold: any threshold between 0 and the jump picks the same step.

    Args:
        tau, G, z_nr: (n,) along the path, in step order (any common stress unit).
        z_iso: the isostatic contact number 2d.
    Returns:
        :class:`NetworkRegime`. All NaN when the network exists at the first step
        (pre-jammed) or never forms; tau_iso onwards NaN when z_nr never crosses z_iso.
        Steps with tau <= 0 or G <= 0 are skipped for the interpolation.

    Examples:
        >>> tau = np.logspace(-10, -6, 41)
        >>> z = np.where(tau < 1e-9, 0.0, 3.5 + 0.25 * np.log10(tau / 1e-9))
        >>> G = np.where(tau < 1e-9, 1e-6, 1e-6 * (tau / 1e-9) ** 1.5)
        >>> r = network_regime(tau, G, z)
        >>> round(r.decades, 6), round(r.alpha, 6)
        (2.0, 1.5)
    """
    tau = np.asarray(tau, float).ravel()
    G = np.asarray(G, float).ravel()
    z = np.asarray(z_nr, float).ravel()
    nan = NetworkRegime(*([np.nan] * 6))
    formed = np.nonzero(z > 0)[0]
    if formed.size == 0 or formed[0] == 0:
        return nan
    i = formed[0]
    good = (tau > 0) & (G > 0) & np.isfinite(tau) & np.isfinite(G)
    if not good[i]:
        return nan
    t_iso = crossing_stress(tau, z, z_iso)
    if not (np.isfinite(t_iso) and t_iso > tau[i]):
        return NetworkRegime(float(tau[i]), float(z[i]), np.nan, np.nan, np.nan, np.nan)
    o = np.argsort(tau[good])
    lg_iso = np.interp(np.log(t_iso), np.log(tau[good][o]), np.log(G[good][o]))

    def secant(j):
        return float((lg_iso - np.log(G[j])) / np.log(t_iso / tau[j])) if good[j] else np.nan

    return NetworkRegime(float(tau[i]), float(z[i]), float(t_iso),
                         float(np.log10(t_iso / tau[i])), secant(i), secant(i - 1))
