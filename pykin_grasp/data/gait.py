"""Footstep planning for the procedural generator: where the root and the feet are in every frame.

Pure numpy over plain data. The plan knows nothing of a body model: it takes the planted
footprints at the start and at the goal (ankle position and world rotation of each foot) and the
root's start and goal position and heading, and returns per frame the root's horizontal track,
its heading, each ankle's position and rotation, and the foot-contact labels.

Headings are the project's (``pykin_grasp.rotations``): ψ is a yaw about +Z from the body
models' rest facing −Y, counter-clockwise seen from above, so the forward vector of heading ψ is
``heading_vector(ψ) = (sin ψ, −cos ψ)``, its right ``heading_vector(ψ − π/2) = (−cos ψ, −sin ψ)``,
and ``yaw_matrix(ψ)`` turns a character of heading 0 to face ψ.

A planted foot does not move at all (its position and rotation are copied), so a foot labelled
in contact never slides; a swinging foot follows a minimum-jerk path with a sine arc of clearance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pykin_grasp.rotations import heading_of, heading_vector, slerp, wrap_angle, yaw_matrix


def minimum_jerk(s: np.ndarray | float) -> np.ndarray:
    """The minimum-jerk profile 10 s^3 - 15 s^4 + 6 s^5 of progress ``s`` (clipped to [0, 1]):
    zero velocity and acceleration at both ends."""
    s = np.clip(np.asarray(s, dtype=np.float64), 0.0, 1.0)
    return s**3 * (10 - 15 * s + 6 * s**2)


def right_of(heading: np.ndarray | float) -> np.ndarray:
    """(..., 2) the horizontal unit vector to the right of a character of heading ψ (...,)."""
    return heading_vector(np.asarray(np.asarray(heading, dtype=np.float64) - np.pi / 2))


@dataclass(frozen=True)
class Footprint:
    """A planted foot: its ankle position (3,) in metres and its ankle world rotation (3, 3)."""

    ankle: np.ndarray
    rotation: np.ndarray


@dataclass(frozen=True)
class GaitSettings:
    """Sizes of the gait.

    step_length: the longest distance the root covers per step, m.
    turn_per_step: the largest turn per step, radians.
    step_time: seconds per step (one foot's swing and its share of double support).
    min_step_time: the fastest step allowed when a long walk is squeezed into ``max_walk_time``.
    max_walk_time: seconds, longest walk.
    swing_fraction: share of a step during which the swing foot is off the ground.
    clearance: (low, high) swing height of the ankle for a short / long step, m.
    sway: lateral pelvis sway towards the stance foot, m. bob: vertical pelvis dip, m.
    """

    step_length: float = 0.55
    turn_per_step: float = np.radians(50.0)
    step_time: float = 0.5
    min_step_time: float = 0.33
    max_walk_time: float = 4.0
    swing_fraction: float = 0.75
    clearance: tuple[float, float] = (0.03, 0.08)
    sway: float = 0.025
    bob: float = 0.012


@dataclass(frozen=True)
class GaitPlan:
    """Where the root and the feet are in each of T frames.

    root_xy: (T, 2) horizontal track of the root (pelvis), sway included, m.
    heading: (T,) the root's heading, radians.
    bob: (T,) vertical pelvis offset from walking (<= 0), m.
    ankles: (T, 2, 3) ankle positions (left, right), m.
    ankle_rotations: (T, 2, 3, 3) ankle world rotations.
    contacts: (T, 2) float32, 1 where the foot is planted.
    walk_frames: the frame at which the last foot lands (the walk is over).
    num_steps: how many steps the walk takes.
    step_feet: per step, the foot that swings (0 left, 1 right).
    """

    root_xy: np.ndarray
    heading: np.ndarray
    bob: np.ndarray
    ankles: np.ndarray
    ankle_rotations: np.ndarray
    contacts: np.ndarray
    walk_frames: int
    num_steps: int
    step_feet: tuple[int, ...]


def count_steps(distance: float, turn: float, settings: GaitSettings = GaitSettings()) -> int:
    """Steps needed to cover ``distance`` (m) and ``turn`` (radians, total absolute) — at least 2,
    so that each foot steps once into its goal footprint."""
    return max(2, int(np.ceil(distance / settings.step_length)) + int(np.ceil(turn / settings.turn_per_step)))


def _root_track(start_xy, start_heading, goal_xy, goal_heading, u):
    """Root xy (..., 2) and heading (...,) at walk progress u in [0, 1]."""
    offset = goal_xy - start_xy
    distance = float(np.linalg.norm(offset))
    position = start_xy + minimum_jerk(u)[..., None] * offset
    if distance < 0.3:
        # Too short to walk towards: turn on the spot while shuffling over.
        heading = start_heading + wrap_angle(goal_heading - start_heading) * minimum_jerk(u)
        return position, heading
    travel = float(heading_of(np.asarray(offset)))
    first_turn = wrap_angle(travel - start_heading)
    last_turn = wrap_angle(goal_heading - travel)
    heading = start_heading + first_turn * minimum_jerk(u / 0.35) + last_turn * minimum_jerk((u - 0.65) / 0.35)
    return position, heading


def _turn_amount(start_xy, start_heading, goal_xy, goal_heading) -> float:
    offset = goal_xy - start_xy
    if np.linalg.norm(offset) < 0.3:
        return float(abs(wrap_angle(goal_heading - start_heading)))
    travel = float(heading_of(np.asarray(offset)))
    return float(abs(wrap_angle(travel - start_heading)) + abs(wrap_angle(goal_heading - travel)))


def walk_duration(start_xy, start_heading, goal_xy, goal_heading, settings: GaitSettings = GaitSettings()) -> tuple[int, float]:
    """(number of steps, seconds per step) of the walk from the start to the goal root state."""
    start_xy, goal_xy = np.asarray(start_xy, np.float64), np.asarray(goal_xy, np.float64)
    steps = count_steps(float(np.linalg.norm(goal_xy - start_xy)), _turn_amount(start_xy, start_heading, goal_xy, goal_heading), settings)
    step_time = float(np.clip(settings.max_walk_time / steps, settings.min_step_time, settings.step_time))
    return steps, step_time


def plan_gait(
    start_xy: np.ndarray,
    start_heading: float,
    start_feet: tuple[Footprint, Footprint],
    goal_xy: np.ndarray,
    goal_heading: float,
    goal_feet: tuple[Footprint, Footprint],
    foot_offsets: np.ndarray,
    reference_foot_rotations: np.ndarray,
    num_frames: int,
    fps: int,
    rng: np.random.Generator,
    settings: GaitSettings = GaitSettings(),
) -> GaitPlan:
    """Plan the walk from the start root state to the goal one.

    Args:
        start_xy / goal_xy: (2,) root (pelvis) positions, m. start_heading / goal_heading: radians.
        start_feet / goal_feet: the planted (left, right) footprints at the start and the goal.
        foot_offsets: (2, 3) each ankle's position relative to the root's ground point in the
            standing pose at heading 0 (forward −y, right −x), m; where intermediate steps land.
        reference_foot_rotations: (2, 3, 3) each ankle's world rotation in the standing pose at
            heading 0; intermediate footprints are it turned by their heading.
        num_frames: T; the walk takes its own time and the feet then stay at the goal.
        fps: frames per second. rng: draws which foot starts when the walk is straight.

    Returns:
        GaitPlan. The last frames hold the goal footprints exactly.
    """
    start_xy, goal_xy = np.asarray(start_xy, np.float64), np.asarray(goal_xy, np.float64)
    steps, step_time = walk_duration(start_xy, start_heading, goal_xy, goal_heading, settings)
    walk_time = steps * step_time
    times = np.arange(num_frames) / fps
    u = np.clip(times / walk_time, 0.0, 1.0)
    root_xy, heading = _root_track(start_xy, start_heading, goal_xy, goal_heading, u)

    # Lead with the foot on the side the character turns or travels towards (left = 0).
    first_heading = _root_track(start_xy, start_heading, goal_xy, goal_heading, np.array(0.25))[1]
    turn = float(wrap_angle(first_heading - start_heading))
    lateral = float(np.dot(goal_xy - start_xy, right_of(start_heading)))  # > 0: the goal is to the right
    if abs(turn) > np.radians(10):
        lead = 0 if turn > 0 else 1
    elif abs(lateral) > 0.1:
        lead = 1 if lateral > 0 else 0
    else:
        lead = int(rng.integers(2))
    swing_feet = [(lead + k) % 2 for k in range(steps)]
    last_step_of = {foot: max(k for k in range(steps) if swing_feet[k] == foot) for foot in (0, 1)}

    footprints: list[list[tuple[float, float, Footprint]]] = [[(-np.inf, -np.inf, start_feet[0])], [(-np.inf, -np.inf, start_feet[1])]]
    for k, foot in enumerate(swing_feet):
        lift = (k + (1 - settings.swing_fraction) / 2) * step_time
        land = (k + 1 - (1 - settings.swing_fraction) / 2) * step_time
        if k == last_step_of[foot]:
            footprint = goal_feet[foot]
        else:
            # Land a little ahead of where the root will be, as a walking foot does.
            u_land = min(1.0, (k + 1.5) / steps)
            xy, h = _root_track(start_xy, start_heading, goal_xy, goal_heading, np.array(u_land))
            turn = yaw_matrix(np.asarray(h, dtype=np.float64))
            ankle = np.array([xy[0], xy[1], 0.0]) + turn @ foot_offsets[foot]
            footprint = Footprint(ankle=ankle, rotation=turn @ reference_foot_rotations[foot])
        footprints[foot].append((lift, land, footprint))

    ankles = np.zeros((num_frames, 2, 3))
    rotations = np.zeros((num_frames, 2, 3, 3))
    contacts = np.ones((num_frames, 2), dtype=np.float32)
    for foot in (0, 1):
        plants = footprints[foot]
        # Planted at a footprint until the next lift, swinging until it lands.
        current = plants[0][2]
        ankles[:, foot] = current.ankle
        rotations[:, foot] = current.rotation
        for lift, land, target in plants[1:]:
            swinging = (times >= lift) & (times < land)
            s = (times[swinging] - lift) / (land - lift)
            progress = minimum_jerk(s)
            step = float(np.linalg.norm(target.ankle[:2] - current.ankle[:2]))
            low, high = settings.clearance
            clearance = low + (high - low) * min(1.0, step / 0.8)
            ankles[swinging, foot] = current.ankle + progress[:, None] * (target.ankle - current.ankle)
            ankles[swinging, foot, 2] += clearance * np.sin(np.pi * s)
            if swinging.any():
                rotations[swinging, foot] = slerp(np.asarray(current.rotation), np.asarray(target.rotation), progress)
            contacts[swinging, foot] = 0.0
            after_landing = times >= land
            ankles[after_landing, foot] = target.ankle
            rotations[after_landing, foot] = target.rotation
            current = target

    # Sway towards the stance foot and dip in double support, faded in and out with the walk.
    step_phase = times / step_time
    in_walk = times < walk_time
    envelope = minimum_jerk(times / 0.3) * (1 - minimum_jerk((times - (walk_time - 0.3)) / 0.3)) * in_walk
    index = np.minimum(step_phase.astype(int), steps - 1)
    stance_side = np.where(np.array(swing_feet)[index] == 0, 1.0, -1.0)  # right foot planted -> sway right
    sway = settings.sway * envelope * stance_side * np.sin(np.pi * (step_phase - np.floor(step_phase)))
    root_xy = root_xy + sway[:, None] * right_of(heading)
    bob = -settings.bob * envelope * np.cos(np.pi * (step_phase - np.floor(step_phase))) ** 2
    walk_frames = min(num_frames - 1, int(np.ceil(walk_time * fps)))
    return GaitPlan(
        root_xy=root_xy,
        heading=heading,
        bob=bob,
        ankles=ankles,
        ankle_rotations=rotations,
        contacts=contacts,
        walk_frames=walk_frames,
        num_steps=steps,
        step_feet=tuple(swing_feet),
    )
