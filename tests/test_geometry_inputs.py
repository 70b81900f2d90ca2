"""Bad input to the geometry API: each case raises ValueError/TypeError naming what was
expected, non-contiguous layouts are read correctly, and nothing crashes the interpreter."""

import numpy as np
import pytest
import torch

from geometry_cases import icosphere
from pykin_grasp import _core
from pykin_grasp import geometry as geo


@pytest.fixture(scope="module")
def sphere():
    return icosphere()


@pytest.fixture(scope="module")
def mesh(sphere):
    return geo.Mesh.from_trimesh(sphere)


def query_methods(mesh):
    return {
        "closest_points": lambda p: mesh.closest_points(p).distances,
        "signed_distance": mesh.signed_distance,
        "contains": mesh.contains,
        "nearest_neighbors": lambda p: geo.nearest_neighbors(p, np.asarray(mesh.vertices, p.dtype)).distances
        if isinstance(p, np.ndarray) and p.dtype.kind == "f"
        else geo.nearest_neighbors(p, mesh.vertices).distances,
    }


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_non_finite_points_and_vertices_are_rejected(mesh, sphere, value):
    points = np.zeros((4, 3))
    points[2, 1] = value
    for name, query in query_methods(mesh).items():
        with pytest.raises(ValueError, match="finite"):
            query(points)
    vertices = np.array(sphere.vertices)
    vertices[5, 0] = value
    with pytest.raises(ValueError, match="finite"):
        geo.Mesh(vertices, sphere.faces)
    with pytest.raises(ValueError, match="finite"):
        geo.nearest_neighbors(np.zeros((2, 3)), points)


def test_float64_beyond_float32_range_is_rejected(sphere):
    vertices = np.array(sphere.vertices)
    vertices[0, 0] = 1e300
    with pytest.raises(ValueError, match="finite"):
        geo.Mesh(vertices, sphere.faces)


@pytest.mark.parametrize("shape", [(5,), (5, 2), (5, 4), (2, 5, 3), ()])
def test_wrong_point_shapes_name_the_expected_shape(mesh, shape):
    for name, query in query_methods(mesh).items():
        with pytest.raises(ValueError, match=r"\(N, 3\)"):
            query(np.zeros(shape))


@pytest.mark.parametrize("dtype", [np.int64, np.int32, np.float16, np.complex128, bool, object])
def test_wrong_point_dtypes_name_the_expected_dtype(mesh, dtype):
    points = np.zeros((3, 3), dtype=dtype)
    for name, query in query_methods(mesh).items():
        with pytest.raises(TypeError, match="float32 or float64"):
            query(points)


def test_fortran_ordered_and_strided_points_are_read_correctly(mesh, sphere):
    rng = np.random.default_rng(0)
    points = rng.normal(scale=0.06, size=(200, 3))
    expected = mesh.signed_distance(points)
    fortran = np.asfortranarray(points)
    strided = np.zeros((200, 6))
    strided[:, ::2] = points
    strided = strided[:, ::2]
    transposed = np.ascontiguousarray(points.T).T
    big_endian = points.astype(">f8")
    for layout in (fortran, strided, transposed, big_endian):
        np.testing.assert_array_equal(mesh.signed_distance(layout), expected)
        np.testing.assert_array_equal(mesh.closest_points(layout).distances, mesh.closest_points(points).distances)
    reference = np.asfortranarray(np.array(sphere.vertices))
    np.testing.assert_array_equal(
        geo.nearest_neighbors(fortran, reference).indices,
        geo.nearest_neighbors(points, np.ascontiguousarray(reference)).indices,
    )
    fortran_mesh = geo.Mesh(np.asfortranarray(sphere.vertices), np.asfortranarray(sphere.faces))
    np.testing.assert_array_equal(fortran_mesh.signed_distance(points), expected)


def test_the_core_itself_refuses_fortran_order_rather_than_scrambling(sphere):
    core_mesh = _core.Mesh(np.ascontiguousarray(sphere.vertices), np.ascontiguousarray(sphere.faces, np.int64))
    with pytest.raises(ValueError, match="C-contiguous"):
        core_mesh.closest_points(np.asfortranarray(np.random.default_rng(0).normal(size=(10, 3))))
    with pytest.raises(ValueError, match="C-contiguous"):
        _core.Mesh(np.asfortranarray(sphere.vertices), np.ascontiguousarray(sphere.faces, np.int64))
    with pytest.raises(TypeError, match="int64"):
        _core.Mesh(np.ascontiguousarray(sphere.vertices), np.ascontiguousarray(sphere.faces, np.int32))
    with pytest.raises(TypeError, match="float32 or float64"):
        core_mesh.signed_distance([[0.0, 0.0, 0.0]])


def test_empty_meshes_are_rejected(sphere):
    with pytest.raises(ValueError, match="at least one vertex and one face"):
        geo.Mesh(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64))
    with pytest.raises(ValueError, match="at least one vertex and one face"):
        geo.Mesh(sphere.vertices, np.zeros((0, 3), dtype=np.int64))
    with pytest.raises(ValueError, match="reference"):
        geo.nearest_neighbors(np.zeros((3, 3)), np.zeros((0, 3)))


def test_no_query_points_give_empty_results(mesh):
    empty = np.zeros((0, 3))
    assert mesh.closest_points(empty).points.shape == (0, 3)
    assert mesh.signed_distance(empty).shape == (0,)
    assert mesh.contains(empty).shape == (0,)


@pytest.mark.parametrize("bad", [-1, 162, 10**12])
def test_out_of_range_faces_name_the_valid_range(sphere, bad):
    faces = np.array(sphere.faces)
    faces[7, 1] = bad
    with pytest.raises(ValueError, match=r"faces\[7\].*\[0, 162\)"):
        geo.Mesh(sphere.vertices, faces)


def test_degenerate_faces_are_rejected_and_zero_area_faces_tolerated(sphere):
    faces = np.array(sphere.faces)
    faces[3] = [faces[3, 0], faces[3, 0], faces[3, 2]]
    with pytest.raises(ValueError, match=r"faces\[3\].*degenerate"):
        geo.Mesh(sphere.vertices, faces)
    # Three distinct but collinear vertices: a zero-area sliver is valid input.
    vertices = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0]], dtype=np.float64)
    sliver = geo.Mesh(vertices, [[0, 1, 2], [0, 2, 3]])
    assert np.isfinite(sliver.closest_points(np.array([[1.0, -1.0, 0.5]])).distances).all()


def test_wrong_face_shapes_and_dtypes(sphere):
    with pytest.raises(ValueError, match=r"\(F, 3\)"):
        geo.Mesh(sphere.vertices, np.zeros((4, 4), dtype=np.int64))
    with pytest.raises(TypeError, match="integer"):
        geo.Mesh(sphere.vertices, np.asarray(sphere.faces, dtype=np.float64))
    with pytest.raises(ValueError, match=r"\(V, 3\)|\(N, 3\)"):
        geo.Mesh(np.zeros((10, 2)), sphere.faces)


def test_frames_input_is_checked(mesh, sphere):
    faces = sphere.faces
    with pytest.raises(ValueError, match=r"\(T, V, 3\)"):
        geo.intersection_volumes(np.zeros((162, 3)), faces, mesh)
    with pytest.raises(TypeError, match="float32 or float64"):
        geo.intersection_volumes(np.zeros((2, 162, 3), dtype=np.int64), faces, mesh)
    with pytest.raises(ValueError, match=r"\[0, 10\)"):
        geo.intersection_volumes(np.zeros((2, 10, 3)), faces, mesh)
    frames = np.stack([sphere.vertices] * 2)
    frames[1, 3, 2] = np.nan
    with pytest.raises(ValueError, match="finite"):
        geo.intersection_volumes(frames, faces, mesh)
    with pytest.raises(TypeError, match="Mesh"):
        geo.intersection_volumes(frames, faces, sphere)


def test_torch_entry_point_checks_its_input(mesh):
    with pytest.raises(TypeError, match="Tensor"):
        geo.signed_distance_torch(mesh, np.zeros((3, 3)))
    with pytest.raises(TypeError, match="float32 or float64"):
        geo.signed_distance_torch(mesh, torch.zeros((3, 3), dtype=torch.int64))
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        geo.signed_distance_torch(mesh, torch.zeros((3, 2)))
    with pytest.raises(TypeError, match="Mesh"):
        geo.signed_distance_torch("mesh", torch.zeros((3, 3)))
