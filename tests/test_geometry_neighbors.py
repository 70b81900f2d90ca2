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
