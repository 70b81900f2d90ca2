"""Graspable objects: a library name or a mesh file in, one watertight solid with surface samples out."""

from __future__ import annotations

import functools
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from pykin_grasp.objects.library import LIBRARY
from pykin_grasp.objects.repair import MeshRepairWarning, RepairReport, repair_mesh

SURFACE_SAMPLES = 4096


@dataclass(eq=False)
class GraspObject:
    """A watertight object in its own frame (z up, resting on z = 0, metres).

    Attributes:
        name: library name, or the file's stem for a loaded mesh.
        mesh: the solid as a ``trimesh.Trimesh`` (watertight, outward-facing winding).
        points: (4096, 3) float32 points sampled uniformly (by area) on the surface.
        normals: (4096, 3) float32 outward unit normals at ``points``.
        seed: the seed that chose the size variation and the surface samples.
        source: the file it came from, or None for a library object.
        offset: (3,) float64 translation that was added to the source vertices (the file's, or the
            builder's) to put the object in its frame (bottom at z = 0, bounding box centred on z).
        repair: RepairReport of what was wrong with the source mesh and what was changed (volume
            before/after, Hausdorff distance), or None when it was a clean solid already.
    """

    name: str
    mesh: trimesh.Trimesh
    points: np.ndarray
    normals: np.ndarray
    seed: int
    source: Path | None = None
    offset: np.ndarray = field(default_factory=lambda: np.zeros(3))
    repair: RepairReport | None = None

    @functools.cached_property
    def core_mesh(self):
        """The object as a ``pykin_grasp.geometry.Mesh`` (BVH built once, on first use)."""
        from pykin_grasp import geometry

        return geometry.Mesh(
            np.ascontiguousarray(self.mesh.vertices, dtype=np.float64),
            np.ascontiguousarray(self.mesh.faces, dtype=np.int64),
        )

    @functools.cached_property
    def manifold(self):
        """The object as a ``manifold3d.Manifold``, for exact booleans (penetration volumes)."""
        import manifold3d

        return manifold3d.Manifold(
            manifold3d.Mesh(
                vert_properties=np.ascontiguousarray(self.mesh.vertices, dtype=np.float32),
                tri_verts=np.ascontiguousarray(self.mesh.faces, dtype=np.uint32),
            )
        )

    @property
    def extents(self) -> np.ndarray:
        """(3,) bounding-box size in metres."""
        return np.asarray(self.mesh.extents, dtype=np.float64)

    @property
    def volume(self) -> float:
        """Enclosed volume in m^3."""
        return float(self.mesh.volume)


def names() -> list[str]:
    """The names of the procedural library objects, in a fixed order."""
    return list(LIBRARY)


def load(name_or_path: str | os.PathLike, seed: int = 0, scale: float = 1.0, repair: bool = True) -> GraspObject:
    """Load a library object by name, or any mesh file trimesh reads (``.ply``, ``.obj``, ``.stl``, ...).

    Args:
        name_or_path: a name from ``names()``, or a path to a mesh file.
        seed: chooses the library object's size/proportion variation and the surface samples.
        scale: multiplies a file's coordinates (e.g. 0.001 for a file in millimetres); the result
            is in metres. Library objects are already in metres and must use 1.0.
        repair: a file that is not a clean solid (open seams, holes, several overlapping or
            touching parts, crossing faces, inward faces) is made one (see ``objects.repair``);
            the object's ``repair`` says what changed and a ``MeshRepairWarning`` is issued.
            False refuses such a file instead.

    Returns:
        GraspObject in the object frame (z up, bottom at z = 0, bounding box centred on the z axis).

    Raises:
        ValueError: unknown name, missing or unreadable file, empty mesh, a mesh with no inside
            (an open sheet: the message says so), or, with ``repair=False``, a mesh that is not a
            clean solid (the message names its problems).
        TypeError: ``name_or_path`` is not a string or path, or ``seed`` is not an integer.
    """
    if not isinstance(name_or_path, (str, os.PathLike)):
        raise TypeError(f"name_or_path must be a library name or a path, got {type(name_or_path).__name__}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"seed must be an int, got {type(seed).__name__}")
    if not 0 <= seed < 2**32:
        raise ValueError(f"seed must be in [0, 2**32), got {seed}")
    if isinstance(scale, bool) or not isinstance(scale, (int, float, np.integer, np.floating)):
        raise TypeError(f"scale must be a number (metres per mesh unit, e.g. 0.001 for mm), got {type(scale).__name__}")
    if not np.isfinite(scale) or scale <= 0:
        raise ValueError(f"scale must be a positive finite number, got {scale}")
    text = os.fspath(name_or_path)
    if text in LIBRARY:
        if scale != 1.0:
            raise ValueError("scale applies to mesh files only; library objects are built in metres")
        solid = LIBRARY[text].build(np.random.default_rng(seed))
        mesh_data = solid.to_mesh()
        mesh = trimesh.Trimesh(
            np.asarray(mesh_data.vert_properties, dtype=np.float64)[:, :3],
            np.asarray(mesh_data.tri_verts, dtype=np.int64),
            process=True,
        )
        mesh, offset = _to_object_frame(mesh)
        return _with_samples(text, mesh, int(seed), source=None, offset=offset)
    path = Path(text)
    if not path.suffix and not path.exists():
        raise ValueError(f"unknown object {text!r}: expected one of {names()} or a path to a mesh file")
    mesh, report = _read_mesh_file(path, scale, repair)
    mesh, offset = _to_object_frame(mesh)
    return _with_samples(path.stem, mesh, int(seed), source=path, offset=offset, repair=report)


def from_trimesh(mesh: trimesh.Trimesh, name: str = "mesh", seed: int = 0, repair: bool = True) -> GraspObject:
    """Wrap an in-memory mesh (metres) as a GraspObject, repairing and re-framing it as ``load`` does."""
    if not isinstance(mesh, trimesh.Trimesh):
        raise TypeError(f"mesh must be a trimesh.Trimesh, got {type(mesh).__name__}")
    mesh, report = _repaired(mesh.copy(), name, repair)
    mesh, offset = _to_object_frame(mesh)
    return _with_samples(name, mesh, int(seed), source=None, offset=offset, repair=report)


# Larger than this (m) is no object a hand grasps: most likely a file in mm or cm.
MAX_OBJECT_EXTENT_M = 3.0


def _read_mesh_file(path: Path, scale: float, repair: bool) -> tuple[trimesh.Trimesh, RepairReport | None]:
    if not path.exists():
        raise ValueError(f"mesh file not found: {path}")
    if not path.is_file():
        raise ValueError(f"expected a mesh file, got a directory: {path}")
    try:
        # unprocessed first: processing drops NaN vertices, which would leave an open sheet and
        # the wrong diagnosis
        loaded = trimesh.load(path, force="mesh", process=False)
    except Exception as error:  # trimesh raises many types for corrupt files; name the file instead
        raise ValueError(f"could not read a mesh from {path}: {error}") from error
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0 or len(loaded.vertices) == 0:
        raise ValueError(f"{path} holds no triangles (expected a surface mesh, got {type(loaded).__name__})")
    if not np.all(np.isfinite(loaded.vertices)):
        raise ValueError(f"{path} has NaN or infinite vertex coordinates")
    # the extent of the referenced vertices, before processing (whose vertex merge rounds
    # coordinates to integers and breaks on a mesh a trillion units across)
    used = np.asarray(loaded.vertices, dtype=np.float64)[np.unique(np.asarray(loaded.faces))] * float(scale)
    extent = float(np.max(np.ptp(used, axis=0)))
    if extent > MAX_OBJECT_EXTENT_M:
        raise ValueError(
            f"{path} is {extent:.3g} m across after scale={scale:g}; a graspable object is under {MAX_OBJECT_EXTENT_M:g} m. "
            f"If the file is not in metres, pass its scale: scale={_suggested_scale(extent)} would make it "
            f"{extent * _suggested_scale(extent):.3g} m"
        )
    loaded = trimesh.Trimesh(np.asarray(loaded.vertices, dtype=np.float64) * float(scale), loaded.faces, process=True)
    return _repaired(loaded, str(path), repair, stacklevel=4)


def _suggested_scale(extent: float) -> float:
    """The unit (mm, cm, dm) that brings a mesh ``extent`` m across under half a metre."""
    for unit in (0.1, 0.01, 0.001, 1e-4, 1e-5, 1e-6):
        if extent * unit <= 0.5:
            return unit
    return 0.5 / extent


def _repaired(mesh: trimesh.Trimesh, label: str, repair: bool, stacklevel: int = 3) -> tuple[trimesh.Trimesh, RepairReport | None]:
    """``mesh`` as one closed, outward-wound solid and the report of what changed (None: nothing),
    or a ValueError saying why it has no inside."""
    result = repair_mesh(mesh, label, repair=repair)
    if result.report is not None:
        # once per mesh, where the user called load/from_trimesh: their solid is not their file
        warnings.warn(result.report.summary(), MeshRepairWarning, stacklevel=stacklevel)
    else:
        parts = int(result.mesh.body_count)
        if parts > 1:
            warnings.warn(
                f"{label}: {parts} disjoint parts loaded as one object (the grasp treats them as one rigid solid)",
                MeshRepairWarning,
                stacklevel=stacklevel,
            )
    return result.mesh, result.report


def _to_object_frame(mesh: trimesh.Trimesh) -> tuple[trimesh.Trimesh, np.ndarray]:
    """Translate so the bottom is at z = 0 and the bounding box is centred on the z axis."""
    low, high = mesh.bounds
    offset = -np.array([(low[0] + high[0]) / 2, (low[1] + high[1]) / 2, low[2]])
    mesh.apply_translation(offset)
    return mesh, offset


def _with_samples(
    name: str,
    mesh: trimesh.Trimesh,
    seed: int,
    source: Path | None,
    offset: np.ndarray,
    repair: RepairReport | None = None,
) -> GraspObject:
    points, face_index = trimesh.sample.sample_surface(mesh, SURFACE_SAMPLES, seed=seed)
    normals = mesh.face_normals[face_index]
    return GraspObject(
        name=name,
        mesh=mesh,
        points=np.ascontiguousarray(points, dtype=np.float32),
        normals=np.ascontiguousarray(normals, dtype=np.float32),
        seed=seed,
        source=source,
        offset=offset,
        repair=repair,
    )
