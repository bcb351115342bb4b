"""Host trust-region Newton, the fixed-pattern factorisations and the host shear curve.

References are independent: the dense Hessian (``hessian.dense``) and numpy's dense solve for
the sparse assembly and factorisations; the package's device minimiser ``relax`` and
``response`` for the minima and the observables; dense eigenvalues for "a minimum".
"""

from __future__ import annotations

import os

from typing import NamedTuple

import numpy as np
import pytest
from conftest import cured, random_state, rel, relaxed, response

from jaxcomposite.mechanics import _cell as cl
from jaxcomposite.mechanics import _hessian as hs
from jaxcomposite.mechanics import _neighbors as nb
from jaxcomposite.mechanics import _sparse
from jaxcomposite.minimize import Minimiser, RelaxParams, relax
from jaxcomposite.protocols import Schedule, measure_point, shear_curve, shear_curve_host
from jaxcomposite.protocols import Context

BACKENDS = ["cholmod", "banded", "superlu"] + (["qdldl"] if _sparse.have_qdldl() else [])


def _bonds(state):
    b = hs.bonds(state, nb.all_pairs(state.n))
    i, j, K = np.asarray(b.i), np.asarray(b.j), np.asarray(b.K)
    on = np.any(K != 0, axis=(1, 2))
    return b, i[on], j[on], K[on]


@pytest.fixture(scope="module")
def soft2d(pack2d):
    """pack2d cured at kappa_m = 1e-7 and decompressed 2 %: the contact network unjams
    (z_nr < z_iso), so the springs carry the shear (the hard case of the curves)."""
    s = cured(pack2d, 1e-7)
    s = relaxed(cl.deform(s, np.eye(2) * 1.01))
    return s


@pytest.mark.parametrize("backend", BACKENDS)
def test_pattern_factorisation_matches_dense(cured2d, backend):
    b, i, j, K = _bonds(cured2d)
    n, d = cured2d.positions.shape
    pat = _sparse.Pattern(n, d, np.stack([i, j], 1))
    H = pat.assemble(pat.scatter(i, j), K)
    A = np.zeros((n * d, n * d))
    cols = np.repeat(np.arange(n * d), np.diff(pat.indptr))
    np.add.at(A, (pat.indices, cols), H)
    Hd = np.asarray(hs.dense(b, n))
    assert rel(A, Hd) < 1e-14
    s = float(np.mean(np.diag(Hd)))
    fac = _sparse.factorisation(pat, backend)
    assert fac.factor(H + _diag(pat, 1e-3 * s))
    rhs = np.random.default_rng(0).normal(size=n * d)
    x = np.linalg.solve(Hd + 1e-3 * s * np.eye(n * d), rhs)
    assert rel(fac.solve(rhs), x) < 1e-9
    # an indefinite matrix is reported, not factorised: H - 0.5 lambda_max
    lmax = float(np.linalg.eigvalsh(Hd)[-1])
    assert not fac.factor(H + _diag(pat, -0.5 * lmax))
    # and a failed try leaves the factorisation usable for the next values
    assert fac.factor(H + _diag(pat, 2e-3 * s))
    x2 = np.linalg.solve(Hd + 2e-3 * s * np.eye(n * d), rhs)
    assert rel(fac.solve(rhs), x2) < 1e-9


def _diag(pat, v):
    out = np.zeros(pat.nnz)
    out[pat.diag] = v
    return out


def test_pattern_rejects_unknown_pair(cured2d):
    _, i, j, _ = _bonds(cured2d)
    pat = _sparse.Pattern(cured2d.n, 2, np.stack([i, j], 1)[:5])
    with pytest.raises(KeyError, match="pairs"):
        pat.scatter(i, j)
    with pytest.raises(ValueError, match="backend"):
        _sparse.factorisation(pat, "mumps")


def _converged(state):
    """mean |F| <= tolerance of the package (re-evaluated by the device minimiser's rule)."""
    _, _, info = relax(state, params=RelaxParams(max_iter=1))
    return bool(info.converged), info


def test_relax_soft_network_near_ziso(soft2d):
    """kappa_m = 1e-7, unjammed contacts: a shear step converges by the package's criterion
    and lands on the minimum the device minimiser finds."""
    start = cl.shear(soft2d, 2e-3)
    m = Minimiser()
    s, _, ok, steps = m.relax(start)
    assert ok and steps > 0
    conv, info = _converged(s)
    assert conv, info
    ref, _, rinfo = relax(start)
    assert bool(rinfo.converged)
    assert rel(s.positions, ref.positions) < 1e-6
    assert abs(response(s, with_G=False).tau - response(ref, with_G=False).tau) <= \
        1e-8 * abs(response(ref, with_G=False).tau)


def test_ray_continuation_lands_on_the_same_minimum(soft2d):
    """Continuing capped steps along their direction (energies only) changes the path, not
    the minimum: with and without it the relaxation converges to the same state, and the
    continuation is used on this soft start."""
    start = cl.shear(soft2d, 3e-2)
    out = {}
    for ray in (False, True):
        m = Minimiser()
        m.ray = ray
        s, _, ok, steps = m.relax(start)
        assert ok, ray
        out[ray] = (s, steps, m.stats["ray_evaluations"])
    assert out[False][2] == 0 and out[True][2] > 0
    assert rel(out[True][0].positions, out[False][0].positions) < 1e-6
    assert _converged(out[True][0])[0]


def test_relax_through_negative_curvature(pack2d):
    """A start far from any minimum (random displacements of 0.1 <D>): H is indefinite
    there (failed factorisations), and the minimum reached has no negative eigenvalue."""
    rng = np.random.default_rng(3)
    start = pack2d._replace(positions=pack2d.positions + 0.1 * rng.normal(size=(pack2d.n, 2)))
    b0, *_ = _bonds(start)
    assert np.linalg.eigvalsh(np.asarray(hs.dense(b0, pack2d.n)))[0] < 0
    m = Minimiser()
    s, _, ok, steps = m.relax(start)
    assert ok
    assert m.stats["factorisations"] > m.stats["newton_steps"]  # PD tries failed
    assert m.stats["fallback_iterations"] == 0
    b, *_ = _bonds(s)
    ev = np.linalg.eigvalsh(np.asarray(hs.dense(b, pack2d.n)))
    assert ev[0] >= -1e-10 * ev[-1]
    assert _converged(s)[0]


def test_event_descent_hands_over_to_fire_and_converges(pack2d):
    """A long descent (Newton cut after 3 steps): FIRE takes it down, Newton finishes; the
    minimum is a minimum by the package's criterion and the fallback is not needed."""
    rng = np.random.default_rng(5)
    start = pack2d._replace(positions=pack2d.positions + 0.1 * rng.normal(size=(pack2d.n, 2)))
    m = Minimiser()
    m.fire_after = 3
    s, _, ok, _ = m.relax(start)
    assert ok and _converged(s)[0]
    assert m.stats["fire_iterations"] > 0 and m.stats["fallback_iterations"] == 0
    b, *_ = _bonds(s)
    ev = np.linalg.eigvalsh(np.asarray(hs.dense(b, pack2d.n)))
    assert ev[0] >= -1e-10 * ev[-1]  # a minimum, not a saddle


def test_contact_change_inside_a_step(sheared2d):
    """A step large enough to change the contact set converges (pattern regrown)."""
    start = cl.shear(sheared2d, 0.02)
    m = Minimiser()
    s, _, ok, _ = m.relax(start)
    assert ok and _converged(s)[0]
    c0 = int(response(sheared2d, with_G=False).n_contacts)
    c1 = int(response(s, with_G=False).n_contacts)
    assert c0 != c1


def test_measure_point_matches_response(soft2d, rattler2d):
    for st in (soft2d, rattler2d):
        m = Minimiser()
        row, u = measure_point(st, None, m)
        r = response(st)
        assert abs(row["G"] - float(r.G)) <= 1e-8 * abs(float(r.G))
        assert abs(row["tau"] - float(r.tau)) <= 1e-12 * max(abs(float(r.tau)), 1e-30)
        assert rel(u, r.u_na) < 1e-6
        assert row["solve_residual"] <= 1e-10
        assert row["zero_energy"] is False


def test_measure_point_flags_zero_energy_states(pack2d):
    """An unjammed relaxed state (decompressed 4 %, kappa_m = 0) is at zero energy by the
    minimiser's rule; the jammed packing is not."""
    loose = relaxed(cl.deform(pack2d, np.eye(2) * 1.04))
    for st, want in ((loose, True), (relaxed(pack2d), False)):
        row, _ = measure_point(st, None, Minimiser())
        assert row["zero_energy"] is want
        assert (row["energy"] <= Minimiser().p.u_floor * st.positions.shape[0]) is want


def test_host_curve_matches_device_curve_on_the_same_strains(soft2d):
    """Same strains, same path: tau and G of the host curve equal those of shear_curve."""
    strains = np.array([0.0, 1e-4, 1e-3, 3e-3])
    ctx = Context(params=RelaxParams(newton_method="lm"), predict=False)
    ref, _, _ = shear_curve(soft2d, strains, 1, ctx, dgamma_max=2e-3)
    c, saved, _ = shear_curve_host(soft2d, strains, 1, schedule=Schedule(dgamma_max=2e-3))
    assert np.all(c["converged"])
    at = [int(np.argmin(np.abs(c["strain"] - g))) for g in strains]
    assert np.allclose(c["strain"][at], strains, rtol=1e-12, atol=0)
    assert np.allclose(c["tau"][at], ref["tau"], rtol=1e-8, atol=0)
    assert np.allclose(c["G"][at], ref["G"], rtol=1e-6, atol=0)
    assert [k for k, _ in saved] == [0, len(c["strain"]) - 1]


def test_stress_schedule_density(soft2d):
    """Where tau rises, each step raises it by at most ~stress_step (10 points per half
    decade of stress at 0.1)."""
    sch = Schedule(strain_min=1e-4, strain_max=0.01)
    levels = (0.5, 3.0, 3.5, 4.0, 11.9)
    c, saved, _ = shear_curve_host(soft2d, schedule=sch, save_at=(), save_z=levels)
    assert np.all(c["converged"])
    tau, z = c["tau"], c["z_nr"]
    up = (np.diff(tau) > 0) & (z[:-1] > 0) & (tau[:-1] > 0)
    if up.any():
        ratio = tau[1:][up] / tau[:-1][up]
        assert np.median(ratio) <= 1.0 + 1.5 * sch.stress_step
    # save_z: the state of the first point at or above each level reached, and its z_nr
    # re-measured from the saved state
    want = sorted({int(np.argmax(z >= lv)) for lv in levels if np.any(z >= lv)})
    assert [k for k, _ in saved] == want and len(want) >= 1
    for k, st in saved:
        assert np.all(z[:k] < min(lv for lv in levels if z[k] >= lv))
        assert float(response(st, with_G=False).z_nr) == pytest.approx(z[k], abs=1e-12)
    with pytest.raises(ValueError, match="save_z"):
        shear_curve_host(soft2d, schedule=sch, save_z=(0.0,))


def test_checkpointed_curve_continues_where_it_was_stopped(soft2d, tmp_path, monkeypatch):
    """A curve stopped mid-way (here: an interrupt after 12 points, a checkpoint after every
    point) and called again with its checkpoint goes on from it: the same steps and strains
    as an uninterrupted curve, tau and G equal to round-off, the saved states at the same
    rows; the checkpoint is deleted at the end, and another curve's checkpoint is refused."""
    from jaxcomposite.protocols import _curve

    sch = Schedule(strain_min=1e-4, strain_max=0.006)
    kw = dict(schedule=sch, save_at=(0, 5, -1), save_z=(3.5,), return_stats=True)
    ref, ref_saved, _, ref_st = shear_curve_host(soft2d, **kw)
    ck = str(tmp_path / "curve.ckpt.h5")
    real, calls = _curve.measure_point, {"n": 0}

    def stop_after_12(*a, **k):
        calls["n"] += 1
        if calls["n"] > 12:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(_curve, "measure_point", stop_after_12)
    with pytest.raises(KeyboardInterrupt):
        shear_curve_host(soft2d, checkpoint=ck, checkpoint_s=0.0, **kw)
    monkeypatch.setattr(_curve, "measure_point", real)
    assert os.path.exists(ck)
    with pytest.raises(ValueError, match="another curve"):
        shear_curve_host(soft2d, direction=-1, checkpoint=ck, **kw)
    calls["n"] = -10**9  # count only
    monkeypatch.setattr(_curve, "measure_point", stop_after_12)
    c, saved, _, st = shear_curve_host(soft2d, checkpoint=ck, checkpoint_s=0.0, **kw)
    assert not os.path.exists(ck)
    assert len(c["strain"]) == len(ref["strain"]) > 12
    assert calls["n"] + 10**9 == len(ref["strain"]) - 12  # went on from the 12 points
    np.testing.assert_allclose(c["strain"], ref["strain"], rtol=1e-12, atol=0)
    np.testing.assert_allclose(c["tau"], ref["tau"], rtol=1e-6, atol=1e-15)
    np.testing.assert_allclose(c["G"], ref["G"], rtol=1e-5, atol=1e-12)
    assert [k for k, _ in saved] == [k for k, _ in ref_saved]
    for (_, a), (_, b) in zip(saved, ref_saved):
        np.testing.assert_allclose(np.asarray(a.positions), np.asarray(b.positions),
                                   rtol=0, atol=1e-9)
    assert st["newton_steps"] >= ref_st["newton_steps"] * 0.9  # counters carried over


def test_schedule_without_contact_network_does_not_flag_events():
    """Without contacts or springs (z_nr = 0, G = 0) tau and U are the relaxation's
    residuals (no tangent): neither the stress rule nor the start predictor may call that
    an event."""
    sch = Schedule()
    a = dict(tau=3e-13, G=0.0, z_nr=0.0)
    b = dict(tau=-2e-13, G=0.0, z_nr=0.0)
    assert not sch.surprise(a, b, 1e-4, 5)
    assert sch.predicted_ok(1e-20, 5e-20, a, 1e-4, 1.0)
    # with a network both rules apply: a 20 % stress miss, an energy far above the tangent's
    jammed = dict(tau=1e-4, G=1e-2, z_nr=3.6)
    assert sch.surprise(jammed, dict(tau=0.8 * (1e-4 + 1e-6), G=1e-2, z_nr=3.6), 1e-4, 5)
    assert not sch.predicted_ok(1.0, 1.0 + 1e-6, jammed, 1e-4, 1.0)
    assert sch.surprise(a, dict(tau=0.0, G=0.0, z_nr=3.5), 1e-4, 5)  # a network appears
    # springs without contacts (kappa_m > 0, z_nr = 0) carry a real tangent
    springs = dict(tau=1e-10, G=1e-7, z_nr=0.0)
    assert sch.has_tangent(springs) and not sch.has_tangent(a)
    assert sch.surprise(springs, dict(tau=0.5e-10, G=1e-7, z_nr=0.0), 1e-4, 5)
    # a zero-energy state's residual contacts (z_nr 3.6, G and tau at round-off) are no
    # network: no tangent, no event when they appear or vanish; unless zero_energy_flat
    # is off, and never for a state above the floor
    residue = dict(tau=4e-13, G=-2e-12, z_nr=3.6, zero_energy=True)
    assert sch.network(residue) == 0.0 and not sch.has_tangent(residue)
    assert not sch.surprise(a, residue, 1e-4, 5) and not sch.surprise(residue, a, 1e-4, 5)
    assert sch.next_step(1e-3, residue, a, 1e-4, False) == sch.next_step(1e-3, a, a, 1e-4,
                                                                          False)
    old = Schedule(zero_energy_flat=False)
    assert old.has_tangent(residue) and old.surprise(a, residue, 1e-4, 5)
    assert sch.surprise(a, dict(residue, zero_energy=False), 1e-4, 5)


def test_stress_floor_judges_a_small_shear_stress_on_the_scale_of_p():
    """A jammed state whose shear stress has unloaded far below its pressure
    (|tau| = 1e-11, p = 1e-8): with stress_floor = 0 a change of 2 |tau| off the tangent
    is an event and the start predictor's scale is the tiny |V tau dg|; with
    stress_floor = 0.1 both are judged on the scale 0.1 p, where a drop of ~p still is an
    event; in the stiffening regime (|tau| > 0.1 p) the two rules agree."""
    old, new = Schedule(stress_floor=0.0), Schedule()  # the default floor: 0.1
    a = dict(tau=-1e-11, G=1e-6, z_nr=4.0, pressure=1e-8)
    dg = 1e-6
    creep = dict(a, tau=a["tau"] + a["G"] * dg + 2e-11)
    assert old.surprise(a, creep, dg, 5) and not new.surprise(a, creep, dg, 5)
    drop = dict(a, tau=a["tau"] + a["G"] * dg - 0.5e-8)
    assert new.surprise(a, drop, dg, 5)
    assert new.stress_scale(a) == pytest.approx(1e-9) and old.stress_scale(a) == 1e-11
    U0 = 1e-12
    dU = a["tau"] * dg + 0.5 * a["G"] * dg * dg
    start = U0 + dU + 1e-16  # 1e-16 above the tangent's energy: |dU| ~ 1e-17, 0.1 p dg = 1e-15
    assert not old.predicted_ok(U0, start, a, dg, 1.0) and new.predicted_ok(U0, start, a, dg, 1.0)
    rising = dict(tau=1e-6, G=1e-3, z_nr=4.1, pressure=2e-6)
    b = dict(rising, tau=1.2e-6)
    assert old.surprise(rising, b, 1e-4, 5) == new.surprise(rising, b, 1e-4, 5)
    assert old.next_step(1e-3, rising, None, 1e-4, False) == new.next_step(
        1e-3, rising, None, 1e-4, False)
    for bad in (-0.1, 1.5):
        with pytest.raises(ValueError, match="stress_floor"):
            Schedule(stress_floor=bad).check()


def test_checkpoint_fingerprint_reads_the_stress_floor_only_where_set():
    """A checkpoint's fingerprint holds the schedule's repr: stress_floor = 0 (the scans'
    value where the spec has no stress_floor key) leaves it as it is without the field
    (the NamedTuple's own repr of the other fields), any other value changes it."""
    from jaxcomposite.protocols import _checkpoint as ck

    class St(NamedTuple):
        positions: np.ndarray = np.zeros((2, 2))
        diameters: np.ndarray = np.ones(2)
        cell: np.ndarray = np.eye(2)
        springs: np.ndarray = np.zeros((0, 2), int)

    sch = Schedule(strain_max=0.01, stress_floor=0.0)
    fields = {k: v for k, v in sch._asdict().items() if k != "stress_floor"}
    assert repr(sch) == "Schedule(" + ", ".join(f"{k}={v!r}" for k, v in fields.items()) + ")"
    base = ck.fingerprint(St(), 1, sch, "auto")
    assert base != ck.fingerprint(St(), 1, sch._replace(stress_floor=0.1), "auto")
    assert "stress_floor=0.1" in repr(sch._replace(stress_floor=0.1))
    assert base != ck.fingerprint(St(), -1, sch, "auto")


def test_unjammed_curve_steps_grow(pack2d):
    """An unjammed start (kappa_m = 0, decompressed 4 %: no network, tau ~1e-14 of
    relaxation residual) reaches strain 0.02 in about the geometric ramp's points, not at
    the minimum step: neither residual noise nor the Newton step count of a floppy state
    may shrink the step."""
    s = relaxed(cl.deform(pack2d, np.eye(2) * 1.04))
    sch = Schedule(strain_min=1e-4, strain_max=0.02)
    c, _, _ = shear_curve_host(s, schedule=sch)
    assert np.all(c["converged"]) and np.all(c["z_nr"] == 0)
    ramp = sch.per_decade * np.log10(sch.dgamma_max / sch.strain_min) + 0.02 / sch.dgamma_max
    assert len(c["strain"]) <= ramp + 5
    assert c["strain"][-1] >= 0.02 * (1 - 1e-9)


def test_schedule_and_minimiser_validate():
    with pytest.raises(ValueError, match="strain_min"):
        Schedule(strain_min=0.3, strain_max=0.2).check()
    with pytest.raises(ValueError, match="event_factor"):
        Schedule(event_factor=2.0).check()
    with pytest.raises(ValueError, match="backend"):
        Minimiser(backend="x")
    with pytest.raises(ValueError, match="max_steps"):
        Minimiser(max_steps=0)
    st = random_state(8, 2, 0.8, 0)
    with pytest.raises(ValueError, match="direction"):
        shear_curve_host(st, direction=0)


def test_cli_shear_writes_one_run_and_never_overwrites(cured2d, tmp_path):
    from jaxcomposite.cli import main
    from jaxcomposite.io import open_results, write_state

    src, out = str(tmp_path / "state.h5"), str(tmp_path / "r.h5")
    write_state(src, cured2d)
    args = ["shear", src, "--out", out, "--strain-min", "1e-4", "--strain-max", "1e-3"]
    assert main(args) == 0
    with open_results(out, mode="r") as rs:
        runs = sorted(rs.finished_runs())
        assert runs == ["shear/k0.001/R"]
        rec = rs.read_run(runs[0])
    conv = np.asarray(rec.curves["converged"], bool)
    assert conv.all() and abs(rec.curves["strain"][-1] - 1e-3) < 1e-15
    assert [k for k, _ in rec.states] == [0, len(conv) - 1]
    assert main(args) == 2  # the result file exists: not overwritten
    with pytest.raises(SystemExit):
        main(["shear", src, "--out", str(tmp_path / "s.h5"), "--strain-max", "-1"])
