"""Triangle meshes prepared for repeated queries: nearest surface points, signed distance,
inside tests. The work is done by the compiled core (``pykin_grasp._core``): a BVH and
angle-weighted pseudo-normals are built once per mesh, then every query runs without the GIL
on all cores, so one ``Mesh`` may be queried from several threads at once.

Signed distance convention: negative inside the solid, positive outside (penetration depth is
``-signed_distance``), in the units of the vertices (metres in this project).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pykin_grasp import _core
from pykin_grasp.geometry._arrays import as_faces, as_points, check_pitch


@dataclass(frozen=True)
class ClosestPoints:
    """Nearest surface points of a batch of query points.

    Attributes:
        points: (N, 3) nearest point on the mesh surface, dtype of the query.
        distances: (N,) Euclidean distance from each query point to it (>= 0, metres).
        faces: (N,) int64 index of the face the nearest point lies on.
    """

    points: np.ndarray
    distances: np.ndarray
    faces: np.ndarray


class Mesh:
    """A triangle mesh with its query structures, built once and queried many times.

    Args:
        vertices: (V, 3) float32 or float64, metres, within ±1e18 (the core computes in float32,
            whose squares overflow beyond that). Stored in float32 (the core's precision).
        faces: (F, 3) integer vertex indices; faces must have three distinct indices in [0, V).
            For volumes the mesh must be watertight with consistent winding (outward normals
            by the right-hand rule); for signed distance / ``contains`` it must be a solid
            (watertight, every part enclosing a volume: see ``solid_problem``). Sliver and
            needle triangles get the float64 answer (see the README's geometry section).

    Raises:
        TypeError: wrong dtypes. ValueError: wrong shapes, NaN/Inf or coordinates beyond
        ±1e18, empty mesh, bad faces.
    """

    __slots__ = ("_core",)

    def __init__(self, vertices, faces):
        self._core = _core.Mesh(as_points("vertices", vertices), as_faces(faces))

    @classmethod
    def from_trimesh(cls, mesh) -> "Mesh":
        """A ``Mesh`` with the vertices and faces of a ``trimesh.Trimesh``."""
        return cls(np.asarray(mesh.vertices), np.asarray(mesh.faces))

    @property
    def vertices(self) -> np.ndarray:
        """(V, 3) float32 vertices (a copy)."""
        return self._core.vertices()

    @property
    def faces(self) -> np.ndarray:
        """(F, 3) int64 faces (a copy)."""
        return self._core.faces()

    @property
    def is_watertight(self) -> bool:
        """True when every edge is shared by exactly two faces with opposite orientation."""
        return self._core.is_watertight

    @property
    def watertight_problem(self) -> str | None:
        """Why the mesh is not watertight (the first offending edge), or None."""
        return self._core.watertight_problem

    @property
    def solid_problem(self) -> str | None:
        """Why the mesh is not a solid, or None: signs (``signed_distance``, ``contains``) need
        a watertight mesh whose every connected part encloses a volume (two faces back to
        back, or a closed surface folded flat, pass the edge test but bound nothing), wound
        outwards overall."""
        return self._core.solid_problem

    def __repr__(self) -> str:
        return (
            f"Mesh({self._core.num_vertices} vertices, {self._core.num_faces} faces, "
            f"watertight={self.is_watertight})"
        )

    def prepare(self) -> "Mesh":
        """Builds the BVH and pseudo-normals now rather than on the first query; returns self."""
        self._core.prepare()
        return self

    def closest_points(self, points) -> ClosestPoints:
        """Nearest points of the surface.

        Args:
            points: (N, 3) float32 or float64 query points, metres.

        Returns:
            ClosestPoints with ``points`` (N, 3) and ``distances`` (N,) in the query's dtype and
            ``faces`` (N,) int64.
        """
        closest, distances, faces = self._core.closest_points(as_points("points", points))
        return ClosestPoints(points=closest, distances=distances, faces=faces)

    def signed_distance(self, points) -> np.ndarray:
        """Signed distance to the surface: negative inside, positive outside, 0 on it.

        Args:
            points: (N, 3) float32 or float64, metres.

        Returns:
            (N,) signed distances (metres) in the query's dtype.

        Raises:
            ValueError: the mesh is not a solid (see ``solid_problem``): the sign would be
                meaningless.
        """
        return self._core.signed_distance(as_points("points", points))

    def signed_distance_and_gradient(self, points) -> tuple[np.ndarray, np.ndarray]:
        """Signed distance (negative inside) and its gradient, the outward unit direction.

        Args:
            points: (N, 3) float32 or float64, metres.

        Returns:
            (signed (N,), gradient (N, 3)), both in the query's dtype. Off the surface the
            gradient is the unit vector from the nearest point, turned outward; on the surface it
            is the angle-weighted pseudo-normal.
        """
        return self._core.signed_distance(as_points("points", points), with_gradient=True)

    def bounded_signed_distances(self, points, rotation, translation, low, high, near: float, band: float, known, known_at,
                                 always=None) -> tuple[np.ndarray, np.ndarray, int]:
        """Signed distances of world points to this mesh placed in the world, measured only where
        they may be below ``band``: for an optimiser that moves the same points a little at each
        step (``grasp.losses.HandObjectQueries``).

        A point farther than ``near`` outside the bounding box ``low``..``high`` (this mesh's
        frame) takes its box distance, directed away from the box; a nearer one keeps the bound
        ``known - |point - known_at|`` (a signed distance moves no faster than its point),
        direction zero, unless that bound is below ``band`` or ``always`` marks it: then it is
        measured (value and outward gradient) and ``known``, ``known_at`` are updated in place.

        Args:
            points: (N, 3) float32 world points. rotation (3, 3), translation (3,): this mesh's
                frame to the world (column vectors). low, high: (3,) its bounding box.
            known: (N,) float32, -inf where never measured; known_at: (N, 3) float32 (both
                C-contiguous, written in place). always: optional (N,) bool.
        Returns:
            (values (N,), directions (N, 3) world, how many were measured), float32.
        """
        def f32(values):
            return np.ascontiguousarray(values, dtype=np.float32)

        for name, array in (("known", known), ("known_at", known_at)):
            if not (isinstance(array, np.ndarray) and array.dtype == np.float32 and array.flags.c_contiguous):
                raise TypeError(f"{name} must be a C-contiguous float32 numpy array (it is written in place)")
        return self._core.bounded_signed_distances(
            f32(as_points("points", points)), f32(rotation), f32(translation), f32(low), f32(high), float(near), float(band),
            None if always is None else np.ascontiguousarray(always, dtype=bool), known, known_at,
        )

    def contains(self, points) -> np.ndarray:
        """(N,) bool: whether each of ``points`` (N, 3) lies strictly inside the solid.

        Raises:
            ValueError: the mesh is not a solid (see ``solid_problem``).
        """
        return self._core.contains(as_points("points", points))

    def voxel_volume(self, pitch: float = 0.005) -> float:
        """Volume (m³) of this mesh's filled voxelisation: lattice centres inside × pitch³.

        The lattice is anchored at the world origin (centres at ``(i + 1/2) * pitch``) and
        cached on the mesh per pitch, so later volume queries against it are cheap.
        """
        return self._core.voxel_volume(check_pitch(pitch))
