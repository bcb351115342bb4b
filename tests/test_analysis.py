"""Tests of jaxcomposite.analysis on synthetic curves with planted exponents."""

import numpy as np
import pytest

from jaxcomposite import analysis as an


def synth(G0=1e-6, tc=1e-7, tx=1e-5, n=141, noise=0.02, seed=0, lo=-10, hi=-3):
    """Plateau G0 below tc, G ~ tau^(3/2) up to tx, then tau^(2/3); lognormal noise."""
    rng = np.random.default_rng(seed)
    tau = np.logspace(lo, hi, n)
    G = np.where(tau < tc, G0, G0 * (tau / tc) ** 1.5)
    Gx = G0 * (tx / tc) ** 1.5
    G = np.where(tau < tx, G, Gx * (tau / tx) ** (2 / 3))
    return tau, G * np.exp(noise * rng.standard_normal(n))


def test_normalisation_and_units():
    assert an.G_P == pytest.approx(0.975)
    assert an.normalise(0.975) == pytest.approx(1.0)
    assert an.normalise(1.0, nu_p=0.5) == pytest.approx(1 / 0.75)
    # G_p = (1 - nu) E*_p; E* = 2.3 GPa -> G_p = 1.495 GPa
    assert an.to_physical(2.0, E_star_p=2.3e9) == pytest.approx(2 * 0.65 * 2.3e9)
    assert an.to_physical(1e-6, G_p_physical=1.6e9) == pytest.approx(1.6e3)
    with pytest.raises(ValueError):
        an.to_physical(1.0)


def test_local_slopes_exact_and_robust():
    tau = np.logspace(-6, -2, 30)
    t, s = an.local_slopes(tau, 2 * tau**0.75)
    np.testing.assert_allclose(s, 0.75, atol=1e-10)
    # shuffled, duplicated, with unjammed zeros and NaNs
    rng = np.random.default_rng(1)
    tt = np.concatenate([tau, tau[:5], [0.0, 0.0, np.nan]])
    GG = np.concatenate([2 * tau**0.75, 2 * tau[:5] ** 0.75, [1.0, 0.0, 1.0]])
    p = rng.permutation(tt.size)
    t2, s2 = an.local_slopes(tt[p], GG[p])
    assert t2.size == tau.size and np.all(np.diff(t2) > 0)
    np.testing.assert_allclose(s2, 0.75, atol=1e-10)


def test_local_slopes_piecewise():
    tau, G = synth(noise=0.0)
    t, s = an.local_slopes(tau, G)
    assert np.all(np.abs(s[(t > 1e-9) & (t < 5e-8)]) < 1e-9)
    np.testing.assert_allclose(s[(t > 2e-7) & (t < 5e-6)], 1.5, atol=1e-9)
    np.testing.assert_allclose(s[(t > 2e-5)], 2 / 3, atol=1e-9)


def test_power_law_fit_and_error():
    rng = np.random.default_rng(2)
    tau = np.logspace(-5, -2, 200)
    G = 0.3 * tau**0.64 * np.exp(0.05 * rng.standard_normal(tau.size))
    f = an.power_law_fit(tau, G)
    assert abs(f.slope - 0.64) < 4 * f.slope_err
    assert 0.0 < f.slope_err < 0.02
    assert f.prefactor == pytest.approx(0.3, rel=0.1)
    # standard error against scipy's linregress
    from scipy.stats import linregress

    r = linregress(np.log10(tau), np.log10(G))
    assert f.slope == pytest.approx(r.slope) and f.slope_err == pytest.approx(r.stderr)
    assert f.intercept_err == pytest.approx(r.intercept_stderr)
    sub = an.power_law_fit(tau, G, 1e-4, 1e-3)
    assert 1e-4 <= sub.tau_lo and sub.tau_hi <= 1e-3 and sub.n < tau.size
    a, e = an.alpha_in_window(tau, G, 1e-4, 1e-3)
    assert (a, e) == (sub.slope, sub.slope_err)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_alpha_max_recovers_three_halves(seed):
    tau, G = synth(seed=seed)
    am = an.alpha_max(tau, G)
    assert 1.4 < am.alpha < 1.62
    assert 0 < am.alpha_err < 0.1
    assert am.tau_hi / am.tau_lo == pytest.approx(10**0.5)
    assert 1e-7 * 0.9 <= am.tau_lo and am.tau_hi <= 1e-5 * 1.1  # inside the 3/2 branch
    w = an.alpha_windows(tau, G)
    assert np.all(w.n >= 4)
    assert np.all(w.tau_hi <= tau.max() * (1 + 1e-9))
    # windows fully in the 2/3 branch give 2/3
    high = w.tau_lo > 2e-5
    np.testing.assert_allclose(w.alpha[high], 2 / 3, atol=0.1)


def test_alpha_max_granular_only_and_empty():
    tau = np.logspace(-8, -3, 60)
    am = an.alpha_max(tau, tau ** (2 / 3))
    assert am.alpha == pytest.approx(2 / 3, abs=1e-9)
    assert np.isnan(an.alpha_max(tau[:3], tau[:3]).alpha)
    assert np.isnan(an.alpha_max([0, 0], [1, 1]).alpha)


def test_plateau_onset():
    tau, G = synth()
    G0 = an.plateau_modulus(tau, G)
    assert G0 == pytest.approx(1e-6, rel=0.03)
    tc = an.onset_stress(tau, G, G0)
    assert tc == pytest.approx(1e-7, rel=0.25)
    # factor definition: G = 2 G0 at tau = tc 2^(2/3) on the noiseless curve
    t0, g0 = synth(noise=0.0, n=701)
    tc2 = an.onset_stress(t0, g0, 1e-6, factor=2.0)
    assert tc2 == pytest.approx(1e-7 * 2 ** (2 / 3), rel=1e-3)
    assert an.onset_strain(t0, g0) == pytest.approx(0.1, rel=0.02)
    # no stiffening: no onset
    flat = np.full(50, 3.0)
    assert an.plateau_modulus(np.logspace(-5, -1, 50), flat) == pytest.approx(3.0)
    assert np.isnan(an.onset_stress(np.logspace(-5, -1, 50), flat))


def test_prefactor_and_beta():
    rng = np.random.default_rng(3)
    kappas = np.array([1e-7, 2e-7, 5e-7, 1e-6])
    beta_true, C = 0.68, 2e-3
    A_fit, A_err = [], []
    for k in kappas:
        A = C * k**-beta_true
        tau = np.logspace(-6, -4, 40)
        G = A * tau**1.5 * np.exp(0.01 * rng.standard_normal(tau.size))
        a, e = an.fit_prefactor_32(tau, G, (1e-6, 1e-4))
        assert a == pytest.approx(A, rel=0.02) and e > 0
        A_fit.append(a)
        A_err.append(e)
    beta, beta_err, C_fit = an.fit_beta(kappas, A_fit, A_err)
    assert beta == pytest.approx(beta_true, abs=0.02) and 0 < beta_err < 0.05
    assert C_fit == pytest.approx(C, rel=0.2)
    b2, _, _ = an.fit_beta(kappas, C * kappas**-0.5)
    assert b2 == pytest.approx(0.5)
    # default window from alpha_max
    tau, G = synth(noise=0.0)
    a, _ = an.fit_prefactor_32(tau, G)
    assert a == pytest.approx(1e-6 * 1e-7**-1.5, rel=1e-6)


def test_crossings_hand_computed():
    assert an.first_crossing([0, 1, 2, 3], [0, 0, 4, 8], 2.0) == pytest.approx(1.5)
    assert an.first_crossing([0, 1, 2], [5, 6, 7], 2.0) == 0.0
    assert np.isnan(an.first_crossing([0, 1, 2], [0, 1, 1], 2.0))
    # pressure first positive: interpolation between the last zero and first positive step
    assert an.first_crossing([0.0, 0.01, 0.02, 0.03], [0, 0, 0, 1e-6], 0.0) == pytest.approx(0.02)
    # z_nr crosses 4 between tau = 1e-6 (z=3.8) and 1e-4 (z=4.2): midpoint in log -> 1e-5
    tau = [0.0, 1e-7, 1e-6, 1e-4, 1e-3]
    z = [0.0, 3.5, 3.8, 4.2, 4.5]
    assert an.crossing_stress(tau, z, 4.0) == pytest.approx(1e-5)
    # 3/4 of the way in log
    assert an.crossing_stress([1e-6, 1e-2], [3.0, 4.0 + 1 / 3], 4.0) == pytest.approx(1e-3)
    assert np.isnan(an.crossing_stress([1e-6, 1e-5], [4.1, 4.3]))  # pre-jammed
    assert np.isnan(an.crossing_stress([1e-6, 1e-5], [3.1, 3.3]))  # never
    assert an.crossing_stress([1e-6, 1e-5], [3.0, 6.0], 6.0) == pytest.approx(1e-5)  # 3D


def test_ensemble_mean_aligned_grid():
    rng = np.random.default_rng(4)
    x = np.logspace(-6, -2, 25)
    Y = np.exp(rng.standard_normal((5, x.size))) * x**1.5
    res = an.ensemble_mean([x] * 5, list(Y), grid=x)
    np.testing.assert_allclose(res.mean, Y.mean(0), rtol=1e-10)
    np.testing.assert_allclose(res.sem, Y.std(0, ddof=1) / np.sqrt(5), rtol=1e-10)
    assert np.all(res.count == 5)
    # linear grid, own-range only: sample 2 covers half the grid
    xl = np.linspace(0, 1, 11)
    y1, y2, y3 = xl.copy(), 2 * xl, 3 * xl
    res = an.ensemble_mean([xl, xl, xl[:6]], [y1, y2, y3[:6]], grid=xl, log=False)
    np.testing.assert_array_equal(res.count, [3] * 6 + [2] * 5)
    np.testing.assert_allclose(res.mean[:6], 2 * xl[:6])
    np.testing.assert_allclose(res.mean[6:], 1.5 * xl[6:])
    np.testing.assert_allclose(res.sem[6:], np.std([xl[6:], 2 * xl[6:]], 0, ddof=1) / np.sqrt(2))
    # fewer than two samples -> NaN
    res = an.ensemble_mean([xl, xl[:3]], [y1, y2[:3]], grid=xl, log=False)
    assert np.all(np.isfinite(res.mean[:3])) and np.all(np.isnan(res.mean[3:]))
    assert np.all(np.isnan(res.sem[3:]))
    # default log grid spans all samples; log-log interpolation exact for power laws
    xa, xb = np.logspace(-6, -3, 7), np.logspace(-5, -2, 9)
    res = an.ensemble_mean([xa, xb], [xa**1.5, 2 * xb**1.5], n_grid=30)
    assert res.grid[0] == pytest.approx(1e-6) and res.grid[-1] == pytest.approx(1e-2)
    both = res.count == 2
    np.testing.assert_allclose(res.mean[both], 1.5 * res.grid[both] ** 1.5, rtol=1e-9)


def test_strain_average_is_the_mean_at_fixed_strain():
    # samples on different (refined) schedules; tau_k = c_k g^2, G_k = d_k g^3 (exact in
    # log strain only at the schedule points, so compare on a grid made of common points)
    ga = np.geomspace(1e-4, 1e-1, 61)
    gb = np.sort(np.concatenate([ga, np.sqrt(ga[:-1] * ga[1:])]))  # refined everywhere
    gc = np.concatenate([[0.0], ga])  # a leading 0 (unstrained) is dropped
    S = [ga, gb, gc]
    c, d = [1.0, 2.0, 3.0], [4.0, 1.0, 1.0]
    tau = [ck * g**2 for ck, g in zip(c, S)]
    G = [dk * g**3 for dk, g in zip(d, S)]
    res = an.strain_average(S, {"tau": tau, "G": G}, grid=ga)
    assert res.count == 3
    np.testing.assert_allclose(res.mean["tau"], 2.0 * ga**2, rtol=1e-12)
    np.testing.assert_allclose(res.mean["G"], 2.0 * ga**3, rtol=1e-12)
    np.testing.assert_allclose(res.sem["G"], np.std(d, ddof=1) / np.sqrt(3) * ga**3, rtol=1e-12)
    # the ensemble curve <G>(<tau>) = 2 (<tau>/2)^(3/2): alpha = 3/2 over every window
    am = an.alpha_max(res.mean["tau"], res.mean["G"])
    assert am.alpha == pytest.approx(1.5, abs=1e-9)
    # default grid: the range every sample covers; linear-in-log-strain interpolation
    res = an.strain_average([ga, ga[5:20]], {"y": [np.log(ga), np.log(ga[5:20])]}, n_grid=50)
    assert res.strain[0] == pytest.approx(ga[5]) and res.strain[-1] == pytest.approx(ga[19])
    np.testing.assert_allclose(res.mean["y"], np.log(res.strain), rtol=1e-12)
    # default: the union of the recorded strains inside the common range
    res = an.strain_average([ga[::2], gb], {"y": [np.log(ga[::2]), np.log(gb)]})
    np.testing.assert_array_equal(res.strain, gb[(gb >= ga[0]) & (gb <= ga[::2][-1])])
    np.testing.assert_allclose(res.mean["y"], np.log(res.strain), rtol=1e-12)
    with pytest.raises(ValueError, match="curves\\['y'\\]"):
        an.strain_average([ga, ga], {"y": [ga]})
    with pytest.raises(ValueError, match="share no strain range"):
        an.strain_average([ga[:5], ga[10:]], {"y": [ga[:5], ga[10:]]})


def test_mean_sem():
    v = [1.0, 2.0, 3.0, np.nan]
    m, s = an.mean_sem(v)
    assert m == pytest.approx(2.0) and s == pytest.approx(1 / np.sqrt(3))
    m, s = an.mean_sem([5.0])
    assert m == 5.0 and np.isnan(s)


def test_bootstrap_sem_of_a_mean_and_of_an_ensemble_exponent():
    rng = np.random.default_rng(7)
    x = list(rng.normal(size=50))
    b = an.bootstrap(lambda s: float(np.mean(s)), x, n_boot=4000, seed=3)
    assert b.value == pytest.approx(np.mean(x), rel=1e-14)
    # the bootstrap SE of a mean -> std(ddof=0)/sqrt(K); 4000 replicas: ~1.1% spread
    assert b.sem == pytest.approx(np.std(x) / np.sqrt(50), rel=0.05)
    again = an.bootstrap(lambda s: float(np.mean(s)), x, n_boot=4000, seed=3)
    np.testing.assert_array_equal(again.replicas, b.replicas)  # seeded: reproducible
    assert an.bootstrap(lambda s: float(np.mean(s)), [2.0] * 5, n_boot=50).sem == 0.0
    # the ensemble curve of samples G_k = d_k tau^(3/2) at fixed strain is a 3/2 power law
    # whatever the resample: alpha 3/2 with zero spread; exponents a_k scattered: SE > 0
    g = np.geomspace(1e-4, 1e-1, 41)

    def alpha(members):
        sa = an.strain_average([g] * len(members), {"tau": [g**2] * len(members),
                                                    "G": [m(g) for m in members]}, grid=g)
        return an.alpha_max(sa.mean["tau"], sa.mean["G"]).alpha

    same = an.bootstrap(alpha, [lambda s, d=d: d * s**3 for d in (1.0, 2.0, 5.0)], n_boot=40)
    assert same.value == pytest.approx(1.5, abs=1e-9) and same.sem < 1e-9
    spread = an.bootstrap(alpha, [lambda s, a=a: s ** (2 * a) for a in (1.2, 1.5, 1.8)],
                          n_boot=200)
    assert 0.02 < spread.sem < 0.5 and np.isfinite(spread.replicas).all()
    # NaN replicas are kept, and left out of the SE
    nan_some = an.bootstrap(lambda s: np.nan if s.count(0.0) > 1 else 1.0, [0.0, 1.0, 2.0],
                            n_boot=100)
    assert np.isnan(nan_some.replicas).any() and nan_some.sem == 0.0
    with pytest.raises(ValueError, match="samples"):
        an.bootstrap(np.mean, [1.0])
    with pytest.raises(ValueError, match="n_boot"):
        an.bootstrap(np.mean, [1.0, 2.0], n_boot=1)


def test_summarise_curve():
    tau, G = synth(noise=0.0)
    strain = np.cumsum(np.ones_like(tau))
    z = np.interp(np.log10(tau), [-10, -3], [3.0, 5.0])  # z = 4 at tau = 10^-6.5
    U = 1.0 / (1e-3 + (z - 4.0) ** 2)
    s = an.summarise_curve(strain, tau, G, z, U, dim=2)
    assert isinstance(s, an.CurveSummary)
    assert s.alpha_max == pytest.approx(1.5, abs=1e-6)
    assert s.G0 == pytest.approx(1e-6, rel=1e-6)
    assert s.tau_c == pytest.approx(1e-7, rel=1e-3)
    assert s.onset_strain == pytest.approx(0.1, rel=1e-3)
    assert s.tau_iso == pytest.approx(10**-6.5, rel=1e-6)
    assert s.z_nr_at_U_max == pytest.approx(4.0, abs=0.03)
    assert s.U_na2_max == pytest.approx(U.max())


def test_network_regime_hand_computed():
    """Secant exponent from the formation step to the interpolated z_iso crossing, computed
    by hand on a five-step path; the pre-jump variant starts one step earlier."""
    tau = np.array([1e-10, 1e-9, 1e-8, 1e-7, 1e-6])
    G = np.array([1e-6, 2e-6, 4e-6, 1e-4, 1e-3])
    z = np.array([0.0, 3.6, 3.8, 4.2, 4.3])
    r = an.network_regime(tau, G, z)
    t_iso = 10 ** (-8 + 0.5)  # z = 4 halfway (log tau) between 1e-8 and 1e-7
    g_iso = np.exp(0.5 * (np.log(4e-6) + np.log(1e-4)))
    assert r.tau_net == 1e-9 and r.z_net == 3.6
    assert r.tau_iso == pytest.approx(t_iso, rel=1e-12)
    assert r.decades == pytest.approx(1.5, rel=1e-12)
    assert r.alpha == pytest.approx(np.log(g_iso / 2e-6) / np.log(t_iso / 1e-9), rel=1e-12)
    assert r.alpha_pre == pytest.approx(np.log(g_iso / 1e-6) / np.log(t_iso / 1e-10),
                                        rel=1e-12)
    # a planted power law between formation and z_iso is recovered exactly
    tt = np.logspace(-10, -6, 41)
    zz = np.where(tt < 1e-9, 0.0, 3.5 + 0.25 * np.log10(tt / 1e-9))
    gg = np.where(tt < 1e-9, 1e-6, 1e-6 * (tt / 1e-9) ** 1.5)
    assert an.network_regime(tt, gg, zz).alpha == pytest.approx(1.5, abs=1e-12)


def test_network_regime_undefined_cases():
    tau = np.array([1e-10, 1e-9, 1e-8])
    G = np.array([1e-6, 2e-6, 4e-6])
    pre = an.network_regime(tau, G, np.array([3.9, 4.0, 4.1]))  # jammed at rest
    assert all(np.isnan(pre))
    never = an.network_regime(tau, G, np.zeros(3))
    assert all(np.isnan(never))
    short = an.network_regime(tau, G, np.array([0.0, 3.5, 3.7]))  # never isostatic
    assert short.tau_net == 1e-9 and short.z_net == 3.5
    assert np.isnan(short.tau_iso) and np.isnan(short.alpha)
    unrelaxed = an.network_regime(tau, np.array([1e-6, -1.0, 4e-6]), np.array([0, 3.5, 4.1]))
    assert all(np.isnan(unrelaxed))  # G <= 0 at the formation step: no start point


def _hardening_path():
    """A shear path: unjammed, crossing z_iso at step 10, G ~ tau^0.5 for one decade,
    then tau^0.8 up to a stress drop after step 40, then flow with G ~ tau^0.3."""
    g = np.linspace(1e-3, 0.2, 80)
    tau = np.empty(80)
    tau[:41] = 1e-7 * np.exp(np.linspace(-3.0, 12.0, 41))  # strictly rising
    flow = 1e-7 * np.exp(12.0) * (1.0 + 0.02 * np.sin(np.arange(39)))
    flow[0] = 0.5 * tau[40]  # the first drop
    tau[41:] = flow
    z = np.where(np.arange(80) < 10, 3.5, 4.2)
    z[9] = 3.9  # crosses 4 between steps 9 and 10
    t_iso = an.crossing_stress(tau, z, 4.0)
    G = np.where(tau <= 10 * t_iso, tau**0.5, (10 * t_iso) ** 0.5 * (tau / (10 * t_iso)) ** 0.8)
    G[41:] = 2e-5 * tau[41:] ** 0.3
    return g, tau, G, z, t_iso


def test_granular_branch_windows_against_polyfit():
    g, tau, G, z, t_iso = _hardening_path()
    r = an.granular_branch(g, tau, G, z)
    assert r.tau_iso == pytest.approx(t_iso, rel=1e-14)
    first = (z >= 4) & (tau >= t_iso) & (tau <= 10 * t_iso)
    assert first.sum() >= 3 and r.n_first == first.sum()
    assert r.alpha_first == pytest.approx(0.5, abs=1e-12)
    elastic = np.zeros(80, bool)
    elastic[10:41] = True  # the crossing step to the last step before the drop
    ref = np.polyfit(np.log10(tau[elastic]), np.log10(G[elastic]), 1)[0]
    assert r.n_elastic == 31 and r.alpha_elastic == pytest.approx(ref, rel=1e-10)
    assert 0.5 < r.alpha_elastic < 0.8
    assert r.strain_drop == pytest.approx(g[40], rel=1e-14)
    assert r.decades_elastic == pytest.approx(np.log10(tau[40] / tau[10]), rel=1e-12)
    top = tau[z >= 4].max()
    last = (z >= 4) & (tau >= top / 10)
    ref = np.polyfit(np.log10(tau[last]), np.log10(G[last]), 1)[0]
    assert r.n_last == last.sum() and r.alpha_last == pytest.approx(ref, rel=1e-10)


def test_granular_branch_drop_tolerance_and_undefined_cases():
    g, tau, G, z, _ = _hardening_path()
    dip = tau.copy()
    dip[30] = dip[29] * (1 - 1e-4)  # a dip of 1e-4 inside the elastic branch
    assert an.granular_branch(g, dip, G, z).strain_drop == pytest.approx(g[29])
    assert an.granular_branch(g, dip, G, z, drop_rtol=1e-3).strain_drop == pytest.approx(g[40])
    nojam = an.granular_branch(g, tau, G, np.full(80, 3.5))
    pre = an.granular_branch(g, tau, G, np.full(80, 4.5))  # jammed at the first step
    for r in (nojam, pre):
        assert np.isnan(r.tau_iso) and np.isnan(r.alpha_elastic) and r.n_elastic == 0
    rising = an.granular_branch(g[:41], tau[:41], G[:41], z[:41])  # no drop on the path
    assert np.isnan(rising.strain_drop) and rising.n_elastic == 31
    early = tau.copy()
    early[11] = 0.5 * early[10]  # falls right after the crossing: too short to fit
    r = an.granular_branch(g, early, G, z)
    assert r.n_elastic == 1 and np.isnan(r.alpha_elastic)
    bare_tau, bare_G = tau.copy(), G.copy()
    bare_tau[:10] = bare_G[:10] = 0.0  # kappa_m = 0: no stress before the network forms
    r = an.granular_branch(g, bare_tau, bare_G, z)
    assert r.tau_iso == tau[10] and r.n_elastic == 31
    bad = G.copy()
    bad[20] = -1.0  # an unrelaxed step (G < 0) is skipped, not fitted
    assert an.granular_branch(g, tau, bad, z).n_elastic == 30
