"""The geometry core on the meshes scans and CAD exports are full of: sliver and needle
triangles, near-duplicate vertices, solids that enclose nothing, and huge but finite values.
References are independent: trimesh's float64 closest points, brute force over every
triangle with trimesh's float64 point-triangle projection, and the analytic box distance."""

import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pykin_grasp import _core
from pykin_grasp import geometry as geo
from pykin_grasp.geometry.reference_meshes import sliver_box

BOX = np.array([0.1, 0.08, 0.06])


def box_sdf(points: np.ndarray, size: np.ndarray = BOX) -> np.ndarray:
    """Exact signed distance to the axis-aligned box of ``size`` centred on the origin."""
    q = np.abs(points) - size / 2
    return np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)


def brute_force_distances(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N,) float64 distance from each point to the nearest of all triangles (trimesh's
    float64 point-triangle projection on every pair)."""
    triangles = vertices[faces].astype(np.float64)
    pairs_t = np.repeat(triangles[None], len(points), axis=0).reshape(-1, 3, 3)
    pairs_p = np.repeat(points.astype(np.float64), len(faces), axis=0)
    closest = trimesh.triangles.closest_point(pairs_t, pairs_p)
    return np.linalg.norm(closest - pairs_p, axis=1).reshape(len(points), len(faces)).min(axis=1)


# -- sliver and needle triangles -------------------------------------------------------------


@pytest.fixture(scope="module")
def slivers():
    vertices, faces = sliver_box()
    return vertices, faces, trimesh.Trimesh(vertices, faces, process=False)


def test_the_sliver_box_is_a_valid_solid(slivers):
    vertices, faces, reference = slivers
    assert reference.is_watertight and reference.is_winding_consistent
    assert reference.volume == pytest.approx(BOX.prod(), rel=1e-6)
    mesh = geo.Mesh(vertices, faces)
    assert mesh.is_watertight and mesh.solid_problem is None
    # The voxel volume does not see the slivers: it equals a plain box's.
    plain = trimesh.creation.box(BOX)
    assert mesh.voxel_volume(0.005) == geo.Mesh.from_trimesh(plain).voxel_volume(0.005)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_sliver_fans_give_the_float64_nearest_face_and_sign(slivers, dtype):
    vertices, faces, reference = slivers
    mesh = geo.Mesh(vertices, faces)
    points = np.random.default_rng(1).uniform(-0.1, 0.1, (4000, 3)).astype(dtype)
    exact = box_sdf(points.astype(np.float64))
    result = mesh.closest_points(points)
    _, trimesh_distance, _ = trimesh.proximity.closest_point(reference, points.astype(np.float64))
    # Before the fix 779 of these differed by > 0.01 mm (worst 85 mm) and 113 signs were wrong.
    np.testing.assert_allclose(result.distances, trimesh_distance, rtol=0, atol=1e-5)
    np.testing.assert_allclose(result.distances, np.abs(exact), rtol=0, atol=1e-6)
    # Each answer is a point of the surface at that distance, on the face it names.
    np.testing.assert_allclose(np.abs(box_sdf(result.points.astype(np.float64))), 0, atol=1e-6)
    on_face = trimesh.triangles.closest_point(vertices[faces[result.faces]], points.astype(np.float64))
    np.testing.assert_allclose(np.linalg.norm(on_face - points, axis=1), result.distances, atol=1e-6)
    signed = mesh.signed_distance(points)
    np.testing.assert_allclose(signed, exact, rtol=0, atol=1e-6)
    assert np.array_equal(mesh.contains(points), exact < 0)


@settings(max_examples=25, deadline=None)
@given(
    st.integers(3, 400),
    # 0: the strips are exactly flat. (Insets below float32 resolution, ~3e-9 of the box here,
    # can round chain points to the far side of the edge, folding the surface: not a solid.)
    st.sampled_from([0.0, 1e-8, 1e-7, 1e-5]),
    st.sampled_from([1e-3, 1.0, 1e6, 1e15]),
    st.integers(0, 2**31),
)
def test_sliver_fan_boxes_give_exact_signed_distances_at_every_scale(chain, inset, scale, seed):
    # Many chain points make near-duplicate vertices (gaps down to ~1e-6 of the edge).
    vertices, faces = sliver_box(BOX * scale, chain=chain, inset=inset * scale, seed=seed)
    mesh = geo.Mesh(vertices, faces)
    points = np.random.default_rng(seed + 1).uniform(-0.1, 0.1, (300, 3)) * scale
    exact = box_sdf(points, BOX * scale)
    signed = mesh.signed_distance(points)
    np.testing.assert_allclose(signed, exact, rtol=0, atol=1e-6 * scale)
    far = np.abs(exact) > 1e-5 * scale  # float32 coordinates: no sign claim within rounding
    assert np.array_equal((signed < 0)[far], (exact < 0)[far])


def thin_triangles(count: int, offset: float, seed: int):
    """``count`` separate triangles whose third corner lies ``offset`` off the line of the
    other two (between them: slivers; beyond them: needles)."""
    rng = np.random.default_rng(seed)
    a = rng.uniform(0, 0.2, (count, 3))
    b = a + rng.normal(0, 0.05, (count, 3))
    side = np.cross(b - a, rng.normal(size=(count, 3)))
    side /= np.linalg.norm(side, axis=1, keepdims=True)
    c = a + (b - a) * rng.uniform(-0.2, 1.2, (count, 1)) + side * offset
    vertices = np.stack([a, b, c], axis=1).reshape(-1, 3)
    return vertices, np.arange(3 * count).reshape(count, 3)


def test_random_thin_triangles_match_brute_force():
    vertices, faces = thin_triangles(200, 5e-8, seed=3)
    mesh = geo.Mesh(vertices, faces)
    points = np.random.default_rng(4).uniform(-0.05, 0.25, (2000, 3))
    got = mesh.closest_points(points).distances
    # Before the fix: 23 of 2000 wrong, worst by 196 mm.
    stored = mesh.vertices.astype(np.float64)  # the float32 corners the core answers for
    np.testing.assert_allclose(got, brute_force_distances(stored, faces, points), rtol=0, atol=1e-5)
    _, reference, _ = trimesh.proximity.closest_point(
        trimesh.Trimesh(stored, faces, process=False), points
    )
    np.testing.assert_allclose(got, reference, rtol=0, atol=1e-5)


@st.composite
def thin_soups(draw):
    """Small triangle soups of slivers, needles, near-duplicate corners and flat triangles,
    placed at a scale from 1 mm up to 1e17 m (huge but within the supported ±1e18)."""
    count = draw(st.integers(1, 12))
    seed = draw(st.integers(0, 2**31))
    rng = np.random.default_rng(seed)
    a = rng.uniform(-1, 1, (count, 3))
    b = a + rng.normal(0, 0.5, (count, 3))
    kind = draw(st.sampled_from(["sliver", "needle", "near_duplicate", "flat", "mixed"]))
    along = {"sliver": rng.uniform(0.01, 0.99, count), "needle": rng.uniform(1.01, 2.0, count)}.get(
        kind, rng.uniform(-0.5, 1.5, count)
    )
    offset = draw(st.sampled_from([0.0, 1e-9, 1e-7, 1e-5]))
    c = a + (b - a) * along[:, None] + rng.normal(0, 1, (count, 3)) * offset
    if kind == "near_duplicate":
        c = b + rng.normal(0, 1, (count, 3)) * offset  # two corners (nearly) one point
    scale = draw(st.sampled_from([1e-3, 0.1, 1.0, 1e6, 1e12, 1e17]))
    vertices = np.stack([a, b, c], axis=1).reshape(-1, 3) * scale
    points = rng.uniform(-2, 2, (draw(st.integers(1, 20)), 3)) * scale
    return vertices, np.arange(3 * count).reshape(count, 3), points, scale


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(thin_soups())
def test_thin_triangle_soups_match_brute_force_at_every_scale(soup):
    vertices, faces, points, scale = soup
    mesh = geo.Mesh(vertices, faces)
    stored = mesh.vertices.astype(np.float64)
    expected = brute_force_distances(stored, faces, points)
    for dtype in (np.float64, np.float32):
        result = mesh.closest_points(points.astype(dtype))
        assert np.all(np.isfinite(result.distances)) and np.all(np.isfinite(result.points))
        # float32 work: a few ulps of the scene's size (the query points are rounded too).
        np.testing.assert_allclose(result.distances, expected, rtol=0, atol=1e-5 * scale)


# -- solids that enclose nothing -------------------------------------------------------------


def test_faces_back_to_back_are_not_a_solid():
    vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    mesh = geo.Mesh(vertices, np.array([[0, 1, 2], [0, 2, 1]]))
    assert mesh.is_watertight  # the edge test passes: every edge twice, once each way
    assert "encloses no volume" in mesh.solid_problem
    far = np.array([[0.2, 0.2, 2.0]])
    for query in (mesh.signed_distance, mesh.contains, mesh.signed_distance_and_gradient):
        with pytest.raises(ValueError, match="encloses no volume"):
            query(far)
    np.testing.assert_allclose(mesh.closest_points(far).distances, [2.0])  # no sign needed


def test_a_flat_part_beside_a_real_solid_is_refused_too():
    box = trimesh.creation.box(BOX)
    flat = np.array([[1, 0, 0], [2, 0, 0], [1, 1, 0]], float)
    vertices = np.vstack([box.vertices, flat])
    n = len(box.vertices)
    faces = np.vstack([box.faces, [[n, n + 1, n + 2], [n, n + 2, n + 1]]])
    with pytest.raises(ValueError, match="encloses no volume"):
        geo.Mesh(vertices, faces).signed_distance(np.zeros((1, 3)))


def test_a_closed_surface_folded_flat_is_not_a_solid():
    box = trimesh.creation.box([0.1, 0.1, 0.1])
    flattened = box.vertices * [1, 1, 0]
    with pytest.raises(ValueError, match="encloses no volume"):
        geo.Mesh(flattened, box.faces).signed_distance(np.ones((1, 3)))


def test_an_inside_out_solid_is_refused_rather_than_given_flipped_signs():
    box = trimesh.creation.box(BOX)
    mesh = geo.Mesh(box.vertices, box.faces[:, ::-1])
    assert mesh.is_watertight
    with pytest.raises(ValueError, match="wind inwards"):
        mesh.signed_distance(np.zeros((1, 3)))


def test_a_hollow_solid_with_an_inward_cavity_is_a_solid():
    outer = trimesh.creation.box([0.2, 0.2, 0.2])
    inner = trimesh.creation.box([0.1, 0.1, 0.1])
    vertices = np.vstack([outer.vertices, inner.vertices])
    faces = np.vstack([outer.faces, inner.faces[:, ::-1] + len(outer.vertices)])
    mesh = geo.Mesh(vertices, faces)
    signed = mesh.signed_distance(np.array([[0.0, 0, 0], [0.075, 0, 0], [0.2, 0, 0]]))
    np.testing.assert_allclose(signed, [0.05, -0.025, 0.1], atol=1e-7)


# -- huge but finite values ------------------------------------------------------------------


def test_coordinates_beyond_the_supported_range_are_refused_with_the_range():
    box = trimesh.creation.box(BOX)
    with pytest.raises(ValueError, match=r"±1e18"):
        geo.Mesh(box.vertices * 1e20, box.faces)
    mesh = geo.Mesh(box.vertices, box.faces)
    far = np.array([[0.0, 0.0, 1e20]])
    for query in (mesh.closest_points, mesh.signed_distance, mesh.contains):
        with pytest.raises(ValueError, match=r"±1e18"):
            query(far)
    points = np.random.default_rng(0).normal(size=(100, 3))
    with pytest.raises(ValueError, match=r"±1e18"):
        geo.nearest_neighbors(points * 1e20, points)
    with pytest.raises(ValueError, match=r"±1e18"):
        geo.chamfer(points, points * 1e20)


@pytest.mark.parametrize("scale", [1e9, 1e15, 1e17])
def test_huge_meshes_within_the_range_are_answered_right(scale):
    box = trimesh.creation.box(BOX)
    mesh = geo.Mesh(box.vertices * scale, box.faces)
    points = np.random.default_rng(5).uniform(-0.1, 0.1, (500, 3))
    exact = box_sdf(points) * scale
    signed = mesh.signed_distance(points * scale)
    assert np.all(np.isfinite(signed))
    np.testing.assert_allclose(signed, exact, rtol=0, atol=1e-6 * scale)
    result = mesh.closest_points(points * scale)
    np.testing.assert_allclose(result.distances, np.abs(exact), rtol=0, atol=1e-6 * scale)
    # The point tree at the same scale, against brute force.
    reference = np.random.default_rng(6).normal(size=(300, 3)) * scale
    distances, indices = geo.nearest_neighbors(points * scale, reference)
    brute = np.linalg.norm(points[:, None] * scale - reference[None], axis=2)
    np.testing.assert_allclose(distances, brute.min(axis=1), rtol=1e-6)


def test_voxel_lattice_indices_out_of_range_are_refused():
    box = trimesh.creation.box(BOX)
    far = geo.Mesh(box.vertices + [0, 0, 1e16], box.faces)
    with pytest.raises(ValueError, match="lattice index out of range"):
        far.voxel_volume(0.001)
    near = geo.Mesh(box.vertices, box.faces)
    with pytest.raises(ValueError, match="lattice index out of range"):
        geo.intersection_volume(near, far, pitch=0.001)
    # A moving mesh that far away from an object near the origin simply meets nothing.
    frames = np.stack([box.vertices, box.vertices + [0, 0, 1e16], box.vertices + [0, 0, -1e16]])
    volumes = geo.intersection_volumes(frames, box.faces, near, pitch=0.005)
    np.testing.assert_allclose(volumes, [near.voxel_volume(0.005), 0.0, 0.0])


def chain(scale: float, dtype=np.float64):
    root = np.array([[0.0, 0.0, 0.0]])
    mid = np.array([[0.3, 0.1, 0.0]])
    end = np.array([[0.6, 0.0, 0.05]])
    target = np.array([[0.4, 0.2, 0.1]])
    return [(p * scale).astype(dtype) for p in (root, mid, end, target)]


def test_ik_beyond_its_range_is_a_value_error_not_a_panic():
    with pytest.raises(ValueError, match=r"±1e\+?60"):
        geo.two_bone_ik(*chain(1e160))
    with pytest.raises(ValueError, match=r"±1e\+?60"):
        _core.two_bone_ik(*chain(1e160))
    # Within the range the solution is the unit chain's, scaled.
    unit, huge = geo.two_bone_ik(*chain(1.0)), geo.two_bone_ik(*chain(1e50))
    np.testing.assert_allclose(huge.mid, unit.mid * 1e50, rtol=1e-12)
    np.testing.assert_allclose(huge.root_rotation, unit.root_rotation, atol=1e-12)


# -- the compiled module itself ----------------------------------------------------------------


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_ik_out_overlapping_an_input_through_another_base_is_refused(dtype):
    n = 4
    rng = np.random.default_rng(0)
    root, mid, end, target = (rng.normal(size=(n, 3)).astype(dtype) for _ in range(4))
    fresh = _core.two_bone_ik(root, mid, end, target)
    buffer = bytearray(root.tobytes() + bytes(fresh[0].nbytes))
    # Two views of one buffer with different numpy bases: numpy's borrow tracking sees two
    # unrelated arrays.
    root_view = np.frombuffer(memoryview(buffer), dtype=dtype).reshape(-1, 3)[:n]
    out_mid = np.frombuffer(memoryview(buffer), dtype=dtype).reshape(-1, 3)[:n]
    assert root_view.base is not out_mid.base and np.shares_memory(root_view, out_mid)
    out = (out_mid, *(np.empty_like(a) for a in fresh[1:]))
    with pytest.raises(ValueError, match="out.mid shares memory with the input root"):
        _core.two_bone_ik(root_view, mid, end, target, out=out)
    # Outputs overlapping each other through different bases.
    buffer = bytearray(2 * fresh[0].nbytes)
    out_end = np.frombuffer(memoryview(buffer), dtype=dtype)[3 : 3 * n + 3].reshape(n, 3)
    out_mid = np.frombuffer(memoryview(buffer), dtype=dtype)[: 3 * n].reshape(n, 3)
    out = (out_mid, out_end, *(np.empty_like(a) for a in fresh[2:]))
    with pytest.raises(ValueError, match="out.mid and out.end share memory"):
        _core.two_bone_ik(root, mid, end, target, out=out)
    # The same through torch: `tensor.numpy()` called twice gives two arrays of one storage.
    torch = pytest.importorskip("torch")
    storage = torch.from_numpy(np.concatenate([root, np.zeros_like(root)]))
    first, second = storage.numpy()[:n], storage.numpy()[:n]
    out = (second, *(np.empty_like(a) for a in fresh[1:]))
    with pytest.raises(ValueError, match="out.mid shares memory with the input root"):
        _core.two_bone_ik(first, mid, end, target, out=out)
    # Separate arrays are fine.
    out = tuple(np.empty_like(a) for a in fresh)
    assert _core.two_bone_ik(root, mid, end, target, out=out)[0] is out[0]
    np.testing.assert_array_equal(out[0], fresh[0])


@pytest.mark.parametrize("detach", [False, True])
def test_a_panic_in_a_binding_is_a_runtime_error(detach):
    # A PanicException derives from BaseException only: `except Exception` would miss it.
    with pytest.raises(RuntimeError, match="internal error in pykin_grasp._core") as caught:
        _core._panic_through_guard(detach)
    assert isinstance(caught.value, Exception)
    assert type(caught.value) is RuntimeError


@st.composite
def huge_point_sets(draw):
    """(N, 3) float64 points at one magnitude from 1e10 to 1e22 m, either side of ±1e18."""
    exponent = draw(st.integers(10, 22))
    count = draw(st.integers(1, 40))
    unit = draw(
        st.lists(
            st.floats(-1.0, 1.0, allow_nan=False), min_size=3 * count, max_size=3 * count
        )
    )
    return np.array(unit, float).reshape(count, 3) * 10.0**exponent


@settings(max_examples=60, deadline=None)
@given(huge_point_sets(), huge_point_sets())
def test_huge_finite_points_are_answered_or_refused_never_nan(query, reference):
    within = max(np.abs(query).max(), np.abs(reference).max()) <= 1e18
    if not within:
        with pytest.raises(ValueError, match=r"±1e18"):
            geo.nearest_neighbors(query, reference)
        with pytest.raises(ValueError, match=r"±1e18"):
            geo.chamfer(query, reference)
        return
    distances, indices = geo.nearest_neighbors(query, reference)
    brute = np.linalg.norm(query[:, None] - reference[None], axis=2)
    assert np.all(np.isfinite(distances))
    # float32 work: within a few float32 ulps of the scene's size of the true nearest distance.
    size = max(np.abs(query).max(), np.abs(reference).max(), 1e10)
    np.testing.assert_allclose(distances, brute.min(axis=1), rtol=0, atol=1e-6 * size)
    np.testing.assert_allclose(brute[np.arange(len(query)), indices], distances, rtol=0, atol=1e-6 * size)
    box = trimesh.creation.box(BOX * size)
    mesh = geo.Mesh(box.vertices, box.faces)
    signed = mesh.signed_distance(query)
    np.testing.assert_allclose(signed, box_sdf(query, BOX * size), rtol=0, atol=1e-6 * size)
