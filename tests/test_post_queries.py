"""The fast paths p3 runs at each optimiser step, against independent references: the finger
subtree forward (``ShapedBody.freeze`` / ``forward_frozen``) against the body model's full
forward, and the stepped hand-object queries (``grasp.losses.HandObjectQueries``) against
trimesh's signed distances and a brute-force nearest vertex."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from pykin_grasp import objects
from pykin_grasp.grasp import losses
from pykin_grasp.rotations import axis_angle_to_matrix

REFINED = ("thumb", "index", "middle", "ring")


@pytest.fixture(scope="module")
def shaped(anny_body):
    return anny_body.with_shape(anny_body.random_shapes(1, seed=2))


def random_poses(bm, frames, seed, scale=0.4):
    g = torch.Generator().manual_seed(seed)
    transl = torch.randn(frames, 3, generator=g) * 0.3
    rotations = axis_angle_to_matrix(torch.randn(frames, bm.slot_count, 3, generator=g).double() * scale).float()
    return transl, rotations


def test_the_finger_subtree_forward_equals_the_full_forward(anny_body, shaped):
    transl, rotations = random_poses(anny_body, 6, seed=0)
    slots = [j for finger in anny_body.fingers if finger.name in REFINED for j in finger.joints]
    frozen = shaped.freeze(transl, rotations, slots)
    g = torch.Generator().manual_seed(1)
    new = axis_angle_to_matrix(torch.randn(6, len(slots), 3, generator=g).double() * 0.6).float().requires_grad_(True)
    out = shaped.forward_frozen(frozen, new)
    full_rotations = rotations.index_copy(1, torch.tensor(slots), new)
    reference = shaped.forward_matrices(transl, full_rotations)
    np.testing.assert_allclose(out.joints.detach(), reference.joints.detach(), atol=2e-6)
    np.testing.assert_allclose(out.hand_vertices.detach(), reference.hand_vertices.detach(), atol=2e-6)
    # the same gradients as through the whole body
    weights = torch.randn(reference.hand_vertices.shape, generator=g)
    (grad,) = torch.autograd.grad((out.hand_vertices * weights).sum() + out.joints[..., 30:, :].sum(), new)
    (grad_reference,) = torch.autograd.grad((reference.hand_vertices * weights).sum() + reference.joints[..., 30:, :].sum(), new)
    np.testing.assert_allclose(grad, grad_reference, rtol=1e-4, atol=1e-4)
    # the frozen rotations give back the frozen pose; the rest of the body never moves
    again = shaped.forward_frozen(frozen, rotations[:, slots])
    np.testing.assert_allclose(again.hand_vertices, frozen.base.hand_vertices, atol=1e-6)
    assert torch.equal(out.joints[:, :22], frozen.base.joints[:, :22])


def test_freeze_refuses_what_it_cannot_do(anny_body, shaped):
    transl, rotations = random_poses(anny_body, 2, seed=0)
    with pytest.raises(ValueError, match="slots"):
        shaped.freeze(transl, rotations, [0])
    with pytest.raises(ValueError, match="one shape"):
        anny_body.with_shape(anny_body.random_shapes(2)).freeze(transl, rotations, [30])
    frozen = shaped.freeze(transl, rotations, [30, 31])  # a joint and its child
    with pytest.raises(ValueError, match="slot_rotations"):
        shaped.forward_frozen(frozen, rotations[:, :3])


def test_stacked_frozen_poses_of_several_shapes_equal_each_full_forward(anny_body):
    """``FrozenPose.stack``: the frozen poses of three body shapes as one; one ``forward_frozen``
    gives each shape's full forward (values and gradients)."""
    from pykin_grasp.body.model import FrozenPose

    slots = [j for finger in anny_body.fingers if finger.name in REFINED for j in finger.joints]
    shapes = anny_body.random_shapes(3, seed=5)
    bodies = [anny_body.with_shape(shapes[b]) for b in range(3)]
    poses = [random_poses(anny_body, 4, seed=10 + b) for b in range(3)]
    parts = [(body, body.freeze(transl, rotations, slots)) for body, (transl, rotations) in zip(bodies, poses)]
    stacked = FrozenPose.stack(parts)
    g = torch.Generator().manual_seed(3)
    new = axis_angle_to_matrix(torch.randn(12, len(slots), 3, generator=g).double() * 0.6).float().requires_grad_(True)
    out = bodies[1].forward_frozen(stacked, new)
    weights = torch.randn(out.hand_vertices.shape, generator=g)
    (grad,) = torch.autograd.grad((out.hand_vertices * weights).sum() + out.joints[..., 30:, :].sum(), new)
    for b, (body, (transl, rotations)) in enumerate(zip(bodies, poses)):
        rows = slice(4 * b, 4 * b + 4)
        own = new[rows].detach().requires_grad_(True)
        reference = body.forward_matrices(transl, rotations.index_copy(1, torch.tensor(slots), own))
        np.testing.assert_allclose(out.joints[rows].detach(), reference.joints.detach(), atol=2e-6)
        np.testing.assert_allclose(out.hand_vertices[rows].detach(), reference.hand_vertices.detach(), atol=2e-6)
        (grad_reference,) = torch.autograd.grad((reference.hand_vertices * weights[rows]).sum() + reference.joints[..., 30:, :].sum(), own)
        np.testing.assert_allclose(grad[rows], grad_reference, rtol=1e-4, atol=1e-4)
    # the shapes differ where it shows: the same rotations on another shape move the hand
    assert float((bodies[0].forward_matrices(*poses[1]).hand_vertices - bodies[1].forward_matrices(*poses[1]).hand_vertices).abs().max()) > 1e-3
    with pytest.raises(ValueError, match="same slots"):
        FrozenPose.stack([parts[0], (bodies[1], bodies[1].freeze(*poses[1], slots[:3]))])
    with pytest.raises(ValueError, match="at least one"):
        FrozenPose.stack([])


@pytest.fixture(scope="module")
def hand_and_object(anny_body, shaped):
    """Hands of a few poses and the mug placed where it cuts through their fingers."""
    transl, rotations = random_poses(anny_body, 4, seed=3, scale=0.15)
    with torch.no_grad():
        hand = shaped.forward_matrices(transl, rotations).hand_vertices
    grasp_object = objects.load("mug")
    pose = np.eye(4)
    pose[:3, 3] = hand[0].mean(0).numpy() + np.array([0.0, 0.0, -0.03])
    return hand, grasp_object, pose


def test_the_stepped_queries_match_trimesh_and_brute_force(anny_body, hand_and_object):
    hand, grasp_object, pose = hand_and_object
    obj = losses.ObjectInWorld.of(grasp_object, pose)
    faces = anny_body.hand_faces
    queries = losses.HandObjectQueries(obj, faces, tolerance=0.001)
    placed = grasp_object.mesh.copy()
    placed.apply_transform(pose)
    g = torch.Generator().manual_seed(5)
    vertices = hand.clone()
    for step in range(6):  # hands moving a few mm per step, as the optimiser moves them
        vertices = vertices + 0.004 * torch.randn(vertices.shape[:-1] + (1,), generator=g) * torch.randn(3, generator=g)
        got = queries(vertices)
        # trimesh: positive inside, so its minus is ours; exact wherever below the 2 mm band
        truth = -trimesh.proximity.signed_distance(placed, vertices.reshape(-1, 3).numpy()).reshape(vertices.shape[:-1])
        near = obj.box_distance(vertices) < 0.02
        low = near & torch.as_tensor(truth < 0.002)
        assert bool(low.any()) and bool((torch.as_tensor(truth) < 0).any())
        np.testing.assert_allclose(got.signed[low], truth[low.numpy()], atol=5e-5)  # float32 core vs trimesh
        # elsewhere a lower bound that costs nothing in eq. 11
        assert bool((got.signed[near] <= torch.as_tensor(truth)[near] + 5e-5).all())
        assert bool((got.signed[near & ~low] >= 0.002 - 2e-5).all())
        # eq. 11's first term by brute force: each object point's nearest vertex (cdist), its
        # normal (all of them, the sparse-product path), the reach of the vertices at the surface
        expected = []
        normals = losses.vertex_normals(vertices, faces)
        for t in range(len(vertices)):
            distance = torch.cdist(obj.points, vertices[t])
            nearest = distance.argmin(1)
            offset = obj.points - vertices[t, nearest]
            surface = vertices[t, torch.as_tensor(truth[t] < 0.002)]
            reach = torch.cdist(obj.points, surface).amin(1) if len(surface) else torch.full((len(obj.points),), 1.0)
            inside = (distance.amin(1) <= 0.025) & ((offset * normals[t, nearest]).sum(-1) < 0) & (reach <= 0.025)
            expected.append(torch.relu(offset[inside].norm(dim=-1) - 0.001).sum())
        # (a vertex within 1e-5 m of the 2 mm band may fall on either side of it: rtol 1e-3)
        np.testing.assert_allclose(got.object_in_hand, torch.stack(expected), rtol=5e-3, atol=1e-6)
        assert float(got.object_in_hand.sum()) > 0


def test_a_partial_finger_carries_its_distal_bone(anny_body, shaped):
    transl, rotations = random_poses(anny_body, 3, seed=4)
    index = next(finger for finger in anny_body.fingers if finger.name == "index")
    slots = list(index.joints[:2])  # the distal joint keeps its rotation and rides along
    frozen = shaped.freeze(transl, rotations, slots)
    new = axis_angle_to_matrix(torch.randn(3, 2, 3, generator=torch.Generator().manual_seed(2)).double() * 0.5).float()
    new.requires_grad_(True)
    out = shaped.forward_frozen(frozen, new)
    own = new.detach().requires_grad_(True)
    reference = shaped.forward_matrices(transl, rotations.index_copy(1, torch.tensor(slots), own))
    np.testing.assert_allclose(out.joints.detach(), reference.joints.detach(), atol=2e-6)
    np.testing.assert_allclose(out.hand_vertices.detach(), reference.hand_vertices.detach(), atol=2e-6)
    # the gradients through the carried distal bone (its vertices and tip) as through the whole body
    weights = torch.randn(out.hand_vertices.shape, generator=torch.Generator().manual_seed(3))
    (grad,) = torch.autograd.grad((out.hand_vertices * weights).sum() + out.joints[..., 30:, :].sum(), new)
    (grad_reference,) = torch.autograd.grad((reference.hand_vertices * weights).sum() + reference.joints[..., 30:, :].sum(), own)
    np.testing.assert_allclose(grad, grad_reference, rtol=1e-4, atol=1e-4)


def test_the_compiled_hand_queries_refuse_bad_input(hand_and_object, anny_body):
    hand, grasp_object, pose = hand_and_object
    obj = losses.ObjectInWorld.of(grasp_object, pose)
    mesh = obj.mesh
    points = np.ascontiguousarray(hand[0].numpy(), dtype=np.float32)
    known, known_at = np.full(len(points), -np.inf, dtype=np.float32), points.copy()
    args = (points, obj.rotation, obj.translation, obj.low, obj.high, 0.02, 0.002)
    values, directions, measured = mesh.bounded_signed_distances(*args, known, known_at)
    # what it measured equals the mesh's own signed distance there, and became the known bound
    there = np.isfinite(known)
    assert measured == int(there.sum()) > 0
    local = ((points - obj.translation.numpy()) @ obj.rotation.numpy())[there]
    np.testing.assert_allclose(values[there], mesh.signed_distance(local), atol=1e-6)
    np.testing.assert_allclose(known[there], values[there])
    with pytest.raises(TypeError, match="known must be a C-contiguous float32"):
        mesh.bounded_signed_distances(*args, known.astype(np.float64), known_at)
    with pytest.raises(ValueError, match="known"):
        mesh.bounded_signed_distances(*args, known[:-1].copy(), known_at)
    with pytest.raises(ValueError, match="finite"):
        bad = points.copy()
        bad[3, 1] = np.nan
        mesh.bounded_signed_distances(bad, *args[1:], known, known_at)
    from pykin_grasp import _core

    vertices = np.ascontiguousarray(hand[:2].numpy(), dtype=np.float32)
    faces = anny_body.hand_faces.numpy().astype(np.int64)
    surface = np.ones(vertices.shape[:2], dtype=bool)
    object_points = obj.points.numpy()
    point_start, points = np.array([0, 2, 4], dtype=np.int64), np.array([0, 1, 2, 3], dtype=np.int64)
    reference_start, references = np.array([0, 1, 2], dtype=np.int64), np.array([0, 1], dtype=np.int64)

    def inside(motions, flags=surface, hand_faces=faces):
        return _core.object_points_in_hand(vertices, flags, hand_faces, motions, 0.001, 0.025)

    frame, point, vertex = inside([(point_start, points, reference_start, references, object_points)])
    assert frame.dtype == point.dtype == vertex.dtype == np.int64 and len(frame) == len(point) == len(vertex)
    with pytest.raises(ValueError, match="point_start/points"):  # an object point that is not there
        inside([(point_start, np.array([0, 1, 2, 5000]), reference_start, references, object_points)])
    with pytest.raises(ValueError, match="reference_start/references"):  # offsets for three frames
        inside([(point_start, points, np.array([0, 1, 1, 2]), references, object_points)])
    with pytest.raises(ValueError, match="motions"):  # three motions of two frames
        inside([(point_start, points, reference_start, references, object_points)] * 3)
    with pytest.raises(ValueError, match="at_surface"):
        inside([(point_start, points, reference_start, references, object_points)], flags=surface[:1])
    with pytest.raises(ValueError, match="faces"):
        inside([(point_start, points, reference_start, references, object_points)], hand_faces=faces + 10000)
    found = _core.hand_candidates(vertices, surface, surface, np.array([1, 0]), object_points, 0.001, 0.025, 0.006)
    assert [len(a) for a in (found[0], found[2])] == [3, 3] and len(found[3]) == 2 * vertices.shape[1]
    with pytest.raises(ValueError, match="frames"):
        _core.hand_candidates(vertices, surface, surface, np.array([2]), object_points, 0.001, 0.025, 0.006)
    with pytest.raises(ValueError, match="near_box"):
        _core.hand_candidates(vertices, surface, surface[:1], np.array([0]), object_points, 0.001, 0.025, 0.006)


def test_the_summed_energies_equal_their_autograd_composition(anny_body, hand_and_object):
    """HandObjectQueries.energies (numpy terms, one graph node) against the same terms composed
    from the differentiable distances of __call__, values and gradients, over moving hands."""
    hand, grasp_object, pose = hand_and_object
    obj = losses.ObjectInWorld.of(grasp_object, pose)
    faces = anny_body.hand_faces
    groups = [torch.arange(100 * g, 100 * g + 60) for g in range(4)]  # four "fingers" of 60 vertices
    always = torch.zeros(hand.shape[:2], dtype=torch.bool)
    always[-1, torch.cat(groups)] = True
    composed = losses.HandObjectQueries(obj, faces, tolerance=0.001, always=always)
    fused = losses.HandObjectQueries(obj, faces, tolerance=0.001)  # measures only the pads that may be nearest
    g = torch.Generator().manual_seed(7)
    vertices = hand.clone()
    for step in range(4):
        vertices = vertices + 0.003 * torch.randn(vertices.shape[:-1] + (1,), generator=g) * torch.randn(3, generator=g)
        weights = torch.tensor([1.0, 2.0, 50.0])
        a = vertices.clone().requires_grad_(True)
        distances = composed(a)
        expected = torch.stack([
            distances.object_in_hand.sum(),
            losses.tolerant_penetration(distances.signed, 0.001).sum(),
            losses.finger_contact(distances.signed[-1], groups, 4).sum(),
        ])
        (expected * weights).sum().backward()
        b = vertices.clone().requires_grad_(True)
        got = fused.energies(b, groups, 4)
        got = torch.stack([got.into_hand, got.penetration, got.contact])
        (got * weights).sum().backward()
        assert float(expected[0].detach()) > 0 and float(expected[1].detach()) > 0
        np.testing.assert_allclose(got.detach(), expected.detach(), rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(b.grad, a.grad, rtol=1e-5, atol=1e-6)


def test_the_finger_terms_in_numpy_equal_the_torch_terms(anny_body, shaped):
    """``losses.finger_energies`` (eqs. 13-14 of several windows, one graph node) against
    ``finger_separation`` and ``joint_speed_floor`` composed by torch: values and gradients, with
    fingers close enough to break the 1.2 cm gap and hand joints slower than the reference."""
    from pykin_grasp.post.hand import FINGER_CHAINS, HAND_JOINTS

    B, L = 3, 6
    transl, rotations = random_poses(anny_body, B * L, seed=7, scale=0.5)
    joints = shaped.forward_matrices(transl, rotations).joints.reshape(B, L, -1, 3).detach()
    g = torch.Generator().manual_seed(8)
    joints = (joints + 0.004 * torch.randn(joints.shape, generator=g)).requires_grad_(True)
    hand = list(HAND_JOINTS)
    reference = torch.cat([joints.detach()[:, :1, hand], joints.detach()[:, :, hand]], dim=1)
    reference = reference + 0.01 * torch.randn(reference.shape, generator=g)
    got = losses.finger_energies(joints, FINGER_CHAINS, 0.012, HAND_JOINTS, reference)
    weights = torch.tensor([[1.0, 2.0], [0.5, -1.0], [3.0, 0.25]])
    (grad,) = torch.autograd.grad((got * weights).sum(), joints)
    own = joints.detach().clone().requires_grad_(True)
    expected = torch.stack([
        torch.stack([
            losses.finger_separation(own[b], FINGER_CHAINS, 0.012).sum(),
            losses.joint_speed_floor(torch.cat([reference[b, :1], own[b][:, hand]]), reference[b]),
        ])
        for b in range(B)
    ])
    (grad_expected,) = torch.autograd.grad((expected * weights).sum(), own)
    assert float(expected.detach()[:, 0].min()) > 0 and float(expected.detach()[:, 1].min()) > 0  # both terms active
    np.testing.assert_allclose(got.detach(), expected.detach(), rtol=1e-5, atol=1e-7)
    # (torch's terms run in float32: unit vectors between points a few mm apart carry ~1e-5 of error)
    np.testing.assert_allclose(grad, grad_expected, rtol=1e-4, atol=5e-5)


def test_the_turned_rotations_equal_the_matrix_exponential():
    """p3's turns base @ exp(K(w)) and their gradient in w (one numpy node) against torch's
    ``matrix_exp`` differentiated by autograd, including turns of 1e-6 rad and 0."""
    from pykin_grasp.post.hand import _Turned

    g = torch.Generator().manual_seed(0)
    w = torch.randn(40, 3, generator=g, dtype=torch.float64) * 0.7
    w[:5] *= 1e-6
    w[5] = 0.0
    base = axis_angle_to_matrix(torch.randn(40, 3, generator=g, dtype=torch.float64))
    weights = torch.randn(40, 3, 3, generator=g, dtype=torch.float64)
    ours = w.clone().requires_grad_(True)
    turned = _Turned.apply(ours, base)
    (grad,) = torch.autograd.grad((turned * weights).sum(), ours)
    theirs = w.clone().requires_grad_(True)
    zero = torch.zeros_like(theirs[:, 0])
    K = torch.stack([zero, -theirs[:, 2], theirs[:, 1], theirs[:, 2], zero, -theirs[:, 0], -theirs[:, 1], theirs[:, 0], zero], -1)
    reference = base @ torch.linalg.matrix_exp(K.reshape(40, 3, 3))
    (grad_reference,) = torch.autograd.grad((reference * weights).sum(), theirs)
    np.testing.assert_allclose(turned.detach(), reference.detach(), atol=1e-12)
    np.testing.assert_allclose(grad, grad_reference, atol=1e-10)


def test_the_contact_term_measures_only_the_pads_that_may_be_nearest(anny_body, shaped, hand_and_object):
    """Eq. 12 from ``energies`` (bounds: only the finger vertices that may be among their
    finger's 4 nearest are measured) equals the term over every finger vertex measured, on a hand
    next to the mug moving 0.5 mm per step, while most vertices are skipped."""
    from pykin_grasp.body.model import ROLES
    from pykin_grasp.post.hand import FINGER_CHAINS

    hand, grasp_object, pose = hand_and_object
    obj = losses.ObjectInWorld.of(grasp_object, pose)
    faces = anny_body.hand_faces
    near_hand = hand[:1].repeat(3, 1, 1)  # the pose next to the mug, as the window's last frame
    with torch.no_grad():  # the fixture's first pose
        joints = shaped.forward_matrices(*(x[:1] for x in random_poses(anny_body, 4, seed=3, scale=0.15))).joints[0]
    owner = losses.finger_vertex_groups(near_hand[-1], joints, FINGER_CHAINS, ROLES.index("right_wrist"))
    groups = [torch.nonzero(owner == g).flatten() for g in range(4)]
    always = torch.zeros(near_hand.shape[:2], dtype=torch.bool)
    always[-1, torch.cat(groups)] = True
    composed = losses.HandObjectQueries(obj, faces, tolerance=0.001, always=always)
    fused = losses.HandObjectQueries(obj, faces, tolerance=0.001)
    g = torch.Generator().manual_seed(11)
    vertices, skipped = near_hand.clone(), []
    for step in range(6):
        vertices = vertices + 0.0005 * torch.randn(3, generator=g)
        a = vertices.clone().requires_grad_(True)
        expected = losses.finger_contact(composed(a).signed[-1], groups, 4).sum()
        expected.backward()
        wanted = fused._contact_candidates(np.ascontiguousarray(vertices.numpy()), groups, 4)
        skipped.append(len(torch.cat(groups)) - int(wanted.sum()))
        b = vertices.clone().requires_grad_(True)
        got = fused.energies(b, groups, 4).contact
        got.backward()
        np.testing.assert_allclose(float(got.detach()), float(expected.detach()), rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(b.grad, a.grad, rtol=1e-5, atol=1e-7)
    assert float(expected.detach()) > 0 and max(skipped) > len(torch.cat(groups)) // 2


def test_the_subtree_backward_through_a_branching_subtree(anny_body, shaped):
    """``forward_frozen``'s written-out backward where the changing slots sit on a branching
    subtree (spine1 carries both arms, the head and both hands) and along one chain (shoulder,
    elbow, wrist, a finger), against the full forward's autograd: every joint and hand vertex
    weighted."""
    from pykin_grasp.body.model import ROLES

    transl, rotations = random_poses(anny_body, 5, seed=12)
    slots = [ROLES.index(name) for name in ("spine1", "right_shoulder", "right_elbow", "right_wrist", "right_index1")]
    frozen = shaped.freeze(transl, rotations, slots)
    g = torch.Generator().manual_seed(13)
    new = axis_angle_to_matrix(torch.randn(5, len(slots), 3, generator=g).double() * 0.5).float().requires_grad_(True)
    out = shaped.forward_frozen(frozen, new)
    own = new.detach().requires_grad_(True)
    reference = shaped.forward_matrices(transl, rotations.index_copy(1, torch.tensor(slots), own))
    np.testing.assert_allclose(out.joints.detach(), reference.joints.detach(), atol=2e-6)
    np.testing.assert_allclose(out.hand_vertices.detach(), reference.hand_vertices.detach(), atol=2e-6)
    weights = torch.randn(reference.hand_vertices.shape, generator=g)
    joint_weights = torch.randn(reference.joints.shape, generator=g)
    (grad,) = torch.autograd.grad((out.hand_vertices * weights).sum() + (out.joints * joint_weights).sum(), new)
    (grad_reference,) = torch.autograd.grad((reference.hand_vertices * weights).sum() + (reference.joints * joint_weights).sum(), own)
    np.testing.assert_allclose(grad, grad_reference, rtol=1e-4, atol=1e-4)


def test_stacked_energies_of_several_motions_equal_each_alone(anny_body, hand_and_object):
    """``losses.stacked_energies`` (every motion's terms, their object-in-hand searches as one
    compiled call over all motions' frames) against each motion's ``energies`` alone, values
    and gradients, over a few moving steps: three motions, two objects, one of them away from its
    hands (no frame at the surface)."""
    hand, grasp_object, pose = hand_and_object
    faces = anny_body.hand_faces
    bottle = objects.load("bottle")
    far = pose.copy()
    far[:3, 3] += 1.0
    placed = [(grasp_object, pose), (bottle, pose), (grasp_object, far)]
    groups = [torch.arange(100 * g, 100 * g + 60) for g in range(4)]

    def queries():
        return [losses.HandObjectQueries(losses.ObjectInWorld.of(o, p), faces, tolerance=0.001) for o, p in placed]

    stacked, alone = queries(), queries()
    g = torch.Generator().manual_seed(17)
    windows = hand.repeat(3, 1, 1)
    for step in range(3):
        windows = windows + 0.002 * torch.randn(windows.shape[:-1] + (1,), generator=g) * torch.randn(3, generator=g)
        a = windows.clone().requires_grad_(True)
        got = losses.stacked_energies(stacked, a, [groups] * 3, 4)
        weights = torch.tensor([[1.0, 2.0, 50.0]]).expand(3, 3)
        (got * weights).sum().backward()
        T = len(hand)
        for b, query in enumerate(alone):
            own = windows[b * T : (b + 1) * T].clone().requires_grad_(True)
            e = query.energies(own, groups, 4)
            expected = torch.stack([e.into_hand, e.penetration, e.contact])
            (expected * weights[0]).sum().backward()
            np.testing.assert_allclose(got[b].detach(), expected.detach(), rtol=1e-6, atol=1e-9)
            np.testing.assert_allclose(a.grad[b * T : (b + 1) * T], own.grad, rtol=1e-6, atol=1e-9)
    assert float(got.detach()[:2, 0].min()) > 0 and float(got.detach()[2, :2].abs().max()) == 0.0
