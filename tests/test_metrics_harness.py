"""The evaluation harness on hand-made sequences of the Anny body: built-in methods, Table I
columns, object placement, output formats, bad input."""

import json

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation, Slerp

from pykin_grasp import metrics
from pykin_grasp.metrics import harness
from pykin_grasp.motion import BodyRef, MethodContext, Motion, get_method

FPS = 30.0


def rotation_6d(matrices):
    from pykin_grasp.body import matrix_to_rotation_6d

    return matrix_to_rotation_6d(torch.as_tensor(matrices, dtype=torch.float32))


@pytest.fixture(scope="module")
def walk(anny_body):
    """A character gliding forwards at 1 m/s in its standing pose for 20 frames (feet sliding),
    whose target bends the right elbow and turns the root 40 degrees."""
    bm = anny_body
    shape = bm.default_shape().reshape(-1)  # (S,), as a dataset item holds it
    standing = bm.standing_pose(shape).to_vector()
    frames = 20
    X = standing.repeat(frames, 1).clone()
    X[:, 0] += torch.arange(frames, dtype=X.dtype) / FPS  # 1 m/s along x
    target = X[-1].clone()
    elbow = bm.arm_chain[1]  # joint index == body slot (root is slot 0)
    elbow_at = 9 + 6 * (elbow - 1)
    bend = Rotation.from_euler("y", -70, degrees=True).as_matrix()
    from pykin_grasp.body import rotation_6d_to_matrix

    current = rotation_6d_to_matrix(standing[elbow_at : elbow_at + 6]).double().numpy()
    target[elbow_at : elbow_at + 6] = rotation_6d(bend @ current)
    target[3:9] = rotation_6d(Rotation.from_euler("z", 40, degrees=True).as_matrix())
    return bm, shape, X, target


def item_of(X, target, shape, object_name="box", object_pose=None):
    return {
        "X": X,
        "target_X": target,
        "shape": shape,
        "joints": torch.zeros(len(X), 42, 3),
        "body_backend": "anny",
        "object_name": object_name,
        "object_pose": np.eye(4) if object_pose is None else object_pose,
        "table": np.full(10, np.nan),
        "length": len(X),
    }


def test_interp_runs_from_the_initial_to_the_target_pose_by_slerp(walk):
    bm, shape, X, target = walk
    result = get_method("interp")(X[0], target, None_scene(bm, shape), 11)
    assert isinstance(result, Motion) and set(result.timings) == {"interp"}
    motion = result.X
    assert motion.shape == (11, X.shape[1])
    # the Motion's joints are the body model's forward of its pose vectors
    from pykin_grasp.body import Pose as _Pose

    with torch.no_grad():
        np.testing.assert_allclose(result.joints, bm.forward(_Pose.from_vector(motion, bm), shape).joints, atol=1e-5)
    from pykin_grasp.body import Pose

    start, end, mid = (Pose.from_vector(v, bm).rotation_matrices().double().numpy() for v in (X[0], target, motion[5]))
    # an independent slerp (scipy) of every joint rotation at the midpoint
    for r in range(start.shape[0]):
        reference = Slerp([0, 1], Rotation.from_matrix(np.stack([start[r], end[r]])))([0.5]).as_matrix()[0]
        np.testing.assert_allclose(mid[r], reference, atol=1e-5)
    np.testing.assert_allclose(motion[0, :3], X[0, :3], atol=1e-6)
    np.testing.assert_allclose(motion[5, :3], (X[0, :3] + target[:3]) / 2, atol=1e-6)
    np.testing.assert_allclose(motion[-1], target, atol=1e-5)


def test_interp_smooth_starts_and_stops_at_rest(walk):
    bm, shape, X, target = walk
    plain = get_method("interp")(X[0], target, None_scene(bm, shape), 30).X
    eased = get_method("interp+smooth")(X[0], target, None_scene(bm, shape), 30).X
    first_plain = (plain[1] - plain[0]).abs().max()
    first_eased = (eased[1] - eased[0]).abs().max()
    last_eased = (eased[-1] - eased[-2]).abs().max()
    # smoothstep moves 3h^2 - 2h^3 in the first step h = 1/29, about a tenth of the linear step
    assert first_eased < 0.15 * first_plain and last_eased < 0.15 * first_plain
    np.testing.assert_allclose(eased[-1], target, atol=1e-5)


def None_scene(bm, shape):
    return MethodContext(bm, BodyRef("anny", shape), bm.with_shape(shape))


def test_table_one_columns_on_hand_made_sequences(walk):
    bm, shape, X, target = walk
    items = [item_of(X, target, shape), item_of(X[:15], target, shape)]
    report = harness.evaluate(items, ["data", "interp", "interp+smooth"], bm, object_for=lambda ref: None, progress=False)
    rows = {row.method: row for row in report.rows}
    # the data glides at 1 m/s: both feet slide, SKATING = 100 cm/s
    assert rows["data"].skating_cm_s == pytest.approx(100.0, rel=1e-3)
    # the reference against itself
    assert rows["data"].pskl_gen_data == pytest.approx(0.0, abs=1e-9)
    assert rows["data"].pskl_data_gen == pytest.approx(0.0, abs=1e-9)
    assert rows["data"].pskl_frames == 15  # the sequences are cropped to the shortest
    assert set(rows["interp"].stage_s) == {"interp"} and rows["interp"].time_s == pytest.approx(rows["interp"].stage_s["interp"])
    # interpolation ends on the target; the data does not (its last frame lacks the elbow bend)
    assert rows["interp"].end_mjd_body_mm < 0.05 and rows["interp+smooth"].end_mjd_body_mm < 0.05
    from pykin_grasp.body import Pose

    with torch.no_grad():
        last = bm.forward(Pose.from_vector(X[-1], bm), shape).joints.double().numpy()
        goal = bm.forward(Pose.from_vector(target, bm), shape).joints.double().numpy()
    expected = metrics.end_mjd(last[None], goal[None], bm.body_joints, bm.hand_joints)
    assert report.per_sequence["data"][0].end_mjd_body_mm == pytest.approx(expected.body_mm, rel=1e-6)
    assert rows["interp"].pskl_gen_data > 0 and rows["interp"].pskl_gen_data != rows["interp"].pskl_data_gen
    # a rigidly posed glide keeps bone lengths; interpolated poses of one skeleton do too
    assert rows["data"].bone_drift_mean_mm < 1e-3 and rows["interp"].bone_drift_mean_mm < 1e-3
    assert all(row.time_s >= 0 and row.device.startswith("CPU") for row in report.rows)
    assert np.isnan(rows["data"].v10_cm3)  # no object given

    text, markdown = str(report), report.to_markdown()
    for title in ("END-MJD body (mm)", "END-MJD rhand (mm)", "PSKL-J (gen, data)", "PSKL-J (data, gen)", "V1 (cm3)", "V5 (cm3)", "V10 (cm3)", "SKATING (cm/s)", "TIME (s)"):
        assert title in text and title in markdown
    assert markdown.splitlines()[0].startswith("| Method |") and "interp+smooth" in markdown
    as_json = json.loads(json.dumps(report.to_json(), default=harness._json_default))
    assert as_json["table"][0]["method"] == "data" and len(as_json["per_sequence"]["interp"]) == 2


def test_inter_volume_of_an_object_placed_at_the_hand(walk):
    """The harness measures the hand in the object's frame; the exact volume must equal the one
    of the same object moved into the world instead."""
    import trimesh

    from pykin_grasp import geometry, objects
    from pykin_grasp.body import Pose

    bm, shape, X, target = walk
    with torch.no_grad():
        hand = bm.forward(Pose.from_vector(X[-1], bm), shape).hand_vertices.double().numpy()
    box = objects.from_trimesh(trimesh.creation.box(extents=[0.06, 0.06, 0.06]), name="box")
    pose = np.eye(4)
    pose[:3, :3] = Rotation.from_euler("xyz", [10, 20, 30], degrees=True).as_matrix()
    pose[:3, 3] = hand.mean(axis=0) - pose[:3, :3] @ box.mesh.centroid
    report = harness.evaluate([item_of(X, X[-1], shape, "box", pose)], "data", bm, object_for=lambda ref: box, progress=False)
    result = report.per_sequence["data"][0]
    world_box = box.mesh.copy().apply_transform(pose)
    direct = metrics.inter_volume(hand[None], bm.hand_faces.numpy(), geometry.Mesh(world_box.vertices, world_box.faces))
    assert result.exact_v1_cm3 > 5.0
    assert result.exact_v1_cm3 == pytest.approx(direct.exact_v1_cm3, rel=1e-3)
    assert result.v1_cm3 == pytest.approx(direct.exact_v1_cm3, rel=0.25)
    assert result.v1_cm3 <= result.v5_cm3 <= result.v10_cm3
    assert len(result.fingertip_distance_mm) == 5


def test_custom_methods_plug_in_and_bad_output_is_caught(walk):
    bm, shape, X, target = walk
    items = [item_of(X, target, shape)]

    def hold_still(initial_X, target_X, scene, length):
        return initial_X.repeat(length, 1)

    report = harness.evaluate(items, hold_still, bm, object_for=lambda ref: None, progress=False)
    assert report.rows[0].method == "hold_still" and report.rows[0].skating_cm_s == 0.0
    with pytest.raises(ValueError, match="must return"):
        harness.evaluate(items, lambda a, b, s, n: a[None, :5].repeat(n, 1), bm, object_for=lambda ref: None, progress=False)
    with pytest.raises(ValueError, match="NaN"):
        harness.evaluate(items, lambda a, b, s, n: a.repeat(n, 1) * float("nan"), bm, object_for=lambda ref: None, progress=False)
    with pytest.raises(ValueError, match="unknown method"):
        harness.evaluate(items, "no-such-method", bm, progress=False)
    with pytest.raises(ValueError, match="needs"):
        harness.evaluate([{"X": X}], "interp", bm, progress=False)
    with pytest.raises(ValueError, match=r"at least 2 frames"):
        harness.evaluate([item_of(X[:1], target, shape)], "interp", bm, object_for=lambda ref: None, progress=False)
    with pytest.raises(ValueError, match="at least one sequence"):
        harness.evaluate([], "interp", bm, progress=False)


def test_evaluate_command_on_a_dataset_written_in_the_project_format(walk, tmp_path, capsys):
    from pykin_grasp import cli, data
    from pykin_grasp.body import Pose

    bm, shape, X, target = walk
    with torch.no_grad():
        joints = bm.forward(Pose.from_vector(X, bm), shape).joints
    bone_lengths = bm.bone_lengths(shape)[0]
    mug_pose = np.eye(4)
    mug_pose[:3, 3] = joints[-1, bm.arm_chain[2]].numpy() + [0.02, 0.0, 0.0]  # the mug at the wrist
    sequences = []
    for k, (split, frames) in enumerate((("test", 20), ("test", 16), ("train", 20))):
        sequences.append(
            {
                "X": X[:frames].numpy(),
                "joints": joints[:frames].numpy(),
                "contacts": np.ones((frames, 2), np.float32),
                "bone_lengths": bone_lengths.numpy(),
                "shape": shape.numpy(),
                "body_backend": "anny",
                "body_gender": "neutral",
                "object_name": "mug",
                "object_source": "procedural",
                "object_seed": 0,
                "object_mesh": "",
                "object_pose": mug_pose.astype(np.float32),
                "table": np.full(10, np.nan, np.float32),  # no table, as dataset format 3 stores it
                "target_X": target.numpy(),
                "seed": k,
                "length": frames,
                "split": split,
            }
        )
    data.write_dataset(tmp_path / "dataset", sequences)
    out = tmp_path / "report.json"
    code = cli.main(["evaluate", "--data", str(tmp_path / "dataset"), "--split", "test", "--method", "data,interp", "--out", str(out), "--no-progress"])
    assert code == 0
    printed = capsys.readouterr().out
    assert "END-MJD body (mm)" in printed and "interp" in printed
    report = json.loads(out.read_text())
    assert [row["method"] for row in report["table"]] == ["data", "interp"]
    assert report["settings"]["split"] == "test" and report["settings"]["sequences"] == 2
    assert report["table"][0]["skating_cm_s"] == pytest.approx(100.0, rel=1e-3)
    assert report["table"][0]["pskl_gen_data"] == pytest.approx(0.0, abs=1e-9)
    assert out.with_suffix(".md").read_text().startswith("| Method |")
    # the mug was loaded from the library and placed by object_pose: volumes were measured
    assert report["table"][0]["v10_cm3"] >= report["table"][0]["v1_cm3"] >= 0.0
    assert report["table"][0]["exact_v10_cm3"] >= 0.0
    with pytest.raises(SystemExit, match="unknown method"):
        cli.main(["evaluate", "--data", str(tmp_path / "dataset"), "--method", "nope"])
    with pytest.raises(SystemExit, match="no index.json"):
        cli.main(["evaluate", "--data", str(tmp_path / "missing")])


def test_each_sequence_is_measured_against_its_own_object_mesh(walk, tmp_path):
    """A GRAB-style sequence whose object is called "mug" but is a box from a file must be
    measured against that box, never against the procedural library's mug."""
    import trimesh

    from pykin_grasp import geometry, objects
    from pykin_grasp.body import Pose

    bm, shape, X, target = walk
    with torch.no_grad():
        hand = bm.forward(Pose.from_vector(X[-1], bm), shape).hand_vertices.double().numpy()
    box_path = tmp_path / "mug.ply"
    trimesh.creation.box(extents=[0.07, 0.07, 0.07]).export(box_path)
    box = objects.load(box_path)
    pose = np.eye(4)
    pose[:3, 3] = hand.mean(axis=0) - box.mesh.centroid
    item = item_of(X, X[-1], shape, "mug", pose) | {"object_source": "grab", "object_mesh": str(box_path)}
    report = harness.evaluate([item], "data", bm, progress=False, exact=True)
    world_box = box.mesh.copy().apply_transform(pose)
    direct = metrics.inter_volume(hand[None], bm.hand_faces.numpy(), geometry.Mesh(world_box.vertices, world_box.faces))
    result = report.per_sequence["data"][0]
    assert result.exact_v1_cm3 == pytest.approx(direct.exact_v1_cm3, rel=1e-3) and result.exact_v1_cm3 > 1.0
    mug = objects.load("mug")
    world_mug = mug.mesh.copy().apply_transform(pose)
    library = metrics.inter_volume(hand[None], bm.hand_faces.numpy(), geometry.Mesh(world_mug.vertices, world_mug.faces))
    assert abs(library.exact_v1_cm3 - direct.exact_v1_cm3) > 0.5  # the two meshes really differ here
    # a moved mesh file is found through objects_dir, and a missing one is a clear error
    moved = tmp_path / "moved"
    moved.mkdir()
    box_path.rename(moved / "mug.ply")
    again = harness.evaluate([item], "data", bm, progress=False, objects_dir=moved, exact=True)
    assert again.per_sequence["data"][0].exact_v1_cm3 == pytest.approx(result.exact_v1_cm3, rel=1e-6)
    with pytest.raises(ValueError, match="--objects"):
        harness.evaluate([item], "data", bm, progress=False)


def test_pskl_crops_unequal_lengths_to_their_last_frames():
    rng = np.random.default_rng(0)
    long = rng.normal(size=(30, 4, 3))
    short = rng.normal(size=(12, 4, 3))
    reference = [rng.normal(size=(20, 4, 3)), rng.normal(size=(25, 4, 3))]
    cropped = metrics.pskl_j([long, short], reference)
    by_hand = metrics.pskl_j([long[-12:], short], [r[-12:] for r in reference])
    assert cropped.frames == 12
    assert cropped.generated_to_reference == pytest.approx(by_hand.generated_to_reference, rel=1e-12)
    assert cropped.reference_to_generated == pytest.approx(by_hand.reference_to_generated, rel=1e-12)
    first = metrics.pskl_j([long[:12], short], [r[:12] for r in reference])
    assert first.generated_to_reference != pytest.approx(cropped.generated_to_reference, rel=1e-6)
