"""Meshes and point sets shared by the geometry tests (cached: each is built once per run)."""

from functools import lru_cache

import numpy as np
import trimesh

from pykin_grasp.geometry import reference_meshes


@lru_cache(maxsize=None)
def icosphere() -> trimesh.Trimesh:
    return trimesh.creation.icosphere(subdivisions=2, radius=0.05)


@lru_cache(maxsize=None)
def mug() -> trimesh.Trimesh:
    return trimesh.Trimesh(*reference_meshes.to_arrays(reference_meshes.mug()), process=False)


@lru_cache(maxsize=None)
def hand() -> trimesh.Trimesh:
    return trimesh.Trimesh(
        *reference_meshes.to_arrays(reference_meshes.hand_proxy()), process=False
    )


def points_around(mesh: trimesh.Trimesh, count: int, seed: int, spread: float = 0.3) -> np.ndarray:
    """``2 * count`` points: near the surface (inside and outside), and over the bounding box."""
    rng = np.random.default_rng(seed)
    surface, _ = trimesh.sample.sample_surface(mesh, count, seed=seed)
    near = surface + rng.normal(scale=0.02 * mesh.scale, size=surface.shape)
    box = mesh.bounds[0] + rng.uniform(-spread, 1 + spread, size=(count, 3)) * mesh.extents
    return np.concatenate([near, box])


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
