"""Jamming points: phi_J by compression (jammed just above: p > 0, z_nr >= 2d; unjammed
just below: p ~ 0) and Gamma_SJ by shear (0 if already jammed, signed by the direction
for an unjammed packing, refused with springs)."""

import numpy as np
import pytest
from conftest import random_state, relaxed, response

from jaxcomposite.protocols import _jamming as jm
from jaxcomposite.mechanics import packing_fraction, rescale_to_phi

pytestmark = pytest.mark.slow  # heavy: compiles large programs; full suite only

P_TOL = 1e-10


def _phi(s):
    return float(packing_fraction(s.diameters, s.cell))


@pytest.fixture(scope="module")
def loose():
    """N = 32, 2D, relaxed at phi = 0.83 (unjammed: zero energy; phi_J ~ 0.836)."""
    s = relaxed(random_state(32, 2, 0.83, seed=7))
    assert float(response(s, with_G=False).pressure) < P_TOL
    return s


@pytest.fixture(scope="module")
def phiJ(loose):
    return jm.jamming_density(loose, dphi=2e-3, n_bisect=8)


def z_iso(state, r):
    """Isostatic contact number of a finite periodic packing: N_c = d (N_nr - 1) + 1."""
    d, n_nr = state.positions.shape[1], state.positions.shape[0] - int(r.n_rattlers)
    return 2 * d - (2 * d - 2) / n_nr


def test_jamming_density_brackets(loose, phiJ):
    lo, hi = phiJ.bracket
    assert 0.83 < lo < phiJ.value < hi < 0.95 and hi - lo <= 2e-3 / 2**8 + 1e-12
    # coarse history: unjammed until the last entry
    h = phiJ.history
    assert np.all(h["pressure"][:-1] <= P_TOL) and h["pressure"][-1] > P_TOL
    # just above: the jammed state carries stress and is (at least) isostatic
    js = phiJ.jammed_state
    assert abs(_phi(js) - hi) < 1e-10
    r = response(relaxed(js), with_G=False)
    # rigid: at least isostatic (finite-N count; 2d - 2/N_nr here, e.g. 122/31 < 4)
    assert float(r.pressure) > P_TOL and float(r.z_nr) >= z_iso(js, r) - 1e-9
    assert float(r.pressure) < 1e-6  # just above phi_J: tiny pressure
    # just below: decompressed to the lower end and relaxed, it carries no stress
    below = relaxed(rescale_to_phi(js, lo))
    assert float(response(below, with_G=False).pressure) < P_TOL
    # and the transition is sharp: a bit above phi_J stays jammed
    above = relaxed(rescale_to_phi(js, hi + 2e-3))
    r = response(above, with_G=False)
    assert float(r.pressure) > float(response(relaxed(js), with_G=False).pressure) > 0


def test_jamming_density_already_jammed(pack2d):
    jp = jm.jamming_density(pack2d)
    assert jp.value == pytest.approx(_phi(pack2d), abs=1e-12)
    assert jp.bracket == (jp.value, jp.value)
    with pytest.raises(ValueError, match="dphi"):
        jm.jamming_density(pack2d, dphi=0.1)


def test_shear_jamming_already_jammed_is_zero(pack2d):
    jp = jm.shear_jamming_strain(pack2d)
    assert jp.value == 0.0 and jp.jammed_state is not None


@pytest.fixture(scope="module")
def unjammed(phiJ):
    """Just below phi_J (by 2e-3): unjammed at rest, shear-jams at a modest strain."""
    s = relaxed(rescale_to_phi(phiJ.jammed_state, phiJ.value - 2e-3))
    assert float(response(s, with_G=False).pressure) < P_TOL
    return s


@pytest.mark.parametrize("direction", [1, -1])
def test_shear_jamming_strain_signed(unjammed, direction):
    jp = jm.shear_jamming_strain(unjammed, direction, dgamma=0.01, gamma_max=0.5, n_bisect=4)
    assert np.isfinite(jp.value), jp.history
    assert direction * jp.value > 0
    lo, hi = jp.bracket
    assert 0 <= lo < abs(jp.value) < hi <= lo + 0.01
    r = response(jp.jammed_state, with_G=False)
    assert float(r.pressure) > P_TOL and float(r.z_nr) >= z_iso(jp.jammed_state, r) - 1e-9
    # the cell of the jammed state is the original one sheared by ~ Gamma_SJ (signed)
    tilt = float(jp.jammed_state.cell[0, 1] / jp.jammed_state.cell[1, 1])
    assert direction * tilt == pytest.approx(hi, abs=1e-12)


def test_shear_jamming_refuses_springs(cured2d, pack2d):
    with pytest.raises(ValueError, match="kappa_m"):
        jm.shear_jamming_strain(cured2d)
    with pytest.raises(ValueError, match="direction"):
        jm.shear_jamming_strain(pack2d, direction=0)
    with pytest.raises(ValueError, match="dgamma"):
        jm.shear_jamming_strain(pack2d, dgamma=2.0)


HOST = jm.pr.Context(minimiser="host")


def test_jamming_density_host_matches_device(loose, phiJ):
    """The host minimiser (trust-region Newton) finds the same phi_J as FIRE + Newton on the
    device: both brackets of width 2e-3 / 2^8 overlap or touch (the two relax to nearby
    minima, so phi_J may differ by the resolution), and every relaxation converged."""
    jp = jm.jamming_density(loose, HOST, dphi=2e-3, n_bisect=8)
    assert jp.unconverged == 0 and phiJ.unconverged == 0
    assert abs(jp.value - phiJ.value) <= 2 * (2e-3 / 2**8) + 1e-12
    r = response(jp.jammed_state, with_G=False)
    assert float(r.pressure) > P_TOL and float(r.z_nr) >= z_iso(jp.jammed_state, r) - 1e-9
    assert len(jp.history["converged"]) == len(jp.history["phi"])


def test_host_step_reports_like_device(unjammed):
    """A host step's RelaxInfo: converged by the package's criterion, its force figures
    equal to an independent evaluation at the returned state, result code successful."""
    from jaxcomposite.minimize import RESULTS
    from jaxcomposite.mechanics import simple_shear

    s, nl, info = jm.pr.apply(unjammed, None, simple_shear(0.01, 2), HOST)
    r = response(s, with_G=False)
    assert bool(info.converged) and int(info.result) == int(RESULTS.successful)
    assert float(info.mean_force) <= float(info.tolerance)
    assert float(info.mean_force) == pytest.approx(float(r.mean_force), rel=1e-6, abs=1e-300)
    assert float(info.max_force) == pytest.approx(float(r.max_force), rel=1e-6, abs=1e-300)
    assert abs(float(s.cell[0, 1] / s.cell[1, 1]) - 0.01) < 1e-12


def test_minimiser_choice_is_checked(unjammed):
    with pytest.raises(ValueError, match="minimiser"):
        jm.pr.apply(unjammed, None, np.eye(2), jm.pr.Context(minimiser="gpu"))


def test_unconverged_relaxations_are_counted(loose):
    """A FIRE cap far too small to converge: the march still classifies states, and the
    count of unconverged relaxations says so instead of hiding it."""
    from jaxcomposite.minimize import RelaxParams

    ctx = jm.pr.Context(params=RelaxParams(max_iter=5, newton=False))
    jp = jm.jamming_density(loose, ctx, dphi=2e-3, n_bisect=2)
    assert jp.unconverged > 0
