"""Target grasp poses on procedural objects: contact, penetration, feet, table, determinism.

Every number checked here is recomputed from the final pose with an independent tool (trimesh for
distances, manifold3d for the exact volume, python-fcl for the table), not read from the report.
"""

import fcl
import manifold3d
import numpy as np
import pytest
import torch
import trimesh

from pykin_grasp import grasp, objects
from pykin_grasp.grasp import losses
from pykin_grasp.grasp.rig import CONTACT_FINGERS

# (object, object seed, direction from the character (rad), table height (m), object yaw (rad)):
# tables from 0.52 to 1.10 m, objects ahead, to the left, to the right and behind the character
CASES = [
    ("can", 2, 2.8, 1.08, 0.5),
    ("donut", 3, -2.5, 0.55, 1.0),
    ("toothpaste", 1, -0.2, 1.10, 2.0),
    ("mug", 0, 0.33, 0.66, -2.88),
    ("bottle", 1, -1.16, 0.99, 2.59),
    ("bowl", 3, 1.04, 0.99, -3.12),
    ("box", 4, 0.86, 0.52, 1.44),
    ("apple", 6, -0.48, 0.75, -2.96),
    ("camera", 9, 1.15, 0.91, 0.95),
]


@pytest.fixture(scope="module")
def results(anny_body):
    torch.set_num_threads(1)
    out = {}
    for name, object_seed, direction, height, yaw in CASES:
        # yaw + pi: the cases were chosen when the character faced +Y; with the -Y facing the same
        # object turn relative to the character is the listed yaw plus a half turn.
        scene = objects.place_on_table(objects.load(name, seed=object_seed), distance=1.0, direction=direction, height=height, yaw=yaw + np.pi)
        out[name] = (scene, grasp.target_pose(anny_body, scene, seed=0))
    return out


def _pad_distances_mm(scene, target, anny_body):
    """Per contact finger, the trimesh distance (mm) of its pad to the surface, 0 if a pad vertex is inside."""
    from pykin_grasp.grasp.target import _rig_for

    rig = _rig_for(anny_body, anny_body.default_shape())
    mesh = scene.object_mesh()
    hand = target.hand_vertices.numpy().astype(np.float64)
    distances = {}
    for name in CONTACT_FINGERS:
        pad = hand[rig.pad_vertex_ids[name]]
        _, distance, _ = trimesh.proximity.closest_point(mesh, pad)
        inside = mesh.contains(pad)
        distances[name] = 0.0 if inside.any() else float(distance.min() * 1000)
    return distances


@pytest.mark.parametrize("case", [case[0] for case in CASES])
def test_at_least_three_fingers_touch_the_object(case, results, anny_body):
    scene, target = results[case]
    distances = _pad_distances_mm(scene, target, anny_body)
    touching = [name for name, distance in distances.items() if distance <= 5.0]
    assert len(touching) >= 3, distances
    assert target.report.fingers_in_contact == len(touching)
    for name in CONTACT_FINGERS:
        assert target.report.contact_mm[name] == pytest.approx(distances[name], abs=0.05)


@pytest.mark.parametrize("case", [case[0] for case in CASES])
def test_hand_barely_enters_the_object(case, results, anny_body):
    scene, target = results[case]
    hand = manifold3d.Manifold(manifold3d.Mesh(
        vert_properties=target.hand_vertices.numpy().astype(np.float32),
        tri_verts=anny_body.hand_faces.numpy().astype(np.uint32)))
    world_object = scene.object_mesh()
    solid = manifold3d.Manifold(manifold3d.Mesh(
        vert_properties=world_object.vertices.astype(np.float32), tri_verts=world_object.faces.astype(np.uint32)))
    exact_cm3 = (hand ^ solid).volume() * 1e6
    assert exact_cm3 < 1.5
    assert target.report.penetration_exact_cm3 == pytest.approx(exact_cm3, abs=0.01)
    assert target.report.penetration_voxel_cm3 < 3.0


@pytest.mark.parametrize("case", [case[0] for case in CASES])
def test_feet_stay_on_the_ground_and_the_body_clear_of_the_table(case, results, anny_body):
    scene, target = results[case]
    standing = anny_body.forward(anny_body.standing_pose()).joints
    feet = list(anny_body.feet)
    np.testing.assert_allclose(target.joints[feet, 2].numpy(), standing[feet, 2].numpy(), atol=0.01)
    assert target.report.foot_height_error_m < 0.01
    # every solid of the furniture (a table's top and legs)
    boxes = [fcl.CollisionObject(fcl.Box(*(2 * np.asarray(solid.half))), fcl.Transform(solid.transform()[:3, :3], solid.transform()[:3, 3]))
             for solid in scene.table.solids()]  # fmt: skip
    hand_joints = set(anny_body.hand_joints) | {finger.tip for finger in anny_body.fingers}
    wrist = anny_body.arm_chain[2]
    for joint in range(target.joints.shape[0]):
        if joint in hand_joints or joint == wrist:
            continue
        probe = fcl.CollisionObject(fcl.Sphere(0.02), fcl.Transform(target.joints[joint].numpy().astype(np.float64)))
        assert not any(fcl.collide(probe, box, fcl.CollisionRequest(), fcl.CollisionResult()) for box in boxes), anny_body.joint_names[joint]


@pytest.mark.parametrize("case", [case[0] for case in CASES])
def test_pose_is_finite_and_reported_as_reached(case, results):
    _, target = results[case]
    for field in target.pose.fields():
        assert torch.isfinite(field).all()
    assert torch.isfinite(target.joints).all() and torch.isfinite(target.hand_vertices).all()
    assert target.report.reached
    assert 0 <= target.report.candidate < len(target.frames)
    assert target.report.geometry_time_s <= target.report.time_s


def test_fingers_do_not_pass_through_each_other(results, anny_body):
    for _, target in results.values():
        chains = [list(finger.joints) + [finger.tip] for finger in anny_body.fingers]
        for a in range(len(chains)):
            for b in range(a + 1, len(chains)):
                gaps = torch.cdist(target.joints[chains[a][1:]], target.joints[chains[b][1:]])
                # bone centre lines closer than about a finger's width would mean skins passing through
                assert gaps.min() > 0.010


def test_the_pose_is_the_body_models_own(results, anny_body):
    _, target = results["mug"]
    again = anny_body.forward(target.pose)
    torch.testing.assert_close(again.joints, target.joints)
    torch.testing.assert_close(again.hand_vertices, target.hand_vertices)


def test_same_seed_same_pose(anny_body, results):
    scene, first = results["box"]
    again = grasp.target_pose(anny_body, scene, seed=0)
    torch.testing.assert_close(again.pose.to_vector(), first.pose.to_vector(), atol=0, rtol=0)


def test_batched_target_poses_equal_one_by_one(anny_body, results):
    """target_poses optimises the candidates of all requests as one batch; each result must be
    target_pose's for its request bit for bit (per-request objects and tables, a scene without a
    table, and a second body shape, which goes into a batch of its own)."""
    floating = objects.Scene(objects.load("bottle", seed=1), objects.yaw_transform(0.4, (0.3, -0.9, 0.95)))
    shape = anny_body.random_shapes(1, seed=1)
    requests = [grasp.TargetRequest(results[name][0], seed=0) for name in ("mug", "donut", "camera")]
    requests += [grasp.TargetRequest(floating, seed=3), grasp.TargetRequest(results["bottle"][0], shape=shape, seed=0)]
    alone = [results[name][1] for name in ("mug", "donut", "camera")]
    alone += [grasp.target_pose(anny_body, r.scene, shape=r.shape, seed=r.seed) for r in requests[3:]]
    batched = grasp.target_poses(anny_body, requests)
    for many, one in zip(batched, alone):
        torch.testing.assert_close(many.pose.to_vector(), one.pose.to_vector(), atol=0, rtol=0)
        torch.testing.assert_close(many.hand_vertices, one.hand_vertices, atol=0, rtol=0)
        assert many.report.candidate_scores == one.report.candidate_scores
        assert many.report.contact_mm == one.report.contact_mm and many.report.iterations == one.report.iterations
    # a bad request is named, before any optimisation
    high = objects.place_on_table(objects.load("mug"), distance=1.0, direction=0.0, height=2.6, yaw=0.0)
    with pytest.raises(ValueError, match="request 1: object out of reach"):
        grasp.target_poses(anny_body, [requests[0], grasp.TargetRequest(high)])
    with pytest.raises(TypeError, match="request 0: requests must hold grasp.TargetRequest"):
        grasp.target_poses(anny_body, [results["mug"][0], requests[0]])
    with pytest.raises(ValueError, match="at least one"):
        grasp.target_poses(anny_body, [])


def test_object_out_of_reach_raises_or_is_flagged(anny_body):
    mug = objects.load("mug")
    high = objects.place_on_table(mug, distance=1.0, direction=0.0, height=2.6, yaw=0.0)
    with pytest.raises(ValueError, match="out of reach"):
        grasp.target_pose(anny_body, high, seed=0)
    low = objects.Scene(mug, objects.yaw_transform(0.0, (0.0, 0.8, 0.0)))
    with pytest.raises(ValueError, match="out of reach"):
        grasp.target_pose(anny_body, low, seed=0)
    # far behind the near edge of a deep table: a best effort, flagged
    deep = objects.Table(height=0.9, size=(1.0, 2.0), center=(0.0, 1.5))
    behind = objects.Scene(mug, objects.yaw_transform(0.0, (0.0, 1.6, 0.9)), table=deep)
    target = grasp.target_pose(anny_body, behind, seed=0, settings=grasp.GraspSettings(grasp_steps=5))
    assert not target.report.reached
    assert torch.isfinite(target.joints).all()


def test_bad_input_raises(anny_body):
    scene = objects.place_on_table(objects.load("can"), distance=1.0, direction=0.0, height=0.8, yaw=0.0)
    with pytest.raises(TypeError, match="objects.Scene"):
        grasp.target_pose(anny_body, scene.obj)
    with pytest.raises(TypeError, match="init_pose"):
        grasp.target_pose(anny_body, scene, init_pose=np.zeros(3))
    with pytest.raises(ValueError, match="shape"):
        grasp.target_pose(anny_body, scene, shape=torch.full((1, anny_body.shape_size), float("nan")))


def test_another_body_shape_grasps_too(anny_body):
    shape = anny_body.random_shapes(1, seed=1)
    scene = objects.place_on_table(objects.load("bottle", seed=0), distance=1.0, direction=0.5, height=0.8, yaw=0.0)
    target = grasp.target_pose(anny_body, scene, shape=shape, seed=0)
    assert target.report.reached
    again = anny_body.forward(target.pose, shape)
    torch.testing.assert_close(again.hand_vertices, target.hand_vertices)


def test_reached_fails_an_unmeasured_exact_volume():
    """A NaN exact volume (the posed hand not a manifold3d manifold) must not pass as reached."""
    from pykin_grasp.grasp.target import grasp_reached

    assert grasp_reached(4, 0.2, 0.05)
    assert not grasp_reached(4, float("nan"), 0.05)
    assert not grasp_reached(4, 1.5, 0.05) and not grasp_reached(2, 0.2, 0.05) and not grasp_reached(4, 0.2, -0.006)
    assert grasp_reached(4, 0.2, -0.004) and not grasp_reached(4, 0.2, float("nan"))


def test_the_coordinatewise_point_geometry_equals_torchs():
    """losses.to_frame / box_outside / row_norm (written per coordinate for speed) against the
    broadcast matmul and norm they replace, values and gradients; inside the box the distance
    is 0 with a zero gradient (no NaN from sqrt at 0)."""
    g = torch.Generator().manual_seed(4)
    points = (torch.randn(5, 40, 3, generator=g) * 0.03).requires_grad_(True)
    rotation = torch.linalg.qr(torch.randn(5, 3, 3, generator=g)).Q
    translation = torch.randn(5, 1, 3, generator=g) * 0.05
    low, high = -torch.rand(5, 1, 3, generator=g) * 0.05, torch.rand(5, 1, 3, generator=g) * 0.05
    local = losses.to_frame(points, rotation[:, None], translation)
    reference = (points - translation) @ rotation
    torch.testing.assert_close(local, reference, atol=1e-6, rtol=0)
    outside = losses.box_outside(local, low, high)
    expected = (torch.relu(low - reference) + torch.relu(reference - high)).norm(dim=-1)
    torch.testing.assert_close(outside, expected, atol=1e-6, rtol=0)
    inside = outside == 0
    assert 0 < int(inside.sum()) < inside.numel()
    (grad,) = torch.autograd.grad(outside.sum(), points)
    (expected_grad,) = torch.autograd.grad(expected.sum(), points)
    assert torch.isfinite(grad).all() and (grad[inside] == 0).all()
    torch.testing.assert_close(grad, expected_grad, atol=1e-5, rtol=1e-5)
    vectors = torch.randn(7, 3, generator=g)
    torch.testing.assert_close(losses.row_norm(vectors), vectors.norm(dim=-1), atol=1e-6, rtol=0)


# (furniture kind, object, object seed, direction (rad), top height (m)): one stance per kind,
# legs under a table's top, a hand's breadth from a counter, under a shelf.
FURNITURE_CASES = [("table", "mug", 0, 0.3, 0.72), ("counter", "bottle", 1, -0.4, 0.92), ("shelf", "can", 2, 0.2, 1.0)]


def _body_meets_shrunk_solids(vertices: np.ndarray, faces: np.ndarray, table, inset: float = 0.005) -> list[int]:
    """Indices of the furniture's solids that the body mesh (V, 3) meets once each is shrunk by
    ``inset`` m on every side (python-fcl, triangles against a box): some part of the body is
    deeper than ``inset`` in those."""
    mesh = fcl.BVHModel()
    mesh.beginModel(len(vertices), len(faces))
    mesh.addSubModel(vertices.astype(np.float64), faces.astype(np.int32))
    mesh.endModel()
    body_object = fcl.CollisionObject(mesh, fcl.Transform())
    met = []
    for index, solid in enumerate(table.solids()):
        transform = solid.transform()
        box = fcl.CollisionObject(fcl.Box(*(2 * (np.asarray(solid.half) - inset))), fcl.Transform(transform[:3, :3], transform[:3, 3]))
        if fcl.collide(body_object, box, fcl.CollisionRequest(), fcl.CollisionResult()):
            met.append(index)
    return met


@pytest.mark.parametrize("kind, name, object_seed, direction, height", FURNITURE_CASES)
def test_the_whole_body_of_the_target_clears_each_furniture_kind(anny_body, kind, name, object_seed, direction, height):
    """The target's posed full mesh (the body model's forward of the returned pose) is nowhere
    deeper than 5 mm in a solid (fcl), its reported clearance is the mesh's smallest box distance
    (trimesh's signed distance to the solids' boxes, an independent tool), and the stance is close
    to the furniture, as a person stands to grasp."""
    torch.set_num_threads(1)
    scene = objects.place_on_table(objects.load(name, seed=object_seed), distance=1.1, direction=direction, height=height, yaw=0.7, seed=3, kind=kind)
    target = grasp.target_pose(anny_body, scene, seed=0)
    assert target.report.reached, target.report
    with torch.no_grad():
        vertices = anny_body.forward(target.pose, vertices=True).vertices.double().numpy().reshape(-1, 3)
    assert _body_meets_shrunk_solids(vertices, anny_body.faces.numpy(), scene.table) == []
    # trimesh (positive inside) on the vertices near a solid: the deepest against the report
    near = vertices[scene.table.signed_distance(vertices) < 0.05]
    if len(near):
        inside = max(trimesh.proximity.signed_distance(box.mesh(), near).max() for box in scene.table.solids())
        assert target.report.table_clearance_m == pytest.approx(-inside, abs=2e-4)
    else:
        assert target.report.table_clearance_m >= 0.05
    # the stance: the legs and the belly (below the top) come close, a counter's closed face
    # within a hand's breadth (and a swung knee's room); never inside
    lower = vertices[vertices[:, 2] < scene.table.height - 0.05]  # not the grasping hand
    gap = float(scene.table.signed_distance(lower).min())
    assert -0.005 <= gap <= (0.15 if kind == "counter" else 0.10), gap
