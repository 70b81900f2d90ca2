"""Mesh repair: broken meshes of each kind users have become one watertight solid whose volume is
the intended solid's (from manifold3d or a formula) and whose surface stays near the input; open
sheets are refused; clean meshes are left alone."""

import warnings

import manifold3d
import numpy as np
import pytest
import trimesh

import broken_meshes
from pykin_grasp import geometry, objects
from pykin_grasp.objects import repair

# (builder, relative volume tolerance, Hausdorff bound m) per kind; the bounds are what each kind
# must reach, with room for float32 round-off (manifold3d) and, for the winding-number rebuild,
# its 64-cell grid (pitch 1.9 mm here).
CASES = [
    (broken_meshes.holed_box, 1e-6, None),  # a patch over a missing side is 5 cm from any input face
    (broken_meshes.seamed_cylinder, 1e-6, 1e-6),
    (broken_meshes.mug_with_handle, 1e-5, 1e-6),
    (broken_meshes.mug_with_open_handle, 2e-3, 3e-3),  # the cut rims and their fans stand off the wall by up to a face
    (broken_meshes.overlapping_boxes, 1e-6, 1e-6),
    (broken_meshes.welded_crossing_boxes, 1e-6, 1e-6),
    (broken_meshes.flipped_sphere, 1e-9, 1e-7),
    (broken_meshes.half_flipped_sphere, 1e-9, 1e-7),
    (broken_meshes.star_prism, 0.05, 4e-3),
]


def _check_solid(mesh: trimesh.Trimesh):
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
    core = geometry.Mesh(np.asarray(mesh.vertices), np.asarray(mesh.faces))
    assert core.solid_problem is None
    solid = broken_meshes.to_manifold(mesh)
    assert solid.status() == manifold3d.Error.NoError
    assert solid.volume() == pytest.approx(mesh.volume, rel=1e-5)


@pytest.mark.parametrize("build, volume_tolerance, hausdorff_bound", CASES, ids=lambda c: getattr(c, "__name__", ""))
def test_each_kind_of_broken_mesh_becomes_the_intended_solid(build, volume_tolerance, hausdorff_bound):
    case = build()
    assert not repair.diagnose(case.mesh.copy()).clean or case.mesh.volume < 0
    result = repair.repair_mesh(case.mesh.copy(), case.name)
    assert result.report is not None
    _check_solid(result.mesh)
    assert result.mesh.volume == pytest.approx(case.intended_volume, rel=volume_tolerance)
    # the reported distance agrees with an independent one: trimesh's nearest points from the
    # result's surface to the input, and from the intended solid's surface to the result
    sampled, _ = trimesh.sample.sample_surface(result.mesh, 2000, seed=1)
    _, to_input, _ = trimesh.proximity.closest_point(case.mesh, sampled)
    assert to_input.max() <= result.report.distance_to_input * 1.1 + 1e-7
    intended_points, _ = trimesh.sample.sample_surface(case.intended, 2000, seed=2)
    _, from_intended, _ = trimesh.proximity.closest_point(result.mesh, intended_points)
    if hausdorff_bound is not None:
        assert result.report.hausdorff <= hausdorff_bound
        assert from_intended.max() <= hausdorff_bound
    report = result.report
    assert report.volume_after == pytest.approx(result.mesh.volume)
    assert report.seconds > 0 and report.actions
    assert case.name in report.summary() and "Hausdorff" in report.summary()


def test_the_report_says_what_was_wrong_and_what_was_done():
    mug = repair.repair_mesh(broken_meshes.mug_with_open_handle().mesh, "mug").report
    assert mug.problems.open_edges > 0 and mug.problems.parts == 2 and mug.volume_before is None
    assert mug.method == "union" and mug.added_area > 0
    assert any("closed 2 boundary loops" in action for action in mug.actions)
    assert any("united 2 parts" in action for action in mug.actions)
    boxes_case = broken_meshes.overlapping_boxes()
    boxes = repair.repair_mesh(boxes_case.mesh, "boxes").report
    assert boxes.volume_before == pytest.approx(2e-3)  # each box counted once: the overlap twice
    assert boxes.volume_after == pytest.approx(boxes_case.intended_volume, rel=1e-6)
    # inner walls of the overlap are buried, not a deviation: 6 quarter-faces of 5 cm x 5 cm
    assert boxes.buried_area == pytest.approx(6 * 0.05**2, rel=0.1)
    star = repair.repair_mesh(broken_meshes.star_prism().mesh, "star").report
    assert star.method == "winding" and star.problems.self_intersections > 0
    flipped = repair.repair_mesh(broken_meshes.flipped_sphere().mesh, "ball").report
    assert flipped.problems.inverted and flipped.method == "reoriented"
    seam = repair.repair_mesh(broken_meshes.seamed_cylinder().mesh, "can").report
    assert seam.method == "merged" and seam.problems.open_edges > 0


def _edge_crosses(p, q, triangle):
    """Brute-force reference: where the segment meets the triangle's plane, by plane distances,
    then trimesh's barycentric coordinates."""
    normal = np.cross(triangle[1] - triangle[0], triangle[2] - triangle[0])
    dp, dq = (p - triangle[0]) @ normal, (q - triangle[0]) @ normal
    if not dp * dq < 0:
        return False
    point = p + dp / (dp - dq) * (q - p)
    weights = trimesh.triangles.points_to_barycentric(triangle[None], point[None])[0]
    return bool(np.all(weights > 1e-9))


def test_crossing_faces_are_found_and_touching_ones_are_not():
    first = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
    touching = first.copy()
    touching.apply_translation((0.1, 0.0, 0.0))  # face to face, no crossing
    both = broken_meshes.soup(first, touching)
    assert len(repair.crossing_face_pairs(both.vertices, both.faces)) == 0
    crossing = first.copy()
    crossing.apply_transform(trimesh.transformations.rotation_matrix(0.3, (1, 2, 3)))
    crossing.apply_translation((0.05, 0.03, 0.02))
    both = broken_meshes.soup(first, crossing)
    pairs = repair.crossing_face_pairs(both.vertices, both.faces)
    brute = set()
    for i in range(12):
        for j in range(12, 24):
            a, b = both.triangles[i], both.triangles[j]
            edges_a = ((a[0], a[1]), (a[1], a[2]), (a[2], a[0]))
            edges_b = ((b[0], b[1]), (b[1], b[2]), (b[2], b[0]))
            if any(_edge_crosses(p, q, b) for p, q in edges_a) or any(_edge_crosses(p, q, a) for p, q in edges_b):
                brute.add((i, j))
    assert len(brute) > 0
    assert set(map(tuple, pairs.tolist())) == brute


@pytest.mark.parametrize("count", [5, 60, 400])
def test_the_grid_broad_phase_finds_every_overlapping_pair_of_boxes(count):
    rng = np.random.default_rng(count)
    low = rng.uniform(0.0, 1.0, (count, 3))
    high = low + rng.exponential(0.05, (count, 3))
    high[:3] += 0.8  # a few huge boxes, as the fan triangles of a cap
    first, second = repair._overlapping_boxes(low, high)
    brute = {(i, j) for i in range(count) for j in range(i + 1, count)
             if np.all(low[i] <= high[j]) and np.all(low[j] <= high[i])}
    assert set(zip(first.tolist(), second.tolist())) == brute


def test_winding_numbers_are_one_inside_zero_outside_and_a_fraction_through_a_hole():
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    rng = np.random.default_rng(0)
    points = rng.uniform(-1.5, 1.5, size=(300, 3))
    points = points[np.abs(np.linalg.norm(points, axis=1) - 1) > 0.1]
    winding = repair.winding_numbers(sphere.vertices, sphere.faces, points)
    np.testing.assert_allclose(winding, sphere.contains(points).astype(float), atol=1e-9)
    # a cube without its top seen from its centre: five of six equal solid angles, by symmetry
    cube = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    open_top = cube.faces[cube.face_normals[:, 2] < 0.5]
    assert repair.winding_numbers(cube.vertices, open_top, np.zeros((1, 3)))[0] == pytest.approx(5 / 6, abs=1e-12)


@pytest.mark.parametrize("name", ["plane", "disc", "bowl shell"])
def test_an_open_sheet_is_refused_saying_it_has_no_inside(name, tmp_path):
    sheet = broken_meshes.sheets()[name]
    with pytest.raises(ValueError, match="open sheet and has no inside.*thickness"):
        repair.repair_mesh(sheet.copy(), name)
    path = tmp_path / "sheet.obj"
    sheet.export(path)
    with pytest.raises(ValueError, match="sheet.obj: the mesh is an open sheet"):
        objects.load(path)


def test_a_closed_solid_with_a_stray_sheet_keeps_the_solid():
    box = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
    label = broken_meshes.sheets()["plane"].copy()
    label.apply_translation((0.3, 0.0, 0.0))
    result = repair.repair_mesh(broken_meshes.soup(box, label), "labelled box")
    assert result.mesh.volume == pytest.approx(1e-3, rel=1e-6)
    assert any("dropped 1 part with no inside" in action for action in result.report.actions)


def test_nested_parts_unite_and_inward_inner_shells_stay_cavities():
    outer = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    inner = trimesh.creation.icosphere(subdivisions=3, radius=0.03)
    nested = repair.repair_mesh(broken_meshes.soup(outer, inner), "nested")
    assert nested.report.problems.overlapping_parts == 1
    assert nested.mesh.volume == pytest.approx(outer.volume, rel=1e-6)
    cavity = inner.copy()
    cavity.invert()
    hollow = repair.repair_mesh(broken_meshes.soup(outer, cavity), "hollow")
    assert hollow.report is None  # a hollow ball is a clean solid already
    holed = trimesh.Trimesh(outer.vertices, outer.faces[1:], process=False)
    repaired = repair.repair_mesh(broken_meshes.soup(holed, cavity), "holed hollow")
    _check_solid(repaired.mesh)
    assert repaired.mesh.volume == pytest.approx(outer.volume - inner.volume, rel=1e-5)
    assert any("cavity" in action for action in repaired.report.actions)


def test_the_users_mug_file_loads_as_one_solid_with_a_warning(tmp_path):
    case = broken_meshes.mug_with_open_handle()
    path = tmp_path / "mug.obj"
    case.mesh.export(path)
    with pytest.warns(objects.MeshRepairWarning, match="mug.obj: mesh repaired"):
        mug = objects.load(path, seed=1)
    assert mug.repair is not None and mug.repair.label == str(path)
    _check_solid(mug.mesh)
    assert mug.volume == pytest.approx(case.intended_volume, rel=2e-3)
    assert mug.manifold.volume() == pytest.approx(mug.volume, rel=1e-5)
    assert mug.core_mesh.solid_problem is None
    # the samples lie on the repaired surface, and the object is in its frame
    assert abs(mug.mesh.bounds[0][2]) < 1e-9
    _, distance, _ = trimesh.proximity.closest_point(mug.mesh, mug.points[:200].astype(np.float64))
    assert distance.max() < 1e-6
    # repair=False keeps the old refusal, naming the problems
    with pytest.raises(ValueError, match="not a clean solid.*open boundary edges.*repair=True"):
        objects.load(path, repair=False)


def test_from_trimesh_repairs_and_reports_too():
    case = broken_meshes.overlapping_boxes()
    with pytest.warns(objects.MeshRepairWarning):
        boxes = objects.from_trimesh(case.mesh, name="boxes")
    assert boxes.repair is not None and boxes.volume == pytest.approx(case.intended_volume, rel=1e-6)
    with pytest.raises(ValueError, match="overlapping parts"):
        objects.from_trimesh(case.mesh, name="boxes", repair=False)


@pytest.mark.parametrize("name", ["mug", "wine_glass", "binoculars"])
def test_a_clean_library_object_is_left_bit_identical(name, tmp_path):
    clean = objects.load(name, seed=0)
    assert clean.repair is None
    with warnings.catch_warnings():
        warnings.simplefilter("error", objects.MeshRepairWarning)
        again = objects.from_trimesh(clean.mesh, name=name)
        path = tmp_path / f"{name}.ply"
        clean.mesh.export(path)
        loaded = objects.load(path)
    assert again.repair is None and loaded.repair is None
    np.testing.assert_array_equal(again.mesh.vertices, clean.mesh.vertices)
    np.testing.assert_array_equal(again.mesh.faces, clean.mesh.faces)
    np.testing.assert_array_equal(loaded.mesh.faces, clean.mesh.faces)
    np.testing.assert_allclose(loaded.mesh.vertices, clean.mesh.vertices, atol=1e-7)
