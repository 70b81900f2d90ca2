"""Mesh queries of the compiled core against independent references: trimesh's proximity and
containment queries, brute force over every triangle, and analytic spheres."""

import numpy as np
import pytest
import trimesh

from pykin_grasp import geometry as geo
from pykin_grasp.geometry import reference_meshes


@pytest.fixture(scope="module")
def sphere():
    return trimesh.creation.icosphere(subdivisions=2, radius=0.05)


@pytest.fixture(scope="module")
def mug():
    vertices, faces = reference_meshes.to_arrays(reference_meshes.mug())
    return trimesh.Trimesh(vertices, faces, process=False)


@pytest.fixture(scope="module")
def hand():
    vertices, faces = reference_meshes.to_arrays(reference_meshes.hand_proxy())
    return trimesh.Trimesh(vertices, faces, process=False)


def brute_force_distances(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """Distance from each point to every triangle, minimised: no acceleration structure."""
    triangles = mesh.triangles
    best = np.full(len(points), np.inf)
    for start in range(0, len(triangles), 256):
        block = triangles[start : start + 256]
        pairs_tri = np.repeat(block[None], len(points), axis=0).reshape(-1, 3, 3)
        pairs_pt = np.repeat(points, len(block), axis=0)
        closest = trimesh.triangles.closest_point(pairs_tri, pairs_pt)
        d = np.linalg.norm(closest - pairs_pt, axis=1).reshape(len(points), len(block))
        best = np.minimum(best, d.min(axis=1))
    return best


def points_around(mesh: trimesh.Trimesh, count: int, seed: int, spread: float = 0.3):
    """Points near the surface, inside and outside, plus some far away."""
    rng = np.random.default_rng(seed)
    surface, _ = trimesh.sample.sample_surface(mesh, count, seed=seed)
    scale = mesh.scale
    near = surface + rng.normal(scale=0.02 * scale, size=surface.shape)
    box = mesh.bounds[0] + rng.uniform(-spread, 1 + spread, size=(count, 3)) * mesh.extents
    return np.concatenate([near, box])


def test_closest_points_match_brute_force_on_an_icosphere(sphere):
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
def test_closest_points_match_trimesh_on_realistic_meshes(which, request):
    mesh = request.getfixturevalue(which)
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
