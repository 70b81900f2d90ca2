"""The one interface every body backend offers: skeleton, pose, joints, right-hand mesh.

`BodyModel` owns the constant tensors of a backend and composes the pure functions of
`kinematics.py`; the backends (`anny_model.py`, `smplx_model.py`) only say how to build
the rest skeleton and rest vertices of a shape, and how to speak their native parameters.

The joints are those that play SMPL-X's roles, in SMPL-X's order: 22 body joints (root
first), 15 right-hand joints, then 5 right fingertips (thumb..pinky), J = 42.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import torch

from pykin_grasp.body import kinematics
from pykin_grasp.body.pose import Pose, matrix_to_rotation_6d
from pykin_grasp.rotations import axis_angle_to_matrix

# The roles of SMPL-X's joints, in the order of the `smplx` package (body, then right hand).
BODY_ROLES = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar",
    "right_collar", "head", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
    "left_wrist", "right_wrist",
)  # fmt: skip
HAND_ROLES = tuple(
    f"right_{finger}{segment}"
    for finger in ("index", "middle", "pinky", "ring", "thumb")
    for segment in (1, 2, 3)
)
FINGER_NAMES = ("thumb", "index", "middle", "ring", "pinky")
TIP_ROLES = tuple(f"right_{finger}_tip" for finger in FINGER_NAMES)
ROLES = BODY_ROLES + HAND_ROLES + TIP_ROLES
_BODY_PARENT_ROLES = (
    None, "pelvis", "pelvis", "pelvis", "left_hip", "right_hip", "spine1", "left_knee",
    "right_knee", "spine2", "left_ankle", "right_ankle", "spine3", "spine3", "spine3", "neck",
    "left_collar", "right_collar", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
)  # fmt: skip


def _role_parents() -> list[int]:
    parents = [-1 if role is None else ROLES.index(role) for role in _BODY_PARENT_ROLES]
    for role in HAND_ROLES:
        segment = int(role[-1])
        parents.append(ROLES.index("right_wrist") if segment == 1 else ROLES.index(role[:-1] + str(segment - 1)))
    for finger in FINGER_NAMES:
        parents.append(ROLES.index(f"right_{finger}3"))
    return parents


ROLE_PARENTS = _role_parents()
# Upper arms of the standing pose hang this far from the vertical, so they clear the hips.
_RELAXED_ARM_ANGLE = math.radians(8.0)
# and the forearms a little more, as a relaxed elbow is slightly bent.
_RELAXED_FOREARM_ANGLE = math.radians(15.0)


@dataclass(frozen=True)
class Finger:
    """One finger of the right hand: its three joints (base to distal) and its tip, as joint indices."""

    name: str
    joints: tuple[int, int, int]
    tip: int


@dataclass
class BodyOutput:
    """What `BodyModel.forward` and `ShapedBody.forward` return (world Z-up, metres).

    Attributes:
        joints: (..., J, 3) joint positions, in `BodyModel.joint_names` order.
        hand_vertices: (..., Vh, 3) the right-hand vertices (`BodyModel.hand_vertex_ids`); None
            only from `ShapedBody.forward_matrices(..., hand=False)`.
        vertices: (..., V, 3) the full mesh, or None unless `vertices=True` was asked.
        joint_rotations: (..., J - 5, 3, 3) world rotations of the bones the body and hand joints'
            pose rotations drive (fingertips have none).
    """

    joints: torch.Tensor
    hand_vertices: torch.Tensor | None
    vertices: torch.Tensor | None = None
    joint_rotations: torch.Tensor | None = None


@dataclass(frozen=True)
class MeshVertices:
    """Posed full-mesh vertices (all, or a chosen subset) and the posed heads of every bone.

    vertices: (..., V', 3) metres. bone_heads: (..., N, 3) metres, in the rig's bone order.
    """

    vertices: torch.Tensor
    bone_heads: torch.Tensor


@dataclass
class RestSkeleton:
    """Shape-dependent rest quantities of every bone (Bs = number of shapes).

    Attributes:
        heads: (Bs, N, 3) rest bone heads h_c, metres.
        offsets: (Bs, N, 3) o_c, head in the parent's world-aligned frame at the identity pose.
        rotation_offsets: (Bs, N, 3, 3) S_c of `kinematics.skinning_transforms`, or None.
    """

    heads: torch.Tensor
    offsets: torch.Tensor
    rotation_offsets: torch.Tensor | None


class BodyModel(torch.nn.Module):
    """A body model behind the pipeline's interface (see `pykin_grasp.body.load`).

    Attributes:
        backend: "anny" or "smplx".
        joint_names: J names, the backend's own (fingertips get a `-tip` name).
        parents: J parent joint indices (-1 for the root) of the joint tree.
        body_joints: the 22 body joint indices, root first; hand_joints: the 15 right-hand ones.
        feet: (left_foot, right_foot) joint indices.
        leg_chains: ((hip, knee, ankle, foot) left, (hip, knee, ankle, foot) right).
        arm_chain: (shoulder, elbow, wrist) of the right arm.
        fingers: thumb..pinky, each a `Finger`.
        hand_vertex_ids: (Vh,) int64 indices of the right-hand vertices in the full mesh
            (grouped by the bone that carries them most).
        hand_faces: (Fh, 3) int64 watertight triangles over the hand vertices (indices into
            `hand_vertex_ids`), the wrist opening sealed by a fan (no vertex added).
        faces: (F, 3) int64 triangles of the full mesh.
        shape_size: S, the number of shape parameters.
    """

    backend: str
    # Whether `_pose_corrected` changes the rest vertices with the pose (SMPL-X's pose blend shapes).
    has_pose_correctives: bool = False

    def __init__(
        self,
        *,
        joint_names: list[str],
        bone_parents: list[int],
        slot_of_bone: list[int],
        joint_bones: list[int],
        tip_bones: list[int],
        tip_vertex_ids: list[int],
        hand_vertex_ids: torch.Tensor,
        hand_faces: torch.Tensor,
        faces: torch.Tensor,
        vertex_bone_weights: torch.Tensor,
        shape_size: int,
    ) -> None:
        """Backends call this with the constants of their rig (N bones, V vertices).

        Args:
            joint_names: the J = 42 joint names in `ROLES` order.
            bone_parents: N parents of the backend's bone tree (root 0 first).
            slot_of_bone: N, per bone the pose rotation driving it (0 root, 1..Jb body,
                then hand) or -1 for bones that keep their rest rotation.
            joint_bones: 37 bones whose heads are the body and hand joints.
            tip_bones: 5 distal bones (thumb..pinky) the fingertips move with.
            tip_vertex_ids: 5 mesh vertices whose rest positions are the fingertips.
            hand_vertex_ids: (Vh,) right-hand vertex ids; hand_faces: (Fh, 3) over them.
            faces: (F, 3) full mesh triangles; vertex_bone_weights: (V, N) dense weights.
        """
        super().__init__()
        self.joint_names = list(joint_names)
        self.parents = list(ROLE_PARENTS)
        self.body_joints = list(range(len(BODY_ROLES)))
        self.hand_joints = list(range(len(BODY_ROLES), len(BODY_ROLES) + len(HAND_ROLES)))
        index = ROLES.index
        self.feet = (index("left_foot"), index("right_foot"))
        self.leg_chains = tuple(
            tuple(index(f"{side}_{part}") for part in ("hip", "knee", "ankle", "foot"))
            for side in ("left", "right")
        )
        self.arm_chain = tuple(index(f"right_{part}") for part in ("shoulder", "elbow", "wrist"))
        self.fingers = tuple(
            Finger(name, tuple(index(f"right_{name}{s}") for s in (1, 2, 3)), index(f"right_{name}_tip"))
            for name in FINGER_NAMES
        )
        self.shape_size = shape_size
        self.bone_parents = list(bone_parents)
        self.slot_count = 1 + len(BODY_ROLES) - 1 + len(HAND_ROLES)

        # Hand vertices are ordered by the bone that carries them most, so that each such
        # group is a contiguous block for the grouped skinning of `forward`.
        hand_vertex_ids, hand_faces = hand_vertex_ids.to(torch.int64), hand_faces.to(torch.int64)
        main_bone = vertex_bone_weights[hand_vertex_ids].argmax(1)
        order = torch.sort(main_bone, stable=True).indices
        new_position = torch.empty_like(order)
        new_position[order] = torch.arange(len(order))
        hand_vertex_ids, hand_faces = hand_vertex_ids[order], new_position[hand_faces]
        hand_weights = vertex_bone_weights[hand_vertex_ids]
        # The fast path poses only the bones the joints and the hand vertices depend on.
        needed = set(joint_bones) | set(tip_bones)
        needed |= set(torch.nonzero(hand_weights.abs().sum(0) > 0).flatten().tolist())
        for bone in list(needed):
            while bone > 0:
                bone = bone_parents[bone]
                needed.add(bone)
        fast_bones = sorted(needed)
        position = {bone: i for i, bone in enumerate(fast_bones)}
        self.levels = kinematics.depth_levels(bone_parents)
        self.register_buffer("fast_bones", torch.tensor(fast_bones, dtype=torch.int64), persistent=False)
        # Bones without a slot read the appended identity (slot index slot_count).
        slots = [self.slot_count if s < 0 else s for s in slot_of_bone]
        self.register_buffer("slot_of_bone", torch.tensor(slots, dtype=torch.int64), persistent=False)
        self.joint_bone_count = len(joint_bones)
        self.register_buffer("tip_bones", torch.tensor(tip_bones, dtype=torch.int64), persistent=False)
        self.register_buffer("tip_vertex_ids", torch.tensor(tip_vertex_ids, dtype=torch.int64), persistent=False)
        self.register_buffer("hand_vertex_ids", hand_vertex_ids, persistent=False)
        self.register_buffer("hand_faces", hand_faces, persistent=False)
        self.register_buffer("faces", faces.to(torch.int64), persistent=False)
        self.register_buffer("hand_bone_weights", hand_weights[:, self.fast_bones].clone(), persistent=False)
        # The bones that skin the hand (positions among the fast bones) and their weights alone.
        skinning = torch.nonzero(self.hand_bone_weights.abs().sum(0) > 0).flatten()
        self.register_buffer("hand_skin_weights", self.hand_bone_weights[:, skinning].clone(), persistent=False)
        self.hand_skin_groups = kinematics.skinning_groups(self.hand_skin_weights)
        # Skinning transforms are computed for these fast bones only (hand bones, then tip bones);
        # *_rows index into them.
        tip_positions = [position[b] for b in tip_bones]
        skin_positions = skinning.tolist() + [p for p in tip_positions if p not in skinning.tolist()]
        self.register_buffer("skin_fast_positions", torch.tensor(skin_positions), persistent=False)
        self.register_buffer("hand_skin_rows", torch.arange(len(skinning)), persistent=False)
        self.register_buffer(
            "tip_skin_positions", torch.tensor([skin_positions.index(p) for p in tip_positions]), persistent=False
        )

        # The chain poses only the bones a pose rotation turns ("driven"). A bone without one
        # keeps its nearest driven ancestor's world rotation, and its head is that ancestor's
        # plus the sum of the rest offsets down to it: a constant 0/1 combination of offsets.
        if slot_of_bone[0] < 0:
            raise ValueError("the root bone must be driven by the root rotation (slot 0)")
        driven = [b for b in fast_bones if slot_of_bone[b] >= 0]
        driven_position = {bone: i for i, bone in enumerate(driven)}

        def anchor_and_path(bone: int) -> tuple[int, list[int]]:
            path, ancestor = [bone], bone_parents[bone]
            while slot_of_bone[ancestor] < 0:
                path.append(ancestor)
                ancestor = bone_parents[ancestor]
            return ancestor, path

        chain_parents, chain_paths = [-1], torch.zeros(len(driven), len(bone_parents), dtype=vertex_bone_weights.dtype)
        for i, bone in enumerate(driven[1:], start=1):
            ancestor, path = anchor_and_path(bone)
            chain_parents.append(driven_position[ancestor])
            chain_paths[i, path] = 1.0
        self.chain_levels = kinematics.depth_levels(chain_parents)
        self.chain_parents = chain_parents  # per driven bone, its driven parent's position (-1 root)
        # The outputs: the joint bones, then the skinning bones, each as (driven anchor, path).
        outputs = list(joint_bones) + [fast_bones[p] for p in skin_positions]
        anchors, output_paths = [], torch.zeros(len(outputs), len(bone_parents), dtype=vertex_bone_weights.dtype)
        for i, bone in enumerate(outputs):
            if bone in driven_position:
                anchors.append(driven_position[bone])
            else:
                ancestor, path = anchor_and_path(bone)
                anchors.append(driven_position[ancestor])
                output_paths[i, path] = 1.0
        self.register_buffer("chain_bones", torch.tensor(driven), persistent=False)
        self.register_buffer("chain_paths", chain_paths, persistent=False)
        self.register_buffer("output_anchors", torch.tensor(anchors), persistent=False)
        self.register_buffer("output_paths", output_paths, persistent=False)
        self.register_buffer("skin_bones", torch.tensor(outputs[len(joint_bones):]), persistent=False)
        self.register_buffer("vertex_bone_weights", vertex_bone_weights, persistent=False)

    def _apply(self, fn, recurse=True):
        """Move the index tensors kept outside buffers too, so `.to(device)` moves everything."""
        module = super()._apply(fn, recurse)

        def move_levels(levels: kinematics.DepthLevels) -> kinematics.DepthLevels:
            return kinematics.DepthLevels(
                order=fn(levels.order),
                inverse=fn(levels.inverse),
                slices=levels.slices,
                parent_positions=tuple(fn(positions) for positions in levels.parent_positions),
            )

        self.levels, self.chain_levels = move_levels(self.levels), move_levels(self.chain_levels)
        self.hand_skin_groups = tuple(
            kinematics.SkinningGroup(group.first, group.last, fn(group.bones), fn(group.weights))
            for group in self.hand_skin_groups
        )
        return module

    # ---- what a backend provides -------------------------------------------------------

    def _rest_skeleton(self, shape: torch.Tensor) -> RestSkeleton:
        """The rest skeleton of (Bs, S) shapes."""
        raise NotImplementedError

    def _rest_vertices(self, shape: torch.Tensor, vertex_ids: torch.Tensor | None) -> torch.Tensor:
        """(Bs, V', 3) rest vertices of (Bs, S) shapes; all of them when vertex_ids is None."""
        raise NotImplementedError

    def _pose_corrected(
        self, rest_vertices: torch.Tensor, vertex_ids: torch.Tensor | None, rotations: torch.Tensor
    ) -> torch.Tensor:
        """Rest vertices (..., V', 3) plus pose-dependent corrections (none unless the backend
        has them) for (..., 1 + Jb + Jh, 3, 3) pose rotations; batch-major, broadcasting."""
        return rest_vertices

    def default_shape(self) -> torch.Tensor:
        """(1, S) the default shape parameters."""
        raise NotImplementedError

    def random_shapes(self, n: int, seed: int = 0) -> torch.Tensor:
        """(n, S) plausible adult shapes, reproducible from `seed`."""
        raise NotImplementedError

    def to_native(self, pose: Pose, shape: torch.Tensor | None = None) -> dict:
        """The backend's own parameters for `pose` and `shape`."""
        raise NotImplementedError

    # ---- the interface -----------------------------------------------------------------

    @property
    def dtype(self) -> torch.dtype:
        return self.vertex_bone_weights.dtype

    @property
    def device(self) -> torch.device:
        return self.vertex_bone_weights.device

    @property
    def joint_count(self) -> int:
        return len(self.joint_names)

    def rest_pose(self, batch_shape: tuple[int, ...] = ()) -> Pose:
        """The identity pose (the backend's rest pose, translation 0) with leading dims `batch_shape`."""
        identity = matrix_to_rotation_6d(torch.eye(3, dtype=self.dtype, device=self.device))
        body_count, hand_count = len(self.body_joints) - 1, len(self.hand_joints)
        return Pose(
            transl=torch.zeros(*batch_shape, 3, dtype=self.dtype, device=self.device),
            root_orient=identity.expand(*batch_shape, 6).clone(),
            body_pose=identity.expand(*batch_shape, body_count, 6).clone(),
            hand_pose=identity.expand(*batch_shape, hand_count, 6).clone(),
        )

    def standing_pose(self, shape: torch.Tensor | None = None) -> Pose:
        """Standing with the arms relaxed along the body, the lowest vertex on z = 0.

        Args:
            shape: (S,) or (B, S), default `default_shape()`.
        Returns:
            a Pose without leading dims for one shape, with (B,) for B > 1 shapes.
        """
        shape = self._check_shape(self.default_shape() if shape is None else shape)
        batch = () if shape.shape[0] == 1 else (shape.shape[0],)
        pose = self.rest_pose(batch)
        with torch.no_grad():
            shaped = self.with_shape(shape)
            joints = shaped.forward(pose).joints.reshape(-1, self.joint_count, 3)
        rotations = pose.rotation_matrices().reshape(-1, self.slot_count, 3, 3).clone()
        down = torch.tensor([0.0, 0.0, -1.0], dtype=self.dtype, device=self.device)

        def toward_down(segment: torch.Tensor, keep_angle: float) -> torch.Tensor:
            """(B, 3, 3) world rotation turning `segment` to `keep_angle` from the vertical."""
            direction = torch.nn.functional.normalize(segment, dim=-1)
            axis = torch.nn.functional.normalize(torch.linalg.cross(direction, down.expand_as(direction)), dim=-1)
            angle = torch.arccos((direction * down).sum(-1).clamp(-1.0, 1.0)) - keep_angle
            return axis_angle_to_matrix(axis * angle.clamp(min=0.0)[:, None])

        # The rest pose's parents of the shoulders are unrotated, so local = world there.
        for side in ("left", "right"):
            shoulder, elbow = ROLES.index(f"{side}_shoulder"), ROLES.index(f"{side}_elbow")
            rotations[:, shoulder] = toward_down(joints[:, elbow] - joints[:, shoulder], _RELAXED_ARM_ANGLE)
        # Then the forearms: a world rotation Q of the elbow's subtree is G^T Q G locally,
        # G being the (shoulder's) world rotation above it.
        pose = Pose.from_matrices(pose.transl.reshape(-1, 3), rotations, len(self.body_joints) - 1)
        with torch.no_grad():
            joints = shaped.forward(pose).joints.reshape(-1, self.joint_count, 3)
        for side in ("left", "right"):
            shoulder, elbow, wrist = (ROLES.index(f"{side}_{part}") for part in ("shoulder", "elbow", "wrist"))
            world = toward_down(joints[:, wrist] - joints[:, elbow], _RELAXED_FOREARM_ANGLE)
            above = rotations[:, shoulder]
            rotations[:, elbow] = above.transpose(-1, -2) @ world @ above
        pose = Pose.from_matrices(pose.transl.reshape(-1, 3), rotations, len(self.body_joints) - 1)
        with torch.no_grad():
            vertices = shaped.forward(pose, vertices=True).vertices
        transl = pose.transl.clone()
        transl[:, 2] = -vertices[..., 2].amin(-1)
        pose = Pose(transl, pose.root_orient, pose.body_pose, pose.hand_pose)
        if not batch:
            pose = pose[0]
        return pose

    def bone_lengths(self, shape: torch.Tensor) -> torch.Tensor:
        """k of the paper: (B, K) lengths of the K = J - 1 bones of the joint tree, metres.

        Bone k joins joint k + 1 to its parent. Rigid in every pose.
        Args:
            shape: (S,) or (B, S) shape parameters.
        """
        shape = self._check_shape(shape)
        joints = self.forward(self.rest_pose((shape.shape[0],)), shape).joints
        return torch.linalg.norm(joints[:, 1:] - joints[:, self.parents[1:]], dim=-1)

    def with_shape(self, shape: torch.Tensor | None = None) -> ShapedBody:
        """This model with its shape work done once, to pose one (or Bs) fixed shapes many times.

        The rest skeleton and the rest hand and fingertip vertices depend on the shape only
        (Anny's phenotype blendshapes are most of a small batch's cost), so they are computed
        here once; `ShapedBody.forward` then gives exactly what `forward(pose, shape)` gives.
        If `shape` requires grad, the rest data keep its graph: sum the losses of several
        poses before one `backward()`, or call `with_shape` again for each backward.

        Args:
            shape: (S,) or (1, S) for one character, or (Bs, S); default `default_shape()`.
        Returns:
            a `ShapedBody` holding the shape's rest data.
        """
        shape = self._check_shape(self.default_shape() if shape is None else shape)
        rest = self._rest_skeleton(shape)
        hand_rest = self._rest_vertices(shape, self.hand_vertex_ids)
        return ShapedBody(
            model=self,
            shape=shape,
            rest=rest,
            chain_offsets=torch.einsum("kn,bnd->bkd", self.chain_paths, rest.offsets),
            output_offsets=torch.einsum("kn,bnd->bkd", self.output_paths, rest.offsets),
            tip_rest=self._rest_vertices(shape, self.tip_vertex_ids),
            hand_rest=hand_rest,
            hand_skin_features=None
            if self.has_pose_correctives
            else kinematics.shared_skinning_features(hand_rest, self.hand_skin_groups),
        )

    def forward(self, pose: Pose, shape: torch.Tensor | None = None, vertices: bool = False) -> BodyOutput:
        """Joints and right-hand vertices of poses; the full mesh too if `vertices`.

        Differentiable w.r.t. the pose (and the shape). The joints and the hand vertices take
        a fast path that poses only the bones they depend on and skins only the hand. The same
        as `with_shape(shape).forward(pose, vertices)`: to pose one shape many times, keep the
        `ShapedBody` instead, which skips the shape work on every call.

        Args:
            pose: a Pose with leading dims (...) = (B, ...) or any, of this model's dtype/device.
            shape: (S,) or (1, S) for one character, or (B, S), one per first leading dim of
                the pose; default `default_shape()`.
            vertices: also compute the full mesh (for viewing and export).
        Returns:
            BodyOutput with joints (..., J, 3), joint_rotations (..., J - 5, 3, 3),
            hand_vertices (..., Vh, 3), vertices (..., V, 3).
        """
        self._check_pose(pose)
        return self.with_shape(shape)._pose_matrices(pose.transl, pose.rotation_matrices(), True, vertices)

    # ---- input checks ------------------------------------------------------------------

    def _check_pose(self, pose: Pose) -> None:
        if not isinstance(pose, Pose):
            raise TypeError(f"pose must be a pykin_grasp.body.Pose, got {type(pose).__name__}")
        body_count, hand_count = len(self.body_joints) - 1, len(self.hand_joints)
        if pose.body_pose.shape[-2] != body_count or pose.hand_pose.shape[-2] != hand_count:
            raise ValueError(
                f"this {self.backend} model expects body_pose (..., {body_count}, 6) and hand_pose "
                f"(..., {hand_count}, 6), got {tuple(pose.body_pose.shape)} and {tuple(pose.hand_pose.shape)}"
            )
        if pose.dtype != self.dtype or pose.device != self.device:
            raise TypeError(
                f"pose is {pose.dtype} on {pose.device} but the body model is {self.dtype} on "
                f"{self.device}: use pose.to(...) or body.load(..., dtype=, device=)"
            )
        pose.check_finite()

    def _check_shape(self, shape: torch.Tensor) -> torch.Tensor:
        if not isinstance(shape, torch.Tensor):
            raise TypeError(f"shape must be a torch.Tensor, got {type(shape).__name__}")
        if shape.dim() == 1:
            shape = shape[None]
        if shape.dim() != 2 or shape.shape[1] != self.shape_size or shape.shape[0] == 0:
            raise ValueError(
                f"shape must have shape ({self.shape_size},) or (B, {self.shape_size}), got {tuple(shape.shape)}"
            )
        if not torch.isfinite(shape).all():
            raise ValueError("shape holds NaN or Inf values")
        return shape.to(dtype=self.dtype, device=self.device)


@dataclass(eq=False)
class FrozenPose:
    """Poses of a `ShapedBody` of which only a few pose rotations (``slots``) will change, all
    else posed once (`ShapedBody.freeze`); `ShapedBody.forward_frozen` re-poses only the bones
    below the changing rotations (an optimiser of the fingers skips the whole body's chain).

    Attributes:
        slots: (k,) int64 pose-rotation slots that change (indices into the 1 + Jb + Jh rotations).
        base: the `BodyOutput` of the frozen poses (joints (M, J, 3), hand_vertices (M, Vh, 3)).
        base_hand_by_vertex: (Vh, M, 3) its hand vertices vertex-major (contiguous), which the
            changed vertices are added to row by row (an index_add along the poses' axis is
            about twice as slow).
        levels: per depth of the changing subtree, (its parents' positions among the sources:
            the fixed ones, then the earlier levels' bones; the positions of its rotations in
            ``slots`` then the carried ones; its driven bones' positions).
        sources_fixed: (n, ..., 3, 3), (n, ..., 3) world rotations and heads of the unchanged
            driven bones that parent a changing one.
        joint_rows, joint_anchors: (a,) joint-bone outputs below the change and the positions of
            their driven anchors among the changing bones; skin_rows, skin_anchors: the same for
            skinning bones. tip_rows: (t,) fingertips (0..4) riding a changed skinning bone and
            their rows among ``skin_rows``.
        fixed_rotations: (M, k, 3, 3) the frozen rotations of the slots; carried_rotations:
            (c, M, 3, 3) the fixed rotations of the moving bones below them that no slot of
            ``slots`` turns (read after the k changing ones).
        vertex_ids: (Vc,) hand vertices weighted on a changed skinning bone; features: (Vc, 4 Ks)
            their weights times homogeneous rest positions; base_transforms: (Ks, ..., 3, 4).
        subtree: (n, n) 0/1, of the n moving bones (levels' order) each one's own bone and those
            below it; bone_slots: (n,) the position among ``slots`` of each moving bone's rotation
            (k and up: a carried one). Both for the backward pass (`_FrozenSubtree`).
    """

    slots: torch.Tensor
    base: BodyOutput
    base_hand_by_vertex: torch.Tensor
    levels: list
    sources_fixed: tuple
    joint_rows: torch.Tensor
    joint_anchors: torch.Tensor
    skin_rows: torch.Tensor
    skin_anchors: torch.Tensor
    tip_rows: tuple
    vertex_ids: torch.Tensor
    features: torch.Tensor
    base_transforms: torch.Tensor
    fixed_rotations: torch.Tensor
    carried_rotations: torch.Tensor
    subtree: torch.Tensor
    bone_slots: torch.Tensor
    # per-pose rest data of several shapes (`FrozenPose.stack`); None: the ShapedBody's one shape
    samples: "_FrozenSamples | None" = None

    @functools.cached_property
    def tip_index(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``tip_rows`` as two (t,) int64 tensors: the fingertips (0..4), their rows among ``skin_rows``."""
        return torch.tensor([t for t, _ in self.tip_rows], dtype=torch.int64), torch.tensor([r for _, r in self.tip_rows], dtype=torch.int64)

    @functools.cached_property
    def driven_bones(self) -> torch.Tensor:
        """(d,) the moving bones that a slot turns (``bone_slots`` below k; the others are carried)."""
        return torch.nonzero(self.bone_slots < len(self.slots)).flatten()

    @functools.cached_property
    def features_t(self) -> torch.Tensor:
        """``features`` (or each group's) transposed, contiguous: the backward pass's left factor."""
        features = self.features if self.samples is None else self.samples.features
        return features.transpose(-1, -2).contiguous()

    @staticmethod
    def stack(parts) -> "FrozenPose":
        """The frozen poses of several shapes as one, for one `ShapedBody.forward_frozen` over all.

        Args:
            parts: a sequence of (`ShapedBody`, `FrozenPose` it froze), all of one body model, the
                same slots and the same number of poses M (e.g. the last L frames of several
                motions of different characters).
        Returns:
            a `FrozenPose` of G * M poses (part after part), its per-pose shape data in
            ``samples``; pass it to ``forward_frozen`` of any of the parts' ShapedBodies.
        Raises:
            ValueError: no parts, different body models, slots or pose counts.
        """
        parts = list(parts)
        if not parts:
            raise ValueError("FrozenPose.stack needs at least one (ShapedBody, FrozenPose)")
        first_body, first = parts[0]
        count = first.fixed_rotations.shape[0]
        for body, frozen in parts:
            if not isinstance(body, ShapedBody) or not isinstance(frozen, FrozenPose):
                raise TypeError(f"parts must be (ShapedBody, FrozenPose) pairs, got ({type(body).__name__}, {type(frozen).__name__})")
            if body.model is not first_body.model:
                raise ValueError("FrozenPose.stack needs poses of one body model")
            if not torch.equal(frozen.slots, first.slots) or frozen.fixed_rotations.shape[0] != count:
                raise ValueError(f"FrozenPose.stack needs the same slots and pose count, got {frozen.slots.tolist()} x {frozen.fixed_rotations.shape[0]} and {first.slots.tolist()} x {count}")
            if frozen.samples is not None:
                raise ValueError("FrozenPose.stack takes frozen poses of one shape each (from ShapedBody.freeze)")
        # the subtree (levels, rows, vertices) depends on the rig and the slots only: equal in all
        frozens = [f for _, f in parts]

        def per_pose(tensor_of):  # (Bs = 1, n, ...) per body -> (n, G * M, ...)
            return torch.cat([tensor_of(body)[0][:, None].expand(-1, count, *tensor_of(body).shape[2:]) for body, _ in parts], dim=1)

        rotation_offsets = None if first_body.rest.rotation_offsets is None else per_pose(lambda b: b.rest.rotation_offsets)
        samples = _FrozenSamples(
            chain_offsets=per_pose(lambda b: b.chain_offsets),
            output_offsets=per_pose(lambda b: b.output_offsets),
            rest_heads=per_pose(lambda b: b.rest.heads),
            rotation_offsets=rotation_offsets,
            tip_rest=per_pose(lambda b: b.tip_rest),
            features=torch.stack([f.features for f in frozens]),
        )
        return FrozenPose(
            slots=first.slots,
            base=BodyOutput(
                joints=torch.cat([f.base.joints for f in frozens]),
                hand_vertices=torch.cat([f.base.hand_vertices for f in frozens]),
                vertices=None,
                joint_rotations=torch.cat([f.base.joint_rotations for f in frozens]),
            ),
            base_hand_by_vertex=torch.cat([f.base_hand_by_vertex for f in frozens], dim=1),
            levels=first.levels,
            sources_fixed=tuple(torch.cat([f.sources_fixed[k] for f in frozens], dim=1) for k in range(2)),
            joint_rows=first.joint_rows,
            joint_anchors=first.joint_anchors,
            skin_rows=first.skin_rows,
            skin_anchors=first.skin_anchors,
            tip_rows=first.tip_rows,
            vertex_ids=first.vertex_ids,
            features=first.features,
            base_transforms=torch.cat([f.base_transforms for f in frozens], dim=1),
            fixed_rotations=torch.cat([f.fixed_rotations for f in frozens]),
            carried_rotations=torch.cat([f.carried_rotations for f in frozens], dim=1),
            subtree=first.subtree,
            bone_slots=first.bone_slots,
            samples=samples,
        )


@dataclass(frozen=True)
class _FrozenSamples:
    """Rest data of the shapes of a stacked `FrozenPose` (G groups of M poses), per pose:
    chain_offsets (Nd, G M, 3), output_offsets (No, G M, 3), rest_heads (N, G M, 3),
    rotation_offsets (N, G M, 3, 3) or None, tip_rest (5, G M, 3); features (G, Vc, 4 Ks) the
    skinning features of each group's shape."""

    chain_offsets: torch.Tensor
    output_offsets: torch.Tensor
    rest_heads: torch.Tensor
    rotation_offsets: torch.Tensor | None
    tip_rest: torch.Tensor
    features: torch.Tensor


@dataclass(frozen=True)
class _MovingBones:
    """What `ShapedBody._frozen_subtree` posed of the n moving bones over M poses: their parents'
    world rotations and their own (n, M, 3, 3), their heads (n, M, 3), the changed skinning
    transforms (Ks, M, 3, 4), the changed joints (a, M, 3) and tips ((t, M, 3) or None)."""

    parents: torch.Tensor
    world: torch.Tensor
    heads: torch.Tensor
    transforms: torch.Tensor
    joints: torch.Tensor
    tips: torch.Tensor | None


class _FrozenSubtree(torch.autograd.Function):
    """`ShapedBody.forward_frozen` with its backward pass written out.

    Every output point y (a changed joint or tip, or a hand vertex as one skinning bone alone
    carries it) moves rigidly with the bone it hangs from, and a moving bone c carries all of
    its subtree: y = p_c + G_c r with r fixed, so with f = dE/dy, dE/dG_c = W_c G_c where
    W_c = Σ_y f (y - p_c)^T over the points of the subtree, and G_c = G_parent D_c gives
    dE/dD_c = G_parent^T W_c G_c. Summed per bone (Q_d = Σ f y^T, F_d = Σ f), the subtrees are one
    product with `FrozenPose.subtree`; the vertices' sums are those of the skinning features
    (Σ_v w_vb f_v [x_v; 1]^T), one matrix product. Equal to differentiating every op of the
    forward (tests/test_post_queries.py), at a fraction of its cost.
    """

    @staticmethod
    def forward(ctx, slot_rotations, shaped, frozen):
        out, moving = shaped._frozen_subtree(frozen, slot_rotations)
        ctx.frozen, ctx.moving, ctx.joint_count = frozen, moving, shaped.model.joint_bone_count
        return out.joints, out.hand_vertices

    @staticmethod
    def backward(ctx, grad_joints, grad_hand):
        frozen, moving = ctx.frozen, ctx.moving
        n, M = moving.heads.shape[:2]
        fixed_count = len(frozen.sources_fixed[0])
        force = moving.heads.new_zeros(n, M, 3)  # Σ f per bone
        moment = moving.heads.new_zeros(n, M, 3, 3)  # Σ f y^T per bone
        if grad_joints is not None:
            groups = [(frozen.joint_rows, frozen.joint_anchors, moving.joints)]
            if frozen.tip_rows:
                tips, tip_skin_rows = frozen.tip_index
                groups.append((ctx.joint_count + tips, frozen.skin_anchors[tip_skin_rows], moving.tips))
            for rows, anchors, points in groups:
                f = grad_joints.index_select(-2, rows).movedim(-2, 0)  # (a, M, 3)
                force.index_add_(0, anchors - fixed_count, f)
                moment.index_add_(0, anchors - fixed_count, f[..., :, None] * points[..., None, :])
        if grad_hand is not None:
            skinned, Vc = len(moving.transforms), len(frozen.vertex_ids)
            g = grad_hand.index_select(-2, frozen.vertex_ids).transpose(0, 1).reshape(Vc, M * 3)  # (Vc, M 3)
            if frozen.samples is None:
                sums = frozen.features_t @ g  # (4 Ks, M 3)
            else:  # per group of poses, its shape's features
                groups = len(frozen.features_t)
                sums = torch.bmm(frozen.features_t, g.reshape(Vc, groups, -1).movedim(1, 0)).movedim(0, 1).reshape(4 * skinned, M * 3)
            sums = sums.reshape(skinned, 4, M, 3)  # [l, i]: Σ_v w_vb x_h[l] f_v[i]
            anchors = frozen.skin_anchors[:skinned] - fixed_count
            force.index_add_(0, anchors, sums[:, 3])
            # Σ_v w f (A x_h)^T = sums^T A^T
            moment.index_add_(0, anchors, sums.permute(0, 2, 3, 1) @ moving.transforms.transpose(-1, -2))
        subtree = frozen.subtree.to(force.dtype)
        force = (subtree @ force.reshape(n, -1)).reshape(n, M, 3)
        moment = (subtree @ moment.reshape(n, -1)).reshape(n, M, 3, 3)
        about_pivot = moment - force[..., :, None] * moving.heads[..., None, :]  # W_c
        driven = frozen.driven_bones
        per_bone = moving.parents[driven].transpose(-1, -2) @ about_pivot[driven] @ moving.world[driven]  # dE/dD_c
        grad = per_bone.new_zeros(len(frozen.slots), M, 3, 3).index_add_(0, frozen.bone_slots[driven], per_bone)
        return grad.movedim(0, 1), None, None


@dataclass(eq=False)
class ShapedBody:
    """A body model with Bs fixed shapes, posed many times (build it with `BodyModel.with_shape`).

    Attributes:
        model: the `BodyModel`.
        shape: (Bs, S) the shape parameters, the model's dtype/device.
        rest: the shapes' `RestSkeleton` (N bones).
        chain_offsets: (Bs, Nd, 3) summed rest offsets of the Nd driven bones' paths.
        output_offsets: (Bs, No, 3) summed rest offsets from each joint/skinning bone's driven
            anchor to it.
        tip_rest: (Bs, 5, 3) rest fingertip vertices, metres.
        hand_rest: (Bs, Vh, 3) rest right-hand vertices, metres.
        hand_skin_features: the hand's `kinematics.shared_skinning_features`, or None where
            the rest vertices change with the pose (SMPL-X's pose correctives).
    """

    model: BodyModel
    shape: torch.Tensor
    rest: RestSkeleton
    chain_offsets: torch.Tensor
    output_offsets: torch.Tensor
    tip_rest: torch.Tensor
    hand_rest: torch.Tensor
    hand_skin_features: tuple[torch.Tensor, ...] | None
    # (Bs, V, 3) rest vertices of the full mesh, computed on the first `vertices=True`.
    _mesh_rest: torch.Tensor | None = field(default=None, repr=False)

    @property
    def shape_count(self) -> int:
        return self.shape.shape[0]

    def forward(self, pose: Pose, vertices: bool = False) -> BodyOutput:
        """Exactly `model.forward(pose, shape, vertices)`, without redoing the shape work.

        Args:
            pose: a Pose with leading dims (...) = (B, ...) or any (B = Bs if Bs > 1), of the
                model's dtype/device.
            vertices: also compute the full mesh (V vertices).
        Returns:
            BodyOutput with joints (..., J, 3), joint_rotations (..., J - 5, 3, 3),
            hand_vertices (..., Vh, 3), vertices (..., V, 3) or None.
        """
        self.model._check_pose(pose)
        return self._pose_matrices(pose.transl, pose.rotation_matrices(), True, vertices)

    def forward_matrices(
        self, transl: torch.Tensor, rotations: torch.Tensor, *, hand: bool = True, vertices: bool = False
    ) -> BodyOutput:
        """`forward` of a pose given as rotation matrices (no 6D round trip), for optimisers.

        Args:
            transl: (..., 3) root translations, metres (as `Pose.transl`).
            rotations: (..., 1 + Jb + Jh, 3, 3) root, body and hand local rotations (as
                `Pose.rotation_matrices()`), the same leading dims.
            hand: also skin the right-hand vertices (else `hand_vertices` is None).
            vertices: also compute the full mesh.
        Returns:
            BodyOutput as `forward`.
        """
        model = self.model
        for name, value in (("transl", transl), ("rotations", rotations)):
            if not isinstance(value, torch.Tensor):
                raise TypeError(f"{name} must be a torch.Tensor, got {type(value).__name__}")
            if value.dtype != model.dtype or value.device != model.device:
                raise TypeError(f"{name} is {value.dtype} on {value.device}, the body model {model.dtype} on {model.device}")
        if transl.dim() < 1 or transl.shape[-1] != 3:
            raise ValueError(f"transl must have shape (..., 3), got {tuple(transl.shape)}")
        if tuple(rotations.shape) != (*transl.shape[:-1], model.slot_count, 3, 3):
            raise ValueError(
                f"rotations must have shape (..., {model.slot_count}, 3, 3) with the leading dims of "
                f"transl {tuple(transl.shape[:-1])}, got {tuple(rotations.shape)}"
            )
        if not (torch.isfinite(transl).all() and torch.isfinite(rotations).all()):
            raise ValueError("transl or rotations hold NaN or Inf values")
        return self._pose_matrices(transl, rotations, hand, vertices)

    def _pose_matrices(self, transl: torch.Tensor, rotations: torch.Tensor, hand: bool, vertices: bool) -> BodyOutput:
        """The one posing path of the package; inputs already checked."""
        model, rest = self.model, self.rest
        batch_shape = transl.shape[:-1]
        shape_count = self.shape_count
        if shape_count > 1 and (len(batch_shape) == 0 or batch_shape[0] != shape_count):
            raise ValueError(
                f"shape has {shape_count} rows, so the pose's first leading dim must be {shape_count}, "
                f"got pose leading dims {tuple(batch_shape)}"
            )
        spread, spread_batch_major = self._spreaders(batch_shape)
        identity = torch.eye(3, dtype=model.dtype, device=model.device).expand(1, *batch_shape, 3, 3)
        slot_rotations = torch.cat([rotations.movedim(-3, 0), identity], dim=0)

        heads_rest = spread(rest.heads)
        rotation_offsets = None if rest.rotation_offsets is None else spread(rest.rotation_offsets)
        root_position = transl + heads_rest[0]
        # The chain over the driven bones, then the joint and skinning bones read off it.
        world_rotations, heads = kinematics.forward_kinematics(
            model.chain_levels,
            slot_rotations.index_select(0, model.slot_of_bone[model.chain_bones]),
            spread(self.chain_offsets),
            root_position,
        )
        output_rotations = world_rotations.index_select(0, model.output_anchors)
        output_heads = heads.index_select(0, model.output_anchors) + kinematics.apply_rotations(
            output_rotations, spread(self.output_offsets)
        )
        joint_count = model.joint_bone_count
        transforms = kinematics.skinning_transforms(
            output_rotations[joint_count:],
            output_heads[joint_count:],
            heads_rest[model.skin_bones],
            None if rotation_offsets is None else rotation_offsets[model.skin_bones],
        )

        # Fingertips ride their distal bone rigidly: skinning with a single weight of 1.
        tip_rest = spread(self.tip_rest)
        tip_transforms = transforms.index_select(0, model.tip_skin_positions)
        tips = (tip_transforms[..., :3] * tip_rest[..., None, :]).sum(-1) + tip_transforms[..., 3]
        joints = torch.cat([output_heads[:joint_count], tips], dim=0).movedim(0, -2)
        joint_rotations = output_rotations[:joint_count].movedim(0, -3)

        hand_vertices = None
        if hand and model.has_pose_correctives:
            hand_rest = model._pose_corrected(spread_batch_major(self.hand_rest), model.hand_vertex_ids, rotations)
            hand_rest = hand_rest.movedim(-2, 0)
            hand_vertices = kinematics.linear_blend_skinning(
                hand_rest, model.hand_skin_weights, transforms.index_select(0, model.hand_skin_rows)
            )
            hand_vertices = hand_vertices.movedim(0, -2)
        elif hand:
            # Rest vertices shared by all poses of a shape: skinning is one product per shape.
            hand_transforms = transforms.index_select(0, model.hand_skin_rows)
            per_shape = hand_transforms.reshape(len(model.hand_skin_rows), shape_count, -1, 3, 4)
            hand_vertices = kinematics.skin_shared_rest_vertices(
                self.hand_rest, model.hand_skin_groups, per_shape, self.hand_skin_features
            )
            hand_vertices = hand_vertices.reshape(*batch_shape, -1, 3)

        all_vertices = None
        if vertices:
            transforms_all, _ = self._mesh_skinning(slot_rotations, root_position, spread, heads_rest, rotation_offsets)
            all_vertices = self._skin_mesh(rotations, transforms_all, None, spread, spread_batch_major)
        return BodyOutput(
            joints=joints, hand_vertices=hand_vertices, vertices=all_vertices, joint_rotations=joint_rotations
        )

    def freeze(self, transl: torch.Tensor, rotations: torch.Tensor, slots) -> FrozenPose:
        """Pose once, for `forward_frozen` to re-pose only what changing ``slots`` move.

        Args:
            transl: (M, 3) root translations; rotations: (M, 1 + Jb + Jh, 3, 3) local rotations
                (as `forward_matrices`), one shape (Bs = 1); neither is differentiated.
            slots: the pose-rotation slots that will change (e.g. finger joints: the body's
                slot of a joint j >= 1 is j).
        Returns:
            the `FrozenPose`.
        Raises:
            ValueError: several shapes, a backend whose rest vertices change with the pose (its
                hand would need the whole body's rotations), or slots out of range.
        """
        model = self.model
        if self.shape_count != 1 or transl.dim() != 2:
            raise ValueError(f"freeze poses one shape over (M, 3) translations, got {self.shape_count} shapes and {tuple(transl.shape)}")
        if model.has_pose_correctives:
            raise ValueError("freeze needs rest vertices that do not change with the pose (not SMPL-X's pose correctives)")
        slots = torch.as_tensor(list(slots), dtype=torch.int64)
        if len(slots) == 0 or slots.min() < 1 or slots.max() >= model.slot_count:
            raise ValueError(f"slots must be in 1..{model.slot_count - 1}, got {slots.tolist()}")
        with torch.no_grad():
            base = self.forward_matrices(transl, rotations)
            spread, _ = self._spreaders(transl.shape[:-1])
            identity = torch.eye(3, dtype=model.dtype, device=model.device).expand(1, *transl.shape[:-1], 3, 3)
            slot_rotations = torch.cat([rotations.movedim(-3, 0), identity], dim=0)
            world, heads = kinematics.forward_kinematics(
                model.chain_levels,
                slot_rotations.index_select(0, model.slot_of_bone[model.chain_bones]),
                spread(self.chain_offsets),
                transl + spread(self.rest.heads)[0],
            )
        bone_slots = model.slot_of_bone[model.chain_bones].tolist()
        parents = model.chain_parents
        slot_position = {int(slot): k for k, slot in enumerate(slots.tolist())}
        # the moving bones: those a changing slot turns and their driven descendants, whose own
        # (fixed) rotations are read after the changing ones
        changed_depth: dict[int, int] = {}
        carried: list[int] = []
        for bone in range(len(parents)):  # driven bones come parent first (depth order of the rig's bones)
            parent = parents[bone]
            if bone_slots[bone] in slot_position or parent in changed_depth:
                changed_depth[bone] = changed_depth.get(parent, -1) + 1
                if bone_slots[bone] not in slot_position:
                    slot_position[bone_slots[bone]] = len(slots) + len(carried)
                    carried.append(bone_slots[bone])
        if not changed_depth:
            raise ValueError(f"no driven bone uses slots {slots.tolist()}")
        fixed_parents = sorted({parents[b] for b, d in changed_depth.items() if d == 0})
        source_of = {bone: i for i, bone in enumerate(fixed_parents)}
        levels = []
        for depth in range(max(changed_depth.values()) + 1):
            bones = [b for b, d in changed_depth.items() if d == depth]
            parent_sources = [source_of[parents[b]] for b in bones]
            for b in bones:
                source_of[b] = len(source_of)
            levels.append(
                (torch.tensor(parent_sources), torch.tensor([slot_position[bone_slots[b]] for b in bones]), torch.tensor(bones))
            )
        changing = {bone: source_of[bone] for bone in changed_depth}
        # the moving bones in levels' order (their sources after the fixed ones), and each one's
        # subtree among them (a bone's parent comes before it)
        fixed_count = len(fixed_parents)
        order = sorted(changed_depth, key=lambda b: source_of[b])
        subtree = torch.eye(len(order), dtype=model.dtype)
        for bone in reversed(order):  # children before parents: each parent takes its children's rows
            parent = parents[bone]
            if parent in changed_depth:
                subtree[source_of[parent] - fixed_count] += subtree[source_of[bone] - fixed_count]
        moving_slots = torch.tensor([slot_position[bone_slots[b]] for b in order], dtype=torch.int64)
        anchors = model.output_anchors.tolist()
        joint_count = model.joint_bone_count
        joint_rows = [r for r in range(joint_count) if anchors[r] in changing]
        skin_rows = [r for r in range(len(anchors) - joint_count) if anchors[joint_count + r] in changing]
        skinned = [r for r in skin_rows if r < len(model.hand_skin_rows)]
        weights = model.hand_skin_weights[:, skinned]
        vertex_ids = torch.nonzero((weights != 0).any(1)).flatten()
        rest = self.hand_rest[0, vertex_ids]
        homogeneous = torch.cat([rest, torch.ones_like(rest[:, :1])], dim=-1)
        features = (weights[vertex_ids][:, :, None] * homogeneous[:, None, :]).reshape(len(vertex_ids), 4 * len(skinned))
        tips = model.tip_skin_positions.tolist()
        tip_rows = tuple((t, skin_rows.index(tips[t])) for t in range(len(tips)) if tips[t] in skin_rows)
        with torch.no_grad():
            skin_outputs = torch.tensor([joint_count + r for r in skinned], dtype=torch.int64)
            anchor_rot = world.index_select(0, model.output_anchors[skin_outputs])
            anchor_head = heads.index_select(0, model.output_anchors[skin_outputs])
            base_transforms = kinematics.skinning_transforms(
                anchor_rot,
                anchor_head + kinematics.apply_rotations(anchor_rot, spread(self.output_offsets)[skin_outputs]),
                spread(self.rest.heads)[model.skin_bones[skinned]],
                None if self.rest.rotation_offsets is None else spread(self.rest.rotation_offsets)[model.skin_bones[skinned]],
            )
        fixed = torch.tensor(fixed_parents, dtype=torch.int64)
        return FrozenPose(
            slots=slots,
            base=base,
            base_hand_by_vertex=base.hand_vertices.movedim(-2, 0).contiguous(),
            levels=levels,
            sources_fixed=(world.index_select(0, fixed), heads.index_select(0, fixed)),
            joint_rows=torch.tensor(joint_rows, dtype=torch.int64),
            joint_anchors=torch.tensor([changing[anchors[r]] for r in joint_rows], dtype=torch.int64),
            skin_rows=torch.tensor(skin_rows, dtype=torch.int64),
            skin_anchors=torch.tensor([changing[anchors[joint_count + r]] for r in skin_rows], dtype=torch.int64),
            tip_rows=tip_rows,
            vertex_ids=vertex_ids,
            features=features,
            base_transforms=base_transforms,
            fixed_rotations=rotations.index_select(-3, slots),
            carried_rotations=rotations.index_select(-3, torch.tensor(carried, dtype=torch.int64)).movedim(-3, 0),
            subtree=subtree,
            bone_slots=moving_slots,
        )

    def forward_frozen(self, frozen: FrozenPose, slot_rotations: torch.Tensor) -> BodyOutput:
        """Joints and hand vertices of the frozen poses with new rotations of their slots.

        Equal to ``forward_matrices(transl, rotations with rotations[..., frozen.slots] =
        slot_rotations)`` (joints, hand_vertices; ``joint_rotations`` None), at the cost of the
        changing subtree only; differentiable in ``slot_rotations``, by a backward pass written
        out (`_FrozenSubtree`: a few products instead of the graph of every op here).

        Args:
            frozen: from `freeze`. slot_rotations: (M, k, 3, 3) local rotations of its slots.
        """
        if tuple(slot_rotations.shape) != tuple(frozen.fixed_rotations.shape):
            raise ValueError(f"slot_rotations must have shape {tuple(frozen.fixed_rotations.shape)}, got {tuple(slot_rotations.shape)}")
        if torch.is_grad_enabled() and slot_rotations.requires_grad:
            joints, hand = _FrozenSubtree.apply(slot_rotations, self, frozen)
            return BodyOutput(joints=joints, hand_vertices=hand)
        return self._frozen_subtree(frozen, slot_rotations)[0]

    def _frozen_subtree(self, frozen: FrozenPose, slot_rotations: torch.Tensor):
        """`forward_frozen` (not differentiated): the BodyOutput and the `_MovingBones` its
        backward pass needs."""
        model = self.model
        local = torch.cat([slot_rotations.movedim(-3, 0), frozen.carried_rotations])  # (k + c, M, 3, 3), bone-major like the core
        samples = frozen.samples
        if samples is None:  # one shape: its rest data broadcast over the poses
            offsets, output_offsets = self.chain_offsets[0][:, None], self.output_offsets[0][:, None]
            rest_heads, tip_rest = self.rest.heads[0][:, None], self.tip_rest[0][:, None]
            rotation_offsets = None if self.rest.rotation_offsets is None else self.rest.rotation_offsets[0][:, None]
        else:
            offsets, output_offsets, rest_heads, tip_rest = samples.chain_offsets, samples.output_offsets, samples.rest_heads, samples.tip_rest
            rotation_offsets = samples.rotation_offsets
        # G_c = G_p D_c, p_c = p_p + G_p o_c (kinematics.forward_kinematics), level by level of
        # the changing subtree, the parents read from the fixed sources or an earlier level
        rotations_so_far, heads_so_far, parents_world = [frozen.sources_fixed[0]], [frozen.sources_fixed[1]], []
        for parent_sources, slot_rows, bones in frozen.levels:
            all_rotations, all_heads = torch.cat(rotations_so_far), torch.cat(heads_so_far)
            parent_rotations = all_rotations.index_select(0, parent_sources)
            parent_heads = all_heads.index_select(0, parent_sources)
            parents_world.append(parent_rotations)
            rotations_so_far.append(kinematics._matmul3(parent_rotations, local.index_select(0, slot_rows)))
            heads_so_far.append(parent_heads + kinematics.apply_rotations(parent_rotations, offsets[bones]))
        fixed_count = len(frozen.sources_fixed[0])
        world = torch.cat(rotations_so_far[1:])
        heads = torch.cat(heads_so_far[1:])
        joint_count = model.joint_bone_count

        def outputs(rows, anchors):
            rotation = world.index_select(0, anchors - fixed_count)
            return rotation, heads.index_select(0, anchors - fixed_count) + kinematics.apply_rotations(rotation, output_offsets[rows])

        joint_rotation, joint_heads = outputs(frozen.joint_rows, frozen.joint_anchors)
        skin_rotation, skin_heads = outputs(frozen.skin_rows + joint_count, frozen.skin_anchors)
        skin_bones = model.skin_bones[frozen.skin_rows]
        transforms = kinematics.skinning_transforms(
            skin_rotation,
            skin_heads,
            rest_heads[skin_bones],
            None if rotation_offsets is None else rotation_offsets[skin_bones],
        )
        joints = frozen.base.joints.index_copy(-2, frozen.joint_rows, joint_heads.movedim(0, -2))
        tips = None
        if frozen.tip_rows:
            tip_ids, tip_skin_rows = frozen.tip_index
            tip_transforms = transforms.index_select(0, tip_skin_rows)
            tips = (tip_transforms[..., :3] * tip_rest[tip_ids][..., None, :]).sum(-1) + tip_transforms[..., 3]
            joints = joints.index_copy(-2, joint_count + tip_ids, tips.movedim(0, -2))
        skinned = len(frozen.base_transforms)
        change = (transforms[:skinned] - frozen.base_transforms).permute(0, 3, 1, 2)  # (Ks, 4, M, 3)
        Vc = len(frozen.vertex_ids)
        if samples is None:
            moved = (frozen.features @ change.reshape(4 * skinned, -1)).reshape(Vc, -1, 3)  # (Vc, M, 3)
        else:  # each group's poses by its shape's features: (G, Vc, 4 Ks) @ (G, 4 Ks, M * 3)
            groups = len(samples.features)
            change = change.reshape(4 * skinned, groups, -1, 3).movedim(1, 0).reshape(groups, 4 * skinned, -1)
            delta = torch.bmm(samples.features, change)  # (G, Vc, M * 3)
            moved = delta.reshape(groups, Vc, -1, 3).movedim(0, 1).reshape(Vc, -1, 3)
        # vertex-major, then viewed pose-major (M, Vh, 3)
        hand = frozen.base_hand_by_vertex.index_add(0, frozen.vertex_ids, moved).transpose(0, 1)
        moving = _MovingBones(torch.cat(parents_world), world, heads, transforms[:skinned], joint_heads, tips)
        return BodyOutput(joints=joints, hand_vertices=hand), moving

    def _spreaders(self, batch_shape):
        """The two reshapes that broadcast per-shape tensors over a pose's leading dims (B, ...).

        The core works bone-major (see kinematics.py): ``spread`` turns (Bs, N, ...) into
        (N, Bs, 1, ..., ...); ``spread_batch_major`` turns (Bs, ...) into (Bs, 1, ..., ...).
        """
        shape_count = self.shape_count
        extra = max(len(batch_shape) - 1, 0)

        def spread(tensor: torch.Tensor) -> torch.Tensor:
            tensor = tensor.movedim(1, 0)
            tensor = tensor.reshape(tensor.shape[0], shape_count, *([1] * extra), *tensor.shape[2:])
            return tensor[:, 0] if len(batch_shape) == 0 else tensor

        def spread_batch_major(tensor: torch.Tensor) -> torch.Tensor:
            tensor = tensor.reshape(shape_count, *([1] * extra), *tensor.shape[1:])
            return tensor[0] if len(batch_shape) == 0 else tensor

        return spread, spread_batch_major

    def _mesh_skinning(self, slot_rotations, root_position, spread, heads_rest, rotation_offsets):
        """(N, ..., 3, 4) skinning transforms and (N, ..., 3) posed heads of every bone."""
        model = self.model
        rotations_all, heads_all = kinematics.forward_kinematics(
            model.levels, slot_rotations.index_select(0, model.slot_of_bone), spread(self.rest.offsets), root_position
        )
        return kinematics.skinning_transforms(rotations_all, heads_all, heads_rest, rotation_offsets), heads_all

    def rest_vertices(self) -> torch.Tensor:
        """(Bs, V, 3) the full mesh of each shape at the rest pose (identity rotations, transl 0), metres."""
        if self._mesh_rest is None:
            self._mesh_rest = self.model._rest_vertices(self.shape, None)
        return self._mesh_rest

    def _skin_mesh(self, rotations, transforms_all, vertex_ids, spread, spread_batch_major):
        """(..., V', 3) posed full-mesh vertices (those of ``vertex_ids``, or all)."""
        model = self.model
        self.rest_vertices()
        mesh_rest = self._mesh_rest if vertex_ids is None else self._mesh_rest[:, vertex_ids]
        weights = model.vertex_bone_weights if vertex_ids is None else model.vertex_bone_weights[vertex_ids]
        if model.has_pose_correctives:
            mesh_rest = model._pose_corrected(spread_batch_major(mesh_rest), vertex_ids, rotations).movedim(-2, 0)
        else:
            mesh_rest = spread(mesh_rest)
        return kinematics.linear_blend_skinning(mesh_rest, weights, transforms_all).movedim(0, -2)

    def bone_transforms(self, pose: Pose) -> torch.Tensor:
        """The skinning transform of every bone: a vertex carried by bone b alone poses to
        R_b v_rest + t_b, and linear blend skinning averages these with the vertex's weights.

        Skinning a few vertices of some frames is then a gather (``metrics.scene`` does it in the
        compiled core). Models whose rest mesh changes with the pose (SMPL-X's correctives) must
        correct the rest vertices first.

        Args:
            pose: a Pose (leading dims as `forward`), of the model's dtype/device.
        Returns:
            (..., N, 3, 4) [R | t] per bone, metres.
        """
        self.model._check_pose(pose)
        return self._posed_bones(pose)[3].movedim(0, -3)

    def _posed_bones(self, pose: Pose):
        """Rotations (..., R, 3, 3), the two spreaders, the skinning transforms (N, ..., 3, 4)
        and posed heads (N, ..., 3) of every bone (bone-major, as the core works)."""
        model = self.model
        rotations = pose.rotation_matrices()
        batch_shape = pose.transl.shape[:-1]
        spread, spread_batch_major = self._spreaders(batch_shape)
        identity = torch.eye(3, dtype=model.dtype, device=model.device).expand(1, *batch_shape, 3, 3)
        slot_rotations = torch.cat([rotations.movedim(-3, 0), identity], dim=0)
        heads_rest = spread(self.rest.heads)
        rotation_offsets = None if self.rest.rotation_offsets is None else spread(self.rest.rotation_offsets)
        root_position = pose.transl + heads_rest[0]
        transforms_all, heads_all = self._mesh_skinning(slot_rotations, root_position, spread, heads_rest, rotation_offsets)
        return rotations, spread, spread_batch_major, transforms_all, heads_all

    def mesh_vertices(self, pose: Pose, vertex_ids: torch.Tensor | None = None) -> MeshVertices:
        """Full-mesh vertices of some (or all) vertices, with every bone's posed head.

        Posing only the vertices that matter (those near a table, say) skips most of the
        skinning work, which dominates a full-mesh forward.

        Args:
            pose: a Pose (leading dims as `forward`), of the model's dtype/device.
            vertex_ids: (V',) int64 indices into the full mesh, or None for all V.
        Returns:
            MeshVertices(vertices (..., V', 3), bone_heads (..., N, 3)), metres; the
            vertices equal `forward(pose, vertices=True).vertices[..., vertex_ids, :]`.
        """
        model = self.model
        model._check_pose(pose)
        if vertex_ids is not None:
            vertex_ids = torch.as_tensor(vertex_ids, dtype=torch.long, device=model.device).reshape(-1)
            count = model.vertex_bone_weights.shape[0]
            if len(vertex_ids) and (vertex_ids.min() < 0 or vertex_ids.max() >= count):
                raise ValueError(f"vertex_ids must index the {count} mesh vertices")
        rotations, spread, spread_batch_major, transforms_all, heads_all = self._posed_bones(pose)
        vertices = self._skin_mesh(rotations, transforms_all, vertex_ids, spread, spread_batch_major)
        return MeshVertices(vertices=vertices, bone_heads=heads_all.movedim(0, -2))
