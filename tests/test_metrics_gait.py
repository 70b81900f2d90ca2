"""Gait metrics against per-frame brute-force references on built foot tracks (a walk of a known
step pattern, both feet gliding, a single-frame jump) and on procedural walks."""

import math

import numpy as np
import pytest

from pykin_grasp.metrics import gait
from pykin_grasp.metrics.gait import gait_metrics, planted_feet

FPS = 30.0
REST = 0.04  # the foot joints' resting height in these tracks, m


def reference_planted(feet, fps, rest):
    """Frame by frame: low, and slow over each frame step next to the frame."""
    T = len(feet)
    planted = np.zeros((T, 2), dtype=bool)
    for t in range(T):
        for foot in range(2):
            neighbours = [s for s in (t - 1, t + 1) if 0 <= s < T]
            speeds = [math.dist(feet[s, foot], feet[t, foot]) * fps for s in neighbours]
            planted[t, foot] = max(speeds) < 0.3 and feet[t, foot, 2] <= rest + 0.05
    return planted


def reference_percentile(values, q):
    """The linear-interpolation percentile, from the sorted values."""
    ordered = sorted(values)
    position = q / 100 * (len(ordered) - 1)
    low = int(math.floor(position))
    high = min(low + 1, len(ordered) - 1)
    return ordered[low] + (position - low) * (ordered[high] - ordered[low])


def reference_metrics(feet, fps=FPS, rest=REST):
    T = len(feet)
    planted = reference_planted(feet, fps, rest)
    accelerations = [
        math.dist(tuple(feet[t + 1, f] - feet[t, f]), tuple(feet[t, f] - feet[t - 1, f])) * fps**2 for t in range(1, T - 1) for f in range(2)
    ]
    landings, strides = [], []
    for foot in range(2):
        stood = 0
        for t in range(1, T):
            if planted[t, foot] and not planted[t - 1, foot]:
                landings.append(t)
                strides.append(math.dist(feet[t, foot, :2], feet[stood, foot, :2]))
                stood = t
    landings.sort()
    cadence = 60 * (len(landings) - 1) / ((landings[-1] - landings[0]) / fps) if len(landings) >= 2 else math.nan
    return {
        "no_planted_share": sum(not planted[t].any() for t in range(T)) / T,
        "foot_acc_p995_m_s2": reference_percentile(accelerations, 99.5) if accelerations else math.nan,
        "pop_share": sum(a > 60 for a in accelerations) / len(accelerations) if accelerations else math.nan,
        "steps": len(landings),
        "cadence_steps_min": cadence,
        "stride_m": float(np.median(strides)) if strides else math.nan,
    }


def assert_matches_reference(feet, **options):
    result = gait_metrics(feet, fps=FPS, rest_height=REST, **options)
    expected = reference_metrics(feet)
    for name, value in expected.items():
        got = getattr(result, name)
        if isinstance(value, float) and math.isnan(value):
            assert math.isnan(got), name
        else:
            assert got == pytest.approx(value, rel=1e-9, abs=1e-9), name
    return result


def stepping_feet(steps=6, step_frames=15, swing_frames=10, stride=1.0, lead=0):
    """Two feet 0.2 m apart walking along +x: every ``step_frames`` one foot swings ``stride``
    over ``swing_frames`` frames on a minimum-jerk path with an 8 cm arc, the feet taking turns;
    the other stands. Both stand for 10 frames at either end."""
    T = 10 + steps * step_frames + 10
    feet = np.zeros((T, 2, 3))
    feet[:, 0, 1], feet[:, 1, 1] = 0.1, -0.1
    feet[..., 2] = REST
    position = [0.0, 0.0]
    for k in range(steps):
        foot = (lead + k) % 2
        length = stride
        lift = 10 + k * step_frames
        s = np.arange(1, swing_frames + 1) / swing_frames
        progress = s**3 * (10 - 15 * s + 6 * s**2)
        frames = np.arange(lift + 1, lift + 1 + swing_frames)
        feet[frames, foot, 0] = position[foot] + length * progress
        feet[frames, foot, 2] = REST + 0.08 * np.sin(np.pi * s)
        position[foot] += length
        feet[lift + 1 + swing_frames :, foot, 0] = position[foot]
    return feet


def test_a_walk_of_known_steps():
    feet = stepping_feet()
    result = assert_matches_reference(feet)
    assert result.no_planted_share == 0.0 and result.pop_share == 0.0
    assert result.steps == 6
    assert result.cadence_steps_min == pytest.approx(60 / (15 / FPS))  # a landing every 15 frames: 120 steps/min
    assert result.stride_m == pytest.approx(1.0)


def test_both_feet_gliding():
    T = 40
    feet = np.zeros((T, 2, 3))
    feet[:, 0, 1], feet[:, 1, 1] = 0.1, -0.1
    feet[..., 0] = (np.arange(T) / FPS)[:, None]  # 1 m/s, on the ground
    feet[..., 2] = REST
    result = assert_matches_reference(feet)
    assert result.no_planted_share == 1.0 and result.steps == 0
    assert math.isnan(result.cadence_steps_min) and math.isnan(result.stride_m)
    assert result.foot_acc_p995_m_s2 == pytest.approx(0.0, abs=1e-9) and result.pop_share == 0.0
    # the same glide at 0.25 m/s is slow enough to count as planted
    feet[..., 0] *= 0.25
    assert gait_metrics(feet, FPS, REST).no_planted_share == 0.0


def test_a_single_frame_jump_pops_twice():
    T = 30
    feet = np.zeros((T, 2, 3))
    feet[:, 1, 1] = -0.2
    feet[..., 2] = REST
    feet[12:, 0, 0] += 0.1  # the left foot jumps 10 cm between frames 11 and 12, and stays
    result = assert_matches_reference(feet)
    # the two second differences around the jump are 0.1 * 30^2 = 90 m/s^2
    assert result.pop_share == pytest.approx(2 / (2 * (T - 2)))
    assert result.foot_acc_p995_m_s2 > 60
    # the jump's frames are not planted (a 3 m/s step), the right foot stands throughout
    planted = planted_feet(feet, FPS, REST)
    assert not planted[11:13, 0].any() and planted[:, 1].all() and result.no_planted_share == 0.0
    # a foot that jumps up and comes straight back is not planted either (central differences
    # would call the frame's neighbours still)
    feet[20, 0, 2] += 0.02
    assert not planted_feet(feet, FPS, REST)[19:22, 0].any()
    # and a lifted foot is not planted even when still
    feet[:, 0, 2] = REST + 0.06
    assert not planted_feet(feet, FPS, REST)[:, 0].any()


def test_short_motions_and_bad_input():
    feet = np.zeros((2, 2, 3))
    result = gait_metrics(feet, FPS)
    assert math.isnan(result.foot_acc_p995_m_s2) and math.isnan(result.pop_share) and result.no_planted_share == 0.0
    with pytest.raises(ValueError, match=r"\(\*, 2, 3\)"):
        gait_metrics(np.zeros((5, 3, 3)))
    with pytest.raises(ValueError, match="at least 2 frames"):
        gait_metrics(np.zeros((1, 2, 3)))
    with pytest.raises(ValueError, match="fps"):
        gait_metrics(np.zeros((5, 2, 3)), fps=0)
    with pytest.raises(ValueError, match="rest_height"):
        gait_metrics(np.zeros((5, 2, 3)), rest_height=float("nan"))
    with pytest.raises(TypeError, match="numeric"):
        gait_metrics(np.full((5, 2, 3), "a"))


@pytest.fixture(scope="module")
def procedural_walks(anny_body):
    from post_motions import walk_motion

    from pykin_grasp.data import procedural

    walks = []
    for distance, turn, seed in ((0.8, 0.5, 1), (2.4, -1.0, 2), (3.6, 2.5, 4)):
        character = procedural.character_of(anny_body, anny_body.random_shapes(1, seed=seed)[0])
        walks.append((walk_motion(anny_body, character, distance, turn, seed), character))
    return walks


def test_procedural_walks_have_a_planted_foot_in_every_frame(anny_body, procedural_walks):
    """The planted rule holds in every frame of the data's walks (its labelled plants are
    planted by it), and their feet stay under the pop threshold."""
    for walk, character in procedural_walks:
        feet = walk.joints[:, list(anny_body.feet)].double().numpy()
        rest = float(character.standing_joints[list(anny_body.feet), 2].min())
        result = gait_metrics(feet, walk.fps, rest)
        assert result.no_planted_share == 0.0
        assert result.pop_share == 0.0 and result.foot_acc_p995_m_s2 < 60
        assert result.steps >= 2 and 60 < result.cadence_steps_min < 240
        labelled = walk.contacts.numpy() > 0.5
        planted = planted_feet(feet, walk.fps, rest)
        assert planted[labelled].mean() > 0.95
        assert gait.POP_ACCELERATION_M_S2 == 60.0
