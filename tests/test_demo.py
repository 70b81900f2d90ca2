"""The main job (``pykin-grasp demo``) runs end to end and writes what it says it writes."""

import json

import pytest

from pathlib import Path

from pykin_grasp import cli, objects
from pykin_grasp.demo import DEMO_GRASPS, run_demo
from pykin_grasp.motion import Motion


def test_demo_writes_dataset_report_grasps_and_pictures(tmp_path, anny_body):
    # One generated grasp, from the mesh file the demo writes (the repaired two-part mug).
    result = run_demo(tmp_path / "demo", n=2, starts_per_target=2, progress=False, grasps=DEMO_GRASPS[-1:])
    report = json.loads(result.report_json.read_text())
    rows = {row["method"]: row for row in report["table"]}
    assert set(rows) == {"data", "interp", "interp+smooth", "model", "model+p1", "model+p1+p2", "model+p1+p2+p3"}
    # The data ends on its own target pose; the naive in-betweens and the model (which keeps the
    # given frames) end on it by construction, and p1 keeps the ends.
    for name in ("data", "interp", "interp+smooth", "model", "model+p1"):
        assert rows[name]["end_mjd_body_mm"] == pytest.approx(0.0, abs=1e-3)
    # Planted feet: the data barely skates; the lerp+slerp in-between glides the feet.
    assert rows["data"]["skating_cm_s"] < rows["interp"]["skating_cm_s"]
    assert result.picture.stat().st_size > 10_000 and result.picture.read_bytes()[:4] == b"\x89PNG"
    assert "END-MJD" in result.report_markdown.read_text()
    # Table I's scene column: the share of frames with a body part deeper than 5 mm in any solid of
    # the furniture, and the worst depth; the report says so
    assert "scene coll. >5 mm frames / depth (cm)" in result.report_markdown.read_text()
    assert "5 mm" in report["settings"]["scene_collision"]
    assert all(0.0 <= row["table_collision_share"] <= 1.0 for row in rows.values())
    # The generated grasp: its motion, exports, viewer, video and strip, from a repaired file.
    (label, motion), = result.motions.items()
    assert motion.object.source == "file" and Path(motion.object.mesh_path) == result.mesh_file.resolve()
    assert objects.load(result.mesh_file).repair is not None  # the two parts became one solid
    assert motion.info["steps"] == ["p1", "p2", "clear", "p3"] and motion.timings["p3"] > 0
    written = result.exports[label]
    assert set(written) == {"motion", "npz", "glb", "bvh"} and all(path.stat().st_size > 1000 for path in written.values())
    assert Motion.load(written["motion"]).length == motion.length
    # the GLB's furniture: a table on legs, a node per solid
    import pygltflib

    nodes = [node.name for node in pygltflib.GLTF2().load(str(written["glb"])).nodes if node.name.startswith("table_")]
    assert motion.table.kind == "table" and nodes == ["table_top", "table_leg_1", "table_leg_2", "table_leg_3", "table_leg_4"]
    assert "pykinViewer" in result.viewer.read_text()
    assert result.video.stat().st_size > 1000 and result.strip.read_bytes()[:4] == b"\x89PNG"
    # A second run reuses the finished dataset instead of refusing the non-empty folder.
    again = run_demo(tmp_path / "demo", n=2, starts_per_target=2, progress=False, grasps=())
    assert json.loads(again.report_json.read_text())["table"][0]["method"] == "data"


def test_demo_refuses_bad_counts(tmp_path, capsys):
    assert cli.main(["demo", "--out", str(tmp_path), "--n", "0", "--no-progress"]) == 2
    assert "n must be >= 1" in capsys.readouterr().err
