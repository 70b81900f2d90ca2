"""Objects and scenes: the procedural library, mesh loading and repair, table placement."""

import manifold3d
import numpy as np
import pytest
import torch
import trimesh

from pykin_grasp import objects, rotations

NAMES = objects.names()


@pytest.fixture(scope="module")
def loaded():
    return {name: objects.load(name, seed=0) for name in NAMES}


def test_library_has_the_everyday_objects_the_paper_uses():
    assert len(NAMES) >= 12
    for required in ["mug", "bottle", "wine_glass", "bowl", "box", "can", "apple", "donut",
                     "hammer", "camera", "toothpaste", "binoculars"]:
        assert required in NAMES


@pytest.mark.parametrize("name", NAMES)
def test_object_is_a_watertight_solid_in_the_object_frame(name, loaded):
    obj = loaded[name]
    assert obj.mesh.is_watertight and obj.mesh.is_winding_consistent
    assert obj.mesh.volume > 0
    low, high = obj.mesh.bounds
    assert abs(low[2]) < 1e-7, "the object must rest on z = 0"
    np.testing.assert_allclose((low[:2] + high[:2]) / 2, 0.0, atol=1e-7)


@pytest.mark.parametrize("name", NAMES)
def test_volume_agrees_with_the_manifold3d_solid(name, loaded):
    solid = objects.LIBRARY[name].build(np.random.default_rng(0))
    assert solid.status() == manifold3d.Error.NoError
    assert loaded[name].volume == pytest.approx(solid.volume(), rel=1e-6)
    # and the round trip back into manifold3d is the same solid
    assert loaded[name].manifold.volume() == pytest.approx(solid.volume(), rel=1e-5)


def test_box_volume_is_the_product_of_its_sides():
    box = objects.load("box", seed=3)
    assert box.volume == pytest.approx(np.prod(box.extents), rel=1e-9)


@pytest.mark.parametrize("name", NAMES)
def test_sizes_stay_in_the_real_range_across_seeds(name):
    low, high = (np.array(bound) for bound in objects.LIBRARY[name].extent_range)
    for seed in range(6):
        extents = objects.load(name, seed=seed).extents
        assert np.all(extents >= low - 1e-9) and np.all(extents <= high + 1e-9), (seed, extents)
    # real objects are hand-sized: between 2 cm and 35 cm on every side
    assert np.all(low >= 0.02) and np.all(high <= 0.35)


@pytest.mark.parametrize("name", NAMES)
def test_same_seed_same_object_other_seed_other_object(name):
    first, again, other = objects.load(name, seed=5), objects.load(name, seed=5), objects.load(name, seed=6)
    np.testing.assert_array_equal(first.mesh.vertices, again.mesh.vertices)
    np.testing.assert_array_equal(first.points, again.points)
    assert not np.allclose(first.extents, other.extents)


@pytest.mark.parametrize("name", NAMES)
def test_surface_samples_lie_on_the_surface_with_outward_unit_normals(name, loaded):
    obj = loaded[name]
    assert obj.points.shape == (4096, 3) and obj.normals.shape == (4096, 3)
    assert obj.points.dtype == np.float32 and obj.normals.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(obj.normals, axis=1), 1.0, atol=1e-5)
    subset = slice(0, 4096, 8)
    _, distance, _ = trimesh.proximity.closest_point(obj.mesh, obj.points[subset].astype(np.float64))
    assert np.max(distance) < 1e-6
    points, normals = obj.points[subset].astype(np.float64), obj.normals[subset].astype(np.float64)
    step = 2e-4  # thinner than every wall of the library (3 mm)
    outside = ~obj.mesh.contains(points + step * normals)
    inside = obj.mesh.contains(points - step * normals)
    # samples within 0.2 mm of a crease may step across it; that is a tiny fraction
    assert outside.mean() > 0.98 and inside.mean() > 0.98


def test_samples_cover_the_surface_uniformly_by_area():
    can = objects.load("can", seed=0)
    side = np.abs(can.normals[:, 2]) < 0.1
    side_area = can.mesh.area_faces[np.abs(can.mesh.face_normals[:, 2]) < 0.1].sum()
    assert side.mean() == pytest.approx(side_area / can.mesh.area, abs=0.03)


def test_a_ply_file_loads_back_to_the_same_solid(tmp_path):
    mug = objects.load("mug", seed=2)
    path = tmp_path / "mug.ply"
    mug.mesh.export(path)
    back = objects.load(path, seed=2)
    assert back.name == "mug" and back.source == path
    assert back.volume == pytest.approx(mug.volume, rel=1e-5)
    np.testing.assert_allclose(back.mesh.bounds, mug.mesh.bounds, atol=1e-6)


def test_a_file_in_millimetres_is_scaled_and_reframed(tmp_path):
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=40.0)
    sphere.apply_translation((100.0, -20.0, 300.0))
    path = tmp_path / "ball.stl"
    sphere.export(path)
    ball = objects.load(path, scale=0.001)
    assert ball.mesh.bounds[0][2] == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(ball.extents, sphere.extents / 1000, rtol=1e-6)
    np.testing.assert_allclose(ball.offset, [-0.1, 0.02, -0.26], atol=1e-6)


def test_a_mesh_with_a_small_hole_is_repaired(tmp_path):
    cube = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
    holed = trimesh.Trimesh(cube.vertices, cube.faces[1:], process=False)
    assert not holed.is_watertight
    path = tmp_path / "holed.obj"
    holed.export(path)
    repaired = objects.load(path)
    assert repaired.mesh.is_watertight
    assert repaired.volume == pytest.approx(1e-3, rel=1e-6)


def test_an_inside_out_mesh_is_turned_outward():
    cube = trimesh.creation.box(extents=(0.1, 0.2, 0.3))
    cube.invert()
    fixed = objects.from_trimesh(cube, name="inverted")
    assert fixed.volume == pytest.approx(0.006, rel=1e-6)
    assert fixed.mesh.contains(fixed.points[:50] - 1e-4 * fixed.normals[:50]).all()


def test_a_mesh_with_a_big_hole_is_closed_or_refused_with_repair_false(tmp_path):
    sphere = trimesh.creation.icosphere(subdivisions=2)
    open_cap = trimesh.Trimesh(sphere.vertices, sphere.faces[sphere.triangles_center[:, 2] < 0.5], process=False)
    path = tmp_path / "open.ply"
    open_cap.export(path)
    with pytest.raises(ValueError, match="not a clean solid.*open boundary edges"):
        objects.load(path, repair=False)
    with pytest.warns(objects.MeshRepairWarning, match="closed 1 boundary loop"):
        closed = objects.load(path)
    assert closed.mesh.is_watertight and closed.volume > 0


def test_bad_paths_and_corrupt_files_raise_clearly(tmp_path):
    with pytest.raises(ValueError, match="not found"):
        objects.load(tmp_path / "missing.ply")
    with pytest.raises(ValueError, match="directory"):
        objects.load(tmp_path)
    corrupt = tmp_path / "corrupt.ply"
    corrupt.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 99\n\x00\x13garbage")
    with pytest.raises(ValueError, match="corrupt.ply"):
        objects.load(corrupt)
    empty = tmp_path / "empty.obj"
    empty.write_text("# nothing here\n")
    with pytest.raises(ValueError, match="empty.obj"):
        objects.load(empty)
    with pytest.raises(ValueError, match="unknown object 'teapot'"):
        objects.load("teapot")
    with pytest.raises(TypeError, match="name_or_path"):
        objects.load(42)
    with pytest.raises(TypeError, match="seed"):
        objects.load("mug", seed=1.5)
    with pytest.raises(ValueError, match="scale"):
        objects.load("mug", scale=-1)


@pytest.mark.parametrize("seed", range(8))
def test_place_on_table_rests_the_object_on_the_top_at_the_asked_spot(seed):
    mug = objects.load("mug", seed=seed)
    distance, direction, height = 0.9 + 0.1 * seed, -np.pi + seed * 0.8, 0.5 + 0.08 * seed
    scene = objects.place_on_table(mug, distance=distance, direction=direction, height=height, yaw=seed * 0.7)
    world = scene.object_mesh()
    assert world.bounds[0][2] == pytest.approx(height, abs=1e-9)
    centre = scene.object_center()
    assert np.hypot(*centre[:2]) == pytest.approx(distance, abs=1e-9)
    np.testing.assert_allclose(centre[:2] / distance, rotations.heading_vector(np.asarray(direction)), atol=1e-9)
    # the whole footprint is on the table top: the table's signed distance just below is negative
    below = world.vertices.copy()
    below[:, 2] = height - 1e-3
    sdf = scene.table.signed_distance(torch.as_tensor(below))
    assert torch.all(sdf < 0)
    # the near edge is between the character and the object
    origin_sdf = scene.table.signed_distance(torch.tensor([[0.0, 0.0, height / 2]], dtype=torch.float64))
    assert origin_sdf.item() > 0.2


def test_place_on_table_directions_are_measured_from_the_characters_facing(anny_body):
    """The character stands above the origin at heading 0, facing -Y like the body model at rest:
    direction 0 puts the object in front of it, +pi/2 on its left (its left hip's side), -pi/2 on
    its right, pi behind it."""
    joints = anny_body.forward(anny_body.standing_pose()).joints.double().numpy()
    (left_hip, *_), (right_hip, *_) = anny_body.leg_chains
    left = joints[left_hip, :2] - joints[right_hip, :2]
    forward = np.array([left[1], -left[0]])  # the left direction turned clockwise by 90 degrees
    np.testing.assert_allclose(forward / np.linalg.norm(forward), [0.0, -1.0], atol=1e-3)
    mug = objects.load("mug")
    for direction, side in ((0.0, forward), (np.pi / 2, left), (-np.pi / 2, -left), (np.pi, -forward)):
        centre = objects.place_on_table(mug, distance=1.0, direction=direction, height=0.8, yaw=0.0).object_center()[:2]
        assert centre @ side / np.linalg.norm(side) > 0.99
    assert rotations.heading_of(np.array([1.0, 0.0])) == pytest.approx(np.pi / 2)  # +X is heading pi/2


# One of each kind, turned and moved off the origin.
KINDS = {
    "table": objects.Table(height=0.8, size=(1.2, 0.7), center=(0.3, 1.1), yaw=0.6, kind="table", top_thickness=0.04, leg_width=0.06, leg_inset=0.08),
    "counter": objects.Table(height=0.9, size=(1.4, 0.6), center=(-0.4, 0.9), yaw=-0.3, kind="counter"),
    "shelf": objects.Table(height=1.2, size=(0.9, 0.3), center=(0.2, -1.0), yaw=1.1, kind="shelf", top_thickness=0.025),
}


def local_point(table, x, y, z):
    """A world point at (x, y) in the table's frame (x along its width, from the top's centre), height z."""
    c, s = np.cos(table.yaw), np.sin(table.yaw)
    return np.array([table.center[0] + c * x - s * y, table.center[1] + s * x + c * y, z])


def test_each_kind_has_its_solids():
    table, counter, shelf = KINDS["table"], KINDS["counter"], KINDS["shelf"]
    # a table: a top slab and four legs from the ground to its underside, inset from the edges
    top, *legs = table.solids()
    assert len(legs) == 4
    np.testing.assert_allclose([top.center[2] + top.half[2], 2 * top.half[2]], [0.8, 0.04])
    np.testing.assert_allclose(2 * np.asarray(top.half[:2]), table.size)
    for leg in legs:
        np.testing.assert_allclose([leg.center[2] - leg.half[2], leg.center[2] + leg.half[2]], [0.0, 0.8 - 0.04], atol=1e-12)
        np.testing.assert_allclose(2 * np.asarray(leg.half[:2]), [0.06, 0.06])
        c, s = np.cos(table.yaw), np.sin(table.yaw)
        offset = np.array([[c, s], [-s, c]]) @ (np.asarray(leg.center[:2]) - table.center)  # in the table's frame
        np.testing.assert_allclose(np.abs(offset), [0.6 - 0.08 - 0.03, 0.35 - 0.08 - 0.03], atol=1e-12)
    # legroom: under the top between the legs is outside; in a leg and in the top inside
    under = [local_point(table, 0.0, 0.0, z) for z in (0.05, 0.4, 0.74)]
    assert (table.signed_distance(np.array(under)) > 0).all()
    assert table.signed_distance(local_point(table, 0.0, 0.0, 0.78)) < 0
    assert table.signed_distance(np.asarray(legs[2].center)) < 0
    # a counter is solid to the floor; the same footprint's point is inside it at every height
    for z in (0.01, 0.4, 0.89):
        assert counter.signed_distance(local_point(counter, 0.1, 0.05, z)) < 0
    assert counter.solids()[0].center[2] - counter.solids()[0].half[2] == 0.0
    # a shelf: a board at its height, open under and above
    (board,) = shelf.solids()
    assert shelf.signed_distance(local_point(shelf, 0.0, 0.0, 1.19)) < 0
    for z in (0.1, 1.15, 1.25):
        assert shelf.signed_distance(local_point(shelf, 0.0, 0.0, z)) > 0
    np.testing.assert_allclose(shelf.signed_distance(local_point(shelf, 0.0, 0.0, 0.5)), 1.2 - 0.025 - 0.5)
    # solid_array and mesh describe the same boxes
    for furniture in KINDS.values():
        rows = furniture.solid_array()
        assert rows.shape == (len(furniture.solids()), 7) and rows.dtype == np.float64
        mesh = furniture.mesh()
        assert len(mesh.vertices) == 8 * len(rows) and len(mesh.faces) == 12 * len(rows)
        np.testing.assert_allclose(mesh.bounds[0, 2], 0.0 if furniture.kind != "shelf" else 1.2 - 0.025, atol=1e-12)


@pytest.mark.parametrize("kind", objects.FURNITURE_KINDS)
def test_drawn_sizes_are_in_the_real_ranges_and_reproduced_by_the_seed(kind):
    bounds = objects.FURNITURE_SIZES[kind]
    drawn = [objects.Table.draw(kind, 0.8, seed=seed) for seed in range(30)]
    for table in drawn:
        assert table.kind == kind and table.height == 0.8
        assert bounds["width"][0] <= table.size[0] <= bounds["width"][1]
        assert bounds["depth"][0] <= table.size[1] <= bounds["depth"][1]
        if kind != "counter":
            assert bounds["top"][0] <= table.top_thickness <= bounds["top"][1]
        if kind == "table":
            assert bounds["leg"][0] <= table.leg_width <= bounds["leg"][1]
            assert bounds["inset"][0] <= table.leg_inset <= bounds["inset"][1]
    assert len({table.size for table in drawn}) == len(drawn)  # the seed changes the sizes
    assert objects.Table.draw(kind, 0.8, seed=7) == objects.Table.draw(kind, 0.8, seed=7)
    generator = np.random.default_rng(3)
    assert objects.Table.draw(kind, 0.8, seed=generator) != objects.Table.draw(kind, 0.8, seed=generator)  # the generator moves on
    first, again = (objects.place_on_table(objects.load("mug"), seed=11, kind=kind) for _ in range(2))
    assert first.table == again.table and first.table.kind == kind
    assert objects.place_on_table(objects.load("mug"), seed=12, kind=kind).table.size != first.table.size


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_signed_distance_matches_trimesh_and_brute_force(kind):
    """Against references built here: the sign from trimesh's ``contains`` of each solid's own mesh,
    the distance outside from the closest point on each solid's mesh (trimesh), the depth inside
    by brute force over every box's six faces; torch and numpy agree, float64 and float32."""
    table = KINDS[kind]
    rng = np.random.default_rng(0)
    low, high = table.mesh().bounds
    points = rng.uniform(low - 0.2, high + 0.2, size=(1500, 3))
    # and points near every solid (legs are thin: few uniform points fall in them)
    for solid in table.solids():
        points = np.r_[points, rng.normal(solid.center, np.asarray(solid.half), size=(200, 3))]
    ours = table.signed_distance(points)
    assert ours.shape == (len(points),) and isinstance(ours, np.ndarray)
    meshes = [solid.mesh() for solid in table.solids()]
    inside = np.any([mesh.contains(points) for mesh in meshes], axis=0)
    assert inside.sum() > 40 and (~inside).sum() > 40
    np.testing.assert_array_equal(ours < 0, inside)
    nearest = np.min([trimesh.proximity.closest_point(mesh, points[~inside])[1] for mesh in meshes], axis=0)
    np.testing.assert_allclose(ours[~inside], nearest, atol=1e-7)
    depths = []
    for solid in table.solids():
        local = (points[inside] - solid.transform()[:3, 3]) @ solid.transform()[:3, :3]
        depth = np.min(np.asarray(solid.half) - np.abs(local), axis=1)  # to the nearest of the six faces
        depths.append(np.where(depth > 0, depth, -np.inf))  # (only the boxes the point is in)
    np.testing.assert_allclose(ours[inside], -np.max(depths, axis=0), atol=1e-9)
    for dtype in (torch.float64, torch.float32):
        torch_values = table.signed_distance(torch.as_tensor(points, dtype=dtype))
        assert torch_values.dtype == dtype and torch_values.shape == (len(points),)
        # (torch's distance outside is sqrt(|d|^2 + 1e-12) - 1e-6, for a finite gradient at a face: within 1e-6)
        np.testing.assert_allclose(torch_values.numpy(), ours, atol=1.5e-6 if dtype == torch.float64 else 2e-5)
    # leading batch dims
    assert table.signed_distance(points.reshape(5, -1, 3)).shape == (5, len(points) // 5)
    np.testing.assert_allclose(objects.boxes_signed_distance(points, table.solid_array()), ours)


def test_table_signed_distance_matches_python_fcl():
    import fcl

    for table in KINDS.values():
        boxes = [fcl.CollisionObject(fcl.Box(*(2 * np.asarray(s.half))), fcl.Transform(s.transform()[:3, :3], s.transform()[:3, 3]))
                 for s in table.solids()]  # fmt: skip
        rng = np.random.default_rng(1)
        low, high = table.mesh().bounds
        points = rng.uniform(low - 0.3, high + 0.3, size=(150, 3))
        ours = table.signed_distance(torch.as_tensor(points)).numpy()
        for point, distance in zip(points, ours):
            probe = fcl.CollisionObject(fcl.Sphere(1e-9), fcl.Transform(point))
            reference = min(fcl.distance(probe, box, fcl.DistanceRequest(), fcl.DistanceResult()) for box in boxes)
            if reference > 0:
                assert distance == pytest.approx(reference, abs=1e-6)
            else:
                assert distance <= 1e-9


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_the_table_array_round_trips_every_kind(kind):
    from pykin_grasp.motion import table_from_array, table_to_array

    table = KINDS[kind]
    values = table_to_array(table, dtype=np.float64)
    assert values.shape == (10,)
    again = table_from_array(values)
    assert again == table
    np.testing.assert_allclose(again.solid_array(), table.solid_array())
    assert table_from_array(table_to_array(table)).kind == kind  # float32, as files store it


def test_a_six_value_table_array_reads_as_the_block_it_was():
    from pykin_grasp.motion import table_from_array

    old = table_from_array(np.array([0.8, 1.2, 0.6, 0.3, 1.1, 0.6]))
    assert old.kind == "counter" and old.height == 0.8 and old.size == (1.2, 0.6)
    (block,) = old.solids()
    np.testing.assert_allclose([block.center[2] - block.half[2], block.center[2] + block.half[2]], [0.0, 0.8])
    assert table_from_array(np.full(6, np.nan)) is None and table_from_array(np.full(10, np.nan)) is None


def test_bad_furniture_is_refused():
    from pykin_grasp.motion import table_from_array

    with pytest.raises(ValueError, match="kind must be one of"):
        objects.Table(height=0.8, kind="sofa")
    with pytest.raises(ValueError, match="kind must be one of"):
        objects.Table.draw("sofa", 0.8)
    with pytest.raises(ValueError, match="kind must be one of"):
        objects.place_on_table(objects.load("mug"), seed=0, kind="sofa")
    with pytest.raises(ValueError, match="do not fit"):
        objects.Table(height=0.8, size=(0.3, 0.3), kind="table", leg_width=0.1, leg_inset=0.06)
    with pytest.raises(ValueError, match="leg_width"):
        objects.Table(height=0.8, kind="table", leg_width=0.0)
    with pytest.raises(ValueError, match="top_thickness"):
        objects.Table(height=0.8, kind="shelf", top_thickness=0.9)
    with pytest.raises(ValueError, match="size"):
        objects.Table(height=0.8, size=(1.0, -0.5))
    with pytest.raises(ValueError, match="shape"):
        table_from_array(np.zeros(7))
    with pytest.raises(ValueError, match="kind"):
        table_from_array(np.r_[0.8, 1.0, 0.6, 0.0, 0.0, 0.0, 5.0, 0.04, 0.05, 0.05])
    with pytest.raises(ValueError, match="at least one box"):
        objects.boxes_signed_distance(np.zeros((2, 3)), np.zeros((0, 7)))


def test_table_signed_distance_has_finite_gradients_everywhere():
    block = objects.Table(height=0.7, kind="counter")
    points = torch.tensor([[0.0, 0.0, 0.35], [0.5, 0.3, 0.7], [2.0, 0.0, 0.3]], dtype=torch.float64, requires_grad=True)
    block.signed_distance(points).sum().backward()
    assert torch.all(torch.isfinite(points.grad))
    np.testing.assert_allclose(points.grad[2].numpy(), [1.0, 0.0, 0.0], atol=1e-9)
    # a table on legs: on a leg's face, at the top's underside, and under the top beside a leg
    # (there the nearest solid is the leg: the gradient points away from it, along x)
    table = objects.Table(height=0.7, kind="table", leg_width=0.05, leg_inset=0.05)
    leg = table.solids()[1]
    points = torch.tensor([[leg.center[0] + leg.half[0], leg.center[1], 0.3], [0.0, 0.0, 0.66], [leg.center[0] + 0.1, leg.center[1], 0.3]],
                          dtype=torch.float64, requires_grad=True)  # fmt: skip
    table.signed_distance(points).sum().backward()
    assert torch.all(torch.isfinite(points.grad))
    np.testing.assert_allclose(points.grad[2].numpy(), [1.0, 0.0, 0.0], atol=1e-9)


def test_scene_and_table_reject_bad_input():
    mug = objects.load("mug")
    with pytest.raises(ValueError, match="4, 4"):
        objects.Scene(mug, np.eye(3))
    with pytest.raises(ValueError, match="NaN"):
        objects.Scene(mug, np.full((4, 4), np.nan))
    with pytest.raises(ValueError, match="rotation"):
        objects.Scene(mug, np.diag([2.0, 1.0, 1.0, 1.0]))
    with pytest.raises(TypeError, match="GraspObject"):
        objects.Scene(mug.mesh, np.eye(4))
    with pytest.raises(ValueError, match="height"):
        objects.Table(height=-0.2)
    with pytest.raises(ValueError, match="no room"):
        objects.place_on_table(mug, distance=0.05, direction=0.0, height=0.8, yaw=0.0)
    with pytest.raises(ValueError, match="finite"):
        objects.place_on_table(mug, distance=np.nan, direction=0.0, height=0.8, yaw=0.0)


def test_place_on_table_draws_missing_values_from_the_seed():
    mug = objects.load("mug")
    first, again, other = (objects.place_on_table(mug, seed=s) for s in (4, 4, 5))
    np.testing.assert_array_equal(first.object_pose, again.object_pose)
    assert not np.allclose(first.object_pose, other.object_pose)
    assert 0.5 <= first.table.height <= 1.1
