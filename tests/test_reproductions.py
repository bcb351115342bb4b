"""The reproductions driver: a page regenerates from its config and the committed data, and
a bad config is refused naming the key."""

import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1] / "reproductions"
sys.path.insert(0, str(ROOT))

import run as driver  # noqa: E402  (reproductions/run.py)


def test_isotropic_page_regenerates_from_data(tmp_path):
    """--summarise-only into another folder gives the committed page's exponents (to
    1e-12: the last bit of a least-squares fit's SE depends on the numpy/BLAS build)."""
    driver.main([str(ROOT / "isotropic"), "--summarise-only", "--out", str(tmp_path)])
    new = json.loads((tmp_path / "results.json").read_text())
    old = json.loads((ROOT / "isotropic" / "results.json").read_text())
    assert new["windows"].keys() == old["windows"].keys()
    for w, fits in old["windows"].items():
        assert new["windows"][w].keys() == fits.keys(), w
        for k, v in fits.items():
            assert new["windows"][w][k] == pytest.approx(v, rel=1e-12, abs=0), (w, k)
    assert (tmp_path / "figures" / "isotropic.png").stat().st_size > 0
    page = (tmp_path / "README.md").read_text()
    assert "G ~ p^a" in page and "<!-- generated: end -->" in page


def test_unknown_config_key_is_refused(tmp_path):
    folder = tmp_path / "isotropic"
    shutil.copytree(ROOT / "isotropic", folder, ignore=shutil.ignore_patterns("figures"))
    cfg = folder / "config.toml"
    cfg.write_text(cfg.read_text() + "\nsampels = 3\n")
    with pytest.raises(SystemExit, match="unknown key.*sampels"):
        driver.main([str(folder), "--summarise-only", "--out", str(tmp_path / "out")])


def test_claim_is_exclusive_and_released(tmp_path):
    """A unit of work claimed by one holder is refused to a second until released (the
    processes of a shared state_point set skip what another one is shearing)."""
    from _lib.common import Where, claim

    w = Where(folder=tmp_path, data=tmp_path, out=tmp_path)
    with claim(w, "n1024_s100m2") as a:
        with claim(w, "n1024_s100m2") as b, claim(w, "n1024_s101m2") as c:
            assert a and not b and c
    with claim(w, "n1024_s100m2") as again:
        assert again


def test_milestone_packings_by_the_final_or_the_milestone_estimate():
    """A set's packings lie >= n_tau in (the chain's final tau_alpha estimate) and >= spacing
    apart: in the final estimate with spacing_tau = "final", else in the tau_alpha each
    milestone had when it was measured."""
    from _lib import state_point as sp

    ms = {"2": dict(sweeps=2.0e5, tau_alpha=1.0e5, phi_J=np.nan),
          "3.2": dict(sweeps=3.2e5, tau_alpha=1.0e5, phi_J=np.nan),
          "4.5": dict(sweeps=4.5e5, tau_alpha=1.2e5, phi_J=np.nan)}
    d = {"D": np.ones(4), "L": 2.0, "milestones": ms, "sweeps": 4.6e5}
    for m in ms:
        d[f"state@{m}_s"], d[f"state@{m}_lab"] = np.zeros((4, 2)), np.zeros(4)
    final = dict(tau_alpha_late=1.5e5, tau_alpha=1.5e5, tau_alpha_estimate="late half")
    s = dict(sp.SET, name="t", n=4, n_tau=1.0, spacing=1.0)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(sp, "_estimate", lambda _: final)
        # ages in the final estimate 1.33, 2.13, 3.0; in the milestones' own 2, 3.2, 3.75
        assert [t for t, _, _ in sp.candidates(5, d, s)] == ["s5m2", "s5m3.2", "s5m4.5"]
        assert [t for t, _, _ in sp.candidates(5, d, dict(s, spacing_tau="final"))] == [
            "s5m2", "s5m4.5"]
        assert [t for t, _, _ in sp.candidates(5, d, dict(s, n_tau=2.0))] == [
            "s5m3.2", "s5m4.5"]
        with pytest.raises(SystemExit, match="spacing_tau"):
            sp.candidates(5, d, dict(s, spacing_tau="late"))
        # a chain short of final_after (3.07 tau_alpha of production here) gives none yet
        fin = dict(s, spacing_tau="final")
        assert sp.candidates(5, d, dict(fin, final_after=3.5)) == []
        assert [t for t, _, _ in sp.candidates(5, d, dict(fin, final_after=3.0))] == [
            "s5m2", "s5m4.5"]


def test_snapshots_page_regenerates_from_committed_data(tmp_path):
    """The Fig. 4c page from the committed result file: one saved state per z_nr level,
    the first point at or above it; z_nr re-measured from each saved state equals the
    curve's; the curve equals the power run of the same packing."""
    driver.main([str(ROOT / "snapshots"), "--summarise-only", "--out", str(tmp_path)])
    res = json.loads((tmp_path / "results.json").read_text())
    levels = [3.8, 3.9, 4.0, 4.2]
    assert [r["level"] for r in res["snapshots"]] == levels
    steps = [r["step"] for r in res["snapshots"]]
    assert steps == sorted(steps) and len(set(steps)) == len(steps)
    for r in res["snapshots"]:
        assert r["recorded_z"] >= r["level"] and abs(r["z_nr"] - r["recorded_z"]) < 1e-12
    assert res["compare"]["points"] == res["compare"]["of"]
    assert res["compare"]["max_rel_tau"] == 0.0
    assert (tmp_path / "figures" / "snapshots_s100m3.2.png").stat().st_size > 10_000


def test_chain_row_of_a_chain_before_its_first_production_chunk():
    """A chain record whose production has not started (no chunk yet) is summarised with
    NaN rates and zero sweeps instead of failing the page."""
    from _lib.equilibration import chain_row
    n = 16
    d = dict(D=np.ones(n), L=np.float64(5.0), U=np.zeros((1, n, 2)), sweeps=np.float64(0.0),
             Z=np.zeros(0), acc=np.zeros((0, 2)), wall=np.float64(0.0), moves=np.float64(0.0),
             milestones={})
    r = chain_row(1024, 7, d)
    assert r["sweeps"] == 0.0 and np.isnan(r["acc_swap"]) and np.isnan(r["tau_alpha"])


def test_beta_statistics_recover_a_synthetic_collapse():
    """Curves made as G~ = A0 kappa_m^-beta tau~^(3/2) inside the stiffening regime (and a
    plateau outside it) give back beta and A at every stiffness; the window is the regime
    from the first contact network to the z_iso crossing, so the plateau does not enter."""
    from _lib import beta as bt

    sched = tuple(np.linspace(0.0, 0.02, 41))
    g = np.asarray(sched)
    kappas, b0, a0 = [1e-7, 1e-6, 1e-5], 0.68, 3.0
    curves = []
    for t, chain in (("s1m2", 1), ("s1m3.2", 1), ("s2m2", 2), ("s3m2", 3)):
        for k in kappas:
            tau = k * (1 + 1e3 * g) ** 3 * (1 + 0.01 * chain)  # rises through the regime
            z = np.where(g < 0.005, 0.0, np.where(g < 0.015, 3.2 + 80 * (g - 0.005), 4.5))
            G = np.where((z > 0) & (z < 4.0), a0 * k**-b0 * tau**1.5, k)
            curves.append(dict(strain=g, tau=tau, G=G, z_nr=z, converged=np.ones(g.size),
                               mean_force=np.zeros(g.size), tag=t, chain=chain,
                               kappa_m=k, schedule=sched))
    tables, tags, chains = bt._tables(curves, kappas)
    assert tags == ["s1m2", "s1m3.2", "s2m2", "s3m2"] and chains == [1, 1, 2, 3]
    # the mean over packings of a * tau_i^1.5 is not a * mean(tau)^1.5: use one packing per
    # chain scale (rows of one packing) to test the recovery exactly
    value, fits = bt._statistics(tables, kappas, np.array([0]), 4.0)
    assert abs(value["beta"] - b0) < 1e-9
    for k, (ens, reg, f32, ff) in zip(kappas, fits):
        assert abs(f32.log10_A - np.log10(a0 * k**-b0)) < 1e-9
        assert abs(ff.alpha - 1.5) < 1e-9 and f32.n_points > 5
        assert reg.tau_net > k  # the plateau before the first network is outside
    # the ensemble of all four: beta is still that of the prefactors (same scaling at
    # every kappa_m), and a wrong beta in the data is seen
    value, _ = bt._statistics(tables, kappas, np.arange(4), 4.0)
    assert abs(value["beta"] - b0) < 1e-6
    for c in curves:
        c["G"] = c["G"] * np.where(c["G"] > c["kappa_m"], (c["kappa_m"] / 1e-7) ** -0.1, 1.0)
    tables, _, _ = bt._tables(curves, kappas)
    assert abs(bt._statistics(tables, kappas, np.arange(4), 4.0)[0]["beta"] - 0.78) < 1e-6


@pytest.mark.slow  # a liquid and a jamming-density bisection
def test_phi_j_of_a_packing_is_measured_once_and_added_to_its_runs(tmp_path):
    """A set with phi_j = true: the packing's phi_J is measured from its liquid where its
    sidecar has none, written there and set on the finished runs of its result file; a
    second call measures nothing (the sidecar holds it)."""
    from jaxcomposite import io
    from jaxcomposite.prepare import hard_sphere_liquid, sample_diameters
    from _lib import state_point as sp
    from _lib.common import Where

    n = 64
    D = sample_diameters(3, n, 2)
    pos, cell, dg = hard_sphere_liquid(3, D, 0.80, 2, n_sweeps=200, n_equil_sweeps=100)
    L = float(cell[0, 0])
    s = np.mod(pos / L, 1.0)
    rec = dict(D=D, L=L, s=s, lab=np.arange(n))  # positions(rec) == pos (mod L)
    where = Where(folder=tmp_path, data=tmp_path / "data", out=tmp_path)
    st = dict(sp.SET, name="t", n=n, results="r", phi_j=True)
    res = where.data / "r"
    res.mkdir(parents=True)
    h5 = res / "s3m2.h5"
    with io.open_results(h5, {"t": 1}) as rs:
        rs.write_run("k0", dict(kappa_m=0.0, phi=0.85, phi_eq=0.8, seed=3, dim=2, n=n,
                                direction=1, phi_J=float("nan")),
                     {k: np.zeros(3) for k in io.CURVES})
    info = dict(seed=3, tag="s3m2", phi_J=float("nan"))
    got = sp._phi_j(st, where, "s3m2", rec, info, annotate=True)
    assert 0.80 < got["phi_J"] < 0.90 and len(got["phi_J_bracket"]) == 2
    side = json.loads((res / "s3m2.json").read_text())
    assert side["phi_J"] == got["phi_J"]
    assert io.read_run(h5, "k0").attrs["phi_J"] == got["phi_J"]
    again = sp._phi_j(st, where, "s3m2", dict(rec, s=None), info, annotate=False)
    assert again["phi_J"] == got["phi_J"]  # from the sidecar: the liquid is not read


def test_pure_shear_threshold_and_matching():
    """eps_c is where the mean z_nr at rest first exceeds z_iso, linear between the
    bracketing eps; only packings with every eps are kept; a first point off Gamma = 0 is
    refused."""
    from _lib import pure_shear as ps

    eps = [0.0, 0.005, 0.01]
    z0 = np.array([[3.6, 3.8], [3.9, 3.9], [4.2, 4.4]])  # (eps, packings): mean 3.7, 3.9, 4.3
    assert abs(ps.threshold(eps, z0, [0, 1], 4.0) - (0.005 + 0.005 * 0.1 / 0.4)) < 1e-12
    assert abs(ps.threshold(eps, z0, [0, 0], 4.0) - (0.005 + 0.005 * 0.1 / 0.3)) < 1e-12
    assert np.isnan(ps.threshold(eps, z0[:2], [0, 1], 4.0))
    cur = [dict(tag=t, eps=e, chain=int(t[1])) for t in ("s1m2", "s2m2") for e in eps]
    cur.append(dict(tag="s3m2", eps=0.0, chain=3))  # lacks two eps: left out
    ens, tags, chains = ps.matched(cur, eps)
    assert tags == ["s1m2", "s2m2"] and chains == [1, 2] and len(ens[0.005]) == 2
    assert ps.z_at_rest(dict(strain=np.array([0.0, 1e-5]), z_nr=np.array([3.9, 4.0]))) == 3.9
    with pytest.raises(SystemExit, match="not at Gamma = 0"):
        ps.z_at_rest(dict(strain=np.array([1e-5]), z_nr=np.array([3.9]), file="f", run="r"))


def test_jamming_check_flags_a_packing_whose_phi_j_contradicts_its_start(tmp_path):
    """phi_J < phi must go with a kappa_m = 0 curve jammed at Gamma = 0, and phi_J > phi with
    an unjammed one; a packing where they disagree is named."""
    from jaxcomposite import io
    from _lib import state_point as sp

    files = []
    for tag, pj, p0, z0 in (("s1m2", 0.884, 1e-8, 4.01), ("s2m2", 0.886, 0.0, 0.0),
                            ("s3m2", 0.887, 1e-8, 4.02), ("s4m2", float("nan"), 0.0, 0.0)):
        h5 = tmp_path / f"{tag}.h5"
        with io.open_results(h5, {"t": 1}) as rs:
            c = {k: np.zeros(2) for k in io.CURVES}
            c["pressure"], c["z_nr"] = np.array([p0, p0]), np.array([z0, z0])
            rs.write_run("k0", dict(kappa_m=0.0, phi=0.885, phi_eq=0.86, seed=1, dim=2, n=4,
                                    direction=1), c)
        files.append((h5, dict(phi_J=pj)))
    rows, odd = sp.jamming_check(files, 0.885)
    assert [j for _, _, j in rows] == [True, False, True, False]
    assert odd == [tmp_path / "s3m2.h5"]
    md = sp._jamming_md(files, 0.885)
    assert "measured for 3 of 4" in md and "s3m2.h5" in md


def test_phieq_series_statistics_recover_a_synthetic_crossing():
    """The phi_eq series' summary: per-phi_eq means and bootstrap SEs over chains, and
    phi_eq,c where the mean phi_J crosses phi_sj, linear between the bracketing points
    (here phi_J = 0.870 + 0.2 (phi_eq - 0.80): the crossing at 0.85); NaN without a
    bracketing pair."""
    from _lib import phieq

    rng = np.random.default_rng(3)
    rows = []
    for p in (0.80, 0.82, 0.84, 0.86, 0.88):
        for s in range(12):
            pj = 0.870 + 0.2 * (p - 0.80) + 1e-4 * rng.standard_normal()
            g = max(0.0, 0.5 * (pj - 0.880))
            rows.append(dict(phi_eq=p, seed=s, tau_alpha=1e3, phi_J=pj, gamma_sj=g))
    table, crit = phieq.summarise(rows, 0.880, 400)
    assert [t["chains"] for t in table] == [12] * 5
    assert abs(crit["value"] - 0.85) < 2e-3 and 0 < crit["se"] < 2e-3
    assert crit["ci95"][0] < 0.85 < crit["ci95"][1] and crit["n_finite"] == 400
    assert table[0]["jammed"] == "1.00" and table[-1]["jammed"] == "0.00"
    assert abs(table[2]["phi_J_se"] - 1e-4 / np.sqrt(12)) < 2e-5
    # the trend over the phi_eq unjammed at rest on average (0.86, 0.88): slope 0.5 * 0.2
    t = crit["trend"]
    assert t["phi_eq"] == [0.86, 0.88] and t["grows"] and not t["shrinks"]
    assert abs(t["slope"] - 0.1) < 0.02 and t["ci95"][0] > 0
    assert "agrees with" in phieq._trend_md(t, "x")
    flat = [dict(r, gamma_sj=0.01) for r in rows]  # no trend: slope 0, neither verdict
    tf = phieq.summarise(flat, 0.880, 400)[1]["trend"]
    assert tf["grows"] is False and tf["shrinks"] is False and tf["slope"] == 0.0
    noisy = [dict(r, gamma_sj=0.01 + 1e-3 * rng.standard_normal()) for r in rows]
    tn = phieq.summarise(noisy, 0.880, 400)[1]["trend"]
    assert tn["ci95"][0] < 0 < tn["ci95"][1] and "does not resolve" in phieq._trend_md(tn, "x")
    few = phieq.summarise([r for r in rows if r["phi_eq"] < 0.87], 0.880, 50)[1]["trend"]
    assert few["grows"] is None and "undetermined" in phieq._trend_md(few, "x")
    assert np.isnan(phieq.crossing([0.8, 0.82], [0.87, 0.875], 0.880))
    assert phieq.crossing([0.8, 0.82], [0.87, 0.89], 0.880) == pytest.approx(0.81)


def test_phieq_measures_the_kept_configuration_once_per_minimiser(tmp_path, monkeypatch):
    """The phi_eq series measures the configuration a chain kept at its milestone (not the
    chain's current one), stores the result in the milestone record with the minimiser
    that produced it, re-measures a record of another minimiser, and skips one of its own."""
    from types import SimpleNamespace

    from _lib import equilibration as eq
    from _lib import phieq

    calls = []

    def fake(pos, dia, cell, phi_sj, phi_test, dphi, dgamma, n_bisect, minimiser):
        calls.append((pos.copy(), minimiser))
        return dict(phi_J=0.86 + pos[0, 0] * 1e-6, gamma_SJ_R=0.0, gamma_SJ_L=0.0,
                    minimiser=minimiser, unconverged=0)

    monkeypatch.setattr(phieq, "measure_sample", fake)
    n, L = 4, 10.0
    kept = np.array([[0.1, 0.2], [0.3, 0.4], [0.5, 0.6], [0.7, 0.8]])
    d = dict(D=np.ones(n), L=np.float64(L), s=np.full((n, 2), 0.9), lab=np.arange(n),
             U=np.random.default_rng(0).normal(size=(5, n, 2)),
             sweeps=np.float64(5.0), **{"state@2_s": kept, "state@2_lab": np.array([1, 0, 2, 3])},
             milestones={"2": dict(phi_J=0.859, gamma_SJ_R=0.0, gamma_SJ_L=0.0,
                                   sweeps=4.0, tau_alpha=2.0)})  # measured on the device
    eq.save_chain(tmp_path, n, 0.8, 7, d)
    cfg = dict(phieq.TOP, milestone=2.0, minimiser="host")
    where = SimpleNamespace(out=tmp_path / "out")
    rec = phieq.measure(cfg, where, tmp_path, n, 0.8, 7)
    assert len(calls) == 1 and calls[0][1] == "host"
    # positions of the kept configuration, by label: particle lab[k] sits at kept[k] * L
    assert np.allclose(calls[0][0][1], kept[0] * L) and np.allclose(calls[0][0][0], kept[1] * L)
    r = eq.load_chain(tmp_path, n, 0.8, 7)["milestones"]["2"]
    assert r["minimiser"] == "host" and r["phi_J"] == pytest.approx(0.86 + 3e-6)  # pos[0] = kept[1] L
    assert r["sweeps"] == 4.0 and rec["milestones"]["2"]["phi_J"] == r["phi_J"]
    phieq.measure(cfg, where, tmp_path, n, 0.8, 7)  # its own minimiser's: not again
    assert len(calls) == 1
    rows = phieq.sample_rows(cfg, dict(phi_eq=0.8), {7: eq.load_chain(tmp_path, n, 0.8, 7)})
    assert [x["seed"] for x in rows] == [7]
    assert phieq.sample_rows(dict(cfg, minimiser="device"), dict(phi_eq=0.8),
                             {7: eq.load_chain(tmp_path, n, 0.8, 7)}) == []


def test_phieq_compares_phi_j_with_sidecars(tmp_path):
    """The cross-check line pairs rows with the sidecars of the same seed and milestone and
    reports the mean and largest difference; nothing when no sidecar matches."""
    from _lib import phieq

    for s, pj in ((100, 0.8850), (101, 0.8860)):
        (tmp_path / f"s{s}m2.json").write_text(json.dumps(dict(phi_J=pj)))
    rows = [dict(seed=100, phi_J=0.8852), dict(seed=101, phi_J=0.8856), dict(seed=9, phi_J=0.8)]
    line = phieq.compare_phi_j(rows, tmp_path, 2.0, "x")
    assert "(2;" in line and "-0.00010 on average" in line and "up to 0.00040" in line
    assert phieq.compare_phi_j(rows[2:], tmp_path, 2.0, "x") == ""


def test_state_point_set_reads_its_own_phi_eq(monkeypatch):
    """A [[set]] with its own phi_eq / phi runs on those (its chains and liquids are the
    ones of that phi_eq); a set without them on the config's."""
    from types import SimpleNamespace

    from _lib import state_point as sp

    seen = []
    monkeypatch.setattr(sp, "run_set", lambda cfg, s, where: seen.append(
        (s["name"], cfg["phi_eq"], cfg["phi"])))
    monkeypatch.setattr(sp, "finished_files", lambda where, s: [])
    cfg = dict(phi_eq=0.86, phi=0.885, scan={}, set=[
        dict(name="a", title="a", n=64, seeds=[1], results="x"),
        dict(name="b", title="b", n=64, seeds=[2], results="y", phi_eq=0.82, phi=0.88)])
    sp.run(cfg, SimpleNamespace(summarise_only=False))
    assert seen == [("a", 0.86, 0.885), ("b", 0.82, 0.88)]
