"""A small grasp-motion dataset in the project's on-disk format, for the model tests.

The sequences are real Anny motions (joints from the body model's forward): the character walks
forwards while its legs and right arm swing sinusoidally and its right fingers curl, each with
its own shape, speed and length; the foot-contact labels come from the foot heights. With
``tables=True`` each sequence has furniture ahead of the walk (the kinds in turn, sizes drawn by
``objects.Table.draw``) and the object on its top; otherwise no table and the object at the origin.
"""

from __future__ import annotations

import math

import numpy as np
import torch


def make_sequences(body_model, count: int = 12, seed: int = 0, lengths=(20, 40), tables: bool = False) -> list[dict]:
    """``count`` sequences; the first 2/3 train, then val and test alternately."""
    from pykin_grasp.body import Pose, rotation_6d_to_matrix, matrix_to_rotation_6d
    from pykin_grasp import rotations

    rng = np.random.default_rng(seed)
    shapes = body_model.random_shapes(count, seed=seed)
    table = np.full(10, np.nan, np.float32)  # no table
    sequences = []
    for n in range(count):
        shape = shapes[n]
        T = int(rng.integers(lengths[0], lengths[1] + 1))
        standing = body_model.standing_pose(shape)
        X = standing.to_vector().repeat(T, 1).clone()
        t = torch.arange(T, dtype=torch.float32) / 30.0
        speed = float(rng.uniform(0.3, 1.0))
        X[:, 1] -= speed * t  # walking along -Y, the rest facing
        pose = Pose.from_vector(X, body_model)
        matrices = pose.rotation_matrices()  # (T, R, 3, 3)
        phase = float(rng.uniform(0, 2 * math.pi))
        swing = 0.4 * torch.sin(2 * math.pi * 1.2 * t + phase)
        hips = body_model.leg_chains[0][0], body_model.leg_chains[1][0]
        axis_x = torch.tensor([1.0, 0.0, 0.0])
        for side, hip in enumerate(hips):
            sign = 1.0 if side == 0 else -1.0
            matrices[:, hip] = rotations.axis_angle_to_matrix(sign * swing[:, None] * axis_x) @ matrices[:, hip]
        shoulder = body_model.arm_chain[0]
        reach = float(rng.uniform(0.5, 1.2)) * (t / t[-1])[:, None]
        matrices[:, shoulder] = rotations.axis_angle_to_matrix(reach * axis_x) @ matrices[:, shoulder]
        curl = 0.8 * (t / t[-1])[:, None] * torch.tensor([0.0, 0.0, 1.0])
        slots = 1 + len(body_model.body_joints) - 1
        for j in range(slots, matrices.shape[1]):
            matrices[:, j] = rotations.axis_angle_to_matrix(curl) @ matrices[:, j]
        # Every joint sways a little on its own axis, so that no pose coordinate stays exactly
        # on the naive in-between (an L1 residual that is 0 in exact arithmetic has a round-off sign).
        axes = torch.as_tensor(rng.normal(size=(matrices.shape[1], 3)), dtype=torch.float32)
        axes = axes / axes.norm(dim=-1, keepdim=True)
        sway = 0.05 * torch.sin(2 * math.pi * torch.as_tensor(rng.uniform(0.3, 2.0, matrices.shape[1]), dtype=torch.float32) * t[:, None] + torch.as_tensor(rng.uniform(0, 6.3, matrices.shape[1]), dtype=torch.float32))
        matrices = rotations.axis_angle_to_matrix(sway[..., None] * axes) @ matrices
        transl = pose.transl.clone()
        transl[:, 2] += 0.01 * torch.sin(2 * math.pi * 2.4 * t + phase)
        X = torch.cat([transl, matrix_to_rotation_6d(matrices).flatten(-2)], dim=-1)
        with torch.no_grad():
            joints = body_model.forward(Pose.from_vector(X, body_model), shape).joints
        feet = joints[:, list(body_model.feet), 2]
        contacts = (feet < feet.min(0).values + 0.02).float()
        split = "train" if n < 2 * count // 3 else ("val" if n % 2 == 0 else "test")
        object_pose, table_array = np.eye(4, dtype=np.float32), table
        if tables:
            from pykin_grasp.motion import table_to_array
            from pykin_grasp.objects import FURNITURE_KINDS, Table

            ahead = speed * float(t[-1]) + 0.5
            furniture = Table.draw(FURNITURE_KINDS[n % len(FURNITURE_KINDS)], float(rng.uniform(0.6, 0.95)), (float(rng.uniform(-0.3, 0.3)), -ahead), float(rng.uniform(-0.5, 0.5)), seed=n)
            table_array = table_to_array(furniture)
            object_pose[:3, 3] = (furniture.center[0], furniture.center[1], furniture.height)
        sequences.append(
            {
                "X": X.numpy(), "joints": joints.numpy(), "contacts": contacts.numpy(),
                "bone_lengths": body_model.bone_lengths(shape)[0].numpy(), "shape": shape.numpy(),
                "body_backend": body_model.backend, "body_gender": "neutral",
                "object_name": "box", "object_source": "procedural", "object_seed": 0, "object_mesh": "",
                "object_pose": object_pose, "table": table_array,
                "target_X": X[-1].numpy(), "seed": n, "length": T, "split": split,
            }
        )
    return sequences


def write_small_dataset(path, body_model, count: int = 12, seed: int = 0, lengths=(20, 40), tables: bool = False):
    from pykin_grasp import data

    data.write_dataset(path, make_sequences(body_model, count, seed, lengths, tables), run={"source": {"settings": {"body": body_model.backend}}})
    return path
