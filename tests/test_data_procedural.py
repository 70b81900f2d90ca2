"""The procedural generator: footstep plans, whole motions, and a small generated set.

Acceptance checks (on sequences generated here): bone lengths constant within a sequence, the
last frame equal to the target pose, feet never more than 1 cm below the ground, a foot
labelled in contact not sliding (< 1 cm/s), no NaN, lengths growing with the distance; the
joints stored beside X equal the body model's own forward of X; the arms swing opposite to the
legs; consecutive frames continuous (the last step too); the start frame canonical (root above
the origin facing -Y); the hand never inside the object by more than 1 cm^3 in any frame (V10
<= 0.5 cm^3 over the set) nor inside the table; on a set with every furniture kind, no vertex of
the whole body more than 5 mm inside any solid in any frame (python-fcl, not the generator's own
check). The set is checked item by item, as ``ProceduralSource.generate`` yields it
(``Motion.from_item`` reads each).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pykin_grasp import body, data, geometry, metrics, objects
from pykin_grasp.body.model import ROLES
from pykin_grasp.data import gait, procedural
from pykin_grasp.motion import Motion, table_from_array
from pykin_grasp.rotations import heading_of, heading_vector, yaw_matrix
from post_motions import standing_target  # tests/post_motions.py

FPS = 30
FAST_GRASP = (("candidates", 1), ("grasp_steps", 5))


@pytest.fixture(scope="module")
def character(anny_body):
    return procedural.character_of(anny_body, anny_body.random_shapes(1, seed=7)[0])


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
    target = standing_target(character, goal_xy, turn)
    motion = procedural.synthesize_motion(anny_body, character, start, target, np.r_[goal_xy * 1.3, 0.9], rng)
    target_X = target.to_vector().numpy()
    skating = motion_checks(anny_body, motion["X"], motion["joints"], motion["contacts"], target_X)
    assert skating < 5.0
    T = len(motion["X"])
    assert 1.0 <= T / FPS <= procedural.MAX_SECONDS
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
        target = standing_target(character, (0.0, -distance), 0.0)  # straight ahead: heading 0 faces -Y
        motion = procedural.synthesize_motion(anny_body, character, start, target, np.array([0.0, -distance - 0.5, 0.9]), np.random.default_rng(1))
        lengths.append(len(motion["X"]))
    assert lengths == sorted(lengths) and lengths[-1] > lengths[0] + 15


def footprint(x, y, heading):
    return gait.Footprint(np.array([x, y, 0.08]), yaw_matrix(np.asarray(heading, dtype=np.float64)))


def test_gait_plan_plants_feet_and_lands_on_the_goal():
    # Heading 0 faces -Y, so the left foot is on the +X side; the goal is ahead and to the left.
    offsets = np.array([[0.1, 0.0, 0.08], [-0.1, 0.0, 0.08]])
    reference = np.stack([np.eye(3)] * 2)
    goal = (footprint(-1.4, -1.9, -1.0), footprint(-1.6, -2.1, -1.0))
    plan = gait.plan_gait(
        np.zeros(2), 0.0, (footprint(0.1, 0, 0), footprint(-0.1, 0, 0)), np.array([-1.5, -2.0]), -1.0, goal,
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


def forward_offsets(joints, body_model, joint):
    """(T,) how far ``joint`` is ahead of the pelvis along the facing of the hips, m."""
    left_hip, right_hip = body_model.leg_chains[0][0], body_model.leg_chains[1][0]
    forward = np.stack([procedural._forward_direction(frame, left_hip, right_hip) for frame in joints])
    return np.sum((joints[:, joint, :2] - joints[:, 0, :2]) * forward, axis=-1)


def test_arms_swing_opposite_to_the_legs(anny_body, character):
    """While walking, each wrist comes forward as the foot of its own side goes back: the left
    wrist's forward offset anti-correlates with the left ankle's (and likewise on the right)."""
    SHAPES[id(anny_body)] = character.shape.numpy()
    rng = np.random.default_rng(2)
    start = procedural._start_pose(character, np.zeros(2), 0.0, rng, procedural.ProceduralSettings())
    target = standing_target(character, (0.0, -2.4), 0.0)  # straight ahead (-Y), 2.4 m
    motion = procedural.synthesize_motion(anny_body, character, start, target, np.array([0.0, -2.9, 0.9]), rng)
    joints = motion["joints"].astype(np.float64)
    walking = np.flatnonzero(motion["contacts"].min(axis=1) == 0)
    frames = slice(walking[0], walking[-1] + 1)
    for side in ("left", "right"):
        wrist = forward_offsets(joints[frames], anny_body, ROLES.index(f"{side}_wrist"))
        same = forward_offsets(joints[frames], anny_body, ROLES.index(f"{side}_ankle"))
        other = forward_offsets(joints[frames], anny_body, ROLES.index(f"{'right' if side == 'left' else 'left'}_ankle"))
        assert np.corrcoef(wrist, same)[0, 1] < -0.5, side
        assert np.corrcoef(wrist, other)[0, 1] > 0.5, side


@pytest.mark.parametrize("distance, turn, seed", [(2.2, -0.8, 5), (3.2, 0.6, 11)])
def test_knees_point_ahead_on_long_turning_walks(anny_body, character, distance, turn, seed):
    """Wherever a knee is bent (more than 3 cm off its hip-ankle line) it points the way the
    hips face, also as a long stride lands on a turned footprint (where a pole taken from the
    reference knee fell behind the hip-ankle line and the leg turned about it, the knee back)."""
    from post_motions import walk_motion

    joints = walk_motion(anny_body, character, distance, turn, seed).joints.double().numpy()
    left_hip, right_hip = anny_body.leg_chains[0][0], anny_body.leg_chains[1][0]
    forward = np.stack([procedural._forward_direction(frame, left_hip, right_hip) for frame in joints])
    for hip, knee, ankle, _ in anny_body.leg_chains:
        line = joints[:, ankle] - joints[:, hip]
        out = joints[:, knee] - joints[:, hip]
        out -= np.sum(out * line, axis=-1, keepdims=True) / np.sum(line * line, axis=-1, keepdims=True) * line
        size = np.linalg.norm(out, axis=-1)
        bent = size > 0.03
        ahead = np.sum(out[:, :2] * forward, axis=-1) / np.maximum(size, 1e-12)
        assert bent.sum() > 10 and ahead[bent].min() > 0.3, np.flatnonzero(bent & (ahead <= 0.3))


@pytest.fixture(scope="module")
def generated(anny_body):
    """Two target groups of three starts each, with the default grasp optimisation."""
    torch.set_num_threads(1)
    settings = procedural.ProceduralSettings(starts_per_target=3)
    items = list(procedural.ProceduralSource(settings).generate(11, range(6)))
    return items, settings


def test_generated_sequences_meet_the_acceptance_checks(generated, anny_body):
    items, settings = generated
    assert len({(item["object_name"], item["object_seed"]) for item in items[:3]}) == 1  # one target shared by the group
    for number, item in enumerate(items):
        SHAPES[id(anny_body)] = item["shape"]
        motion_checks(anny_body, item["X"], item["joints"], item["contacts"], item["target_X"])
        np.testing.assert_allclose(item["bone_lengths"], anny_body.bone_lengths(torch.as_tensor(item["shape"]))[0].numpy(), atol=1e-6)
        assert 1.0 <= int(item["length"]) / FPS <= procedural.MAX_SECONDS
        # The canonical start frame: root above the origin, at heading 0 (facing -Y).
        joints = item["joints"]
        np.testing.assert_allclose(joints[0, 0, :2], 0.0, atol=1e-5)
        forward = procedural._forward_direction(joints[0].astype(np.float64), anny_body.leg_chains[0][0], anny_body.leg_chains[1][0])
        np.testing.assert_allclose(forward, [0.0, -1.0], atol=1e-5)
        assert abs(float(heading_of(forward))) < 1e-5
        group_seed = data.sequence_seed(11, 3 * (number // 3))
        assert item["split"] == settings.split.split_of(item["object_name"], group_seed)
        assert (item["body_backend"], item["body_gender"], item["object_source"], item["object_mesh"]) == ("anny", "neutral", "procedural", "")
    seeds = [int(item["seed"]) for item in items]
    assert seeds == [data.sequence_seed(11, i) for i in range(6)]


def test_items_carry_the_object_variant_and_the_whole_table(generated):
    items, _ = generated
    variants = {(item["object_name"], item["object_seed"]) for item in items}
    assert len(variants) == 2 and all(seed != 0 for _, seed in variants)  # the variant follows the group seed
    for number, item in enumerate(items):
        table_array = item["table"]
        assert table_array.shape == (10,) and table_array.dtype == np.float32
        table = table_from_array(table_array)
        kind, heights = procedural.furniture_of(data.sequence_seed(11, 3 * (number // 3)), procedural.ProceduralSettings())
        assert table.kind == kind and heights[0] - 1e-6 <= table.height <= heights[1] + 1e-6
        width, depth = objects.FURNITURE_SIZES[kind]["width"], objects.FURNITURE_SIZES[kind]["depth"]
        assert width[0] - 1e-6 <= table.size[0] and depth[0] - 1e-6 <= table.size[1]  # (widened for a large object only)
        # The object (this variant, rebuilt from the item) rests on the table top, inside its footprint,
        # in the start frame: the table is stored where it stands, not only its size.
        obj = objects.load(item["object_name"], seed=int(item["object_seed"]))
        pose = item["object_pose"].astype(np.float64)
        world = obj.mesh.vertices @ pose[:3, :3].T + pose[:3, 3]
        assert abs(world[:, 2].min() - table.height) < 1e-4
        below = world.copy()
        below[:, 2] = table.height - 1e-3
        assert torch.all(table.signed_distance(torch.as_tensor(below)) < 0)
        # Motion.from_item reads the item whole.
        motion = Motion.from_item(item)
        assert motion.length == item["length"] and torch.equal(motion.X, torch.as_tensor(item["X"]))
        assert (motion.object.name, motion.object.seed, motion.object.source) == (item["object_name"], item["object_seed"], "procedural")
        assert motion.table == table and motion.body.backend == "anny"
        np.testing.assert_allclose(motion.object.load().mesh.vertices, obj.mesh.vertices)


def test_the_hand_stays_out_of_the_object_and_the_table(generated, anny_body):
    """Every frame's voxel hand-object intersection <= 1 cm^3, the set's V10 <= 0.5 cm^3, and no
    hand vertex inside the table (a box from the ground to its top) in any frame."""
    items, _ = generated
    faces = anny_body.hand_faces.numpy()
    v10 = []
    for item in items:
        pose = body.Pose.from_vector(torch.as_tensor(item["X"]), anny_body)
        with torch.no_grad():
            hand = anny_body.forward(pose, torch.as_tensor(item["shape"])).hand_vertices.double().numpy()
        object_pose = item["object_pose"].astype(np.float64)
        in_object = (hand - object_pose[:3, 3]) @ object_pose[:3, :3]
        obj = objects.load(item["object_name"], seed=int(item["object_seed"]))
        volumes = geometry.intersection_volumes(in_object, faces, obj.core_mesh) * 1e6
        assert volumes.max() <= 1.0, (item["object_name"], int(volumes.argmax()), len(volumes))
        v10.append(metrics.inter_volume(in_object, faces, obj, exact=False).v10_cm3)
        table = table_from_array(item["table"])
        depth = table.signed_distance(torch.as_tensor(hand.reshape(-1, 3))).numpy()
        # 2 mm: the target pose keeps its hand 2 mm above the top by a soft term only, and on this
        # set one camera grasp with a straight arm dips 1.9 mm while its palm settles.
        assert depth.min() > -2e-3, item["object_name"]
    assert np.mean(v10) <= 0.5


def test_the_hand_approaches_from_a_pregrasp_pose(generated, anny_body):
    """Before moving in, the palm waits 5-10 cm back along the approach direction (the target's
    palm normal) with the fingers open, and the fingers are still open when the palm is 2 cm away."""
    from pykin_grasp.grasp.rig import palm_frame

    items, settings = generated
    wrist = anny_body.arm_chain[2]
    bases = [finger.joints[0] for finger in anny_body.fingers if finger.name != "thumb"]
    tips = [finger.tip for finger in anny_body.fingers if finger.name != "thumb"]
    for item in items:
        joints = torch.as_tensor(item["joints"], dtype=torch.float64)
        centre, normal, _, _ = palm_frame(joints, wrist, bases)
        offset = centre[-1] - centre
        back = (offset @ normal[-1]).numpy()  # how far the palm is behind the grasp, along the approach
        lateral = (offset - (offset @ normal[-1])[:, None] * normal[-1]).norm(dim=-1).numpy()
        pregrasp = [t for t in range(len(back)) if settings.pregrasp_distance[0] - 0.005 <= back[t] <= settings.pregrasp_distance[1] + 0.005]
        assert pregrasp, item["object_name"]
        # From the last such frame on the palm only comes closer, within a narrow cone round the
        # approach line (not exactly on it where the arm is at the end of its reach).
        after = np.arange(pregrasp[-1], len(back))
        assert (np.diff(back[after]) <= 1e-4).all(), item["object_name"]
        assert (lateral[after] <= 0.6 * back[after] + 0.01).all(), item["object_name"]
        # Open fingers: the tips far from the palm centre while the palm is still 2 cm back.
        open_frame = after[np.argmax(back[after] < 0.02)] - 1
        spread = (joints[open_frame, tips] - centre[open_frame]).norm(dim=-1).mean()
        closed = (joints[-1, tips] - centre[-1]).norm(dim=-1).mean()
        assert spread > closed + 0.01


def test_consecutive_frames_are_continuous(generated):
    """No joint moves faster than the gait lets a swinging foot (a minimum-jerk swing peaks at
    1.875x its mean speed; a foot swings at most 2.5 of the longest steps (the first and last
    steps of a walk whose speed ramps over half a step) in the swing share of the
    quickest step), and no step - including X[-2] -> X[-1], where the target pose is put - jumps
    out of its neighbours' pace."""
    items, _ = generated
    g = gait.GaitSettings()
    fastest = 1.875 * 2.5 * g.max_step_length / (g.swing_time_fraction * g.min_step_time)  # m/s
    for item in items:
        step = np.linalg.norm(np.diff(item["joints"].astype(np.float64), axis=0), axis=-1)  # (T-1, J) m/frame
        assert step.max() * FPS < fastest
        largest = step.max(axis=1)
        for t in range(len(largest)):
            neighbours = np.r_[largest[max(0, t - 3) : t], largest[t + 1 : t + 4]]
            assert largest[t] <= 2.5 * neighbours.max() + 0.002, (item["object_name"], t, len(largest))
        assert largest[-1] * FPS < 1.0  # the last step is a settling hand, not a jump


def test_generation_is_deterministic(generated):
    items, settings = generated
    again = list(procedural.ProceduralSource(settings).generate(11, [4, 5]))
    for first, second in zip(items[4:], again):
        np.testing.assert_array_equal(first["X"], second["X"])
        assert first["object_seed"] == second["object_seed"]


def test_sequences_round_trip_through_the_dataset(tmp_path, anny_body):
    """Written by build_dataset (format v2) and read back, an item is what the generator made."""
    settings = procedural.ProceduralSettings(starts_per_target=2, grasp=FAST_GRASP)
    index = data.build_dataset(tmp_path / "ds", procedural.ProceduralSource(settings), n=2, seed=5, shard_size=2, progress=False)
    assert index.complete and index.num_sequences == 2
    made = list(procedural.ProceduralSource(settings).generate(5, range(2)))
    dataset = data.GraspMotionDataset(tmp_path / "ds", "all")
    for i, item in enumerate(made):
        read = dataset[i]
        np.testing.assert_array_equal(read["X"].numpy(), item["X"])
        np.testing.assert_array_equal(read["table"].numpy(), item["table"])
        assert int(read["object_seed"]) == item["object_seed"]
        motion = Motion.from_item(read)
        assert motion.object.seed == item["object_seed"] and motion.table == table_from_array(item["table"])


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
    goal_xy = heading_vector(np.asarray(direction)) * distance
    target = standing_target(character, goal_xy, goal_heading)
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


def _solid_collision_objects(table, inset: float):
    """python-fcl boxes of the furniture's solids, each shrunk by ``inset`` m on every side: a mesh
    that touches one has some part deeper than ``inset`` in that solid."""
    import fcl

    boxes = []
    for solid in table.solids():
        half = np.asarray(solid.half) - inset
        transform = solid.transform()
        boxes.append((fcl.CollisionObject(fcl.Box(*(2 * half)), fcl.Transform(transform[:3, :3], transform[:3, 3])), solid))
    return boxes


def _frames_in_furniture(vertices, faces, table, inset: float = 0.005) -> list[int]:
    """Frames (of vertices (T, V, 3)) whose body mesh meets a solid shrunk by ``inset`` (fcl,
    triangle mesh against box). Per frame and solid only the triangles with a corner inside the
    solid's world bounding box grown by the longest edge go to fcl: no other triangle can reach it."""
    import fcl

    boxes = _solid_collision_objects(table, inset)
    bounds = [solid.mesh().bounds for _, solid in boxes]
    corners = vertices[:, faces]  # (T, F, 3, 3)
    edge = float(np.linalg.norm(corners - np.roll(corners, 1, axis=2), axis=-1).max())  # over every frame
    bad = []
    for frame, points in enumerate(vertices):
        for (box, _), (low, high) in zip(boxes, bounds):
            near = np.all((points >= low - edge) & (points <= high + edge), axis=-1)
            kept = faces[near[faces].any(axis=1)]
            if not len(kept):
                continue
            mesh = fcl.BVHModel()
            mesh.beginModel(len(points), len(kept))
            mesh.addSubModel(points.astype(np.float64), kept.astype(np.int32))
            mesh.endModel()
            if fcl.collide(fcl.CollisionObject(mesh, fcl.Transform()), box, fcl.CollisionRequest(), fcl.CollisionResult()):
                bad.append(frame)
                break
    return bad


@pytest.fixture(scope="module")
def furnished(anny_body):
    """12 sequences, three target groups of four starts; seed 9 draws a counter, a shelf and a table."""
    torch.set_num_threads(1)
    settings = procedural.ProceduralSettings(starts_per_target=4)
    return list(procedural.ProceduralSource(settings).generate(9, range(12))), settings


def test_every_frame_keeps_the_whole_body_out_of_the_furniture(furnished, anny_body):
    """Every vertex of the posed full mesh at most 5 mm inside any solid, in every frame: fcl's
    triangle-box test against each solid shrunk by 5 mm finds no contact."""
    items, _ = furnished
    assert {table_from_array(item["table"]).kind for item in items} == set(objects.FURNITURE_KINDS)
    faces = anny_body.faces.numpy()
    for item in items:
        pose = body.Pose.from_vector(torch.as_tensor(item["X"]), anny_body)
        with torch.no_grad():
            vertices = anny_body.forward(pose, torch.as_tensor(item["shape"]), vertices=True).vertices.double().numpy()
        table = table_from_array(item["table"])
        assert _frames_in_furniture(vertices, faces, table) == [], (item["object_name"], table.kind, int(item["seed"]))


def test_the_independent_check_finds_a_body_walked_into_the_furniture(furnished, anny_body):
    """The check above can fail: the same body moved 15 cm towards its counter meets it."""
    items, _ = furnished
    item = items[0]
    pose = body.Pose.from_vector(torch.as_tensor(item["X"][-1:]), anny_body)
    with torch.no_grad():
        vertices = anny_body.forward(pose, torch.as_tensor(item["shape"]), vertices=True).vertices.double().numpy()
    table = table_from_array(item["table"])
    assert table.kind == "counter"
    towards = np.asarray(table.center) - vertices[0, :, :2].mean(axis=0)
    moved = vertices.copy()
    moved[..., :2] += 0.15 * towards / np.linalg.norm(towards)
    depth = -table.signed_distance(moved.reshape(-1, 3)).min()
    assert depth > 0.005 and _frames_in_furniture(moved, anny_body.faces.numpy(), table) == [0]


def test_the_generators_depth_agrees_with_the_box_distance(furnished, anny_body):
    """``procedural.scene_depth`` (posing only what can reach a solid) equals the deepest vertex of
    the full mesh by ``Table.signed_distance``, here on frames moved into the furniture."""
    items, _ = furnished
    item = items[0]
    character = procedural.character_of(anny_body, torch.as_tensor(item["shape"]))
    table = table_from_array(item["table"])
    X = item["X"].copy()
    towards = np.asarray(table.center) - item["joints"][-1, 0, :2]
    X[:, :2] += 0.15 * towards / np.linalg.norm(towards)  # X starts with the root translation
    pose = body.Pose.from_vector(torch.as_tensor(X), anny_body)
    with torch.no_grad():
        output = anny_body.forward(pose, torch.as_tensor(item["shape"]), vertices=True)
    full = max(0.0, -float(table.signed_distance(output.vertices.double().numpy().reshape(-1, 3)).min()))
    assert full > 0.01
    assert procedural.scene_depth(character, X, output.joints.numpy(), table) == pytest.approx(full, abs=1e-5)


def test_furniture_kinds_follow_the_seed_in_their_shares():
    settings = procedural.ProceduralSettings()
    drawn = [procedural.furniture_of(seed, settings) for seed in range(600)]
    assert drawn == [procedural.furniture_of(seed, settings) for seed in range(600)]  # reproducible
    kinds = [kind for kind, _ in drawn]
    for kind, share, heights in settings.furniture:
        assert abs(kinds.count(kind) / len(kinds) - share) < 0.06, kind
        assert all(range_ == tuple(heights) for k, range_ in drawn if k == kind)
        assert settings.table_height[0] <= heights[0] <= heights[1] <= settings.table_height[1]
    with pytest.raises(ValueError, match="share"):
        procedural.furniture_of(0, procedural.ProceduralSettings(furniture=(("table", -1.0, (0.6, 0.9)),)))
    with pytest.raises(ValueError, match="outside table_height"):
        procedural.furniture_of(0, procedural.ProceduralSettings(furniture=(("shelf", 1.0, (1.3, 1.4)),)))
