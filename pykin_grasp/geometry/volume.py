"""Interpenetration volume of two watertight solids, by voxels (the paper's INTER-VOLUME).

The object is voxelised, filled (solid, not a surface shell), on a lattice anchored at the
world origin with voxel centres at ``(i + 1/2) * pitch``; the voxel centres that lie inside the
other solid are counted and multiplied by ``pitch³``. The object's voxelisation is cached on the
object ``Mesh`` per pitch, so measuring a moving hand against it frame after frame only
rasterises the hand over the object's columns.
"""

from __future__ import annotations

import numpy as np

from pykin_grasp import _core
from pykin_grasp.geometry._arrays import as_coordinates, as_faces, check_pitch
from pykin_grasp.geometry.mesh import Mesh


def _require_mesh(name: str, value) -> Mesh:
    if not isinstance(value, Mesh):
        raise TypeError(f"{name} must be a pykin_grasp.geometry.Mesh, got {type(value).__name__}")
    return value


def intersection_volume(a: Mesh, b: Mesh, pitch: float = 0.005) -> float:
    """Volume (m³) of ``b``'s filled voxels whose centres lie inside ``a``.

    Args:
        a: the solid measured into (e.g. a hand), watertight.
        b: the object voxelised (cached on ``b`` per pitch), watertight.
        pitch: voxel side, metres (5 mm in the paper's metric).

    Raises:
        TypeError: ``a``/``b`` are not ``Mesh``. ValueError: not watertight, bad pitch.
    """
    return _core.intersection_volume(
        _require_mesh("a", a)._core, _require_mesh("b", b)._core, check_pitch(pitch)
    )


def intersection_volumes(frames_vertices, faces, obj: Mesh, pitch: float = 0.005) -> np.ndarray:
    """:func:`intersection_volume` of every frame of one moving mesh against ``obj``.

    Args:
        frames_vertices: (T, V, 3) float32 or float64, the mesh's vertices in each frame.
        faces: (F, 3) integer faces shared by all frames (watertight).
        obj: the object ``Mesh`` (watertight).
        pitch: voxel side, metres.

    Returns:
        (T,) float64 volumes, m³. Frames run in parallel, without the GIL.
    """
    frames = as_coordinates("frames_vertices", frames_vertices, "(T, V, 3)", ndim=3)
    return _core.intersection_volumes(
        frames, as_faces(faces), _require_mesh("obj", obj)._core, check_pitch(pitch)
    )
