"""Hand-object metrics: interpenetration volume (V1/V5/V10, voxel and exact) and the fingertips'
distance to the object at the last frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pykin_grasp.metrics._arrays import as_float_array

__all__ = ["FingertipDistances", "InterVolume", "fingertip_distances", "inter_volume"]

WINDOWS = (1, 5, 10)
M3_TO_CM3 = 1e6


@dataclass(frozen=True)
class InterVolume:
    """Hand-object interpenetration of the last frames of a motion, cm^3.

    v1_cm3, v5_cm3, v10_cm3: max over the last 1, 5, 10 frames of the voxel volume (the paper's
        INTER-VOLUME: the object voxelised filled, voxel centres inside the hand counted, x pitch^3).
    exact_v1_cm3, exact_v5_cm3, exact_v10_cm3: the same maxima of the exact intersection volume
        (a manifold3d boolean), or None when not asked for.
    frames_cm3: (min(T, 10),) the voxel volume of each of the last frames, oldest first.
    exact_frames_cm3: the same for the exact volume, or None.
    """

    v1_cm3: float
    v5_cm3: float
    v10_cm3: float
    exact_v1_cm3: float | None
    exact_v5_cm3: float | None
    exact_v10_cm3: float | None
    frames_cm3: np.ndarray
    exact_frames_cm3: np.ndarray | None


def _object_meshes(obj):
    """The compiled Mesh and (lazily) the manifold3d solid of ``obj``."""
    from pykin_grasp import geometry

    if isinstance(obj, geometry.Mesh):
        return obj, None
    core = getattr(obj, "core_mesh", None)
    if isinstance(core, geometry.Mesh):  # an objects.GraspObject
        return core, obj
    raise TypeError(f"obj must be a pykin_grasp.geometry.Mesh or an objects.GraspObject, got {type(obj).__name__}")


def _manifold(vertices: np.ndarray, faces: np.ndarray, what: str):
    import manifold3d

    solid = manifold3d.Manifold(
        manifold3d.Mesh(
            vert_properties=np.ascontiguousarray(vertices, dtype=np.float32),
            tri_verts=np.ascontiguousarray(faces, dtype=np.uint32),
        )
    )
    if solid.status() != manifold3d.Error.NoError:
        raise ValueError(f"{what} is not a closed manifold mesh for manifold3d ({solid.status().name}); it must be watertight")
    return solid


def inter_volume(hand_vertices, hand_faces, obj, pitch: float = 0.005, exact: bool = True) -> InterVolume:
    """INTER-VOLUME of a motion's last frames: V1, V5, V10 (cm^3), voxel and exact.

    The voxel volume is the compiled core's (``geometry.intersection_volumes``): the object is
    voxelised at ``pitch`` (filled, cached on its Mesh), the voxel centres inside the hand mesh
    are counted, times pitch^3. The exact one intersects the two solids with manifold3d.
    Sequences shorter than 10 frames take the maxima over the frames they have.

    Args:
        hand_vertices: (T, V, 3) the right-hand vertices per frame, metres, in the frame of
            ``obj``'s vertices.
        hand_faces: (F, 3) integer triangles over them, watertight (wrist sealed).
        obj: the object, a ``geometry.Mesh`` or an ``objects.GraspObject`` (whose cached
            manifold is reused), watertight.
        pitch: voxel side, metres (5 mm in the paper).
        exact: also compute the manifold3d volume (about 10 ms a frame).
    """
    from pykin_grasp import geometry

    frames = as_float_array("hand_vertices", hand_vertices, (None, None, 3), min_frames=1)
    faces = np.asarray(hand_faces)
    if faces.ndim != 2 or faces.shape[1] != 3 or faces.dtype.kind not in "iu":
        raise ValueError(f"hand_faces must be an (F, 3) integer array, got {faces.shape} {faces.dtype}")
    mesh, grasp_object = _object_meshes(obj)
    last = frames[-max(WINDOWS):]
    voxel_cm3 = geometry.intersection_volumes(last, faces.astype(np.int64), mesh, pitch=pitch) * M3_TO_CM3
    exact_cm3 = None
    if exact:
        object_solid = grasp_object.manifold if grasp_object is not None else _manifold(mesh.vertices, mesh.faces, "obj")
        exact_cm3 = np.array(
            [(_manifold(v, faces, "the hand mesh") ^ object_solid).volume() * M3_TO_CM3 for v in last]
        )

    def window_max(values, window):
        return None if values is None else float(values[-window:].max())

    return InterVolume(
        *(window_max(voxel_cm3, w) for w in WINDOWS),
        *(window_max(exact_cm3, w) for w in WINDOWS),
        frames_cm3=voxel_cm3,
        exact_frames_cm3=exact_cm3,
    )


@dataclass(frozen=True)
class FingertipDistances:
    """Signed distance of each fingertip to the object surface at the last frame, millimetres
    (negative inside the object: that is penetration depth -sdf).

    per_finger_mm: (5,) thumb..pinky. mean_abs_mm: mean of their absolute values.
    """

    per_finger_mm: np.ndarray
    mean_abs_mm: float


def fingertip_distances(fingertips_last, obj) -> FingertipDistances:
    """Contact distance of each fingertip at the last frame.

    Args:
        fingertips_last: (5, 3) fingertip positions (thumb..pinky), metres, in ``obj``'s frame.
        obj: ``geometry.Mesh`` or ``objects.GraspObject``, watertight (a sign is needed).
    """
    tips = as_float_array("fingertips_last", fingertips_last, (None, 3), min_frames=1)
    mesh, _ = _object_meshes(obj)
    distance_mm = np.asarray(mesh.signed_distance(tips), dtype=np.float64) * 1e3
    return FingertipDistances(per_finger_mm=distance_mm, mean_abs_mm=float(np.abs(distance_mm).mean()))
