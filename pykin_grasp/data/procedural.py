"""The procedural grasp-motion generator: open objects, the default body model, no licensed data.

One sequence: the character stands in a varied pose (arms, heading) 0.3–2.5 m from an object
on a table (``objects.place_on_table``), walks and turns towards it with planted feet (the
footsteps of ``gait.plan_gait``; legs solved by ``geometry.two_bone_ik``; pelvis sway and bob),
and reaches and grasps: the wrist follows a minimum-jerk path (in the body's heading frame) into
the target pose of ``grasp.target_pose`` while the hand opens and then closes on the object and
the head looks at it. The last frame is the target pose exactly. 30 fps; the length follows from
the distance and the turns (about 1.5–5 s).

Target poses cost most of the time, so one target (scene, shape, grasp) is shared by
``starts_per_target`` consecutive sequences that start from different places and poses; the
split follows the seed of that group (so no scene is in two splits) and the object.

Every sequence is finally expressed in the project's start frame: the start root at the origin
(horizontally), facing +y.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, Iterator, Sequence

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from . import gait
from .format import FPS
from .splits import SplitRule
from .storage import sequence_seed

MAX_SECONDS = 5.0  # longest sequence the generator aims for
# Held-out objects of the procedural library, mirroring GOAL's GRAB split.
PROCEDURAL_SPLIT = SplitRule(test_objects=("camera", "binoculars"), val_objects=("toothpaste",), val_fraction=0.05, test_fraction=0.05)


@dataclass(frozen=True)
class ProceduralSettings:
    """What the generator varies, and how much.

    body: the body-model backend (``body.load`` name). model_path: its files (SMPL-X only).
    objects: library object names to draw from (None = all of ``objects.names()``); each is
        ``objects.load(name)`` (seed 0), so a sequence's ``object_name`` and ``object_pose`` give
        its object back exactly.
    start_distance: (min, max) horizontal distance of the start root from the object, m.
    table_height: (min, max) table-top height, m.
    starts_per_target: sequences that share one target pose (different starts).
    reach_time: (min, max) seconds of the reach.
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
    start_distance: tuple[float, float] = (0.3, 2.5)
    table_height: tuple[float, float] = (0.6, 1.0)
    starts_per_target: int = 8
    reach_time: tuple[float, float] = (0.9, 1.3)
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


# ---- rotations ---------------------------------------------------------------------------


def _slerp(a: np.ndarray, b: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """Per-frame slerp of rotation matrices: a, b (T, N, 3, 3) or (N, 3, 3); weight (T,)."""
    T = len(weight)
    a = np.broadcast_to(a, (T,) + a.shape[-3:])
    b = np.broadcast_to(b, (T,) + b.shape[-3:])
    rel = Rotation.from_matrix(np.einsum("tnji,tnjk->tnik", a, b).reshape(-1, 3, 3)).as_rotvec().reshape(T, -1, 3)
    step = Rotation.from_rotvec((rel * weight[:, None, None]).reshape(-1, 3)).as_matrix().reshape(T, -1, 3, 3)
    return a @ step


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(T, 3, 3) the smallest rotations taking unit vectors a (T, 3) to b (T, 3)."""
    axis = np.cross(a, b)
    sin = np.linalg.norm(axis, axis=-1)
    cos = np.sum(a * b, axis=-1)
    angle = np.arctan2(sin, cos)
    axis = np.where(sin[:, None] > 1e-9, axis / np.maximum(sin, 1e-12)[:, None], 0.0)
    return Rotation.from_rotvec(axis * angle[:, None]).as_matrix()


def _axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    return Rotation.from_rotvec(np.asarray(axis) * np.asarray(angle)[..., None]).as_matrix()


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

    def forward(self, local: np.ndarray, root_position: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World rotations (T, R, 3, 3) and joint positions (T, J, 3) of local rotations
        (T, R, 3, 3) (world-aligned, as ``body.kinematics``) with the root at (T, 3)."""
        T, J = len(local), len(self.parents)
        world = np.empty_like(local)
        positions = np.empty((T, J, 3))
        world[:, 0] = local[:, 0]
        positions[:, 0] = root_position
        for joint in range(1, J):
            parent = self.parents[joint]
            offset = self.rest[joint] - self.rest[parent]
            positions[:, joint] = positions[:, parent] + world[:, parent] @ offset
            if joint < self.rotation_count:
                world[:, joint] = world[:, parent] @ local[:, joint]
        return world, positions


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
    """What the generator needs of one body model and shape, computed once (the body model's
    forward rebuilds its rest skeleton on every call, which dominates otherwise).

    shape: (S,) the shape. skeleton: its joint tree. bone_lengths: (K,) metres.
    standing_transl (3,), standing_rotations (R, 3, 3): ``body_model.standing_pose(shape)``.
    standing_world (R, 3, 3), standing_joints (J, 3): its world rotations and joints.
    standing_heading: the heading (radians) the standing pose faces.
    """

    shape: torch.Tensor
    skeleton: Skeleton
    bone_lengths: np.ndarray
    standing_transl: np.ndarray
    standing_rotations: np.ndarray
    standing_world: np.ndarray
    standing_joints: np.ndarray
    standing_heading: float


def character_of(body_model, shape: torch.Tensor) -> Character:
    """The ``Character`` of ``body_model`` with ``shape`` (S,)."""
    skeleton = _skeleton(body_model, shape)
    transl, rotations = _pose_arrays(body_model.standing_pose(shape))
    world, joints = skeleton.forward(rotations[None], (transl + skeleton.rest[0])[None])
    l_hip, r_hip = body_model.leg_chains[0][0], body_model.leg_chains[1][0]
    with torch.no_grad():
        bone_lengths = body_model.bone_lengths(shape)[0].double().cpu().numpy()
    return Character(
        shape=shape,
        skeleton=skeleton,
        bone_lengths=bone_lengths,
        standing_transl=transl,
        standing_rotations=rotations,
        standing_world=world[0],
        standing_joints=joints[0],
        standing_heading=float(gait.heading_of(_forward_direction(joints[0], l_hip, r_hip))),
    )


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


def _bend_poles(root: np.ndarray, mid: np.ndarray, end: np.ndarray, fallback: np.ndarray, reach: float) -> np.ndarray:
    """Pole points (T, 3) for two_bone_ik that keep the chain's current bend plane (so a chain that
    already reaches its target is left as it is), or bend towards ``fallback`` (T, 3) unit
    directions where the chain is nearly straight."""
    axis = end - root
    axis /= np.maximum(np.linalg.norm(axis, axis=-1, keepdims=True), 1e-12)
    out = mid - root
    out -= np.sum(out * axis, axis=-1, keepdims=True) * axis
    size = np.linalg.norm(out, axis=-1, keepdims=True)
    direction = np.where(size > 0.01, out / np.maximum(size, 1e-12), fallback)
    return mid + reach * direction


# ---- one sequence --------------------------------------------------------------------------


@dataclass(frozen=True)
class MotionPlan:
    """Timing of one sequence (seconds): the walk, and the reach that may overlap its end."""

    num_frames: int
    walk_time: float
    reach_start: float
    reach_time: float


def synthesize_motion(
    body_model,
    character: Character,
    start_pose,
    target_pose,
    look_at: np.ndarray,
    rng: np.random.Generator,
    settings: ProceduralSettings = ProceduralSettings(),
    gait_settings: gait.GaitSettings = gait.GaitSettings(),
) -> dict[str, Any]:
    """Walk, turn, reach and grasp from ``start_pose`` to ``target_pose`` (unbatched body.Pose).

    Args:
        body_model: the body model both poses belong to. character: ``character_of`` its shape.
        start_pose / target_pose: feet on the ground; the target's last frame is matched exactly.
        look_at: (3,) the point the head turns towards (the object), m.
        rng: draws the reach time and which foot leads.

    Returns:
        dict with X (T, D) float32, joints (T, J, 3) float32, contacts (T, 2) float32 and
        plan (MotionPlan).
    """
    from pykin_grasp import geometry
    from pykin_grasp.body.model import ROLES
    from pykin_grasp.body.pose import Pose

    fps = FPS
    skeleton = character.skeleton
    (l_hip, l_knee, l_ankle, l_foot), (r_hip, r_knee, r_ankle, r_foot) = body_model.leg_chains
    shoulder, elbow, wrist = body_model.arm_chain
    parents = skeleton.parents
    root_rest = skeleton.rest[0]
    transl0, rot0 = _pose_arrays(start_pose)
    transl1, rot1 = _pose_arrays(target_pose)
    world0, joints0 = skeleton.forward(rot0[None], (transl0 + root_rest)[None])
    world1, joints1 = skeleton.forward(rot1[None], (transl1 + root_rest)[None])
    world0, joints0, world1, joints1 = world0[0], joints0[0], world1[0], joints1[0]
    world_std, joints_std = character.standing_world, character.standing_joints
    # Headings are measured from the hips, so any backend's rest facing works.
    yaw_std = character.standing_heading
    heading0 = float(gait.heading_of(_forward_direction(joints0, l_hip, r_hip)))
    heading1 = float(gait.heading_of(_forward_direction(joints1, l_hip, r_hip)))
    unturn = gait.yaw_matrix(-yaw_std)
    foot_offsets = np.stack([unturn @ (joints_std[a] - np.r_[joints_std[0, :2], 0.0]) for a in (l_ankle, r_ankle)])
    foot_rotations = np.stack([unturn @ world_std[a] for a in (l_ankle, r_ankle)])

    steps, step_time = gait.walk_duration(joints0[0, :2], heading0, joints1[0, :2], heading1, gait_settings)
    walk_time = steps * step_time
    reach_time = float(rng.uniform(*settings.reach_time))
    # Keep the whole sequence within MAX_SECONDS: a long walk gets a brisker reach.
    reach_time = max(0.6, min(reach_time, (MAX_SECONDS - walk_time) / 0.55))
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
    reach = gait.minimum_jerk((times - reach_start) / reach_time)
    overall = gait.minimum_jerk(times / times[-1])

    # 1. The reference pose: every joint on its way from the start to the target.
    local = _slerp(rot0, rot1, reach)
    legs = [l_hip, l_knee, l_ankle, l_foot, r_hip, r_knee, r_ankle, r_foot]
    local[:, legs] = _slerp(rot0[legs], rot1[legs], overall)
    hand = np.arange(1 + skeleton.body_count, skeleton.rotation_count)
    reach_progress = np.clip((times - reach_start) / reach_time, 0.0, 1.0)
    opened = _slerp(rot0[hand], np.broadcast_to(np.eye(3), rot0[hand].shape), gait.minimum_jerk(reach_progress / 0.55))
    local[:, hand] = _slerp(opened, np.broadcast_to(rot1[hand], opened.shape), gait.minimum_jerk((reach_progress - 0.5) / 0.5))
    # The root: the planned heading, the pelvis tilt of start and target blended.
    tilt0 = gait.yaw_matrix(-(heading0 - yaw_std)) @ rot0[0]
    tilt1 = gait.yaw_matrix(-(heading1 - yaw_std)) @ rot1[0]
    local[:, 0] = gait.yaw_matrix(plan.heading - yaw_std) @ _slerp(tilt0[None], tilt1[None], reach)[:, 0]
    pelvis = np.empty((T, 3))
    pelvis[:, :2] = plan.root_xy
    pelvis[:, 2] = joints0[0, 2] + (joints1[0, 2] - joints0[0, 2]) * reach + plan.bob

    # 2. Arm swing while walking, opposite to the legs, fading out as the reach begins.
    world, joints = skeleton.forward(local, pelvis)
    right_axis = np.einsum("tij,j->ti", gait.yaw_matrix(plan.heading - yaw_std), unturn @ gait.yaw_matrix(yaw_std) @ np.array([1.0, 0.0, 0.0]))
    phase = times / step_time
    step_index = np.minimum(phase.astype(int), plan.num_steps - 1)
    envelope = gait.minimum_jerk(times / 0.4) * gait.minimum_jerk((walk_time - times) / 0.4) * (1 - reach)
    # The left arm comes forward while the right leg swings; -cos over a step keeps the swing
    # continuous across steps, since the sign flips with the swinging foot.
    stride_sign = np.where(np.asarray(plan.step_feet)[step_index] == 1, 1.0, -1.0)
    swing = settings.arm_swing * envelope * stride_sign * -np.cos(np.pi * (phase - np.floor(phase)))
    for side_shoulder, sign in ((ROLES.index("left_shoulder"), 1.0), (shoulder, -1.0)):
        delta = _axis_angle(right_axis, sign * swing)
        local[:, side_shoulder] = _world_delta(local[:, side_shoulder], world[:, parents[side_shoulder]], delta)

    # 3. Legs: each ankle onto its planned footprint (pelvis lowered where a leg would not reach).
    world, joints = skeleton.forward(local, pelvis)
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
    forward = np.stack([-np.sin(plan.heading), np.cos(plan.heading), np.zeros(T)], axis=-1)
    for hip, knee, ankle, side in ((l_hip, l_knee, l_ankle, 0), (r_hip, r_knee, r_ankle, 1)):
        pole = _bend_poles(joints[:, hip], joints[:, knee], joints[:, ankle], forward, 0.3)
        ik = geometry.two_bone_ik(joints[:, hip].copy(), joints[:, knee].copy(), joints[:, ankle].copy(), plan.ankles[:, side].copy(), pole)
        hip_world = np.asarray(ik.root_rotation) @ world[:, hip]
        knee_world = np.asarray(ik.mid_rotation) @ world[:, knee]
        local[:, hip] = np.swapaxes(world[:, parents[hip]], -1, -2) @ hip_world
        local[:, knee] = np.swapaxes(hip_world, -1, -2) @ knee_world
        local[:, ankle] = np.swapaxes(knee_world, -1, -2) @ plan.ankle_rotations[:, side]

    # 4. The right wrist on a minimum-jerk path (in the heading frame) into the target.
    world, joints = skeleton.forward(local, pelvis)
    turn = gait.yaw_matrix(plan.heading)
    relative = np.einsum("tji,tj->ti", turn, joints[:, wrist] - pelvis)
    goal = gait.yaw_matrix(heading1).T @ (joints1[wrist] - joints1[0])
    path = relative.copy()
    after = times >= reach_start
    start_frame = int(np.argmax(after))  # where the path leaves the reference, continuously
    path[after] = relative[start_frame] + reach[after, None] * (goal - relative[start_frame])
    wrist_target = pelvis + np.einsum("tij,tj->ti", turn, path)
    # A straight arm bends its elbow backwards (hanging) or downwards (held out in front).
    elbow_out = -forward - np.array([0.0, 0.0, 0.5])
    elbow_out /= np.linalg.norm(elbow_out, axis=-1, keepdims=True)
    pole = _bend_poles(joints[:, shoulder], joints[:, elbow], joints[:, wrist], elbow_out, 0.3)
    ik = geometry.two_bone_ik(joints[:, shoulder].copy(), joints[:, elbow].copy(), joints[:, wrist].copy(), wrist_target, pole)
    shoulder_world = np.asarray(ik.root_rotation) @ world[:, shoulder]
    elbow_world = np.asarray(ik.mid_rotation) @ world[:, elbow]
    local[:, shoulder] = np.swapaxes(world[:, parents[shoulder]], -1, -2) @ shoulder_world
    local[:, elbow] = np.swapaxes(shoulder_world, -1, -2) @ elbow_world
    local[:, wrist] = np.swapaxes(elbow_world, -1, -2) @ world[:, wrist]  # the hand keeps its orientation

    # 5. The head looks at the object, then settles into the target's head.
    world, joints = skeleton.forward(local, pelvis)
    neck, head = ROLES.index("neck"), ROLES.index("head")
    face = world_std[head].T @ np.array([-np.sin(yaw_std), np.cos(yaw_std), 0.0])
    gaze = np.einsum("tij,j->ti", world[:, head], face)
    wanted = look_at[None] - joints[:, head]
    wanted /= np.linalg.norm(wanted, axis=-1, keepdims=True)
    full = Rotation.from_matrix(_rotation_between(gaze, wanted)).as_rotvec()
    angle = np.linalg.norm(full, axis=-1)
    look_weight = gait.minimum_jerk(times / 0.6) * (1 - gait.minimum_jerk((reach_progress - 0.55) / 0.45))
    scale = look_weight * np.minimum(1.0, settings.look_limit / np.maximum(angle, 1e-9))
    half = Rotation.from_rotvec(full * (0.5 * scale)[:, None]).as_matrix()
    local[:, neck] = _world_delta(local[:, neck], world[:, parents[neck]], half)
    local[:, head] = _world_delta(local[:, head], half @ world[:, neck], half)

    # 6. The pose vectors; the last frame is the target exactly. The joints come from the float32
    # X itself, through the same world-aligned kinematics as the body model's forward (which
    # the tests check), without its per-call rebuild of the rest skeleton and hand skinning.
    rotations = torch.as_tensor(local, dtype=torch.float32)
    transl = torch.as_tensor(pelvis - root_rest, dtype=torch.float32)
    X = Pose.from_matrices(transl, rotations, skeleton.body_count).to_vector()
    X[-1] = target_pose.to_vector().to(X.dtype)
    stored = Pose.from_vector(X.double(), body_model)
    _, joints_out = skeleton.forward(stored.rotation_matrices().numpy(), stored.transl.numpy() + root_rest)
    return {
        "X": X.detach().cpu().numpy().astype(np.float32),
        "joints": joints_out.astype(np.float32),
        "contacts": plan.contacts.astype(np.float32),
        "plan": MotionPlan(num_frames=T, walk_time=walk_time, reach_start=reach_start, reach_time=reach_time),
    }


# ---- scenes, starts, and the sequence source -----------------------------------------------


def turn_pose(pose, yaw: float, shift: np.ndarray, root_rest: np.ndarray):
    """A rigid motion of the whole body: the pose turned by ``yaw`` (radians about +z, around the
    world origin) after moving it by ``shift`` (3,) m. Returns a new unbatched body.Pose."""
    from pykin_grasp.body.pose import Pose

    transl, rotations = _pose_arrays(pose)
    turn = gait.yaw_matrix(yaw)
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
class GraspScene:
    """One target pose, shared by the sequences of a group.

    object_name: the library object. scene: ``objects.Scene`` (object on its table).
    character: the body shape and what follows from it. target: ``grasp.GraspTarget``.
    seed: the group's seed. split: the split of every sequence of the group.
    """

    object_name: str
    scene: Any
    character: Character
    target: Any
    seed: int
    split: str


def _inside_table(points_xy: np.ndarray, table, margin: float) -> np.ndarray:
    """(N,) whether points (N, 2) lie within ``margin`` m of the table's footprint."""
    if table is None:
        return np.zeros(len(points_xy), dtype=bool)
    local = (points_xy - np.asarray(table.center)) @ gait.yaw_matrix(table.yaw)[:2, :2]
    half = np.asarray(table.size) / 2 + margin
    return np.all(np.abs(local) <= half, axis=-1)


_OBJECT_CACHE: dict[str, Any] = {}
_BODY_CACHE: dict[tuple[str, str | None], Any] = {}


def _load_object(name: str):
    from pykin_grasp import objects

    if name not in _OBJECT_CACHE:
        _OBJECT_CACHE[name] = objects.load(name)
    return _OBJECT_CACHE[name]


def load_body_model(settings: ProceduralSettings):
    """The body model of ``settings``, loaded once per process (Anny's first load takes a while)."""
    from pykin_grasp import body

    key = (settings.body, settings.model_path)
    if key not in _BODY_CACHE:
        kwargs = {} if settings.model_path is None else {"model_path": settings.model_path}
        _BODY_CACHE[key] = body.load(settings.body, **kwargs)
    return _BODY_CACHE[key]


def make_grasp_scene(body_model, seed: int, settings: ProceduralSettings = ProceduralSettings()) -> GraspScene:
    """Draw an object, its placement on a table, a body shape, and solve the target pose.

    A placement whose target pose is only a best effort (``report.reached`` False) or out of
    reach (``target_pose`` raises) is redrawn, up to three times; the last best effort is kept.
    """
    from pykin_grasp import grasp, objects

    rng = np.random.default_rng(seed)
    names = list(settings.objects or objects.names())
    name = names[int(rng.integers(len(names)))]
    obj = _load_object(name)
    shape = body_model.random_shapes(1, seed=int(seed % 2**31))[0]
    target = None
    for _ in range(3):
        scene = objects.place_on_table(
            obj,
            distance=float(rng.uniform(0.9, 1.5)),
            direction=float(rng.uniform(-np.pi, np.pi)),
            height=float(rng.uniform(*settings.table_height)),
            yaw=float(rng.uniform(-np.pi, np.pi)),
            seed=int(seed % 2**31),
        )
        try:
            solved = grasp.target_pose(body_model, scene, shape=shape, seed=int(seed % 2**31), settings=grasp.GraspSettings(**dict(settings.grasp)))
        except ValueError:  # out of reach for this character: draw another placement
            continue
        placed, target = scene, solved
        if target.report.reached:
            break
    if target is None:
        raise ValueError(f"no reachable placement of {name!r} for this character in 3 draws (seed {seed})")
    return GraspScene(name, placed, character_of(body_model, shape), target, int(seed), settings.split.split_of(name, int(seed)))


def _start_pose(character: Character, root_xy: np.ndarray, heading: float, rng: np.random.Generator, settings: ProceduralSettings):
    """The standing pose at ``root_xy`` (2,) facing ``heading``, with randomly varied arms."""
    from pykin_grasp.body.model import ROLES
    from pykin_grasp.body.pose import Pose

    transl, rotations = character.standing_transl, character.standing_rotations.copy()
    skeleton = character.skeleton
    for role, size in (("left_shoulder", 1.0), ("right_shoulder", 1.0), ("left_elbow", 1.2), ("right_elbow", 1.2)):
        joint = ROLES.index(role)
        rotations[joint] = rotations[joint] @ _axis_angle(rng.uniform(-1, 1, 3), np.array(settings.arm_variation * size))
    dtype = character.shape.dtype
    pose = Pose.from_matrices(torch.as_tensor(transl, dtype=dtype), torch.as_tensor(rotations, dtype=dtype), skeleton.body_count)
    pelvis = character.standing_joints[0]
    turned = turn_pose(pose, heading - character.standing_heading, np.array([-pelvis[0], -pelvis[1], 0.0]), skeleton.rest[0])
    return turn_pose(turned, 0.0, np.array([root_xy[0], root_xy[1], 0.0]), skeleton.rest[0])


def make_sequence(body_model, group: GraspScene, seed: int, settings: ProceduralSettings = ProceduralSettings()) -> dict[str, Any]:
    """One sequence of ``group``'s grasp from a start drawn with ``seed``, in the start frame
    (start root at the origin facing +y). Returns a sequence dict (``data.format``)."""
    rng = np.random.default_rng(seed)
    scene, target = group.scene, group.target
    character = group.character
    root_rest = character.skeleton.rest[0]
    object_xy = scene.object_center()[:2]
    stand_xy = target.joints[0, :2].detach().double().cpu().numpy()
    side = float(gait.heading_of(stand_xy - object_xy))
    # Draw starts around the object on the stance side; keep the first whose straight walk to
    # the stance point stays clear of the table (with a body's margin).
    count = 64
    distance = rng.uniform(*settings.start_distance, count)
    direction = side + rng.uniform(-np.radians(100), np.radians(100), count)
    candidates = object_xy + distance[:, None] * np.stack([-np.sin(direction), np.cos(direction)], axis=-1)
    along = np.linspace(0, 1, 24)[None, :, None]
    paths = candidates[:, None] + along * (stand_xy - candidates)[:, None]
    crossing = _inside_table(paths.reshape(-1, 2), scene.table, 0.25).reshape(count, -1).any(axis=1)
    if (~crossing).any():
        start_xy = candidates[int(np.argmax(~crossing))]
    else:  # every draw crossed the table: start just behind the stance point
        start_xy = stand_xy + 0.4 * (stand_xy - object_xy) / max(np.linalg.norm(stand_xy - object_xy), 1e-9)
    heading = float(rng.uniform(-np.pi, np.pi))
    start_pose = _start_pose(character, start_xy, heading, rng, settings)

    # Into the start frame: the start root at the origin, facing +y.
    shift = np.array([-start_xy[0], -start_xy[1], 0.0])
    start_pose = turn_pose(start_pose, -heading, shift, root_rest)
    target_pose = turn_pose(target.pose, -heading, shift, root_rest)
    to_start = np.eye(4)
    to_start[:3, :3] = gait.yaw_matrix(-heading)
    to_start[:3, 3] = gait.yaw_matrix(-heading) @ shift
    object_pose = to_start @ scene.object_pose
    look_at = (to_start @ np.r_[scene.object_center(), 1.0])[:3]

    motion = synthesize_motion(body_model, character, start_pose, target_pose, look_at, rng, settings)
    table = scene.table
    return {
        "X": motion["X"],
        "joints": motion["joints"],
        "contacts": motion["contacts"],
        "bone_lengths": character.bone_lengths.astype(np.float32),
        "shape": character.shape.detach().cpu().numpy().astype(np.float32),
        "object_name": group.object_name,
        "object_pose": object_pose.astype(np.float32),
        "table": np.full(3, np.nan, np.float32) if table is None else np.array([table.height, *table.size], np.float32),
        "target_X": motion["X"][-1].copy(),
        "seed": int(seed),
        "length": int(motion["X"].shape[0]),
        "split": group.split,
    }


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
        self._group: GraspScene | None = None

    def __getstate__(self) -> dict[str, Any]:
        return {"settings": self.settings, "_group": None}

    def describe(self) -> dict[str, Any]:
        return {"kind": "procedural", "version": 1, "settings": self.settings.to_json()}

    def generate(self, base_seed: int, indices: Sequence[int]) -> Iterator[dict[str, Any]]:
        body_model = load_body_model(self.settings)
        per_group = self.settings.starts_per_target
        for index in indices:
            group_seed = sequence_seed(base_seed, (index // per_group) * per_group)
            if self._group is None or self._group.seed != group_seed:
                self._group = make_grasp_scene(body_model, group_seed, self.settings)
            yield make_sequence(body_model, self._group, sequence_seed(base_seed, index), self.settings)
