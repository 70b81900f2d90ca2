"""Measurements of a grasp: finger contact distances and hand-object penetration volumes.

These are the numbers the target-pose report gives; they are computed outside the optimisation,
on the final pose, with the compiled core (voxel volume, signed distance) and with manifold3d
(exact boolean volume) as the independent check.
"""

from __future__ import annotations

import numpy as np

from pykin_grasp.objects.scene import Scene


def hand_in_object_frame(scene: Scene, hand_vertices: np.ndarray) -> np.ndarray:
    """World hand vertices (Vh, 3) -> the object's frame (Vh, 3) float64, where its meshes live."""
    return scene.to_object_frame(np.asarray(hand_vertices, dtype=np.float64))


def contact_distances_mm(scene: Scene, hand_vertices: np.ndarray, pad_vertex_ids: dict[str, np.ndarray]) -> dict[str, float]:
    """Per finger, how far its pad is from the object surface, in millimetres.

    Args:
        scene: the placed object.
        hand_vertices: (Vh, 3) world hand vertices, metres.
        pad_vertex_ids: finger name -> indices into ``hand_vertices`` of that finger's pad.

    Returns:
        finger name -> max(0, min signed distance over the pad) * 1000; 0 means touching or
        pressing in (pressing in is measured by the penetration volume instead).
    """
    local = hand_in_object_frame(scene, hand_vertices)
    signed = scene.obj.core_mesh.signed_distance(np.ascontiguousarray(local))
    return {name: float(max(0.0, np.min(signed[ids])) * 1000.0) for name, ids in pad_vertex_ids.items()}


def penetration_volume_voxel_cm3(scene: Scene, hand_vertices: np.ndarray, hand_faces: np.ndarray, pitch: float = 0.005) -> float:
    """Hand-object intersection volume (cm^3) by the voxel method of the paper's INTER-VOLUME
    (object voxelised filled at ``pitch`` m, voxel centres inside the hand counted)."""
    from pykin_grasp import geometry

    local = hand_in_object_frame(scene, hand_vertices)
    hand = geometry.Mesh(np.ascontiguousarray(local), np.ascontiguousarray(hand_faces, dtype=np.int64))
    return float(geometry.intersection_volume(hand, scene.obj.core_mesh, pitch=pitch) * 1e6)


def penetration_volume_exact_cm3(scene: Scene, hand_vertices: np.ndarray, hand_faces: np.ndarray) -> float:
    """Hand-object intersection volume (cm^3) from a manifold3d boolean; NaN if manifold3d does
    not accept the posed hand mesh as a closed manifold."""
    import manifold3d

    local = hand_in_object_frame(scene, hand_vertices)
    hand = manifold3d.Manifold(
        manifold3d.Mesh(
            vert_properties=np.ascontiguousarray(local, dtype=np.float32),
            tri_verts=np.ascontiguousarray(hand_faces, dtype=np.uint32),
        )
    )
    if hand.status() != manifold3d.Error.NoError:
        return float("nan")
    return float((hand ^ scene.obj.manifold).volume() * 1e6)
