"""Quasi-static protocols: compression to phi, exact composition of pure / simple shear,
cyclic training returns to the start, shear-curve contract, the x -> -x mirror symmetry
(direction -1 on the mirror == direction +1 on the original), recorded non-convergence.

All on the session packing ``pack2d`` (N = 32, phi = 0.90, jammed), so the jitted step
compiles once; step sizes are coarse to keep the number of relaxations small.
"""

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import PHI2, response

from jaxcomposite.mechanics import _cell as cl
from jaxcomposite import protocols as pr
from jaxcomposite.minimize import RelaxParams

SCHED = np.array([0.0, 1e-3, 1e-2])


def _cell(s):
    return np.asarray(s.cell)


@pytest.mark.slow
def test_compress_reaches_phi_and_records_history(pack2d):
    target = PHI2 + 5e-3
    s, nl, h = pr.compress(pack2d, target, dphi_max=2e-3)
    assert nl is None  # N = 32 < dense_max: all pairs
    phi = float(cl.packing_fraction(s.diameters, s.cell))
    assert abs(phi - target) < 1e-12
    assert set(h) >= {"phi", "pressure", "z_nr", "converged"}
    assert {len(v) for v in h.values()} == {3}  # ceil(5e-3 / 2e-3) steps
    assert abs(h["phi"][-1] - target) < 1e-12 and np.all(np.diff(h["phi"]) > 0)
    assert h["converged"].dtype == bool and h["converged"].all()
    assert np.all(h["pressure"] > 0) and np.all(np.diff(h["pressure"]) > 0)  # jammed: p rises
    assert np.all(h["z_nr"] >= 4.0)
    # isotropic: the cell stays a multiple of the original one
    c0 = _cell(pack2d)
    lam = _cell(s)[0, 0] / c0[0, 0]
    np.testing.assert_allclose(_cell(s), lam * c0, rtol=0, atol=1e-12)


def test_compress_rejects_bad_phi(pack2d):
    for bad in (0.0, 1.0, -0.5):
        with pytest.raises(ValueError, match="phi"):
            pr.compress(pack2d, bad)


def test_pure_shear_composes_exactly(pack2d):
    eps = 0.01
    s, _, conv = pr.pure_shear(pack2d, eps, deps_max=5e-3)
    assert conv.shape == (2,) and conv.all()
    F = np.asarray(cl.pure_shear(eps, 2))
    np.testing.assert_allclose(_cell(s), F @ _cell(pack2d), rtol=0, atol=1e-12)
    assert abs(np.linalg.det(_cell(s)) / np.linalg.det(_cell(pack2d)) - 1) < 1e-12
    assert _cell(s)[1, 1] < _cell(pack2d)[1, 1]  # compression along the last axis
    # eps = 0 is a no-op; out of range is refused
    s0, _, c0 = pr.pure_shear(pack2d, 0.0)
    assert s0 is pack2d and c0.size == 0
    for bad in (-0.1, 1.0):
        with pytest.raises(ValueError, match="eps"):
            pr.pure_shear(pack2d, bad)


@pytest.mark.parametrize("gamma", [0.01, -0.01])
def test_pre_shear_gives_cell_tilt(pack2d, gamma):
    s, _, conv = pr.pre_shear(pack2d, gamma, dgamma_max=5e-3)
    assert conv.shape == (2,) and conv.all()
    c, c0 = _cell(s), _cell(pack2d)
    np.testing.assert_allclose(c, np.asarray(cl.simple_shear(gamma, 2)) @ c0, rtol=0, atol=1e-12)
    assert abs(c[0, 1] / c[1, 1] - gamma) < 1e-12
    assert abs(np.linalg.det(c) - np.linalg.det(c0)) < 1e-10


def test_cyclic_training_returns_to_zero_strain(pack2d):
    s, _, h = pr.cyclic_training(pack2d, 0.01, 2, dgamma_max=5e-3)
    np.testing.assert_allclose(_cell(s), _cell(pack2d), rtol=0, atol=1e-12)
    rms = h["stroboscopic_rms"]
    assert rms.shape == (2,) and np.all(np.isfinite(rms)) and np.all(rms >= 0)
    assert h["converged"].all()
    # the first stroboscopic RMS is the displacement over cycle 1
    s1, _, h1 = pr.cyclic_training(pack2d, 0.01, 1, dgamma_max=5e-3)
    assert h1["stroboscopic_rms"][0] == pytest.approx(rms[0], rel=1e-9)
    d = np.asarray(s1.positions - pack2d.positions)
    assert rms[0] == pytest.approx(np.sqrt(np.mean(np.sum(d**2, -1))), rel=1e-12)
    # until_stable stops after the first cycle when the threshold is huge
    _, _, h2 = pr.cyclic_training(pack2d, 0.01, 5, dgamma_max=5e-3, until_stable=1e9)
    assert h2["stroboscopic_rms"].shape == (1,)


def test_cyclic_training_validates(pack2d):
    with pytest.raises(ValueError, match="amplitude"):
        pr.cyclic_training(pack2d, -0.1, 1)
    for bad in (-1, 1.5):
        with pytest.raises(ValueError, match="cycles"):
            pr.cyclic_training(pack2d, 0.1, bad)
    s, _, h = pr.cyclic_training(pack2d, 0.0, 3)  # zero amplitude: nothing moves
    np.testing.assert_array_equal(np.asarray(s.positions), np.asarray(pack2d.positions))


@pytest.fixture(scope="module")
def curves_R(pack2d):
    return pr.shear_curve(pack2d, SCHED, 1, dgamma_max=5e-3, save_at=(0, 2))


@pytest.mark.slow
def test_shear_curve_contract(pack2d, curves_R):
    c, saved, final = curves_R
    assert set(c) == set(pr.CURVE_KEYS + pr.EXTRA_KEYS)
    assert {v.shape for v in c.values()} == {(len(SCHED),)}
    np.testing.assert_array_equal(c["strain"], SCHED)
    assert c["converged"].all() and np.all(c["mean_force"] < 1e-10)
    assert np.all(np.isfinite(c["G"])) and np.all(c["G"] > 0)  # jammed: finite, positive G
    assert np.all(c["z_nr"] >= 4.0) and np.all(c["pressure"] > 0)
    assert [k for k, _ in saved] == [0, 2] and saved[1][1] is final
    np.testing.assert_allclose(_cell(final), np.asarray(cl.simple_shear(1e-2, 2)) @ _cell(pack2d),
                               rtol=0, atol=1e-12)
    # tau rises with strain from the pre-stress of the packing (G > 0)
    assert c["tau"][2] > c["tau"][0]


def test_shear_curve_direction_minus_is_signed(pack2d):
    c, _, final = pr.shear_curve(pack2d, SCHED, -1, dgamma_max=5e-3)
    np.testing.assert_array_equal(c["strain"], -SCHED)
    assert {v.shape for v in c.values()} == {(len(SCHED),)}
    np.testing.assert_allclose(_cell(final), np.asarray(cl.simple_shear(-1e-2, 2)) @ _cell(pack2d),
                               rtol=0, atol=1e-12)


def test_shear_curve_mirror_symmetry(pack2d, curves_R):
    """Mirror x -> -x maps shear +Gamma onto -Gamma: direction -1 on the mirror equals
    direction +1 on the original with tau (odd in x) flipped and G, p, z_nr equal."""
    c0 = _cell(pack2d)
    assert np.allclose(c0, np.diag(np.diag(c0)))  # the lattice is its own mirror image
    mirror = pack2d._replace(positions=pack2d.positions * jnp.asarray([[-1.0, 1.0]]))
    cm, _, _ = pr.shear_curve(mirror, SCHED, -1, dgamma_max=5e-3)
    c = curves_R[0]
    np.testing.assert_array_equal(cm["strain"], -c["strain"])
    scale = np.max(np.abs(c["tau"]))
    np.testing.assert_allclose(cm["tau"], -c["tau"], rtol=1e-6, atol=1e-8 * scale)
    for k in ("G", "pressure", "energy", "born"):
        np.testing.assert_allclose(cm[k], c[k], rtol=1e-6, err_msg=k)
    for k in ("z_nr", "n_rattlers", "n_contacts"):
        np.testing.assert_array_equal(cm[k], c[k], err_msg=k)


def test_shear_curve_validates(pack2d):
    with pytest.raises(ValueError, match="direction"):
        pr.shear_curve(pack2d, SCHED, 0)
    for bad in ([0.0, 1e-3, 1e-3], [1e-3, 0.0], [-1e-3, 0.0], [[0.0, 1e-3]]):
        with pytest.raises(ValueError, match="strains"):
            pr.shear_curve(pack2d, bad)
    with pytest.raises(ValueError, match="g_min"):
        pr.log_schedule(1e-2, 1e-3)
    ls = pr.log_schedule(1e-4, 1e-2, 3)
    np.testing.assert_allclose(ls, [0, 1e-4, 1e-3, 1e-2], rtol=1e-14)


@pytest.mark.slow
def test_non_convergence_is_reported(pack2d):
    """Too few iterations: steps are recorded as unconverged, never dropped."""
    ctx = pr.Context(params=RelaxParams(max_iter=5, newton=False))
    c, _, _ = pr.shear_curve(pack2d, [0.0, 2e-2], 1, ctx, dgamma_max=2e-2)
    assert c["converged"].dtype == bool and len(c["converged"]) == 2
    assert not c["converged"][1]  # a 2 % shear step cannot relax in 5 FIRE iterations
    assert c["iterations"][1] <= 5 and c["mean_force"][1] > 1e-10
    _, _, h = pr.compress(pack2d, PHI2 + 0.02, ctx, dphi_max=0.02)
    assert h["converged"].shape[0] >= 1 and not h["converged"].all()


def test_host_minimiser_path_equals_device_path(cured2d):
    """A protocol relaxed on the host minimiser (Context(minimiser="host")) reaches the same
    minimum as on the device (FIRE + Newton) for a small strain path without events: the
    same cell, energies and positions to the tolerance, every step converged (a cured
    packing: springs and contacts; particles alone: tests/test_jamming.py)."""
    state = cured2d
    out = {}
    for m in ("device", "host"):
        s, _, conv = pr.pure_shear(state, 2e-3, pr.Context(minimiser=m), deps_max=1e-3)
        out[m] = (s, conv)
        assert conv.all() and len(conv) == 2
    (a, _), (b, _) = out["device"], out["host"]
    assert np.array_equal(np.asarray(a.cell), np.asarray(b.cell))
    ea, eb = float(response(a, with_G=False).energy), float(response(b, with_G=False).energy)
    assert eb == pytest.approx(ea, rel=1e-8)
    cell = np.asarray(a.cell)
    f = np.asarray(a.positions - b.positions) @ np.linalg.inv(cell).T
    d = (f - np.round(f)) @ cell.T  # nearest periodic images
    assert np.max(np.abs(d)) < 1e-6
