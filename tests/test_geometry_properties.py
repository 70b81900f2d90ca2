"""Property tests (hypothesis) of the geometry core's invariants."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from manifold3d import Manifold

from geometry_cases import icosphere
from pykin_grasp import geometry as geo
from pykin_grasp.geometry import reference_meshes

SPHERE = geo.Mesh.from_trimesh(icosphere())
coordinates = st.floats(-0.2, 0.2, allow_nan=False, width=64)
point_sets = st.lists(st.tuples(coordinates, coordinates, coordinates), min_size=1, max_size=40)


@st.composite
def solids(draw):
    """A box or ball of random size, placement and rotation."""
    size = [draw(st.floats(0.01, 0.08)) for _ in range(3)]
    if draw(st.booleans()):
        solid = Manifold.cube(size, center=True)
    else:
        solid = Manifold.sphere(size[0] / 2, circular_segments=24).scale([1.0, size[1] / size[0], 1.0])
    angles = [draw(st.floats(0.0, 360.0)) for _ in range(3)]
    shift = [draw(st.floats(-0.05, 0.05)) for _ in range(3)]
    return solid.rotate(angles).translate(shift)


@settings(max_examples=25, deadline=None)
@given(solids(), st.sampled_from([0.004, 0.0025]))
def test_volume_of_a_mesh_with_itself_is_its_own_voxel_volume(solid, pitch):
    mesh = geo.Mesh(*reference_meshes.to_arrays(solid))
    own = mesh.voxel_volume(pitch)
    assert geo.intersection_volume(mesh, mesh, pitch) == own
    # ... and that voxel volume estimates the solid's true volume.
    assert abs(own - solid.volume()) <= 0.5 * solid.surface_area() * pitch + 1e-9


@settings(max_examples=40, deadline=None)
@given(point_sets)
def test_distances_are_non_negative_and_float32_agrees_with_float64(points):
    points = np.array(points)
    r64 = SPHERE.closest_points(points)
    r32 = SPHERE.closest_points(points.astype(np.float32))
    assert np.all(r64.distances >= 0)
    np.testing.assert_allclose(r32.distances, r64.distances, atol=1e-6)
    np.testing.assert_allclose(np.abs(SPHERE.signed_distance(points)), r64.distances, atol=1e-7)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 319), st.floats(0.01, 0.98), st.floats(0.01, 0.98))
def test_points_on_the_surface_have_zero_distance(face, u, v):
    if u + v >= 0.99:
        u, v = u / 2, v / 2
    a, b, c = icosphere().triangles[face]
    point = a + u * (b - a) + v * (c - a)
    result = SPHERE.closest_points(point[None])
    assert result.distances[0] < 1e-7
    assert abs(SPHERE.signed_distance(point[None])[0]) < 1e-7


@settings(max_examples=30, deadline=None)
@given(point_sets, point_sets)
def test_nearest_neighbor_distance_is_symmetric_for_single_points(query, reference):
    query, reference = np.array(query), np.array(reference)
    d_qr = geo.nearest_neighbors(query[:1], reference[:1]).distances
    d_rq = geo.nearest_neighbors(reference[:1], query[:1]).distances
    np.testing.assert_allclose(d_qr, d_rq, atol=0.0)
    distances, indices = geo.nearest_neighbors(query, reference)
    brute = np.linalg.norm(query[:, None] - reference[None], axis=2)
    np.testing.assert_allclose(distances, brute.min(axis=1), atol=1e-6)
