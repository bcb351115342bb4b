"""benchmarks/device_check.py at its tiny size on the CPU: the prepared accelerator check
runs end to end and records what it measured (so it is ready when a GPU is lent)."""

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import device_check  # noqa: E402

pytestmark = pytest.mark.slow


def test_device_check_tiny_records_every_case(tmp_path):
    out = tmp_path / "dc.json"
    device_check.main(["--tiny", "--budget-s", "1200", "--out", str(out)])
    d = json.loads(out.read_text())
    assert d["tiny"] and d["backend"] == "cpu" and not d["skipped"]
    (c,), (m,) = d["curves"], d["mc"]
    assert "error" not in c and "error" not in m, (c, m)
    assert c["n"] == 64 and c["batch"] == 2 and c["unconverged"] == 0 and c["G_finite"]
    assert c["points_members_per_s"] > 0 and c["warm_s"] < c["first_call_s"]
    assert m["overlaps"] == 0 and len(m["moves_per_s_per_chain"]) == 2
    assert m["moves_per_s_total"] > 0
