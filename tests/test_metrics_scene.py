"""Body-table collision (python-fcl) against an independent check: the signed distance of every
posed body vertex to the table box, computed here from the full-mesh forward."""

import numpy as np
import pytest
import torch

from pykin_grasp.body import Pose
from pykin_grasp.metrics.scene import TableCollider
from pykin_grasp.objects import Table


def vertex_depths(bm, shape, X, table):
    """Per frame the smallest signed distance (m, negative inside) of a body vertex to the box."""
    with torch.no_grad():
        vertices = bm.forward(Pose.from_vector(X, bm), shape, vertices=True).vertices.double().numpy()
    transform = table.transform()
    local = (vertices - transform[:3, 3]) @ transform[:3, :3]
    excess = np.abs(local) - table.half_extents()
    sdf = np.linalg.norm(np.maximum(excess, 0), axis=-1) + np.minimum(excess.max(-1), 0)
    return sdf.min(axis=1)


@pytest.fixture(scope="module")
def approach(anny_body):
    """The standing character gliding 0.6 m forwards (-y, its facing) in 24 frames into a
    0.75 m table whose near edge its front reaches after about two thirds of the way."""
    bm = anny_body
    shape = bm.default_shape().reshape(-1)
    X = bm.standing_pose(shape).to_vector().repeat(24, 1).clone()
    X[:, 1] -= torch.linspace(0.0, 0.6, 24)
    with torch.no_grad():
        start = bm.forward(Pose.from_vector(X[0], bm), shape, vertices=True).vertices
    front = float(start[:, 1].min())  # the body's most forward point at the start
    table = Table(height=0.75, size=(1.2, 0.6), center=(0.0, front - 0.45 - 0.3), yaw=0.2)
    return bm, shape, X, table


def test_walking_into_a_table_is_caught_on_the_right_frames_with_the_right_depth(approach):
    bm, shape, X, table = approach
    shaped = bm.with_shape(shape)
    with torch.no_grad():
        joints = shaped.forward(Pose.from_vector(X, bm)).joints.double().numpy()
    result = TableCollider(shaped).collide(Pose.from_vector(X, bm), joints, table)
    reference = vertex_depths(bm, shape, X, table)
    inside = reference < -0.002
    clear = reference > 0.015  # a vertex-free crossing needs a vertex within a triangle's size
    assert inside.sum() >= 4 and clear.sum() >= 4  # the motion really goes from clear to inside
    assert result.in_collision[inside].all() and not result.in_collision[clear].any()
    np.testing.assert_allclose(result.depth_m[inside], -reference[inside], atol=0.002)
    assert result.share == pytest.approx(result.in_collision.mean())
    assert result.max_depth_cm == pytest.approx(100 * result.depth_m.max())
    assert result.frames_posed < len(X)  # the far frames were cleared by their joints alone


def test_a_motion_clear_of_the_table_reports_zero(approach):
    bm, shape, X, table = approach
    shaped = bm.with_shape(shape)
    clear = X[:6]
    with torch.no_grad():
        joints = shaped.forward(Pose.from_vector(clear, bm)).joints.double().numpy()
    assert vertex_depths(bm, shape, clear, table).min() > 0.1
    result = TableCollider(shaped).collide(Pose.from_vector(clear, bm), joints, table)
    assert result.share == 0.0 and result.max_depth_cm == 0.0 and not result.in_collision.any()
    assert result.frames_posed == 0


def test_the_harness_reports_the_table_columns(approach):
    from pykin_grasp.metrics import harness
    from pykin_grasp.motion import table_to_array

    bm, shape, X, table = approach
    item = {
        "X": X,
        "joints": torch.zeros(len(X), 42, 3),
        "target_X": X[-1],
        "shape": shape,
        "body_backend": "anny",
        "object_name": "mug",
        "object_pose": np.eye(4),
        "table": table_to_array(table),
        "length": len(X),
    }
    no_table = item | {"table": np.full(6, np.nan)}
    report = harness.evaluate([item, no_table], "data", bm, object_for=lambda ref: None, progress=False)
    results = report.per_sequence["data"]
    reference = vertex_depths(bm, shape, X, table)
    assert results[0].table_collision_share == pytest.approx((reference < 0).mean(), abs=1.5 / len(X))
    assert results[0].table_depth_cm == pytest.approx(-100 * reference.min(), abs=0.2)
    assert results[1].table_collision_share is None and results[1].table_depth_cm is None
    row = report.rows[0]
    assert row.table_collision_share == pytest.approx(results[0].table_collision_share)
    assert row.table_max_depth_cm == pytest.approx(results[0].table_depth_cm)
    assert "table coll. frames / depth (cm)" in str(report)


def box_sdf(points, transform, half):
    local = (points - transform[:3, 3]) @ transform[:3, :3]
    excess = np.abs(local) - half
    return np.linalg.norm(np.maximum(excess, 0), axis=-1) + np.minimum(excess.max(-1), 0)


def test_the_compiled_skinning_reproduces_the_body_models_own_vertices(approach):
    """``_core.skinned_box_contacts`` from ``ShapedBody.bone_transforms`` against the full-mesh
    forward of a posed motion: with every vertex within reach, each frame with a vertex inside has
    the full mesh's deepest vertex, for boxes at the table, at the right hand and at a foot; the
    corners of the triangles it hands to fcl are the body model's vertices of that frame."""
    from pykin_grasp import _core
    from pykin_grasp.objects import Table

    bm, shape, X, table = approach
    shaped = bm.with_shape(shape)
    generator = torch.Generator().manual_seed(0)
    moved = X.clone()
    moved[:, 9:] += 0.3 * torch.randn(moved[:, 9:].shape, generator=generator, dtype=moved.dtype)  # bend every joint
    pose = Pose.from_vector(moved, bm)
    collider = TableCollider(shaped)
    with torch.no_grad():
        output = shaped.forward(pose, vertices=True)
        transforms = np.ascontiguousarray(shaped.bone_transforms(pose).double().numpy())
    reference = output.vertices.double().numpy()
    joints = output.joints.double().numpy()
    everywhere = np.full(reference.shape[1], np.inf)
    hand = joints[:, bm.hand_joints[0]].mean(axis=0)
    foot = joints[:, bm.feet[0]].mean(axis=0)
    boxes = [table, Table(height=float(hand[2]), size=(0.2, 0.2), center=(float(hand[0]), float(hand[1])), yaw=0.5),
             Table(height=0.05, size=(0.3, 0.2), center=(float(foot[0]), float(foot[1])), yaw=-0.3)]  # fmt: skip
    boxes = [(box.transform(), np.asarray(box.half_extents(), dtype=np.float64)) for box in boxes]
    # and a 4 mm cube at the middle of the largest triangle in frame 5: no vertex inside, the
    # triangle through it (the core must hand it to fcl)
    face = int(np.argmax(collider.edge_length))
    middle = np.eye(4)
    middle[:3, 3] = reference[5][collider.faces[face]].mean(axis=0)
    boxes.append((middle, np.full(3, 0.002)))
    frames_inside = 0
    for transform, half in boxes:
        to_local = np.c_[transform[:3, :3].T, -transform[:3, :3].T @ transform[:3, 3]]
        deepest, triangle_frame, triangles = _core.skinned_box_contacts(
            collider._rest, collider._weight_start, collider._weight_bone, collider._weight, transforms,
            np.zeros((len(X), joints.shape[1])), collider.nearest_joint, everywhere, *collider._patches,
            collider._faces, collider._face_start, collider._vertex_faces, collider.edge_length, to_local, half,
        )
        nearest = box_sdf(reference, transform, half).min(axis=1)
        inside = nearest < 0
        frames_inside += inside.sum()
        # exact where a vertex is inside (the body model runs in float32); elsewhere a bound
        # from the patches that could come near
        np.testing.assert_allclose(deepest[inside], nearest[inside], atol=1e-6)
        assert (deepest[~inside] >= np.maximum(nearest[~inside] - 1e-6, 0)).all()
        for frame, corners in zip(triangle_frame, triangles):
            gap = np.linalg.norm(reference[frame][None] - corners[:, None], axis=-1).min(axis=1)
            assert (gap < 1e-5).all(), gap
            assert not inside[frame]
    assert frames_inside >= 10
    assert 5 in triangle_frame  # (the last box's)
    expected = reference[5][collider.faces[face]]
    assert any(np.abs(corners - expected).max() < 1e-5 for corners in triangles[triangle_frame == 5])


def test_the_compiled_forward_kinematics_reproduces_the_body_models_bone_transforms(approach):
    """``_core.bone_transforms`` (what the collider poses with) against ``ShapedBody.bone_transforms``
    on a motion that bends every joint."""
    from pykin_grasp import _core

    bm, shape, X, table = approach
    shaped = bm.with_shape(shape)
    generator = torch.Generator().manual_seed(1)
    moved = X.clone()
    moved[:, 3:] += 0.4 * torch.randn(moved[:, 3:].shape, generator=generator, dtype=moved.dtype)  # root and every joint
    pose = Pose.from_vector(moved, bm)
    collider = TableCollider(shaped)
    with torch.no_grad():
        expected = shaped.bone_transforms(pose).double().numpy()
        rotations = np.ascontiguousarray(pose.rotation_matrices().double().numpy())
    root = np.ascontiguousarray(pose.transl.double().numpy() + collider._root_head)
    np.testing.assert_allclose(_core.bone_transforms(rotations, *collider._tree, root), expected, atol=2e-6)  # float32 model
    slot, order, parent, offsets, heads, rotation_offsets = collider._tree
    with pytest.raises(ValueError, match="order and parent"):
        _core.bone_transforms(rotations, slot, order[::-1].copy(), parent, offsets, heads, rotation_offsets, root)
    with pytest.raises(ValueError, match="rotations"):
        _core.bone_transforms(rotations, *collider._tree, root[:-1].copy())


def test_the_compiled_core_refuses_bad_input(approach):
    from pykin_grasp import _core

    bm, shape, X, table = approach
    collider = TableCollider(bm.with_shape(shape))
    with torch.no_grad():
        transforms = np.ascontiguousarray(collider.shaped_body.bone_transforms(Pose.from_vector(X[:2], bm)).double().numpy())
    transform, half = table.transform(), np.asarray(table.half_extents(), dtype=np.float64)
    to_local = np.c_[transform[:3, :3].T, -transform[:3, :3].T @ transform[:3, 3]]
    joints = len(collider.joint_reach)
    topology = (collider._faces, collider._face_start, collider._vertex_faces, collider.edge_length, to_local, half)

    def call(transforms=transforms, joint_distance=np.zeros((2, joints)), nearest=collider.nearest_joint, patches=collider._patches):
        return _core.skinned_box_contacts(collider._rest, collider._weight_start, collider._weight_bone, collider._weight,
                                          transforms, joint_distance, nearest, collider.vertex_reach, *patches, *topology)  # fmt: skip

    assert len(call()[0]) == 2
    with pytest.raises(ValueError, match="transforms"):
        call(transforms=transforms[..., :3].copy())
    with pytest.raises(ValueError, match="joint_distance"):
        call(joint_distance=np.zeros((3, joints)))
    with pytest.raises(ValueError, match="nearest_joint"):
        call(nearest=np.full_like(collider.nearest_joint, joints))
    start, vertex, sphere, bone_start, bone = collider._patches
    with pytest.raises(ValueError, match="patch_bone"):
        call(patches=(start, vertex, sphere, bone_start, np.full_like(bone, transforms.shape[1])))
    with pytest.raises(ValueError, match="patch_sphere"):
        call(patches=(start, vertex, sphere[:, :3].copy(), bone_start, bone))
    with pytest.raises(ValueError, match="vertex_ids"):
        _core.posed_box_contacts(np.array([len(collider._rest)]), np.zeros((1, 3)), *topology)


def test_the_compiled_and_the_dense_paths_agree(approach):
    """The dense path (models with pose correctives, e.g. SMPL-X) forced on Anny gives the
    compiled path's frames and depths."""
    bm, shape, X, table = approach
    shaped = bm.with_shape(shape)
    pose = Pose.from_vector(X, bm)
    with torch.no_grad():
        joints = shaped.forward(pose).joints.double().numpy()
    compiled = TableCollider(shaped)
    dense = TableCollider(shaped)
    dense._compiled = False
    a, b = compiled.collide(pose, joints, table), dense.collide(pose, joints, table)
    assert a.in_collision.any()
    np.testing.assert_array_equal(a.in_collision, b.in_collision)
    np.testing.assert_allclose(a.depth_m, b.depth_m, atol=1e-6)  # float32 body model against float64 skinning
    assert a.frames_posed == b.frames_posed


def test_a_box_edge_through_a_triangle_with_no_vertex_inside_is_caught(approach):
    """fcl's part: a body triangle (posed by hand here) straddling the table's top edge, all three
    corners outside the box, is in collision; moved 1 cm clear of the edge it is not."""
    import fcl

    from pykin_grasp import _core
    from pykin_grasp.metrics.scene import _box_signed_distance

    bm, shape, X, table = approach
    collider = TableCollider(bm.with_shape(shape))
    face = int(np.argmax(collider.edge_length))  # the longest triangle: room around the edge
    ids = collider.faces[face].astype(np.int64)
    transform = table.transform()
    rotation, centre, half = transform[:3, :3], transform[:3, 3], table.half_extents()
    size = 0.3 * float(collider.edge_length[face])
    # In the box's frame: the top front edge runs along x at (y, z) = (-hy, hz); the triangle's
    # corners sit in front of the front face and above the top face, the edge pokes through it.
    corners = np.array([[-size, -half[1] - size, half[2] - size],
                        [size, -half[1] - size, half[2] - size],
                        [0.0, -half[1] + 2 * size, half[2] + 0.5 * size]])  # fmt: skip
    for shift, expected in ((0.0, True), (0.01 + size, False)):
        local_corners = corners + [0.0, -shift, shift]
        vertices = local_corners @ rotation.T + centre
        assert (_box_signed_distance(local_corners, half) > 0).all()  # no corner inside
        deepest, triangles = _core.posed_box_contacts(
            ids, vertices, collider._faces, collider._face_start, collider._vertex_faces, collider.edge_length,
            np.c_[rotation.T, -rotation.T @ centre], np.asarray(half, dtype=np.float64),
        )
        assert deepest > 0 and len(triangles) == expected  # the core hands fcl the crossing triangle only
        box = fcl.CollisionObject(fcl.Box(*(2 * half)), fcl.Transform(rotation, centre))
        # fcl's own verdict on the triangle, whether or not the core passed it on
        depth = collider._fcl_depth(vertices[None], box)
        assert (depth is not None) == expected, (shift, depth)


def test_a_second_character_shares_the_patch_grouping_with_balls_of_its_own_rest_mesh(anny_body):
    """The patches (the compiled core's bound) are grouped once per model; each character's balls
    must hold its own rest vertices, which move with the shape."""
    bm = anny_body
    first = TableCollider(bm.with_shape(bm.default_shape().reshape(-1)))
    second = TableCollider(bm.with_shape(bm.random_shapes(1, seed=3).reshape(-1)))
    assert first._patches[1] is second._patches[1]  # the same grouping
    assert not np.allclose(first._rest, second._rest)
    for collider in (first, second):
        start, vertex, sphere, _, _ = collider._patches
        owner = np.repeat(np.arange(len(sphere)), np.diff(start))
        gap = np.linalg.norm(collider._rest[vertex] - sphere[owner, :3], axis=1)
        assert (gap <= sphere[owner, 3] + 1e-12).all()
    assert np.sort(first._patches[1]).tolist() == list(range(len(first._rest)))  # every vertex once
