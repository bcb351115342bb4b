"""The analysis convention of the stiffening exponent (reproductions/power/CONVENTION.md),
rule by rule, on synthetic curves with known exponents: which points count, the common
schedule average, the regime bounds, the window grid and its OLS slopes, the local slope
and its plateau, the bootstrap over chains, the verdict and the other readings."""

import numpy as np
import pytest

from jaxcomposite import analysis
from jaxcomposite.analysis import (chain_bootstrap, counted_points, curve_exponent,
                                   find_plateau, largest_window_slope, local_slope_grid,
                                   other_readings, schedule_mean, stiffening_regime, verdict,
                                   window_slopes)

T_NET, T_X = 1e-10, 1e-8  # network forms at T_NET; 3/2 turns to 2/3 at T_X = tau_iso


def synth(per_decade=20, lo=-11.0, hi=-5.0, jump=10.0, noise=0.0, seed=0, g_scale=1.0):
    """One curve: z_nr = 0 below T_NET, then 3.5 rising by 0.25 per decade (z_iso = 4 at
    T_X); G = (tau/T_X)^1.5 below T_X, (tau/T_X)^(2/3) above, and G / ``jump`` before
    the network (the discontinuous step at its formation); log-normal noise."""
    tau = np.logspace(lo, hi, int(round((hi - lo) * per_decade)) + 1)
    z = np.where(tau < T_NET * (1 - 1e-9), 0.0, np.minimum(3.5 + 0.25 * np.log10(tau / T_NET), 5))
    G = np.where(tau < T_X, (tau / T_X) ** 1.5, (tau / T_X) ** (2 / 3)) * g_scale
    G = np.where(z > 0, G, G / jump)
    G *= 10 ** (noise * np.random.default_rng(seed).normal(size=tau.size))
    one = np.ones_like(tau)
    return dict(strain=tau * 1e3, tau=tau, G=G, z_nr=z, converged=one, mean_force=1e-16 * one)


# §1 --------------------------------------------------------------------------------------

def test_counted_points_needs_both_criteria_and_positive_values():
    conv = [1, 1, 0, 1, 1, 1, 0]
    force = [1e-14, 6e-13, 1e-14, 1e-14, 1e-14, np.nan, 1e-12]
    G = [1.0, 1.0, 1.0, 0.0, 1.0, 1.0, 1.0]
    tau = [1e-9, 1e-9, 1e-9, 1e-9, -2e-9, 1e-9, 1e-9]  # |tau| counts: the L direction
    c = counted_points(conv, force, G, tau)
    assert c.mask.tolist() == [True, False, False, False, True, False, False]
    assert (c.n_points, c.n_counted, c.n_unconverged, c.n_force, c.n_nonpositive) == (7, 2, 2,
                                                                                      3, 1)
    assert counted_points(conv, force, G, tau, atol=1e-11).n_counted == 3


def test_counted_points_refuses_unequal_lengths():
    with pytest.raises(ValueError, match="mean_force: length 2"):
        counted_points([1, 1, 1], [0, 0], [1, 1, 1], [1, 1, 1])


# §2 --------------------------------------------------------------------------------------

def _curve(strain, tau, G, z, conv=None):
    one = np.ones(len(strain))
    return dict(strain=np.asarray(strain, float), tau=np.asarray(tau, float),
                G=np.asarray(G, float), z_nr=np.asarray(z, float),
                converged=one if conv is None else np.asarray(conv, float),
                mean_force=1e-16 * one)


def test_schedule_mean_only_where_every_sample_counts():
    s = [1e-4, 2e-4, 4e-4, 8e-4, 1.6e-3]
    a = _curve(s, [1, 2, 3, 4, 5], [10, 20, 30, 40, 50], [0, 3.5, 4, 4, 4])
    b = _curve([1e-4, 4e-4, 8e-4, 1.6e-3],  # misses 2e-4
               [3, 5, 6, 7], [30, 50, 60, -1], [0, 4, 4, 4])  # G <= 0 at 1.6e-3
    c = _curve(s, [2, 2, 2, 2, 2], [5, 5, 5, 5, 5], [1, 1, 1, 1, 1], conv=[1, 1, 1, 0, 1])
    e = schedule_mean([a, b, c])
    # kept: 1e-4 and 4e-4; lost: 2e-4 (b missing), 8e-4 (c unconverged), 1.6e-3 (b's G)
    assert e.strain.tolist() == [1e-4, 4e-4]
    np.testing.assert_allclose(e.tau, [(1 + 3 + 2) / 3, (3 + 5 + 2) / 3])
    np.testing.assert_allclose(e.G, [(10 + 30 + 5) / 3, (30 + 50 + 5) / 3])
    np.testing.assert_allclose(e.z_nr, [1 / 3, 3])
    assert (e.n_samples, e.n_schedule, e.n_lost) == (3, 5, 3)
    assert e.fraction_lost == pytest.approx(0.6)


def test_schedule_mean_matches_strains_to_round_off_and_signs():
    s = np.array([1e-4, 3e-4, 1e-3])
    a = _curve(s, [1, 2, 3], [1, 2, 3], [4, 4, 4])
    b = _curve(-s * (1 + 1e-12), [-3, -4, -5], [3, 4, 5], [4, 4, 4])  # an L run
    e = schedule_mean([a, b])
    assert e.n_schedule == 3 and e.n_lost == 0
    np.testing.assert_allclose(e.tau, [2, 3, 4])


def test_declared_schedule_leaves_each_curves_own_points_out():
    """Curves that record the common strains plus points of their own (a host-path scan):
    with the declared schedule only the common strains are schedule points, so the
    private points neither enter the mean nor count as lost; without it the union loses
    them."""
    common = [1e-4, 2e-4, 4e-4]
    a = _curve([1e-4, 1.5e-4, 2e-4, 4e-4], [1, 9, 2, 3], [1, 9, 2, 3], [4, 4, 4, 4])
    b = _curve([1e-4, 2e-4, 3e-4, 4e-4], [3, 4, 9, 5], [3, 4, 9, 5], [4, 4, 4, 4])
    e = schedule_mean([a, b], schedule=common)
    assert e.strain.tolist() == common and (e.n_schedule, e.n_lost) == (3, 0)
    np.testing.assert_allclose(e.tau, [2, 3, 4])
    u = schedule_mean([a, b])
    assert (u.n_schedule, u.n_lost) == (5, 2) and u.strain.tolist() == common
    with pytest.raises(ValueError, match="schedule"):
        schedule_mean([a, b], schedule=[2e-4, 1e-4])


# §3 --------------------------------------------------------------------------------------

def test_regime_bounds_by_hand_interpolation():
    tau = np.array([1e-12, 2e-12, 1e-11, 3e-11, 1e-10, 3e-10, 1e-9, 3e-9])
    z = np.array([0.0, 3.4, 0.0, 3.5, 3.7, 3.9, 4.3, 4.5])  # network breaks once, re-forms
    r = stiffening_regime(tau, z)
    assert r.tau_net == 3e-11 and r.i_net == 3 and r.has_network and r.reaches_iso
    x0, x1 = np.log10(3e-10), np.log10(1e-9)
    x_iso = x0 + (4 - 3.9) / (4.3 - 3.9) * (x1 - x0)
    assert np.log10(r.tau_iso) == pytest.approx(x_iso, abs=1e-12)
    assert np.log10(r.tau_hi) == pytest.approx(x_iso + 1, abs=1e-12)
    # the bracketing point 3e-10 does not count: the bracket is 1e-10 .. 1e-9
    counted = np.ones(tau.size, bool)
    counted[5] = False
    r2 = stiffening_regime(tau, z, counted)
    x0 = np.log10(1e-10)
    assert np.log10(r2.tau_iso) == pytest.approx(x0 + (4 - 3.7) / (4.3 - 3.7) * (x1 - x0),
                                                 abs=1e-12)


def test_regime_without_isostatic_point_and_without_network():
    tau = np.logspace(-10, -8, 5)
    r = stiffening_regime(tau, [0, 3.5, 3.6, 3.7, 3.8])
    assert not r.reaches_iso and np.isnan(r.tau_iso) and r.tau_hi == tau[-1]
    assert r.tau_net == tau[1]
    r0 = stiffening_regime(tau, np.zeros(5))
    assert not r0.has_network and np.isnan(r0.tau_net) and r0.i_net == -1
    r1 = stiffening_regime(tau, [4.1, 4.2, 4.3, 4.4, 4.5])  # jammed from the start
    assert r1.tau_net == tau[0] and r1.tau_iso == tau[0] and r1.tau_hi == pytest.approx(
        10 * tau[0])


# §4 --------------------------------------------------------------------------------------

def test_window_slopes_are_ols_fits_on_the_fixed_grid():
    c = synth(per_decade=17, noise=0.05, seed=3)
    tau, G = c["tau"], c["G"]
    lo, hi = 2e-9, 3e-7
    w = window_slopes(tau, G, lo, hi)
    n_expected = int(np.floor((np.log10(hi / lo) - 0.5) / 0.02 + 1e-9)) + 1
    assert w.start.size == n_expected
    np.testing.assert_allclose(w.start, np.log10(lo) + 0.02 * np.arange(n_expected))
    x, y = np.log10(tau), np.log10(G)
    for j in (0, 17, n_expected - 1):
        sel = (x >= w.start[j] - 1e-9) & (x <= w.start[j] + 0.5 + 1e-9)
        assert w.n[j] == sel.sum()
        p = np.polyfit(x[sel], y[sel], 1)
        assert w.slope[j] == pytest.approx(p[0], abs=1e-9)
        A = np.stack([x[sel], np.ones(sel.sum())], 1)
        coef, ssr, *_ = np.linalg.lstsq(A, y[sel], rcond=None)
        cov = ssr[0] / (sel.sum() - 2) * np.linalg.inv(A.T @ A)
        assert w.slope_se[j] == pytest.approx(np.sqrt(cov[0, 0]), rel=1e-6)


def test_windows_with_fewer_than_8_points_are_skipped():
    c = synth(per_decade=15)  # a 0.5-decade window holds 7 or 8 points
    tau, G = c["tau"], c["G"]
    w = window_slopes(tau, G, 2e-9, 5e-8)
    assert set(np.unique(w.n)) <= {7, 8} and (w.n == 7).any() and (w.n == 8).any()
    assert np.isnan(w.slope[w.n < 8]).all() and np.isfinite(w.slope[w.n >= 8]).all()
    a = largest_window_slope(tau, G, 2e-9, 5e-8)
    assert a.n_skipped == int((w.n < 8).sum()) and a.n_windows == w.start.size
    assert a.min_points == 7
    sparse = largest_window_slope(tau[::2], G[::2], 2e-9, 5e-8)  # 7.5 per decade
    assert np.isnan(sparse.alpha) and sparse.n_skipped == sparse.n_windows


def test_alpha_max_is_the_32_branch_and_lies_inside_the_regime():
    c = synth(noise=0.003, seed=1)  # the max over windows is biased up by ~3 slope SE
    r = curve_exponent(c)
    assert np.log10(r.regime.tau_net) == pytest.approx(-10.0, abs=1e-9)
    assert np.log10(r.regime.tau_hi) == pytest.approx(-7.0, abs=1e-9)  # 10 tau_iso, tau_iso = T_X
    assert r.alpha.alpha == pytest.approx(1.5, abs=0.03)
    assert r.alpha.tau_lo >= r.regime.tau_net and r.alpha.tau_hi <= r.regime.tau_hi * (1 + 1e-9)
    assert r.per_half_decade == pytest.approx(61 / 6)  # 61 points over 3 decades
    # the jump of G at the network's formation gives the anchored reading a window across it
    anchored = analysis.alpha_max(c["tau"], c["G"])
    assert anchored.alpha > 2.5 and anchored.tau_lo < T_NET


def test_unconverged_and_nonpositive_points_leave_the_fit():
    c = synth()
    c["converged"] = c["converged"].copy()
    c["mean_force"] = c["mean_force"].copy()
    c["G"] = c["G"].copy()
    c["converged"][25] = 0  # inside the 3/2 branch
    c["mean_force"][26] = 1e-12
    c["G"][27] = -1.0
    c["G"][28] *= 100  # a wild point, but unconverged
    c["converged"][28] = 0
    r = curve_exponent(c)
    assert (r.counted.n_counted, r.counted.n_unconverged, r.counted.n_force,
            r.counted.n_nonpositive) == (c["tau"].size - 4, 2, 1, 1)
    assert r.alpha.alpha == pytest.approx(1.5, abs=1e-9)


# §5 --------------------------------------------------------------------------------------

def test_plateau_found_over_a_regime_and_not_for_a_short_peak():
    c = synth(noise=0.005, seed=2)
    r = curve_exponent(c)
    assert r.plateau.found and r.plateau.alpha_p == pytest.approx(1.5, abs=0.03)
    assert r.plateau.length >= 0.5
    # slope 1 except 3/2 over 0.3 decade: alpha_max near 3/2, but no plateau at it
    tau = np.logspace(-9, -6, 121)
    x = np.log10(tau)
    slope = np.where((x > -7.8) & (x < -7.5), 1.5, 1.0)
    y = np.concatenate([[0], np.cumsum(slope[1:] * np.diff(x))])
    ls = local_slope_grid(tau, 10**y, tau[0], tau[-1])
    p = find_plateau(ls.centre, ls.slope)
    assert np.nanmax(ls.slope) > 1.4
    assert not (p.found and abs(p.alpha_p - 1.5) <= 0.1)
    assert p.found and p.alpha_p == pytest.approx(1.0, abs=0.05)  # the slope-1 stretches
    am = largest_window_slope(tau, 10**y, tau[0], tau[-1])
    assert 1.3 < am.alpha < 1.5  # 0.3 decade of 1.5 in a 0.5-decade window


def test_plateau_interval_by_hand():
    c = np.round(np.arange(0, 2.001, 0.02), 2)
    s = np.where((c >= 0.4) & (c <= 1.2), 1.55, -5 * c)  # not flat outside
    s[c == 0.8] = 1.64  # within 0.1 of the mean over the interval
    s[c == 1.0] = np.nan  # an undefined slope ends an interval
    p = find_plateau(c, s)
    assert p.found and p.length == pytest.approx(0.58)  # 0.4 .. 0.98
    sel = (c >= 0.4) & (c <= 0.98)
    assert p.alpha_p == pytest.approx(np.mean(s[sel]))
    assert np.log10(p.tau_lo) == pytest.approx(0.4) and np.log10(p.tau_hi) == pytest.approx(0.98)
    short = find_plateau(c, np.where((c >= 0.4) & (c <= 0.86), 1.5, -5 * c))
    assert short.length == pytest.approx(0.46) and not short.found


# §6 --------------------------------------------------------------------------------------

def test_chain_bootstrap_resamples_whole_chains():
    vals = np.repeat([1.0, 2.0, 3.0], 5)  # three chains of five identical curves
    chains = np.repeat([7, 8, 9], 5)
    b = chain_bootstrap(lambda v: float(np.mean(v)), vals, chains)
    assert b.value == 2.0 and b.n_chains == 3 and b.replicas.size == 2000
    allowed = np.arange(3, 10) / 3  # means of three chain values
    assert np.all(np.min(np.abs(b.replicas[:, None] - allowed[None]), axis=1) < 1e-12)
    assert b.sd == pytest.approx(np.sqrt(np.var([1, 2, 3]) / 3), rel=0.05)  # exact: 2/9
    curve = analysis.bootstrap(lambda v: float(np.mean(v)), list(vals), n_boot=2000)
    assert b.sd > 1.8 * curve.sem
    assert b.ci95[1] - b.ci95[0] > 2 * (np.percentile(curve.replicas, 97.5)
                                        - np.percentile(curve.replicas, 2.5))
    again = chain_bootstrap(lambda v: float(np.mean(v)), vals, chains)
    np.testing.assert_array_equal(b.replicas, again.replicas)  # fixed seed


def test_chain_bootstrap_of_the_ensemble_alpha_is_wider_than_curve_level():
    curves, chains = [], []
    for k, a32 in enumerate((1.3, 1.5, 1.7)):  # each chain: four identical curves
        c = synth(per_decade=20)
        c["G"] = np.where(c["tau"] < T_X, (c["tau"] / T_X) ** a32, c["G"])
        curves += [c] * 4
        chains += [k] * 4
    tab = analysis.schedule_table(curves)

    def stat(rows):
        e = analysis.table_mean(tab, rows)
        return analysis.exponent_of_points(e.tau, e.G, e.z_nr, np.ones(e.tau.size, bool)
                                           ).alpha.alpha

    b = chain_bootstrap(stat, range(len(curves)), chains, n_boot=300)
    cl = analysis.bootstrap(stat, range(len(curves)), n_boot=300)
    assert b.sd > 1.5 * cl.sem


def test_chain_bootstrap_refuses_one_chain():
    with pytest.raises(ValueError, match="chains: need >= 2 distinct chains"):
        chain_bootstrap(np.mean, [1.0, 2.0], [0, 0])
    with pytest.raises(ValueError, match="chains: need one chain id per item"):
        chain_bootstrap(np.mean, [1.0, 2.0], [0])


# §7 --------------------------------------------------------------------------------------

def test_verdict_branches():
    flat = analysis.Plateau(True, 1.45, 1e-9, 1e-8, 0.7)
    off = analysis.Plateau(True, 1.2, 1e-9, 1e-8, 0.7)
    assert verdict((1.4, 1.6), flat) == "alpha = 3/2 holds at this state point"
    assert verdict((1.4, 1.6), off).endswith("but there is no 3/2 regime")
    assert verdict((1.6, 1.9), flat).startswith("alpha = 3/2 does not hold")
    assert "6 % of the schedule was lost" in verdict((1.4, 1.6), flat, fraction_lost=0.06)
    assert "lost" not in verdict((1.4, 1.6), flat, fraction_lost=0.05)


# §8 --------------------------------------------------------------------------------------

def test_other_readings_by_hand():
    curves = [synth(noise=0.01, seed=s, g_scale=1 + 0.1 * s) for s in range(3)]
    r = other_readings(curves)
    e = schedule_mean(curves)
    reg = stiffening_regime(e.tau, e.z_nr)
    sel = (e.tau >= reg.tau_net) & (e.tau <= reg.tau_hi * (1 + 1e-9))
    assert r.anchored_4 == analysis.alpha_max(e.tau[sel], e.G[sel], 0.5, 4).alpha
    assert r.anchored_3 == analysis.alpha_max(e.tau[sel], e.G[sel], 0.5, 3).alpha
    per = [curve_exponent(c).alpha.alpha for c in curves]
    assert r.per_curve_mean == pytest.approx(np.mean(per)) and r.n_per_curve == 3
    assert r.no_regime > 2.5  # the grid across the network's formation sees the jump
    assert r.union_interpolated == pytest.approx(1.5, abs=0.1)  # one schedule: as the mean
    assert r.stress_binned == pytest.approx(1.5, abs=0.1)


def test_stress_binned_by_hand():
    c = _curve([1, 2, 3, 4], [1.0e-3, 1.2e-3, 1.05e-2, 2e-2], [1, 4, 10, 10], [4, 4, 4, 4])
    t, g, z = analysis.stress_binned([c, dict(c, G=np.array([4, 1, 10, 1000.0]))])
    np.testing.assert_allclose(np.log10(t), [-2.95, -1.95, -1.65])
    np.testing.assert_allclose(g, [2.0, 10.0, 100.0])
