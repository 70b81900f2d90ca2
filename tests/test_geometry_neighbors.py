"""Nearest neighbours of the compiled core against scipy's cKDTree."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from geometry_cases import hand, mug
from pykin_grasp import geometry as geo


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_nearest_neighbors_match_ckdtree_both_ways(dtype):
    hand_points = np.asarray(hand().vertices)
    object_points = np.asarray(mug().sample(4096, seed=0)) + [0.02, 0.0, 0.01]
    for query, reference in ((hand_points, object_points), (object_points, hand_points)):
        result = geo.nearest_neighbors(query.astype(dtype), reference.astype(dtype))
        expected_distance, _ = cKDTree(reference).query(query)
        assert result.distances.dtype == dtype and result.indices.dtype == np.int64
        tolerance = 1e-6 if dtype == np.float32 else 1e-7
        np.testing.assert_allclose(result.distances, expected_distance, atol=tolerance)
        # The index names a point at the reported distance (ties may pick either point).
        np.testing.assert_allclose(
            np.linalg.norm(reference[result.indices] - query, axis=1), expected_distance, atol=tolerance
        )


def test_unpacks_as_distances_then_indices_and_handles_duplicates():
    rng = np.random.default_rng(1)
    reference = rng.normal(size=(300, 3))
    reference = np.concatenate([reference, reference[:40]])
    query = np.concatenate([rng.normal(size=(2000, 3)) * 3, reference[:10]])
    distances, indices = geo.nearest_neighbors(query, reference)
    expected, _ = cKDTree(reference).query(query)
    np.testing.assert_allclose(distances, expected, atol=1e-6)
    np.testing.assert_allclose(distances[-10:], 0.0, atol=0.0)


def test_one_reference_point_and_no_queries():
    reference = np.array([[1.0, 2.0, 3.0]])
    distances, indices = geo.nearest_neighbors(np.zeros((5, 3)), reference)
    np.testing.assert_allclose(distances, np.linalg.norm(reference[0]))
    assert np.all(indices == 0)
    distances, indices = geo.nearest_neighbors(np.zeros((0, 3)), reference)
    assert distances.shape == (0,) and indices.shape == (0,)


def test_mixed_dtypes_compute_in_float64():
    rng = np.random.default_rng(2)
    result = geo.nearest_neighbors(
        rng.normal(size=(10, 3)).astype(np.float32), rng.normal(size=(20, 3))
    )
    assert result.distances.dtype == np.float64


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_chamfer_matches_ckdtree_both_ways(dtype):
    hand_points = np.asarray(hand().vertices)
    object_points = np.asarray(mug().sample(4096, seed=0)) + [0.02, 0.0, 0.01]
    a_to_b, b_to_a = geo.chamfer(hand_points.astype(dtype), object_points.astype(dtype))
    tolerance = 1e-6 if dtype == np.float32 else 1e-7
    for result, query, reference in ((a_to_b, hand_points, object_points), (b_to_a, object_points, hand_points)):
        expected, _ = cKDTree(reference).query(query)
        assert result.distances.dtype == dtype and result.indices.dtype == np.int64
        assert result.distances.shape == (len(query),)
        np.testing.assert_allclose(result.distances, expected, atol=tolerance)
        np.testing.assert_allclose(np.linalg.norm(reference[result.indices] - query, axis=1), expected, atol=tolerance)


@pytest.mark.parametrize("sizes", [(1, 1), (1, 500), (5000, 3), (2000, 9000)])
def test_chamfer_equals_nearest_neighbors_each_way(sizes):
    # Spread-out clouds (groups of queries far apart, so some take the one-at-a-time path),
    # one set far from the other, and sets from 1 point to more than the serial threshold (8192).
    rng = np.random.default_rng(sum(sizes))
    a = rng.normal(size=(sizes[0], 3)) * [1.0, 0.2, 0.05]
    b = rng.normal(size=(sizes[1], 3)) * 0.3 + [0.5, 2.0, 0.0]
    result = geo.chamfer(a, b)
    for got, (query, reference) in zip(result, ((a, b), (b, a))):
        expected = geo.nearest_neighbors(query, reference)
        np.testing.assert_array_equal(got.distances, expected.distances)
        expected_distance, _ = cKDTree(reference).query(query)
        # The core computes in float32 whatever the storage (relative error ~1e-7).
        np.testing.assert_allclose(got.distances, expected_distance, rtol=1e-6, atol=1e-7)


def test_chamfer_rejects_bad_input():
    points = np.zeros((4, 3))
    with pytest.raises(ValueError, match="a must hold at least one point"):
        geo.chamfer(np.zeros((0, 3)), points)
    with pytest.raises(ValueError, match="b must hold at least one point"):
        geo.chamfer(points, np.zeros((0, 3)))
    bad = points.copy()
    bad[1, 2] = np.nan
    with pytest.raises(ValueError, match="finite"):
        geo.chamfer(points, bad)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        geo.chamfer(np.zeros((4, 2)), points)
    with pytest.raises(TypeError):
        geo.chamfer(np.zeros((4, 3), dtype=np.int64), points)
    mixed = geo.chamfer(points.astype(np.float32), points + 1.0)
    assert mixed.a_to_b.distances.dtype == np.float64
