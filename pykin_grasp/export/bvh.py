"""Motion as BVH: the 37 body and right-hand joints with their rotations, written as plain text.

The skeleton is the joint tree of `BodyModel.parents` (22 body joints, root first, and the 15
right-hand joints), each joint's OFFSET its position relative to its parent at the identity
pose of the character's shape. The five fingertips are the End Sites of the distal finger
joints (they ride those joints rigidly, as in the body models); the other leaves (head, left
wrist, feet) get an End Site 0.1 m along their bone.

Rotations: the project's local rotations are expressed in world-aligned axes of the identity
pose, which is what BVH assumes (every joint frame aligned with the world at rest, offsets in
world axes), so each joint's channels are its pose rotation as is, for both backends; the bones
between two joints that no pose rotation drives (Anny's twist bones, metacarpals, ...) are
folded into the offsets. Channels: the root's position (metres, absolute, its OFFSET zero),
then every joint's "Zrotation Yrotation Xrotation" in degrees: R = Rz Ry Rx, angles unwrapped
over time. The file is Y-up (what BVH readers expect): (x, y, z) Z-up -> (x, z, -y).
"""

from __future__ import annotations

import numpy as np

from pykin_grasp.export._common import Z_UP_TO_Y_UP, PosedRig

EULER_ORDER = "ZYX"
_LEAF_SITE = 0.1


def bvh_text(motion, rig: PosedRig) -> str:
    """The BVH file of a motion: HIERARCHY then MOTION, one line per frame."""
    from scipy.spatial.transform import Rotation

    model = rig.body_model
    turn = Z_UP_TO_Y_UP
    names, parents = model.joint_names, model.parents
    joint_count = rig.pose_rotations.shape[1]  # joints 0 .. 36 carry rotations; the tips are End Sites
    children: list[list[int]] = [[] for _ in names]
    for joint, parent in enumerate(parents):
        if parent >= 0:
            children[parent].append(joint)
    offsets = rig.identity_joints - rig.identity_joints[np.maximum(parents, 0)]
    offsets = offsets @ turn.T

    lines = ["HIERARCHY"]
    order: list[int] = []

    def emit(joint: int, depth: int) -> None:
        pad = "\t" * depth
        if joint == 0:
            lines.append(f"ROOT {names[0]}")
            lines.append("{")
            lines.append("\tOFFSET 0.000000 0.000000 0.000000")
            lines.append("\tCHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation")
        else:
            lines.append(f"{pad}JOINT {names[joint]}")
            lines.append(f"{pad}{{")
            lines.append(f"{pad}\tOFFSET {_triple(offsets[joint])}")
            lines.append(f"{pad}\tCHANNELS 3 Zrotation Yrotation Xrotation")
        order.append(joint)
        joints_below = [c for c in children[joint] if c < joint_count]
        sites = [c for c in children[joint] if c >= joint_count]
        for child in joints_below:
            emit(child, depth + 1)
        if sites or not joints_below:
            if sites:
                site = offsets[sites[0]]
            else:
                direction = offsets[joint] / max(np.linalg.norm(offsets[joint]), 1e-9)
                site = _LEAF_SITE * direction
            lines.append(f"{pad}\tEnd Site")
            lines.append(f"{pad}\t{{")
            lines.append(f"{pad}\t\tOFFSET {_triple(site)}")
            lines.append(f"{pad}\t}}")
        lines.append(f"{pad}}}")

    emit(0, 0)

    local = turn @ rig.pose_rotations[:, order] @ turn.T  # (T, 37, 3, 3) in the Y-up axes
    angles = Rotation.from_matrix(local.reshape(-1, 3, 3)).as_euler(EULER_ORDER, degrees=True)
    angles = np.unwrap(angles.reshape(rig.frame_count, len(order), 3), period=360.0, axis=0)
    positions = rig.root_positions @ turn.T
    values = np.concatenate([positions, angles.reshape(rig.frame_count, -1)], axis=1)
    lines.append("MOTION")
    lines.append(f"Frames: {rig.frame_count}")
    lines.append(f"Frame Time: {1.0 / motion.fps:.8f}")
    lines.extend(" ".join(f"{v:.6f}" for v in row) for row in values)
    return "\n".join(lines) + "\n"


def _triple(vector) -> str:
    return " ".join(f"{float(v):.6f}" for v in vector)
