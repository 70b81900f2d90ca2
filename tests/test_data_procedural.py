"""The procedural generator: footstep plans, whole motions, and a small generated dataset.

Acceptance checks (on sequences generated here): bone lengths constant within a sequence, the
last frame equal to the target pose, feet never more than 1 cm below the ground, a foot
labelled in contact not sliding (< 1 cm/s), no NaN, lengths growing with the distance; and the
joints stored beside X equal the body model's own forward of X.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pykin_grasp import body, data
from pykin_grasp.data import gait, procedural

FPS = 30
FAST_GRASP = (("candidates", 1), ("grasp_steps", 5))


@pytest.fixture(scope="module")
def character(anny_body):
    return procedural.character_of(anny_body, anny_body.random_shapes(1, seed=7)[0])


def moved_standing_target(character, xy, heading):
    """A valid target pose without the grasp optimisation: the standing pose, moved and turned."""
    from pykin_grasp.body.pose import Pose

    rest = character.skeleton.rest[0]
    dtype = character.shape.dtype
    standing = Pose.from_matrices(
        torch.as_tensor(character.standing_transl, dtype=dtype),
        torch.as_tensor(character.standing_rotations, dtype=dtype),
        character.skeleton.body_count,
    )
    pelvis = character.standing_joints[0]
    at_origin = procedural.turn_pose(standing, heading - character.standing_heading, np.array([-pelvis[0], -pelvis[1], 0.0]), rest)
    return procedural.turn_pose(at_origin, 0.0, np.array([xy[0], xy[1], 0.0]), rest)


def motion_checks(body_model, X, joints, contacts, target_X):
    """The acceptance properties of one sequence; returns its skating (cm/s, mean over frames)."""
    assert np.isfinite(X).all() and np.isfinite(joints).all()
    np.testing.assert_array_equal(X[-1], target_X)
    # Stored joints are the body model's own forward of the stored pose vectors.
    pose = body.Pose.from_vector(torch.as_tensor(X), body_model)
    with torch.no_grad():
        reference = body_model.forward(pose, torch.as_tensor(SHAPES[id(body_model)])).joints.numpy()
    np.testing.assert_allclose(joints, reference, atol=2e-5)
    bones = np.linalg.norm(joints[:, 1:] - joints[:, body_model.parents[1:]], axis=-1)
    assert (bones.max(0) - bones.min(0)).max() < 1e-5
    feet = [chain[k] for chain in body_model.leg_chains for k in (2, 3)]
    assert joints[:, feet, 2].min() > -0.01
    for side, chain in enumerate(body_model.leg_chains):
        planted = (contacts[1:, side] > 0) & (contacts[:-1, side] > 0)
        speed = np.linalg.norm(np.diff(joints[:, [chain[2], chain[3]], :2], axis=0), axis=-1) * FPS
        assert speed[planted].max(initial=0.0) < 0.01
    assert contacts[0].all() and contacts[-1].all()  # standing at both ends
    foot_speed = np.linalg.norm(np.diff(joints[:, list(body_model.feet)], axis=0), axis=-1) * FPS * 100
    return float(foot_speed.min(axis=1).mean())


SHAPES: dict[int, np.ndarray] = {}


@pytest.mark.parametrize("distance, turn", [(0.2, 2.5), (1.0, 0.3), (2.2, -1.4)])
def test_synthesized_motion_walks_on_planted_feet_into_the_target(anny_body, character, distance, turn):
    SHAPES[id(anny_body)] = character.shape.numpy()
    rng = np.random.default_rng(3)
    start = procedural._start_pose(character, np.zeros(2), 0.0, rng, procedural.ProceduralSettings())
    goal_xy = distance * np.array([np.sin(0.4), np.cos(0.4)])
    target = moved_standing_target(character, goal_xy, turn)
    motion = procedural.synthesize_motion(anny_body, character, start, target, np.r_[goal_xy * 1.3, 0.9], rng)
    target_X = target.to_vector().numpy()
    skating = motion_checks(anny_body, motion["X"], motion["joints"], motion["contacts"], target_X)
    assert skating < 5.0
    T = len(motion["X"])
    assert 1.0 <= T / FPS <= 5.0
    assert (motion["contacts"].min(axis=1) == 0).any()  # it does step
    start_X = start.to_vector().numpy()
    # The first frame is the start pose, up to the arm swing that begins at zero.
    np.testing.assert_allclose(motion["X"][0], start_X, atol=1e-4)
    # Not only the foot joints: no vertex of the whole mesh goes below the ground.
    pose = body.Pose.from_vector(torch.as_tensor(motion["X"][::3]), anny_body)
    with torch.no_grad():
        vertices = anny_body.forward(pose, character.shape, vertices=True).vertices
    assert float(vertices[..., 2].min()) > -0.01


def test_lengths_grow_with_distance(anny_body, character):
    rng = np.random.default_rng(0)
    start = procedural._start_pose(character, np.zeros(2), 0.0, rng, procedural.ProceduralSettings())
    lengths = []
    for distance in (0.4, 1.0, 1.6, 2.4):
        target = moved_standing_target(character, (0.0, distance), 0.0)
        motion = procedural.synthesize_motion(anny_body, character, start, target, np.array([0.0, distance + 0.5, 0.9]), np.random.default_rng(1))
        lengths.append(len(motion["X"]))
    assert lengths == sorted(lengths) and lengths[-1] > lengths[0] + 15


def footprint(x, y, heading):
    return gait.Footprint(np.array([x, y, 0.08]), gait.yaw_matrix(heading))


def test_gait_plan_plants_feet_and_lands_on_the_goal():
    offsets = np.array([[-0.1, 0.0, 0.08], [0.1, 0.0, 0.08]])
    reference = np.stack([np.eye(3)] * 2)
    goal = (footprint(1.4, 1.9, -1.0), footprint(1.6, 2.1, -1.0))
    plan = gait.plan_gait(
        np.zeros(2), 0.0, (footprint(-0.1, 0, 0), footprint(0.1, 0, 0)), np.array([1.5, 2.0]), -1.0, goal,
        offsets, reference, 150, FPS, np.random.default_rng(0),
    )  # fmt: skip
    for side in (0, 1):
        planted = (plan.contacts[1:, side] > 0) & (plan.contacts[:-1, side] > 0)
        moved = np.abs(np.diff(plan.ankles[:, side], axis=0)).max(axis=1)
        assert moved[planted].max() == 0.0  # a planted foot does not move at all
        assert (plan.ankles[~(plan.contacts[:, side] > 0), side, 2] > 0.08).all()  # swing arcs clear the ground
        np.testing.assert_array_equal(plan.ankles[-1, side], goal[side].ankle)
        np.testing.assert_allclose(plan.ankle_rotations[-1, side], goal[side].rotation)
    np.testing.assert_allclose(plan.heading[-1], -1.0, atol=1e-12)
    assert set(plan.step_feet[:2]) == {0, 1}  # alternating feet
    assert gait.count_steps(0.5, 0.0) <= gait.count_steps(1.5, 0.0) <= gait.count_steps(2.5, 0.0) < gait.count_steps(2.5, 2.0)
    np.testing.assert_allclose(gait.minimum_jerk(np.array([0.0, 0.5, 1.0])), [0.0, 0.5, 1.0])


@pytest.fixture(scope="module")
def generated(tmp_path_factory, anny_body):
    out = tmp_path_factory.mktemp("procedural") / "ds"
    settings = procedural.ProceduralSettings(starts_per_target=4, grasp=FAST_GRASP)
    index = data.build_dataset(out, procedural.ProceduralSource(settings), n=4, seed=11, shard_size=2, progress=False)
    return out, index, settings


def test_generated_dataset_meets_the_acceptance_checks(generated, anny_body):
    out, index, settings = generated
    assert index.complete and index.num_sequences == 4 and index.dims == data.SequenceDims(225, 42, 41, anny_body.shape_size)
    dataset = data.GraspMotionDataset(out, "all")
    items = [dataset[i] for i in range(len(dataset))]
    assert len({item["object_name"] for item in items}) == 1  # one target shared by the group
    for item in items:
        SHAPES[id(anny_body)] = item["shape"].numpy()
        motion_checks(anny_body, item["X"].numpy(), item["joints"].numpy(), item["contacts"].numpy(), item["target_X"].numpy())
        np.testing.assert_allclose(item["bone_lengths"].numpy(), anny_body.bone_lengths(item["shape"])[0].numpy(), atol=1e-6)
        assert 1.0 <= int(item["length"]) / FPS <= 5.0
        # The start frame: root at the origin, facing +y.
        joints = item["joints"].numpy()
        np.testing.assert_allclose(joints[0, 0, :2], 0.0, atol=1e-5)
        forward = procedural._forward_direction(joints[0], anny_body.leg_chains[0][0], anny_body.leg_chains[1][0])
        np.testing.assert_allclose(forward, [0.0, 1.0], atol=1e-5)
        assert item["split"] == settings.split.split_of(item["object_name"], data.sequence_seed(11, 0))
        height = float(item["table"][0])
        assert 0.6 <= height <= 1.0
        # The object rests on the table top.
        from pykin_grasp import objects

        obj = objects.load(item["object_name"])
        pose = item["object_pose"].double().numpy()
        lowest = (obj.mesh.vertices @ pose[:3, :3].T + pose[:3, 3])[:, 2].min()
        assert abs(lowest - height) < 1e-4
    seeds = [int(item["seed"]) for item in items]
    assert seeds == [data.sequence_seed(11, i) for i in range(4)]


def test_generation_is_deterministic(generated, tmp_path):
    out, _, settings = generated
    again = data.build_dataset(tmp_path / "again", procedural.ProceduralSource(settings), n=2, seed=11, shard_size=2, progress=False)
    first = data.GraspMotionDataset(out, "all")
    second = data.GraspMotionDataset(tmp_path / "again", "all")
    assert again.num_sequences == 2
    for i in range(2):
        assert torch.equal(first[i]["X"], second[i]["X"])


def test_make_dataset_command_reports_bad_arguments(tmp_path, capsys):
    from pykin_grasp import cli

    assert cli.main(["make-dataset", "--out", str(tmp_path / "x"), "--n", "0", "--no-progress"]) == 2
    assert "n must be an int >= 1" in capsys.readouterr().err
    data.write_dataset(tmp_path / "y", [], shard_size=1)
    assert cli.main(["make-dataset", "--out", str(tmp_path / "y"), "--n", "2", "--no-progress"]) == 2
    assert "pass resume=True (--resume)" in capsys.readouterr().err


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    distance=st.floats(0.0, 2.6),
    direction=st.floats(-np.pi, np.pi),
    start_heading=st.floats(-np.pi, np.pi),
    goal_heading=st.floats(-np.pi, np.pi),
    seed=st.integers(0, 2**16),
)
def test_random_walks_keep_the_invariants(anny_body, character, distance, direction, start_heading, goal_heading, seed):
    rng = np.random.default_rng(seed)
    start = procedural._start_pose(character, np.zeros(2), start_heading, rng, procedural.ProceduralSettings())
    goal_xy = distance * np.array([-np.sin(direction), np.cos(direction)])
    target = moved_standing_target(character, goal_xy, goal_heading)
    motion = procedural.synthesize_motion(anny_body, character, start, target, np.r_[goal_xy * 1.2, 0.9], rng)
    X, joints, contacts = motion["X"], motion["joints"], motion["contacts"]
    assert np.isfinite(X).all() and np.isfinite(joints).all()
    np.testing.assert_array_equal(X[-1], target.to_vector().numpy())
    assert 1.0 <= len(X) / FPS <= procedural.MAX_SECONDS
    feet = [chain[k] for chain in anny_body.leg_chains for k in (2, 3)]
    assert joints[:, feet, 2].min() > -0.01
    for side, chain in enumerate(anny_body.leg_chains):
        planted = (contacts[1:, side] > 0) & (contacts[:-1, side] > 0)
        speed = np.linalg.norm(np.diff(joints[:, [chain[2], chain[3]], :2], axis=0), axis=-1) * FPS
        assert speed[planted].max(initial=0.0) < 0.01
    bones = np.linalg.norm(joints[:, 1:] - joints[:, anny_body.parents[1:]], axis=-1)
    assert (bones.max(0) - bones.min(0)).max() < 1e-5
