"""What the grasp optimisation needs to know about a body model, read once from its interface.

The optimisation moves a few joints and leaves the rest at the standing pose:
* the chain from the pelvis up to the right wrist (spine, collar, shoulder, elbow, wrist), each
  as a free local rotation ``R exp(w)`` on top of the closed-form reach ``R``;
* each finger joint as a hinge, ``R0 exp(theta a)``, whose axis ``a`` is found numerically at the
  standing pose as the local axis that curls the finger tip fastest towards the palm (the thumb:
  towards the space in front of the palm, which makes it oppose the fingers);
* the root's horizontal position (its yaw is fixed by the stance). The legs are never moved, so the feet keep the
  standing pose's flat contact with the ground exactly.

Everything here works from the public body-model interface (``joint_names``, ``parents``,
``body_joints``, ``hand_joints``, ``arm_chain``, ``fingers``, ``forward``), so any backend works.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from pykin_grasp.body.pose import Pose
from pykin_grasp.grasp.losses import finger_vertex_groups
from pykin_grasp.grasp.posing import FixedShapePosing
from pykin_grasp.rotations import axis_angle_to_matrix

FINGERS = ("thumb", "index", "middle", "ring", "pinky")
CONTACT_FINGERS = FINGERS[:4]


@dataclass
class PoseSlot:
    """Where one skeleton joint's rotation lives in a Pose: ``field`` is "body" or "hand"."""

    field: str
    index: int


@dataclass
class GraspRig:
    """Indices and constants of one body model and shape, for the grasp optimisation.

    Attributes:
        standing: the standing pose, batch shape ().
        standing_joints: (J, 3) joints of the standing pose, metres.
        standing_hand_vertices: (Vh, 3) right-hand vertices of the standing pose.
        free_joints: skeleton joints moved as free rotations (spine..wrist).
        hinge_joints: finger joints moved as hinges.
        hinge_axes: (H, 3) local hinge axes, unit.
        hinge_finger: (H,) which finger (index into FINGERS) each hinge bends.
        finger_of_vertex: (Vh,) the finger (index into FINGERS) a hand vertex moves with, -1 for the palm.
        slots: joint index -> PoseSlot.
        wrist, finger_bases: the wrist joint and the first joints of index..pinky (palm frame).
        finger_chains: finger name -> joint indices from its base to its tip.
        pad_vertex_ids: finger name -> hand-vertex indices of its pad (the palm side of the tip).
        palm_half_thickness: distance (m) from the palm frame's centre to the palm skin.
        body_joint_ids: joints that are not in the right hand (for table and balance terms).
        foot_joint_ids: joints of the feet (ground contact).
        body_count: Jb, body joints in a Pose (root excluded).
        table_clearance: joint -> how far (m) it must stay from the table (others: 0.1, the
            torso's half depth); the reaching arm may come closer.
        posing: the body model's fast path with this shape's rest quantities cached.
        spine_joints: the joints between the pelvis and the right collar (they lean the torso).
    """

    standing: Pose
    standing_joints: torch.Tensor
    standing_hand_vertices: torch.Tensor
    free_joints: list[int]
    hinge_joints: list[int]
    hinge_axes: torch.Tensor
    hinge_finger: torch.Tensor
    finger_of_vertex: torch.Tensor
    slots: dict[int, PoseSlot]
    wrist: int
    finger_bases: list[int]
    finger_chains: dict[str, list[int]]
    pad_vertex_ids: dict[str, np.ndarray]
    palm_half_thickness: float
    body_joint_ids: list[int]
    foot_joint_ids: list[int]
    body_count: int
    table_clearance: dict[int, float]
    posing: FixedShapePosing
    spine_joints: list[int]

    def matrix_slot(self, joint: int) -> int:
        """Index of ``joint``'s rotation in ``Pose.rotation_matrices()`` (root 0, body, hand)."""
        slot = self.slots[joint]
        return 1 + slot.index if slot.field == "body" else 1 + self.body_count + slot.index


def _finger_chains(body_model) -> dict[str, list[int]]:
    """finger name -> [joint indices base..tip] from ``body_model.fingers``."""
    chains = {}
    for name, finger in _iter_fingers(body_model):
        joints = [int(j) for j in finger.joints]
        tip = int(finger.tip)
        chains[name] = joints + ([tip] if tip not in joints else [])
    missing = [name for name in ("thumb", "index", "middle", "ring", "pinky") if name not in chains]
    if missing:
        raise ValueError(f"the body model's fingers lack {missing}; expected thumb..pinky")
    return chains


def _iter_fingers(body_model):
    fingers = body_model.fingers
    if isinstance(fingers, dict):
        return list(fingers.items())
    return [(finger.name, finger) for finger in fingers]


def palm_frame(joints: torch.Tensor, wrist: int, finger_bases: list[int]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """The right palm's centre and axes from joints (..., J, 3).

    Returns:
        centre: (..., 3) midway between the wrist and the finger bases (inside the hand).
        palm_normal: (..., 3) unit, out of the palm's skin (right hand: thumb x fingers).
        fingers: (..., 3) unit, wrist towards the middle finger's base, made orthogonal to the normal.
        thumb: (..., 3) unit, palm_normal x ... completing the triple thumb x fingers = palm_normal.
    """
    wrist_position = joints[..., wrist, :]
    index_base, middle_base, ring_base, pinky_base = (joints[..., j, :] for j in finger_bases)
    bases = (index_base + middle_base + ring_base + pinky_base) / 4
    centre = 0.5 * (wrist_position + bases)
    along = _unit(0.5 * (middle_base + ring_base) - wrist_position)
    across = index_base - pinky_base
    normal = _unit(torch.cross(across, along, dim=-1))
    thumb = _unit(torch.cross(along, normal, dim=-1))
    return centre, normal, along, thumb


def _unit(vectors: torch.Tensor) -> torch.Tensor:
    return vectors / vectors.norm(dim=-1, keepdim=True).clamp(min=1e-9)


def build_rig(body_model, shape: torch.Tensor) -> GraspRig:
    """Read a body model's structure and measure its hand at the standing pose (about 10 forwards)."""
    standing = body_model.standing_pose(shape)
    standing = Pose(*(field.detach().to(torch.float32) for field in standing.fields()))
    posing = FixedShapePosing(body_model, shape)
    with torch.no_grad():
        joints, hand_vertices = posing(standing.transl[None], standing.rotation_matrices()[None])
    joints, hand_vertices = joints[0], hand_vertices[0]

    body_joints = [int(j) for j in body_model.body_joints]
    hand_joints = [int(j) for j in body_model.hand_joints]
    slots = {joint: PoseSlot("body", position - 1) for position, joint in enumerate(body_joints) if position > 0}
    slots.update({joint: PoseSlot("hand", position) for position, joint in enumerate(hand_joints)})
    parents = [int(p) for p in body_model.parents]

    shoulder, elbow, wrist = (int(j) for j in body_model.arm_chain)
    # the rotations that move the right hand through space: everything from the pelvis's first
    # child up to the wrist (the pelvis itself would tilt the legs)
    arm_path = []
    joint = wrist
    while joint >= 0:
        arm_path.append(joint)
        joint = parents[joint]
    arm_path = [j for j in reversed(arm_path) if j in slots]

    chains = _finger_chains(body_model)
    finger_bases = [chains[name][0] for name in ("index", "middle", "ring", "pinky")]
    _, palm_normal, _, _ = palm_frame(joints, wrist, finger_bases)

    hinge_joints = [j for name in FINGERS for j in chains[name] if j in slots]
    hinge_finger = torch.tensor([FINGERS.index(name) for name in FINGERS for j in chains[name] if j in slots])
    body_count = len(body_joints) - 1
    centre0, _, _, _ = palm_frame(joints, wrist, finger_bases)
    # the thumb closes towards the space in front of the palm, where the object is
    thumb_goal = centre0 + 0.04 * palm_normal
    hinge_axes = _curl_axes(posing, standing, hinge_joints, slots, body_count, chains, palm_normal, thumb_goal)
    finger_of_vertex = finger_vertex_groups(hand_vertices, joints, [chains[name] for name in FINGERS], wrist)

    hand_set = set(hand_joints) | {j for chain in chains.values() for j in chain}
    body_joint_ids = [j for j in range(joints.shape[0]) if j not in hand_set]

    pad_vertex_ids = {}
    for name in CONTACT_FINGERS + ("pinky",):
        chain = chains[name]
        tip, last = joints[chain[-1]], joints[chain[-2]]
        # the pad: skin around the last phalanx, on the palm side of the bone
        to_vertices = hand_vertices - last
        along = _unit(tip - last)
        t = (to_vertices @ along).clamp(0.0, float((tip - last).norm()))
        axis_distance = (to_vertices - t[:, None] * along).norm(dim=-1)
        side = to_vertices @ palm_normal if name != "thumb" else torch.ones(len(hand_vertices))
        near = (axis_distance < 0.014) & (t > 0.3 * float((tip - last).norm())) & (side > -0.002)
        ids = torch.nonzero(near).flatten().numpy()
        if len(ids) == 0:
            ids = torch.topk(-(hand_vertices - tip).norm(dim=-1), 8).indices.numpy()
        pad_vertex_ids[name] = ids

    centre, normal, _, _ = palm_frame(joints, wrist, finger_bases)
    near_centre = (hand_vertices - centre).norm(dim=-1) < 0.025
    palm_half_thickness = float(((hand_vertices[near_centre] - centre) @ normal).max()) if near_centre.any() else 0.015

    foot_joint_ids = []
    for foot in body_model.feet:
        foot_joint_ids.extend(int(j) for j in (foot if isinstance(foot, (list, tuple)) else [foot]))

    return GraspRig(
        standing=standing,
        standing_joints=joints,
        standing_hand_vertices=hand_vertices,
        free_joints=arm_path,
        hinge_finger=hinge_finger,
        finger_of_vertex=finger_of_vertex,
        hinge_joints=hinge_joints,
        hinge_axes=hinge_axes,
        slots=slots,
        wrist=wrist,
        finger_bases=finger_bases,
        finger_chains=chains,
        pad_vertex_ids=pad_vertex_ids,
        palm_half_thickness=palm_half_thickness,
        body_joint_ids=body_joint_ids,
        foot_joint_ids=foot_joint_ids,
        body_count=body_count,
        table_clearance={shoulder: 0.05, elbow: 0.03, wrist: 0.015},
        posing=posing,
        spine_joints=[j for j in arm_path if j not in (parents[shoulder], shoulder, elbow, wrist)],
    )


def _curl_axes(posing, standing, hinge_joints, slots, body_count, chains, palm_normal, thumb_goal) -> torch.Tensor:
    """Per hinge joint, the unit local axis whose rotation moves its finger's tip most towards
    where it closes (the palm normal; for the thumb, ``thumb_goal`` in front of the palm):
    a = J^T d / |J^T d| with J the (3, 3) Jacobian of the tip w.r.t. the joint's axis-angle w at
    the standing pose (local rotation R0 exp(w))."""
    tip_of = {j: chain[-1] for chain in chains.values() for j in chain}
    thumb = set(chains["thumb"])
    rotations0 = standing.rotation_matrices()
    with torch.no_grad():
        joints0, _ = posing(standing.transl[None], rotations0[None], hand=False)
    axes = []
    for joint in hinge_joints:
        slot = slots[joint]
        matrix_slot = 1 + slot.index if slot.field == "body" else 1 + body_count + slot.index

        def tip_position(rotation_vector, joint=joint, matrix_slot=matrix_slot):
            moved = rotations0[matrix_slot] @ axis_angle_to_matrix(rotation_vector)
            rotations = torch.cat([rotations0[:matrix_slot], moved[None], rotations0[matrix_slot + 1:]])
            joints, _ = posing(standing.transl[None], rotations[None], hand=False)
            return joints[0, tip_of[joint]]

        jacobian = torch.autograd.functional.jacobian(tip_position, torch.zeros(3))
        if joint in thumb:
            closing = thumb_goal - joints0[0, tip_of[joint]]
            closing = closing / closing.norm()
        else:
            closing = palm_normal
        axis = jacobian.T @ closing
        axes.append(axis / axis.norm().clamp(min=1e-9))
    return torch.stack(axes) if axes else torch.zeros(0, 3)

