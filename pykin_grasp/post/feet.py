"""p2: foot skating removed by two-bone IK on the legs (paper III.B, Fig. 2), and a contact
labeller for motions that carry no contact probabilities.

Per foot: the contact frames are grouped into runs; each run's foot joint is pinned to one
position (the first frame's for the run holding the first frame, the last frame's for the run
holding the last frame, else the run's mean moved into the leg's reach along the ground). A run
holding an end of the motion that the body walks out of reach of is split, with a step
between its two pins. In every run frame the hip-knee-foot chain (ankle fixed) is solved for
the pin in the knee-ankle-foot plane (``body.limb.solve_limb`` with the hinge axis, one
compiled call for all frames of a leg). The swing spans between are extended by the adjacent
contact frames, mean-filtered and blended onto the corrected frames (eqs. 8-9) -- unless the
blend would accelerate the foot harder than the data's feet ever do (a gliding foot pinned
moves at full speed up to the frame the pin holds it: it pops): such a swing becomes a step
from pin to pin (minimum-jerk progress, a sin^2 arc), leaving and meeting each pin at rest,
solved by the same IK, and made long enough for its distance by taking frames from the runs
beside it where the other foot stands. Only the hip and knee rotations of the two legs change.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch

from pykin_grasp import rotations
from pykin_grasp.body.limb import hinge_plane_normals, solve_limb, world_rotations
from pykin_grasp.body.model import ROLES
from pykin_grasp.motion import Motion
from pykin_grasp.post._common import PARENTS, check_motion, local_rotations, slot_columns

__all__ = [
    "ContactGroup",
    "FootSkatingReport",
    "fix_foot_skating",
    "fix_foot_skating_with_report",
    "foot_contact_groups",
    "label_foot_contacts",
]

LEG_CHAINS = tuple(tuple(ROLES.index(f"{side}_{part}") for part in ("hip", "knee", "ankle", "foot")) for side in ("left", "right"))
FEET = tuple(chain[3] for chain in LEG_CHAINS)


@dataclass(frozen=True)
class ContactGroup:
    """One run of consecutive contact frames of one foot.

    foot: 0 left, 1 right. start, stop: frames start..stop-1. position: (3,) where the foot
    joint is pinned during the run, metres.
    """

    foot: int
    start: int
    stop: int
    position: np.ndarray


@dataclass(frozen=True)
class FootSkatingReport:
    """What p2 did.

    groups: the contact runs and their pinned positions.
    contact_frames: (2,) contact frames per foot (left, right).
    unreached_frames: driven frames (a run's or a step's) whose target the leg could not
        reach (it then points at it).
    pin_shift_m: largest move of a middle run's pin from its mean into the leg's reach, metres.
    short_swings: steps between two pins that stayed shorter than their distance needs (their
        runs had no frame to give without leaving a frame step with both feet moving): they
        take the cosine profile, whose peak is lower, and may still accelerate harder.
    max_foot_shift_m: largest move of a foot joint, metres.
    seconds: wall time of the stage.
    """

    groups: tuple[ContactGroup, ...]
    contact_frames: tuple[int, int]
    unreached_frames: int
    pin_shift_m: float
    short_swings: int
    max_foot_shift_m: float
    seconds: float


def _runs(flags: np.ndarray) -> list[tuple[int, int]]:
    """(start, stop) of each run of True in a (T,) bool array."""
    padded = np.concatenate([[False], flags, [False]])
    edges = np.flatnonzero(padded[1:] != padded[:-1])
    return list(zip(edges[::2].tolist(), edges[1::2].tolist()))


def foot_contact_groups(contacts, feet, threshold: float = 0.5) -> list[ContactGroup]:
    """The contact runs of each foot and the position each is pinned to (paper III.B, step 1).

    Args:
        contacts: (T, 2) contact probabilities or labels (left, right) in [0, 1].
        feet: (T, 2, 3) foot joint positions, metres.
        threshold: a frame is in contact where its probability is > threshold.
    Returns:
        the groups, left foot first, in time order. A run holding the first frame is pinned
        where the foot is in the first frame, one holding the last frame where it is in the
        last frame (a run holding both: the last frame, the target pose), every other run at
        its frames' mean position.
    """
    contacts = np.asarray(contacts, dtype=np.float64)
    feet = np.asarray(feet, dtype=np.float64)
    T = len(contacts)
    groups = []
    for foot in range(2):
        for start, stop in _runs(contacts[:, foot] > threshold):
            if stop == T:
                position = feet[T - 1, foot]
            elif start == 0:
                position = feet[0, foot]
            else:
                position = feet[start:stop, foot].mean(axis=0)
            groups.append(ContactGroup(foot=foot, start=start, stop=stop, position=position.copy()))
    return groups


def _blend_spans(old: np.ndarray, spans: list[tuple[int, int]], new_first: np.ndarray, new_last: np.ndarray) -> np.ndarray:
    """Eqs. 8-9 on rotations, for several spans at once.

    Each span (first, last) covers frames first..last of ``old`` (M, 3, 3), its first and last
    frames being the adjacent contact frames (or the motion's ends). Its old rotations are
    mean-filtered (size 3, ends kept), then carried onto the corrected ``new_first[s]`` and
    ``new_last[s]`` (S, 3, 3): the left offset taking the first frame onto ``new_first`` applied
    to all (eq. 8), then what is left at the far end spread linearly in angle (eq. 9).
    Returns (sum of span lengths, 3, 3) rotations, spans concatenated in order.
    """
    frames = np.concatenate([np.arange(first, last + 1) for first, last in spans])
    span_of = np.concatenate([np.full(last - first + 1, s) for s, (first, last) in enumerate(spans)])
    offsets = np.cumsum([0] + [last - first + 1 for first, last in spans])
    position = np.arange(len(frames)) - offsets[span_of]
    length = offsets[1:] - offsets[:-1]
    is_end = (position == 0) | (position == length[span_of] - 1)
    values = old[frames]
    previous = np.where(is_end, np.arange(len(frames)), np.arange(len(frames)) - 1)
    following = np.where(is_end, np.arange(len(frames)), np.arange(len(frames)) + 1)
    smooth = rotations.orthonormalize((values[previous] + values + values[following]) / 3.0)
    smooth[is_end] = values[is_end]
    heads, tails = offsets[:-1], offsets[1:] - 1
    shifted = (new_first @ np.swapaxes(smooth[heads], -1, -2))[span_of] @ smooth  # eq. 8
    rest = rotations.matrix_to_axis_angle(new_last @ np.swapaxes(shifted[tails], -1, -2))  # eq. 9
    weights = position / np.maximum(length[span_of] - 1, 1)
    return rotations.axis_angle_to_matrix(weights[:, None] * rest[span_of]) @ shifted


def _knee_axes(joints: np.ndarray, chain) -> np.ndarray:
    """(N, 3) normals of the knee-ankle-foot planes (the knee's hinge axis)."""
    _, knee, ankle, foot = chain
    return hinge_plane_normals(joints[:, knee], joints[:, ankle], joints[:, foot])


def _reach_of(joints: np.ndarray, chain, axes: np.ndarray) -> np.ndarray:
    """(N,) farthest hip-to-foot distance of the chain solved in the knee-ankle-foot plane: the
    in-plane reach |H'K| + |KF| of the projected hip, with the hip's height h over the plane."""
    hip, knee, _, foot = chain
    upper = joints[:, hip] - joints[:, knee]
    height = np.sum(upper * axes, axis=-1)
    in_plane = np.sqrt(np.maximum(np.sum(upper**2, axis=-1) - height**2, 0.0))
    lower = np.linalg.norm(joints[:, foot] - joints[:, knee], axis=-1)
    return np.sqrt((in_plane + lower) ** 2 + height**2)


def _into_reach(position: np.ndarray, hips: np.ndarray, reach: np.ndarray, iterations: int = 64) -> np.ndarray:
    """The pin moved (by projections onto the most violated ball) into every frame's reach
    ``|pin - hip_t| <= reach_t``; unchanged when it already is. It moves along the ground (onto
    the ball's circle at the pin's height) where that circle exists: a pin lifted towards the hip
    would plant the foot in the air."""
    position = position.copy()
    for _ in range(iterations):
        offset = position - hips
        distance = np.linalg.norm(offset, axis=-1)
        excess = distance - reach
        worst = int(np.argmax(excess))
        if excess[worst] <= 0.0:
            break
        rise, across = offset[worst, 2], np.linalg.norm(offset[worst, :2])
        if reach[worst] > abs(rise) and across > 0.0:
            position[:2] = hips[worst, :2] + offset[worst, :2] * (np.sqrt(reach[worst] ** 2 - rise**2) / across)
        else:
            position = hips[worst] + offset[worst] * (reach[worst] / distance[worst])
    return position


# How much a knee jump between two frames of a driven stretch weighs against the knee's distance
# from its own place in one frame: a side switch is taken only where the two mirror solutions
# (nearly) meet, never as a pop of the knee.
_KNEE_JUMP_WEIGHT = 10.0
# A solution whose knee bends backwards (against the leg's own flexion by more than the
# tolerance, radians) costs as much as a knee 1 m from its place: it is taken only where the
# other one bends backwards too.
_BACKWARDS_COST_M = 1.0
_BACKWARDS_TOLERANCE = np.radians(2.0)


def _knee_flexion_axis(knee_local: np.ndarray) -> np.ndarray:
    """(3,) unit axis, in the thigh's frame, about which the knee flexes: the mean of the knee's
    local rotation vectors ``knee_local`` (N, 3, 3) (the bent frames weigh most). A knee is a
    hinge, so this is its axis however the leg is placed; (0, 0, 0) for a knee never bent."""
    vectors = np.asarray(rotations.matrix_to_axis_angle(knee_local)).sum(axis=0)
    size = np.linalg.norm(vectors)
    return vectors / size if size > 1e-9 else np.zeros(3)


def _pick_sides(offset: np.ndarray, knees: np.ndarray, stretch: np.ndarray) -> np.ndarray:
    """(N,) which of the two solutions (0 or 1) each frame takes: the sequence of least cost
    (Viterbi over the two sides), a frame's cost its knee's distance from its own place
    (``offset`` (2, N), metres), a frame step's the knee's jump between the picked solutions
    (``knees`` (2, N, 3)) times ``_KNEE_JUMP_WEIGHT``; consecutive frames of one ``stretch`` (N,)
    are joined, a new stretch starts free."""
    count = offset.shape[1]
    total = offset[:, 0].copy()
    back = np.zeros((count, 2), dtype=np.int64)
    for t in range(1, count):
        if stretch[t] != stretch[t - 1]:
            back[t] = int(np.argmin(total))
            total = total.min() + offset[:, t]
            continue
        jump = np.linalg.norm(knees[:, None, t] - knees[None, :, t - 1], axis=-1)  # [now, before]
        paths = total[None, :] + _KNEE_JUMP_WEIGHT * jump
        back[t] = np.argmin(paths, axis=1)
        total = paths[np.arange(2), back[t]] + offset[:, t]
    pick = np.zeros(count, dtype=np.int64)
    pick[-1] = int(np.argmin(total))
    for t in range(count - 1, 0, -1):
        pick[t - 1] = back[t, pick[t]]
    return pick


def mirror_leg_solutions(local, chain, targets, world, joints, axis):
    """Both mirror solutions of the hip-knee-foot ``chain`` (ankle fixed) solved in the hinge
    plane normal to ``axis`` (N, 3) onto ``targets`` (N, 3), as one compiled call: the frames
    twice, a side point on each side of the hip-target line. -> ``body.limb.LimbSolution`` of 2N
    rows (the first N on one side, the next N on the other)."""
    hip, knee, _, foot = chain
    across = np.cross(axis, targets - joints[:, hip])
    across /= np.maximum(np.linalg.norm(across, axis=-1, keepdims=True), 1e-12)
    sides = np.concatenate([joints[:, knee] + 0.3 * across, joints[:, knee] - 0.3 * across])
    twice = lambda a: np.concatenate([a, a])  # noqa: E731
    return solve_limb(
        twice(local), (hip, knee, foot), twice(targets), world=twice(world), joints=twice(joints), parents=PARENTS,
        hinge_axis=twice(axis), hinge_side=sides,
    )


def _solve_leg(local, chain, targets, world, joints, axis, stretch, flexion_axis):
    """The hip-knee-foot chain (ankle fixed) solved in the knee-ankle-foot plane, per frame the
    one of the two mirror in-plane solutions that keeps the knee where it was and bends it the
    leg's way (about ``flexion_axis`` (3,), :func:`_knee_flexion_axis`), along a driven stretch
    without a jump (:func:`_pick_sides`); both solutions from :func:`mirror_leg_solutions`.

    Neither the chain's own in-plane bend nor one side per stretch can decide it: the foot joint
    lies ahead of the ankle, so the hip-knee-foot chain passes through straight while the knee
    stays bent (at a stretched leg's heel strike and push-off, several times over a stretch of
    plants and the steps between them), and the solution bent the knee's way changes side
    there; the two solutions meet at that frame, so following the knee switches without a jump.
    Nor can a sign of the thigh-shank angle about the plane's normal: at push-off the foot turns
    out of the shank's plane and the normal swings off the knee's axis.

    stretch: (N,) the stretch of consecutive driven frames each frame belongs to.
    """
    hip, knee, ankle, foot = chain
    count = len(targets)
    both = mirror_leg_solutions(local, chain, targets, world, joints, axis)
    knees = both.mid.reshape(2, count, 3).copy()
    # a frame whose foot already is on its pin (the first and last frames of the motion) keeps
    # its pose exactly (the solve would give it back to rounding): both sides are its own knee
    at_pin = np.linalg.norm(targets - joints[:, foot], axis=-1) < 1e-7
    knees[:, at_pin] = joints[at_pin, knee]
    offset = np.linalg.norm(knees - joints[None, :, knee], axis=-1)
    flexion = (np.asarray(rotations.matrix_to_axis_angle(both.local[:, knee])) @ flexion_axis).reshape(2, count)
    offset = offset + np.where(flexion < -_BACKWARDS_TOLERANCE, _BACKWARDS_COST_M, 0.0)
    offset[:, at_pin] = 0.0
    pick = _pick_sides(offset, knees, np.asarray(stretch))
    rows = pick * count + np.arange(count)
    return LimbPick(local=np.where(at_pin[:, None, None, None], local, both.local[rows]), reached=both.reached[rows] | at_pin)


@dataclass(frozen=True)
class LimbPick:
    """The picked leg solutions: local (N, R, 3, 3) rotations and reached (N,) flags."""

    local: np.ndarray
    reached: np.ndarray


# The largest foot acceleration a step between two pins may take, m/s^2: the 99.9th percentile
# of the foot joints' accelerations over a generated procedural set (make-dataset --n 64
# --seed 1 --starts-per-target 8: 46.4; its 99.5th 40.7), so that p2's steps accelerate no
# harder than the data's.
MAX_FOOT_ACCELERATION_M_S2 = 46.0
# Peak accelerations of a swing over time tau: the minimum-jerk profile's 10 sqrt(3)/3 d / tau^2
# along the step (d), and the arc's 2 pi^2 h / tau^2 up and down (h its height).
_MINIMUM_JERK_PEAK = 10.0 * np.sqrt(3.0) / 3.0
# The swing's arc, as the procedural gait lifts its feet: 3 cm for a short step to 8 cm for one
# of 0.8 m or more, and never more than half the step (a foot re-planted 1 cm away barely lifts).
_CLEARANCE_M = (0.03, 0.08)


def _minimum_jerk(u: np.ndarray) -> np.ndarray:
    return u**3 * (10.0 - 15.0 * u + 6.0 * u**2)


def _arc_height(step_m: float) -> float:
    low, high = _CLEARANCE_M
    return min(low + (high - low) * min(1.0, step_m / 0.8), 0.5 * step_m)


def _swing_frames(start: np.ndarray, end: np.ndarray, fps: float, max_acceleration: float) -> int:
    """Frame steps a swing from pin ``start`` to pin ``end`` (3,) needs so that neither its
    minimum-jerk progress nor its arc accelerates the foot past ``max_acceleration`` (their peaks
    added, with 10 % to spare for the discrete second differences)."""
    distance = float(np.linalg.norm(end - start))
    peak = _MINIMUM_JERK_PEAK * distance + 2.0 * np.pi**2 * _arc_height(float(np.linalg.norm((end - start)[:2])))
    return int(np.ceil(fps * np.sqrt(1.1 * peak / max_acceleration)))


def _widen_swings(groups: list[ContactGroup], feet: np.ndarray, T: int, fps: float, max_acceleration: float) -> tuple[list[ContactGroup], int]:
    """The runs shortened so that every swing between two pins of a foot that p2 steps (one
    whose blend would jump, :func:`_blend_jump`) is long enough for its step
    (:func:`_swing_frames`): a swing too short takes frames from the end of the run before
    it and the start of the run after it, the longer first, while each keeps a frame, a run
    holding the motion's first or last frame keeps it, and the other foot stands over the frame
    given up and its neighbour in the run (a step is never bought with a frame step on which
    both feet move). Pins stay where they are.

    Returns the runs (time order per foot) and how many swings stayed too short.
    """
    contact = np.zeros((T, 2), dtype=bool)
    for group in groups:
        contact[group.start : group.stop, group.foot] = True
    runs = {foot: [[g.start, g.stop, g.position] for g in groups if g.foot == foot] for foot in range(2)}
    short = 0
    for foot in range(2):
        other = contact[:, 1 - foot]
        for a, b in zip(runs[foot][:-1], runs[foot][1:]):
            blended = _blend_jump(ContactGroup(foot, *a), ContactGroup(foot, *b), feet, foot, fps) <= BLEND_SHARE * max_acceleration
            need = 0 if blended else _swing_frames(a[2], b[2], fps, max_acceleration)
            while b[0] - a[1] + 1 < need:
                # the frame a run gives up, and its neighbour that stays in the run
                can_a = a[1] - a[0] > 1 and other[a[1] - 2 : a[1]].all()
                can_b = b[1] - b[0] > 1 and other[b[0] : b[0] + 2].all()
                if not (can_a or can_b):
                    short += 1
                    break
                if can_a and (not can_b or a[1] - a[0] >= b[1] - b[0]):
                    a[1] -= 1
                    contact[a[1], foot] = False
                else:
                    contact[b[0], foot] = False
                    b[0] += 1
    widened = [ContactGroup(foot=foot, start=start, stop=stop, position=position) for foot in range(2) for start, stop, position in runs[foot]]
    return widened, short


# A swing is blended while its estimated acceleration (:func:`_blend_jump`) stays under this
# share of the bound: the estimate follows the foot's positions, the blend its leg's rotations
# (mean-filtered), which land up to twice as hard at a pin (procedural walks slid in the tests).
BLEND_SHARE = 0.5


def _blend_jump(a: ContactGroup, b: ContactGroup, feet: np.ndarray, foot: int, fps: float) -> float:
    """How hard (m/s^2) the swing between runs ``a`` and ``b`` would accelerate the foot if it
    were blended (eqs. 8-9): where it leaves or meets a pin, the blend carries the foot's own
    velocity there plus the spread of the change of its offset from the pins, all gained or lost
    in one frame; in between, the foot's own accelerations."""
    steps = b.start - a.stop + 1
    spread = ((b.position - feet[b.start, foot]) - (a.position - feet[a.stop - 1, foot])) * fps / steps
    leaving = (feet[a.stop, foot] - feet[a.stop - 1, foot]) * fps + spread
    meeting = (feet[b.start, foot] - feet[b.start - 1, foot]) * fps + spread
    own = feet[a.stop - 1 : b.start + 1, foot]
    inside = np.linalg.norm(own[2:] - 2.0 * own[1:-1] + own[:-2], axis=-1).max(initial=0.0) * fps**2
    return float(max(np.linalg.norm(leaving) * fps, np.linalg.norm(meeting) * fps, inside))


def _foot_paths(groups: list[ContactGroup], feet: np.ndarray, T: int, fps: float, max_acceleration: float) -> tuple[np.ndarray, np.ndarray]:
    """Where p2 puts each foot joint: on its pin through a run; and between two runs whose
    blended swing would accelerate the foot harder than ``max_acceleration`` (:func:`_blend_jump`:
    a glide pinned moves at full speed up to the frame the pin holds it), a step from the one
    pin to the next instead: minimum-jerk progress along the
    chord (at rest at both pins) and a sin^2 arc of :func:`_arc_height` (a sine's arc would
    land the foot with pi h / tau of vertical speed). Such a step carries no jump however far
    the pin is from where the foot was or however fast it glided there.

    Returns (T, 2, 3) targets and (T, 2) flags of the frames they drive (the runs and the steps);
    the other frames' leg rotations are blended.
    """
    paths = feet.copy()
    driven = np.zeros((T, 2), dtype=bool)
    for foot in range(2):
        runs = [g for g in groups if g.foot == foot]
        for run in runs:
            paths[run.start : run.stop, foot] = run.position
            driven[run.start : run.stop, foot] = True
        for a, b in zip(runs[:-1], runs[1:]):
            if _blend_jump(a, b, feet, foot, fps) <= BLEND_SHARE * max_acceleration:
                continue
            steps = b.start - a.stop + 1
            u = (np.arange(1, steps) / steps)[:, None]
            step = b.position - a.position
            frames = slice(a.stop, b.start)
            height = _arc_height(float(np.linalg.norm(step[:2])))
            need = _swing_frames(a.position, b.position, fps, max_acceleration)
            if steps >= need:
                progress = _minimum_jerk(u)
            else:
                # a step its runs could not lengthen (the other foot would have had to move
                # too): the cosine profile peaks 15 % lower (pi^2 / 2 against 5.77), the arc lower
                progress = 0.5 * (1.0 - np.cos(np.pi * u))
                height *= (steps / need) ** 2
            paths[frames, foot] = a.position + progress * step
            paths[frames, foot, 2] += height * np.sin(np.pi * u[:, 0]) ** 2
            driven[frames, foot] = True
    return paths, driven


def _middle_pin(foot: int, start: int, stop: int, feet: np.ndarray, joints: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """(3,) the pin of a run in the middle of the motion: its frames' mean foot position, moved
    into the leg's reach in every one of them (:func:`_into_reach`)."""
    chain, frames = LEG_CHAINS[foot], slice(start, stop)
    reach = _reach_of(joints[frames], chain, axes[frames]) - 1e-5
    return _into_reach(feet[frames, foot].mean(axis=0), joints[frames, chain[0]], reach)


# How far beyond the leg's reach an end's pin may lie before its run is split, m: a leg pointed
# at a pin this close leaves its foot sliding by no more (the data's own plants, slid by a few
# mm in the tests, stay whole).
SPLIT_EXCESS_M = 0.02


def _split_end_run(group: ContactGroup, feet, joints, axes, contact: np.ndarray, T: int, fps: float, max_acceleration: float) -> list[ContactGroup]:
    """A run holding the motion's first (or last) frame keeps that frame's pin, but the body may
    walk out of the leg's reach of it while the run lasts (the network plants the foot early
    and glides on): then the run is split, the part the leg reaches keeping the end's pin, the
    rest a middle run of its own, with a step between them (:func:`_swing_frames` long) taken
    while the other foot stands (``contact`` (T, 2), the runs' frames): at the last frame in
    reach that allows it (the first, for a run holding the last frame). A run the leg reaches
    throughout, or one no such step fits, is returned as it is.
    """
    if group.start == 0 and group.stop == T:
        return [group]
    chain, frames = LEG_CHAINS[group.foot], slice(group.start, group.stop)
    reach = _reach_of(joints[frames], chain, axes[frames]) - 1e-5
    ok = np.linalg.norm(group.position - joints[frames, chain[0]], axis=-1) <= reach + SPLIT_EXCESS_M
    if ok.all():
        return [group]
    other = contact[:, 1 - group.foot]
    if group.start == 0:
        # the end's pin holds frames 0..held-1, the step covers held-1..held+steps-1
        for held in range(int(np.argmin(ok)), 0, -1):
            position = _middle_pin(group.foot, min(held + 2, group.stop - 2), group.stop, feet, joints, axes)
            steps = _swing_frames(group.position, position, fps, max_acceleration)
            if group.stop - (held + steps - 1) >= 2 and other[held - 1 : held + steps].all():
                rest = (held + steps - 1, group.stop)
                middle = ContactGroup(group.foot, rest[0], rest[1], _middle_pin(group.foot, *rest, feet, joints, axes))
                return [ContactGroup(group.foot, 0, held, group.position), middle]
        return [group]
    # the end's pin holds frames held..T-1, the step covers held-steps..held
    for held in range(group.start + len(ok) - int(np.argmin(ok[::-1])), T):
        position = _middle_pin(group.foot, group.start, max(held - 2, group.start + 2), feet, joints, axes)
        steps = _swing_frames(group.position, position, fps, max_acceleration)
        if held - steps + 1 - group.start >= 2 and other[held - steps : held + 1].all():
            rest = (group.start, held - steps + 1)
            middle = ContactGroup(group.foot, rest[0], rest[1], _middle_pin(group.foot, *rest, feet, joints, axes))
            return [middle, ContactGroup(group.foot, held, T, group.position)]
    return [group]


def fix_foot_skating_with_report(
    motion: Motion, threshold: float = 0.5, max_acceleration: float = MAX_FOOT_ACCELERATION_M_S2
) -> tuple[Motion, FootSkatingReport]:
    """:func:`fix_foot_skating` and its :class:`FootSkatingReport`."""
    started = time.perf_counter()
    check_motion(motion, "fix_foot_skating")
    if motion.contacts is None:
        raise ValueError(
            "fix_foot_skating needs the motion's foot contacts (T, 2); this motion has none: label them first, "
            "e.g. motion.replace(contacts=pykin_grasp.post.label_foot_contacts(motion))"
        )
    if isinstance(threshold, bool) or not isinstance(threshold, (int, float)) or not 0.0 <= threshold < 1.0:
        raise ValueError(f"threshold must be a number in [0, 1), got {threshold!r}")
    if isinstance(max_acceleration, bool) or not isinstance(max_acceleration, (int, float)) or not 0.0 < max_acceleration < np.inf:
        raise ValueError(f"max_acceleration must be a number > 0 (m/s^2), got {max_acceleration!r}")
    X = motion.X
    T = len(X)
    local = local_rotations(X)
    joints = motion.joints.double().numpy()
    world = world_rotations(local, PARENTS)
    feet = joints[:, list(FEET)]
    groups = foot_contact_groups(motion.contacts.numpy(), feet, threshold)
    leg_joints = [joint for chain in LEG_CHAINS for joint in chain[:2]]  # left hip, knee, right hip, knee
    leg_local = local[:, leg_joints].copy()
    unreached, pin_shift = 0, 0.0
    axes = [_knee_axes(joints, chain) for chain in LEG_CHAINS]
    pinned = []
    labelled = np.zeros((T, 2), dtype=bool)
    for group in groups:
        labelled[group.start : group.stop, group.foot] = True
    for group in groups:
        if 0 < group.start and group.stop < T:
            # a middle run's mean may lie beyond a straight leg's reach in some of its frames:
            # the pin moves the least it must to be reachable in all of them
            position = _middle_pin(group.foot, group.start, group.stop, feet, joints, axes[group.foot])
            pin_shift = max(pin_shift, float(np.linalg.norm(position - group.position)))
            pinned.append(ContactGroup(foot=group.foot, start=group.start, stop=group.stop, position=position))
        else:
            pieces = _split_end_run(group, feet, joints, axes[group.foot], labelled, T, motion.fps, float(max_acceleration))
            labelled[group.start : group.stop, group.foot] = False
            for piece in pieces:  # (the other foot's split sees this step)
                labelled[piece.start : piece.stop, group.foot] = True
            pinned += pieces
    pinned, short_swings = _widen_swings(pinned, feet, T, motion.fps, float(max_acceleration))
    contact = np.zeros((T, 2), dtype=bool)
    for group in pinned:
        contact[group.start : group.stop, group.foot] = True
    targets, driven = _foot_paths(pinned, feet, T, motion.fps, float(max_acceleration))
    spans, span_first, span_last = [], [], []
    for side, chain in enumerate(LEG_CHAINS):
        hip, knee, _, foot = chain
        frames = np.flatnonzero(driven[:, side])
        if len(frames) == 0:
            continue
        # 2. every driven frame of this leg (its runs and the steps between) in one compiled
        # call, in the knee-ankle-foot plane; the knee kept on its own side along each stretch
        # of consecutive driven frames
        stretch = np.cumsum(np.diff(np.concatenate([[-2], frames])) > 1)
        solution = _solve_leg(
            local[frames], chain, targets[frames, side], world[frames], joints[frames], axes[side][frames], stretch, _knee_flexion_axis(local[:, knee])
        )
        unreached += int((~solution.reached).sum())
        leg_local[frames, 2 * side] = solution.local[:, hip]
        leg_local[frames, 2 * side + 1] = solution.local[:, knee]
        # 3. the swing spans not stepped (and those before the first run and after the last),
        # extended by their neighbouring frames (or the motion's ends)
        for start, stop in _runs(~driven[:, side]):
            first, last = max(start - 1, 0), min(stop, T - 1)
            for k in (2 * side, 2 * side + 1):
                spans.append((k * T + first, k * T + last))
                span_first.append(leg_local[first, k])
                span_last.append(leg_local[last, k])
    if spans:
        # all swing spans of both legs' hips and knees blended in one go (eqs. 8-9)
        by_joint = np.swapaxes(local[:, leg_joints], 0, 1).reshape(-1, 3, 3)
        blended = _blend_spans(by_joint, spans, np.stack(span_first), np.stack(span_last))
        flat = np.swapaxes(leg_local, 0, 1).reshape(-1, 3, 3).copy()
        flat[np.concatenate([np.arange(a, b + 1) for a, b in spans])] = blended
        leg_local = np.swapaxes(flat.reshape(4, T, 3, 3), 0, 1)
    # the motion's first and last frames are the given poses: a swing span reaching one ends on
    # its own rotation (eq. 9 with nothing left to spread) up to rounding, a run holding one is
    # pinned where its foot is: kept bit for bit
    leg_local[[0, T - 1]] = local[[0, T - 1]][:, leg_joints]
    new_joints = joints.copy()
    new_X = X.clone()
    for side, chain in enumerate(LEG_CHAINS):
        if not driven[:, side].any():
            continue
        hip, knee, ankle, foot = chain
        hip_local, knee_local = leg_local[:, 2 * side], leg_local[:, 2 * side + 1]
        # the leg's joints follow rigidly: the knee about the hip, the ankle and foot about the knee
        hip_world = world[:, PARENTS[hip]] @ hip_local
        knee_world = hip_world @ knee_local
        hip_turn = hip_world @ np.swapaxes(world[:, hip], -1, -2)
        knee_turn = knee_world @ np.swapaxes(world[:, knee], -1, -2)
        new_joints[:, knee] = joints[:, hip] + np.einsum("tij,tj->ti", hip_turn, joints[:, knee] - joints[:, hip])
        for joint in (ankle, foot):
            new_joints[:, joint] = new_joints[:, knee] + np.einsum("tij,tj->ti", knee_turn, joints[:, joint] - joints[:, knee])
        six_d = rotations.matrix_to_rotation_6d(np.stack([hip_local, knee_local], axis=1))
        new_X[:, slot_columns(hip)] = torch.from_numpy(six_d[:, 0]).float()
        new_X[:, slot_columns(knee)] = torch.from_numpy(six_d[:, 1]).float()
    new_X[[0, T - 1]] = X[[0, T - 1]]  # (and exactly: not through the 6D round trip)
    new_joints[[0, T - 1]] = joints[[0, T - 1]]
    seconds = time.perf_counter() - started
    report = FootSkatingReport(
        groups=tuple(pinned),
        contact_frames=(int(contact[:, 0].sum()), int(contact[:, 1].sum())),
        unreached_frames=unreached,
        pin_shift_m=pin_shift,
        short_swings=short_swings,
        max_foot_shift_m=float(np.linalg.norm(new_joints[:, list(FEET)] - feet, axis=-1).max()),
        seconds=seconds,
    )
    new_motion = motion.replace(X=new_X, joints=torch.from_numpy(new_joints).float())
    return new_motion.with_timing("p2", seconds), report


def fix_foot_skating(motion: Motion, threshold: float = 0.5, max_acceleration: float = MAX_FOOT_ACCELERATION_M_S2) -> Motion:
    """p2: the feet pinned where they are in contact, by two-bone IK on the legs (paper III.B).

    Args:
        motion: a Motion with ``contacts`` (T, 2) (left, right) probabilities or labels; a
            motion without them (e.g. ``interp``'s) is refused: label it with
            :func:`label_foot_contacts` first.
        threshold: contact where the probability is > threshold.
        max_acceleration: m/s^2, the hardest a step between two pins may accelerate the foot
            joint: a step too short for its distance takes frames from the runs beside it.
    Returns:
        the Motion with only the hips' and knees' rotations changed (every other entry of X
        equal), bone lengths kept, each contact frame's foot joint on its run's pinned
        position and each frame between two runs of a foot on the step between their pins,
        where the leg reaches them; its timings holding "p2". The joints are updated
        analytically (no body forward).
    Raises:
        ValueError: no contacts, a threshold outside [0, 1), max_acceleration not > 0, a motion
            of another layout; NaN/Inf are refused by the Motion itself.
    """
    return fix_foot_skating_with_report(motion, threshold, max_acceleration)[0]


def _merge_short_runs(labels: np.ndarray, smooth: int) -> None:
    """In place: per foot, runs (planted or not) shorter than ``smooth`` frames are merged into
    their neighbours (the motion's first and last runs are kept), so that one noisy frame does
    not split a plant."""
    for foot in range(labels.shape[1]):
        flags = labels[:, foot]
        for value in (True, False):
            for start, stop in _runs(flags == value):
                if stop - start < smooth and start > 0 and stop < len(flags):
                    flags[start:stop] = not value


def _cut_glides(labels: np.ndarray, feet: np.ndarray, travel_m: float, swing: int) -> None:
    """In place: a plant whose foot has glided farther than ``travel_m`` (horizontally, from where
    it began) is cut into two, the foot free for ``swing`` frames between (it steps to its new
    pin there)."""
    for foot in range(2):
        for start, stop in _runs(labels[:, foot]):
            anchor = start
            frame = start + 1
            while frame < stop:
                if np.linalg.norm(feet[frame, foot, :2] - feet[anchor, foot, :2]) > travel_m:
                    free = slice(frame, min(frame + swing, stop))
                    labels[free, foot] = False
                    anchor = free.stop
                    frame = free.stop
                frame += 1


# The farthest the body may travel over one plant of the feet's turns, m: a pin lies within
# the leg's reach from the hip, so a longer plant would lift its pin off the ground.
PLANT_TRAVEL_M = 0.45
# The plant (and step) of the feet's turns where the reach and the step's acceleration leave the
# choice: half a second, a walker's cadence of 120 steps/min.
STEP_FRAMES = 15


def _plant_frames(speed_m_s: float, fps: float, max_acceleration: float) -> int:
    """Frames of each plant when the feet take turns under a body moving at ``speed_m_s``.

    A longer plant makes a longer, slower step (the step between two plants of a foot covers
    2 x frames of travel over as many frame steps: its acceleration falls as 1 / frames), so
    each plant is as long as the leg's reach allows (the body travelling ``PLANT_TRAVEL_M``),
    but no longer than ``STEP_FRAMES`` where the steps need no more (a walker's ~120 steps/min)
    and at least 3 frames. At 1 m/s this is 13 frames, ~140 steps/min with 0.9 m strides."""
    reach = max(3, int(PLANT_TRAVEL_M * fps / max(speed_m_s, 1e-6)))
    needed = reach
    for frames in range(3, reach):
        step = np.array([2.0 * speed_m_s * frames / fps, 0.0, 0.0])
        if _swing_frames(np.zeros(3), step, fps, max_acceleration) <= frames:
            needed = frames
            break
    return min(reach, max(needed, STEP_FRAMES))


def _take_turns(labels: np.ndarray, pelvis_xy: np.ndarray, speed: np.ndarray, fps: float, max_acceleration: float) -> None:
    """In place: where neither foot is planted (both glide, as a network's feet do), the feet take
    turns, one planted while the other steps, each plant :func:`_plant_frames` long for the
    pelvis' speed there and sharing its last frame with the other foot's next plant (so that a
    foot stands at both ends of every frame step). The first plant starts on the frame before
    the span: the other foot's, where one foot's plant ends there, else the foot slower over the
    span's first frames."""
    T = len(labels)
    pelvis_speed = np.linalg.norm(np.gradient(pelvis_xy, axis=0), axis=-1) * fps if T > 1 else np.zeros(T)
    for start, stop in _runs(~labels.any(axis=1)):
        before = labels[start - 1] if start > 0 else np.zeros(2, dtype=bool)
        if before.sum() == 1:
            # the foot whose plant just ended (a glide cut, or the network's foot moving off)
            # steps first: the other foot stands, from that plant's last frame
            foot = int(np.argmin(before))
        else:
            foot = int(np.argmin(speed[start : start + 5].mean(axis=0)))
        t = max(start - 1, 0)
        while t < stop:
            frames = _plant_frames(float(pelvis_speed[t : t + 15].mean()), fps, max_acceleration)
            end = min(t + frames, stop, T - 1)
            labels[t : end + 1, foot] = True
            if end == t:
                break
            t, foot = end, 1 - foot


def _cover_steps(labels: np.ndarray, speed: np.ndarray) -> None:
    """In place: every frame step t -> t+1 gets a foot planted at both of its frames (one plant
    holds it still across the step), so that no step has both feet moving: where one plant ends
    and the other foot's begins on the next frame, the ending plant is kept one frame longer
    (or the beginning one starts a frame earlier) -- the foot whose extension does not join two
    plants of the same foot and that is the slower over the step; where neither foot is planted
    at either frame, the slower foot is planted at both."""
    T = len(labels)
    for t in range(T - 1):
        if (labels[t] & labels[t + 1]).any():
            continue
        options = []
        for foot in range(2):
            if labels[t, foot] and not labels[t + 1, foot]:
                joins = t + 2 < T and labels[t + 2, foot]
                options.append((joins, speed[t + 1, foot], foot, t + 1))
            elif labels[t + 1, foot] and not labels[t, foot]:
                joins = t > 0 and labels[t - 1, foot]
                options.append((joins, speed[t, foot], foot, t))
        if options:
            _, _, foot, frame = min(options)
            labels[frame, foot] = True
        else:
            foot = int(np.argmin(speed[t] + speed[t + 1]))
            labels[t : t + 2, foot] = True


def label_foot_contacts(
    motion: Motion,
    height_m: float = 0.03,
    speed_m_s: float = 0.2,
    smooth: int = 3,
    slower_foot: bool = False,
    travel_m: float | None = None,
    swing: int = 4,
    max_acceleration: float = MAX_FOOT_ACCELERATION_M_S2,
) -> torch.Tensor:
    """Foot contacts from the motion itself, as the data's labels mean them: a foot is planted
    where its joint is low and slow.

    Args:
        motion: any Motion.
        height_m: a foot is low within this height above its lowest position in the motion.
        speed_m_s: ... and slow below this speed (central differences at ``motion.fps``).
        smooth: runs shorter than this many frames (contact or not) are merged into their
            neighbours, so that one noisy frame does not split a plant.
        slower_foot: the rule for a motion whose feet both slide (a network's: on the
            procedural test split the model's feet move at 25 cm/s, and on a 3.2 m walk both
            glide at ~1 m/s, so that the speed rule alone finds almost no plant): where neither
            foot is planted the feet take turns, the slower one first, each plant as long as
            the pelvis' speed needs for the step between two plants of a foot to stay under
            ``max_acceleration`` (14 frames at 1 m/s, a cadence of ~130 steps/min); and every
            frame step has a foot planted at both of its frames (where one plant ends and the
            other foot's begins, one of them is held a frame longer), so that p2 leaves no step
            with both feet moving.
        travel_m: a plant whose foot has moved farther than this (horizontally, from where the
            plant began) ends there: one pin cannot serve a foot that glides. The foot is then
            free for ``swing`` frames (it steps onto its next pin; with ``slower_foot``, where
            the other foot glides too, the turns plant it there; without, one free frame). Default: 0.15 m with
            ``slower_foot``, else no limit (shorter plants leave less skating and more jerk:
            the shipped model through model+p1+p2 on 200 val sequences, SKATING 1.04 cm/s with
            0.2 m and 0.96 with 0.15).
        swing: frames of the step a cut plant takes, with ``slower_foot`` and ``travel_m`` (p2
            lengthens a step too short for its distance).
        max_acceleration: m/s^2, the hardest the feet's turns let a step accelerate a foot
            (``slower_foot``), as :func:`fix_foot_skating` takes it.
    Returns:
        (T, 2) float32 labels (left, right), 1 = planted.
    """
    if not isinstance(motion, Motion):
        raise TypeError(f"label_foot_contacts takes a Motion, got {type(motion).__name__}")
    if not (height_m > 0 and speed_m_s > 0):
        raise ValueError(f"height_m and speed_m_s must be > 0, got {height_m}, {speed_m_s}")
    if isinstance(swing, bool) or not isinstance(swing, int) or swing < 1:
        raise ValueError(f"swing must be an int >= 1 (frames), got {swing!r}")
    feet = motion.joints[:, list(FEET)].double().numpy()
    velocity = np.gradient(feet, axis=0) * motion.fps
    speed = np.linalg.norm(velocity, axis=-1)
    low = feet[..., 2] <= feet[..., 2].min(axis=0, keepdims=True) + height_m
    slow = speed < speed_m_s
    labels = low & slow
    _merge_short_runs(labels, smooth)
    if travel_m is None and slower_foot:
        travel_m = 0.15
    if travel_m is not None:
        # with slower_foot a cut glide's free frames are the other foot's to stand on (where it
        # glides too, the turns below plant it); without, one free frame between the two plants
        _cut_glides(labels, feet, travel_m, swing if slower_foot else 1)
    if slower_foot:
        _take_turns(labels, motion.joints[:, 0, :2].double().numpy(), speed, motion.fps, max_acceleration)
        # the turns may leave a plant or a gap of a frame or two where they meet the data's own
        # plants: a step that short could only jump
        _merge_short_runs(labels, smooth)
        _cover_steps(labels, speed)
    return torch.from_numpy(labels.astype(np.float32))
