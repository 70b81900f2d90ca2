"""Nearest neighbours between point sets (chamfer terms, contact maps), by a kd-tree built in
the compiled core over the reference points on each call."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pykin_grasp import _core
from pykin_grasp.geometry._arrays import as_points


@dataclass(frozen=True)
class NearestNeighbors:
    """For each query point, its nearest reference point.

    Attributes:
        distances: (N,) Euclidean distances, metres, in the common dtype of the inputs.
        indices: (N,) int64 row of the nearest reference point.

    Unpacks as ``distances, indices = nearest_neighbors(query, reference)``.
    """

    distances: np.ndarray
    indices: np.ndarray

    def __iter__(self):
        return iter((self.distances, self.indices))


def nearest_neighbors(query, reference) -> NearestNeighbors:
    """Nearest reference point of every query point.

    Args:
        query: (N, 3) float32 or float64.
        reference: (M, 3) float32 or float64, M >= 1. If the dtypes differ both are computed
            in float64.

    Returns:
        NearestNeighbors(distances (N,), indices (N,) int64). Ties go to either point.
    """
    query = as_points("query", query)
    reference = as_points("reference", reference)
    if query.dtype != reference.dtype:
        query, reference = query.astype(np.float64), reference.astype(np.float64)
    distances, indices = _core.nearest_neighbors(query, reference)
    return NearestNeighbors(distances=distances, indices=indices)
