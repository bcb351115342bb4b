"""HDF5 contracts (SPEC §6): state files, result files, crash safety under SIGKILL."""

import os
import random
import signal
import subprocess
import sys
import textwrap
import time
import warnings

import h5py
import numpy as np
import pytest

import jaxcomposite as jc
from jaxcomposite import io

SPEC = {"name": "test-scan", "dim": 2, "kappa_m": [0.0, 0.1], "phi": 0.86, "seeds": [1, 2]}


def _state(dim=2, n=12, springs=True, weights=False, seed=0):
    rng = np.random.default_rng(seed)
    cell = np.diag(rng.uniform(3.0, 4.0, dim)) + 0.1 * np.triu(rng.normal(size=(dim, dim)), 1)
    pos = rng.uniform(0, 3, (n, dim))
    dia = rng.uniform(0.8, 1.2, n)
    if not springs:
        return jc.make_state(pos, dia, cell)
    sp = np.stack([np.arange(n - 1), np.arange(1, n)], 1)
    rl = rng.uniform(0.9, 1.1, n - 1)
    w = rng.uniform(0.5, 2.0, n - 1) if weights else None
    return jc.make_state(pos, dia, cell, sp, rl, 0.3, w)


def _same(a, b):
    for name, x, y in zip(jc.State._fields, a, b):
        x, y = np.asarray(x), np.asarray(y)
        assert x.dtype == y.dtype and x.shape == y.shape, name
        assert np.array_equal(x, y), name  # bitwise for float64


def _curves(length, i=0, extra=True):
    c = {k: np.linspace(0, 1, length) + j + 100 * i for j, k in enumerate(io.CURVES)}
    c["n_rattlers"] = np.arange(length, dtype=np.int64)
    if extra:
        c["max_force"] = np.full(length, 2.5)
        c["converged"] = np.ones(length, bool)
    return c


def _attrs(i=0, n=12, dim=2):
    return dict(kappa_m=0.1, phi=0.86, phi_eq=0.84, seed=i, dim=dim, n=n, direction=+1,
                pre_shear=0.05)


# ---------------------------------------------------------------------------- states


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("springs,weights", [(False, False), (True, False), (True, True)])
def test_state_round_trip_bitwise(tmp_path, dim, springs, weights):
    s = _state(dim, springs=springs, weights=weights)
    p = tmp_path / "s.h5"
    io.write_state(p, s, phi=0.86, note="x")
    _same(s, io.load_state(p))
    with h5py.File(p, "r") as f:
        assert f["positions"].dtype == np.float64 and f["positions"].shape == (12, dim)
        assert f["cell"].shape == (dim, dim) and f["diameters"].shape == (12,)
        assert f.attrs["dim"] == dim and f.attrs["phi"] == 0.86 and f.attrs["note"] == "x"
        assert ("springs" in f) == springs and ("rest_lengths" in f) == springs
        assert ("spring_weights" in f) == weights
        assert f.attrs["kappa_m"] == (0.3 if springs else 0.0)
        if springs:
            assert f["springs"].dtype == np.int64 and f["springs"].shape == (11, 2)
    # rewriting a state without springs over one with springs leaves no stale datasets
    io.write_state(p, _state(dim, springs=False))
    with h5py.File(p, "r") as f:
        assert "springs" not in f and "spring_weights" not in f and f.attrs["kappa_m"] == 0


def test_state_in_group_and_path_in_file(tmp_path):
    s = _state(3)
    p = tmp_path / "g.h5"
    with h5py.File(p, "w") as f:
        io.write_state(f.create_group("a/b"), s, step=4)
        f.create_dataset("history", data=np.ones(3))
    _same(s, io.load_state(p, "a/b"))
    with h5py.File(p, "r") as f:
        _same(s, io.load_state(f["a/b"]))
        _same(s, io.load_state(f, "/a/b"))
    with pytest.raises(KeyError, match="no group 'nope'"):
        io.load_state(p, "nope")


def test_unwrapped_positions_kept(tmp_path):
    s = _state(2)
    shift = np.random.default_rng(1).integers(-3, 4, (12, 2)).astype(float)
    pos = np.asarray(s.positions) + shift @ np.asarray(s.cell).T
    s2 = s._replace(positions=jc.make_state(pos, s.diameters, s.cell).positions)
    io.write_state(tmp_path / "u.h5", s2)
    out = io.load_state(tmp_path / "u.h5")
    assert np.array_equal(np.asarray(out.positions), pos)


def _hand_written(path, **over):
    """A state file as an external tool writes it: plain h5py, own dtypes."""
    n = 6
    data = dict(positions=np.arange(2 * n, dtype=np.float32).reshape(n, 2) * 0.5,
                diameters=[1.0] * n, cell=[[4.0, 0.0], [0.0, 4.0]],
                springs=np.array([[0, 1], [2, 3]], np.int32), rest_lengths=[1.0, 1.1])
    attrs = {"kappa_m": 0.2, "dim": 2}
    for k, v in over.items():
        (attrs if k in ("kappa_m", "dim") else data)[k] = v
    with h5py.File(path, "w") as f:
        for k, v in data.items():
            if v is not None:
                f[k] = v
        for k, v in attrs.items():
            if v is not None:
                f.attrs[k] = v


def test_external_plain_h5py_file_loads(tmp_path):
    p = tmp_path / "ext.h5"
    _hand_written(p)
    with pytest.warns(UserWarning, match=r"ext\.h5.*positions.*float32"):
        s = io.load_state(str(p))
    assert s.positions.dtype == np.float64 and s.springs.dtype == np.int64
    assert np.array_equal(np.asarray(s.positions)[1], [1.0, 1.5])
    assert float(s.kappa_m) == 0.2 and s.n_springs == 2
    assert np.array_equal(np.asarray(s.spring_weights), [1.0, 1.0])
    _hand_written(p, springs=None, rest_lengths=None, kappa_m=None, dim=None,
                  positions=np.zeros((6, 2)) + np.arange(6)[:, None])
    s = io.load_state(p)  # the minimal contract: three datasets, nothing else
    assert s.n_springs == 0 and float(s.kappa_m) == 0.0 and s.dim == 2


@pytest.mark.parametrize("missing", ["positions", "diameters", "cell"])
def test_missing_dataset_names_it(tmp_path, missing):
    p = tmp_path / "x.h5"
    _hand_written(p, **{missing: None})
    with pytest.raises(KeyError) as ei:
        io.load_state(p)
    msg = str(ei.value)
    assert isinstance(ei.value, ValueError)
    assert f"missing dataset '{missing}'" in msg and "x.h5" in msg and "group '/'" in msg
    assert "required: positions, diameters, cell" in msg


def test_inconsistent_state_files(tmp_path):
    p = tmp_path / "bad.h5"
    cases = [
        (dict(rest_lengths=None), KeyError, "missing dataset 'rest_lengths'"),
        (dict(kappa_m=None), KeyError, "missing attribute 'kappa_m'"),
        (dict(dim=3), ValueError, "attribute dim = 3 but positions has shape"),
        (dict(springs=None), ValueError, "'rest_lengths' given without 'springs'"),
        (dict(diameters=np.ones(7)), ValueError, r"bad\.h5.*diameters: expected shape \(6\)"),
        (dict(cell=np.eye(3)), ValueError, r"cell: expected shape \(2, 2\)"),
        (dict(positions=np.zeros((6, 4))), ValueError, "positions: expected shape"),
        (dict(springs=[[0, 9]]), ValueError, r"springs: indices must lie in \[0, 5\]"),
        (dict(diameters=-np.ones(6)), ValueError, "diameters: must be > 0"),
    ]
    for over, exc, pattern in cases:
        _hand_written(p, **over)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            with pytest.raises(exc, match=pattern):
                io.load_state(p)
    _hand_written(p, springs=None, rest_lengths=None, kappa_m=0.5, positions=np.ones((6, 2)))
    with pytest.warns(UserWarning, match="kappa_m = 0.5 but no springs"):
        s = io.load_state(p)
    assert s.n_springs == 0


def test_write_state_rejects_reserved_attrs(tmp_path):
    with pytest.raises(ValueError, match="kappa_m"):
        io.write_state(tmp_path / "r.h5", _state(), kappa_m=1.0)


# ---------------------------------------------------------------------- result store


def test_result_store_round_trip(tmp_path):
    p = tmp_path / "res.h5"
    s0, s1 = _state(2, n=12, weights=True), _state(2, n=12, springs=False, seed=3)
    with io.open_results(p, SPEC) as rs:
        rs.write_run("k0.1/phi0.86/s1/+", _attrs(1), _curves(30, 1),
                     states=[(0, s0), (29, s1)], extra={"hist": np.arange(4.0), "d": {"a": "b"}})
        rs.write_run("flat", _attrs(2), _curves(5, 2, extra=False))
        assert rs.finished_runs() == {"k0.1/phi0.86/s1/+", "flat"}
    assert not os.path.exists(str(p) + ".parts")  # merged and cleaned at close
    r = io.read_run(p, "k0.1/phi0.86/s1/+")
    want = _curves(30, 1)
    assert set(r.curves) == set(want)
    for k, v in want.items():
        assert np.array_equal(r.curves[k], v) and r.curves[k].dtype == v.dtype, k
    for k, v in _attrs(1).items():
        assert r.attrs[k] == v
    assert r.attrs["direction"] == 1 and "written_utc" in r.attrs and "versions" in r.attrs
    assert [st for st, _ in r.states] == [0, 29]
    _same(s0, r.states[0][1])
    _same(s1, r.states[1][1])
    assert np.array_equal(r.extra["hist"], np.arange(4.0)) and r.extra["d"] == {"a": "b"}
    with h5py.File(p, "r") as f:  # plain h5py view: the contract names
        a = f.attrs
        assert a["dtype"] == "float64" and a["spec_hash"] == io.spec_hash(SPEC)
        assert io.spec_json(SPEC) == a["spec"]
        for pkg in ("jaxcomposite", "jax", "jaxlib", "jax_md", "numpy", "h5py"):
            assert a[f"version_{pkg}"]
        assert "created" in a and "host" in a
        g = f["runs/flat"]
        assert all(g[k].shape == (5,) for k in io.CURVES) and "states" in g
        st = f["runs/k0.1/phi0.86/s1/+/states/step_29"]
        assert st.attrs["step"] == 29 and st["positions"].shape == (12, 2)
    _same(s1, io.load_state(p, "runs/k0.1/phi0.86/s1/+/states/step_29"))


def test_annotate_adds_a_later_measurement_and_keeps_what_a_run_has(tmp_path):
    """annotate sets new or NaN attributes of a finished run (the file rewritten whole,
    curves and states unchanged), keeps existing ones unless asked, merges a pending part
    first, and refuses an unknown run and a read-only store."""
    p = tmp_path / "res.h5"
    st = _state(2, n=12)
    with io.open_results(p, SPEC) as rs:
        rs.write_run("a", dict(_attrs(1), phi_J=float("nan")), _curves(6, 1), states=[(0, st)])
    with io.open_results(p, SPEC) as rs:
        rs.write_run("b", _attrs(2), _curves(4, 2))  # pending as a part until annotate
        assert rs.annotate("a", {"phi_J": 0.8861, "kappa_m": 5.0}) == {"phi_J": 0.8861}
        assert rs.annotate("a", {"phi_J": 0.9}) == {}  # kept: no longer NaN
        assert rs.annotate("b", {"phi_J": 0.88}) == {"phi_J": 0.88}
        assert rs.annotate("a", {"kappa_m": 5.0}, overwrite=True) == {"kappa_m": 5.0}
        with pytest.raises(KeyError, match="not a finished run"):
            rs.annotate("c", {"phi_J": 1.0})
    a, b = io.read_run(p, "a"), io.read_run(p, "b")
    assert a.attrs["phi_J"] == 0.8861 and a.attrs["kappa_m"] == 5.0 and b.attrs["phi_J"] == 0.88
    for k, v in _curves(6, 1).items():
        assert np.array_equal(a.curves[k], v)
    _same(st, a.states[0][1])
    with pytest.raises(ValueError, match="read-only"):
        io.open_results(p, mode="r").annotate("a", {"x": 1.0})


def test_spec_refusal_resume_and_no_overwrite(tmp_path):
    p = tmp_path / "res.h5"
    with io.open_results(p, SPEC) as rs:
        rs.write_run("a", _attrs(), _curves(4))
    before = p.read_bytes()
    other = dict(SPEC, phi=0.9)
    with pytest.raises(io.SpecMismatchError, match=r"different spec.*differing keys: \['phi'\]"):
        io.open_results(p, other)
    assert p.read_bytes() == before  # untouched
    assert not os.path.exists(str(p) + ".parts")  # and nothing left beside it
    with pytest.raises(FileExistsError):
        io.open_results(p, SPEC, mode="x")
    # same spec (keys in another order) resumes
    with io.open_results(p, dict(reversed(list(SPEC.items())))) as rs:
        assert rs.finished_runs() == {"a"}
        with pytest.raises(ValueError, match="already finished"):
            rs.write_run("a", _attrs(), _curves(4))
        rs.write_run("b", _attrs(), _curves(4))
    io.write_run(p, "c", _attrs(), _curves(4))  # functional form on an existing file
    assert io.finished_runs(p) == {"a", "b", "c"}
    assert io.finished_runs(tmp_path / "none.h5") == set()
    with pytest.raises(FileNotFoundError, match="open_results"):
        io.write_run(tmp_path / "none.h5", "a", _attrs(), _curves(4))
    with io.open_results(p, SPEC):  # one writer per file
        with pytest.raises(RuntimeError, match="another process"):
            io.open_results(p, SPEC)


def test_pending_parts_visible_and_foreign_parts_refused(tmp_path):
    p = tmp_path / "pend.h5"
    rs = io.open_results(p, SPEC, merge_ratio=1e9)  # never merge on the way
    rs.write_run("x", _attrs(), _curves(3), states=[(1, _state())])
    rs.close(merge=False)
    with h5py.File(p, "r") as f:
        assert len(f["runs"]) == 0  # only in p.parts/ so far ...
    assert io.finished_runs(p) == {"x"}  # ... but visible to every reader
    assert [k for k, _, _ in io.iter_runs(p)] == ["x"] and io.read_run(p, "x").states[0][0] == 1
    io.consolidate(p)
    with h5py.File(p, "r") as f:
        assert list(f["runs"]) == ["x"]
    assert not os.path.exists(str(p) + ".parts")
    rs = io.open_results(p, SPEC, merge_ratio=1e9)
    rs.write_run("y", _attrs(), _curves(3))
    rs.close(merge=False)
    os.remove(p)  # results file deleted, stale parts of the old spec left behind
    with pytest.raises(io.SpecMismatchError, match="part file"):
        io.open_results(p, dict(SPEC, phi=0.5))


def test_run_validation(tmp_path):
    with io.open_results(tmp_path / "v.h5", SPEC) as rs:
        c = _curves(6)
        bad = [
            (dict(curves={k: v for k, v in c.items() if k != "U_na2"}), r"missing.*'U_na2'"),
            (dict(curves=dict(c, tau=np.ones(5))), "equal, non-zero lengths"),
            (dict(curves=dict(c, G=np.ones((6, 2)))), "'G' must be a 1-D"),
            (dict(attrs={k: v for k, v in _attrs().items() if k != "phi_eq"}), "'phi_eq'"),
            (dict(attrs=dict(_attrs(), direction=0)), r"direction must be \+1 or -1"),
            (dict(attrs=dict(_attrs(), dim=4)), "dim must be 2 or 3"),
            (dict(attrs=dict(_attrs(), seed=1.5)), "seed must be an integer"),
            (dict(states=[(6, _state())]), r"step 6 outside \[0, 6\)"),
            (dict(states=[(0, _state(3))]), r"\(n, dim\) = \(12, 3\)"),
            (dict(key="bad key"), "run_key"),
            (dict(key="x/states"), "run_key"),
            (dict(key="x/../y"), "run_key"),
        ]
        for over, pattern in bad:
            args = dict(key="k", attrs=_attrs(), curves=c, states=())
            args.update(over)
            with pytest.raises(ValueError, match=pattern):
                rs.write_run(args["key"], args["attrs"], args["curves"], args["states"])
        assert rs.finished_runs() == set()


def test_iter_runs_any_depth(tmp_path):
    p = tmp_path / "mix.h5"
    with io.open_results(p, SPEC) as rs:
        rs.write_run("ours/1", _attrs(), _curves(3))
    with h5py.File(p, "a") as f:  # another tool's own hierarchy
        for where, length in (("/sweep/a", 4), ("/deep/x/y/z", 7)):
            g = f.create_group(where)
            for k, v in _curves(length, extra=False).items():
                g[k] = v
            g.attrs.update(_attrs())
            g.create_group("states")
        f.create_group("/not_a_run").create_dataset("strain", data=np.ones(3))
    got = {k: (a, c) for k, a, c in io.iter_runs(p)}
    assert set(got) == {"ours/1", "/sweep/a", "/deep/x/y/z"}
    assert len(got["/deep/x/y/z"][1]["tau"]) == 7 and got["/sweep/a"][0]["direction"] == 1
    assert io.finished_runs(p) == {"ours/1"}
    assert io.read_run(p, "/deep/x/y/z").curves["G"].shape == (7,)
    with pytest.raises(KeyError, match="no complete run 'nope'"):
        io.read_run(p, "nope")
    q = tmp_path / "foreign.h5"  # no 'runs' group, no provenance: readable, not writable
    with h5py.File(q, "w") as f:
        for k, v in _curves(2, extra=False).items():
            f[f"x/{k}"] = v
    assert io.finished_runs(q) == set() and [k for k, _, _ in io.iter_runs(q)] == ["/x"]
    with pytest.raises(ValueError, match="not a jaxcomposite results file"):
        io.open_results(q, SPEC)


# ------------------------------------------------------------------- crash safety

WRITER = textwrap.dedent("""
    import sys, numpy as np, jaxcomposite as jc
    from jaxcomposite import io
    path, total, ratio = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
    spec = {"name": "kill-test"}
    rng = np.random.default_rng(0)
    n = 400
    s = jc.make_state(rng.uniform(0, 20, (n, 2)), np.ones(n), 20 * np.eye(2),
                      np.stack([np.arange(n - 1), np.arange(1, n)], 1), np.ones(n - 1), 0.1)
    with io.open_results(path, spec, merge_ratio=ratio) as rs:
        print("ready", flush=True)
        for i in range(total):
            key = f"g{i % 3}/r{i:04d}"
            if key in rs.finished_runs():
                continue
            L = 50 + i % 7
            curves = {k: np.full(L, float(i)) for k in io.CURVES}
            curves["strain"] = np.arange(L) * 1e-3
            attrs = dict(kappa_m=0.1, phi=0.86, phi_eq=0.84, seed=i, dim=2, n=n, direction=1)
            rs.write_run(key, attrs, curves, states=[(0, s), (L - 1, s)])
            print(key, flush=True)
""")


def _start_writer(tmp_path, path, total, ratio):
    script = tmp_path / "writer.py"
    script.write_text(WRITER)
    proc = subprocess.Popen([sys.executable, str(script), str(path), str(total), str(ratio)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "ready", proc.stderr.read()
    return proc


def _check_complete(path, must_have):
    with h5py.File(path, "r") as f:  # the main file always opens with plain h5py
        assert f.attrs["spec_hash"]
    done = io.finished_runs(path)
    assert must_have <= done, must_have - done  # no reported run lost
    runs = {k: (a, c) for k, a, c in io.iter_runs(path)}
    assert set(runs) == done
    for key, (attrs, curves) in runs.items():
        i = int(key.split("/r")[1])
        assert set(curves) == set(io.CURVES)
        assert {len(v) for v in curves.values()} == {50 + i % 7}, key
        assert np.all(curves["tau"] == i) and attrs["seed"] == i
    for key in sorted(done)[-5:] + sorted(done)[:3]:  # full reads incl. the states
        r = io.read_run(path, key)
        i = int(key.split("/r")[1])
        assert [st for st, _ in r.states] == [0, 49 + i % 7] and r.states[1][1].n == 400
    return done


def _kill_when(proc, path, moment, rnd):
    """SIGKILL the writer at a random time, or as soon as a merge / part write is seen."""
    if moment == "random":
        time.sleep(rnd.uniform(0.1, 0.7))
    else:
        d, t0 = str(path) + ".parts", time.time()
        while time.time() - t0 < 10 and not any(
                n.startswith(f".{moment}-") for n in os.listdir(d)):
            pass
    os.kill(proc.pid, signal.SIGKILL)
    out, _ = proc.communicate()
    assert proc.returncode == -signal.SIGKILL
    return {line.strip() for line in out.splitlines() if line.strip()}


@pytest.mark.slow
def test_sigkill_at_random_moments_loses_nothing(tmp_path):
    path = tmp_path / "killed.h5"
    rnd = random.Random(1234)
    total, reported = 100_000, set()
    for moment in ("random", "merge", "part", "random"):
        proc = _start_writer(tmp_path, path, total, ratio=0.05)
        reported |= _kill_when(proc, path, moment, rnd)
        done = _check_complete(path, reported)
    # the writer goes in order: continue after the last kill for 10 more runs
    stop = len(done) + 10
    proc = _start_writer(tmp_path, path, stop, ratio=0.05)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    done = _check_complete(path, reported)
    assert done == {f"g{i % 3}/r{i:04d}" for i in range(stop)}
    assert not os.path.exists(str(path) + ".parts")  # temporaries of killed writers gone
    with h5py.File(path, "r") as f:
        assert sum(len(f[f"runs/g{j}"]) for j in range(3)) == stop


def test_readable_while_writing(tmp_path):
    path = tmp_path / "live.h5"
    proc = _start_writer(tmp_path, path, 10_000, ratio=0.1)
    try:
        prev, reads, t0 = set(), 0, time.time()
        while time.time() - t0 < 2.5:
            with h5py.File(path, "r") as f:  # plain reader of the main file
                list(f["runs"].keys())
            now = io.finished_runs(path)
            assert prev <= now  # never goes backwards, never fails
            keys = [k for k, _, c in io.iter_runs(path) if len({len(v) for v in c.values()}) == 1]
            assert set(keys) >= prev
            prev, reads = now, reads + 1
        assert len(prev) > 3 and reads > 3
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.communicate()
    _check_complete(path, set())
