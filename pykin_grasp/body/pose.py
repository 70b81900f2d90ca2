"""The pose of one character in the paper's representation, and its flat vector X.

Rotations are 6D: the first two rows of the rotation matrix, as
`pytorch_kinematics.transforms.matrix_to_rotation_6d` / `rotation_6d_to_matrix` define them.
Every local rotation is expressed in the world-aligned axes of the rest pose (the SMPL-X
convention), so the identity everywhere gives the backend's rest pose.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch
from pytorch_kinematics.transforms import matrix_to_rotation_6d, rotation_6d_to_matrix

if TYPE_CHECKING:
    from pykin_grasp.body.model import BodyModel

__all__ = ["Pose", "matrix_to_rotation_6d", "rotation_6d_to_matrix"]


@dataclass(eq=False)  # tensors have no single truth value; compare fields with torch.equal
class Pose:
    """A batch of poses of one skeleton.

    Attributes:
        transl: (..., 3) translation of the root from its rest position, metres (world Z-up).
        root_orient: (..., 6) world rotation of the root, 6D.
        body_pose: (..., Jb, 6) local rotations of the body joints (root excluded), 6D.
        hand_pose: (..., Jh, 6) local rotations of the right-hand joints, 6D.
    """

    transl: torch.Tensor
    root_orient: torch.Tensor
    body_pose: torch.Tensor
    hand_pose: torch.Tensor

    def __post_init__(self) -> None:
        fields = {
            "transl": (self.transl, (3,)),
            "root_orient": (self.root_orient, (6,)),
            "body_pose": (self.body_pose, (None, 6)),
            "hand_pose": (self.hand_pose, (None, 6)),
        }
        batch_shape = None
        for name, (value, trailing) in fields.items():
            if not isinstance(value, torch.Tensor):
                raise TypeError(f"Pose.{name} must be a torch.Tensor, got {type(value).__name__}")
            if not value.is_floating_point():
                raise TypeError(f"Pose.{name} must be floating point, got {value.dtype}")
            expected = "(..., " + ", ".join("J" if t is None else str(t) for t in trailing) + ")"
            if value.dim() < len(trailing) or any(
                t is not None and s != t for s, t in zip(value.shape[-len(trailing):], trailing)
            ):
                raise ValueError(f"Pose.{name} must have shape {expected}, got {tuple(value.shape)}")
            leading = value.shape[: value.dim() - len(trailing)]
            if batch_shape is None:
                batch_shape = leading
            elif leading != batch_shape:
                raise ValueError(
                    f"Pose fields must share their leading dims: transl has {tuple(batch_shape)}, "
                    f"{name} has {tuple(leading)}"
                )
        dtypes = {v.dtype for v, _ in fields.values()}
        devices = {v.device for v, _ in fields.values()}
        if len(dtypes) > 1 or len(devices) > 1:
            raise TypeError(f"Pose fields must share one dtype and device, got {dtypes} on {devices}")

    @property
    def batch_shape(self) -> torch.Size:
        """The leading dims (...) shared by every field."""
        return self.transl.shape[:-1]

    @property
    def dtype(self) -> torch.dtype:
        return self.transl.dtype

    @property
    def device(self) -> torch.device:
        return self.transl.device

    def fields(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """(transl, root_orient, body_pose, hand_pose)."""
        return self._fields()

    def __getitem__(self, index) -> "Pose":
        """Index the leading dims only, e.g. `pose[3]`, `pose[:, 10:20]`."""
        if not isinstance(index, tuple):
            index = (index,)
        if any(item is Ellipsis or item is None for item in index) or len(index) > len(self.batch_shape):
            raise IndexError(
                f"a Pose indexes its {len(self.batch_shape)} leading dims with ints, slices or "
                f"tensors (no Ellipsis/None), got {index!r}"
            )
        return Pose(*(field[index] for field in self._fields()))

    def reshape(self, *batch_shape: int) -> "Pose":
        """The same poses with leading dims `batch_shape` (as `torch.reshape`, -1 allowed)."""
        return Pose(
            self.transl.reshape(*batch_shape, 3),
            self.root_orient.reshape(*batch_shape, 6),
            self.body_pose.reshape(*batch_shape, *self.body_pose.shape[-2:]),
            self.hand_pose.reshape(*batch_shape, *self.hand_pose.shape[-2:]),
        )

    def to(self, *args, **kwargs) -> "Pose":
        """A copy on another device / dtype (same arguments as `torch.Tensor.to`)."""
        return Pose(*(field.to(*args, **kwargs) for field in self._fields()))

    def detach(self) -> "Pose":
        return Pose(*(field.detach() for field in self._fields()))

    def _fields(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        return self.transl, self.root_orient, self.body_pose, self.hand_pose

    def check_finite(self) -> None:
        """Raise ValueError if any field holds NaN or Inf."""
        for name, field in zip(("transl", "root_orient", "body_pose", "hand_pose"), self._fields()):
            if not torch.isfinite(field).all():
                raise ValueError(f"Pose.{name} holds NaN or Inf values")

    def rotation_matrices(self) -> torch.Tensor:
        """(..., 1 + Jb + Jh, 3, 3) the root, body and hand rotations as matrices, in that order."""
        six_d = torch.cat([self.root_orient[..., None, :], self.body_pose, self.hand_pose], dim=-2)
        return rotation_6d_to_matrix(six_d)

    def to_vector(self) -> torch.Tensor:
        """X of the paper: (..., 9 + 6 (Jb + Jh)) = [transl, root_orient, body_pose, hand_pose]."""
        return torch.cat(
            [
                self.transl,
                self.root_orient,
                self.body_pose.flatten(-2),
                self.hand_pose.flatten(-2),
            ],
            dim=-1,
        )

    @staticmethod
    def from_vector(vector: torch.Tensor, body_model: "BodyModel") -> "Pose":
        """Split X (..., 9 + 6 (Jb + Jh)) back into a Pose of `body_model`'s skeleton."""
        body_count = len(body_model.body_joints) - 1
        hand_count = len(body_model.hand_joints)
        size = 9 + 6 * (body_count + hand_count)
        if not isinstance(vector, torch.Tensor):
            raise TypeError(f"vector must be a torch.Tensor, got {type(vector).__name__}")
        if vector.dim() < 1 or vector.shape[-1] != size:
            raise ValueError(
                f"vector must have shape (..., {size}) for this body model, got {tuple(vector.shape)}"
            )
        leading = vector.shape[:-1]
        body_end = 9 + 6 * body_count
        return Pose(
            transl=vector[..., :3],
            root_orient=vector[..., 3:9],
            body_pose=vector[..., 9:body_end].reshape(*leading, body_count, 6),
            hand_pose=vector[..., body_end:].reshape(*leading, hand_count, 6),
        )

    @staticmethod
    def from_matrices(transl: torch.Tensor, rotations: torch.Tensor, body_count: int) -> "Pose":
        """A Pose from (..., 3) translations and (..., 1 + Jb + Jh, 3, 3) rotation matrices
        (root, then `body_count` body joints, then the hand joints)."""
        six_d = matrix_to_rotation_6d(rotations)
        return Pose(
            transl=transl,
            root_orient=six_d[..., 0, :],
            body_pose=six_d[..., 1 : 1 + body_count, :],
            hand_pose=six_d[..., 1 + body_count :, :],
        )
