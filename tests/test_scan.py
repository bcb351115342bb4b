"""Scans: spec validation names the bad key; a tiny scan is written, resumes without
rewriting, refuses a different spec without touching the file, survives SIGKILL mid-run
(resume == uninterrupted to 1e-10), and batched == unbatched.

Cost control: one reference scan prepares the packings (hard-sphere MC + compression);
every later scan starts from a copy of its packing cache (``<results>.cache/``), so only
the shear curves run again, at the same shapes (compiled once per session).
"""

import hashlib
import os
import shutil
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest

from jaxcomposite import io
from jaxcomposite import protocols as pr
from jaxcomposite.prepare import cure
from jaxcomposite.scan import DEFAULTS, check_spec, merge_parts, part_path, run_scan, schedule_refine, solver_context, units
from jaxcomposite.protocols import Refine

pytestmark = pytest.mark.slow  # heavy: compiles large programs; full suite only

# n = 40 is the smallest 2D size the hard-sphere stage accepts at phi_eq = 0.80 (box side
# >= 4 D_max); same n as tests/test_pipeline.py so the MC compiles once per session.
SPEC = dict(n=40, samples=2, phi_eq=[0.80], phi=[0.81], kappa_m=[0.0, 1e-5], strain_points=3,
            hs_sweeps=50, strain_min=1e-4, strain_max=1e-2, dgamma_max=5e-3, directions=[1, -1],
            refine_depth=0)  # fixed schedule: curves of equal length (tests/test_schedule.py)
N_RUNS = 2 * 2 * 2


def _sha(path):
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def _curves(path):
    return {k: c for k, _, c in io.iter_runs(path)}


def _with_cache(src_results, dst_results):
    """Seed ``dst``'s packing cache with the packings prepared for ``src``."""
    shutil.copytree(src_results + ".cache", dst_results + ".cache")


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The uninterrupted scan of SPEC (prepares the packings)."""
    path = str(tmp_path_factory.mktemp("scan") / "ref.h5")
    run_scan(SPEC, path, batched=False)
    return path


# ----------------------------------------------------------------------- spec checking
@pytest.mark.parametrize("bad, key", [
    (dict(bogus=1), "bogus"),
    (dict(n="40"), "n"),
    (dict(samples=1.5), "samples"),
    (dict(dim=True), "dim"),
    (dict(strain_max="big"), "strain_max"),
    (dict(kappa_m=["x"]), "kappa_m"),
    (dict(kappa_m=[]), "kappa_m"),
    (dict(kappa_m=[-1e-6]), "kappa_m"),
    (dict(directions=[2]), "directions"),
    (dict(samples=0), "samples"),
    (dict(strain_points=1), "strain_points"),
    (dict(dgamma_max=0.1), "dgamma_max"),
    (dict(strain_min=0.5, strain_max=0.1), "strain_min"),
    (dict(phi=[0.95]), "phi"),
    (dict(phi_eq=[0.85], phi=[0.84]), "phi"),
    (dict(dim=4), "dim"),
    (dict(n=3), "n"),
    (dict(n=32), "n"),  # too small for the hard-sphere stage at phi_eq = 0.80
    (dict(train_amplitude=[-0.1]), "train_amplitude"),
    (dict(train_cycles=-1, train_amplitude=[0.1]), "train_cycles"),
    (dict(newton="bfgs"), "newton"),
    (dict(predict=1), "predict"),
])
def test_check_spec_rejects_naming_the_key(bad, key):
    with pytest.raises(ValueError, match=rf"\b{key}\b"):
        check_spec(dict(SPEC, **bad))


def test_check_spec_fills_defaults_and_counts_units():
    s = check_spec(dict(kappa_m=0.0))  # a scalar is accepted as a one-element list
    assert s["kappa_m"] == [0.0] and set(s) == set(DEFAULTS)
    s = check_spec(SPEC)
    keys = [u[4] for u in units(s)]
    assert len(keys) == N_RUNS == len(set(keys))


def test_solver_keys_are_optional_and_reach_the_relaxer(reference, tmp_path):
    # absent: the spec (and so its hash) is the one of files written before they existed
    assert "newton" not in check_spec(SPEC) and solver_context(check_spec(SPEC)) == pr.Context()
    spec = dict(SPEC, samples=1, kappa_m=[1e-5], directions=[1], newton="lm", predict=False)
    ctx = solver_context(check_spec(spec))
    assert ctx.params.newton_method == "lm" and ctx.predict is False
    path = str(tmp_path / "lm.h5")
    _with_cache(reference, path)
    run_scan(spec, path, batched=False)
    (key, attrs, c), = io.iter_runs(path)
    with io.open_results(path, mode="r") as store:
        assert store.spec["newton"] == "lm" and store.spec["predict"] is False
    # the same curve by hand with the damped stage, from the same cached packing
    cached = [f for f in os.listdir(path + ".cache") if f.endswith("_s0.h5")]
    packing = io.load_state(os.path.join(path + ".cache", cached[0]), "uncured")
    sched = pr.log_schedule(SPEC["strain_min"], SPEC["strain_max"], SPEC["strain_points"])
    ref, _, _ = pr.shear_curve(cure(packing, 1e-5), sched, 1, ctx, refine=Refine(depth=0),
                               dgamma_max=SPEC["dgamma_max"])
    assert np.all(c["converged"] == 1)
    for name in ("tau", "G", "z_nr", "energy"):
        np.testing.assert_allclose(c[name], np.asarray(ref[name]), rtol=1e-12, atol=1e-20)


def test_refine_g_rtol_is_optional_and_reaches_the_schedule(reference, tmp_path):
    assert "refine_g_rtol" not in check_spec(SPEC)
    assert schedule_refine(check_spec(SPEC)) == Refine(depth=SPEC["refine_depth"])
    for bad in (0.0, -0.1, 3.0, True, "0.3"):
        with pytest.raises(ValueError, match="refine_g_rtol"):
            check_spec(dict(SPEC, refine_g_rtol=bad))
    spec = dict(SPEC, samples=1, kappa_m=[1e-5], directions=[1], refine_depth=2,
                refine_g_rtol=0.02)
    assert schedule_refine(check_spec(spec)) == Refine(depth=2, g_rtol=0.02)
    path = str(tmp_path / "fine.h5")
    _with_cache(reference, path)
    run_scan(spec, path, batched=False)
    (key, attrs, c), = io.iter_runs(path)
    with io.open_results(path, mode="r") as store:
        assert store.spec["refine_g_rtol"] == 0.02
    cached = [f for f in os.listdir(path + ".cache") if f.endswith("_s0.h5")]
    packing = io.load_state(os.path.join(path + ".cache", cached[0]), "uncured")
    sched = pr.log_schedule(SPEC["strain_min"], SPEC["strain_max"], SPEC["strain_points"])
    ref, _, _ = pr.shear_curve(cure(packing, 1e-5), sched, 1, pr.Context(),
                               refine=Refine(depth=2, g_rtol=0.02),
                               dgamma_max=SPEC["dgamma_max"])
    assert len(c["strain"]) > len(sched)  # the tighter rule refined the schedule
    np.testing.assert_array_equal(c["strain"], np.asarray(ref["strain"]))
    np.testing.assert_allclose(c["G"], np.asarray(ref["G"]), rtol=1e-12)


# ----------------------------------------------------------------- write, resume, refuse
def test_scan_writes_result_contract(reference):
    runs = list(io.iter_runs(reference))
    assert len(runs) == N_RUNS
    sched = pr.log_schedule(SPEC["strain_min"], SPEC["strain_max"], SPEC["strain_points"])
    seen = set()
    for key, attrs, c in runs:
        assert set(io.CURVES) <= set(c)
        assert {len(v) for v in c.values()} == {len(sched)}
        for a in ("kappa_m", "phi", "phi_eq", "seed", "dim", "n", "direction"):
            assert a in attrs, (key, a)
        assert attrs["n"] == 40 and attrs["dim"] == 2 and attrs["phi"] == pytest.approx(0.81)
        np.testing.assert_array_equal(c["strain"], attrs["direction"] * sched)
        assert np.all(c["converged"] == 1) and attrs["n_unconverged"] == 0
        seen.add((attrs["seed"], attrs["kappa_m"], attrs["direction"]))
        if attrs["kappa_m"] > 0:  # the spring network is rigid: G > 0 from the first point
            assert np.all(c["G"] > 0)
    assert seen == {(s, k, d) for s in (0, 1) for k in (0.0, 1e-5) for d in (1, -1)}
    with h5py.File(reference, "r") as f:
        assert f.attrs["dtype"] == "float64" and "spec" in f.attrs
        g = f["runs"][runs[0][0]]
        steps = sorted(int(sg.attrs["step"]) for sg in g["states"].values())
        assert steps == [0, len(sched) - 1]
        io.load_state(g["states"]["step_0"])


def test_resume_writes_nothing_new(reference, monkeypatch):
    before = _sha(reference)

    def no_curves(*a, **k):
        raise AssertionError("a finished curve was recomputed on resume")

    from jaxcomposite.scan import _scan as scan_mod

    monkeypatch.setattr(scan_mod.pr, "shear_curve", no_curves)
    monkeypatch.setattr(scan_mod.bt, "shear_curves", no_curves)
    run_scan(SPEC, reference, batched=False)
    assert _sha(reference) == before
    assert len(io.finished_runs(reference)) == N_RUNS


def test_different_spec_refuses_and_leaves_file(reference):
    before = _sha(reference)
    with pytest.raises(io.SpecMismatchError, match="strain_points"):
        run_scan(dict(SPEC, strain_points=4), reference)
    assert _sha(reference) == before
    assert not os.path.exists(io._store.parts_dir(reference)) or not os.listdir(
        io._store.parts_dir(reference))


# --------------------------------------------------------------------------- SIGKILL
def test_sigkill_mid_scan_then_resume_equals_uninterrupted(reference, tmp_path):
    path = str(tmp_path / "killed.h5")
    _with_cache(reference, path)
    code = ("from jaxcomposite.scan import run_scan; "
            f"run_scan({SPEC!r}, {path!r}, batched=False)")
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-c", code], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, start_new_session=True)
    n_done, t0 = 0, time.time()
    try:
        while time.time() - t0 < 400:
            n_done = len(io.finished_runs(path))
            if n_done >= 1 or proc.poll() is not None:
                break
            time.sleep(0.05)
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
        proc.wait(30)
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(30)
    out = proc.stdout.read().decode(errors="replace")
    assert proc.returncode == -signal.SIGKILL, out[-3000:]
    partial = io.finished_runs(path)  # a SIGKILLed writer leaves a readable file
    assert 1 <= len(partial) < N_RUNS, (len(partial), out[-2000:])
    run_scan(SPEC, path, batched=False)  # resume (stale lock of the dead writer is cleared)
    ref, got = _curves(reference), _curves(path)
    assert set(got) == set(ref) and len(got) == N_RUNS
    for key in ref:
        for name in io.CURVES:
            np.testing.assert_allclose(got[key][name], ref[key][name], rtol=1e-10,
                                       atol=1e-300, err_msg=f"{key}/{name}")
    assert not os.path.exists(io._store.parts_dir(path)) or not os.listdir(
        io._store.parts_dir(path))


# --------------------------------------------------------------------------- batched
def test_batched_equals_unbatched(reference, tmp_path):
    # Two kappa_m > 0 per packing: the batched path vmaps them as one batch.
    spec = dict(SPEC, samples=1, kappa_m=[0.0, 1e-5, 1e-4], directions=[1])
    a, b = str(tmp_path / "batched.h5"), str(tmp_path / "loop.h5")
    for p in (a, b):
        _with_cache(reference, p)
    run_scan(spec, a, batched=True)
    run_scan(spec, b, batched=False)
    ca, cb = _curves(a), _curves(b)
    assert set(ca) == set(cb) and len(ca) == 3
    for key in ca:
        for name in io.CURVES:  # same tolerance as tests/test_batch.py (vmap vs loop)
            if name == "mean_force":  # residual of the minimiser (lock-step batch): tiny
                assert np.all(ca[key][name] < 1e-10) and np.all(cb[key][name] < 1e-10)
                continue
            np.testing.assert_allclose(ca[key][name], cb[key][name], rtol=1e-9, atol=1e-18,
                                       err_msg=f"{key}/{name}")
    # the batched run with kappa_m = 1e-5 is the reference scan's curve of the same packing
    ref = _curves(reference)
    k = [k for k in ca if "/k1e-05/R" in k and "/s0/" in k][0]
    np.testing.assert_allclose(ca[k]["tau"], ref[k]["tau"], rtol=1e-9, atol=1e-18)


def test_unbatched_scan_writes_each_curve_as_it_finishes(reference, tmp_path, monkeypatch):
    """The looped path (CPU default) stores every finished curve at once, so a kill loses at
    most the curve in progress (it used to hold all kappa_m > 0 curves of a packing until the
    last one was done)."""
    spec = dict(SPEC, samples=1, kappa_m=[0.0, 1e-5, 1e-4], directions=[1])
    path = str(tmp_path / "eager.h5")
    _with_cache(reference, path)
    from jaxcomposite.scan import _scan as scan_mod

    real, stored_before = scan_mod.pr.shear_curve, []

    def spy(*a, **k):
        stored_before.append(len(io.finished_runs(path)))
        return real(*a, **k)

    monkeypatch.setattr(scan_mod.pr, "shear_curve", spy)
    run_scan(spec, path, batched=False)
    assert stored_before == [0, 1, 2]
    assert len(io.finished_runs(path)) == 3


def test_parts_partition_packings_and_merge_to_the_single_run(reference, tmp_path):
    """Two processes' shares (``part=(i, 2)``) cover every curve exactly once, keep each
    packing (all its kappa_m and directions) in one part, and merge into the curves of
    the single-process scan; merging twice adds nothing."""
    out = str(tmp_path / "multi.h5")
    for i in range(2):
        p = part_path(out, (i, 2))
        assert p.endswith(f".part{i}of2.h5")
        _with_cache(reference, p)
        run_scan(SPEC, out, batched=False, part=(i, 2))
    keys = [set(_curves(part_path(out, (i, 2)))) for i in range(2)]
    assert not keys[0] & keys[1] and len(keys[0]) == len(keys[1]) == N_RUNS // 2
    seeds = [{k.split("/")[1] for k in ks} for ks in keys]
    assert seeds[0] == {"s0"} and seeds[1] == {"s1"}  # one packing per part
    merge_parts(out, 2)
    merge_parts(out, 2)
    got, ref = _curves(out), _curves(reference)
    assert set(got) == set(ref)
    for key in ref:
        for name in io.CURVES:
            np.testing.assert_allclose(got[key][name], ref[key][name], rtol=1e-10, atol=1e-18,
                                       err_msg=f"{key}/{name}")
    with pytest.raises(ValueError, match="part"):
        run_scan(SPEC, out, part=(2, 2))
    with pytest.raises(FileNotFoundError, match="part"):
        merge_parts(str(tmp_path / "none.h5"), 2)


def test_host_curve_path_records_the_common_strains_on_every_curve(reference, tmp_path):
    """curve = "host": each curve is shear_curve_host on the common strains (the log
    schedule's and every multiple of common_dgamma), landed on exactly, so the samples of an
    ensemble share them; the same curve by hand equals the stored one."""
    from jaxcomposite.protocols import shear_curve_host
    from jaxcomposite.scan import common_strains, host_schedule

    for bad in (dict(stress_step=0.1), dict(common_dgamma=1e-3), dict(curve="fast")):
        with pytest.raises(ValueError, match=rf"\b{next(iter(bad))}\b"):
            check_spec(dict(SPEC, **bad))  # the schedule keys need curve = "host"
    with pytest.raises(ValueError, match="common_dgamma"):
        check_spec(dict(SPEC, curve="host", common_dgamma=0.1))
    for bad in ([], [0.0], [13], "4", [True]):
        with pytest.raises(ValueError, match="save_z"):
            check_spec(dict(SPEC, curve="host", save_z=bad))
    with pytest.raises(ValueError, match="save_z"):
        check_spec(dict(SPEC, save_z=[4.0]))
    with pytest.raises(ValueError, match="zero_energy_flat"):
        check_spec(dict(SPEC, curve="host", zero_energy_flat=1))
    with pytest.raises(ValueError, match="zero_energy_flat"):
        check_spec(dict(SPEC, zero_energy_flat=True))
    assert host_schedule(check_spec(dict(SPEC, curve="host", zero_energy_flat=True))
                         ).zero_energy_flat is True
    spec = dict(SPEC, kappa_m=[1e-5], directions=[1], curve="host", common_dgamma=2e-3,
                stress_step=0.2, save_states=[0, 2])
    s = check_spec(spec)
    grid = common_strains(s)
    want = np.union1d(pr.log_schedule(1e-4, 1e-2, 3)[1:], 2e-3 * np.arange(1, 5))
    np.testing.assert_allclose(grid, want, rtol=1e-15)
    assert host_schedule(s).common == tuple(grid) and host_schedule(s).stress_step == 0.2
    assert host_schedule(s).zero_energy_flat is False  # absent from the spec
    assert host_schedule(s).stress_floor == 0.0  # absent: |tau| alone
    for bad in (-0.1, 1.5, True, "0.1"):
        with pytest.raises(ValueError, match="stress_floor"):
            check_spec(dict(SPEC, curve="host", stress_floor=bad))
    with pytest.raises(ValueError, match="stress_floor"):
        check_spec(dict(SPEC, stress_floor=0.1))  # host curves only
    assert host_schedule(check_spec(dict(SPEC, curve="host", stress_floor=0.1))
                         ).stress_floor == 0.1
    path = str(tmp_path / "host.h5")
    _with_cache(reference, path)
    run_scan(spec, path, batched=False, attrs=dict(chain_seed=7, packing="s7m2", seed=99))
    runs = list(io.iter_runs(path))
    assert len(runs) == 2
    for _, a, c in runs:
        # extra run attributes name the sample; the spec's own (seed) take precedence
        assert a["chain_seed"] == 7 and a["packing"] == "s7m2" and a["seed"] in (0, 1)
        g = np.abs(c["strain"])
        assert np.all(c["converged"] == 1)
        assert np.all(np.isin(grid, g))  # exactly, not to a tolerance
    cached = sorted(f for f in os.listdir(path + ".cache") if f.endswith("_s0.h5"))
    packing = io.load_state(os.path.join(path + ".cache", cached[0]), "uncured")
    ref, saved, _, st = shear_curve_host(cure(packing, 1e-5), schedule=host_schedule(s),
                                         save_at=(), save_strains=[0.0, grid[1]],
                                         return_stats=True)
    c = next(c for k, _, c in runs if "/s0/" in k)
    for name in ("strain", "tau", "G", "z_nr"):
        np.testing.assert_array_equal(c[name], np.asarray(ref[name]))
    a = next(a for k, a, _ in runs if "/s0/" in k)  # what the curve cost, exact counts
    assert (a["newton_steps"], a["factorisations"]) == (st["newton_steps"],
                                                       st["factorisations"])
    assert a["newton_steps"] > 0 and a["cpu_s"] > 0 and a["wall_s"] > 0
    assert [int(np.abs(ref["strain"][k]) == g) for k, g in zip([k for k, _ in saved],
                                                            [0.0, grid[1]])] == [1, 1]
    with io.open_results(path, mode="r") as store:
        r = store.read_run(next(k for k, _, _ in runs if "/s0/" in k))
        assert [k for k, _ in r.states] == [k for k, _ in saved]


def test_cached_packing_creates_its_cache_folder_and_reads_it_back(tmp_path):
    """A packing cached into a folder that does not exist yet (a fresh result file's
    ``.cache``) is written there and read back equal; a second call prepares nothing."""
    from jaxcomposite.prepare import PrepareSpec, cell_for_phi, sample_diameters
    from jaxcomposite.scan import cached_packing

    ps = PrepareSpec(dim=2, n=32, phi_eq=0.6, phi=0.86, dphi_max=0.05)
    dia = sample_diameters(ps.seed, ps.n, ps.dim)
    cell = np.asarray(cell_for_phi(dia, ps.phi_eq, ps.dim))
    liquid = np.random.default_rng(0).uniform(0, 1, (32, 2)) @ cell.T
    cache = tmp_path / "new" / "R.h5.cache"
    a = cached_packing(str(cache), "k", ps, hard_sphere=(liquid, dia, cell))
    assert len(os.listdir(cache)) == 1
    b = cached_packing(str(cache), "k", ps, hard_sphere=None)  # read back, no Monte Carlo
    np.testing.assert_array_equal(np.asarray(a.positions), np.asarray(b.positions))
