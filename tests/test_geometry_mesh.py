"""Mesh queries of the compiled core against independent references: brute force over every
triangle, trimesh's proximity and ray-based containment, analytic normals of a sphere."""

import threading

import numpy as np
import pytest
import trimesh

from geometry_cases import brute_force_distances, hand, icosphere, mug, points_around
from pykin_grasp import geometry as geo

MESHES = {"icosphere": icosphere, "mug": mug, "hand": hand}


def test_closest_points_match_brute_force_on_an_icosphere():
    sphere = icosphere()
    points = points_around(sphere, 150, seed=1)
    result = geo.Mesh.from_trimesh(sphere).closest_points(points)
    np.testing.assert_allclose(result.distances, brute_force_distances(sphere, points), atol=2e-7)
    # The reported point lies on the reported face, at the reported distance.
    on_face = trimesh.triangles.closest_point(sphere.triangles[result.faces], result.points)
    np.testing.assert_allclose(on_face, result.points, atol=1e-6)
    np.testing.assert_allclose(
        np.linalg.norm(result.points - points, axis=1), result.distances, atol=1e-6
    )


@pytest.mark.parametrize("which", ["mug", "hand"])
def test_closest_points_match_trimesh_on_realistic_meshes(which):
    mesh = MESHES[which]()
    points = points_around(mesh, 300, seed=2)
    result = geo.Mesh.from_trimesh(mesh).closest_points(points)
    _, expected, _ = trimesh.proximity.closest_point(mesh, points)
    # trimesh prunes its candidate faces and now and then misses the nearest one by a few
    # micrometres (checked against brute force below), so it bounds the answer from above.
    assert np.all(result.distances <= expected + 1e-7)
    np.testing.assert_allclose(result.distances, expected, atol=1e-4)
    disagree = np.abs(result.distances - expected) > 1e-7
    subset = disagree | (np.arange(len(points)) % 15 == 0)
    np.testing.assert_allclose(
        result.distances[subset], brute_force_distances(mesh, points[subset]), atol=2e-7
    )
    assert result.points.shape == (len(points), 3) and result.faces.dtype == np.int64


@pytest.mark.parametrize("which", ["icosphere", "mug", "hand"])
def test_signs_match_trimesh_contains(which):
    mesh = MESHES[which]()
    points = points_around(mesh, 400, seed=3)
    ours = geo.Mesh.from_trimesh(mesh)
    signed = ours.signed_distance(points)
    distances = ours.closest_points(points).distances
    expected_inside = mesh.contains(points)
    # Ray casting is unreliable within float noise of the surface; compare away from it.
    clear = distances > 1e-5
    np.testing.assert_array_equal((signed < 0)[clear], expected_inside[clear])
    np.testing.assert_array_equal(ours.contains(points)[clear], expected_inside[clear])
    np.testing.assert_allclose(np.abs(signed), distances, atol=1e-7)


def test_signed_distance_of_a_sphere_and_its_gradient_are_analytic():
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=1.0)
    rng = np.random.default_rng(4)
    directions = rng.normal(size=(500, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    radii = rng.uniform(0.3, 2.0, size=(500, 1))
    points = directions * radii
    signed, gradient = geo.Mesh.from_trimesh(sphere).signed_distance_and_gradient(points)
    # The icosphere lies within 1e-3 of the unit sphere at this subdivision.
    np.testing.assert_allclose(signed, radii[:, 0] - 1.0, atol=1e-3)
    np.testing.assert_allclose(np.linalg.norm(gradient, axis=1), 1.0, atol=1e-5)
    np.testing.assert_allclose(gradient, directions, atol=2e-2)


def test_points_on_the_surface_have_zero_distance_and_an_outward_gradient():
    sphere = icosphere()
    mesh = geo.Mesh.from_trimesh(sphere)
    signed, gradient = mesh.signed_distance_and_gradient(sphere.vertices)
    np.testing.assert_allclose(signed, 0.0, atol=1e-7)
    outward = sphere.vertices / np.linalg.norm(sphere.vertices, axis=1, keepdims=True)
    assert np.all(np.sum(gradient * outward, axis=1) > 0.95)


def test_sign_needs_a_watertight_mesh():
    sphere = icosphere()
    open_mesh = geo.Mesh(sphere.vertices, sphere.faces[1:])
    assert not open_mesh.is_watertight and "boundary" in open_mesh.watertight_problem
    with pytest.raises(ValueError, match="watertight"):
        open_mesh.signed_distance(np.zeros((1, 3)))
    with pytest.raises(ValueError, match="watertight"):
        open_mesh.contains(np.zeros((1, 3)))
    # Unsigned queries still work on an open mesh.
    assert open_mesh.closest_points(np.zeros((1, 3))).distances[0] == pytest.approx(0.05, abs=2e-3)


def test_inconsistent_winding_is_not_watertight():
    sphere = icosphere()
    faces = sphere.faces.copy()
    faces[0] = faces[0][::-1]
    mesh = geo.Mesh(sphere.vertices, faces)
    assert not mesh.is_watertight and "direction" in mesh.watertight_problem


def test_one_mesh_answers_four_threads_like_serial_calls():
    source = mug()
    mesh = geo.Mesh.from_trimesh(source)
    batches = [points_around(source, 2000, seed=10 + k) for k in range(4)]
    serial = [(mesh.closest_points(b).distances, mesh.signed_distance(b)) for b in batches]
    results = [None] * 4
    start = threading.Barrier(4)

    def work(k):
        start.wait()
        results[k] = [
            (mesh.closest_points(batches[k]).distances, mesh.signed_distance(batches[k]))
            for _ in range(3)
        ]

    threads = [threading.Thread(target=work, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for k in range(4):
        for distances, signed in results[k]:
            np.testing.assert_array_equal(distances, serial[k][0])
            np.testing.assert_array_equal(signed, serial[k][1])


def test_float32_and_float64_queries_agree_and_keep_their_dtype():
    source = hand()
    mesh = geo.Mesh.from_trimesh(source)
    points = points_around(source, 200, seed=5)
    r64 = mesh.closest_points(points)
    r32 = mesh.closest_points(points.astype(np.float32))
    assert r64.distances.dtype == np.float64 and r32.distances.dtype == np.float32
    np.testing.assert_allclose(r32.distances, r64.distances, atol=1e-6)
    np.testing.assert_array_equal(
        mesh.signed_distance(points) < 0, mesh.signed_distance(points.astype(np.float32)) < 0
    )
