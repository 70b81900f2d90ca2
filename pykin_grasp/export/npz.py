"""Motion as a plain .npz: AMASS's keys for SMPL-X, the project's documented keys for Anny.

SMPL-X (AMASS): `poses` (T, 165) holds smplx's 55 joints as axis-angle in its order (root,
21 body, jaw, two eyes, 15 left-hand, 15 right-hand joints), with the hand rotations absolute
(`use_pca=False, flat_hand_mean=True`); the jaw, the eyes and the left hand, which the project
does not pose, are at rest (zero). AMASS's world is Z-up while the SMPL-X model is Y-up, so
AMASS's `root_orient` includes the quarter turn M from the model's frame to the world:
root_orient = R_root M. smplx rotates the root about the shaped pelvis j (model frame), so for
the world pelvis to land where the project puts it, trans = transl + h - M^T h, where transl is
the project's root translation and h the rest pelvis (Z-up): a pure offset that depends on
the betas only. `smplx.create(...)(betas, global_orient=root_orient, body_pose=pose_body,
left/right_hand_pose=pose_hand halves, jaw_pose, leye/reye_pose=pose_eye halves,
transl=trans)` then gives the project's joints directly in the Z-up world.
"""

from __future__ import annotations

import json

import numpy as np
import torch

from pykin_grasp.export._common import PosedRig

NPZ_FORMAT = "pykin-grasp export npz"
NPZ_FORMAT_VERSION = 1


def motion_arrays(motion, rig: PosedRig) -> dict[str, np.ndarray]:
    """The arrays the .npz holds (see the README's "Exports"); strings as numpy unicode, so the
    file opens with `allow_pickle=False`."""
    from pykin_grasp.motion import table_to_array

    model = rig.body_model
    arrays = {
        "format": np.array(NPZ_FORMAT),
        "format_version": np.array(NPZ_FORMAT_VERSION),
        "body_backend": np.array(model.backend),
        "fps": np.array(motion.fps),
        "X": motion.X.numpy().astype(np.float32),
        "joints": motion.joints.numpy().astype(np.float32),
        "joint_names": np.array(model.joint_names),
        "joint_parents": np.array(model.parents, dtype=np.int64),
        "shape": rig.shape.astype(np.float32),
        "table": table_to_array(motion.table, np.float64),
        "info": np.array(json.dumps(dict(motion.info), default=str)),
    }
    if motion.object is not None:
        arrays.update(
            object_name=np.array(motion.object.name),
            object_source=np.array(motion.object.source),
            object_seed=np.array(motion.object.seed),
            object_mesh=np.array(motion.object.mesh_path or ""),
            object_pose=motion.object.pose.astype(np.float64),
        )
    if model.backend == "smplx":
        arrays.update(_amass_arrays(motion, rig))
    else:
        arrays.update(_anny_arrays(motion, rig))
    return arrays


def _amass_arrays(motion, rig: PosedRig) -> dict[str, np.ndarray]:
    from pykin_grasp.body.smplx_model import Y_UP_TO_Z_UP
    from pykin_grasp.rotations import matrix_to_axis_angle

    model = rig.body_model
    turn = Y_UP_TO_Z_UP.numpy()
    rotations = rig.local_rotations  # (T, 55, 3, 3) world-aligned, Z-up
    count = rig.frame_count
    # Local rotations in the model's Y-up axes (as `to_native`); the root's world rotation
    # composed with the turn from the model's frame to AMASS's Z-up world.
    native = turn.T @ rotations @ turn
    native[:, 0] = rotations[:, 0] @ turn
    axis_angles = np.asarray(matrix_to_axis_angle(native), dtype=np.float64)  # (T, 55, 3)
    # Bones no pose rotation drives (jaw, eyes, left hand) are at rest: exactly zero.
    axis_angles[:, ~rig.driven] = 0.0
    poses = axis_angles.reshape(count, 165)
    # smplx puts the posed pelvis at j + trans, j = M^T h the shaped pelvis in its own frame.
    trans = rig.root_positions - turn.T @ rig.rest_heads[0]
    return {
        "trans": trans,
        "poses": poses,
        "root_orient": poses[:, 0:3],
        "pose_body": poses[:, 3:66],
        "pose_jaw": poses[:, 66:69],
        "pose_eye": poses[:, 69:75],
        "pose_hand": poses[:, 75:165],
        "betas": rig.shape,
        "num_betas": np.array(len(rig.shape)),
        "gender": np.array(getattr(model, "gender", motion.body.gender)),
        "surface_model_type": np.array("smplx"),
        "mocap_frame_rate": np.array(motion.fps),
        # The SMPL-H era of AMASS (and the loaders written for it) spell it without the underscore.
        "mocap_framerate": np.array(motion.fps),
        "mocap_time_length": np.array(count / motion.fps),
    }


def _anny_arrays(motion, rig: PosedRig) -> dict[str, np.ndarray]:
    model = rig.body_model
    from pykin_grasp.body import Pose

    with torch.no_grad():
        pose = Pose.from_vector(motion.X.to(dtype=model.dtype, device=model.device), model)
        shape = motion.body.shape_tensor(model.dtype).to(model.device)
        native = model.to_native(pose, shape)["pose_parameters"]
    return {
        "transl": motion.X[:, :3].numpy().astype(np.float64),
        "root_position": rig.root_positions,
        "bone_names": np.array(rig.bone_names),
        "bone_parents": np.array(rig.bone_parents, dtype=np.int64),
        "bone_local_rotations": rig.local_rotations.astype(np.float32),
        "bone_rest_offsets": rig.rest_offsets,
        "bone_rest_heads": rig.rest_heads,
        "phenotype_labels": np.array(model.phenotype_labels),
        "anny_pose_parameters": native.numpy().astype(np.float32),
    }
