"""The user-facing pipeline: ``pykin_grasp.generate`` / ``generate_many`` and ``pykin-grasp grasp``.

References are the stages themselves run alone (``grasp.target_pose``, ``post.refine_hand``) and
the body model's own forward; most tests skip p3 (seconds per motion on these CPUs).
"""

import math
import subprocess
import sys
import warnings

import numpy as np
import pytest
import torch
import trimesh

from pykin_grasp import grasp, objects, post
from pykin_grasp.body import Pose
from pykin_grasp.motion import Motion
from pykin_grasp.pipeline import (
    DEFAULT_LENGTH_RULE,
    GraspRequest,
    LengthFeatures,
    LengthRule,
    Placement,
    STEPS,
    UnreachedGraspWarning,
    generate,
    generate_many,
    length_features,
    load_body,
)
from pykin_grasp.rotations import matrix_to_rotation_6d, yaw_matrix

PLACEMENT = Placement(distance=1.2, direction=0.5, height=0.8, yaw=0.0)
QUICK = ("p1", "p2")


@pytest.fixture(scope="module", autouse=True)
def one_torch_thread():
    """One torch thread while these tests run: on the shared 2-core machines two threads contend
    with the other jobs (p3 took ten times the CPU time with two under load)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def body_model():
    return load_body("anny")


@pytest.fixture(scope="module")
def quick_motion(body_model):
    """mug at PLACEMENT, p1 + p2, the length from the rule (warnings recorded)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        motion = generate("mug", placement=PLACEMENT, body=body_model, steps=QUICK)
    return motion, caught


def _start_X(body_model):
    """The canonical start, built here: standing pose with its root joint above the origin."""
    shape = body_model.default_shape()
    pose = body_model.standing_pose(shape)
    with torch.no_grad():
        root = body_model.forward(pose, shape).joints[0]
    X = pose.to_vector().clone()
    X[:2] -= root[:2]
    return X


def _forward_joints(body_model, X):
    with torch.no_grad():
        return body_model.with_shape(body_model.default_shape()).forward(Pose.from_vector(X, body_model)).joints


def test_generate_library_object_end_to_end(body_model, quick_motion):
    motion, caught = quick_motion
    scene = objects.place_on_table(objects.load("mug"), 1.2, 0.5, 0.8, 0.0, seed=0)
    start = _start_X(body_model)
    target = grasp.target_pose(body_model, scene, shape=body_model.default_shape()[0], init_pose=Pose.from_vector(start, body_model), seed=0)
    target_X = target.pose.to_vector()

    assert isinstance(motion, Motion) and motion.fps == 30.0
    # it starts at the initial pose and ends at the target pose the grasp stage finds alone
    torch.testing.assert_close(motion.X[0], start, atol=1e-5, rtol=0)
    torch.testing.assert_close(motion.target_X, target_X, atol=1e-5, rtol=0)
    torch.testing.assert_close(motion.X[-1], target_X, atol=1e-4, rtol=0)
    # joints are the body model's forward of X (the world frame, not the model's start frame)
    torch.testing.assert_close(motion.joints, _forward_joints(body_model, motion.X), atol=1e-4, rtol=0)
    assert motion.contacts is not None and motion.contacts.shape == (motion.length, 2)
    # the scene travels with the motion
    np.testing.assert_allclose(motion.object.pose, scene.object_pose, atol=1e-6)
    assert motion.object.name == "mug" and motion.object.source == "procedural"
    assert motion.table == scene.table
    info = motion.info
    assert info["object"] == "mug" and info["steps"] == ["p1", "p2"]
    assert info["placement"] == pytest.approx({"distance": 1.2, "direction": 0.5, "height": 0.8, "yaw": 0.0}, abs=1e-6)
    # reached is the grasp stage's verdict, and a best effort is warned about
    assert info["reached"] == target.report.reached
    warned = [w for w in caught if issubclass(w.category, UnreachedGraspWarning)]
    assert bool(warned) == (not target.report.reached)


def test_timings_cover_every_stage(quick_motion):
    motion, _ = quick_motion
    assert set(motion.timings) == {"target", "model", "p1", "p2", "total"}
    assert all(seconds > 0 for seconds in motion.timings.values())
    parts = sum(seconds for stage, seconds in motion.timings.items() if stage != "total")
    # one request: total is the call's wall time, loading and checks included
    assert motion.timings["total"] >= parts


def test_length_rule_picks_the_length(quick_motion):
    motion, _ = quick_motion
    length = motion.info["length"]
    assert length["rule"] == "fitted"
    features = length_features(motion.X[0], motion.target_X)
    assert length["distance_m"] == pytest.approx(features.distance) and length["turn_rad"] == pytest.approx(features.turn)
    assert motion.length == length["frames"] == DEFAULT_LENGTH_RULE.frames(features, 240)
    assert length["fitted_rule"] == DEFAULT_LENGTH_RULE.describe()


def test_forced_length_and_model_cache(body_model, capsys):
    from pykin_grasp.pipeline.generate import _inbetweener

    first = _inbetweener(body_model, "cpu")
    motion = generate("mug", placement=PLACEMENT, body=body_model, steps=(), length=37, progress=True)
    assert "generate" in capsys.readouterr().err  # the tqdm bar over the stages
    assert motion.length == 37 and motion.info["length"]["rule"] == "forced"
    # no post stage: the model's given frames are kept exactly
    torch.testing.assert_close(motion.X[0], _start_X(body_model), atol=1e-6, rtol=0)
    torch.testing.assert_close(motion.X[-1], motion.target_X, atol=1e-6, rtol=0)
    assert set(motion.timings) == {"target", "model", "total"}
    # the loaded model and body are kept for the next call
    assert _inbetweener(body_model, "cpu") is first
    assert load_body("anny") is load_body("anny")
    # a model passed in is the one used: the same motion as the shipped one's
    again = generate("mug", placement=PLACEMENT, body=body_model, steps=(), length=37, model=first)
    torch.testing.assert_close(again.X, motion.X, atol=1e-6, rtol=0)
    with pytest.raises(TypeError, match="model must be"):
        generate("mug", placement=PLACEMENT, body=body_model, model="default")
    from pykin_grasp import body as body_module

    other = _inbetweener(body_module.load("anny"), "cpu")  # a second Anny instance, its own model
    with pytest.raises(ValueError, match="another body model"):
        generate("mug", placement=PLACEMENT, body=body_model, model=other)


def test_length_features_and_rule():
    # a pose translated by (0.6, -0.8) and turned by 2.5 rad: distance 1, turn 2.5
    start = torch.zeros(225)
    start[3:9] = matrix_to_rotation_6d(torch.eye(3, dtype=torch.float64)).float()
    end = start.clone()
    end[:3] = torch.tensor([0.6, -0.8, 0.1])
    end[3:9] = matrix_to_rotation_6d(yaw_matrix(torch.tensor(2.5, dtype=torch.float64))).float()
    features = length_features(start, end)
    assert features.distance == pytest.approx(1.0, abs=1e-6)
    assert features.turn == pytest.approx(2.5, abs=1e-6)
    # a turn past pi is the shorter way round
    end[3:9] = matrix_to_rotation_6d(yaw_matrix(torch.tensor(-2.0 * math.pi + 0.3, dtype=torch.float64))).float()
    assert length_features(start, end).turn == pytest.approx(0.3, abs=1e-6)

    rule = DEFAULT_LENGTH_RULE
    frames = [rule.frames(LengthFeatures(d, 0.5)) for d in np.linspace(0.0, 4.0, 41)]
    assert all(a <= b for a, b in zip(frames, frames[1:])) and frames[-1] > frames[0]
    assert all(rule.minimum <= f <= rule.maximum for f in frames)
    assert rule.frames(LengthFeatures(1.0, 0.0)) < rule.frames(LengthFeatures(1.0, math.pi))
    assert rule.frames(LengthFeatures(100.0, 0.0), max_length=90) == 90
    assert LengthRule(10.0, 20.0, 5.0, minimum=2, maximum=500).frames(LengthFeatures(2.0, 1.0)) == 55
    with pytest.raises(ValueError, match="pose vector"):
        length_features(torch.zeros(5), end)


def test_bad_input_raises_clear_errors(body_model, tmp_path):
    with pytest.raises(ValueError, match="unknown object"):
        generate("no-such-object", placement=PLACEMENT, body=body_model)
    garbage = tmp_path / "garbage.ply"
    garbage.write_bytes(b"this is not a mesh\x00\x01")
    with pytest.raises(ValueError, match="garbage"):
        generate(garbage, placement=PLACEMENT, body=body_model)
    sheet = tmp_path / "sheet.ply"
    trimesh.Trimesh([[0, 0, 0], [0.1, 0, 0], [0.1, 0.1, 0], [0, 0.1, 0]], [[0, 1, 2], [0, 2, 3]], process=False).export(sheet)
    with pytest.raises(ValueError):
        generate(sheet, placement=PLACEMENT, body=body_model)
    scene = objects.place_on_table(objects.load("mug"), 1.2, 0.5, 0.8, 0.0)
    with pytest.raises(ValueError, match="not both"):
        generate("mug", placement=PLACEMENT, scene=scene, body=body_model)
    with pytest.raises(ValueError, match="not the scene's object"):
        generate("bottle", scene=scene, body=body_model)
    nan_pose = Pose.from_vector(_start_X(body_model), body_model)
    nan_pose = Pose(nan_pose.transl * float("nan"), nan_pose.root_orient, nan_pose.body_pose, nan_pose.hand_pose)
    with pytest.raises(ValueError, match="NaN"):
        generate("mug", placement=PLACEMENT, body=body_model, init_pose=nan_pose)
    with pytest.raises(TypeError, match="init_pose"):
        generate("mug", placement=PLACEMENT, body=body_model, init_pose=_start_X(body_model))
    for length in (1, 241):
        with pytest.raises(ValueError, match=r"length must lie in \[2, 240\]"):
            generate("mug", placement=PLACEMENT, body=body_model, length=length)
    with pytest.raises(ValueError, match="p3 refines"):
        generate("mug", placement=PLACEMENT, body=body_model, length=10)
    with pytest.raises(ValueError, match="unknown post-processing stage"):
        generate("mug", placement=PLACEMENT, body=body_model, steps=("p4",))
    with pytest.raises(TypeError, match="steps"):
        generate("mug", placement=PLACEMENT, body=body_model, steps="p1")
    with pytest.raises(ValueError, match="unknown body model"):
        generate("mug", placement=PLACEMENT, body="mannequin")
    with pytest.raises(TypeError, match="object must be"):
        generate(3.5, placement=PLACEMENT, body=body_model)
    with pytest.raises(ValueError, match="finite"):
        Placement(distance=float("nan"))
    with pytest.raises(ValueError, match="shape"):
        generate("mug", placement=PLACEMENT, body=body_model, shape=torch.zeros(3))
    # out of reach: the target pose stage's own error (an arm above the head)
    with pytest.raises(ValueError, match="reach"):
        generate("mug", placement=Placement(1.2, 0.0, 3.0, 0.0), body=body_model, steps=())
    # a request list names the request at fault, before any stage runs
    with pytest.raises(ValueError, match="request 1: unknown object"):
        generate_many([GraspRequest("mug", PLACEMENT), GraspRequest("nope", PLACEMENT)], body=body_model)


def test_generate_many_equals_generate(body_model):
    requests = [
        GraspRequest("bottle", Placement(1.0, -0.4, 0.9, 1.0), length=40, seed=1),
        GraspRequest("mug", Placement(1.4, 0.2, 0.7, -0.5), seed=2),  # the rule's length: padded differently
    ]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UnreachedGraspWarning)
        batched = generate_many(requests, body=body_model, steps=QUICK)
        alone = [
            generate(r.object, placement=r.placement, body=body_model, length=r.length, seed=r.seed, steps=QUICK) for r in requests
        ]
        # p3, which generate_many runs batched over its motions (post.refine_hands), gives each
        # what refine_hand gives it alone. (Not compared with generate's: p3's discrete choices,
        # the queries' bands and the palm clearance's rounds, take the ~1e-5 differences of the
        # batched target poses and forward up to 6e-3-9e-3 in X, measured so on main before p3 was
        # batched.)
        finished = generate_many(requests, body=body_model, steps=STEPS)
    for done, many in zip(finished, batched):
        one = post.refine_hand(post.clear_scene(many, body=body_model), body=body_model)
        torch.testing.assert_close(done.X, one.X, atol=1e-5, rtol=0)
        torch.testing.assert_close(done.joints, one.joints, atol=1e-5, rtol=0)
        assert set(done.timings) == {"target", "model", "p1", "p2", "clear", "p3", "total"}
    assert batched[0].length == 40 and batched[1].length != 40
    for many, one in zip(batched, alone):
        assert many.length == one.length
        # (p2's steps from pin to pin take the batched target poses' ~1e-5 differences to a few
        # 1e-4 in X where a swing's blend and its replacement step lie close: measured 2.6e-4)
        torch.testing.assert_close(many.X, one.X, atol=5e-4, rtol=0)
        torch.testing.assert_close(many.joints, one.joints, atol=5e-4, rtol=0)
        torch.testing.assert_close(many.contacts, one.contacts, atol=1e-4, rtol=0)
        assert many.object == one.object and many.info["placement"] == pytest.approx(one.info["placement"])
        assert set(many.timings) == {"target", "model", "p1", "p2", "total"}
        assert many.timings["total"] == pytest.approx(sum(v for k, v in many.timings.items() if k != "total"))


def test_the_model_runs_on_cuda_when_present(body_model):
    """device="cuda" puts the in-betweening network on the GPU; the target pose and p1-p3 stay
    on the CPU (the compiled core), so the whole pipeline runs and gives the CPU's motion up to
    the GPU's float differences (which p3's discrete choices can grow to ~1e-2)."""
    if not torch.cuda.is_available():
        pytest.skip("no CUDA device here")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UnreachedGraspWarning)
        on_gpu = generate("mug", placement=PLACEMENT, body=body_model, length=40, steps=STEPS, device="cuda")
        on_cpu = generate("mug", placement=PLACEMENT, body=body_model, length=40, steps=STEPS)
    assert on_gpu.X.device.type == "cpu" and on_gpu.info["device"] == "cuda"
    assert torch.isfinite(on_gpu.X).all() and on_gpu.length == on_cpu.length == 40
    torch.testing.assert_close(on_gpu.X, on_cpu.X, atol=2e-2, rtol=0)


def test_initial_pose_away_from_the_origin(body_model):
    """A start elsewhere in the world: the model runs in the start frame, the motion comes back."""
    from pykin_grasp.data.procedural import turn_pose

    shape = body_model.default_shape()
    with torch.no_grad():
        root_rest = body_model.forward(body_model.rest_pose(), shape).joints[0].double().numpy()
    moved = turn_pose(Pose.from_vector(_start_X(body_model), body_model), 1.3, np.array([0.3, -0.2, 0.0]), root_rest)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UnreachedGraspWarning)
        motion = generate("mug", placement=PLACEMENT, body=body_model, init_pose=moved, steps=(), length=45)
    torch.testing.assert_close(motion.X[0], moved.to_vector(), atol=1e-5, rtol=0)
    torch.testing.assert_close(motion.X[-1], motion.target_X, atol=1e-5, rtol=0)
    torch.testing.assert_close(motion.joints, _forward_joints(body_model, motion.X), atol=1e-4, rtol=0)
    # in between, the root travels from the start towards the stance, not from the origin
    assert float(torch.linalg.vector_norm(motion.joints[1, 0, :2] - motion.joints[0, 0, :2])) < 0.1


def test_the_full_steps_are_clear_then_p3_of_the_quick_motion(body_model, quick_motion):
    from pykin_grasp import post

    motion, _ = quick_motion
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UnreachedGraspWarning)
        full = generate("mug", placement=PLACEMENT, body=body_model)
    assert full.info["steps"] == ["p1", "p2", "clear", "p3"] and full.timings["p3"] > 0
    reference = post.refine_hand(post.clear_scene(motion, body=body_model), objects.load("mug"), body=body_model)
    torch.testing.assert_close(full.X, reference.X, atol=1e-4, rtol=0)
    torch.testing.assert_close(full.X[0], motion.X[0], atol=1e-6, rtol=0)


def test_grasp_command_writes_and_measures(body_model, tmp_path, capsys):
    from pykin_grasp import cli
    from pykin_grasp.metrics import end_mjd, skating

    mesh_file = tmp_path / "my_mug.ply"
    objects.load("mug").mesh.export(mesh_file)
    out = tmp_path / "out"
    argv = ["grasp", "--object", str(mesh_file), "--distance", "1.2", "--direction", str(math.degrees(0.5)), "--height", "0.8",
            "--yaw", "0", "--steps", "p1,p2", "--out", str(out), "--export", "npz,glb,bvh,html"]  # fmt: skip
    assert cli.main(argv) == 0
    printed = capsys.readouterr().out
    motion = Motion.load(out / "motion.npz")
    # every export is there and reads back as its format (the formats' own tests check contents)
    with np.load(out / "motion_anny.npz") as exported:
        np.testing.assert_allclose(exported["joints"], motion.joints.numpy(), atol=1e-6)
    import pygltflib

    assert len(pygltflib.GLTF2().load(str(out / "motion.glb")).animations) == 1
    assert (out / "motion.bvh").read_text().startswith("HIERARCHY")
    assert "pykinViewer" in (out / "viewer" / "index.html").read_text()
    assert motion.object.source == "file" and motion.object.name == "my_mug"
    assert motion.info["steps"] == ["p1", "p2"]
    for label in ("stage timings", "target", "model", "p1", "p2", "END-MJD body", "SKATING", "V1 / V5 / V10", "fingertip"):
        assert label in printed
    # the printed figures are the metrics of the written motion
    joints = _forward_joints(body_model, motion.X).double().numpy()
    target = _forward_joints(body_model, motion.target_X[None])[0].double().numpy()
    mjd = end_mjd(joints[-1:], target[None], body_model.body_joints, body_model.hand_joints)
    assert f"END-MJD body {mjd.body_mm:.2f} mm, hand {mjd.hand_mm:.2f} mm" in printed
    assert f"SKATING {skating(joints[:, list(body_model.feet)], fps=30).speed_cm_s:.2f} cm/s" in printed


def test_grasp_command_refuses_bad_input_without_writing(tmp_path, capsys):
    from pykin_grasp import cli

    out = tmp_path / "out"
    assert cli.main(["grasp", "--object", "mug", "--out", str(out), "--export", "npz,fbx"]) == 2
    assert "unknown export format(s) ['fbx']: expected a comma list of ['bvh', 'glb', 'html', 'mp4', 'npz', 'png']" in capsys.readouterr().err
    assert cli.main(["grasp", "--object", "mug", "--distance", "1.2", "--height", "3.0", "--steps", "none", "--out", str(out)]) == 2
    assert "reach" in capsys.readouterr().err
    # SMPL-X: its files are the user's; without them (or without a model for it), a clear refusal
    assert cli.main(["grasp", "--object", "mug", "--body", "smplx", "--steps", "none", "--out", str(out)]) == 2
    assert "smpl" in capsys.readouterr().err.lower()
    assert not (out / "motion.npz").exists()


def test_import_stays_light():
    code = "import sys, pykin_grasp; assert 'torch' not in sys.modules; assert callable(pykin_grasp.generate); print('ok')"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0 and "ok" in result.stdout, result.stderr
