"""The command line on bad input files, lock conflicts, wrong file kinds and existing outputs:
exit status 2, exactly one stderr line ``jaxcomposite: error: ...`` naming the file and what is
wrong, no traceback, no work done, nothing overwritten. ``measure`` reports whether the state
is a force minimum; the help documents every option with the range that is enforced."""

import argparse
import json
import os
import re
import warnings

import h5py
import numpy as np
import pytest

import jaxcomposite as jc
from jaxcomposite import cli, io
from jaxcomposite.prepare._pipeline import RANGES, range_text


@pytest.fixture(autouse=True)
def _no_persistent_cache(monkeypatch):
    monkeypatch.setenv("JAXCOMPOSITE_CACHE", "off")


def _run(capsys, *argv):
    try:
        rc = cli.main([str(a) for a in argv])
    except SystemExit as e:
        rc = e.code
    out = capsys.readouterr()
    return rc, out.out, out.err


def _one_error(capsys, *argv, says=()):
    rc, out, err = _run(capsys, *argv)
    lines = err.splitlines()
    assert rc == 2 and len(lines) == 1 and lines[0].startswith("jaxcomposite: error: "), err
    for s in says:
        assert s in lines[0], (s, lines[0])
    return lines[0]


@pytest.fixture(scope="module")
def files(tmp_path_factory, pack2d):
    d = tmp_path_factory.mktemp("inputs")
    io.write_state(d / "state.h5", pack2d)
    with io.open_results(d / "res.h5", {"cli": 1}) as rs:
        rs.write_run("a/s0", dict(kappa_m=0.0, phi=0.9, phi_eq=0.8, seed=0, dim=2,
                                  n=pack2d.n, direction=1),
                     {k: np.linspace(0.1, 1, 4) for k in io.CURVES}, states=[(0, pack2d)])
    (d / "empty.h5").write_bytes(b"")
    (d / "text.h5").write_text("positions: 1 2 3\n")
    data = (d / "state.h5").read_bytes()
    (d / "trunc.h5").write_bytes(data[: len(data) // 2])
    with h5py.File(d / "other.h5", "w") as f:
        f["x"] = np.ones(3)
    (d / "bad.toml").write_text("this is = = not toml\n")
    (d / "empty.toml").write_text("# no keys\n")
    (d / "dup.toml").write_text("[scan]\nn = 40\nphi_eq = [0.6]\nphi = [0.82]\n"
                                "kappa_m = [0.0, 1e-3, 1e-3]\n")
    return d


CASES = [
    (["measure", "empty.h5"], ["empty.h5", "empty (0 bytes)"]),
    (["measure", "text.h5"], ["text.h5", "not an HDF5 file"]),
    (["measure", "trunc.h5"], ["trunc.h5", "truncated HDF5"]),
    (["measure", "res.h5"], ["res.h5", "result file", "--group /runs/a/s0/states/step_0"]),
    (["measure", "other.h5"], ["other.h5", "neither a state file"]),
    (["measure", "missing.h5"], ["missing.h5", "does not exist"]),
    (["measure", "state.h5", "--group", "zzz"], ["zzz"]),
    (["plot", "state.h5", "--out", "figs"], ["state.h5", "state file, not a result file"]),
    (["plot", "text.h5", "--out", "figs"], ["text.h5", "not an HDF5 file"]),
    (["plot", "trunc.h5", "--out", "figs"], ["trunc.h5", "truncated"]),
    (["export", "empty.h5", "--gsd", "o.gsd"], ["empty.h5", "empty"]),
    (["export", "other.h5", "--gsd", "o.gsd"], ["other.h5", "neither"]),
    (["scan", "bad.toml"], ["bad.toml", "not valid TOML"]),
    (["scan", "empty.toml"], ["empty.toml", "no [scan] table", "examples/"]),
    (["scan", "missing.toml"], ["missing.toml", "does not exist"]),
    (["scan", "dup.toml"], ["dup.toml", "kappa_m holds a value twice", "0.001"]),
    (["design", "bad.toml"], ["bad.toml", "not valid TOML"]),
]


@pytest.mark.parametrize("argv, says", CASES, ids=[" ".join(c[0]) for c in CASES])
def test_bad_inputs_one_line(capsys, files, monkeypatch, argv, says):
    monkeypatch.chdir(files)
    before = sorted(os.listdir(files))
    _one_error(capsys, *argv, says=says)
    assert sorted(os.listdir(files)) == before  # nothing written, no empty output folder


def test_scan_out_is_a_state_file(capsys, files, tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_text("[scan]\nn = 40\nphi_eq = [0.6]\nphi = [0.82]\nsamples = 1\n")
    before = (files / "state.h5").read_bytes()
    _one_error(capsys, "scan", spec, "--out", files / "state.h5", says=["state file"])
    assert (files / "state.h5").read_bytes() == before
    assert not os.path.exists(str(files / "state.h5") + ".cache")


def test_scan_second_writer_is_refused(capsys, tmp_path):
    from jaxcomposite.scan import load_spec

    spec = tmp_path / "s.toml"
    spec.write_text("[scan]\nn = 40\nphi_eq = [0.6]\nphi = [0.82]\nsamples = 1\n")
    res = tmp_path / "r.h5"
    with io.open_results(res, load_spec(spec)):  # another writer holds the lock
        _one_error(capsys, "scan", spec, "--out", res, says=["r.h5", "another process"])


def test_existing_outputs_refused_without_force(capsys, files, tmp_path, pack2d):
    out = tmp_path / "p.h5"
    out.write_bytes(b"precious")
    argv = ["prepare", "--dim", "2", "--n", "40", "--phi-eq", "0.6", "--phi", "0.82",
            "--seed", "0", "--out", out]
    _one_error(capsys, *argv, says=["p.h5", "exists", "--force"])
    assert out.read_bytes() == b"precious"
    _one_error(capsys, *argv[:-1], tmp_path / "no" / "p.h5", says=["does not exist"])
    figs = tmp_path / "figs"
    figs.mkdir()
    (figs / "stiffening.png").write_bytes(b"precious")
    _one_error(capsys, "plot", files / "res.h5", "--out", figs,
               says=["stiffening.png", "--force"])
    assert (figs / "stiffening.png").read_bytes() == b"precious"
    rc, out_, err = _run(capsys, "plot", files / "res.h5", "--out", figs, "--force")
    assert rc == 0, err
    assert (figs / "stiffening.png").read_bytes()[:4] == b"\x89PNG"
    assert [n for n in os.listdir(figs) if n.startswith(".")] == []


def test_usage_errors_are_one_line(capsys):
    line = _one_error(capsys, "prepare", "--dim", "2", "--n", "40", "--phi-eq", "0.6",
                      "--phi", "0.91", "--seed", "0", "--out", "x.h5", says=["--phi"])
    assert "(0, 0.91)" in line and not os.path.exists("x.h5")
    _one_error(capsys, "bogus", says=["invalid choice"])
    _one_error(capsys, "scan", "s.toml", "--part", "3/2", says=["--part"])


# ------------------------------------------------------------------------------- measure


def test_measure_warns_off_minimum_and_relax_is_the_way(capsys, tmp_path, pack2d):
    pos = np.asarray(pack2d.positions).copy()
    pos[1] = pos[0]  # two particles at one position
    bad = tmp_path / "bad.h5"
    io.write_state(bad, pack2d._replace(positions=jc.make_state(
        pos, pack2d.diameters, pack2d.cell).positions))
    rc, out, err = _run(capsys, "measure", bad, "--json")
    obj = json.loads(out)
    assert rc == 0 and obj["at_minimum"] is False and "mean |F|" in obj["reason"]
    assert obj["mean_force"] > obj["force_tolerance"]
    assert err.startswith("jaxcomposite: warning: STATE") and "--relax" in err
    rc, out, err = _run(capsys, "measure", bad, "--json", "--relax")
    obj = json.loads(out)
    assert rc == 0 and obj["at_minimum"] is True and obj["reason"] is None and err == ""
    good = tmp_path / "good.h5"
    io.write_state(good, pack2d)
    rc, out, err = _run(capsys, "measure", good)
    assert rc == 0 and err == "" and re.search(r"at_minimum\s+True", out)


def test_measure_far_coordinate_is_no_minimum(capsys, tmp_path, pack2d):
    """A coordinate 1e12 outside the cell is the same periodic system, but its round-off
    would inflate the force criterion: measured wrapped, the state off balance is flagged,
    and --relax gives the G of the wrapped state."""
    pos = np.asarray(pack2d.positions).copy()
    pos[3, 0] += 1e12
    far = tmp_path / "far.h5"
    io.write_state(far, pack2d._replace(positions=jc.make_state(
        pos, pack2d.diameters, pack2d.cell).positions))
    rc, out, err = _run(capsys, "measure", far, "--json")
    obj = json.loads(out)
    assert rc == 0 and obj["at_minimum"] is False and "--relax" in err
    assert obj["force_tolerance"] < 1e-9
    near = tmp_path / "near.h5"
    io.write_state(near, pack2d._replace(positions=jc.make_state(
        np.asarray(jc.mechanics.wrap(pos, pack2d.cell)), pack2d.diameters,
        pack2d.cell).positions))
    G = [json.loads(_run(capsys, "measure", f, "--json", "--relax")[1])["G"]
         for f in (far, near)]
    assert G[0] == pytest.approx(G[1], rel=1e-6)


def test_duplicate_springs_refused_naming_the_pair(capsys, tmp_path, pack2d):
    p = tmp_path / "dup.h5"
    with h5py.File(p, "w") as f:
        for k in ("positions", "diameters", "cell"):
            f[k] = np.asarray(getattr(pack2d, k))
        f["springs"] = np.array([[0, 1], [2, 3], [1, 0]])
        f["rest_lengths"] = np.ones(3)
        f.attrs["kappa_m"] = 1e-3
    _one_error(capsys, "measure", p, says=["dup.h5", "particles (0, 1)", "2 springs"])
    with pytest.raises(ValueError, match=r"^springs: particles \(2, 3\)"):
        jc.make_state(pack2d.positions, pack2d.diameters, pack2d.cell, [[2, 3], [3, 2]],
                      [1.0, 1.0], 1e-3)


# ---------------------------------------------------------------------------------- help


def _subparsers():
    p = cli.build_parser()
    sub = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices


@pytest.mark.parametrize("cmd", sorted(_subparsers()))
def test_every_option_documented(cmd):
    for a in _subparsers()[cmd]._actions:
        if isinstance(a, argparse._HelpAction):
            continue
        h = a.help or ""
        assert len(h) > 15, (cmd, a.dest)
        if a.option_strings and not isinstance(a, argparse._StoreTrueAction):
            assert "default" in h or "required" in h, (cmd, a.dest, h)


@pytest.mark.parametrize("name", sorted(set(RANGES) - {"swap_fraction", "dphi_max"}))
def test_prepare_help_range_is_the_enforced_one(name, capsys):
    q = _subparsers()["prepare"]
    act = next(a for a in q._actions if a.dest == name)
    assert range_text(name) in act.help
    r = RANGES[name]
    hi = 0.91 if r.hi == "phi_max" else r.hi
    step = 1 if r.kind is int else 1e-9
    edges = [(r.lo, r.closed[0] == "["), (r.lo - step, False)]
    if hi is not None:
        edges += [(hi, r.closed[1] == "]"), (hi + step, False)]
    for v, ok in edges:
        if ok:
            assert act.type(str(v)) == v
        else:
            with pytest.raises(argparse.ArgumentTypeError):
                act.type(str(v))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert _run(capsys, "prepare", "--help")[0] == 0


def test_interrupt_is_one_line_and_leaves_files(capsys, tmp_path, pack2d, monkeypatch):
    import jaxcomposite.protocols._measure as pm

    st = tmp_path / "s.h5"
    io.write_state(st, pack2d)
    before = st.read_bytes()

    def stop(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(pm, "measure", stop)
    rc, out, err = _run(capsys, "measure", st)
    assert rc == 130 and len(err.splitlines()) == 1 and "interrupted" in err
    assert st.read_bytes() == before


def test_spec_from_a_pipe_is_read():
    """A spec given as a pipe (``jaxcomposite scan <(...)``, /dev/fd/N) is read, not called
    missing."""
    from jaxcomposite.scan import load_spec

    r, w = os.pipe()
    os.write(w, b"[scan]\nn = 64\nsamples = 1\n")
    os.close(w)
    try:
        s = load_spec(f"/dev/fd/{r}")
    finally:
        os.close(r)
    assert s["n"] == 64 and s["samples"] == 1
