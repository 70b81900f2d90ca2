"""The scene as the in-betweening network sees it: the furniture's solid boxes and the object's
position, in the frame of the two given poses (the canonical start frame of the data).

    from pykin_grasp.model.scene import SceneInputs
    scene = SceneInputs.of(table, object_pose)              # one scene, numpy arrays
    batch = SceneInputs.stack([scene_a, scene_b])            # (B, ...) torch tensors

A table has 5 solids (top, then four legs), a counter or a shelf 1; the rows are padded to
``MAX_SOLIDS`` with a mask, so any furniture kind fits one tensor shape. No table: every solid
masked. The object enters as the translation of its pose (the object frame's origin), which the
data and the pipeline both have without loading the object's mesh.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
import torch

__all__ = ["MAX_SOLIDS", "SOLID_FIELDS", "SceneInputs", "solid_features", "scene_in_frame"]

MAX_SOLIDS = 5
SOLID_FIELDS = ("center_x", "center_y", "center_z", "half_x", "half_y", "half_z", "yaw")


@dataclass
class SceneInputs:
    """The scene inputs of one motion (numpy, unbatched) or of a batch (torch, leading B).

    solids: (S_max, 7) or (B, S_max, 7) float32 rows of ``SOLID_FIELDS`` (``Table.solid_array``:
        centre xyz, half sizes xyz, m, yaw rad), zero rows past the furniture's solids.
    solid_mask: (S_max,) or (B, S_max) bool, True on the real solids.
    object: (3,) or (B, 3) float32 the object's position, m.
    object_mask: () or (B,) bool, True where the object is known.
    """

    solids: Any
    solid_mask: Any
    object: Any
    object_mask: Any

    @classmethod
    def of(cls, table=None, object_pose=None) -> "SceneInputs":
        """The inputs of an ``objects.Table`` (or a (10,) / (6,) table array, NaN: none) and a
        (4, 4) object-to-world pose (or None), numpy arrays."""
        from pykin_grasp.motion import table_from_array

        if table is not None and not hasattr(table, "solid_array"):
            table = table_from_array(table)
        solids = np.zeros((MAX_SOLIDS, len(SOLID_FIELDS)), np.float32)
        mask = np.zeros(MAX_SOLIDS, bool)
        if table is not None:
            rows = table.solid_array()
            if rows.shape[0] > MAX_SOLIDS:
                raise ValueError(f"furniture of {rows.shape[0]} solids does not fit the model's {MAX_SOLIDS} solid tokens")
            solids[: rows.shape[0]] = rows
            mask[: rows.shape[0]] = True
        position = np.zeros(3, np.float32)
        known = object_pose is not None
        if known:
            pose = np.asarray(object_pose.detach().cpu().numpy() if isinstance(object_pose, torch.Tensor) else object_pose, dtype=np.float64)
            if pose.shape != (4, 4):
                raise ValueError(f"object_pose must be a (4, 4) transform, got shape {pose.shape}")
            known = bool(np.isfinite(pose).all())
            if known:
                position[:] = pose[:3, 3]
        return cls(solids=solids, solid_mask=mask, object=position, object_mask=np.asarray(known))

    def as_item(self) -> dict[str, torch.Tensor]:
        """Dataset item entries (``scene_solids``, ``scene_solid_mask``, ``scene_object``, ``scene_object_mask``)."""
        return {
            "scene_solids": torch.as_tensor(self.solids, dtype=torch.float32),
            "scene_solid_mask": torch.as_tensor(self.solid_mask, dtype=torch.bool),
            "scene_object": torch.as_tensor(self.object, dtype=torch.float32),
            "scene_object_mask": torch.as_tensor(self.object_mask, dtype=torch.bool),
        }

    @classmethod
    def from_batch(cls, batch: dict[str, Any]) -> "SceneInputs | None":
        """The batched inputs of a collated batch (None if it holds none)."""
        if "scene_solids" not in batch:
            return None
        return cls(batch["scene_solids"], batch["scene_solid_mask"], batch["scene_object"], batch["scene_object_mask"])

    @classmethod
    def stack(cls, scenes: Sequence["SceneInputs"]) -> "SceneInputs":
        """One batch (torch tensors, leading B) of unbatched scenes."""
        items = [scene.as_item() for scene in scenes]
        if not items:
            raise ValueError("SceneInputs.stack needs at least one scene")
        return cls(*(torch.stack([item[key] for item in items]) for key in ("scene_solids", "scene_solid_mask", "scene_object", "scene_object_mask")))

    def to(self, device, dtype) -> "SceneInputs":
        return SceneInputs(self.solids.to(device, dtype), self.solid_mask.to(device), self.object.to(device, dtype), self.object_mask.to(device))


def solid_features(solids: torch.Tensor) -> torch.Tensor:
    """(..., 8) network features of solid rows (..., 7): centre (3), half sizes (3), cos 2yaw, sin 2yaw.

    A box is the same box turned by π, so its yaw enters as the angle 2 yaw: one encoding per box,
    continuous in the yaw.
    """
    yaw = 2.0 * solids[..., 6:7]
    return torch.cat([solids[..., :6], torch.cos(yaw), torch.sin(yaw)], dim=-1)


def scene_in_frame(table, object_pose, origin, heading: float):
    """A world table and (4, 4) object pose in the frame x -> R(-heading) (x - origin).

    Args:
        table: an ``objects.Table`` or None; object_pose: (4, 4) or None.
        origin: (3,) the frame's origin in the world (its z is ignored: the ground stays at 0).
        heading: the frame's yaw in the world, radians.
    Returns:
        (table, object_pose) in that frame.
    """
    c, s = math.cos(-heading), math.sin(-heading)
    turn = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    shift = np.array([float(origin[0]), float(origin[1]), 0.0])
    moved_table = None
    if table is not None:
        center = turn[:2, :2] @ (np.asarray(table.center, np.float64) - shift[:2])
        moved_table = table.moved(center, float(table.yaw) - heading)
    moved_pose = None
    if object_pose is not None:
        pose = np.asarray(object_pose, np.float64)
        moved_pose = np.eye(4)
        moved_pose[:3, :3] = turn @ pose[:3, :3]
        moved_pose[:3, 3] = turn @ (pose[:3, 3] - shift)
    return moved_table, moved_pose
