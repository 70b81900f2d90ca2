"""The generator's gait against human walking: cadence, stride, stance share, planted feet.

Measured the way a metric reads a motion, from the foot-contact runs alone: a landing is the
first frame of a contact run that follows a swing; steps = landings; cadence = steps per minute
over the walking time (first lift to last landing); stride = the distance between successive
landings of the same foot; the stance share of a cycle = the planted frames between two
successive lifts of a foot over the frames between them.

The references are the gait literature's figures (the walk ratio, step length / cadence ≈
0.0065 m per step/min, Sekiya & Nagasaki 1998; comfortable speed 1.27–1.46 m/s, Bohannon 1997;
stance ≈ 60 % of the cycle, Perry 1992), not the generator's own settings: a 4 m walk takes
100–125 steps/min and 1.2–1.55 m strides, short walks fewer, shorter and slower steps.

``plan_gait`` is checked on many seeded start/goal pairs (fast, no body model); the whole
generator (``procedural.ProceduralSource``, the anny body) on a small set of long and short walks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
import torch

from pykin_grasp.data import gait, procedural
from pykin_grasp.rotations import heading_vector, yaw_matrix

FPS = 30
FAST_GRASP = (("candidates", 1), ("grasp_steps", 5))


@dataclass(frozen=True)
class GaitMeasures:
    """What a metric reads from contacts (T, 2) and ankle positions (T, 2, 3)."""

    steps: int  # landings
    walking_time: float  # s, first lift to last landing
    cadence: float  # steps per minute over the walking time
    strides: np.ndarray  # (S,) m, successive landings of the same foot
    stance_shares: np.ndarray  # (C,) planted share of each cycle (lift to next lift of a foot)


def gait_measures(contacts: np.ndarray, ankles: np.ndarray, fps: int = FPS) -> GaitMeasures:
    planted = np.asarray(contacts) > 0.5
    lifts, landings = [], []
    for foot in (0, 1):
        change = np.diff(planted[:, foot].astype(int))
        lifts.append(np.flatnonzero(change == -1) + 1)  # first frame off the ground
        landings.append(np.flatnonzero(change == 1) + 1)  # first frame on it again
    every_lift, every_landing = np.concatenate(lifts), np.concatenate(landings)
    if len(every_landing) == 0:
        return GaitMeasures(0, 0.0, 0.0, np.zeros(0), np.zeros(0))
    walking_time = (every_landing.max() - every_lift.min()) / fps
    strides = [np.linalg.norm(ankles[b, foot, :2] - ankles[a, foot, :2]) for foot in (0, 1) for a, b in zip(landings[foot][:-1], landings[foot][1:])]
    shares = [planted[a:b, foot].mean() for foot in (0, 1) for a, b in zip(lifts[foot][:-1], lifts[foot][1:])]
    return GaitMeasures(len(every_landing), float(walking_time), 60.0 * len(every_landing) / walking_time, np.array(strides), np.array(shares))


OFFSETS = np.array([[0.1, 0.0, 0.08], [-0.1, 0.0, 0.08]])  # left on +X at heading 0 (facing -Y)


def standing_feet(xy, heading):
    turn = yaw_matrix(np.asarray(heading, dtype=np.float64))
    return tuple(gait.Footprint(np.r_[xy, 0.0] + turn @ OFFSETS[foot], turn) for foot in (0, 1))


def planned_walk(distance, direction, start_heading, goal_heading, seed):
    goal_xy = heading_vector(np.asarray(direction, dtype=np.float64)) * distance
    steps, step_time = gait.walk_duration(np.zeros(2), start_heading, goal_xy, goal_heading)
    frames = int(round((steps * step_time + 0.5) * FPS)) + 1
    plan = gait.plan_gait(
        np.zeros(2), start_heading, standing_feet(np.zeros(2), start_heading), goal_xy, goal_heading,
        standing_feet(goal_xy, goal_heading), OFFSETS, np.stack([np.eye(3)] * 2), frames, FPS, np.random.default_rng(seed),
    )  # fmt: skip
    return plan, steps * step_time


def straight(distance, seed=0):
    """A walk straight ahead (heading 0 faces -Y), no turn."""
    return planned_walk(distance, 0.0, 0.0, 0.0, seed)[0]


@pytest.fixture(scope="module")
def random_walks():
    rng = np.random.default_rng(29)
    walks = []
    for seed in range(300):
        distance, direction, start_heading, goal_heading = rng.uniform(0.0, 4.5), *rng.uniform(-np.pi, np.pi, 3)
        plan, duration = planned_walk(distance, direction, start_heading, goal_heading, seed)
        walks.append((distance, goal_heading, plan, duration))
    return walks


def test_one_foot_is_planted_and_still_in_every_frame(random_walks):
    for distance, goal_heading, plan, duration in random_walks:
        assert plan.contacts.max(axis=1).min() == 1.0, distance  # never both feet in the air
        assert plan.contacts[0].all() and plan.contacts[-1].all()  # double support at start and stop
        assert plan.contacts[: int(0.04 * FPS) + 1].all()  # the first frames stand, then the first lift
        for foot in (0, 1):
            still = (plan.contacts[1:, foot] > 0) & (plan.contacts[:-1, foot] > 0)
            assert np.abs(np.diff(plan.ankles[:, foot], axis=0))[still].max(initial=0.0) == 0.0
            assert np.abs(np.diff(plan.ankle_rotations[:, foot], axis=0))[still].max(initial=0.0) == 0.0
        # Double support between steps: a foot lands before the other lifts.
        measures = gait_measures(plan.contacts, plan.ankles)
        assert measures.steps == plan.num_steps
        assert abs(np.angle(np.exp(1j * (plan.heading[-1] - goal_heading)))) < 1e-9
        assert duration <= gait.GaitSettings().max_walk_time + 0.6  # room for the reach in an 8 s window


def test_stance_is_sixty_percent_of_a_cycle(random_walks):
    shares = []
    for _, _, plan, _ in random_walks:
        if plan.num_steps >= 4:
            measures = gait_measures(plan.contacts, plan.ankles)
            assert len(measures.stance_shares) >= 2
            shares.append(measures.stance_shares)
    shares = np.concatenate(shares)
    assert 0.55 <= shares.min() and shares.max() <= 0.65  # 30 fps rounds a cycle of ~33 frames
    assert abs(np.median(shares) - 0.6) < 0.02


def test_a_four_metre_walk_has_human_cadence_stride_and_speed():
    for seed in range(4):
        for distance in (3.6, 4.0, 4.4):
            plan = straight(distance, seed)
            measures = gait_measures(plan.contacts, plan.ankles)
            assert 100 <= measures.cadence <= 125, (distance, measures.cadence)
            assert 1.2 <= np.median(measures.strides) <= 1.55, (distance, measures.strides)
            speed = distance / measures.walking_time  # mean over the walk, start and stop included
            assert 1.1 <= speed <= 1.4, (distance, speed)
            # The walk ratio of the literature, from the measured step length (half a stride).
            assert 0.0055 <= np.median(measures.strides) / 2 / measures.cadence <= 0.0075


def test_shorter_walks_take_fewer_shorter_slower_steps():
    distances = (0.5, 1.0, 2.0, 3.0, 4.0)
    measured = [gait_measures(straight(distance).contacts, straight(distance).ankles) for distance in distances]
    steps = [m.steps for m in measured]
    speeds = [d / m.walking_time for d, m in zip(distances, measured)]
    assert steps == sorted(steps) and steps[0] < steps[-1]
    assert speeds == sorted(speeds) and speeds[0] < 0.5 * speeds[-1]
    assert measured[0].cadence < 90 and 100 < measured[-1].cadence
    times = [m.walking_time for m in measured]  # a longer walk never takes less time
    assert times == sorted(times) and times[-1] > times[0] + 1.0
    longest_strides = [m.strides.max(initial=0.0) for m in measured]
    assert longest_strides[1] < 0.8 < 1.2 < longest_strides[-1]
    # A few steps on the spot turn the character round where it stands.
    plan, duration = planned_walk(0.1, 0.0, 0.0, np.pi - 1e-3, 0)
    measures = gait_measures(plan.contacts, plan.ankles)
    assert 4 <= measures.steps <= 6 and 80 <= measures.cadence <= 120 and duration < 3.5


def test_walks_of_every_length_stay_in_the_literature_ranges(random_walks):
    """Over random start/goal pairs (turns up to 180° each way): cadence 60–130 steps/min
    (slow shuffles to brisk walking), no stride over 2 m, and walks of 3.5 m or more at
    100–125 steps/min with median strides of 1.1–1.55 m (turns on the spot shorten some)."""
    for distance, _, plan, _ in random_walks:
        measures = gait_measures(plan.contacts, plan.ankles)
        assert 60 <= measures.cadence <= 130, (distance, measures.cadence)
        assert measures.strides.max(initial=0.0) < 2.0
        if distance >= 3.5:
            assert 100 <= measures.cadence <= 125, (distance, measures.cadence)
            assert 1.1 <= np.median(measures.strides) <= 1.55, (distance, measures.strides)


def test_bad_settings_and_inputs_are_refused():
    with pytest.raises(ValueError, match="stance_fraction"):
        gait.GaitSettings(stance_fraction=0.45)
    with pytest.raises(ValueError, match="min_step_time"):
        gait.GaitSettings(min_step_time=1.0, max_step_time=0.5)
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        gait.walk_duration(np.zeros(3), 0.0, np.ones(2), 0.0)


@pytest.fixture(scope="module")
def generated_walks(anny_body):
    """Three long (3.5–4 m from the object) and three short (0.3–1 m) starts, the real generator."""
    torch.set_num_threads(1)
    items = []
    for start_distance in ((3.5, 4.0), (0.3, 1.0)):
        settings = procedural.ProceduralSettings(starts_per_target=3, grasp=FAST_GRASP, start_distance=start_distance)
        items += list(procedural.ProceduralSource(settings).generate(3, range(3)))
    return items


def test_generated_walks_plant_a_foot_in_every_frame_with_human_gait(generated_walks, anny_body):
    ankles = [chain[2] for chain in anny_body.leg_chains]
    distances = []
    for item in generated_walks:
        joints, contacts = item["joints"].astype(np.float64), item["contacts"]
        assert len(joints) / FPS <= procedural.MAX_SECONDS and len(joints) <= 240  # the model takes 8 s
        assert contacts.max(axis=1).min() == 1.0  # a planted foot in every frame
        assert contacts[0].all() and contacts[-1].all()  # double support at start and stop
        for side, chain in enumerate(anny_body.leg_chains):
            still = (contacts[1:, side] > 0) & (contacts[:-1, side] > 0)
            speed = np.linalg.norm(np.diff(joints[:, [chain[2], chain[3]], :2], axis=0), axis=-1) * FPS
            assert speed[still].max(initial=0.0) < 0.01  # m/s: a planted foot stays put
        measures = gait_measures(contacts, joints[:, ankles])
        distance = float(np.linalg.norm(joints[-1, 0, :2] - joints[0, 0, :2]))
        distances.append(distance)
        assert measures.steps >= 2
        if measures.steps >= 4:
            assert 0.55 <= measures.stance_shares.min() and measures.stance_shares.max() <= 0.65
        if distance >= 3.0:
            assert 100 <= measures.cadence <= 125, (distance, measures.cadence)
            assert 1.1 <= np.median(measures.strides) <= 1.55, (distance, measures.strides)
        elif distance < 1.2:
            assert measures.cadence <= 110, (distance, measures.cadence)
            assert measures.strides.max(initial=0.0) < 1.0, (distance, measures.strides)
    assert max(distances) >= 3.0 and min(distances) < 1.2  # both ends of the range were generated
