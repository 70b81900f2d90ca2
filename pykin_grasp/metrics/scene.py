"""The body against the scene: does the whole body mesh cut into the furniture, and how deep.

The paper measures only the hand against the object; a walk-and-reach can still push the shins
into a table's legs, the thighs into its top's edge or sweep an arm through a shelf. Per frame,
the posed body mesh is tested against every solid box of the furniture (``Table.solids``: a
table's top and legs, a counter's block, a shelf's board): the deepest penetration over all
solids, and the column a motion reports: the share of frames with some body part deeper than
``COLLISION_DEPTH_M`` (5 mm) in a solid, and the worst depth (python-fcl, a BVH model of the
body triangles near a solid against an ``fcl.Box`` at its pose, decides the frames that no vertex
settles).

Posing the full mesh (13.7k vertices for Anny) every frame costs ten times the rest of the
metric suite, so only what can touch a solid is posed: a frame is looked at only if some joint
is within reach of a solid (each joint's reach = the farthest rest vertex that has it as its
nearest joint, plus a margin), and then only the vertices of the joints within reach. The bones
of those frames are posed once (``_core.bone_transforms``), and per solid one call of the
compiled core (``_core.skinned_box_contacts``) skins, frame by frame, the vertices within reach
from their few non-zero weights and measures them against the box, skipping the patches of 32
vertices whose bound (a rest ball carried by each of the patch's bones) rules out coming within
a triangle's size of the box. A posed vertex inside the box settles the frame for that solid (in
collision, that deep); otherwise fcl decides on the triangles near the box that a separating-axis
test in the core finds meeting it (a box edge can cross a triangle whose corners are all outside).
Models whose rest mesh changes with the pose (SMPL-X's correctives) are posed by the body model
instead, frame group by frame group, and measured by ``_core.posed_box_contacts``.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np
import torch

from pykin_grasp import _core
from pykin_grasp.body.patches import compiled_bone_tree, patch_groups, patch_spheres

__all__ = ["COLLISION_DEPTH_M", "TableCollision", "TableCollider"]

# A frame is in collision when some body part is deeper than this (m) in a solid: below it, the
# skin's contact with a surface it rests on (a hand on the top) rather than a body in the furniture.
COLLISION_DEPTH_M = 0.005
# Skinning moves a vertex a little relative to its nearest joint; this margin (m) covers that and
# the triangles' edge length, so that a triangle crossing the box always has all its vertices posed.
REACH_MARGIN_M = 0.06
_NEAREST_JOINT: "weakref.WeakKeyDictionary[object, np.ndarray]" = weakref.WeakKeyDictionary()
_PATCH_GROUPS: "weakref.WeakKeyDictionary[object, tuple]" = weakref.WeakKeyDictionary()


@dataclass(frozen=True)
class TableCollision:
    """Body-furniture collision of one motion (every solid of the table).

    in_collision: (T,) bool, some body part is deeper than ``threshold_m`` in a solid that frame.
    depth_m: (T,) penetration depth per frame, metres (0 where clear): the deepest body vertex
        inside any solid, or fcl's contact depth where a solid's edge crosses a triangle with no
        vertex inside.
    deepest_solid: (T,) int64 index into ``table.solids()`` of the solid that depth is in (-1: clear).
    share: fraction of frames in collision (deeper than ``threshold_m``), in [0, 1].
    max_depth_cm: the worst depth over the motion, cm (0 if never inside a solid).
    frames_posed: frames whose mesh had to be posed (the rest were clear by their joints).
    threshold_m: the depth (m) beyond which a frame counts as in collision (``COLLISION_DEPTH_M``).
    """

    in_collision: np.ndarray
    depth_m: np.ndarray
    deepest_solid: np.ndarray
    share: float
    max_depth_cm: float
    frames_posed: int
    threshold_m: float = COLLISION_DEPTH_M


def _box_signed_distance(points: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Signed distance (negative inside) of points (..., 3) in the box's frame to the box."""
    excess = np.abs(points) - half
    outside = np.linalg.norm(np.maximum(excess, 0.0), axis=-1)
    return outside + np.minimum(excess.max(axis=-1), 0.0)


class TableCollider:
    """Tests one character's posed body against furniture; build once per character (shape).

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
                groups = patch_groups(rest_vertices, self.nearest_joint, weights)
                _PATCH_GROUPS[model] = groups
            start, vertex, bone_start, bone = groups
            self._patches = (start, vertex, patch_spheres(rest_vertices, start, vertex), bone_start, bone)
        # The bone tree for the compiled forward kinematics (``_core.bone_transforms``).
        self._slots = model.slot_count  # the pose's rotations (slot_of_bone = slot_count: none)
        self._tree, self._root_head = compiled_bone_tree(shaped_body)
        # The faces around each vertex (compressed rows), to find the triangles near the box.
        corners = self.faces.reshape(-1)
        by_vertex = np.argsort(corners, kind="stable")
        self._face_start = np.searchsorted(corners[by_vertex], np.arange(len(weights) + 1)).astype(np.int64)
        self._vertex_faces = (by_vertex // 3).astype(np.int64)

    def collide(self, pose, joints: np.ndarray, table) -> TableCollision:
        """Collision of the posed body with every solid of ``table`` (``Table.solids``) in every frame.

        Args:
            pose: ``body.Pose`` with leading dim (T,) of the shaped body's model.
            joints: (T, J, 3) the same frames' joints (the forward the caller already has), metres.
            table: an ``objects.Table`` (its solid boxes: a table's top and legs, a counter's block,
                a shelf's board), on the ground at z = 0.

        Returns:
            ``TableCollision``: per frame the deepest penetration into any solid and which solid.
        """
        if not hasattr(table, "solids"):
            raise TypeError(f"table must be an objects.Table (with solids()), got {type(table).__name__}")
        joints = np.asarray(joints, dtype=np.float64)
        if joints.ndim != 3 or joints.shape[2] != 3 or joints.shape[1] != len(self.joint_reach):
            raise ValueError(f"joints must be (T, {len(self.joint_reach)}, 3), got shape {joints.shape}")
        frames = len(joints)
        depth = np.zeros(frames)
        deepest_solid = np.full(frames, -1, dtype=np.int64)
        # Per solid: its frame, the joints' signed distances to it and the frames whose joints reach it.
        solids = []
        for box in table.solids():
            rotation = box.transform()[:3, :3]
            centre = np.asarray(box.center, dtype=np.float64)
            half = np.asarray(box.half, dtype=np.float64)
            joint_distance = _box_signed_distance((joints - centre) @ rotation, half)  # (T, J)
            near_joints = joint_distance < self.joint_reach[None]
            solids.append((rotation, centre, half, joint_distance, near_joints, np.flatnonzero(near_joints.any(axis=1))))
        candidates = np.unique(np.concatenate([solid[5] for solid in solids]))
        if not len(candidates):
            return self._result(depth, deepest_solid, 0)
        # Per solid and candidate frame: the deepest posed vertex (negative inside: that deep), and
        # in frames with none inside that solid, the triangles near it that fcl must judge.
        if self._compiled:
            contacts = self._compiled_contacts(pose, candidates, solids)
        else:
            contacts = self._dense_contacts(pose, candidates, solids)
        judge = []
        for index, ((rotation, centre, half, *_), (frames_of_solid, deepest, triangle_frames, crossing)) in enumerate(zip(solids, contacts)):
            inside = deepest < 0
            deeper = inside & (-deepest > depth[frames_of_solid])
            depth[frames_of_solid[deeper]] = -deepest[deeper]
            deepest_solid[frames_of_solid[deeper]] = index
            judge += [(index, rotation, centre, half, frame, triangles) for frame, triangles in zip(triangle_frames, crossing)]
        # No vertex inside a solid: only its edge through a triangle can still collide. fcl decides,
        # where the frame is not already deeper in another solid than fcl's depth can be (capped at
        # REACH_MARGIN_M by ``_fcl_depth``).
        fcl = self._fcl
        boxes = {}
        for index, rotation, centre, half, frame, triangles in judge:
            if depth[frame] >= REACH_MARGIN_M:
                continue
            if index not in boxes:
                boxes[index] = fcl.CollisionObject(fcl.Box(*(2 * half)), fcl.Transform(rotation, centre))
            frame_depth = self._fcl_depth(triangles, boxes[index])
            if frame_depth is not None and frame_depth > depth[frame]:
                depth[frame], deepest_solid[frame] = frame_depth, index
        return self._result(depth, deepest_solid, len(candidates))

    def _topology(self, rotation: np.ndarray, centre: np.ndarray, half: np.ndarray) -> tuple:
        """The body's faces and one box's frame, as the compiled core's box queries take them."""
        to_local = np.ascontiguousarray(np.c_[rotation.T, -rotation.T @ centre])
        return (self._faces, self._face_start, self._vertex_faces, self.edge_length, to_local, half)

    def _compiled_contacts(self, pose, candidates: np.ndarray, solids: list) -> list:
        """Per solid (frames (C_s,) world frame indices, deepest (C_s,), triangle frames (K_s,)
        world frame indices, triangles [(k, 3, 3)] per such frame): the candidate frames' bones
        posed once (``_core.bone_transforms``), each solid's frames skinned and measured by
        ``_core.skinned_box_contacts``."""
        with torch.no_grad():
            chosen = pose[torch.as_tensor(candidates)]
            rotations = chosen.rotation_matrices().double().cpu().numpy()  # (C, S, 3, 3)
        if rotations.shape[1] != self._slots:
            raise ValueError(f"pose has {rotations.shape[1]} rotations per frame, the collider's body model {self._slots}")
        root = chosen.transl.double().cpu().numpy() + self._root_head
        transforms = _core.bone_transforms(np.ascontiguousarray(rotations), *self._tree, np.ascontiguousarray(root))  # (C, N, 3, 4)
        contacts = []
        for rotation, centre, half, joint_distance, _, frames_of_solid in solids:
            if not len(frames_of_solid):
                contacts.append((frames_of_solid, np.zeros(0), np.zeros(0, dtype=np.int64), []))
                continue
            rows = np.searchsorted(candidates, frames_of_solid)
            solid_transforms = transforms if len(rows) == len(candidates) else np.ascontiguousarray(transforms[rows])
            deepest, triangle_frame, triangles = _core.skinned_box_contacts(
                self._rest, self._weight_start, self._weight_bone, self._weight, solid_transforms,
                np.ascontiguousarray(joint_distance[frames_of_solid]), self.nearest_joint, self.vertex_reach, *self._patches,
                *self._topology(rotation, centre, half),
            )  # fmt: skip
            # (triangle_frame ascends: one slice of triangles per frame that fcl must judge)
            judged, first = np.unique(triangle_frame, return_index=True)
            contacts.append((frames_of_solid, deepest, frames_of_solid[judged], np.split(triangles, first[1:]) if len(first) else []))
        return contacts

    def _dense_contacts(self, pose, candidates: np.ndarray, solids: list) -> list:
        """As ``_compiled_contacts`` for models whose rest mesh changes with the pose: the vertices
        of the joints near any solid posed by the body model, consecutive frames with the same
        joints near together, and each solid measured by ``_core.posed_box_contacts``."""
        near_any = np.zeros((len(candidates), len(self.joint_reach)), dtype=bool)
        for *_, near_joints, _ in solids:
            near_any |= near_joints[candidates]
        found = [([], [], [], []) for _ in solids]  # per solid: frames, deepest, triangle frames, triangles
        breaks = np.flatnonzero((np.diff(candidates) != 1) | (near_any[1:] != near_any[:-1]).any(axis=1)) + 1
        for group, near in zip(np.split(candidates, breaks), np.split(near_any, breaks)):
            vertex_ids = np.flatnonzero(near[0][self.nearest_joint])
            with torch.no_grad():
                posed = self.shaped_body.mesh_vertices(pose[torch.as_tensor(group)], torch.as_tensor(vertex_ids)).vertices
            posed = posed.double().cpu().numpy().reshape(len(group), len(vertex_ids), 3)
            for (rotation, centre, half, _, near_joints, _), (frames, deepest, judged, crossing) in zip(solids, found):
                topology = self._topology(rotation, centre, half)
                for frame, vertices in zip(group, posed):
                    if not near_joints[frame].any():
                        continue
                    frame_deepest, triangles = _core.posed_box_contacts(vertex_ids, np.ascontiguousarray(vertices), *topology)
                    frames.append(frame)
                    deepest.append(frame_deepest)
                    if len(triangles):
                        judged.append(frame)
                        crossing.append(triangles)
        return [(np.asarray(f, dtype=np.int64), np.asarray(d, dtype=np.float64), np.asarray(j, dtype=np.int64), c) for f, d, j, c in found]

    @staticmethod
    def _result(depth: np.ndarray, deepest_solid: np.ndarray, frames_posed: int) -> TableCollision:
        frames = len(depth)
        in_collision = depth > COLLISION_DEPTH_M
        return TableCollision(
            in_collision=in_collision,
            depth_m=depth,
            deepest_solid=deepest_solid,
            share=float(in_collision.mean()) if frames else 0.0,
            max_depth_cm=float(depth.max() * 100.0) if frames else 0.0,
            frames_posed=int(frames_posed),
            threshold_m=COLLISION_DEPTH_M,
        )

    def _fcl_depth(self, triangles: np.ndarray, box) -> float | None:
        """fcl's verdict on the triangles (K, 3, 3) world corners, m, of one frame that the core
        found meeting the box with no posed vertex inside: the contact depth (m) where a box
        edge crosses one, else None. ``box``: one solid's ``fcl.CollisionObject``."""
        fcl = self._fcl
        mesh = fcl.BVHModel()
        mesh.beginModel(3 * len(triangles), len(triangles))
        mesh.addSubModel(triangles.reshape(-1, 3), np.arange(3 * len(triangles), dtype=np.int32).reshape(-1, 3))
        mesh.endModel()
        result = fcl.CollisionResult()
        if not fcl.collide(fcl.CollisionObject(mesh, fcl.Transform()), box, self._request, result):
            return None
        return max(min(abs(c.penetration_depth), REACH_MARGIN_M) for c in result.contacts)
