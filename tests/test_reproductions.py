"""The reproductions driver: a page regenerates from its config and the committed data, and
a bad config is refused naming the key."""

import json
import shutil
import sys
from pathlib import Path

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
