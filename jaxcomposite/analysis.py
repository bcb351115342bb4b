"""Curve analysis of quasi-static stiffening runs (host side, pure numpy/scipy).

Observables follow "Programming strain-stiffening in soft composites via structural
memory near jamming" (Zhao, Pan et al.) and SPEC §3. Every function takes 1-D arrays
along one quasi-static path (or lists of them for ensembles); none needs JAX.

Units: simulation units (eps_p = <D> = 1) unless normalised. The particle shear
modulus is G_p = (3/2)(1 - nu_p) eps_p / <D>^3 (Methods, Eq. M10), so that
G~ = G/G_p and tau~ = tau/G_p. Exponents and the onset strain tau_c/G_0 do not depend
on the unit, so the fitting functions accept raw or normalised curves alike.

Conventions: points with non-finite or non-positive tau or G (e.g. unjammed steps with
tau = 0) are dropped before anything is done in log-log coordinates.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

NU_PS = 0.35
G_P = 1.5 * (1.0 - NU_PS)  #: particle shear modulus in simulation units (nu_p = 0.35)


def particle_shear_modulus(nu_p: float = NU_PS, eps_p: float = 1.0, D_mean: float = 1.0):
    """G_p = (3/2)(1 - nu_p) eps_p / <D>^3 (paper, Methods Eq. M10)."""
    return 1.5 * (1.0 - nu_p) * eps_p / D_mean**3


def normalise(x, nu_p: float = NU_PS):
    """Return x / G_p: G~ or tau~ from a modulus or stress in simulation units.

    Examples:
        >>> round(float(normalise(0.975)), 12)
        1.0
    """
    return np.asarray(x, dtype=float) / particle_shear_modulus(nu_p)


def to_physical(x_tilde, E_star_p: float | None = None, G_p_physical: float | None = None,
                nu_p: float = NU_PS):
    """Convert a normalised modulus/stress x~ = x/G_p to physical units.

    Give either the particles' physical shear modulus ``G_p_physical`` or their reduced
    modulus ``E_star_p`` = E_p / 2(1 - nu_p^2). With eps_p = (2/3) E*_p <D>^3 (SPEC §1),
    G_p = (3/2)(1 - nu_p) eps_p/<D>^3 = (1 - nu_p) E*_p. Result in the unit of the input
    modulus (e.g. Pa).
    """
    if (E_star_p is None) == (G_p_physical is None):
        raise ValueError("give exactly one of E_star_p or G_p_physical")
    gp = G_p_physical if G_p_physical is not None else (1.0 - nu_p) * E_star_p
    return np.asarray(x_tilde, dtype=float) * gp


# ---------------------------------------------------------------------------- helpers
def _loglog(tau, G):
    """Sorted, duplicate-merged log10(tau), log10(G) of the positive finite points."""
    tau = np.asarray(tau, dtype=float).ravel()
    G = np.asarray(G, dtype=float).ravel()
    if tau.shape != G.shape:
        raise ValueError(f"tau and G must have equal length, got {tau.size} and {G.size}")
    ok = np.isfinite(tau) & np.isfinite(G) & (tau > 0) & (G > 0)
    x, y = np.log10(tau[ok]), np.log10(G[ok])
    xu, inv = np.unique(x, return_inverse=True)  # sorted; duplicates averaged
    yu = np.bincount(inv, weights=y, minlength=xu.size) / np.bincount(inv, minlength=xu.size)
    return xu, yu


def _window_fits(x, y, lo_idx, hi_idx):
    """Vectorised least-squares line fits of y(x) over index ranges [lo, hi).

    Returns (slope, slope_se, intercept, intercept_se, n) arrays (prefix sums on
    centred data; standard errors from the residual variance, NaN for n <= 2).
    """
    x0, y0 = (x.mean(), y.mean()) if x.size else (0.0, 0.0)
    xc, yc = x - x0, y - y0
    c = [np.concatenate([[0.0], np.cumsum(v)]) for v in (np.ones_like(x), xc, yc, xc * xc,
                                                         xc * yc, yc * yc)]
    n, sx, sy, sxx, sxy, syy = (ci[hi_idx] - ci[lo_idx] for ci in c)
    with np.errstate(invalid="ignore", divide="ignore"):
        mx, my = sx / n, sy / n
        Sxx, Sxy, Syy = sxx - n * mx * mx, sxy - n * mx * my, syy - n * my * my
        slope = Sxy / Sxx
        ssr = np.maximum(Syy - slope * Sxy, 0.0)
        s2 = np.where(n > 2, ssr / np.maximum(n - 2, 1), np.nan)
        se = np.sqrt(s2 / Sxx)
        mxa = mx + x0  # back to uncentred x for the intercept
        icpt = my + y0 - slope * mxa
        se_i = np.sqrt(s2 * (1.0 / n + mxa * mxa / Sxx))
    return slope, se, icpt, se_i, n.astype(int)


# ------------------------------------------------------------------------ slopes, fits
def local_slopes(tau, G):
    """Local exponent d log G / d log tau by centred differences.

    Only positive finite points are used; they are sorted by tau and points sharing a
    tau are merged (mean of log G), so non-monotone paths are handled. Second-order
    centred differences on the non-uniform log grid (one-sided at the ends).

    Returns:
        (tau_sorted, slope): two arrays of equal length (empty if < 2 points).
    """
    x, y = _loglog(tau, G)
    if x.size < 2:
        return 10**x, np.full(x.size, np.nan)
    return 10**x, np.gradient(y, x)


class PowerLawFit(NamedTuple):
    """G = 10**intercept * tau**slope fitted in log10-log10 over [tau_lo, tau_hi]."""

    slope: float
    slope_err: float  #: standard error of the slope (NaN for n <= 2)
    intercept: float  #: log10 of the prefactor
    intercept_err: float
    n: int
    tau_lo: float
    tau_hi: float

    @property
    def prefactor(self) -> float:
        return 10.0**self.intercept


def power_law_fit(tau, G, tau_lo: float | None = None, tau_hi: float | None = None):
    """Least-squares fit of log10 G = intercept + slope log10 tau on tau_lo <= tau <= tau_hi.

    Examples:
        >>> tau = np.logspace(-6, -4, 21)
        >>> fit = power_law_fit(tau, 3.0 * tau**1.5)
        >>> round(fit.slope, 6), round(fit.prefactor, 6), fit.n
        (1.5, 3.0, 21)
    """
    x, y = _loglog(tau, G)
    lo = -np.inf if tau_lo is None else np.log10(tau_lo)
    hi = np.inf if tau_hi is None else np.log10(tau_hi)
    sel = (x >= lo - 1e-12) & (x <= hi + 1e-12)
    x, y = x[sel], y[sel]
    if x.size < 2:
        return PowerLawFit(np.nan, np.nan, np.nan, np.nan, int(x.size), np.nan, np.nan)
    s, se, i, se_i, n = _window_fits(x, y, np.array([0]), np.array([x.size]))
    return PowerLawFit(float(s[0]), float(se[0]), float(i[0]), float(se_i[0]), int(n[0]),
                       float(10 ** x[0]), float(10 ** x[-1]))


class AlphaWindows(NamedTuple):
    tau_lo: np.ndarray  #: lower stress bound of each window (a data point)
    tau_hi: np.ndarray  #: tau_lo * 10**decades
    alpha: np.ndarray
    alpha_err: np.ndarray
    n: np.ndarray  #: points in each window


def alpha_windows(tau, G, decades: float = 0.5, n_min: int = 4):
    """Power-law exponents fitted over sliding windows [tau_lo, tau_lo 10^decades].

    One window starts at every data point whose window fits inside the data's stress
    range and holds at least ``n_min`` points (paper, Extended Data Fig. 4(d): windows
    spanning half a decade of stress).
    """
    x, y = _loglog(tau, G)
    if x.size == 0:
        e = np.empty(0)
        return AlphaWindows(e, e, e, e, np.empty(0, int))
    hi_idx = np.searchsorted(x, x + decades + 1e-12, side="right")
    keep = (x + decades <= x[-1] + 1e-12) & (hi_idx - np.arange(x.size) >= max(n_min, 2))
    lo_idx = np.nonzero(keep)[0]
    hi_idx = hi_idx[keep]
    s, se, _, _, n = _window_fits(x, y, lo_idx, hi_idx)
    return AlphaWindows(10 ** x[lo_idx], 10 ** (x[lo_idx] + decades), s, se, n)


class AlphaMax(NamedTuple):
    alpha: float
    alpha_err: float
    tau_lo: float
    tau_hi: float


def alpha_max(tau, G, decades: float = 0.5, n_min: int = 4):
    """The paper's stiffening exponent: the largest exponent of G ~ tau^alpha fitted over
    windows spanning ``decades`` (half a decade) of stress (Extended Data Fig. 4(d)).

    Returns an :class:`AlphaMax` (alpha, fit standard error, window bounds); NaNs when no
    window holds ``n_min`` points.

    Examples:
        >>> tau = np.logspace(-7, -3, 81)
        >>> G = np.where(tau < 1e-5, (tau / 1e-5) ** 1.5, (tau / 1e-5) ** (2 / 3))
        >>> round(alpha_max(tau, G).alpha, 3)
        1.5
    """
    w = alpha_windows(tau, G, decades, n_min)
    good = np.isfinite(w.alpha)
    if not good.any():
        return AlphaMax(np.nan, np.nan, np.nan, np.nan)
    k = np.nanargmax(np.where(good, w.alpha, -np.inf))
    return AlphaMax(float(w.alpha[k]), float(w.alpha_err[k]), float(w.tau_lo[k]),
                    float(w.tau_hi[k]))


def alpha_in_window(tau, G, lo: float, hi: float):
    """(alpha, alpha_err) of the power-law fit over lo <= tau <= hi."""
    f = power_law_fit(tau, G, lo, hi)
    return f.slope, f.slope_err


# ------------------------------------------------------------------------------ onset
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


# ---------------------------------------------------------------------------- collapse
def fit_prefactor_32(tau, G, window: tuple[float, float] | None = None):
    """Prefactor A of G~ = A tau~^(3/2) with the exponent fixed to 3/2 (Fig. 4(a)).

    log10 A = mean(log10 G - 1.5 log10 tau) over window (lo, hi); default window: the
    :func:`alpha_max` window. Pass normalised curves (G~, tau~) for the paper's A.
    Returns (A, A_err), A_err from the standard error of the mean of log10 A.
    """
    if window is None:
        am = alpha_max(tau, G)
        window = (am.tau_lo, am.tau_hi)
    x, y = _loglog(tau, G)
    sel = (x >= np.log10(window[0]) - 1e-12) & (x <= np.log10(window[1]) + 1e-12)
    r = y[sel] - 1.5 * x[sel]
    if r.size == 0:
        return np.nan, np.nan
    la = r.mean()
    err = r.std(ddof=1) / np.sqrt(r.size) if r.size > 1 else np.nan
    return float(10**la), float(10**la * np.log(10) * err)


def fit_beta(kappa_m, A, A_err=None):
    """Fit A = C kappa_m^(-beta) in log-log (paper: beta ~ 0.68, Fig. 4(a) inset).

    Weighted by 1/sigma(log A)^2 when ``A_err`` is given. Returns (beta, beta_err, C).
    """
    k, a = np.asarray(kappa_m, float), np.asarray(A, float)
    ok = (k > 0) & (a > 0) & np.isfinite(k) & np.isfinite(a)
    w = None
    if A_err is not None:
        sig = np.asarray(A_err, float) / (a * np.log(10))
        ok &= np.isfinite(sig) & (sig > 0)
        w = 1.0 / sig[ok]
    x, y = np.log10(k[ok]), np.log10(a[ok])
    if x.size < 2:
        return np.nan, np.nan, np.nan
    if x.size == 2:
        p = np.polyfit(x, y, 1)
        return float(-p[0]), np.nan, float(10 ** p[1])
    p, cov = np.polyfit(x, y, 1, w=w, cov="unscaled" if w is not None else True)
    return float(-p[0]), float(np.sqrt(cov[0, 0])), float(10 ** p[1])


# --------------------------------------------------------------------------- crossings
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


# -------------------------------------------------------------------------- ensembles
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


# -------------------------------------------------------------------------- summaries
class CurveSummary(NamedTuple):
    alpha_max: float
    alpha_err: float
    alpha_tau_lo: float  #: window of alpha_max
    alpha_tau_hi: float
    G0: float  #: low-stress plateau modulus
    tau_c: float  #: onset stress (plateau line meets the alpha_max power law)
    onset_strain: float  #: tau_c / G0
    tau_iso: float  #: stress where z_nr first reaches z_iso = 2 dim
    U_na2_max: float  #: maximum non-affinity
    z_nr_at_U_max: float  #: z_nr at the non-affinity peak (paper: ~ z_iso)


def summarise_curve(strain, tau, G, z_nr, U_na2, dim: int):
    """All scalar descriptors of one stiffening curve, in the units of the inputs.

    ``strain`` is accepted for symmetry with the result-file curves (unused: the
    descriptors are functions of tau along the path).
    """
    del strain
    am = alpha_max(tau, G)
    G0 = plateau_modulus(tau, G)
    tc = onset_stress(tau, G, G0)
    U = np.asarray(U_na2, float)
    z = np.asarray(z_nr, float)
    fin = np.isfinite(U)
    k = int(np.argmax(np.where(fin, U, -np.inf))) if fin.any() else None
    return CurveSummary(am.alpha, am.alpha_err, am.tau_lo, am.tau_hi, G0, tc, tc / G0,
                        crossing_stress(tau, z, 2.0 * dim),
                        float(U[k]) if k is not None else np.nan,
                        float(z[k]) if k is not None else np.nan)
