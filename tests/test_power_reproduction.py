"""The power reproduction (reproductions/power): curves named by file and run, chains from
the sidecar or the file name, unfinished files left out, the common schedule counted as
the convention says, and the page's generated block written."""

import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

from jaxcomposite import analysis, io

ROOT = Path(__file__).resolve().parents[1] / "reproductions"
sys.path.insert(0, str(ROOT))

import run as driver  # noqa: E402  (reproductions/run.py)
from _lib import power  # noqa: E402

FILES = ["state_point/n512/s0m8.h5", "state_point/n512/s1m4.h5", "state_point/n1024/s1m2.h5"]


def test_power_page_from_two_chains(tmp_path):
    folder = tmp_path / "power"
    shutil.copytree(ROOT / "power", folder, ignore=shutil.ignore_patterns("results.json"))
    (folder / "config.toml").write_text('experiment = "power"\nfiles = ['
                                        + ", ".join(f'"{f}"' for f in FILES) + "]\n")
    driver.main([str(folder), "--out", str(tmp_path / "out")])
    res = json.loads((tmp_path / "out" / "results.json").read_text())
    assert len(res["left_out"]) == 1 and "s1m2.h5" in res["left_out"][0]  # unfinished
    assert [(e["n"], e["kappa_m"], e["direction"]) for e in res["ensembles"]] == [
        (512, 0.0, "R"), (512, 1e-7, "R"), (512, 1e-6, "R")]
    assert {(Path(c["file"]).name, c["chain"]) for c in res["curves"]} == {("s0m8.h5", 0),
                                                                          ("s1m4.h5", 1)}
    data = Path(__file__).resolve().parents[1] / "data"
    for e in res["ensembles"]:
        assert e["curves"] == 2 and e["chains"] == 2 and e["boot"]["n_boot"] == 2000
        strains = [np.abs(c["strain"]) for f in FILES[:2] for _, a, c in io.iter_runs(data / f)
                   if a["kappa_m"] == e["kappa_m"]]
        union = np.unique(np.concatenate(strains))  # these files share exact strains
        assert e["schedule"] == union.size
        both = set(strains[0]) & set(strains[1])
        assert e["kept"] <= len(both)
    page = (tmp_path / "out" / "README.md").read_text()
    assert "Interim until the runs are complete" in page and "### Verdict by the convention" in page
    assert "<!-- generated: end -->" in page


def test_chain_from_sidecar_else_name(tmp_path):
    f = tmp_path / "s3m1.5.h5"
    f.write_bytes(b"")
    assert power.chain_of(f) == 3
    (tmp_path / "s3m1.5.json").write_text(json.dumps({"seed": 11}))
    assert power.chain_of(f) == 11
    g = tmp_path / "packing.h5"
    with pytest.raises(SystemExit, match="its chain is unknown"):
        power.chain_of(g)


def test_kept_points_match_the_rule_on_committed_curves():
    """The ensemble of two committed curves keeps exactly the shared strains where both
    points converged with mean |F| <= 5e-13 and G, tau != 0."""
    data = Path(__file__).resolve().parents[1] / "data"
    cs = [c for f in FILES[:2] for _, a, c in io.iter_runs(data / f) if a["kappa_m"] == 1e-7]
    good = [{s for s, ok in zip(np.abs(c["strain"]), (c["converged"] > 0.5)
                                & (c["mean_force"] <= 5e-13) & (c["G"] > 0)
                                & (np.abs(c["tau"]) > 0)) if ok} for c in cs]
    e = analysis.schedule_mean([{k: c[k] for k in power.KEYS} for c in cs])
    assert sorted(e.strain.tolist()) == sorted(good[0] & good[1])


def test_packing_scan_keys_reach_only_their_packing():
    """A state-point set's ``packing_scan`` adds scan keys to one packing's spec (the power
    runs' hard case s110m3.2: stress_floor), leaving every other packing's spec, and so
    the spec hash of its committed result file, as it was."""
    import tomllib

    import h5py
    from _lib import state_point as sp

    from jaxcomposite import scan

    cfg = tomllib.loads((ROOT / "power_runs" / "config.toml").read_text())
    s = dict(sp.SET, **cfg["set"][0])
    res = ROOT.parent / "data" / "power" / "n1024"
    info = json.loads((res / "s111m2.json").read_text())
    hard = sp._spec(cfg, s, 110, info, "s110m3.2")
    other = sp._spec(cfg, s, 111, info, "s111m2")
    assert hard["stress_floor"] == 0.1 and "stress_floor" not in other
    assert scan.host_schedule(scan.check_spec(hard)).stress_floor == 0.1
    assert scan.host_schedule(scan.check_spec(other)).stress_floor == 0.0
    assert other == sp._spec(cfg, dict(s, packing_scan={}), 111, info, "s111m2")
    with h5py.File(res / "s111m2.h5", "r") as f:
        assert f.attrs["spec_hash"] == io.spec_hash(scan.check_spec(other))
