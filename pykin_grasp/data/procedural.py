"""The procedural grasp-motion generator: open objects, the default body model, no licensed data.

One sequence: the character stands in a varied pose (arms, heading) 0.3–4 m from an object
on a table (``objects.place_on_table``), walks and turns towards it with planted feet (the
footsteps of ``gait.plan_gait``; legs solved by ``geometry.two_bone_ik``; pelvis sway and bob),
and reaches and grasps the way a hand approaches an object: the wrist is carried (lifted first,
then brought forward) to a pre-grasp pose 5–10 cm back along the grasp's approach direction with
the fingers open and the hand already turned as in the grasp, then moves straight in along that
direction to the target pose of ``grasp.target_pose``, the fingers closing only in the last part;
the head looks at the object. The last frame is the target pose exactly. 30 fps; the length
follows from the distance and the turns (about 1.5–6.5 s).

Target poses cost most of the time, so one target (object variant, placement, shape, grasp), a
``TargetGroup``, is shared by ``starts_per_target`` consecutive sequences that start from
different places and poses; the split follows the seed of that group (so no scene is in two
splits) and the object.

Every sequence is finally expressed in the project's canonical start frame (``docs/DESIGN.md``): the
start root above the origin at heading 0, facing −Y.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, Iterator, Sequence

import itertools

import numpy as np
import torch

from pykin_grasp.rotations import (
    axis_angle_to_matrix,
    heading_of,
    heading_vector,
    matrix_to_axis_angle,
    rotation_between,
    slerp,
    yaw_matrix,
)

from pykin_grasp.body.limb import bend_poles

from . import gait
from .format import FPS
from .splits import SplitRule
from .storage import sequence_seed

MAX_SECONDS = 6.5  # longest sequence the generator aims for (the model takes up to 8 s)
# Largest voxel hand-object intersection (cm^3, 5 mm pitch) a target pose may have to be used: every
# frame of the data must stay under 1 cm^3, and the last ten frames hold the target's grasp.
MAX_TARGET_VOXEL_CM3 = 0.5
# Phases of the reach, as shares of its time: the pre-grasp pose is reached at PREGRASP_AT; the
# hand moves straight in from there and arrives at ARRIVE_AT; the fingers close from CLOSE_FROM
# to the end (tip joints first, base joints last), as the palm settles.
PREGRASP_AT = 0.55
ARRIVE_AT = 0.82
CLOSE_FROM = 0.75
# The hand passes over the table top at least this high (m), and that far beyond its footprint.
TABLE_CLEARANCE = 0.015
# Farther than this from the wrist (m), no vertex of the hand can be.
HAND_REACH = 0.3
# Held-out objects of the procedural library, mirroring GOAL's GRAB split.
PROCEDURAL_SPLIT = SplitRule(test_objects=("camera", "binoculars"), val_objects=("toothpaste",), val_fraction=0.05, test_fraction=0.05)


# The furniture of the data, per group: (kind, share, (min, max) top height m). Dining and side
# tables (legroom under the top), kitchen counters and cabinets (closed blocks), wall shelves
# (a board, open below): real heights a standing grasp reaches.
FURNITURE_MIX = (("table", 0.60, (0.6, 0.9)), ("counter", 0.25, (0.85, 1.0)), ("shelf", 0.15, (0.8, 1.1)))
# Deepest (m) any part of the body may be inside a furniture solid in any frame of a sequence.
SCENE_TOLERANCE = 0.005
# Deepest (m) the generator lets a body vertex be: a solid's edge can poke between the vertices of
# a triangle (1-2 cm across), deeper than they are, so they are held well within SCENE_TOLERANCE.
VERTEX_TOLERANCE = 0.002
# Skinning moves a vertex a little relative to its nearest joint (m): a joint farther than its
# rest vertices' reach plus this from every solid has none of its vertices inside one.
VERTEX_MARGIN = 0.06
# Starts drawn for a sequence whose motion is checked against the furniture before giving up.
START_TRIES = 6


@dataclass(frozen=True)
class ProceduralSettings:
    """What the generator varies, and how much.

    body: the body-model backend (``body.load`` name). model_path: its files (SMPL-X only).
    objects: library object names to draw from (None = all of ``objects.names()``); each group
        draws a variant seed and uses ``objects.load(name, seed=object_seed)``, so a sequence's
        ``object_name``, ``object_seed`` and ``object_pose`` give its object back exactly.
    start_distance: (min, max) horizontal distance of the start root from the object, m.
    table_height: (min, max) top heights any furniture may have, m (each kind's own range of
        ``furniture`` is kept within it).
    furniture: (kind, share, (min, max) top height m) per furniture kind: each group draws its
        kind with these shares and its height in the kind's range (within ``table_height``).
    starts_per_target: sequences that share one target pose (different starts).
    reach_time: (min, max) seconds of the reach.
    pregrasp_distance: (min, max) how far (m) the palm waits back along the approach direction
        before it moves in.
    arm_variation: radians of random shoulder/elbow rotation in the start pose.
    arm_swing: radians of arm swing while walking.
    look_limit: largest head turn towards the object, radians.
    grasp: keyword arguments of ``grasp.GraspSettings`` for the target-pose optimisation
        (empty: its defaults).
    split: the split rule.
    """

    body: str = "anny"
    model_path: str | None = None
    objects: tuple[str, ...] | None = None
    start_distance: tuple[float, float] = (0.3, 4.0)
    table_height: tuple[float, float] = (0.6, 1.1)
    furniture: tuple[tuple[str, float, tuple[float, float]], ...] = FURNITURE_MIX
    starts_per_target: int = 8
    reach_time: tuple[float, float] = (1.0, 1.4)
    pregrasp_distance: tuple[float, float] = (0.05, 0.10)
    arm_variation: float = 0.3
    arm_swing: float = 0.3
    look_limit: float = np.radians(60.0)
    grasp: tuple[tuple[str, Any], ...] = ()
    split: SplitRule = field(default=PROCEDURAL_SPLIT)

    def to_json(self) -> dict[str, Any]:
        data = asdict(self)
        data["split"] = self.split.to_json()
        data["objects"] = None if self.objects is None else list(self.objects)
        data["grasp"] = dict(self.grasp)
        return data


# ---- the skeleton of a body model, as plain arrays ----------------------------------------


@dataclass(frozen=True)
class Skeleton:
    """The joint tree of one body model and shape (numpy, float64).

    parents: (J,) parent joint indices. rest: (J, 3) joints at the identity pose, transl 0.
    rotation_count: joints 0..rotation_count-1 have a pose rotation (root, body, hand); the
        rest (fingertips) move rigidly with their parents.
    body_count: Jb, the body joints after the root.
    """

    parents: np.ndarray
    rest: np.ndarray
    rotation_count: int
    body_count: int


def _skeleton(body_model, shape: torch.Tensor) -> Skeleton:
    with torch.no_grad():
        rest = body_model.forward(body_model.rest_pose(), shape).joints.double().cpu().numpy()
    return Skeleton(
        parents=np.asarray(body_model.parents),
        rest=rest,
        rotation_count=1 + len(body_model.body_joints) - 1 + len(body_model.hand_joints),
        body_count=len(body_model.body_joints) - 1,
    )


@dataclass(frozen=True)
class Character:
    """What the generator needs of one body model and shape, computed once.

    shape: (S,) the shape. skeleton: its joint tree. bone_lengths: (K,) metres.
    shaped: ``body_model.with_shape(shape)``, the body model's own posing path with the shape
        work done once (the generator's forward kinematics).
    standing_transl (3,), standing_rotations (R, 3, 3): ``body_model.standing_pose(shape)``,
        which faces heading 0 (−Y) as every body model's rest pose does.
    standing_world (R, 3, 3), standing_joints (J, 3): its world rotations and joints.
    """

    shape: torch.Tensor
    skeleton: Skeleton
    bone_lengths: np.ndarray
    shaped: Any
    standing_transl: np.ndarray
    standing_rotations: np.ndarray
    standing_world: np.ndarray
    standing_joints: np.ndarray

    def forward(self, local: np.ndarray, root_position: np.ndarray, hand: bool = False):
        """World rotations (T, R, 3, 3) and joint positions (T, J, 3), float64, of local rotations
        (T, R, 3, 3) (as ``Pose.rotation_matrices()``) with the root joint at (T, 3) m, by
        ``ShapedBody.forward_matrices``; with ``hand``, also the right-hand vertices (T, Vh, 3)."""
        shaped = self.shaped
        dtype, device = shaped.model.dtype, shaped.model.device
        transl = torch.as_tensor(np.asarray(root_position) - self.skeleton.rest[0], dtype=dtype, device=device)
        with torch.no_grad():
            out = shaped.forward_matrices(transl, torch.as_tensor(local, dtype=dtype, device=device), hand=hand)
        result = (out.joint_rotations.double().cpu().numpy(), out.joints.double().cpu().numpy())
        return result + (out.hand_vertices.double().cpu().numpy(),) if hand else result


def character_of(body_model, shape: torch.Tensor) -> Character:
    """The ``Character`` of ``body_model`` with ``shape`` (S,).

    Raises:
        ValueError: the body model's standing pose does not face −Y (the project's rest facing).
    """
    skeleton = _skeleton(body_model, shape)
    transl, rotations = _pose_arrays(body_model.standing_pose(shape))
    with torch.no_grad():
        bone_lengths = body_model.bone_lengths(shape)[0].double().cpu().numpy()
        shaped = body_model.with_shape(shape)
    character = Character(shape, skeleton, bone_lengths, shaped, transl, rotations, np.empty(0), np.empty(0))
    world, joints = character.forward(rotations[None], (transl + skeleton.rest[0])[None])
    l_hip, r_hip = body_model.leg_chains[0][0], body_model.leg_chains[1][0]
    facing = float(heading_of(_forward_direction(joints[0], l_hip, r_hip)))
    if abs(facing) > 1e-2:
        raise ValueError(
            f"the {body_model.backend} standing pose faces heading {facing:.3f} rad; every body model must face -Y "
            "(heading 0) at rest (docs/DESIGN.md, Facing)"
        )
    return Character(shape, skeleton, bone_lengths, shaped, transl, rotations, world[0], joints[0])


def _pose_arrays(pose) -> tuple[np.ndarray, np.ndarray]:
    """(3,) transl and (R, 3, 3) rotations of an unbatched body.Pose, float64."""
    return pose.transl.detach().double().cpu().numpy(), pose.rotation_matrices().detach().double().cpu().numpy()


def _forward_direction(joints: np.ndarray, left_hip: int, right_hip: int) -> np.ndarray:
    """The horizontal unit vector a body with these joints (J, 3) faces (from its hips)."""
    across = joints[left_hip] - joints[right_hip]
    forward = np.cross(across, [0.0, 0.0, 1.0])[:2]
    return forward / np.linalg.norm(forward)


def _world_delta(local: np.ndarray, parent_world: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """The local rotation (T, 3, 3) that turns a joint's world rotation by ``delta`` (T, 3, 3)
    (applied in the world): D' = G_p^T delta G_p D."""
    return np.swapaxes(parent_world, -1, -2) @ delta @ parent_world @ local


# ---- one sequence --------------------------------------------------------------------------


@dataclass(frozen=True)
class MotionPlan:
    """Timing of one sequence (seconds): the walk, and the reach that may overlap its end."""

    num_frames: int
    walk_time: float
    reach_start: float
    reach_time: float


def _hand_schedules(start: np.ndarray, curled: np.ndarray, progress: np.ndarray, roles: Sequence[str]) -> Iterator[np.ndarray]:
    """Ways for the right hand to open and close over the reach, each (T, H, 3, 3) local
    rotations of the H hand joints (``roles``, e.g. "right_index2") over the reach progress (T,).

    The hand opens from ``start`` (H, 3, 3) by PREGRASP_AT and closes into ``curled`` (H, 3, 3)
    from CLOSE_FROM to 1, each joint by a curl about its own axis whose start is staggered along
    the finger. Open means the flat hand (the identity, the standing pose's hand, from which the
    target's fingers are hinge curls) or half or 80 % curled (a flat hand reaches below a low
    object's grasp, into the table); the thumb either opens too or is pre-shaped (already as in the grasp,
    so it comes in with the palm). Of the closings, tip joints first (the hooked fingers then wrap
    round), all joints at once, or base joints first. Which passes clear of the object and the
    table depends on their shapes and the grasp, so the caller measures them; the first is the
    usual best. Made one at a time, as the caller asks for them.
    """
    segment = np.array([int(role[-1]) for role in roles])  # 1 base .. 3 tip
    thumb = np.array(["thumb" in role for role in roles])
    duration = 1 - CLOSE_FROM
    for curl_share, preshaped in ((0.0, True), (0.0, False), (0.5, True), (0.5, False), (0.8, True), (0.8, False)):
        opened = axis_angle_to_matrix(matrix_to_axis_angle(curled) * curl_share)
        if preshaped:
            opened[thumb] = curled[thumb]
        opening = slerp(start, opened, gait.minimum_jerk(progress / PREGRASP_AT))
        curl = matrix_to_axis_angle(np.swapaxes(opened, -1, -2) @ curled)
        for order in (3 - segment, np.ones_like(segment), segment - 1):
            weight = gait.minimum_jerk((progress[:, None] - CLOSE_FROM - 0.25 * duration * order) / (0.5 * duration))
            closing = opened @ axis_angle_to_matrix(curl * weight[..., None])
            yield np.where((progress < CLOSE_FROM)[:, None, None, None], opening, closing)


def synthesize_motion(
    body_model,
    character: Character,
    start_pose,
    target_pose,
    look_at: np.ndarray,
    rng: np.random.Generator,
    settings: ProceduralSettings = ProceduralSettings(),
    gait_settings: gait.GaitSettings = gait.GaitSettings(),
    table=None,
    grasped=None,
) -> dict[str, Any]:
    """Walk, turn, reach and grasp from ``start_pose`` to ``target_pose`` (unbatched body.Pose).

    Args:
        body_model: the body model both poses belong to. character: ``character_of`` its shape.
        start_pose / target_pose: feet on the ground; the target's last frame is matched exactly.
        look_at: (3,) the point the head turns towards (the object), m.
        rng: draws the reach time, which foot leads and the pre-grasp distance.
        table: the ``objects.Table`` in the same frame, or None; the hand is carried over it.
        grasped: (``objects.GraspObject``, (4, 4) object-to-world pose) of the grasped object in
            the same frame, or None; the hand is carried round it and the way the fingers close
            is chosen so that they do not pass through it.

    Returns:
        dict with X (T, D) float32, joints (T, J, 3) float32, contacts (T, 2) float32 and
        plan (MotionPlan).
    """
    from pykin_grasp import geometry
    from pykin_grasp.body.model import ROLES
    from pykin_grasp.body.pose import Pose
    from pykin_grasp.grasp.rig import palm_frame

    fps = FPS
    skeleton = character.skeleton
    (l_hip, l_knee, l_ankle, l_foot), (r_hip, r_knee, r_ankle, r_foot) = body_model.leg_chains
    shoulder, elbow, wrist = body_model.arm_chain
    parents = skeleton.parents
    root_rest = skeleton.rest[0]
    transl0, rot0 = _pose_arrays(start_pose)
    transl1, rot1 = _pose_arrays(target_pose)
    world0, joints0 = character.forward(rot0[None], (transl0 + root_rest)[None])
    world1, joints1 = character.forward(rot1[None], (transl1 + root_rest)[None])
    world0, joints0, world1, joints1 = world0[0], joints0[0], world1[0], joints1[0]
    world_std, joints_std = character.standing_world, character.standing_joints
    # The standing pose faces heading 0; the start and target headings are measured from the hips.
    heading0 = float(heading_of(_forward_direction(joints0, l_hip, r_hip)))
    heading1 = float(heading_of(_forward_direction(joints1, l_hip, r_hip)))
    foot_offsets = np.stack([joints_std[a] - np.r_[joints_std[0, :2], 0.0] for a in (l_ankle, r_ankle)])
    foot_rotations = np.stack([world_std[a] for a in (l_ankle, r_ankle)])

    steps, step_time = gait.walk_duration(joints0[0, :2], heading0, joints1[0, :2], heading1, gait_settings)
    walk_time = steps * step_time
    reach_time = float(rng.uniform(*settings.reach_time))
    # Keep the whole sequence (T frames = total_time + one frame) within MAX_SECONDS: a long
    # walk gets a brisker reach.
    reach_time = max(0.6, min(reach_time, (MAX_SECONDS - 1.0 / fps - walk_time) / 0.55))
    reach_start = max(0.2, walk_time - 0.45 * reach_time)
    total_time = max(reach_start + reach_time, walk_time + 0.25)
    T = int(round(total_time * fps)) + 1
    times = np.arange(T) / fps
    plan = gait.plan_gait(
        joints0[0, :2], heading0,
        (gait.Footprint(joints0[l_ankle], world0[l_ankle]), gait.Footprint(joints0[r_ankle], world0[r_ankle])),
        joints1[0, :2], heading1,
        (gait.Footprint(joints1[l_ankle], world1[l_ankle]), gait.Footprint(joints1[r_ankle], world1[r_ankle])),
        foot_offsets, foot_rotations, T, fps, rng, gait_settings,
    )  # fmt: skip
    pregrasp_distance = float(rng.uniform(*settings.pregrasp_distance))
    progress = np.clip((times - reach_start) / reach_time, 0.0, 1.0)  # of the reach, 0..1
    # The body takes its grasping posture (lean, pelvis height) by the time the hand moves in.
    posture = gait.minimum_jerk(progress / 0.8)
    overall = gait.minimum_jerk(times / times[-1])

    # 1. The reference pose: every joint on its way from the start to the target.
    local = slerp(rot0, rot1, posture)
    legs = [l_hip, l_knee, l_ankle, l_foot, r_hip, r_knee, r_ankle, r_foot]
    local[:, legs] = slerp(rot0[legs], rot1[legs], overall)
    # The fingers open fully by the pre-grasp pose and close only from CLOSE_FROM on (how exactly
    # is chosen in step 6).
    hand = np.arange(1 + skeleton.body_count, skeleton.rotation_count)
    hand_schedules = _hand_schedules(rot0[hand], rot1[hand], progress, ROLES[1 + skeleton.body_count : skeleton.rotation_count])
    first_schedule = next(hand_schedules)
    local[:, hand] = first_schedule
    # The root: the planned heading, the pelvis tilt of start and target blended.
    tilt0 = yaw_matrix(np.asarray(-heading0)) @ rot0[0]
    tilt1 = yaw_matrix(np.asarray(-heading1)) @ rot1[0]
    local[:, 0] = yaw_matrix(plan.heading) @ slerp(tilt0, tilt1, posture)
    pelvis = np.empty((T, 3))
    pelvis[:, :2] = plan.root_xy
    pelvis[:, 2] = joints0[0, 2] + (joints1[0, 2] - joints0[0, 2]) * posture + plan.bob

    # 2. Arm swing while walking, opposite to the legs, fading out as the reach begins.
    world, joints = character.forward(local, pelvis)
    # A turn by +angle about the character's right axis swings a hanging arm forward.
    right_axis = np.concatenate([gait.right_of(plan.heading), np.zeros((T, 1))], axis=-1)
    phase = times / step_time
    step_index = np.minimum(phase.astype(int), plan.num_steps - 1)
    envelope = gait.minimum_jerk(times / 0.4) * gait.minimum_jerk((walk_time - times) / 0.4) * (1 - gait.minimum_jerk(progress))
    # The left arm comes forward while the right leg swings forward (from behind to ahead), and
    # back while the left leg does; -cos over a step keeps the swing continuous across steps,
    # since the sign flips with the swinging foot.
    stride_sign = np.where(np.asarray(plan.step_feet)[step_index] == 1, 1.0, -1.0)
    swing = settings.arm_swing * envelope * stride_sign * -np.cos(np.pi * (phase - np.floor(phase)))
    for side_shoulder, sign in ((ROLES.index("left_shoulder"), 1.0), (shoulder, -1.0)):
        delta = axis_angle_to_matrix(right_axis * (sign * swing)[:, None])
        local[:, side_shoulder] = _world_delta(local[:, side_shoulder], world[:, parents[side_shoulder]], delta)

    # 3. Legs: each ankle onto its planned footprint (pelvis lowered where a leg would not reach).
    world, joints = character.forward(local, pelvis)
    lowering = np.zeros(T)
    for hip, knee, ankle, side in ((l_hip, l_knee, l_ankle, 0), (r_hip, r_knee, r_ankle, 1)):
        leg = np.linalg.norm(skeleton.rest[knee] - skeleton.rest[hip]) + np.linalg.norm(skeleton.rest[ankle] - skeleton.rest[knee])
        reach_limit = max(0.995 * leg, float(np.linalg.norm(joints1[hip] - joints1[ankle])) + 1e-6)
        horizontal = np.linalg.norm(joints[:, hip, :2] - plan.ankles[:, side, :2], axis=-1)
        vertical = joints[:, hip, 2] - plan.ankles[:, side, 2]
        allowed = np.sqrt(np.maximum(reach_limit**2 - horizontal**2, 0.0))
        lowering = np.maximum(lowering, vertical - allowed)
    lowering = np.maximum(lowering, 0.0)
    # Max filter then a narrower box filter: smooth, and never below what reaching needs.
    width = 5
    padded = np.pad(lowering, width, mode="edge")
    lowering = np.max(np.stack([padded[k : k + T] for k in range(2 * width + 1)]), axis=0)
    padded = np.pad(lowering, width, mode="edge")
    lowering = np.mean(np.stack([padded[k : k + T] for k in range(2 * width + 1)]), axis=0)
    lowering *= 1 - gait.minimum_jerk((times - (times[-1] - 0.2)) / 0.2)
    pelvis[:, 2] -= lowering
    joints = joints - np.concatenate([np.zeros((T, 1, 2)), lowering[:, None, None]], axis=-1)
    forward = np.concatenate([heading_vector(plan.heading), np.zeros((T, 1))], axis=-1)
    for hip, knee, ankle, side in ((l_hip, l_knee, l_ankle, 0), (r_hip, r_knee, r_ankle, 1)):
        # the knee bends the way the reference leg bends, its pole that way from the hip: from the
        # reference knee it could lie behind the line to a planned ankle far ahead (a long
        # stride's heel strike), and the leg would turn about that line, its knee pointing back
        pole = joints[:, hip] + bend_poles(joints[:, hip], joints[:, knee], joints[:, ankle], forward, 0.3) - joints[:, knee]
        ik = geometry.two_bone_ik(joints[:, hip].copy(), joints[:, knee].copy(), joints[:, ankle].copy(), plan.ankles[:, side].copy(), pole)
        hip_world = np.asarray(ik.root_rotation) @ world[:, hip]
        knee_world = np.asarray(ik.mid_rotation) @ world[:, knee]
        local[:, hip] = np.swapaxes(world[:, parents[hip]], -1, -2) @ hip_world
        local[:, knee] = np.swapaxes(hip_world, -1, -2) @ knee_world
        local[:, ankle] = np.swapaxes(knee_world, -1, -2) @ plan.ankle_rotations[:, side]

    # 4. The right hand, in the frame of the root's ground point and heading (the world once the
    # walk is over, which it is before the hand moves in): lifted and carried to the pre-grasp
    # pose, turned as in the grasp, then straight in along the approach direction.
    world, joints = character.forward(local, pelvis)
    turn = yaw_matrix(plan.heading)
    anchor = np.concatenate([plan.root_xy, np.zeros((T, 1))], axis=-1)
    relative = np.einsum("tji,tj->ti", turn, joints[:, wrist] - anchor)
    turn1 = yaw_matrix(np.asarray(heading1))
    anchor1 = np.r_[joints1[0, :2], 0.0]
    goal = turn1.T @ (joints1[wrist] - anchor1)
    finger_bases = [int(finger.joints[0]) for finger in body_model.fingers if finger.name != "thumb"]
    _, approach, _, _ = palm_frame(torch.as_tensor(joints1), int(wrist), finger_bases)  # into the object
    pregrasp = goal - pregrasp_distance * (turn1.T @ approach.numpy())
    after = times >= reach_start
    start_frame = int(np.argmax(after))  # where the hand leaves the reference, continuously
    carry = np.clip(progress / PREGRASP_AT, 0.0, 1.0)
    # Up (or down) first, forward later: the hand rises beside the body before it comes over the table.
    carried = np.stack([gait.minimum_jerk((carry - 0.3) / 0.7)] * 2 + [gait.minimum_jerk(carry / 0.7)], axis=-1)
    moving_in = gait.minimum_jerk((progress - PREGRASP_AT) / (ARRIVE_AT - PREGRASP_AT))[:, None]
    path = relative.copy()
    path[after] = (relative[start_frame] + carried * (pregrasp - relative[start_frame]) + moving_in * (goal - pregrasp))[after]
    wrist_target = anchor + np.einsum("tij,tj->ti", turn, path)
    # The hand turns into the grasp's orientation early, still beside the body, so that it comes
    # over the table and up to the object already turned as in the grasp.
    orientation_from = turn[start_frame].T @ world[start_frame, wrist]
    orientation = slerp(orientation_from, turn1.T @ world1[wrist], gait.minimum_jerk(carry / 0.6))
    wrist_world = np.where(after[:, None, None], turn @ orientation, world[:, wrist])
    # A straight arm bends its elbow backwards (hanging) or downwards (held out in front).
    elbow_out = -forward - np.array([0.0, 0.0, 0.5])
    elbow_out /= np.linalg.norm(elbow_out, axis=-1, keepdims=True)
    pole = bend_poles(joints[:, shoulder], joints[:, elbow], joints[:, wrist], elbow_out, 0.3)
    arm_local = local.copy()

    def place_wrist(wrist_target: np.ndarray) -> np.ndarray:
        """``local`` with the right arm solved (two-bone IK) for the wrist at (T, 3), turned to ``wrist_world``."""
        ik = geometry.two_bone_ik(joints[:, shoulder].copy(), joints[:, elbow].copy(), joints[:, wrist].copy(), wrist_target, pole)
        shoulder_world = np.asarray(ik.root_rotation) @ world[:, shoulder]
        elbow_world = np.asarray(ik.mid_rotation) @ world[:, elbow]
        placed = arm_local.copy()
        placed[:, shoulder] = np.swapaxes(world[:, parents[shoulder]], -1, -2) @ shoulder_world
        placed[:, elbow] = np.swapaxes(shoulder_world, -1, -2) @ elbow_world
        placed[:, wrist] = np.swapaxes(elbow_world, -1, -2) @ wrist_world
        return placed

    local = place_wrist(wrist_target)

    def clearance(local_frames: np.ndarray, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For the hand of ``frames`` (n,): how far (m) it dips below the table top +
        TABLE_CLEARANCE over its footprint; where it enters the object, how far it is below the
        object's top + TABLE_CLEARANCE over the object's footprint (lifting it by as much takes
        it over the object), else 0; and its voxel intersection volume with the object (m^3)."""
        _, _, vertices = character.forward(local_frames[frames], pelvis[frames], hand=True)
        table_dip, object_dip, volume = np.zeros(len(frames)), np.zeros(len(frames)), np.zeros(len(frames))
        if table is not None:
            from_centre = (vertices[..., :2] - np.asarray(table.center)) @ yaw_matrix(np.asarray(float(table.yaw)))[:2, :2]
            over = np.all(np.abs(from_centre) <= np.asarray(table.size) / 2 + TABLE_CLEARANCE, axis=-1)
            table_dip = np.where(over, table.height + TABLE_CLEARANCE - vertices[..., 2], 0.0).max(axis=-1).clip(min=0.0)
        if grasped is not None:
            obj, object_pose = grasped
            in_object = (vertices - object_pose[:3, 3]) @ object_pose[:3, :3]
            low, high = obj.mesh.bounds
            # Only frames whose hand box overlaps the object's box can intersect it.
            near = np.all((in_object.min(axis=1) <= high) & (in_object.max(axis=1) >= low), axis=-1)
            if near.any():
                volume[near] = geometry.intersection_volumes(np.ascontiguousarray(in_object[near]), hand_faces, obj.core_mesh)
            for k in np.flatnonzero(volume > 0):
                over = np.all((in_object[k, :, :2] >= low[:2] - TABLE_CLEARANCE) & (in_object[k, :, :2] <= high[:2] + TABLE_CLEARANCE), axis=-1)
                object_dip[k] = max(high[2] + TABLE_CLEARANCE - float(in_object[k, over, 2].min()), TABLE_CLEARANCE)
        return table_dip, object_dip, volume

    hand_faces = np.asarray(body_model.hand_faces.cpu().numpy(), dtype=np.int64)
    # The walk's last steps come close to the table, so the swinging hand is checked too.
    carrying = np.flatnonzero(progress < PREGRASP_AT)
    lift = np.zeros(T)
    for _ in range(3):
        # Where the carried hand would dip below the table top over its footprint, or into the
        # object, lift the wrist by as much, smoothly, and solve the arm again. Once the hand
        # moves in it is the target's hand moved back along its approach, as clear as the target.
        if table is None and grasped is None or len(carrying) == 0:
            break
        # Only a hand whose wrist is within a hand's length of the table or the object can touch it.
        wrist_now = wrist_target[carrying] + lift[carrying, None] * np.array([0.0, 0.0, 1.0])
        near = np.zeros(len(carrying), dtype=bool)
        if table is not None:
            near |= table.signed_distance(torch.as_tensor(wrist_now)).numpy() < HAND_REACH
        if grasped is not None:
            in_object = (wrist_now - grasped[1][:3, 3]) @ grasped[1][:3, :3]
            low, high = grasped[0].mesh.bounds
            near |= np.linalg.norm(np.maximum(low - in_object, 0.0) + np.maximum(in_object - high, 0.0), axis=-1) < HAND_REACH
        checked = carrying[near]
        if len(checked) == 0:
            break
        dip = np.zeros(T)
        table_dip, object_dip, _ = clearance(local, checked)
        dip[checked] = np.maximum(table_dip, object_dip)
        if not dip.any():
            break
        dip = np.max(np.stack([np.pad(dip, 4, mode="edge")[k : k + T] for k in range(9)]), axis=0)
        dip = np.mean(np.stack([np.pad(dip, 4, mode="edge")[k : k + T] for k in range(9)]), axis=0)
        # Lifted from the first frames on (the start pose stays as drawn), back down onto the path
        # at the pre-grasp pose.
        lift += dip * gait.minimum_jerk(times / 0.3) * (1 - gait.minimum_jerk((progress - (PREGRASP_AT - 0.12)) / 0.12))
        local = place_wrist(wrist_target + np.outer(lift, [0.0, 0.0, 1.0]))

    # 5. The head looks at the object, then settles into the target's head.
    world, joints = character.forward(local, pelvis)
    neck, head = ROLES.index("neck"), ROLES.index("head")
    face = world_std[head].T @ np.r_[heading_vector(np.zeros(())), 0.0]
    gaze = np.einsum("tij,j->ti", world[:, head], face)
    wanted = look_at[None] - joints[:, head]
    wanted /= np.linalg.norm(wanted, axis=-1, keepdims=True)
    full = matrix_to_axis_angle(rotation_between(gaze, wanted))
    angle = np.linalg.norm(full, axis=-1)
    look_weight = gait.minimum_jerk(times / 0.6) * (1 - gait.minimum_jerk((progress - 0.55) / 0.45))
    scale = look_weight * np.minimum(1.0, settings.look_limit / np.maximum(angle, 1e-9))
    half = axis_angle_to_matrix(full * (0.5 * scale)[:, None])
    local[:, neck] = _world_delta(local[:, neck], world[:, parents[neck]], half)
    local[:, head] = _world_delta(local[:, head], half @ world[:, neck], half)

    # 6. How the hand opens and closes: of the schedules of ``_hand_schedules``, the first whose
    # frames from the pre-grasp pose on keep the hand clear of the object and the table, else the
    # clearest. (The fingers move nothing else, so the rest of the motion stays as it is.)
    final_frames = np.flatnonzero(progress >= PREGRASP_AT)
    if (table is not None or grasped is not None) and len(final_frames):
        scores, tried = [], []
        for schedule in itertools.chain([first_schedule], hand_schedules):
            tried.append(schedule)
            trial = local.copy()
            trial[:, hand] = schedule
            table_dip, _, volume = clearance(trial, final_frames)
            # cm^3 inside the object, plus 1 per mm below the table top (without the margin).
            below = max(0.0, float(table_dip.max()) - TABLE_CLEARANCE)
            scores.append(float(volume.max()) * 1e6 + 1000.0 * below)
            # Good enough: clear of the table, and at most two 5 mm voxels (0.25 cm^3) more inside
            # the object than the target pose itself.
            if below == 0.0 and volume.max() <= volume[-1] + 0.25e-6:
                break
        local[:, hand] = tried[min(range(len(scores)), key=scores.__getitem__)]

    # 7. The pose vectors; the last frame is the target exactly. The joints are the body model's
    # own forward of the stored float32 X.
    rotations = torch.as_tensor(local, dtype=torch.float32)
    transl = torch.as_tensor(pelvis - root_rest, dtype=torch.float32)
    X = Pose.from_matrices(transl, rotations, skeleton.body_count).to_vector()
    X[-1] = target_pose.to_vector().to(X.dtype)
    model = character.shaped.model
    with torch.no_grad():
        joints_out = character.shaped.forward(Pose.from_vector(X.to(model.dtype), model)).joints
    return {
        "X": X.detach().cpu().numpy().astype(np.float32),
        "joints": joints_out.cpu().numpy().astype(np.float32),
        "contacts": plan.contacts.astype(np.float32),
        "plan": MotionPlan(num_frames=T, walk_time=walk_time, reach_start=reach_start, reach_time=reach_time),
    }


# ---- scenes, starts, and the sequence source -----------------------------------------------


def turn_pose(pose, yaw: float, shift: np.ndarray, root_rest: np.ndarray):
    """A rigid motion of the whole body: the pose turned by ``yaw`` (radians about +z, around the
    world origin) after moving it by ``shift`` (3,) m. Returns a new unbatched body.Pose."""
    from pykin_grasp.body.pose import Pose

    transl, rotations = _pose_arrays(pose)
    turn = yaw_matrix(np.asarray(yaw, dtype=np.float64))
    root_position = turn @ (transl + root_rest + shift)
    rotations = rotations.copy()
    rotations[0] = turn @ rotations[0]
    dtype = pose.transl.dtype
    return Pose.from_matrices(
        torch.as_tensor(root_position - root_rest, dtype=dtype),
        torch.as_tensor(rotations, dtype=dtype),
        pose.body_pose.shape[-2],
    )


@dataclass
class TargetGroup:
    """One target grasp, shared by the sequences of a group that start from different places.

    object_name / object_seed: the library object and its variant (``objects.load(name, seed)``).
    scene: ``objects.Scene`` (the object on its table, in the group's world).
    character: the body shape and what follows from it. target: ``grasp.GraspTarget``.
    seed: the group's seed. split: the split of every sequence of the group.
    """

    object_name: str
    object_seed: int
    scene: Any
    character: Character
    target: Any
    seed: int
    split: str


def _horizontal_clearance(points_xy: np.ndarray, table) -> np.ndarray:
    """(N,) horizontal distance (m, negative inside) of ground points (N, 2) to the nearest of the
    furniture's solids (a standing body is a column through every solid's height); inf: none."""
    from pykin_grasp.objects import boxes_signed_distance

    if table is None:
        return np.full(len(points_xy), np.inf)
    solids = table.solid_array()
    # at each solid's own mid-height the 3D distance to it is the horizontal one
    points = np.concatenate([np.repeat(points_xy[:, None], len(solids), axis=1), np.broadcast_to(solids[None, :, 2:3], (len(points_xy), len(solids), 1))], axis=-1)
    return boxes_signed_distance(points, solids).min(axis=-1)


def scene_depth(character: Character, X: np.ndarray, joints: np.ndarray, table) -> float:
    """Deepest (m) any vertex of the body's full mesh is inside the furniture's solids over the
    frames of a sequence (0 if none is inside, or no furniture).

    Args:
        character: the sequence's character. X: (T, D) its pose vectors. joints: (T, J, 3) their
            joints, m. table: an ``objects.Table`` in the same frame, or None.

    Only what can reach a solid is posed (by the body model): the frames with a joint within its
    reach of one (each joint's reach: its farthest vertex at rest, plus VERTEX_MARGIN for the
    stretch of skinning), and in them the vertices of those joints.
    """
    from pykin_grasp.body.pose import Pose
    from pykin_grasp.objects import boxes_signed_distance

    if table is None:
        return 0.0
    nearest, reach = _vertex_joints(character)
    solids = table.solid_array()
    joint_distance = boxes_signed_distance(np.asarray(joints, dtype=np.float64), solids)  # (T, J)
    within = joint_distance < reach
    frames = np.flatnonzero(within.any(axis=1))
    if not len(frames):
        return 0.0
    vertex_ids = np.flatnonzero(within[frames].any(axis=0)[nearest])
    model = character.shaped.model
    deepest = 0.0
    for chunk in np.array_split(frames, max(1, len(frames) // 32)):  # a few frames at a time: bounded memory
        pose = Pose.from_vector(torch.as_tensor(X[chunk], dtype=model.dtype, device=model.device), model)
        with torch.no_grad():
            vertices = character.shaped.mesh_vertices(pose, torch.as_tensor(vertex_ids)).vertices
        deepest = max(deepest, _deepest_inside(vertices.reshape(-1, 3).cpu().numpy(), solids))
    return deepest


def _deepest_inside(points: np.ndarray, solids: np.ndarray) -> float:
    """How deep (m) the deepest of ``points`` (N, 3) is inside any of the boxes ``solids`` (S, 7)
    (``Table.solid_array``), 0 if none is: the depth in a box is the distance to its nearest face,
    -(largest of |local| - half), which is all that is needed of ``boxes_signed_distance`` here
    and a few times cheaper (no rotation of all points at once, no distances outside)."""
    deepest = 0.0
    for cx, cy, cz, hx, hy, hz, yaw in solids:
        cos, sin = np.cos(yaw), np.sin(yaw)
        dx, dy = points[:, 0] - cx, points[:, 1] - cy
        excess = np.maximum(np.abs(cos * dx + sin * dy) - hx, np.abs(cos * dy - sin * dx) - hy)
        excess = np.maximum(excess, np.abs(points[:, 2] - cz) - hz)
        deepest = max(deepest, -float(excess.min()))
    return deepest


_VERTEX_JOINTS: dict[int, tuple[Any, np.ndarray, np.ndarray]] = {}


def _vertex_joints(character: Character) -> tuple[np.ndarray, np.ndarray]:
    """(V,) the nearest joint of each full-mesh vertex at rest, and (J,) each joint's reach, m:
    its farthest such vertex plus VERTEX_MARGIN (kept for the last few characters)."""
    cached = _VERTEX_JOINTS.get(id(character))
    if cached is not None and cached[0] is character:
        return cached[1], cached[2]
    with torch.no_grad():
        rest = character.shaped.rest_vertices()[0].double().cpu().numpy()
    joints = character.skeleton.rest
    nearest = torch.cdist(torch.from_numpy(rest), torch.from_numpy(joints)).argmin(dim=1).numpy()
    reach = np.zeros(len(joints))
    np.maximum.at(reach, nearest, np.linalg.norm(rest - joints[nearest], axis=1))
    if len(_VERTEX_JOINTS) >= 8:
        _VERTEX_JOINTS.pop(next(iter(_VERTEX_JOINTS)))
    _VERTEX_JOINTS[id(character)] = (character, nearest, reach + VERTEX_MARGIN)
    return nearest, reach + VERTEX_MARGIN


_OBJECT_CACHE: dict[tuple[str, int], Any] = {}
_OBJECT_CACHE_SIZE = 64
_BODY_CACHE: dict[tuple[str, str | None], Any] = {}


def _load_object(name: str, seed: int):
    """``objects.load(name, seed)``, kept for the last few variants (a group's starts share one)."""
    from pykin_grasp import objects

    key = (name, int(seed))
    if key not in _OBJECT_CACHE:
        if len(_OBJECT_CACHE) >= _OBJECT_CACHE_SIZE:
            _OBJECT_CACHE.pop(next(iter(_OBJECT_CACHE)))
        _OBJECT_CACHE[key] = objects.load(name, seed=int(seed))
    return _OBJECT_CACHE[key]


def load_body_model(settings: ProceduralSettings):
    """The body model of ``settings``, loaded once per process (Anny's first load takes a while)."""
    from pykin_grasp import body

    key = (settings.body, settings.model_path)
    if key not in _BODY_CACHE:
        kwargs = {} if settings.model_path is None else {"model_path": settings.model_path}
        _BODY_CACHE[key] = body.load(settings.body, **kwargs)
    return _BODY_CACHE[key]


def _target_quality(target) -> tuple[bool, float]:
    """(usable, voxel cm^3): a target is usable when its report says reached and its hand enters
    the object by at most MAX_TARGET_VOXEL_CM3."""
    voxel = float(target.report.penetration_voxel_cm3)
    return bool(target.report.reached and voxel <= MAX_TARGET_VOXEL_CM3), voxel


def furniture_of(seed: int, settings: ProceduralSettings = ProceduralSettings(), kind: str | None = None) -> tuple[str, tuple[float, float]]:
    """The furniture kind of the group seeded ``seed`` and its (min, max) top height, m: drawn
    with ``settings.furniture``'s shares by a generator of its own (so the kind of a seed does not
    depend on how the rest of the group is drawn); ``kind`` given: that kind and its heights."""
    kinds = [entry[0] for entry in settings.furniture]
    shares = np.array([float(entry[1]) for entry in settings.furniture])
    if not len(kinds) or np.any(shares < 0) or shares.sum() <= 0:
        raise ValueError(f"settings.furniture must hold (kind, share >= 0, (min, max)) with a positive total share, got {settings.furniture}")
    if kind is not None and kind not in kinds:
        raise ValueError(f"kind must be one of the settings' furniture {kinds}, got {kind!r}")
    index = kinds.index(kind) if kind is not None else int(np.random.default_rng([int(seed) % 2**63, 0x5CE7E]).choice(len(kinds), p=shares / shares.sum()))
    low, high = settings.furniture[index][2]
    low, high = max(float(low), settings.table_height[0]), min(float(high), settings.table_height[1])
    if low > high:
        raise ValueError(f"the {kinds[index]}'s heights {settings.furniture[index][2]} m lie outside table_height {settings.table_height} m")
    return kinds[index], (low, high)


def make_target_group(body_model, seed: int, settings: ProceduralSettings = ProceduralSettings(), kind: str | None = None) -> TargetGroup:
    """Draw an object and its variant, the furniture (``furniture_of``) and the object's placement
    on it, a body shape, and solve the target pose.

    A placement whose target pose is not usable (``report.reached`` False, which includes a body
    vertex more than 5 mm inside the furniture, or a hand that enters the object by more than
    MAX_TARGET_VOXEL_CM3) or out of reach (``target_pose`` raises) is redrawn, up to five times;
    then the least penetrating target found is kept. ``kind`` forces the furniture's kind.
    """
    from pykin_grasp import grasp, objects

    rng = np.random.default_rng(seed)
    names = list(settings.objects or objects.names())
    name = names[int(rng.integers(len(names)))]
    object_seed = int(rng.integers(2**31 - 1))
    obj = _load_object(name, object_seed)
    shape = body_model.random_shapes(1, seed=int(seed % 2**31))[0]
    kind, heights = furniture_of(seed, settings, kind)
    best = None
    for _ in range(5):
        scene = objects.place_on_table(
            obj,
            distance=float(rng.uniform(0.9, 1.5)),
            direction=float(rng.uniform(-np.pi, np.pi)),
            height=float(rng.uniform(*heights)),
            yaw=float(rng.uniform(-np.pi, np.pi)),
            seed=int(seed % 2**31),
            kind=kind,
        )
        try:
            solved = grasp.target_pose(body_model, scene, shape=shape, seed=int(seed % 2**31), settings=grasp.GraspSettings(**dict(settings.grasp)))
        except ValueError:  # out of reach for this character: draw another placement
            continue
        usable, voxel = _target_quality(solved)
        if best is None or (usable, -voxel) > (best[0], -best[1]):
            best = (usable, voxel, scene, solved)
        if usable:
            break
    if best is None:
        raise ValueError(f"no reachable placement of {name!r} for this character in 5 draws (seed {seed})")
    _, _, placed, target = best
    return TargetGroup(name, object_seed, placed, character_of(body_model, shape), target, int(seed), settings.split.split_of(name, int(seed)))


def standing_pose_at(character: Character, root_xy: np.ndarray, heading: float, rotations: np.ndarray | None = None):
    """The standing pose (``rotations``, (R, 3, 3): the character's standing rotations, or varied
    ones) with its pelvis above ``root_xy`` (2,) m, turned to face ``heading`` (radians). Returns
    an unbatched body.Pose."""
    from pykin_grasp.body.pose import Pose

    skeleton = character.skeleton
    rotations = character.standing_rotations if rotations is None else rotations
    dtype = character.shape.dtype
    pose = Pose.from_matrices(torch.as_tensor(character.standing_transl, dtype=dtype), torch.as_tensor(rotations, dtype=dtype), skeleton.body_count)
    pelvis = character.standing_joints[0]
    # The standing pose faces heading 0, so turning it by ``heading`` makes it face ``heading``.
    turned = turn_pose(pose, heading, np.array([-pelvis[0], -pelvis[1], 0.0]), skeleton.rest[0])
    return turn_pose(turned, 0.0, np.array([root_xy[0], root_xy[1], 0.0]), skeleton.rest[0])


def _start_pose(character: Character, root_xy: np.ndarray, heading: float, rng: np.random.Generator, settings: ProceduralSettings):
    """The standing pose at ``root_xy`` (2,) at ``heading`` (radians), with randomly varied arms."""
    from pykin_grasp.body.model import ROLES

    rotations = character.standing_rotations.copy()
    for role, size in (("left_shoulder", 1.0), ("right_shoulder", 1.0), ("left_elbow", 1.2), ("right_elbow", 1.2)):
        joint = ROLES.index(role)
        rotations[joint] = rotations[joint] @ axis_angle_to_matrix(rng.uniform(-1, 1, 3) * (settings.arm_variation * size))
    return standing_pose_at(character, root_xy, heading, rotations)


def make_sequence(body_model, group: TargetGroup, seed: int, settings: ProceduralSettings = ProceduralSettings()) -> dict[str, Any]:
    """One sequence of ``group``'s grasp from a start drawn with ``seed``, in the canonical start
    frame (start root above the origin at heading 0, facing −Y). Returns a sequence dict
    (``data.format``; ``motion.Motion.from_item`` reads it).

    Raises:
        RuntimeError: no start of START_TRIES keeps every vertex of the body within
            VERTEX_TOLERANCE of outside the furniture in every frame.
    """
    rng = np.random.default_rng(seed)
    scene = group.scene
    # Each start's motion is checked against the furniture, vertex by vertex (``scene_depth``);
    # one with a vertex deeper than VERTEX_TOLERANCE is drawn again, the last try a short walk
    # from just behind the stance.
    best = None
    for attempt in range(START_TRIES):
        sequence, depth = _sequence_from_start(body_model, group, seed, rng, settings, behind=attempt == START_TRIES - 1)
        if best is None or depth < best[1]:
            best = (sequence, depth)
        if depth <= VERTEX_TOLERANCE:
            break
    if best[1] > VERTEX_TOLERANCE:
        raise RuntimeError(
            f"no start of {group.object_name!r} (group seed {group.seed}, sequence seed {seed}) in {START_TRIES} tries "
            f"keeps the body out of the {scene.table.kind}: the best goes {1000 * best[1]:.1f} mm in"
        )
    return best[0]


def _sequence_from_start(body_model, group: TargetGroup, seed: int, rng: np.random.Generator, settings: ProceduralSettings, behind: bool = False):
    """``make_sequence``'s sequence (recording ``seed``) from one start drawn by ``rng``
    (``behind``: just behind the stance point), and how deep (m) its body goes into the
    furniture (``scene_depth``)."""
    from pykin_grasp.motion import table_to_array

    scene, target = group.scene, group.target
    character = group.character
    root_rest = character.skeleton.rest[0]
    object_xy = scene.object_center()[:2]
    stand_xy = target.joints[0, :2].detach().double().cpu().numpy()
    side = float(heading_of(stand_xy - object_xy))
    # Draw starts around the object on the stance side; keep the first whose straight walk to
    # the stance point stays clear of the furniture's solids by a body's half width and a hanging
    # hand (0.35 m), up to the last 0.3 m before the stance, which is itself closer.
    count = 64
    distance = rng.uniform(*settings.start_distance, count)
    direction = side + rng.uniform(-np.radians(100), np.radians(100), count)
    candidates = object_xy + distance[:, None] * heading_vector(direction)
    along = np.linspace(0, 1, 24)[None, :, None]
    paths = candidates[:, None] + along * (stand_xy - candidates)[:, None]
    # (The start itself is never exempt: its hands hang where it stands.)
    near_stance = (np.linalg.norm(paths - stand_xy, axis=-1) < 0.3) & (along[..., 0] > 0)
    crossing = ((_horizontal_clearance(paths.reshape(-1, 2), scene.table) < 0.35).reshape(count, -1) & ~near_stance).any(axis=1)
    if (~crossing).any() and not behind:
        start_xy = candidates[int(np.argmax(~crossing))]
    else:  # every draw crossed the furniture: start just behind the stance point
        start_xy = stand_xy + 0.4 * (stand_xy - object_xy) / max(np.linalg.norm(stand_xy - object_xy), 1e-9)
    heading = float(rng.uniform(-np.pi, np.pi))
    start_pose = _start_pose(character, start_xy, heading, rng, settings)

    # Into the start frame: the start root above the origin, at heading 0.
    shift = np.array([-start_xy[0], -start_xy[1], 0.0])
    start_pose = turn_pose(start_pose, -heading, shift, root_rest)
    target_pose = turn_pose(target.pose, -heading, shift, root_rest)
    unturn = yaw_matrix(np.asarray(-heading))
    to_start = np.eye(4)
    to_start[:3, :3] = unturn
    to_start[:3, 3] = unturn @ shift
    object_pose = to_start @ scene.object_pose
    look_at = (to_start @ np.r_[scene.object_center(), 1.0])[:3]
    table = scene.table
    if table is not None:
        center = unturn[:2, :2] @ (np.asarray(table.center) + shift[:2])
        table = table.moved(center, float(table.yaw - heading))

    motion = synthesize_motion(body_model, character, start_pose, target_pose, look_at, rng, settings, table=table, grasped=(group.scene.obj, object_pose))
    depth = scene_depth(character, motion["X"], motion["joints"], table)
    return {
        "X": motion["X"],
        "joints": motion["joints"],
        "contacts": motion["contacts"],
        "bone_lengths": character.bone_lengths.astype(np.float32),
        "shape": character.shape.detach().cpu().numpy().astype(np.float32),
        "body_backend": str(body_model.backend),
        "body_gender": str(getattr(body_model, "gender", None) or "neutral"),
        "object_name": group.object_name,
        "object_source": "procedural",
        "object_seed": int(group.object_seed),
        "object_mesh": "",
        "object_pose": object_pose.astype(np.float32),
        "table": table_to_array(table),
        "target_X": motion["X"][-1].copy(),
        "seed": int(seed),
        "length": int(motion["X"].shape[0]),
        "split": group.split,
    }, depth


# Draws of one sequence before a dataset gives up on it: derived start seeds, then another group
# (of the same furniture kind) for the last two.
RETRIES_PER_SEQUENCE = 5


class ProceduralSource:
    """The procedural generator as a ``storage.SequenceSource`` for ``build_dataset``.

    Sequence ``i`` of a run seeded ``s`` belongs to group ``i // starts_per_target``, whose scene
    and target come from ``sequence_seed(s, first index of the group)``; its start from
    ``sequence_seed(s, i)``. The body model loads lazily, once per process.
    """

    def __init__(self, settings: ProceduralSettings = ProceduralSettings()) -> None:
        if settings.starts_per_target < 1:
            raise ValueError(f"starts_per_target must be >= 1, got {settings.starts_per_target}")
        self.settings = settings
        self._group: TargetGroup | None = None

    def __getstate__(self) -> dict[str, Any]:
        return {"settings": self.settings, "_group": None}

    def describe(self) -> dict[str, Any]:
        return {"kind": "procedural", "version": 3, "settings": self.settings.to_json()}

    def generate(self, base_seed: int, indices: Sequence[int]) -> Iterator[dict[str, Any]]:
        body_model = load_body_model(self.settings)
        per_group = self.settings.starts_per_target
        for index in indices:
            group_seed = sequence_seed(base_seed, (index // per_group) * per_group)
            if self._group is None or self._group.seed != group_seed:
                self._group = make_target_group(body_model, group_seed, self.settings)
            yield self._sequence(body_model, sequence_seed(base_seed, index))

    def _sequence(self, body_model, seed: int) -> dict[str, Any]:
        """Sequence ``seed`` of the current group; where no start of it keeps the body clear of
        the furniture, starts drawn from seeds derived from ``seed``, then (rarely: a stance the
        furniture hems in) on a target group of the same furniture kind drawn from a derived seed,
        so that one hard scene never stops a dataset and every sequence stays clear."""
        group = self._group
        failure = None
        for retry in range(RETRIES_PER_SEQUENCE):
            if retry == RETRIES_PER_SEQUENCE - 2:
                # the same kind of furniture, so the kinds' shares stay as the settings say
                group = make_target_group(body_model, sequence_seed(group.seed, retry), self.settings, kind=group.scene.table.kind)
            try:
                return make_sequence(body_model, group, seed if retry == 0 else sequence_seed(seed, retry), self.settings)
            except RuntimeError as error:
                failure = error
        raise RuntimeError(f"{failure} (and {RETRIES_PER_SEQUENCE - 1} redraws from derived seeds)")
