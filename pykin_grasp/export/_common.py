"""What every export needs of a motion: its checks, its body model, and its rig posed frame by frame.

The exporters share one `PosedRig`: the pose's local rotations per bone, the shape's rest
skeleton and the bind orientations, all as float64 numpy arrays, so that each writer is plain
array work over the same numbers.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from pykin_grasp._files import atomic_write

# (x, y, z) Z-up -> (x, z, -y) Y-up: the world turn that glTF and BVH readers expect.
Z_UP_TO_Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


@dataclass(frozen=True)
class PosedRig:
    """A motion's character and its poses, as the exporters read them (N bones, T frames, float64).

    Attributes:
        body_model: the `body.BodyModel` used.
        shape: (S,) the character's shape parameters.
        bone_names: N names of the backend's bones (Anny's 104 bones, SMPL-X's 55 joints).
        bone_parents: N parent bone indices (-1 for the root).
        driven: (N,) bool, the bones a pose rotation turns (the others keep their rest rotation).
        pose_rotations: (T, 1 + Jb + Jh, 3, 3) the pose's own rotations (root, body, right hand),
            those of joints 0 .. 36 of the joint tree, world-aligned local rotations.
        local_rotations: (T, N, 3, 3) D_c, each bone's local rotation in world-aligned axes
            (identity for bones that are not driven); the root's is its world rotation.
        root_positions: (T, 3) the root bone's head in the world, metres.
        rest_heads: (N, 3) h_c, bone heads of the rest mesh, metres.
        rest_offsets: (N, 3) o_c, head in the parent's world-aligned frame at the identity pose.
        rotation_offsets: (N, 3, 3) S_c of `kinematics.skinning_transforms` (identity for SMPL-X).
        reference_orientations: (N, 3, 3) U_c, each bone's frame at the identity pose (Anny's
            reference orientations; identity for SMPL-X); the bind frame is B_c = S_c^T U_c.
        identity_joints: (J, 3) the J joints at the identity pose (transl 0), metres.
    """

    body_model: object
    shape: np.ndarray
    bone_names: list[str]
    bone_parents: list[int]
    driven: np.ndarray
    pose_rotations: np.ndarray
    local_rotations: np.ndarray
    root_positions: np.ndarray
    rest_heads: np.ndarray
    rest_offsets: np.ndarray
    rotation_offsets: np.ndarray
    reference_orientations: np.ndarray
    identity_joints: np.ndarray

    @property
    def frame_count(self) -> int:
        return self.local_rotations.shape[0]


def check_motion(motion) -> None:
    """TypeError for a non-Motion, ValueError for NaN/Inf in its arrays (tensors can be changed in place)."""
    from pykin_grasp.motion import Motion

    if not isinstance(motion, Motion):
        raise TypeError(f"motion must be a pykin_grasp.motion.Motion, got {type(motion).__name__}")
    for name in ("X", "joints"):
        if not torch.isfinite(getattr(motion, name)).all():
            raise ValueError(f"Motion.{name} holds NaN or Inf values: nothing to export")


def resolve_body_model(motion, body_model=None):
    """The body model of `motion` (default `motion.body.load()`), checked against its BodyRef.

    Raises:
        TypeError: `body_model` is not a `body.BodyModel`.
        ValueError: its backend, gender, shape size, pose-vector size or joint count differ from
            the motion's.
    """
    from pykin_grasp.body import BodyModel

    ref = motion.body
    if body_model is None:
        body_model = ref.load()
    if not isinstance(body_model, BodyModel):
        raise TypeError(f"body_model must be a pykin_grasp.body.BodyModel, got {type(body_model).__name__}")
    if body_model.backend != ref.backend:
        raise ValueError(f"the motion is for a {ref.backend!r} body but body_model is {body_model.backend!r}")
    gender = getattr(body_model, "gender", "neutral")
    if ref.backend == "smplx" and gender != ref.gender:
        raise ValueError(f"the motion is for the {ref.gender} SMPL-X model but body_model is the {gender} one")
    if ref.shape.shape[0] != body_model.shape_size:
        raise ValueError(
            f"the motion's shape has {ref.shape.shape[0]} parameters, "
            f"this {body_model.backend} model takes {body_model.shape_size}"
        )
    pose_size = 9 + 6 * (len(body_model.body_joints) - 1 + len(body_model.hand_joints))
    if motion.X.shape[1] != pose_size:
        raise ValueError(f"the motion's pose vectors have {motion.X.shape[1]} numbers, this body model's have {pose_size}")
    if motion.joints.shape[1] != body_model.joint_count:
        raise ValueError(
            f"the motion has {motion.joints.shape[1]} joints per frame, this body model has {body_model.joint_count}"
        )
    return body_model


def posed_rig(motion, body_model) -> PosedRig:
    """The `PosedRig` of a checked motion and body model (one forward of the identity pose)."""
    from pykin_grasp.body import Pose

    model = body_model
    with torch.no_grad():
        shape = motion.body.shape_tensor(model.dtype).to(model.device)
        shaped = model.with_shape(shape)
        pose = Pose.from_vector(motion.X.to(dtype=model.dtype, device=model.device), model)
        rotations = pose.rotation_matrices()  # (T, slots, 3, 3)
        identity = torch.eye(3, dtype=model.dtype, device=model.device).expand(rotations.shape[0], 1, 3, 3)
        # slot_of_bone points bones that no pose rotation drives at the appended identity.
        local = torch.cat([rotations, identity], dim=1)[:, model.slot_of_bone]
        rest = shaped.rest
        identity_joints = shaped.forward(model.rest_pose()).joints
        root_positions = pose.transl + rest.heads[0, 0]
    bone_count = len(model.bone_parents)
    as64 = lambda tensor: tensor.detach().cpu().numpy().astype(np.float64)  # noqa: E731
    eye = np.broadcast_to(np.eye(3), (bone_count, 3, 3)).copy()
    rotation_offsets = eye if rest.rotation_offsets is None else as64(rest.rotation_offsets[0])
    reference = getattr(model, "reference_orientations", None)
    reference = eye if reference is None else as64(reference)
    names = list(getattr(model, "bone_labels", None) or _smplx_bone_names(model))
    return PosedRig(
        body_model=model,
        shape=motion.body.shape.astype(np.float64),
        bone_names=names,
        bone_parents=[-1] + [int(p) for p in model.bone_parents[1:]],
        driven=(model.slot_of_bone < model.slot_count).cpu().numpy(),
        pose_rotations=as64(rotations),
        local_rotations=as64(local),
        root_positions=as64(root_positions),
        rest_heads=as64(rest.heads[0]),
        rest_offsets=as64(rest.offsets[0]),
        rotation_offsets=rotation_offsets,
        reference_orientations=reference,
        identity_joints=as64(identity_joints),
    )


# The 55 joints of the `smplx` package, in its order (the bones of the SMPL-X rig).
SMPLX_BONE_NAMES = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2", "left_ankle",
    "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar", "right_collar", "head",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist", "jaw",
    "left_eye_smplhf", "right_eye_smplhf",
    *(f"left_{finger}{segment}" for finger in ("index", "middle", "pinky", "ring", "thumb") for segment in (1, 2, 3)),
    *(f"right_{finger}{segment}" for finger in ("index", "middle", "pinky", "ring", "thumb") for segment in (1, 2, 3)),
)  # fmt: skip


def _smplx_bone_names(model) -> tuple[str, ...]:
    if len(model.bone_parents) != len(SMPLX_BONE_NAMES):
        raise ValueError(f"a {model.backend} rig with {len(model.bone_parents)} bones has no known bone names")
    return SMPLX_BONE_NAMES


def output_path(path, suffix: str) -> Path:
    """`path` as a Path with `suffix` appended when it has another, checked to be writable.

    Raises:
        ValueError: the path is a folder, or a parent on its way is a file.
        PermissionError: its folder exists but cannot be written.
    """
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"path must be a str or os.PathLike, got {type(path).__name__}")
    path = Path(path)
    if path.suffix.lower() != suffix:
        path = path.with_name(path.name + suffix)
    if path.is_dir():
        raise ValueError(f"cannot write the export to {path}: it is a folder, expected a file path")
    folder = path.parent
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    if not folder.is_dir():
        raise ValueError(f"cannot write the export to {path}: {folder} is a file, not a folder")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise PermissionError(f"cannot write the export to {path}: the folder {folder} is not writable")
    return path


def write_atomically(path: Path, write: Callable[[str], None]) -> Path:
    """`atomic_write`, its OSError reworded to name the export's path."""
    try:
        atomic_write(path, write)
    except OSError as error:
        raise type(error)(f"cannot write the export to {path}: {error}") from error
    return path


def quaternions_xyzw(matrices: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations -> (..., 4) unit quaternions (x, y, z, w), float64."""
    from pykin_grasp.rotations import matrix_to_quaternion

    wxyz = np.asarray(matrix_to_quaternion(np.ascontiguousarray(matrices, dtype=np.float64)), dtype=np.float64)
    return np.concatenate([wxyz[..., 1:], wxyz[..., :1]], axis=-1)


def continuous_quaternions(quaternions: np.ndarray) -> np.ndarray:
    """(T, ..., 4) quaternions with each frame's sign flipped to the previous frame's hemisphere, so
    that interpolating between keys turns the short way (q and -q are the same rotation)."""
    result = quaternions.copy()
    for frame in range(1, len(result)):
        flip = (result[frame] * result[frame - 1]).sum(-1) < 0
        result[frame][flip] *= -1.0
    return result
