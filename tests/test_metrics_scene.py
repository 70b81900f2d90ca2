"""Body-furniture collision (``metrics.scene.TableCollider``) against an independent check: the
full-mesh forward of the body model posed every frame, its vertices' signed distances to each of
the furniture's boxes computed here from the box's own transform, and python-fcl's verdict on the
whole posed mesh against an ``fcl.Box`` per solid; for each kind (a table on legs, a counter, a
shelf), a contact with a table's leg alone, and the legroom under a table's top."""

import numpy as np
import pytest
import torch

from pykin_grasp.body import Pose
from pykin_grasp.metrics.scene import COLLISION_DEPTH_M, TableCollider
from pykin_grasp.objects import Table


def box_sdf(points, transform, half):
    """Signed distance (m, negative inside) of points (..., 3) to a box at ``transform`` (4, 4)."""
    local = (points - transform[:3, 3]) @ transform[:3, :3]
    excess = np.abs(local) - half
    return np.linalg.norm(np.maximum(excess, 0), axis=-1) + np.minimum(excess.max(-1), 0)


def full_mesh(bm, shape, X):
    """(T, V, 3) float64 the body model's own full-mesh forward of every frame."""
    with torch.no_grad():
        return bm.forward(Pose.from_vector(X, bm), shape, vertices=True).vertices.double().numpy().reshape(len(X), -1, 3)


def reference_contacts(bm, shape, X, table):
    """Per frame and solid (T, S): the deepest full-mesh vertex's depth in the solid (m, 0 where
    none is inside), and fcl's verdict on the whole posed mesh against the solid's box."""
    import fcl

    vertices = full_mesh(bm, shape, X)
    faces = bm.faces.numpy().astype(np.int32)
    solids = table.solids()
    depth = np.zeros((len(X), len(solids)))
    touches = np.zeros((len(X), len(solids)), dtype=bool)
    boxes = [fcl.CollisionObject(fcl.Box(*(2 * np.asarray(s.half))), fcl.Transform(s.transform()[:3, :3], s.transform()[:3, 3])) for s in solids]
    for frame, posed in enumerate(vertices):
        mesh = fcl.BVHModel()
        mesh.beginModel(len(posed), len(faces))
        mesh.addSubModel(posed, faces)
        mesh.endModel()
        body = fcl.CollisionObject(mesh, fcl.Transform())
        for index, (solid, box) in enumerate(zip(solids, boxes)):
            depth[frame, index] = max(0.0, -box_sdf(posed, solid.transform(), np.asarray(solid.half)).min())
            touches[frame, index] = fcl.collide(body, box, fcl.CollisionRequest(), fcl.CollisionResult()) > 0
    return depth, touches


def collide(bm, shape, X, table, collider=None):
    shaped = bm.with_shape(shape)
    with torch.no_grad():
        joints = shaped.forward(Pose.from_vector(X, bm)).joints.double().numpy()
    return (collider or TableCollider(shaped)).collide(Pose.from_vector(X, bm), joints, table)


def assert_matches_reference(result, depth, touches):
    """The collider's frames, depths and solids against the full mesh's (``reference_contacts``)."""
    frame_depth = depth.max(axis=1)
    vertex_inside = frame_depth > 0
    # where a vertex is inside, its depth (float32 body model); where fcl finds the whole mesh clear
    # of every solid, exactly clear
    np.testing.assert_allclose(result.depth_m[vertex_inside], frame_depth[vertex_inside], atol=1e-4)
    clear = ~touches.any(axis=1)
    assert (result.depth_m[clear] == 0).all() and (result.deepest_solid[clear] == -1).all()
    # fcl's contacts with no vertex inside: a solid's edge through a triangle, caught too
    edge_only = touches.any(axis=1) & ~vertex_inside
    assert (result.depth_m[edge_only] > 0).all()
    # the column: deeper than 5 mm (away from the threshold, where fcl's edge depth is an estimate)
    sure = np.abs(frame_depth - COLLISION_DEPTH_M) > 0.002
    np.testing.assert_array_equal(result.in_collision[sure], frame_depth[sure] > COLLISION_DEPTH_M)
    deep = frame_depth > COLLISION_DEPTH_M
    np.testing.assert_array_equal(result.deepest_solid[deep], depth[deep].argmax(axis=1))
    assert result.share == pytest.approx(result.in_collision.mean())
    assert result.max_depth_cm == pytest.approx(100 * result.depth_m.max())
    assert result.threshold_m == COLLISION_DEPTH_M


@pytest.fixture(scope="module")
def standing(anny_body):
    """The standing character's pose vector, its shape and its most forward point (y, m): it faces -y."""
    bm = anny_body
    shape = bm.default_shape().reshape(-1)
    X = bm.standing_pose(shape).to_vector()
    front = float(full_mesh(bm, shape, X[None])[0, :, 1].min())
    return bm, shape, X, front


def glide(X, frames=24, distance=0.6):
    """(frames, D) the pose ``X`` gliding ``distance`` m forwards (-y, its facing)."""
    moved = X.repeat(frames, 1).clone()
    moved[:, 1] -= torch.linspace(0.0, distance, frames)
    return moved


@pytest.fixture(scope="module")
def approach(standing):
    """The character gliding 0.6 m forwards in 24 frames into a 0.75 m counter (a block to the
    floor) whose near face its front reaches after about two thirds of the way."""
    bm, shape, X, front = standing
    table = Table(height=0.75, size=(1.2, 0.6), center=(0.0, front - 0.45 - 0.3), yaw=0.2, kind="counter")
    return bm, shape, glide(X), table


# Each kind, and how far (m) beyond the standing character's front its near edge is: the glide
# of 0.6 m meets it a half to three quarters of the way.
FURNITURE = {
    "table": (Table(height=0.75, size=(1.2, 0.7), yaw=0.2, kind="table", top_thickness=0.04, leg_width=0.06, leg_inset=0.05), 0.45),
    "counter": (Table(height=0.9, size=(1.2, 0.6), yaw=-0.1, kind="counter"), 0.45),
    "shelf": (Table(height=1.1, size=(1.0, 0.3), yaw=0.1, kind="shelf", top_thickness=0.025), 0.3),
}


def placed(kind, front):
    """``FURNITURE[kind]`` moved to its place in front of a character whose front is at y = ``front``."""
    furniture, gap = FURNITURE[kind]
    return furniture.moved((0.0, front - gap - furniture.size[1] / 2), furniture.yaw)


@pytest.mark.parametrize("kind", sorted(FURNITURE))
def test_walking_into_each_kind_of_furniture_matches_the_full_mesh(standing, kind):
    bm, shape, X, front = standing
    table = placed(kind, front)
    moving = glide(X)
    result = collide(bm, shape, moving, table)
    depth, touches = reference_contacts(bm, shape, moving, table)
    frame_depth = depth.max(axis=1)
    # the motion really goes from clear to more than 5 mm in (a vertex is at most half a shelf's
    # 2.5 cm board deep in it)
    assert (frame_depth > COLLISION_DEPTH_M + 0.003).sum() >= 4 and (~touches.any(axis=1)).sum() >= 4
    assert_matches_reference(result, depth, touches)
    assert result.frames_posed < len(moving)  # the far frames were cleared by their joints alone
    if kind == "table":
        assert len(table.solids()) == 5 and (depth[:, 0] > 0).any()  # the top's edge is met


def tall_table(x, y):
    """A table whose 1.95 m top is above the 1.84 m character's head: only its legs can be met
    (1.6 m deep: the far legs stay well behind a character near the near ones)."""
    return Table(height=1.95, size=(1.0, 1.6), center=(x, y), kind="table", top_thickness=0.04, leg_width=0.06, leg_inset=0.05)


def test_a_leg_alone_is_caught_where_the_top_is_out_of_reach(standing):
    """Gliding into one leg of a table whose top is above the head: every frame in collision is
    in that leg (the top alone, the single box of old, would report nothing)."""
    bm, shape, X, front = standing
    # the leg at (-x, -y) (solid 1) 0.1 m to the character's right of its middle, its near face
    # 0.3 m beyond the front: met halfway
    centred = tall_table(0.0, 0.0)
    leg = centred.solids()[1]
    table = centred.moved(np.array([-0.1, front - 0.3 - leg.half[1]]) - leg.center[:2], 0.0)
    assert np.allclose(table.solids()[1].center[:2], (-0.1, front - 0.3 - leg.half[1]))
    moving = glide(X)
    result = collide(bm, shape, moving, table)
    depth, touches = reference_contacts(bm, shape, moving, table)
    assert not touches[:, 0].any() and (depth[:, 2:] == 0).all()  # the top and the other legs never met
    assert (depth[:, 1] > 0.02).sum() >= 4
    assert_matches_reference(result, depth, touches)
    assert result.in_collision.any() and set(result.deepest_solid[result.in_collision]) == {1}
    top_only = Table(height=1.95, size=table.size, center=table.center, yaw=table.yaw, kind="shelf", top_thickness=0.04)
    assert collide(bm, shape, moving, top_only).share == 0.0


def test_standing_in_a_tables_legroom_is_clear_and_in_a_counter_is_not(standing):
    bm, shape, X, front = standing
    still = X.repeat(4, 1).clone()
    table = tall_table(0.0, 0.0)  # the character between the legs, under the top's middle
    assert collide(bm, shape, still, table).share == 0.0
    depth, touches = reference_contacts(bm, shape, still, table)
    assert not touches.any()
    counter = Table(height=1.95, size=table.size, center=table.center, kind="counter")
    result = collide(bm, shape, still, counter)
    assert result.share == 1.0 and (result.deepest_solid == 0).all()
    assert result.max_depth_cm > 10  # the whole body is inside the block


def test_a_motion_clear_of_the_table_reports_zero(approach):
    bm, shape, X, table = approach
    clear = X[:6]
    depth, touches = reference_contacts(bm, shape, clear, table)
    assert not touches.any()
    result = collide(bm, shape, clear, table)
    assert result.share == 0.0 and result.max_depth_cm == 0.0 and not result.in_collision.any()
    assert result.frames_posed == 0 and (result.deepest_solid == -1).all()


def test_the_harness_reports_the_scene_columns(standing):
    from pykin_grasp.metrics import harness
    from pykin_grasp.motion import table_to_array

    bm, shape, X, front = standing
    table = placed("table", front)
    moving = glide(X)
    item = {
        "X": moving,
        "joints": torch.zeros(len(moving), 42, 3),
        "target_X": moving[-1],
        "shape": shape,
        "body_backend": "anny",
        "object_name": "mug",
        "object_pose": np.eye(4),
        "table": table_to_array(table),
        "length": len(moving),
    }
    no_table = item | {"table": np.full(10, np.nan)}
    report = harness.evaluate([item, no_table], "data", bm, object_for=lambda ref: None, progress=False)
    results = report.per_sequence["data"]
    depth, _ = reference_contacts(bm, shape, moving, table)
    frame_depth = depth.max(axis=1)
    assert results[0].table_collision_share == pytest.approx((frame_depth > COLLISION_DEPTH_M).mean(), abs=1.5 / len(moving))
    assert results[0].table_depth_cm == pytest.approx(100 * frame_depth.max(), abs=0.2)
    assert results[1].table_collision_share is None and results[1].table_depth_cm is None
    row = report.rows[0]
    assert row.table_collision_share == pytest.approx(results[0].table_collision_share)
    assert row.table_max_depth_cm == pytest.approx(results[0].table_depth_cm)
    assert "scene coll. >5 mm frames / depth (cm)" in str(report)
    assert "5 mm" in report.to_json()["settings"]["scene_collision"]


def test_the_compiled_skinning_reproduces_the_body_models_own_vertices(approach):
    """``_core.skinned_box_contacts`` from ``ShapedBody.bone_transforms`` against the full-mesh
    forward of a posed motion: with every vertex within reach, each frame with a vertex inside has
    the full mesh's deepest vertex, for boxes at the table, at the right hand and at a foot; the
    corners of the triangles it hands to fcl are the body model's vertices of that frame."""
    from pykin_grasp import _core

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
    blocks = [table, Table(height=float(hand[2]), size=(0.2, 0.2), center=(float(hand[0]), float(hand[1])), yaw=0.5, kind="counter"),
              Table(height=0.05, size=(0.3, 0.2), center=(float(foot[0]), float(foot[1])), yaw=-0.3, kind="counter")]  # fmt: skip
    boxes = [(block.solids()[0].transform(), np.asarray(block.solids()[0].half, dtype=np.float64)) for block in blocks]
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
    solid = table.solids()[0]
    transform, half = solid.transform(), np.asarray(solid.half, dtype=np.float64)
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


def test_the_collider_refuses_bad_input(approach):
    bm, shape, X, table = approach
    shaped = bm.with_shape(shape)
    pose = Pose.from_vector(X, bm)
    with torch.no_grad():
        joints = shaped.forward(pose).joints.double().numpy()
    collider = TableCollider(shaped)
    with pytest.raises(TypeError, match="objects.Table"):
        collider.collide(pose, joints, table.solid_array())
    with pytest.raises(ValueError, match=r"joints must be \(T, \d+, 3\)"):
        collider.collide(pose, joints[:, :5], table)


def test_the_compiled_and_the_dense_paths_agree(standing):
    """The dense path (models with pose correctives, e.g. SMPL-X) forced on Anny gives the
    compiled path's frames, depths and solids, on a table's top and legs."""
    bm, shape, X, front = standing
    table = placed("table", front)
    moving = glide(X)
    shaped = bm.with_shape(shape)
    dense = TableCollider(shaped)
    dense._compiled = False
    a, b = collide(bm, shape, moving, table), collide(bm, shape, moving, table, collider=dense)
    assert a.in_collision.any()
    np.testing.assert_array_equal(a.in_collision, b.in_collision)
    np.testing.assert_allclose(a.depth_m, b.depth_m, atol=1e-6)  # float32 body model against float64 skinning
    np.testing.assert_array_equal(a.deepest_solid, b.deepest_solid)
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
    solid = table.solids()[0]
    transform = solid.transform()
    rotation, centre, half = transform[:3, :3], transform[:3, 3], np.asarray(solid.half, dtype=np.float64)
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
            np.c_[rotation.T, -rotation.T @ centre], half,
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


@pytest.mark.parametrize(
    "placement",
    [
        dict(distance=1.5, direction=3.1, height=0.8, kind="table"),  # behind: turn, walk, reach
        dict(distance=0.6, direction=0.0, height=0.8, kind="table"),  # close: legs under the top
        dict(distance=1.2, direction=0.3, height=0.8, kind="counter"),
    ],
    ids=["table-behind", "table-close", "counter"],
)
def test_the_final_frame_of_a_generated_grasp_is_clear_of_the_furniture(anny_body, placement):
    """The issue's check of the final frame, as its equivalent geometric test: every vertex of the
    body model's full mesh posed at the last frame of ``pykin_grasp.generate`` (its default steps,
    the scene clearance among them) is at most 5 mm inside the furniture (``Table.signed_distance``,
    negative inside), and the collider agrees."""
    from pykin_grasp import Placement, generate

    motion = generate("mug", placement=Placement(**placement), body=anny_body, seed=0)
    assert motion.table is not None and motion.table.kind == placement["kind"]
    shape = motion.body.shape_tensor(anny_body.dtype)
    final = full_mesh(anny_body, shape, motion.X[-1:].to(anny_body.dtype))[0]
    depth = -motion.table.signed_distance(final).min()
    assert depth <= COLLISION_DEPTH_M, f"a body vertex {100 * depth:.2f} cm inside the {motion.table.kind} in the final frame"
    result = collide(anny_body, shape, motion.X[-1:].to(anny_body.dtype), motion.table)
    assert not result.in_collision.any()
