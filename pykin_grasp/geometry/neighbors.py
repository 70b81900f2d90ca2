"""Nearest neighbours between point sets (chamfer terms, contact maps), by a 16-wide
bounding-box tree built in the compiled core over the reference points on each call;
``chamfer`` answers both directions between two sets at once."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pykin_grasp import _core
from pykin_grasp.geometry._arrays import as_points


@dataclass(frozen=True)
class NearestNeighbors:
    """For each query point, its nearest reference point.

    Attributes:
        distances: (N,) Euclidean distances, metres, in the common dtype of the inputs (computed
            in float32, as everywhere in the core: relative error ~1e-7).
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


@dataclass(frozen=True)
class Chamfer:
    """Nearest neighbours both ways between two point sets ``a`` and ``b``.

    Attributes:
        a_to_b: for each point of ``a``, its nearest point of ``b`` (distances (N,), indices (N,)).
        b_to_a: for each point of ``b``, its nearest point of ``a`` (distances (M,), indices (M,)).

    The chamfer distance in its usual forms is ``a_to_b.distances.mean() +
    b_to_a.distances.mean()`` (or the same with squared distances).
    """

    a_to_b: NearestNeighbors
    b_to_a: NearestNeighbors

    def __iter__(self):
        return iter((self.a_to_b, self.b_to_a))


def chamfer(a, b) -> Chamfer:
    """Nearest neighbours of ``a`` in ``b`` and of ``b`` in ``a`` (the terms of a chamfer
    distance), in one call: each set is sorted and built into a tree once and serves as the
    other's queries.
    Same answers as ``nearest_neighbors(a, b)`` and ``nearest_neighbors(b, a)``.

    Args:
        a: (N, 3) float32 or float64, N >= 1.
        b: (M, 3) float32 or float64, M >= 1. If the dtypes differ both are computed in float64.

    Returns:
        Chamfer(a_to_b, b_to_a); unpacks as ``a_to_b, b_to_a = chamfer(a, b)``.
    """
    a = as_points("a", a)
    b = as_points("b", b)
    for name, points in (("a", a), ("b", b)):
        if len(points) == 0:
            raise ValueError(f"{name} must hold at least one point, got shape {points.shape}")
    if a.dtype != b.dtype:
        a, b = a.astype(np.float64), b.astype(np.float64)
    a_distances, a_indices, b_distances, b_indices = _core.chamfer(a, b)
    return Chamfer(
        a_to_b=NearestNeighbors(distances=a_distances, indices=a_indices),
        b_to_a=NearestNeighbors(distances=b_distances, indices=b_indices),
    )
