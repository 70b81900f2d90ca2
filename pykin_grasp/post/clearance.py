"""Scene clearance ("clear", between p2 and p3): the body moved out of the furniture's solids.

Per frame, the body-mesh vertices that can reach a solid (their nearest joint within their rest
distance to it, plus a margin, of the box) are posed by linear blend skinning of the compiled
core's bone transforms (``_core.bone_transforms``) and measured against every box of
``motion.table.solids()``. Where a vertex is deeper than ``tolerance_m``, what must move moves,
chosen by the part that is in:

- the pelvis, the legs and the lower back: the root, horizontally, out through the face of the
  solid that the pelvis is beside; the legs are re-solved by two-bone IK so that planted feet
  stay on the pins p2 put them on, and a swinging foot follows the root, its share faded to
  none towards the plants around its swing (no new foot pops);
- the chest, the neck, the head and the collars: the spine leaned back, one turn at spine1
  about the horizontal axis across the push;
- an arm (the free left one; the right one only where it is in a solid): its wrist moved out
  through the nearest face by ``body.solve_limb`` on shoulder-elbow-wrist, the move scaled by
  the lever from the shoulder.

Each correction's need per frame is spread over the neighbouring frames (a running maximum, then
a triangular mean over half that window, so that it is smooth and never below the need) and
faded to none at the last frame (the grasp is kept exactly) and at the first (the given start,
unless it is itself in a solid). The corrections are made afresh from the input every round and
the frames they changed measured again, for a few rounds at most.

Penetration depth is minus the signed distance (negative inside), as everywhere.
"""

from __future__ import annotations

import time
import weakref
from dataclasses import dataclass

import numpy as np
import torch

from pykin_grasp import _core, rotations
from pykin_grasp.body.limb import bend_poles, hinge_plane_normals, solve_limb, subtree, world_rotations
from pykin_grasp.body.model import ROLES
from pykin_grasp.body.patches import compiled_bone_tree, patch_groups, patch_spheres
from pykin_grasp.motion import Motion
from pykin_grasp.post._common import PARENTS, ROTATION_COUNT, check_motion, local_rotations, shaped_body, slot_columns
from pykin_grasp.post.feet import LEG_CHAINS, label_foot_contacts, mirror_leg_solutions

__all__ = ["ClearanceReport", "clear_scene", "clear_scene_with_report", "scene_depths"]

_ROLE = {name: index for index, name in enumerate(ROLES)}
PELVIS, SPINE1 = _ROLE["pelvis"], _ROLE["spine1"]
ARM_CHAINS = tuple(tuple(_ROLE[f"{side}_{part}"] for part in ("shoulder", "elbow", "wrist")) for side in ("left", "right"))
# The parts a penetrating vertex is charged to (by its nearest joint at rest): what moves for it.
LOWER, UPPER, LEFT_ARM, RIGHT_ARM = range(4)
_UPPER_ROLES = ("spine2", "spine3", "neck", "head", "left_collar", "right_collar")
# A vertex this close (m, at rest) to a shoulder joint cannot be moved by its arm's IK (the
# shoulder stays where it is): the spine carries it.
_SHOULDER_RADIUS_M = 0.12
# Skinning moves a vertex a little relative to its nearest joint; this margin (m) covers it, so
# that every vertex that can be in a solid is posed.
REACH_MARGIN_M = 0.06
# Limits of the corrections: beyond them the motion is not one a clean-up should make.
_MAX_ROOT_SHIFT_M, _MAX_LEAN_RAD, _MAX_WRIST_SHIFT_M, _MAX_DROP_M = 0.6, 0.6, 0.4, 0.25
# An arm leaves a solid upwards unless another face needs this much (m) less: a free hand goes
# onto a table's top rather than under it.
_FACE_BIAS_M = np.array([0.005, 0.005, 0.0, 0.005, 0.005, 0.005])


@dataclass(frozen=True)
class ClearanceReport:
    """What the clearance stage did.

    frames_in_solids: frames with a body vertex deeper than the tolerance in a solid, before.
    frames_left_in_solids: the same after (frames it could not clear: a planted foot, the last
        frame, or a correction at its limit).
    max_depth_before_m, max_depth_after_m: the deepest body vertex in any solid, m (0 if none).
    max_root_shift_m: largest horizontal move of the root, m. max_lean_rad: largest spine lean.
    max_wrist_shift_m: largest wrist move asked of either arm's IK, m.
    unreached_frames: frames where a planted foot's leg could not reach its pin after the move.
    rounds: measure-and-correct rounds run. seconds: wall time of the stage.
    """

    frames_in_solids: int
    frames_left_in_solids: int
    max_depth_before_m: float
    max_depth_after_m: float
    max_root_shift_m: float
    max_lean_rad: float
    max_wrist_shift_m: float
    unreached_frames: int
    rounds: int
    seconds: float


def _box_frames(boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(centres (S, 3), half sizes (S, 3), rotations (S, 3, 3) box-local -> world) of (S, 7) rows."""
    cos, sin = np.cos(boxes[:, 6]), np.sin(boxes[:, 6])
    turn = np.zeros((len(boxes), 3, 3))
    turn[:, 0, 0], turn[:, 0, 1], turn[:, 1, 0], turn[:, 1, 1], turn[:, 2, 2] = cos, -sin, sin, cos, 1.0
    return boxes[:, :3], boxes[:, 3:6], turn


def _in_boxes(points: np.ndarray, centres: np.ndarray, turn: np.ndarray) -> np.ndarray:
    """(..., S, 3) ``points`` (..., 3) in each box's frame."""
    return ((points[..., None, :] - centres)[..., None, :] @ turn)[..., 0, :]


def _box_distances(local: np.ndarray, half: np.ndarray) -> np.ndarray:
    """(..., S) signed distances (m, negative inside) of box-frame points (..., S, 3) to each box."""
    excess = np.abs(local) - half
    return np.linalg.norm(np.maximum(excess, 0.0), axis=-1) + np.minimum(excess.max(axis=-1), 0.0)


class _Skin:
    """One character's mesh, posed a few vertices and frames at a time; built once per shape.

    The deepest vertex of each frame in a box comes from the compiled core
    (``_core.skinned_box_contacts``: the vertices within reach of the box skinned from their few
    weights, patches of them skipped whose bound keeps them away); only the frames it finds in
    a box are then skinned here, vertex by vertex, to say which parts are in and how far.
    Models whose rest mesh changes with the pose (SMPL-X's correctives) are posed by the body
    model instead.
    """

    def __init__(self, shaped) -> None:
        model = shaped.model
        self.shaped = shaped
        with torch.no_grad():
            rest = shaped.rest_vertices()[0].double().cpu().numpy()
            rest_joints = shaped.forward(model.rest_pose()).joints.double().cpu().numpy().reshape(-1, 3)
        nearest = torch.cdist(torch.from_numpy(rest), torch.from_numpy(rest_joints)).argmin(dim=1).numpy()
        self.rest = np.ascontiguousarray(rest)
        self.nearest = np.ascontiguousarray(nearest, dtype=np.int64)
        distance = np.linalg.norm(rest - rest_joints[nearest], axis=1)
        self.vertex_reach = distance + REACH_MARGIN_M  # (V,)
        self.joint_reach = np.zeros(len(rest_joints))
        np.maximum.at(self.joint_reach, nearest, self.vertex_reach)
        group = np.full(len(rest), LOWER)
        group[np.isin(nearest, [_ROLE[r] for r in _UPPER_ROLES])] = UPPER
        for arm, chain in ((LEFT_ARM, ARM_CHAINS[0]), (RIGHT_ARM, ARM_CHAINS[1])):
            in_arm = np.isin(nearest, subtree(chain[0], PARENTS))
            near_shoulder = np.linalg.norm(rest - rest_joints[chain[0]], axis=1) < _SHOULDER_RADIUS_M
            group[in_arm] = arm
            group[in_arm & near_shoulder] = UPPER
        self.group = group
        weights = model.vertex_bone_weights.double().cpu().numpy()  # (V, N)
        self.weights = weights
        self.weights32 = weights.astype(np.float32)
        self.rest32 = rest.astype(np.float32)
        # the compiled path: weights as compressed rows, convex (the patches' bound rests on it)
        self.compiled = not model.has_pose_correctives and bool((weights >= 0).all() and np.abs(weights.sum(axis=1) - 1.0).max() <= 1e-5)
        vertex, bone = np.nonzero(weights)
        self._weights = (
            np.searchsorted(vertex, np.arange(len(weights) + 1)).astype(np.int64),
            bone.astype(np.int64),
            np.ascontiguousarray(weights[vertex, bone]),
        )
        if self.compiled:
            start, members, bone_start, bones = patch_groups(rest, self.nearest, weights)
            self._patches = (start, members, patch_spheres(rest, start, members), bone_start, bones)
        # no triangles: the core's search for triangles that cross a box with no vertex inside
        # serves the collision metric's fcl verdict; the stage needs only the vertices inside
        # (and with no triangle size to allow for, the core skips more patches)
        self._faces = (np.zeros((0, 3), dtype=np.int64), np.zeros(len(weights) + 1, dtype=np.int64), np.zeros(0, dtype=np.int64))
        self._edge_length = np.zeros(0)
        self._tree, self._root_head = compiled_bone_tree(shaped)

    def transforms(self, transl: np.ndarray, local: np.ndarray) -> np.ndarray:
        """(F, N, 3, 4) every bone's skinning transform of frames given as transl (F, 3) and local
        rotations (F, R, 3, 3)."""
        return _core.bone_transforms(np.ascontiguousarray(local), *self._tree, np.ascontiguousarray(transl + self._root_head))

    def deepest(self, transforms: np.ndarray, joint_distance: np.ndarray, box_to_local: np.ndarray, half: np.ndarray) -> np.ndarray:
        """(F,) the deepest signed distance (m, negative inside; +inf where no vertex is within
        reach) of the posed mesh to one box, per frame (compiled path only).

        joint_distance: (F, J) the joints' signed distances to the box; box_to_local: (3, 4)."""
        deepest, _, _ = _core.skinned_box_contacts(
            self.rest, *self._weights, transforms, np.ascontiguousarray(joint_distance), self.nearest, self.vertex_reach,
            *self._patches, *self._faces, self._edge_length, np.ascontiguousarray(box_to_local), np.ascontiguousarray(half),
        )  # fmt: skip
        return deepest

    def vertices(self, transforms: np.ndarray, ids: np.ndarray) -> np.ndarray:
        """(F, K, 3) float64 posed vertices ``ids`` (K,) of frames given by their bone transforms
        (F, N, 3, 4), m."""
        weights = self.weights32[ids]
        bones = np.flatnonzero(weights.any(axis=0))
        frames = len(transforms)
        # the blended transform of every (vertex, frame): one product over the bones that carry
        # them, in float32 (a micrometre at the body's few metres from the origin)
        stacked = np.swapaxes(transforms[:, bones].reshape(frames, len(bones), 12), 0, 1).reshape(len(bones), -1).astype(np.float32)
        blended = (weights[:, bones] @ stacked).reshape(len(ids), frames, 3, 4)
        rest = self.rest32[ids]
        posed = blended[..., 3] + blended[..., 0] * rest[:, None, 0:1] + blended[..., 1] * rest[:, None, 1:2] + blended[..., 2] * rest[:, None, 2:3]
        return np.swapaxes(posed, 0, 1).astype(np.float64)

    def posed(self, transl: np.ndarray, local: np.ndarray, ids: np.ndarray) -> np.ndarray:
        """(F, K, 3) posed vertices ``ids`` by the body model's own forward (models with pose
        correctives), m."""
        from pykin_grasp.body import Pose

        model = self.shaped.model
        with torch.no_grad():
            pose = Pose.from_matrices(torch.from_numpy(transl).to(model.dtype), torch.from_numpy(local).to(model.dtype), len(model.body_joints) - 1)
            return self.shaped.mesh_vertices(pose, torch.as_tensor(ids)).vertices.double().cpu().numpy()


_SKINS: "weakref.WeakKeyDictionary[object, _Skin]" = weakref.WeakKeyDictionary()


def _skin_of(shaped) -> _Skin:
    skin = _SKINS.get(shaped)
    if skin is None:
        skin = _SKINS[shaped] = _Skin(shaped)
    return skin


@dataclass
class _Contacts:
    """The vertices deeper than the tolerance in a solid: frame (M,), vertex (M,), solid (M,)
    indices, their box-frame positions local (M, 3) and world positions (M, 3); per (frame,
    solid, part, box axis) line_low and line_high (T, S, 4, 3): the lowest and highest box-frame
    coordinate along that axis of the part's other vertices in line with the box along it (within
    its extent on the two other axes: what a move of the part along the axis sweeps through),
    +inf / -inf where none; and the deepest depth per queried frame, depth (F,) (0 where clear), m."""

    frame: np.ndarray
    vertex: np.ndarray
    solid: np.ndarray
    local: np.ndarray
    world: np.ndarray
    line_low: np.ndarray
    line_high: np.ndarray
    depth: np.ndarray


def _measure(skin: _Skin, boxes, transl, local, joints, frames: np.ndarray, tolerance: float, detail: bool = True) -> _Contacts:
    """The vertices deeper than ``tolerance`` in a solid, in ``frames`` of the pose.

    Only the frames with a joint within reach of a solid are posed; per solid, the compiled core
    finds each frame's deepest vertex, and only the frames with one inside are skinned here in
    full (their vertices within reach of that solid) to find every vertex that is in (with
    ``detail``; without, only the depths).
    """
    centres, half, turn = boxes
    depth = np.zeros(len(frames))
    parts = []
    line_low = np.full((len(joints), len(centres), 4, 3), np.inf)
    line_high = np.full((len(joints), len(centres), 4, 3), -np.inf)
    joint_distance = _box_distances(_in_boxes(joints[frames], centres, turn), half)  # (F, J, S)
    near = (joint_distance < skin.joint_reach[None, :, None]).any(axis=1)  # (F, S)
    frames_near = np.flatnonzero(near.any(axis=1))
    if len(frames_near):
        chosen = frames[frames_near]
        transforms = skin.transforms(transl[chosen], local[chosen]) if skin.compiled else None
        for solid in range(len(centres)):
            rows = np.flatnonzero(near[frames_near, solid])
            if not len(rows):
                continue
            distance = np.ascontiguousarray(joint_distance[frames_near[rows], :, solid])  # (F', J)
            if skin.compiled:
                box_to_local = np.c_[turn[solid].T, -turn[solid].T @ centres[solid]]
                deepest = skin.deepest(np.ascontiguousarray(transforms[rows]), distance, box_to_local, half[solid])
                inside = deepest < -tolerance
                depth[frames_near[rows]] = np.maximum(depth[frames_near[rows]], np.maximum(-deepest, 0.0))
                rows, distance = rows[inside], distance[inside]
                if not len(rows):
                    continue
            if not detail and skin.compiled:
                continue
            ids = np.flatnonzero((distance.min(axis=0)[skin.nearest] < skin.vertex_reach))
            if skin.compiled:
                posed = skin.vertices(transforms[rows], ids)
            else:
                posed = skin.posed(transl[chosen[rows]], local[chosen[rows]], ids)
            in_box = np.einsum("fkj,ji->fki", posed - centres[solid], turn[solid])  # (F', K, 3)
            # inside: the depth to the nearest face (no norm needed: only the inside matters)
            inner = (half[solid] - np.abs(in_box)).min(axis=-1)  # (F', K)
            if not skin.compiled:
                depth[frames_near[rows]] = np.maximum(depth[frames_near[rows]], np.maximum(inner.max(axis=1), 0.0))
            inside = inner > tolerance
            at = frames[frames_near[rows]]
            # the vertices a move of their part could sweep through the box: of a part with a
            # vertex inside in that frame, in line with the box along one of its axes and within
            # the largest correction of it; only their extremes along that axis matter
            group = skin.group[ids]
            for part in np.unique(group[inside.any(axis=0)]):
                columns = np.flatnonzero(group == part)
                frame_in = inside[:, columns].any(axis=1)
                part_box = in_box[frame_in][:, columns]  # (F'', K', 3)
                beyond = np.abs(part_box) - half[solid]
                near_line = (beyond.max(axis=-1) < _MAX_WRIST_SHIFT_M) & ~inside[frame_in][:, columns]
                for axis in range(3):
                    mask = near_line & (beyond[..., [j for j in range(3) if j != axis]] < 0).all(axis=-1)
                    line_low[at[frame_in], solid, part, axis] = np.where(mask, part_box[..., axis], np.inf).min(axis=1)
                    line_high[at[frame_in], solid, part, axis] = np.where(mask, part_box[..., axis], -np.inf).max(axis=1)
            f, k = np.nonzero(inside)
            parts.append((at[f], ids[k], np.full(len(f), solid), in_box[f, k], posed[f, k]))
    if not parts:
        none = np.zeros(0, dtype=np.int64)
        return _Contacts(none, none, none, np.zeros((0, 3)), np.zeros((0, 3)), line_low, line_high, depth)
    return _Contacts(*(np.concatenate(values) for values in zip(*parts)), line_low, line_high, depth)


def _spread(need: np.ndarray, radius: int, fade: int, keep_first: bool) -> np.ndarray:
    """Per-frame corrections (T, C) that cover ``need`` (T, C) smoothly: each component's
    positive and negative parts through a running maximum over ±2 ``radius`` frames, then a
    triangular mean over ±2 ``radius`` (two box means of ±radius: never below the need where
    its sign holds), faded to zero over ``fade`` frames at the last frame (and the first, with
    ``keep_first``)."""
    T = len(need)
    out = np.zeros_like(need)
    index = np.arange(T)
    wide = np.clip(index[:, None] + np.arange(-2 * radius, 2 * radius + 1)[None], 0, T - 1)
    for sign in (1.0, -1.0):
        part = np.maximum(sign * need, 0.0)
        if not part.any():
            continue
        value = part[wide].max(axis=1)
        for _ in range(2):
            padded = np.concatenate([np.repeat(value[:1], radius, 0), value, np.repeat(value[-1:], radius, 0)])
            cumulative = np.concatenate([np.zeros((1,) + value.shape[1:]), np.cumsum(padded, axis=0)])
            value = (cumulative[2 * radius + 1 :] - cumulative[: -2 * radius - 1]) / (2 * radius + 1)
        out += sign * value
    weight = _smoothstep((T - 1 - index) / max(fade, 1))
    if keep_first:
        weight = weight * _smoothstep(index / max(fade, 1))
    return out * weight.reshape((T,) + (1,) * (need.ndim - 1))


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _swing_shares(contact: np.ndarray, ramp: int) -> np.ndarray:
    """(T, 2) how much of the root's move each foot follows: 0 on its plants, up to 1 ``ramp``
    frames into a swing (1 everywhere for a foot that never plants)."""
    T = len(contact)
    shares = np.ones((T, 2))
    for foot in range(2):
        planted = np.flatnonzero(contact[:, foot])
        if len(planted):
            gap = np.abs(np.arange(T)[:, None] - planted[None]).min(axis=1)
            shares[:, foot] = _smoothstep(gap / ramp)
    return shares


@dataclass
class _Pose:
    """A pose of every frame: transl (T, 3), local (T, R, 3, 3), joints (T, J, 3), float64."""

    transl: np.ndarray
    local: np.ndarray
    joints: np.ndarray


def _leg_solve(local, chain, targets, world, joints) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The hip-knee-foot chain (ankle fixed) solved in the knee-ankle-foot plane onto ``targets``,
    the one of the two mirror solutions whose knee lands nearest where it was (the move is small,
    so that is the continuous one). -> (local (N, R, 3, 3), joints (N, J, 3), reached (N,))."""
    hip, knee, ankle, foot = chain
    count = len(targets)
    axis = hinge_plane_normals(joints[:, knee], joints[:, ankle], joints[:, foot])
    both = mirror_leg_solutions(local, chain, targets, world, joints, axis)
    twice = lambda a: np.concatenate([a, a])  # noqa: E731
    knee_move = np.linalg.norm(both.mid - twice(joints[:, knee]), axis=-1).reshape(2, count)
    pick = np.where(knee_move[0] <= knee_move[1], np.arange(count), count + np.arange(count))
    moved = both.moved_joints(twice(joints), PARENTS)
    return both.local[pick], moved[pick], both.reached[pick]


def _synthesize(base: _Pose, base_world, shift, lean, wrist, shares, radius: int, fade: int, keep_first: bool) -> tuple[_Pose, int]:
    """The input pose with the corrections made: the root moved by ``shift`` (T, 2) (and lowered
    where a planted leg could not reach its pin from the moved hip: the knees bend), the spine
    leaned by ``lean`` (T, 3) axis-angle at spine1, the planted feet kept (legs re-solved), each
    arm's wrist moved by ``wrist`` (T, 2, 3). Returns the pose and the planted-foot frames the
    legs could not reach."""
    T = len(shift)
    move = np.concatenate([shift, np.zeros((T, 1))], axis=1)
    targets = [base.joints[:, chain[3]] + shares[:, side, None] * move for side, chain in enumerate(LEG_CHAINS)]
    drop = _spread(_drop_need(base, move, targets)[:, None], radius, fade, keep_first)[:, 0]
    move[:, 2] = -np.minimum(drop, _MAX_DROP_M)
    transl = base.transl + move
    joints = base.joints + move[:, None]
    local = base.local.copy()
    world = base_world.copy()
    leaned = np.flatnonzero(np.linalg.norm(lean, axis=1) > 0)
    if len(leaned):
        turn = rotations.axis_angle_to_matrix(lean[leaned])
        pelvis = world[leaned, PELVIS]
        local[leaned, SPINE1] = np.swapaxes(pelvis, -1, -2) @ turn @ pelvis @ local[leaned, SPINE1]
        above = subtree(SPINE1, PARENTS)
        pivot = joints[leaned, SPINE1][:, None]
        joints[leaned[:, None], above] = pivot + np.einsum("fij,fkj->fki", turn, joints[leaned[:, None], above] - pivot)
        rotated = [j for j in above if j < ROTATION_COUNT]
        world[leaned[:, None], rotated] = turn[:, None] @ world[leaned[:, None], rotated]
    unreached = 0
    for side, chain in enumerate(LEG_CHAINS):
        foot, target = chain[3], targets[side]
        frames = np.flatnonzero(np.linalg.norm(target - joints[:, foot], axis=1) > 1e-9)
        if len(frames):
            solved_local, solved_joints, reached = _leg_solve(local[frames], chain, target[frames], world[frames], joints[frames])
            local[frames, chain[0]], local[frames, chain[1]] = solved_local[:, chain[0]], solved_local[:, chain[1]]
            joints[frames] = solved_joints
            unreached += int((~reached & (shares[frames, side] == 0)).sum())
    for side, chain in enumerate(ARM_CHAINS):
        frames = np.flatnonzero(np.linalg.norm(wrist[:, side], axis=1) > 0)
        if not len(frames):
            continue
        shoulder, elbow, hand = chain
        behind = np.einsum("fij,j->fi", world[frames, PELVIS], np.array([0.0, 1.0, 0.0]))  # the rest facing is -Y
        pole = bend_poles(joints[frames, shoulder], joints[frames, elbow], joints[frames, hand], behind, 0.3)
        solution = solve_limb(
            local[frames], chain, joints[frames, hand] + wrist[frames, side], pole, world=world[frames], joints=joints[frames], parents=PARENTS
        )  # fmt: skip
        local[frames, shoulder], local[frames, elbow] = solution.local[:, shoulder], solution.local[:, elbow]
        joints[frames] = solution.moved_joints(joints[frames], PARENTS)
    return _Pose(transl, local, joints), unreached


def _drop_need(base: _Pose, move: np.ndarray, targets) -> np.ndarray:
    """(T,) how far the root must come down so that every leg reaches its foot's target from the
    hip moved by ``move`` (T, 3), beyond what the input pose already lacks (m, >= 0): the reach
    is the thigh plus the knee-to-foot length, less a centimetre (a knee never quite locks)."""

    def lack(hips, feet, length):
        reach = feet - hips
        return -reach[:, 2] - np.sqrt(np.maximum(length**2 - np.sum(reach[:, :2] ** 2, axis=1), 0.0))

    need = np.zeros(len(move))
    for (hip, knee, _, foot), target in zip(LEG_CHAINS, targets):
        length = np.linalg.norm(base.joints[:, hip] - base.joints[:, knee], axis=1) + np.linalg.norm(base.joints[:, knee] - base.joints[:, foot], axis=1) - 0.01
        already = np.maximum(lack(base.joints[:, hip], base.joints[:, foot], length), 0.0)
        need = np.maximum(need, lack(base.joints[:, hip] + move, target, length) - already)
    return np.maximum(need, 0.0)


def _needs(contacts: _Contacts, skin: _Skin, pose: _Pose, boxes, planted: np.ndarray, T: int, margin: float):
    """Per frame, what each correction must add to clear the penetrating vertices: root shift
    (T, 2), spine lean (T, 3) axis-angle, wrist moves (T, 2, 3)."""
    centres, half, turn = boxes
    shift, lean, wrist = np.zeros((T, 2)), np.zeros((T, 3)), np.zeros((T, 2, 3))
    if not len(contacts.frame):
        return shift, lean, wrist
    group = skin.group[contacts.vertex]
    S = len(centres)
    keys = contacts.frame * S + contacts.solid
    q, h = contacts.local, half[contacts.solid]
    # a planted foot stays where p2 put it: no move of the root or the spine takes it out
    on_plant = np.zeros(len(group), dtype=bool)
    for side, chain in enumerate(LEG_CHAINS):
        on_plant |= np.isin(skin.nearest[contacts.vertex], chain[2:]) & planted[contacts.frame, side]

    def line_escape(key, part, axis, sign):
        """(K,) how far the part's vertices in line with the box along ``axis`` must move along
        it (``sign``) to clear it, per (frame, solid) ``key`` (0 where none is)."""
        frame, solid = key // S, key % S
        extreme = np.where(sign > 0, contacts.line_low[frame, solid, part, axis], contacts.line_high[frame, solid, part, axis])
        escape = half[solid, axis] - sign * extreme
        return np.where(np.isfinite(escape), np.maximum(escape, 0.0), 0.0)

    def per_key(rows, values, reduce=np.maximum, start=0.0):
        """(K,) unique keys of ``rows`` and ``values`` reduced over each key's rows."""
        unique, key_of = np.unique(keys[rows], return_inverse=True)
        out = np.full((len(unique),) + values.shape[1:], start)
        reduce.at(out, key_of, values)
        return unique, out, key_of

    # horizontal push of each (frame, solid): out through the side face the pelvis is beyond
    pelvis = ((pose.joints[contacts.frame, PELVIS] - centres[contacts.solid])[:, None, :] @ turn[contacts.solid])[:, 0]
    axis = np.argmax(np.abs(pelvis[:, :2]) - h[:, :2], axis=1)
    sign = np.where(pelvis[np.arange(len(axis)), axis] >= 0, 1.0, -1.0)
    push = turn[contacts.solid, :, axis] * sign[:, None]  # (M, 3) world, horizontal
    escape = np.maximum(h[np.arange(len(axis)), axis] - sign * q[np.arange(len(axis)), axis], 0.0)  # along the push
    lower = np.flatnonzero((group == LOWER) & ~on_plant)
    if len(lower):
        key, amount, key_of = per_key(lower, escape[lower])
        first = lower[np.unique(key_of, return_index=True)[1]]
        amount = np.maximum(amount, line_escape(key, LOWER, axis[first], sign[first])) + margin
        np.add.at(shift, key // S, amount[:, None] * push[first, :2])
    upper = np.flatnonzero(group == UPPER)
    if len(upper):
        height = np.maximum(contacts.world[upper, 2] - pose.joints[contacts.frame[upper], SPINE1, 2], 0.15)
        key, angle, key_of = per_key(upper, escape[upper] / height)
        _, lowest, _ = per_key(upper, height, np.minimum, np.inf)
        first = upper[np.unique(key_of, return_index=True)[1]]
        angle = np.maximum(angle, line_escape(key, UPPER, axis[first], sign[first]) / lowest) + margin / lowest
        across = np.cross([0.0, 0.0, 1.0], push[first])  # the turn that carries the chest along the push
        np.add.at(lean, key // S, angle[:, None] * across)
    for side, arm in enumerate((LEFT_ARM, RIGHT_ARM)):
        mine = np.flatnonzero(group == arm)
        if not len(mine):
            continue
        shoulder, _, hand = ARM_CHAINS[side]
        f = contacts.frame[mine]
        # per (frame, solid), the face the arm leaves through is the one that needs the least
        # move along it (the same for all its vertices, so that one vertex's move is not undone
        # by the next one's nearest face); up is preferred on a near tie (a free hand onto a
        # table's top, not under it)
        lever = np.linalg.norm(pose.joints[f, hand] - pose.joints[f, shoulder], axis=1) / np.maximum(
            np.linalg.norm(contacts.world[mine] - pose.joints[f, shoulder], axis=1), 1e-3
        )
        lever = np.clip(lever, 1.0, 3.0)
        escape6 = np.maximum(np.concatenate([h[mine] - q[mine], h[mine] + q[mine]], axis=1), 0.0) * lever[:, None]  # +x +y +z -x -y -z
        key, worst, _ = per_key(mine, escape6)
        _, key_lever, _ = per_key(mine, lever)
        for face in range(6):
            worst[:, face] = np.maximum(worst[:, face], line_escape(key, arm, np.full(len(key), face % 3), 1.0 if face < 3 else -1.0) * key_lever)
        worst += margin * key_lever[:, None]
        face = np.argmin(worst + _FACE_BIAS_M, axis=1)
        amount = worst[np.arange(len(worst)), face]
        out = turn[key % S, :, face % 3] * np.where(face < 3, 1.0, -1.0)[:, None]  # (K, 3) world
        np.add.at(wrist[:, side], key // S, amount[:, None] * out)
    return shift, lean, wrist


def _clamp(values: np.ndarray, limit: float) -> np.ndarray:
    size = np.linalg.norm(values, axis=-1, keepdims=True)
    return values * np.minimum(1.0, limit / np.maximum(size, 1e-12))


def clear_scene_with_report(
    motion: Motion,
    *,
    body=None,
    tolerance_m: float = 0.002,
    margin_m: float = 0.004,
    radius: int = 3,
    rounds: int = 6,
) -> tuple[Motion, ClearanceReport]:
    """:func:`clear_scene` and its :class:`ClearanceReport`."""
    started = time.perf_counter()
    check_motion(motion, "clear_scene")
    for name, value in (("tolerance_m", tolerance_m), ("margin_m", margin_m)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not (np.isfinite(value) and value >= 0):
            raise ValueError(f"{name} must be a number >= 0 (metres), got {value!r}")
    for name, value, low in (("radius", radius, 1), ("rounds", rounds, 1)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
            raise ValueError(f"{name} must be an int >= {low}, got {value!r}")
    T = motion.length
    nothing = dict(max_root_shift_m=0.0, max_lean_rad=0.0, max_wrist_shift_m=0.0, unreached_frames=0)
    if motion.table is None or T < 2:
        seconds = time.perf_counter() - started
        report = ClearanceReport(0, 0, 0.0, 0.0, **nothing, rounds=0, seconds=seconds)
        return motion.with_timing("clear", seconds), report
    skin = _skin_of(shaped_body(motion, body))
    boxes = _box_frames(np.asarray(motion.table.solid_array(), dtype=np.float64))
    X = motion.X
    local = local_rotations(X)
    base = _Pose(X[:, :3].double().numpy(), local, motion.joints.double().numpy())
    base_world = world_rotations(local, PARENTS)
    contacts = motion.contacts if motion.contacts is not None else label_foot_contacts(motion)
    planted = contacts.numpy() > 0.5
    shares = _swing_shares(planted, ramp=4)

    every = np.arange(T)
    found = _measure(skin, boxes, base.transl, base.local, base.joints, every, tolerance_m)
    depth = found.depth.copy()
    before = depth.copy()
    if not (depth > tolerance_m).any():
        seconds = time.perf_counter() - started
        report = ClearanceReport(0, 0, float(before.max()), float(before.max()), **nothing, rounds=1, seconds=seconds)
        return motion.with_timing("clear", seconds), report
    keep_first = depth[0] <= tolerance_m
    # the frames a correction can reach: not the last (kept), nor those its fade leaves less
    # than half of (their neighbours' spread corrections carry them as far as they can go)
    fade = radius + 1
    fixable = _smoothstep((T - 1 - np.arange(T)) / fade) >= 0.5
    if keep_first:
        fixable &= _smoothstep(np.arange(T) / fade) >= 0.5
    shift, lean, wrist = np.zeros((T, 2)), np.zeros((T, 3)), np.zeros((T, 2, 3))
    pose, unreached, done = base, 0, 1
    while done < rounds:
        if depth[fixable].max(initial=0.0) <= tolerance_m:
            break
        total = depth[fixable].sum()
        need = _needs(found, skin, pose, boxes, planted, T, margin_m)
        for values in need:
            values[~fixable] = 0.0
        if not any(n.any() for n in need):
            break  # what is left cannot be moved (a planted foot, the ends)
        changes = [_spread(n, radius, fade, keep_first) for n in need]
        shift = _clamp(shift + changes[0], _MAX_ROOT_SHIFT_M)
        lean = _clamp(lean + changes[1], _MAX_LEAN_RAD)
        wrist = _clamp(wrist + changes[2], _MAX_WRIST_SHIFT_M)
        previous = pose
        pose, unreached = _synthesize(base, base_world, shift, lean, wrist, shares, radius, fade, keep_first)
        # (the frames whose pose changed: a frame's drop also follows its neighbours' shifts)
        moved_now = (pose.joints != previous.joints).any(axis=(1, 2)) | (pose.local != previous.local).any(axis=(1, 2, 3))
        changed = np.flatnonzero(moved_now | ((depth > tolerance_m) & fixable))
        found = _measure(skin, boxes, pose.transl, pose.local, pose.joints, changed, tolerance_m)
        depth[changed] = found.depth
        done += 1
        if depth[fixable].sum() > 0.9 * total:
            break  # too little progress: the corrections are at their limits or blocked

    moved = (np.abs(shift).sum(1) + np.abs(lean).sum(1) + np.abs(wrist).sum((1, 2))) > 0
    moved[T - 1] = False
    new_X = X.clone()
    frames = torch.from_numpy(np.flatnonzero(moved))
    new_X[frames, :3] = torch.from_numpy(pose.transl[moved]).float()
    for slot in (SPINE1, *LEG_CHAINS[0][:2], *LEG_CHAINS[1][:2], *ARM_CHAINS[0][:2], *ARM_CHAINS[1][:2]):
        if np.abs(pose.local[moved, slot] - base.local[moved, slot]).max(initial=0.0) > 0:
            new_X[frames, slot_columns(slot)] = torch.from_numpy(rotations.matrix_to_rotation_6d(pose.local[moved, slot])).float()
    new_joints = motion.joints.clone()
    new_joints[frames] = torch.from_numpy(pose.joints[moved]).float()
    seconds = time.perf_counter() - started
    report = ClearanceReport(
        frames_in_solids=int((before > tolerance_m).sum()),
        frames_left_in_solids=int((depth > tolerance_m).sum()),
        max_depth_before_m=float(before.max()),
        max_depth_after_m=float(depth.max()),
        max_root_shift_m=float(np.linalg.norm(shift, axis=1).max()),
        max_lean_rad=float(np.linalg.norm(lean, axis=1).max()),
        max_wrist_shift_m=float(np.linalg.norm(wrist, axis=2).max()),
        unreached_frames=unreached,
        rounds=done,
        seconds=seconds,
    )
    return motion.replace(X=new_X, joints=new_joints).with_timing("clear", seconds), report


def clear_scene(motion: Motion, *, body=None, tolerance_m: float = 0.002, margin_m: float = 0.004, radius: int = 3, rounds: int = 6) -> Motion:
    """The scene-clearance stage ("clear", after p2, before p3): frames where a body vertex is
    deeper than ``tolerance_m`` in a solid of ``motion.table`` are corrected (the root moved back,
    the spine leaned back, an arm moved out, the legs re-solved so that planted feet stay), the
    corrections blended over the neighbouring frames; the last frame is kept exactly.

    Args:
        motion: any Motion; one without a table (or of one frame) is returned as it is. Its
            ``contacts`` say which feet are planted (labelled from the motion where it has none).
        body: the ``BodyModel`` or ``ShapedBody`` of the motion's character, else loaded.
        tolerance_m: depth (m) a vertex may be inside a solid.
        margin_m: how far (m) beyond the face a correction aims, so one round usually clears.
        radius: frames over which a correction ramps in and out is 4 ``radius`` each side.
        rounds: measure-and-correct rounds at most.
    Returns:
        the Motion, only the root translation and the rotations of spine1, the hips, the knees,
        the shoulders and the elbows changed, in frames that needed it or are blended towards
        them; its timings holding "clear". The joints are updated rigidly (no body forward).
    """
    return clear_scene_with_report(motion, body=body, tolerance_m=tolerance_m, margin_m=margin_m, radius=radius, rounds=rounds)[0]


def scene_depths(motion: Motion, *, body=None) -> np.ndarray:
    """(T,) the deepest body vertex in any solid of ``motion.table`` per frame, m (0 where
    clear, and everywhere for a motion without a table): the stage's own measure."""
    check_motion(motion, "scene_depths")
    if motion.table is None:
        return np.zeros(motion.length)
    skin = _skin_of(shaped_body(motion, body))
    boxes = _box_frames(np.asarray(motion.table.solid_array(), dtype=np.float64))
    local = local_rotations(motion.X)
    found = _measure(skin, boxes, motion.X[:, :3].double().numpy(), local, motion.joints.double().numpy(), np.arange(motion.length), 0.0, detail=False)
    return found.depth
