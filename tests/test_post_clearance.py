"""The scene-clearance stage ("clear") on procedural walks with furniture moved into their path;
every check poses the FULL mesh by the body model's own forward and measures all its vertices
against the furniture's solids (``Table.signed_distance``, checked against python-fcl here)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from post_motions import forward_joints, walk_motion

from pykin_grasp import objects, post
from pykin_grasp.body import Pose
from pykin_grasp.data import procedural
from pykin_grasp.pipeline.generate import _check_steps
from pykin_grasp.post import methods

FEET = [10, 11]  # body.model ROLES: left_foot, right_foot
LIMIT_M = 0.005  # the collision metric's threshold


@pytest.fixture(scope="module")
def walk(anny_body):
    character = procedural.character_of(anny_body, anny_body.random_shapes(1, seed=7)[0])
    return walk_motion(anny_body, character, 1.4, 0.3, 3)


def furniture_in_path(walk, kind, height, back, across):
    """A 0.8 x 0.6 m piece of furniture beside the walk's end, ``back`` m back along the walk
    from the last pelvis position and ``across`` m to its side (its long side along the walk)."""
    joints = walk.joints.double().numpy()
    heading = joints[-1, 0, :2] - joints[0, 0, :2]
    heading /= np.linalg.norm(heading)
    side = np.array([-heading[1], heading[0]])
    centre = joints[-1, 0, :2] - back * heading + across * side
    yaw = float(np.arctan2(heading[1], heading[0])) + np.pi
    return objects.Table(height=height, size=(0.8, 0.6), center=tuple(centre), yaw=yaw, kind=kind, top_thickness=0.04)


def mesh_depths(body_model, motion) -> np.ndarray:
    """(T,) the deepest of ALL body vertices in any solid per frame (m, 0 where clear)."""
    with torch.no_grad():
        pose = Pose.from_vector(motion.X.double(), body_model.double())
        vertices = body_model.forward(pose, motion.body.shape_tensor(torch.float64), vertices=True).vertices.numpy()
    body_model.float()
    return np.maximum(-motion.table.signed_distance(vertices).min(axis=1), 0.0), vertices


def foot_accelerations(joints, fps) -> np.ndarray:
    feet = joints[:, FEET]
    return np.linalg.norm(feet[2:] - 2 * feet[1:-1] + feet[:-2], axis=-1) * fps**2


PLACEMENTS = {
    # the thighs and the swinging arm pass through a table's corner: the root steps aside
    "table": ("table", 0.75, 0.0, -0.55),
    # the left arm sweeps through a counter beside the walk: the arm moves out
    "counter": ("counter", 0.9, 0.3, 0.7),
    # the left hand passes through a shelf board: the arm lifts over it
    "shelf": ("shelf", 1.1, 0.15, 0.7),
}


@pytest.mark.parametrize("name", sorted(PLACEMENTS))
def test_a_walk_into_furniture_comes_out_clear(anny_body, walk, name):
    kind, height, back, across = PLACEMENTS[name]
    motion = walk.replace(table=furniture_in_path(walk, kind, height, back, across))
    before, _ = mesh_depths(anny_body, motion)
    assert before.max() > 2 * LIMIT_M and before[-1] == 0.0  # it does walk into it; its end is clear
    cleared, report = post.clear_scene_with_report(motion, body=anny_body)
    after, vertices = mesh_depths(anny_body, cleared)
    assert after.max() <= LIMIT_M, f"frames {np.flatnonzero(after > LIMIT_M)} still {after.max():.4f} m deep"
    assert report.frames_in_solids > 0 and report.frames_left_in_solids == 0 and "clear" in cleared.timings
    # the deepest frame against python-fcl: the posed mesh against each solid, no contact deeper than the limit
    import fcl

    frame = int(np.argmax(before))
    mesh = fcl.BVHModel()
    faces = anny_body.faces.numpy().astype(np.int32)
    mesh.beginModel(len(vertices[frame]), len(faces))
    mesh.addSubModel(vertices[frame].astype(np.float64), faces)
    mesh.endModel()
    request = fcl.CollisionRequest(num_max_contacts=64, enable_contact=True)
    for box in motion.table.solids():
        result = fcl.CollisionResult()
        fcl.collide(fcl.CollisionObject(mesh, fcl.Transform()), fcl.CollisionObject(fcl.Box(*(2 * np.asarray(box.half))), fcl.Transform(box.transform()[:3, :3], box.transform()[:3, 3])), request, result)
        assert all(abs(c.penetration_depth) <= LIMIT_M + 1e-3 for c in result.contacts)
    # the grasp frame exactly as it was; the joints are the body model's forward of the new X
    assert torch.equal(cleared.X[-1], motion.X[-1]) and torch.equal(cleared.joints[-1], motion.joints[-1])
    joints = forward_joints(anny_body, cleared)
    np.testing.assert_allclose(cleared.joints.numpy(), joints, atol=2e-4)
    # planted feet stay where they were; no foot pops
    old_joints = forward_joints(anny_body, motion)
    planted = motion.contacts.numpy() > 0.5
    for side, foot in enumerate(FEET):
        shift = np.linalg.norm(joints[planted[:, side], foot] - old_joints[planted[:, side], foot], axis=-1)
        assert shift.max(initial=0.0) < 2e-3, f"a planted foot moved {shift.max():.4f} m"
    assert foot_accelerations(joints, motion.fps).max() <= max(60.0, foot_accelerations(old_joints, motion.fps).max())
    # only the root and the joints the stage may move changed
    allowed = {3, 1, 4, 2, 5, 16, 18, 17, 19}  # spine1, hips, knees, shoulders, elbows
    changed = {slot for slot in range(37) if not torch.equal(cleared.X[:, 3 + 6 * slot : 9 + 6 * slot], motion.X[:, 3 + 6 * slot : 9 + 6 * slot])}
    assert changed <= allowed


def test_a_clear_motion_and_a_motion_without_furniture_are_returned_as_they_are(anny_body, walk):
    far = walk.replace(table=objects.Table(height=0.75, center=(5.0, 5.0)))
    assert mesh_depths(anny_body, far)[0].max() == 0.0
    kept, report = post.clear_scene_with_report(far, body=anny_body)
    assert torch.equal(kept.X, far.X) and torch.equal(kept.joints, far.joints) and report.frames_in_solids == 0
    bare = post.clear_scene(walk, body=anny_body)
    assert torch.equal(bare.X, walk.X) and bare.table is None and "clear" in bare.timings
    np.testing.assert_array_equal(post.scene_depths(walk, body=anny_body), np.zeros(walk.length))


def test_the_stage_measures_what_the_full_mesh_says(anny_body, walk):
    kind, height, back, across = PLACEMENTS["table"]
    motion = walk.replace(table=furniture_in_path(walk, kind, height, back, across))
    full, _ = mesh_depths(anny_body, motion)
    np.testing.assert_allclose(post.scene_depths(motion, body=anny_body), full, atol=1e-5)


def test_bad_input_is_refused(anny_body, walk):
    with pytest.raises(TypeError, match="Motion"):
        post.clear_scene(walk.X)
    for bad in ({"tolerance_m": -0.001}, {"margin_m": float("nan")}, {"radius": 0}, {"rounds": 1.5}):
        with pytest.raises(ValueError):
            post.clear_scene(walk, body=anny_body, **bad)


def test_clear_is_a_stage_between_p2_and_p3(anny_body, walk):
    assert methods.STAGES == ("p1", "p2", "clear", "p3")
    assert methods.CHAINS == ("interp+p1", "interp+p1+p2", "interp+p1+p2+p3", "model+p1", "model+p1+p2", "model+p1+p2+p3")
    assert methods.CHAIN_STAGES["p1+p2+p3"] == ("p1", "p2", "clear", "p3")
    kind, height, back, across = PLACEMENTS["counter"]
    motion = walk.replace(table=furniture_in_path(walk, kind, height, back, across))
    staged = methods.post_process(motion, ("clear",))
    assert torch.equal(staged.X, post.clear_scene(motion, body=anny_body).X)
    assert _check_steps(("p1", "p2", "clear", "p3")) == ("p1", "p2", "clear", "p3")
    for order in (("p1", "p2", "p3", "clear"), ("clear", "p2")):
        with pytest.raises(ValueError, match="clear"):
            _check_steps(order)


def test_a_body_with_pose_correctives_is_posed_by_its_own_model(synthetic_smplx_dir):
    """SMPL-X (synthetic files: a sphere of random weights) changes its rest mesh with the pose:
    the stage poses it through the body model, and measures what its full mesh says."""
    from pykin_grasp import body
    from pykin_grasp.motion import BodyRef, Motion

    model = body.load("smplx", str(synthetic_smplx_dir))
    shape = model.default_shape()
    T = 12
    X = model.standing_pose(shape).to_vector().detach().repeat(T, 1)
    X[:, 0] += torch.linspace(0.0, 1.2, T)
    with torch.no_grad():
        joints = model.forward(Pose.from_vector(X, model), shape).joints
    ref = BodyRef("smplx", shape[0].numpy(), model_path=str(synthetic_smplx_dir))
    counter = objects.Table(height=0.9, size=(0.8, 0.6), center=(float(joints[-1, 0, 0]) + 0.2, float(joints[-1, 0, 1]) + 0.75), kind="counter")
    motion = Motion(X=X, joints=joints, body=ref, table=counter)
    full, _ = mesh_depths(model, motion)
    assert full.max() > LIMIT_M and (full == 0).any()  # some frames in, some clear
    np.testing.assert_allclose(post.scene_depths(motion, body=model), full, atol=1e-5)
    cleared, report = post.clear_scene_with_report(motion, body=model)
    assert torch.equal(cleared.X[-1], motion.X[-1]) and report.frames_in_solids == int((full[: T] > 0.002).sum())
