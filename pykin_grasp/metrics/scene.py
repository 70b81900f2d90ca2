"""The body against the scene: does the whole body mesh cut into the table, and how deep.

The paper measures only the hand against the object; a walk-and-reach can still push the thighs
into the table's edge or sweep an arm through its corner. Per frame, the posed body mesh is
tested against the table's box: in collision or not, and the penetration depth (python-fcl, a
BVH model of the body triangles near the table against an ``fcl.Box`` at the table's pose,
decides the frames that no vertex settles).

Posing the full mesh (13.7k vertices for Anny) every frame costs ten times the rest of the
metric suite, so only what can touch the table is posed: a frame is looked at only if some
joint is within reach of the box (each joint's reach = the farthest rest vertex that has it as
its nearest joint, plus a margin), and then only the vertices of the joints within reach. The
bones of those frames are posed once (``_core.bone_transforms``), and one call of the compiled
core (``_core.skinned_box_contacts``) skins, frame by frame, the vertices within reach from
their few non-zero weights and measures them against the box, skipping the patches of 32
vertices whose bound (a rest ball carried by each of the patch's bones) rules out coming within
a triangle's size of the box. A posed vertex inside the box settles the frame (in collision,
that deep); otherwise fcl decides on the triangles near the box that a separating-axis test in
the core finds meeting it (a box edge can cross a triangle whose corners are all outside).
Models whose rest mesh changes with the pose (SMPL-X's correctives) are posed by the body model
instead, frame group by frame group, and measured by ``_core.posed_box_contacts``.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np
import torch

from pykin_grasp import _core

__all__ = ["TableCollision", "TableCollider"]

# Skinning moves a vertex a little relative to its nearest joint; this margin (m) covers that and
# the triangles' edge length, so that a triangle crossing the box always has all its vertices posed.
REACH_MARGIN_M = 0.06
# Vertices per patch of the compiled core's bound (the vertices of one joint, split in halves
# along their widest axis until this size): small enough for a tight ball, large enough that the
# bound costs less than skinning the patch.
PATCH_VERTICES = 32
_NEAREST_JOINT: "weakref.WeakKeyDictionary[object, np.ndarray]" = weakref.WeakKeyDictionary()
_PATCH_GROUPS: "weakref.WeakKeyDictionary[object, tuple]" = weakref.WeakKeyDictionary()


@dataclass(frozen=True)
class TableCollision:
    """Body-table collision of one motion.

    in_collision: (T,) bool, the body mesh intersects the table box in that frame.
    depth_m: (T,) penetration depth per frame, metres (0 where clear): the deepest body vertex
        inside the box, or fcl's contact depth where a box edge crosses a triangle with no
        vertex inside.
    share: fraction of frames in collision, in [0, 1].
    max_depth_cm: the worst depth over the motion, cm (0 if never in collision).
    frames_posed: frames whose mesh had to be posed (the rest were clear by their joints).
    """

    in_collision: np.ndarray
    depth_m: np.ndarray
    share: float
    max_depth_cm: float
    frames_posed: int


def _patch_groups(rest: np.ndarray, nearest: np.ndarray, weights: np.ndarray, size: int = PATCH_VERTICES):
    """The vertices in patches for ``_core.skinned_box_contacts``: each joint's vertices (by
    ``nearest``) halved along their widest rest axis until at most ``size`` remain (none empty).

    Args:
        rest: (V, 3) rest vertices, m. nearest: (V,) their joints. weights: (V, N) skinning weights.
    Returns:
        (start (P + 1,), vertex (V,), bone_start (P + 1,), bone (Q,): the bones that carry each
        patch's vertices), int64.
    """
    patches = []
    for joint in np.unique(nearest):
        pending = [np.flatnonzero(nearest == joint)]
        while pending:
            ids = pending.pop()
            if len(ids) <= size:
                patches.append(ids)
                continue
            points = rest[ids]
            ids = ids[np.argsort(points[:, np.argmax(np.ptp(points, axis=0))], kind="stable")]
            pending += [ids[len(ids) // 2 :], ids[: len(ids) // 2]]
    bones = [np.flatnonzero((weights[ids] != 0).any(axis=0)) for ids in patches]
    start = np.cumsum([0] + [len(ids) for ids in patches]).astype(np.int64)
    bone_start = np.cumsum([0] + [len(b) for b in bones]).astype(np.int64)
    return start, np.concatenate(patches).astype(np.int64), bone_start, np.concatenate(bones).astype(np.int64)


def _patch_spheres(rest: np.ndarray, start: np.ndarray, vertex: np.ndarray) -> np.ndarray:
    """(P, 4) each patch's rest ball (centre of its bounding box, radius to its farthest vertex), m."""
    points = rest[vertex]
    lo = np.minimum.reduceat(points, start[:-1], axis=0)
    hi = np.maximum.reduceat(points, start[:-1], axis=0)
    centre = 0.5 * (lo + hi)
    reach = np.linalg.norm(points - np.repeat(centre, np.diff(start), axis=0), axis=1)
    return np.ascontiguousarray(np.c_[centre, np.maximum.reduceat(reach, start[:-1])])


def _box_signed_distance(points: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Signed distance (negative inside) of points (..., 3) in the box's frame to the box."""
    excess = np.abs(points) - half
    outside = np.linalg.norm(np.maximum(excess, 0.0), axis=-1)
    return outside + np.minimum(excess.max(axis=-1), 0.0)


class TableCollider:
    """Tests one character's posed body against tables; build once per character (shape).

    Args:
        shaped_body: ``body_model.with_shape(shape)`` of a single shape.
    """

    def __init__(self, shaped_body) -> None:
        import fcl  # python-fcl: imported where used

        self._fcl = fcl
        # fcl's query settings: the same for every frame (the result object is per query)
        self._request = fcl.CollisionRequest(num_max_contacts=8, enable_contact=True, gjk_solver_type=fcl.GJKSolverType.GST_INDEP)
        self.shaped_body = shaped_body
        model = shaped_body.model
        self.faces = model.faces.cpu().numpy().astype(np.int32)
        self._faces = self.faces.astype(np.int64)  # (the compiled core's index type)
        with torch.no_grad():
            rest_vertices = shaped_body.rest_vertices()[0].double().cpu().numpy()
            rest_joints = shaped_body.forward(model.rest_pose()).joints.double().cpu().numpy().reshape(-1, 3)
        # Which joint each vertex belongs to barely changes with the shape: found once per model.
        nearest = _NEAREST_JOINT.get(model)
        if nearest is None:
            nearest = torch.cdist(torch.from_numpy(rest_vertices), torch.from_numpy(rest_joints)).argmin(dim=1).numpy()
            _NEAREST_JOINT[model] = nearest
        self.nearest_joint = np.ascontiguousarray(nearest, dtype=np.int64)  # (V,)
        distance = np.linalg.norm(rest_vertices - rest_joints[nearest], axis=1)
        reach = np.zeros(len(rest_joints))
        np.maximum.at(reach, nearest, distance)
        self.joint_reach = reach + REACH_MARGIN_M  # (J,)
        corners = rest_vertices[self.faces]  # (F, 3, 3)
        edges = np.linalg.norm(corners - np.roll(corners, 1, axis=1), axis=-1).max(axis=1)
        # Skinning stretches a triangle a little; 1.5x its rest edge bounds it in practice.
        self.edge_length = 1.5 * edges + 1e-4  # (F,)
        # The joints' reach, vertex by vertex: a vertex can only be in (or, for fcl's triangles,
        # within an edge of) the box if its joint is within its own rest distance + the margin
        # (+ the longest edge) of it. Posing only those pairs skips a near joint's far side.
        # (Never beyond the joint's own reach, which picks the frames.)
        self.vertex_reach = np.minimum(distance + REACH_MARGIN_M + float(self.edge_length.max()), self.joint_reach[nearest])  # (V,)
        # The skinning weights as compressed rows for the compiled gather (Anny: 2.5 per vertex).
        self._compiled = not model.has_pose_correctives
        weights = model.vertex_bone_weights.double().cpu().numpy()
        vertex, bone = np.nonzero(weights)
        self._rest = np.ascontiguousarray(rest_vertices)
        self._weight_start = np.searchsorted(vertex, np.arange(len(weights) + 1)).astype(np.int64)
        self._weight_bone = bone.astype(np.int64)
        self._weight = np.ascontiguousarray(weights[vertex, bone])
        # The patches' bound rests on convex weights (non-negative, summing to 1 per vertex); a
        # model without them is posed by the body model instead.
        self._compiled &= bool((weights >= 0).all() and np.abs(weights.sum(axis=1) - 1.0).max() <= 1e-5)
        self._patches = None
        if self._compiled:
            # The grouping is found once per model (any grouping is valid: only the balls must
            # hold this shape's rest vertices, and they are measured per shape).
            groups = _PATCH_GROUPS.get(model)
            if groups is None:
                groups = _patch_groups(rest_vertices, self.nearest_joint, weights)
                _PATCH_GROUPS[model] = groups
            start, vertex, bone_start, bone = groups
            self._patches = (start, vertex, _patch_spheres(rest_vertices, start, vertex), bone_start, bone)
        # The bone tree for the compiled forward kinematics (``_core.bone_transforms``, the same
        # transforms as ``ShapedBody.bone_transforms`` without torch's per-level overhead).
        skeleton = shaped_body.rest
        bones = len(model.bone_parents)
        offsets = skeleton.rotation_offsets
        self._slots = model.slot_count  # the pose's rotations (slot_of_bone = slot_count: none)
        self._root_head = skeleton.heads[0, 0].double().cpu().numpy()
        self._tree = (
            np.ascontiguousarray(model.slot_of_bone.cpu().numpy(), dtype=np.int64),
            np.ascontiguousarray(model.levels.order.cpu().numpy(), dtype=np.int64),
            np.asarray(model.bone_parents, dtype=np.int64),
            np.ascontiguousarray(skeleton.offsets[0].double().cpu().numpy()),
            np.ascontiguousarray(skeleton.heads[0].double().cpu().numpy()),
            np.ascontiguousarray(np.broadcast_to(np.eye(3), (bones, 3, 3)) if offsets is None else offsets[0].double().cpu().numpy()),
        )
        # The faces around each vertex (compressed rows), to find the triangles near the box.
        corners = self.faces.reshape(-1)
        by_vertex = np.argsort(corners, kind="stable")
        self._face_start = np.searchsorted(corners[by_vertex], np.arange(len(weights) + 1)).astype(np.int64)
        self._vertex_faces = (by_vertex // 3).astype(np.int64)

    def collide(self, pose, joints: np.ndarray, table) -> TableCollision:
        """Collision of the posed body with ``table`` in every frame.

        Args:
            pose: ``body.Pose`` with leading dim (T,) of the shaped body's model.
            joints: (T, J, 3) the same frames' joints (the forward the caller already has), metres.
            table: an ``objects.Table`` (a solid box from the ground to its top).
        """
        fcl = self._fcl
        joints = np.asarray(joints, dtype=np.float64)
        frames = len(joints)
        transform = table.transform()
        rotation, centre = transform[:3, :3], transform[:3, 3]
        half = np.asarray(table.half_extents(), dtype=np.float64)
        joint_distance = _box_signed_distance((joints - centre) @ rotation, half)  # (T, J)
        near_joints = joint_distance < self.joint_reach[None]
        candidates = np.flatnonzero(near_joints.any(axis=1))
        in_collision = np.zeros(frames, dtype=bool)
        depth = np.zeros(frames)
        if not len(candidates):
            return self._result(in_collision, depth, 0)
        box = fcl.CollisionObject(fcl.Box(*(2 * half)), fcl.Transform(rotation, centre))
        to_local = np.c_[rotation.T, -rotation.T @ centre]
        topology = (self._faces, self._face_start, self._vertex_faces, self.edge_length, to_local, half)
        # Per candidate frame: the deepest posed vertex (negative inside: in collision, that
        # deep), and in frames with none inside, the triangles near the box that meet it.
        if self._compiled:
            with torch.no_grad():
                chosen = pose[torch.as_tensor(candidates)]
                rotations = chosen.rotation_matrices().double().cpu().numpy()  # (C, S, 3, 3)
            if rotations.shape[1] != self._slots:
                raise ValueError(f"pose has {rotations.shape[1]} rotations per frame, the collider's body model {self._slots}")
            root = chosen.transl.double().cpu().numpy() + self._root_head
            transforms = _core.bone_transforms(np.ascontiguousarray(rotations), *self._tree, np.ascontiguousarray(root))  # (C, N, 3, 4)
            deepest, triangle_frame, triangles = _core.skinned_box_contacts(
                self._rest, self._weight_start, self._weight_bone, self._weight, transforms,
                np.ascontiguousarray(joint_distance[candidates]), self.nearest_joint, self.vertex_reach, *self._patches, *topology,
            )
            # (triangle_frame ascends: one slice of triangles per frame that fcl must judge)
            frames_to_judge, first = np.unique(triangle_frame, return_index=True)
            crossing = np.split(triangles, first[1:]) if len(first) else []
        else:
            deepest = np.full(len(candidates), np.inf)
            frames_to_judge, crossing = [], []
            # Consecutive frames with the same joints near the table pose the same vertices together.
            breaks = np.flatnonzero((np.diff(candidates) != 1) | (near_joints[candidates[1:]] != near_joints[candidates[:-1]]).any(axis=1)) + 1
            position = 0
            for group in np.split(candidates, breaks):
                vertex_ids = np.flatnonzero(near_joints[group[0]][self.nearest_joint])
                with torch.no_grad():
                    posed = self.shaped_body.mesh_vertices(pose[torch.as_tensor(group)], torch.as_tensor(vertex_ids)).vertices
                posed = posed.double().cpu().numpy().reshape(len(group), len(vertex_ids), 3)
                for vertices in posed:
                    deepest[position], frame_triangles = _core.posed_box_contacts(vertex_ids, np.ascontiguousarray(vertices), *topology)
                    if len(frame_triangles):
                        frames_to_judge.append(position)
                        crossing.append(frame_triangles)
                    position += 1
        inside = deepest < 0
        in_collision[candidates[inside]] = True
        depth[candidates[inside]] = -deepest[inside]
        # No vertex inside: only a box edge through a triangle can still collide. fcl decides.
        for position, frame_triangles in zip(frames_to_judge, crossing):
            frame_depth = self._fcl_depth(frame_triangles, box)
            if frame_depth is not None:
                in_collision[candidates[position]], depth[candidates[position]] = True, frame_depth
        return self._result(in_collision, depth, len(candidates))

    @staticmethod
    def _result(in_collision: np.ndarray, depth: np.ndarray, frames_posed: int) -> TableCollision:
        frames = len(in_collision)
        return TableCollision(
            in_collision=in_collision,
            depth_m=depth,
            share=float(in_collision.mean()),
            max_depth_cm=float(depth.max() * 100.0) if frames else 0.0,
            frames_posed=int(frames_posed),
        )

    def _fcl_depth(self, triangles: np.ndarray, box) -> float | None:
        """fcl's verdict on the triangles (K, 3, 3) world corners, m, of one frame that the core
        found meeting the box with no posed vertex inside: the contact depth (m) where a box
        edge crosses one, else None. ``box``: the table's ``fcl.CollisionObject``."""
        fcl = self._fcl
        mesh = fcl.BVHModel()
        mesh.beginModel(3 * len(triangles), len(triangles))
        mesh.addSubModel(triangles.reshape(-1, 3), np.arange(3 * len(triangles), dtype=np.int32).reshape(-1, 3))
        mesh.endModel()
        result = fcl.CollisionResult()
        if not fcl.collide(fcl.CollisionObject(mesh, fcl.Transform()), box, self._request, result):
            return None
        return max(min(abs(c.penetration_depth), REACH_MARGIN_M) for c in result.contacts)
