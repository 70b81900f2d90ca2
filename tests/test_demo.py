"""The main job (``pykin-grasp demo``) runs end to end and writes what it says it writes."""

import json

import pytest

from pykin_grasp import cli
from pykin_grasp.demo import run_demo


def test_demo_writes_dataset_report_and_picture(tmp_path, anny_body):
    result = run_demo(tmp_path / "demo", n=2, starts_per_target=2, progress=False)
    report = json.loads(result.report_json.read_text())
    rows = {row["method"]: row for row in report["table"]}
    assert set(rows) == {"data", "interp", "interp+smooth", "model", "model+p1", "model+p1+p2"}
    # The data ends on its own target pose; the naive in-betweens and the model (which keeps the
    # given frames) end on it by construction, and p1 keeps the ends.
    for name in ("data", "interp", "interp+smooth", "model", "model+p1"):
        assert rows[name]["end_mjd_body_mm"] == pytest.approx(0.0, abs=1e-3)
    # Planted feet: the data barely skates; the lerp+slerp in-between glides the feet.
    assert rows["data"]["skating_cm_s"] < rows["interp"]["skating_cm_s"]
    assert result.picture.stat().st_size > 10_000 and result.picture.read_bytes()[:4] == b"\x89PNG"
    assert "END-MJD" in result.report_markdown.read_text()
    # A second run reuses the finished dataset instead of refusing the non-empty folder.
    again = run_demo(tmp_path / "demo", n=2, starts_per_target=2, progress=False)
    assert json.loads(again.report_json.read_text())["table"][0]["method"] == "data"


def test_demo_refuses_bad_counts(tmp_path, capsys):
    assert cli.main(["demo", "--out", str(tmp_path), "--n", "0", "--no-progress"]) == 2
    assert "n must be >= 1" in capsys.readouterr().err
