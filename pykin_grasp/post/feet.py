"""p2: foot skating removed by two-bone IK on the legs (paper III.B, Fig. 2), and a contact
labeller for motions that carry no contact probabilities.

Per foot: the contact frames are grouped into runs; each run's foot joint is pinned to one
position (the first frame's for the run holding the first frame, the last frame's for the run
holding the last frame, else the run's mean); in every contact frame the hip-knee-foot chain
(ankle fixed) is solved in the knee-ankle-foot plane (``body.limb.solve_limb`` with the hinge
axis, one compiled call for all frames of a leg); the swing spans between are extended by the
adjacent contact frames, mean-filtered and blended onto the corrected frames (eqs. 8-9). Only
the hip and knee rotations of the two legs change.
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
    unreached_frames: contact frames whose pin the leg could not reach (it then points at it).
    pin_shift_m: largest move of a middle run's pin from its mean into the leg's reach, metres.
    max_foot_shift_m: largest move of a foot joint, metres.
    seconds: wall time of the stage.
    """

    groups: tuple[ContactGroup, ...]
    contact_frames: tuple[int, int]
    unreached_frames: int
    pin_shift_m: float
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
    ``|pin - hip_t| <= reach_t``; unchanged when it already is."""
    position = position.copy()
    for _ in range(iterations):
        offset = position - hips
        distance = np.linalg.norm(offset, axis=-1)
        excess = distance - reach
        worst = int(np.argmax(excess))
        if excess[worst] <= 0.0:
            break
        position = hips[worst] + offset[worst] * (reach[worst] / distance[worst])
    return position


def _signed_knee_angle(hip, knee, ankle, axis) -> np.ndarray:
    """(N,) the thigh-shank angle about the hinge axis, radians (its sign: the bend's side)."""
    thigh, shank = knee - hip, ankle - knee
    return np.arctan2(np.sum(np.cross(thigh, shank) * axis, axis=-1), np.sum(thigh * shank, axis=-1))


def _solve_leg(local, chain, targets, world, joints, axis, bend_sign, runs):
    """The hip-knee-foot chain (ankle fixed) solved in the knee-ankle-foot plane, per contact
    run the one of the two mirror in-plane solutions whose knee bends the leg's way (thigh-shank
    angles of sign ``bend_sign``) and nearest the frames' own bends over the run.

    The chain's own in-plane bend cannot decide it: the foot joint lies ahead of the ankle, so a
    nearly straight leg's hip-knee-foot chain passes through straight while the knee stays bent,
    and the kept side then flips the knee between two frames; nor can each frame alone (the
    nearer of the two can change mid-run). Each side is continuous along a run (the pin is
    fixed, the hip moves smoothly), so one side per run is. Both solutions come from one
    compiled call (the frames twice, a side point on each side of the hip-target line).

    runs: (N,) the contact run of each frame.
    """
    hip, knee, ankle, foot = chain
    count = len(targets)
    across = np.cross(axis, targets - joints[:, hip])
    across /= np.maximum(np.linalg.norm(across, axis=-1, keepdims=True), 1e-12)
    sides = np.concatenate([joints[:, knee] + 0.3 * across, joints[:, knee] - 0.3 * across])
    twice = lambda a: np.concatenate([a, a])  # noqa: E731
    both = solve_limb(
        twice(local), (hip, knee, foot), twice(targets), world=twice(world), joints=twice(joints), parents=PARENTS,
        hinge_axis=twice(axis), hinge_side=sides,
    )
    own = _signed_knee_angle(joints[:, hip], joints[:, knee], joints[:, ankle], axis)
    new_ankle = both.mid + np.einsum("nij,nj->ni", both.mid_delta, twice(joints[:, ankle] - joints[:, knee]))
    angle = _signed_knee_angle(twice(joints[:, hip]), both.mid, new_ankle, twice(axis))
    bend_change = np.abs(np.angle(np.exp(1j * (angle - twice(own))))).reshape(2, count)
    change = bend_change + np.where(np.sign(angle) == bend_sign, 0.0, 2 * np.pi).reshape(2, count)  # a knee bent backwards last
    # a frame whose foot already is on its pin (the first and last frames of the motion) keeps
    # its pose: its run takes the side that leaves it as it is
    at_pin = np.linalg.norm(targets - joints[:, foot], axis=-1) < 1e-7
    change = np.where(at_pin[None], 1e6 * bend_change, change)
    run_ids, run_of = np.unique(runs, return_inverse=True)
    per_run = np.stack([np.bincount(run_of, weights=change[k], minlength=len(run_ids)) for k in range(2)])
    first = (per_run[0] <= per_run[1])[run_of]
    pick = np.where(first, np.arange(count), count + np.arange(count))
    # (and exactly: the solve would give it back to rounding)
    return LimbPick(local=np.where(at_pin[:, None, None, None], local, both.local[pick]), reached=both.reached[pick] | at_pin)


@dataclass(frozen=True)
class LimbPick:
    """The picked leg solutions: local (N, R, 3, 3) rotations and reached (N,) flags."""

    local: np.ndarray
    reached: np.ndarray


def fix_foot_skating_with_report(motion: Motion, threshold: float = 0.5) -> tuple[Motion, FootSkatingReport]:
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
    X = motion.X
    T = len(X)
    local = local_rotations(X)
    joints = motion.joints.double().numpy()
    world = world_rotations(local, PARENTS)
    feet = joints[:, list(FEET)]
    groups = foot_contact_groups(motion.contacts.numpy(), feet, threshold)
    leg_joints = [joint for chain in LEG_CHAINS for joint in chain[:2]]  # left hip, knee, right hip, knee
    leg_local = local[:, leg_joints].copy()
    contact = np.zeros((T, 2), dtype=bool)
    unreached, pin_shift = 0, 0.0
    axes = [_knee_axes(joints, chain) for chain in LEG_CHAINS]
    pinned = []
    for group in groups:
        position = group.position
        if 0 < group.start and group.stop < T:
            # a middle run's mean may lie beyond a straight leg's reach in some of its frames:
            # the pin moves the least it must to be reachable in all of them
            chain, frames = LEG_CHAINS[group.foot], slice(group.start, group.stop)
            reach = _reach_of(joints[frames], chain, axes[group.foot][frames]) - 1e-5
            position = _into_reach(position, joints[frames, chain[0]], reach)
            pin_shift = max(pin_shift, float(np.linalg.norm(position - group.position)))
        pinned.append(ContactGroup(foot=group.foot, start=group.start, stop=group.stop, position=position))
        contact[group.start : group.stop, group.foot] = True
    spans, span_first, span_last = [], [], []
    for side, chain in enumerate(LEG_CHAINS):
        hip, knee, _, foot = chain
        frames = np.flatnonzero(contact[:, side])
        if len(frames) == 0:
            continue
        targets = np.empty((T, 3))
        for group in pinned:
            if group.foot == side:
                targets[group.start : group.stop] = group.position
        # 2. every contact frame of this leg in one compiled call, in the knee-ankle-foot plane
        # knees bend one way: the sign of the leg's usual thigh-shank angle over the motion
        bend_sign = np.sign(np.median(_signed_knee_angle(joints[:, hip], joints[:, knee], joints[:, chain[2]], axes[side])))
        run_of = np.cumsum(np.diff(np.concatenate([[-2], frames])) > 1)
        solution = _solve_leg(local[frames], chain, targets[frames], world[frames], joints[frames], axes[side][frames], bend_sign, run_of)
        unreached += int((~solution.reached).sum())
        leg_local[frames, 2 * side] = solution.local[:, hip]
        leg_local[frames, 2 * side + 1] = solution.local[:, knee]
        # 3. the swing spans, extended by their neighbouring frames (or the motion's ends)
        for start, stop in _runs(~contact[:, side]):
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
        if not contact[:, side].any():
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
        max_foot_shift_m=float(np.linalg.norm(new_joints[:, list(FEET)] - feet, axis=-1).max()),
        seconds=seconds,
    )
    new_motion = motion.replace(X=new_X, joints=torch.from_numpy(new_joints).float())
    return new_motion.with_timing("p2", seconds), report


def fix_foot_skating(motion: Motion, threshold: float = 0.5) -> Motion:
    """p2: the feet pinned where they are in contact, by two-bone IK on the legs (paper III.B).

    Args:
        motion: a Motion with ``contacts`` (T, 2) (left, right) probabilities or labels; a
            motion without them (e.g. ``interp``'s) is refused: label it with
            :func:`label_foot_contacts` first.
        threshold: contact where the probability is > threshold.
    Returns:
        the Motion with only the hips' and knees' rotations changed (every other entry of X
        equal), bone lengths kept, each contact frame's foot joint on its run's pinned
        position where the leg reaches it; its timings holding "p2". The joints are updated
        analytically (no body forward).
    Raises:
        ValueError: no contacts, a threshold outside [0, 1), a motion of another layout;
            NaN/Inf are refused by the Motion itself.
    """
    return fix_foot_skating_with_report(motion, threshold)[0]


def _cut_glides(labels: np.ndarray, feet: np.ndarray, travel_m: float, swing: int, plant_other: bool) -> None:
    """In place: a plant whose foot has glided farther than ``travel_m`` (horizontally, from where
    it began) is cut into two, the foot free for ``swing`` frames between (it steps to its new
    pin there); with ``plant_other`` the other foot is planted over the free frames and one frame
    each side, so that the step is taken while the other foot stands."""
    T = len(labels)
    for foot in range(2):
        for start, stop in _runs(labels[:, foot]):
            anchor = start
            frame = start + 1
            while frame < stop:
                if np.linalg.norm(feet[frame, foot, :2] - feet[anchor, foot, :2]) > travel_m:
                    free = slice(frame, min(frame + swing, stop))
                    labels[free, foot] = False
                    if plant_other:
                        labels[max(frame - 1, 0) : min(free.stop + 1, T), 1 - foot] = True
                    anchor = free.stop
                    frame = free.stop
                frame += 1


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
            procedural test split the model's feet move at 25 cm/s, so that the speed rule
            alone finds almost no plant): a low foot that is the slower of the two is planted
            even above ``speed_m_s`` (the planted foot of a gait is the slower one), and every
            frame step has a foot planted at both of its frames (where one plant ends and the
            other foot's begins, one of them is held a frame longer), so that p2 leaves no step
            with both feet moving.
        travel_m: a plant whose foot has moved farther than this (horizontally, from where the
            plant began) ends there: one pin cannot serve a foot that glides. The foot is then
            free for ``swing`` frames (it steps onto its next pin) while the other foot is
            planted (with ``slower_foot``; without it, one free frame). Default: 0.15 m with
            ``slower_foot``, else no limit (the session 6 model through model+p1+p2 on the first
            200 val sequences: SKATING 1.04 cm/s with 0.2 m, 0.96 with 0.15, PSKL-J 0.271 /
            0.299 and 0.287 / 0.310; the jerk grows with the steps. Session 4's model on 48 test
            sequences: 0.66 with 0.3 m, 0.54 with 0.2, 0.49 with 0.15).
        swing: frames of the step a cut plant takes, with ``slower_foot`` and ``travel_m``.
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
    if slower_foot:
        slow = slow | (speed <= speed[:, ::-1])
    labels = low & slow
    for foot in range(2):
        flags = labels[:, foot]
        for value in (True, False):
            for start, stop in _runs(flags == value):
                if stop - start < smooth and start > 0 and stop < len(flags):
                    flags[start:stop] = not value
    if travel_m is None and slower_foot:
        travel_m = 0.15
    if travel_m is not None:
        # with slower_foot a cut glide is a step taken while the other foot stands; without,
        # one free frame between the two plants
        _cut_glides(labels, feet, travel_m, swing if slower_foot else 1, plant_other=slower_foot)
    if slower_foot:
        _cover_steps(labels, speed)
    return torch.from_numpy(labels.astype(np.float32))
