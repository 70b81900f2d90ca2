"""Candidate grasp frames on a placed object: where the palm goes and how the right hand is turned.

A grasp frame is a surface point, its outward normal, and the hand's wanted orientation there:
the palm faces into the object (palm normal = -normal), the thumb points along ``thumb``, and the
fingers along ``fingers`` = palm_normal x thumb (the right hand's triple: thumb x fingers = palm
normal). Two kinds of frames are proposed:

* side grasps, on the face of the object turned to the character's right and front, thumb up and
  fingers wrapping forward, as people take a cup or a bottle;
* top grasps, on upward faces near the character, palm down and fingers pointing away from the
  character, for low or flat objects (a donut, a hammer lying down).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pykin_grasp.objects.scene import Scene


@dataclass(frozen=True)
class GraspFrames:
    """K candidate grasp frames in the world (metres).

    Attributes:
        points: (K, 3) surface points the palm is placed over.
        normals: (K, 3) outward unit surface normals there.
        palm_normals: (K, 3) wanted palm normal (= -normals).
        fingers: (K, 3) wanted direction of the straight fingers, unit, orthogonal to palm_normals.
        thumbs: (K, 3) wanted thumb direction, unit; thumbs x fingers = palm_normals.
        kinds: K strings, "side" or "top".
    """

    points: np.ndarray
    normals: np.ndarray
    palm_normals: np.ndarray
    fingers: np.ndarray
    thumbs: np.ndarray
    kinds: tuple[str, ...]

    def __len__(self) -> int:
        return len(self.kinds)


def _unit(vectors: np.ndarray) -> np.ndarray:
    return vectors / np.linalg.norm(vectors, axis=-1, keepdims=True).clip(min=1e-12)


def _farthest_point_order(points: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of ``count`` points spread over ``points`` (N, 3), starting from a seeded random one."""
    chosen = [int(rng.integers(len(points)))]
    distance = np.linalg.norm(points - points[chosen[0]], axis=1)
    while len(chosen) < min(count, len(points)):
        index = int(np.argmax(distance))
        chosen.append(index)
        distance = np.minimum(distance, np.linalg.norm(points - points[index], axis=1))
    return np.array(chosen)


def grasp_frames(scene: Scene, character_xy, count: int = 4, seed: int = 0) -> GraspFrames:
    """Propose ``count`` grasp frames on ``scene``'s object for a character standing at ``character_xy``.

    Args:
        scene: the placed object.
        character_xy: (2,) where the character stands before walking up (m); it sets which side
            of the object is the near one.
        count: number of frames K.
        seed: picks among equally good surface samples.

    Returns:
        GraspFrames with K = ``count`` frames (fewer only if the object offers fewer samples).
    """
    if count < 1:
        raise ValueError(f"count must be >= 1, got {count}")
    rng = np.random.default_rng(seed)
    points, normals = (array.astype(np.float64) for array in scene.object_points())
    centre = scene.object_center()
    towards_object = centre[:2] - np.asarray(character_xy, dtype=np.float64)
    if np.linalg.norm(towards_object) < 1e-6:
        raise ValueError("the character stands on the object; it needs to stand apart from it")
    forward = np.append(_unit(towards_object), 0.0)
    right = np.array([forward[1], -forward[0], 0.0])
    up = np.array([0.0, 0.0, 1.0])
    low, high = points[:, 2].min(), points[:, 2].max()
    height = high - low

    side_direction = _unit(right - 0.6 * forward)
    side_score = normals @ side_direction
    relative_height = (points[:, 2] - low) / max(height, 1e-9)
    side_ok = (np.abs(normals[:, 2]) < 0.3) & (side_score > 0.7) & (relative_height > 0.3) & (relative_height < 0.85)
    # a side grasp needs room for the fingers below the palm's centre line: 4 cm of object height
    if height < 0.05:
        side_ok[:] = False
    near_half = (points - centre) @ forward < 0.3 * np.ptp((points - centre) @ forward)
    top_ok = (normals[:, 2] > 0.8) & near_half & (points[:, 2] > low + 0.6 * height)

    side_count = 0
    if side_ok.any() and top_ok.any():
        side_count = count - 1 if height >= 0.08 else 1
    elif side_ok.any():
        side_count = count
    top_count = count - side_count
    if not side_ok.any() and not top_ok.any():
        # odd shapes: fall back to whatever faces the character most
        side_ok = normals @ (-forward) >= np.quantile(normals @ (-forward), 0.9)
        side_count, top_count = count, 0

    chosen, kinds = [], []
    for mask, wanted, kind in ((side_ok, side_count, "side"), (top_ok, top_count, "top")):
        if wanted == 0 or not mask.any():
            continue
        pool = np.flatnonzero(mask)
        order = _farthest_point_order(points[pool], wanted, rng)
        chosen.extend(pool[order].tolist())
        kinds.extend([kind] * len(order))
    chosen = np.array(chosen)
    frame_points, frame_normals = points[chosen], _unit(normals[chosen])
    palm_normals = -frame_normals
    thumbs, fingers = [], []
    for normal, kind in zip(frame_normals, kinds):
        if kind == "side":
            thumb = _unit(up - (up @ normal) * normal)
        else:
            finger = _unit(forward - (forward @ normal) * normal)
            thumb = np.cross(finger, -normal)
        thumbs.append(thumb)
        fingers.append(np.cross(-normal, thumb))
    return GraspFrames(
        points=frame_points,
        normals=frame_normals,
        palm_normals=palm_normals,
        fingers=_unit(np.array(fingers)),
        thumbs=_unit(np.array(thumbs)),
        kinds=tuple(kinds),
    )
