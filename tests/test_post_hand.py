"""p3 (hand refinement) on a procedural grasp whose fingers were over-curled into the object
in its last frames; volumes, contacts and finger gaps are checked with manifold3d, trimesh and
numpy on the body model's own forward, not with the code under test."""

from __future__ import annotations

import dataclasses

import manifold3d
import numpy as np
import pytest
import torch
import trimesh

from pykin_grasp import post, rotations
from pykin_grasp.body import Pose
from pykin_grasp.data import procedural
from pykin_grasp.motion import BodyRef, Motion, ObjectRef

FINGERS = ("thumb", "index", "middle", "ring", "pinky")


def procedural_grasp(anny_body, object_name, group_seed, sequence_seed):
    """(Motion, GraspObject) of one procedural grasp of ``object_name``."""
    settings = procedural.ProceduralSettings(objects=(object_name,), grasp=())
    group = procedural.make_target_group(anny_body, group_seed, settings)
    sequence = procedural.make_sequence(anny_body, group, sequence_seed, settings)
    motion = Motion(
        X=sequence["X"],
        joints=sequence["joints"],
        contacts=sequence["contacts"],
        body=BodyRef("anny", sequence["shape"]),
        object=ObjectRef(group.object_name, seed=group.object_seed, pose=sequence["object_pose"].astype(np.float64)),
    )
    return motion, motion.object.load()


@pytest.fixture(scope="module")
def grasp(anny_body):
    # The tests below need a grasp whose fingers are clear of the mug in its last frame (a
    # target of 4 contact fingers and no penetration), whose pinky (p3 does not refine it) is not
    # pushed into the mug by ``pushed_in``, and whose wrist path turns by more than the narrow
    # cones (here 2.7 rad). Group 0 (a mug on a table) has all three; many groups do not (a
    # pinky curled close to the mug goes in with the push, or the target is already in it).
    return procedural_grasp(anny_body, "mug", 0, 5)


def hand_vertices(bm, motion, X=None):
    X = motion.X if X is None else X
    with torch.no_grad():
        out = bm.forward(Pose.from_vector(torch.as_tensor(X), bm), motion.body.shape_tensor())
    return out.hand_vertices.double().numpy(), out.joints.double().numpy()


def per_frame_volumes_cm3(bm, motion, obj, frames, X=None):
    """manifold3d volume of the posed hand inside the placed object at each of ``frames``."""
    vertices, _ = hand_vertices(bm, motion, X)
    placed = obj.mesh.copy()
    placed.apply_transform(motion.object.pose)
    solid = manifold3d.Manifold(manifold3d.Mesh(vert_properties=placed.vertices.astype(np.float32), tri_verts=placed.faces.astype(np.uint32)))
    faces = bm.hand_faces.numpy().astype(np.uint32)
    return np.array(
        [(manifold3d.Manifold(manifold3d.Mesh(vert_properties=vertices[t].astype(np.float32), tri_verts=faces)) ^ solid).volume() * 1e6 for t in frames]
    )


def exact_volumes_cm3(bm, motion, obj, X=None):
    """V1, V5, V10 by manifold3d booleans of the posed hand and the placed object."""
    per_frame = per_frame_volumes_cm3(bm, motion, obj, np.arange(motion.length - 10, motion.length), X)
    return per_frame[-1:].max(), per_frame[-5:].max(), per_frame.max()


def pushed_in(bm, motion, depth=0.012):
    """The object moved ``depth`` m towards the thumb, index, middle and ring tips of the last
    frame: the fingers now end inside it (the hand's motion is unchanged)."""
    tips = motion.joints[-1, [finger.tip for finger in bm.fingers[:4]]].double().numpy().mean(0)
    pose = motion.object.pose.copy()
    towards = tips - pose[:3, 3]
    towards[2] = 0.0
    pose[:3, 3] += depth * towards / np.linalg.norm(towards)
    return motion.replace(object=dataclasses.replace(motion.object, pose=pose))


def finger_points(joints, bm):
    """Per finger, its 2nd/3rd joints, tip and bone middles (numpy, the test's own)."""
    points = []
    for finger in bm.fingers:
        chain = [*finger.joints, finger.tip]
        along = joints[chain[1:]]
        points.append(np.concatenate([along, 0.5 * (joints[chain[:-1]] + along)]))
    return points


def finger_surface_mm(bm, vertices, joints, obj, pose):
    """Per contact finger, the smallest |distance| of its vertices (nearest to its bones) to the
    surface, by trimesh."""
    segments, owner = [], []
    for number, finger in enumerate(bm.fingers):
        chain = [*finger.joints, finger.tip]
        for a, b in zip(chain[:-1], chain[1:]):
            segments.append((joints[a], joints[b]))
            owner.append(number)
        segments.append((joints[bm.arm_chain[2]], joints[chain[0]]))
        owner.append(-1)
    start, end = np.array([s for s, _ in segments]), np.array([e for _, e in segments])
    along = end - start
    t = np.clip(np.einsum("vsk,sk->vs", vertices[:, None] - start, along) / (along**2).sum(-1), 0, 1)
    distance = np.linalg.norm(vertices[:, None] - (start + t[..., None] * along), axis=-1)
    finger_of = np.array(owner)[distance.argmin(1)]
    local = (vertices - pose[:3, 3]) @ pose[:3, :3]
    _, surface, _ = trimesh.proximity.closest_point(obj.mesh, local)
    return [float(surface[finger_of == g].min()) * 1e3 for g in range(4)]


def test_refinement_takes_the_fingers_out_and_onto_the_surface(anny_body, grasp):
    motion, obj = grasp
    clean = exact_volumes_cm3(anny_body, motion, obj)
    bad = pushed_in(anny_body, motion)
    before = exact_volumes_cm3(anny_body, bad, obj)
    assert before[0] > max(0.5, clean[0] + 0.2)  # the fingers do end inside
    with torch.no_grad():  # as the evaluation harness calls methods: p3 must still optimise
        refined, report = post.refine_hand_with_report(bad, obj, body=anny_body)
    after = exact_volumes_cm3(anny_body, refined, obj)
    # under the targets, or (where the approach itself passes the palm through the object, which
    # no finger can mend) no worse than the motion was before its fingers were pushed in
    for value, target, own in zip(after, (0.5, 0.7, 0.9), clean):
        assert value <= max(target, own + 0.1), (clean, before, after)
    vertices, joints = hand_vertices(anny_body, refined)
    # on the surface of the object p3 was given (the pushed one)
    assert max(finger_surface_mm(anny_body, vertices[-1], joints[-1], obj, bad.object.pose)) <= 5.0
    points = finger_points(joints[-1], anny_body)
    for g in range(5):
        others = np.concatenate([p for h, p in enumerate(points) if h != g])
        gap = np.linalg.norm(points[g][:, None] - others[None], axis=-1).min()
        assert gap >= 0.012 - 1e-4, (FINGERS[g], gap)
    # only the right arm and the four refined fingers changed
    changed = {int(c - 3) // 6 for c in (refined.X != bad.X).any(0).nonzero().flatten().tolist()}
    refined_joints = {j for finger in anny_body.fingers[:4] for j in finger.joints}
    assert changed <= refined_joints | set(anny_body.arm_chain) and changed & refined_joints
    np.testing.assert_allclose(refined.joints, joints, atol=2e-5)
    assert report.energies_after["E1"] < report.energies_before["E1"] and "p3" in refined.timings


def test_the_wrist_path_is_kept_in_its_cone():
    target = np.zeros(3)
    # an arc from +x round to +y: 90 degrees, twice the cone
    angles = np.linspace(0.0, np.pi / 2, 12)
    path = 0.3 * np.stack([np.cos(angles), np.sin(angles), np.zeros(12)], axis=-1)
    turned, largest = post.cone_wrist_path(path, target)
    assert largest == pytest.approx(np.pi / 2)
    new_angles = np.arctan2(turned[:, 1], turned[:, 0])
    np.testing.assert_allclose(new_angles, angles / 2, atol=1e-9)  # eq. 10: scaled by (π/4)/(π/2)
    np.testing.assert_allclose(np.linalg.norm(turned, axis=-1), 0.3)
    same, _ = post.cone_wrist_path(path[:4], target)  # 24 degrees: within the cone, unchanged
    np.testing.assert_array_equal(same, path[:4])


def test_bad_input_gets_a_clear_error(anny_body, grasp):
    motion, obj = grasp
    with pytest.raises(ValueError, match="at least 16"):
        post.refine_hand(motion.replace(X=motion.X[:10], joints=motion.joints[:10], contacts=None), obj, body=anny_body)
    with pytest.raises(ValueError, match="object placement"):
        post.refine_hand(motion.replace(object=None), obj, body=anny_body)
    holed = obj.mesh.copy()
    holed.update_faces(np.arange(len(holed.faces)) != 0)
    with pytest.raises(ValueError, match="not watertight"):
        post.refine_hand(motion, dataclasses.replace(obj, mesh=holed), body=anny_body)
    with pytest.raises(ValueError, match="backend"):
        post.refine_hand(motion, obj, body=anny_body, backend="cuda")
    with pytest.raises(TypeError, match="GraspObject"):
        post.refine_hand(motion, obj.mesh, body=anny_body)


@pytest.mark.parametrize("cone", [0.05, 0.3])
def test_the_wrist_turn_never_takes_the_hand_deeper_into_the_object(anny_body, grasp, cone):
    """Eq. 10 straightens the wrist path towards OA; a straightened path may cut through an object
    the generated path went around. Forced hard (a narrow cone), p3's motion must still be no
    deeper in the object over its last frames than the motion it was given (exact volumes)."""
    motion, obj = grasp
    settings = post.HandRefinementSettings(cone=cone, steps=0)
    refined, report = post.refine_hand_with_report(motion, obj, settings, body=anny_body)
    before, after = exact_volumes_cm3(anny_body, motion, obj), exact_volumes_cm3(anny_body, refined, obj)
    assert report.wrist_corrected or report.wrist_refused, f"the wrist path turns by {report.cone_angle_rad:.2f} rad: no wider than the cone"
    for value, own in zip(after, before):
        assert value <= own + 0.1, (before, after, report.wrist_depth_mm)
    if report.wrist_corrected:
        assert report.wrist_depth_mm[1] <= report.wrist_depth_mm[0] + 1000 * settings.tolerance_m


@pytest.fixture(scope="module")
def camera_grasp(anny_body):
    """A procedural grasp of a solid object (the camera: a palm that sinks in stays in)."""
    return procedural_grasp(anny_body, "camera", 2, 3)


def test_a_palm_sunk_in_on_the_way_in_is_carried_out(anny_body, camera_grasp):
    """The approach bent so that the palm goes 2 cm into a solid object a few frames before the
    grasp (the whole body carried by the palm's offset to the surface and beyond, and back: the
    procedural arm reaches out straight), the cone left out (it can mend some such paths
    itself): no finger can mend that; p3 carries the hand out by the arm (its volume in the
    object over those frames, measured by manifold3d, falls to a small part), keeps the last
    frame, and without the clearance (``palm_margin_m=None``) the hand stays in."""
    from pykin_grasp.post import hand

    motion, obj = camera_grasp
    T = motion.length
    frames = np.arange(T - 12, T - 1)
    placed = obj.mesh.copy()
    placed.apply_transform(motion.object.pose)
    vertices, joints = hand_vertices(anny_body, motion)
    groups = post.hand.losses.finger_vertex_groups(
        torch.from_numpy(vertices[-1]).float(), torch.from_numpy(joints[-1]).float(), hand.FINGER_CHAINS, hand.ARM_CHAIN[2]
    ).numpy()
    palm = vertices[frames][:, groups < 0].mean(axis=1)
    nearest, _, _ = trimesh.proximity.closest_point(placed, palm)
    offset = nearest - palm
    offset += 0.02 * offset / np.linalg.norm(offset, axis=-1, keepdims=True)
    bump = np.sin(np.pi * np.arange(1, len(frames) + 1) / (len(frames) + 1))
    X = motion.X.clone()
    X[frames, :3] += torch.from_numpy(bump[:, None] * offset).float()
    sunk = motion.replace(X=X, joints=torch.from_numpy(hand_vertices(anny_body, motion, X)[1]).float())
    window = np.arange(T - 10, T - 1)
    before = per_frame_volumes_cm3(anny_body, sunk, obj, window)
    assert before.max() > 5.0  # the hand really is in the object
    no_cone = post.HandRefinementSettings(cone=np.pi)
    without = post.refine_hand(sunk, obj, dataclasses.replace(no_cone, palm_margin_m=None), body=anny_body)
    without = per_frame_volumes_cm3(anny_body, sunk, obj, window, without.X)
    refined, report = post.refine_hand_with_report(sunk, obj, no_cone, body=anny_body)
    after = per_frame_volumes_cm3(anny_body, sunk, obj, window, refined.X)
    assert not report.wrist_corrected
    assert report.palm_cleared and report.palm_depth_mm[1] < report.palm_depth_mm[0]
    assert after.max() < 0.25 * before.max() and after.sum() < 0.25 * without.sum(), (before, without, after)
    # the last frame (the target pose) keeps everything but the refined fingers
    fingers = [c for joint in hand.REFINED_JOINTS for c in range(3 + 6 * joint, 9 + 6 * joint)]
    kept = np.setdiff1d(np.arange(X.shape[1]), fingers)
    torch.testing.assert_close(refined.X[-1, kept], sunk.X[-1, kept], rtol=0, atol=1e-6)


def test_refine_hands_equals_refine_hand_per_motion(anny_body, grasp, camera_grasp):
    """p3 batched (``refine_hands``: one optimisation for all) gives each motion what
    ``refine_hand`` gives it alone: three characters of different shapes, three objects."""
    # a third character: the mug grasp's motion on another body shape (its joints by the body
    # model's own forward), reaching for an apple where the mug stood
    motion = grasp[0]
    shape = anny_body.random_shapes(1, seed=99)[0]
    with torch.no_grad():
        joints = anny_body.forward(Pose.from_vector(motion.X.to(anny_body.dtype), anny_body), shape).joints.float()
    other = motion.replace(joints=joints, body=BodyRef("anny", shape.numpy().astype(np.float32)))
    other = other.replace(object=ObjectRef("apple", pose=motion.object.pose))
    motions = [pushed_in(anny_body, grasp[0]), camera_grasp[0], pushed_in(anny_body, other, 0.008)]
    objects = [grasp[1], camera_grasp[1], motions[2].object.load()]
    shapes = [m.body.shape for m in motions]
    assert all(np.abs(shapes[a] - shapes[b]).max() > 1e-3 for a in range(3) for b in range(a + 1, 3))
    assert len({m.object.name for m in motions}) == 3
    alone = [post.refine_hand_with_report(m, o, body=anny_body) for m, o in zip(motions, objects)]
    together = post.refine_hands_with_report(motions, objects, bodies=anny_body)
    for motion, (one, one_report), (many, many_report) in zip(motions, alone, together):
        assert float((one.X - motion.X).abs().max()) > 1e-3  # the refinement did change the hand
        torch.testing.assert_close(many.X, one.X, atol=1e-5, rtol=0)
        torch.testing.assert_close(many.joints, one.joints, atol=1e-5, rtol=0)
        assert many_report.energies_before == pytest.approx(one_report.energies_before, rel=1e-5, abs=1e-7)
        assert many_report.energies_after == pytest.approx(one_report.energies_after, rel=1e-4, abs=1e-6)
        assert (many_report.wrist_corrected, many_report.palm_cleared) == (one_report.wrist_corrected, one_report.palm_cleared)
        assert "p3" in many.timings
    with pytest.raises(ValueError, match="one entry per motion"):
        post.refine_hands(motions, objects[:2], bodies=anny_body)
    with pytest.raises(TypeError, match="list of Motions"):
        post.refine_hands(motions[0], objects[0], bodies=anny_body)



def test_refine_hands_on_a_body_with_pose_correctives(synthetic_smplx_dir):
    """SMPL-X (pose correctives: no frozen forward, each step poses every motion's hand in full)
    through p3 batched gives each motion what refine_hand gives it alone (two characters and
    objects; the synthetic SMPL-X file of conftest, a sphere whose cap is the hand)."""
    from pykin_grasp import body
    from pykin_grasp.motion import MethodContext, get_method

    smplx = body.load("smplx", model_path=synthetic_smplx_dir)
    assert smplx.has_pose_correctives
    motions, objects = [], []
    for seed, name in ((0, "mug"), (1, "apple")):
        shape = smplx.random_shapes(1, seed=seed)
        ref = BodyRef("smplx", shape[0].numpy().astype(np.float32), model_path=str(synthetic_smplx_dir))
        start = smplx.standing_pose(shape)
        turns = rotations.axis_angle_to_matrix(0.3 * torch.randn(smplx.slot_count, 3, generator=torch.Generator().manual_seed(seed), dtype=torch.float64))
        target = Pose.from_matrices(start.transl + 0.1, start.rotation_matrices() @ turns.to(smplx.dtype), len(smplx.body_joints) - 1)
        motion = get_method("interp")(start.to_vector(), target.to_vector(), MethodContext.of(smplx, ref), 20)
        with torch.no_grad():  # the object where the last frame's hand is: the hand ends inside it
            hand = smplx.forward(Pose.from_vector(motion.X[-1:].to(smplx.dtype), smplx), shape).hand_vertices[0].double().numpy()
        placement = np.eye(4)
        placement[:3, 3] = hand.mean(0)
        motions.append(motion.replace(object=ObjectRef(name, pose=placement)))
        objects.append(motions[-1].object.load())
    alone = [post.refine_hand(m, o, body=smplx) for m, o in zip(motions, objects)]
    together = post.refine_hands(motions, objects, bodies=smplx)
    for motion, one, many in zip(motions, alone, together):
        assert float((one.X - motion.X).abs().max()) > 1e-4  # the refinement did change the hand
        torch.testing.assert_close(many.X, one.X, atol=1e-5, rtol=0)
        torch.testing.assert_close(many.joints, one.joints, atol=1e-5, rtol=0)
