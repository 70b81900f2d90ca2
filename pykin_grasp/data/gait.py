"""Footstep planning for the procedural generator: where the root and the feet are in every frame.

Pure numpy over plain data. The plan knows nothing of a body model: it takes the planted
footprints at the start and at the goal (ankle position and world rotation of each foot) and the
root's start and goal position and heading, and returns per frame the root's horizontal track,
its heading, each ankle's position and rotation, and the foot-contact labels.

Headings are the project's (``pykin_grasp.rotations``): ψ is a yaw about +Z from the body
models' rest facing −Y, counter-clockwise seen from above, so the forward vector of heading ψ is
``heading_vector(ψ) = (sin ψ, −cos ψ)``, its right ``heading_vector(ψ − π/2) = (−cos ψ, −sin ψ)``,
and ``yaw_matrix(ψ)`` turns a character of heading 0 to face ψ.

The gait follows measured human walking:

- Step length and cadence from speed by the walk ratio, step length / cadence ≈ 0.0065 m per
  (step/min), which healthy adults keep roughly constant over a wide range of speeds around the
  preferred one (Sekiya & Nagasaki 1998; Rota et al. 2011). With speed = step length ×
  cadence / 60 this gives cadence = sqrt(60 v / WR): 1.3 m/s → 110 steps/min, 0.71 m steps
  (1.42 m strides); 0.6 m/s → 75 steps/min, 0.49 m steps.
- The steady speed a walk reaches rises with its length towards the comfortable speed of adults,
  1.27–1.46 m/s by age and sex (Bohannon 1997; 1.38 m/s used here), as
  ``comfortable_speed · (1 − exp(−distance / speed_distance))`` (the form is a modelling choice:
  short walks are slower and take shorter steps). Speed rises from rest over about one step,
  steady-state speed being reached by the end of the first step (Brenière & Do 1986), and falls
  to rest symmetrically; the ramps here last 0.5–1.25 steps, which absorbs rounding to a whole
  number of steps.
- Each foot is in stance 60 % of its gait cycle and swings 40 % (Perry 1992), so every step has
  10 % of the cycle (20 % of a step) of double support and one foot is always planted; both feet
  are planted before the first lift and after the last landing.

A step ``k`` of a walk of ``N`` steps of ``step_time`` τ occupies [kτ, (k + 1)τ): its foot lifts at
(k + 0.1)τ and lands at (k + 0.9)τ (swing 0.8τ = 40 % of the 2τ cycle). The walk lasts Nτ; the
root arrives 0.1τ after the last landing.

Turns: a walk of at least ``short_walk`` metres turns to face its direction of travel, walks, and
turns to the goal heading; up to ``turn_while_walking`` steps of each turn overlap the walking,
the rest is turned on the spot (``turn_per_step`` at most per step) before the root starts or
after it stops. Shorter walks turn straight to the goal heading while stepping over.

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


def _minimum_jerk_integral(s: np.ndarray) -> np.ndarray:
    """∫_0^s minimum_jerk for s in [0, 1] (s clipped): 2.5 s^4 − 3 s^5 + s^6, 1/2 at s = 1."""
    s = np.clip(np.asarray(s, dtype=np.float64), 0.0, 1.0)
    return s**4 * (2.5 - 3 * s + s**2)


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
    """Sizes of the gait (see the module docstring for the sources of the figures).

    walk_ratio: step length / cadence, m per (step/min).
    comfortable_speed: the steady speed of a long walk, m/s.
    speed_distance: m; a walk of d metres aims at comfortable_speed · (1 − exp(−d / speed_distance)).
    stance_fraction: share of a gait cycle (two steps) a foot is planted; the swing is the rest.
    ramp_steps: (low, high) steps over which the root speeds up from rest (and slows to rest).
    min_step_time / max_step_time: the quickest / slowest step, s.
    turn_step_time: the slowest step of a walk whose steps the turn, not the distance, sets, s
        (100 steps/min: a 180° turn on the spot takes four steps, about 2.4 s).
    max_step_length: the longest step (root travel per step), m.
    turn_per_step: the largest turn per step, radians.
    turn_while_walking: steps of a turn that overlap the start (or the end) of the walking.
    short_walk: m; shorter walks turn straight to the goal heading instead of facing the travel.
    max_walk_time: seconds; a walk that would be longer turns faster on the spot.
    clearance: (low, high) swing height of the ankle for a short / long step, m.
    sway: lateral pelvis sway towards the stance foot, m. bob: vertical pelvis dip, m.
    """

    walk_ratio: float = 0.0065
    comfortable_speed: float = 1.38
    speed_distance: float = 1.0
    stance_fraction: float = 0.6
    ramp_steps: tuple[float, float] = (0.5, 1.25)
    min_step_time: float = 0.46
    max_step_time: float = 0.9
    turn_step_time: float = 0.6
    max_step_length: float = 0.8
    turn_per_step: float = np.radians(45.0)
    turn_while_walking: float = 1.5
    short_walk: float = 0.6
    max_walk_time: float = 5.9
    clearance: tuple[float, float] = (0.03, 0.08)
    sway: float = 0.025
    bob: float = 0.012

    def __post_init__(self) -> None:
        if not 0.5 < self.stance_fraction < 1.0:
            # Below half a cycle there is no double support: both feet would be off the ground.
            raise ValueError(f"stance_fraction must be in (0.5, 1), got {self.stance_fraction}")
        if not 0 < self.min_step_time <= self.max_step_time:
            raise ValueError(f"need 0 < min_step_time <= max_step_time, got {self.min_step_time}, {self.max_step_time}")
        if not 0 < self.ramp_steps[0] <= self.ramp_steps[1]:
            raise ValueError(f"ramp_steps must be (low, high) with 0 < low <= high, got {self.ramp_steps}")

    def target_speed(self, distance: float) -> float:
        """The steady speed (m/s) a walk of ``distance`` m aims at."""
        return self.comfortable_speed * (1.0 - np.exp(-distance / self.speed_distance))

    def step_time_at(self, speed: float) -> float:
        """Seconds per step at ``speed`` m/s by the walk ratio (cadence sqrt(60 v / WR)), clamped."""
        cadence = np.sqrt(60.0 * max(speed, 1e-3) / self.walk_ratio)
        return float(np.clip(60.0 / cadence, self.min_step_time, self.max_step_time))

    @property
    def swing_time_fraction(self) -> float:
        """Share of a step (half a cycle) during which its foot swings: 2 (1 − stance)."""
        return 2.0 * (1.0 - self.stance_fraction)

    @property
    def lift_at(self) -> float:
        """Share of a step before its foot lifts (the swing is centred in the step)."""
        return (1.0 - self.swing_time_fraction) / 2.0

    @property
    def land_at(self) -> float:
        """Share of a step at which its foot lands."""
        return 1.0 - self.lift_at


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
    step_time: seconds per step. peak_speed: the root's steady (largest) speed, m/s.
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
    step_time: float = 0.0
    peak_speed: float = 0.0


@dataclass(frozen=True)
class _Walk:
    """The timing of one walk. Times in seconds from the start; the walk lasts steps · step_time.

    move_start / move_end: when the root leaves the start and reaches the goal; ramp: how long
    its speed takes to rise from 0 (and fall to 0); peak_speed: m/s in between.
    first_turn_end / last_turn_start: the heading turns towards the travel before the first,
    and to the goal heading after the second (``direct``: straight to the goal over the walk).
    """

    steps: int
    step_time: float
    distance: float
    move_start: float
    move_end: float
    ramp: float
    peak_speed: float
    direct: bool
    first_turn: float
    last_turn: float
    first_turn_end: float
    last_turn_start: float

    @property
    def duration(self) -> float:
        return self.steps * self.step_time


def _turns(start_xy, start_heading, goal_xy, goal_heading, settings: GaitSettings) -> tuple[bool, float, float]:
    """(direct, first turn, last turn) in radians: towards the travel and then to the goal
    heading, or (direct) the whole turn at once with no second."""
    offset = goal_xy - start_xy
    if np.linalg.norm(offset) < settings.short_walk:
        return True, float(wrap_angle(goal_heading - start_heading)), 0.0
    travel = float(heading_of(np.asarray(offset)))
    return False, float(wrap_angle(travel - start_heading)), float(wrap_angle(goal_heading - travel))


def _plan_walk(distance: float, direct: bool, first_turn: float, last_turn: float, settings: GaitSettings) -> _Walk:
    """Choose the number of steps, the step time and the speed profile of a walk.

    The root's moving time is that of the target speed with a mid-length ramp each way,
    distance / v + ramp · τ(v) (τ(v) the walk ratio's step time at v): it grows with the
    distance. Every whole number of steps is tried (and, where the walk would last over
    ``max_walk_time``, a quicker turn on the spot); each gives a step time (moving time / moving
    steps) and, with the ramp within ``ramp_steps``, a step length. The candidate whose step
    time is closest to τ(v) and whose step length / cadence is closest to the walk ratio wins.
    """
    per_step = settings.turn_per_step
    target_time = settings.step_time_at(settings.target_speed(distance))
    low, high = settings.ramp_steps
    moving_time = distance / max(settings.target_speed(distance), 1e-3) + 0.5 * (low + high) * target_time
    if direct:
        turn_steps = (abs(first_turn) / per_step, 0.0)
        in_place = (0.0, 0.0)
        fewest = max(2, int(np.ceil(turn_steps[0] - 1e-9)) + 1)
        if fewest > 2:  # the turn, not the distance, sets the steps: step at a turning pace
            target_time = min(target_time, settings.turn_step_time)
    else:
        turn_steps = (abs(first_turn) / per_step, abs(last_turn) / per_step)
        in_place = tuple(max(0.0, steps - settings.turn_while_walking) for steps in turn_steps)
        fewest = 2
    best = None
    for steps in range(fewest, fewest + 40):
        for squeeze in (1.0, 0.8, 0.6, 0.4):  # share of the on-the-spot turning time kept
            before, after = in_place[0] * squeeze, in_place[1] * squeeze
            moving = steps - before - after  # in steps
            if moving <= 0.5:
                continue
            if distance < 1e-3 or (direct and fewest > 2):
                # Turning on the spot (or nearly): the turn sets the pace, the walk ratio does not
                # apply (it holds from 0.5 m/s up).
                step_time, ramp, mismatch = target_time, min(high, moving / 2), 0.0
            else:
                step_time = float(np.clip(moving_time / moving, settings.min_step_time, settings.max_step_time))
                # Equivalent steps at full speed: moving − ramp, the ramp at most half the moving time;
                # the walk ratio wants distance / full = WR · 60 / τ.
                full_low, full_high = moving - min(high, moving / 2), moving - min(low, moving / 2)
                full = float(np.clip(distance * step_time / (60.0 * settings.walk_ratio), full_low, full_high))
                ramp = moving - full
                length = min(distance / full, settings.max_step_length)
                mismatch = abs(np.log(length * step_time / (60.0 * settings.walk_ratio)))
            step_time = float(np.clip(step_time, settings.min_step_time, settings.max_step_time))
            score = (steps * step_time > settings.max_walk_time, abs(np.log(step_time / target_time)) + mismatch + 0.1 * (1 - squeeze))
            if best is None or score < best[0]:
                best = (score, steps, step_time, before, after, moving, ramp)
        if steps * settings.min_step_time > settings.max_walk_time:
            break
    _, steps, step_time, before, after, moving, ramp = best
    move_start, move_end = before * step_time, (steps - after) * step_time
    ramp_time = ramp * step_time
    full_time = max(moving * step_time - ramp_time, 1e-9)
    duration = steps * step_time
    if direct:
        first_end, last_start = duration, duration
    else:
        # Each turn spans its steps on the spot and the first (last) turn_while_walking steps of
        # the walking; where the two overlap on a short walk, their turns add up.
        first_end = min(move_start + settings.turn_while_walking * step_time, duration)
        last_start = max(move_end - settings.turn_while_walking * step_time, 0.0)
    return _Walk(
        steps=int(steps), step_time=step_time, distance=float(distance), move_start=move_start, move_end=move_end,
        ramp=ramp_time, peak_speed=float(distance / full_time), direct=direct, first_turn=first_turn, last_turn=last_turn,
        first_turn_end=first_end, last_turn_start=last_start,
    )  # fmt: skip


def _progress(walk: _Walk, times: np.ndarray) -> np.ndarray:
    """Share (0..1) of the distance covered at ``times``: speed rising from 0 over the ramp by the
    minimum-jerk profile, steady, and falling symmetrically."""
    times = np.asarray(times, dtype=np.float64)
    moving = walk.move_end - walk.move_start
    ramp = min(walk.ramp, moving / 2)
    full = max(moving - ramp, 1e-9)  # distance / peak speed
    t = np.clip(times - walk.move_start, 0.0, moving)
    rising = ramp * _minimum_jerk_integral(t / max(ramp, 1e-9))
    falling = full - ramp * _minimum_jerk_integral((moving - t) / max(ramp, 1e-9))
    covered = np.where(t <= ramp, rising, np.where(t >= moving - ramp, falling, ramp / 2 + (t - ramp)))
    return np.clip(covered / full, 0.0, 1.0)


def _root_track(walk: _Walk, start_xy, start_heading, goal_xy, times):
    """Root xy (..., 2) and heading (...,) at ``times`` (...,) s."""
    times = np.asarray(times, dtype=np.float64)
    position = start_xy + _progress(walk, times)[..., None] * (goal_xy - start_xy)
    if walk.direct:
        heading = start_heading + walk.first_turn * minimum_jerk(times / max(walk.duration, 1e-9))
        return position, heading
    last_span = max(walk.duration - walk.last_turn_start, 1e-9)
    heading = start_heading + walk.first_turn * minimum_jerk(times / max(walk.first_turn_end, 1e-9))
    heading = heading + walk.last_turn * minimum_jerk((times - walk.last_turn_start) / last_span)
    return position, heading


def _walk_of(start_xy, start_heading, goal_xy, goal_heading, settings: GaitSettings) -> _Walk:
    start_xy, goal_xy = np.asarray(start_xy, np.float64), np.asarray(goal_xy, np.float64)
    if start_xy.shape != (2,) or goal_xy.shape != (2,):
        raise ValueError(f"start_xy and goal_xy must have shape (2,), got {start_xy.shape} and {goal_xy.shape}")
    direct, first, last = _turns(start_xy, float(start_heading), goal_xy, float(goal_heading), settings)
    return _plan_walk(float(np.linalg.norm(goal_xy - start_xy)), direct, first, last, settings)


def count_steps(distance: float, turn: float, settings: GaitSettings = GaitSettings()) -> int:
    """Steps of a walk of ``distance`` (m) that first turns by ``turn`` (radians) — at least 2, so
    that each foot steps once into its goal footprint."""
    direct = distance < settings.short_walk
    return _plan_walk(float(distance), direct, float(turn), 0.0, settings).steps


def walk_duration(start_xy, start_heading, goal_xy, goal_heading, settings: GaitSettings = GaitSettings()) -> tuple[int, float]:
    """(number of steps, seconds per step) of the walk from the start to the goal root state; the
    walk lasts their product."""
    walk = _walk_of(start_xy, start_heading, goal_xy, goal_heading, settings)
    return walk.steps, walk.step_time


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
        num_frames: T; the walk takes its own time (``walk_duration``) and the feet then stay at
            the goal.
        fps: frames per second. rng: draws which foot starts when the walk is straight.

    Returns:
        GaitPlan. The last frames hold the goal footprints exactly.
    """
    start_xy, goal_xy = np.asarray(start_xy, np.float64), np.asarray(goal_xy, np.float64)
    walk = _walk_of(start_xy, start_heading, goal_xy, goal_heading, settings)
    steps, step_time = walk.steps, walk.step_time
    walk_time = walk.duration
    times = np.arange(num_frames) / fps
    root_xy, heading = _root_track(walk, start_xy, start_heading, goal_xy, times)

    # Lead with the foot on the side the character turns or travels towards (left = 0).
    first_heading = _root_track(walk, start_xy, start_heading, goal_xy, np.array(min(walk_time, 2 * step_time)))[1]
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
        lift = (k + settings.lift_at) * step_time
        land = (k + settings.land_at) * step_time
        if k == last_step_of[foot]:
            footprint = goal_feet[foot]
        else:
            # A foot lands half a step ahead of the root: the root passes over it in mid-stance.
            xy, h = _root_track(walk, start_xy, start_heading, goal_xy, np.array(min(land + 0.5 * step_time, walk_time)))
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
    walk_frames = min(num_frames - 1, int(np.ceil((steps - 1 + settings.land_at) * step_time * fps)))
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
        step_time=step_time,
        peak_speed=walk.peak_speed,
    )
