"""Posing one fixed character many times: the body model's fast path with its shape work done once.

``BodyModel.forward`` rebuilds the rest skeleton and the rest hand vertices from the shape on
every call (Anny's phenotype blendshapes), which is a large share of its cost at the small
batches of the grasp optimisation. For a fixed shape those are constants, so this computes them
once and then poses rotation matrices directly (no 6D round trip), with the same equations as
``body.kinematics`` (G_c = G_p D_c, p_c = p_p + G_p o_c, T_c = [G_c S_c | p_c - G_c S_c h_c],
linear blend skinning). It keeps its own small batch-major loop so that it does not depend on
the layout the body module chooses for its kernels; ``tests/test_grasp_posing.py`` holds it
equal to ``BodyModel.forward``.
"""

from __future__ import annotations

import torch


class FixedShapePosing:
    """Joints and right-hand vertices of one body model and one shape, for many poses.

    Args:
        body_model: a ``pykin_grasp.body.BodyModel``.
        shape: (S,) or (1, S) shape parameters.
    """

    def __init__(self, body_model, shape: torch.Tensor):
        from pykin_grasp.body.model import BodyModel

        self.body_model = body_model
        shape = body_model._check_shape(shape)
        if shape.shape[0] != 1:
            raise ValueError(f"FixedShapePosing poses one character: shape must be (S,) or (1, S), got {tuple(shape.shape)}")
        # Which bones to pose, read from the model's rig description only (bone parents, the
        # pose slot driving each bone, tip bones, skinning weights), not from its kernels' buffers.
        parents = list(body_model.bone_parents)
        joint_bones = _joint_bones(body_model, shape, parents)
        tip_bones = [int(b) for b in body_model.tip_bones.tolist()]
        hand_weights = body_model.vertex_bone_weights[body_model.hand_vertex_ids]
        needed = set(joint_bones) | set(tip_bones) | set(torch.nonzero(hand_weights.abs().sum(0) > 0).flatten().tolist())
        for bone in list(needed):
            while bone > 0:
                bone = parents[bone]
                needed.add(bone)
        fast = torch.tensor(sorted(needed))
        position = {int(bone): i for i, bone in enumerate(fast.tolist())}
        with torch.no_grad():
            rest = body_model._rest_skeleton(shape)
            self.rest_root_head = rest.heads[0, 0]
            self.offsets = rest.offsets[0, fast]
            self.rest_heads = rest.heads[0, fast]
            self.rotation_offsets = None if rest.rotation_offsets is None else rest.rotation_offsets[0, fast]
            self.tip_rest = body_model._rest_vertices(shape, body_model.tip_vertex_ids)[0]
            self.hand_rest = body_model._rest_vertices(shape, body_model.hand_vertex_ids)[0]
        self.slot_of_fast_bone = body_model.slot_of_bone[fast]
        self.fast_parents = [-1] + [position[parents[int(b)]] for b in fast.tolist()[1:]]
        self.levels = _depth_levels(self.fast_parents)
        position_in_level = {bone: i for level in self.levels for i, bone in enumerate(level.tolist())}
        self.parent_positions = [
            torch.tensor([position_in_level[self.fast_parents[bone]] for bone in level.tolist()]) for level in self.levels[1:]
        ]
        self.level_inverse = torch.argsort(torch.cat(self.levels))
        self.joint_positions = torch.tensor([position[b] for b in joint_bones])
        self.tip_positions = torch.tensor([position[b] for b in tip_bones])
        self.hand_weights = hand_weights[:, fast].contiguous()
        # SMPL-X adds pose blendshapes to the rest vertices; Anny does not
        self.has_pose_corrections = type(body_model)._pose_corrected is not BodyModel._pose_corrected

    def __call__(self, transl: torch.Tensor, rotations: torch.Tensor, hand: bool = True, world_rotations: bool = False):
        """Pose the character.

        Args:
            transl: (B, 3) root translations, metres (as ``Pose.transl``).
            rotations: (B, 1 + Jb + Jh, 3, 3) root, body and hand local rotations (as
                ``Pose.rotation_matrices()``).
            hand: also skin the right-hand vertices.
            world_rotations: also return G (B, J - 5, 3, 3), the world rotations of the joints'
                bones (fingertips have none), with G_child = G_parent D_child.

        Returns:
            joints (B, J, 3), and hand_vertices (B, Vh, 3) (None unless ``hand``), metres; or
            joints and G when ``world_rotations``.
        """
        batch = transl.shape[0]
        identity = torch.eye(3, dtype=rotations.dtype, device=rotations.device).expand(batch, 1, 3, 3)
        local = torch.cat([rotations, identity], dim=1)[:, self.slot_of_fast_bone]
        # one gather and two batched products per depth level; parents sit in the level before
        level_world = [local[:, self.levels[0]]]
        level_heads = [(transl + self.rest_root_head)[:, None]]
        for level, parent_positions in zip(self.levels[1:], self.parent_positions):
            parent_world = level_world[-1][:, parent_positions]
            level_world.append(parent_world @ local[:, level])
            level_heads.append(level_heads[-1][:, parent_positions] + (parent_world @ self.offsets[level][..., None])[..., 0])
        world_all = torch.cat(level_world, dim=1)[:, self.level_inverse]
        heads_all = torch.cat(level_heads, dim=1)[:, self.level_inverse]
        joint_heads = heads_all[:, self.joint_positions]
        skin_rotations = world_all if self.rotation_offsets is None else world_all @ self.rotation_offsets
        translations = heads_all - (skin_rotations @ self.rest_heads[..., None])[..., 0]
        tip_rotations = skin_rotations[:, self.tip_positions]
        tips = (tip_rotations @ self.tip_rest[..., None])[..., 0] + translations[:, self.tip_positions]
        joints = torch.cat([joint_heads, tips], dim=1)
        if world_rotations:
            return joints, world_all[:, self.joint_positions]
        if not hand:
            return joints, None
        hand_rest = self.hand_rest.expand(batch, -1, -1)
        if self.has_pose_corrections:
            hand_rest = self.body_model._pose_corrected(hand_rest, self.body_model.hand_vertex_ids, rotations)
        transforms = torch.cat([skin_rotations, translations[..., None]], dim=-1).flatten(-2)
        blended = (self.hand_weights @ transforms).unflatten(-1, (3, 4))
        hand_vertices = (blended[..., :3] @ hand_rest[..., None])[..., 0] + blended[..., 3]
        return joints, hand_vertices


def _joint_bones(body_model, shape: torch.Tensor, parents: list[int]) -> list[int]:
    """The bone whose head is each body/hand joint: joint j is driven by pose slot j, and of the
    bones that slot drives it is the one whose head, posed at the rest pose, is where the model's
    own forward puts the joint."""
    with torch.no_grad():
        rest = body_model._rest_skeleton(shape)
        heads = [None] * len(parents)
        world = [None] * len(parents)
        heads[0] = rest.heads[0, 0]
        world[0] = torch.eye(3, dtype=heads[0].dtype)
        for bone in range(1, len(parents)):
            parent = parents[bone]
            chain = []
            while heads[bone] is None:
                chain.append(bone)
                bone = parents[bone]
            for child in reversed(chain):
                parent = parents[child]
                world[child] = world[parent]
                heads[child] = heads[parent] + world[parent] @ rest.offsets[0, child]
        heads = torch.stack(heads)
        joints = body_model.forward(body_model.rest_pose(), shape).joints
    slots = body_model.slot_of_bone
    chosen = []
    for joint in range(body_model.slot_count):
        candidates = torch.nonzero(slots == joint).flatten()
        if len(candidates) == 0:
            raise ValueError(f"the body model drives no bone with pose slot {joint}")
        gaps = (heads[candidates] - joints[joint]).norm(dim=-1)
        if gaps.min() > 1e-4:
            raise ValueError(f"no bone of pose slot {joint} has its head at joint {joint} (gap {float(gaps.min()):.2e} m)")
        chosen.append(int(candidates[gaps.argmin()]))
    return chosen


def _depth_levels(parents: list[int]) -> list[torch.Tensor]:
    """Bones grouped by depth (root level first); ``parents`` lists each bone's parent (-1 root)."""
    depth = [-1] * len(parents)
    depth[0] = 0
    for bone in range(1, len(parents)):
        chain = []
        while depth[bone] < 0:
            chain.append(bone)
            bone = parents[bone]
        for child in reversed(chain):
            depth[child] = depth[parents[child]] + 1
    levels: list[list[int]] = [[] for _ in range(max(depth) + 1)]
    for bone, bone_depth in enumerate(depth):
        levels[bone_depth].append(bone)
    return [torch.tensor(level) for level in levels]
