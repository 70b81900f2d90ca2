"""Gait metrics of one motion's feet: how often no foot is planted, how hard the feet accelerate
(and how often they pop), cadence and stride. Plain numpy over the two foot joints.

Conventions: metres and seconds, world Z-up with the ground at z = 0, the foot joints of the body
model (``body_model.feet``, left then right: the joints SKATING measures).

A foot is *planted* in a frame when its joint is low, at most ``PLANTED_HEIGHT_M`` above its
resting height, and slow: both frame steps next to the frame (the one step at the motion's
ends) slower than ``PLANTED_SPEED_M_S``. The procedural data meets this in every frame (a
planted foot of its gait is copied frame to frame, and a swing starts and ends at rest), so a
frame with no planted foot is one the data never shows. Taking the larger of the two adjacent
steps (not the central difference) keeps a foot that jumps and comes back from reading as still.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pykin_grasp.metrics._arrays import as_float_array, check_fps

__all__ = ["GAIT_NOTE", "POP_ACCELERATION_M_S2", "GaitMetrics", "gait_metrics", "planted_feet"]

PLANTED_SPEED_M_S = 0.3
PLANTED_HEIGHT_M = 0.05
# A foot whose velocity changes by more than this in one frame "pops": at 30 fps, a jump of
# 2 m/s between two frame steps (the data's feet stay under 30 m/s^2 at the 99.5th percentile).
POP_ACCELERATION_M_S2 = 60.0
# What the gait columns are, as report.json's settings say it.
GAIT_NOTE = (
    f"a foot is planted where its joint is at most {PLANTED_HEIGHT_M * 100:g} cm above its resting height and both "
    f"frame steps next to the frame are slower than {PLANTED_SPEED_M_S:g} m/s; no_planted_share: frames with neither "
    f"foot planted; foot_acc_p995_m_s2: 99.5th percentile of the foot joints' second-difference accelerations; "
    f"pop_share: share of those above {POP_ACCELERATION_M_S2:g} m/s2; cadence: landings per minute between the first "
    f"and last landing; stride: median horizontal distance between a foot's successive plants"
)


@dataclass(frozen=True)
class GaitMetrics:
    """The gait of one motion.

    no_planted_share: share of frames in which neither foot is planted, in [0, 1].
    foot_acc_p995_m_s2: 99.5th percentile of the foot joints' acceleration magnitudes (both
        feet, every interior frame), m/s^2; NaN under 3 frames.
    pop_share: share of those (foot, frame) accelerations above ``POP_ACCELERATION_M_S2``; NaN
        under 3 frames.
    steps: landings (a planted run of a foot that follows one of its unplanted runs).
    cadence_steps_min: steps per minute between the first and the last landing of either foot,
        (landings - 1) / that time; NaN with fewer than two landings.
    stride_m: median horizontal distance from where a foot stood to where it lands next (its
        planted run's first frame; the motion's first frame for a run holding it), metres; NaN
        without a landing.
    """

    no_planted_share: float
    foot_acc_p995_m_s2: float
    pop_share: float
    steps: int
    cadence_steps_min: float
    stride_m: float


def planted_feet(foot_joints, fps: float = 30.0, rest_height: float = 0.0) -> np.ndarray:
    """(T, 2) bool: where each foot is planted (the rule in the module's docstring).

    Args:
        foot_joints: (T, 2, 3) left and right foot joint positions, metres; T >= 2.
        fps: frames per second.
        rest_height: the foot joint's height when the foot stands flat, metres.
    """
    fps = check_fps(fps)
    feet = as_float_array("foot_joints", foot_joints, (None, 2, 3), min_frames=2)
    if not np.isfinite(rest_height):
        raise ValueError(f"rest_height must be finite (metres), got {rest_height!r}")
    step_speed = np.linalg.norm(np.diff(feet, axis=0), axis=-1) * fps  # (T-1, 2)
    before = np.concatenate([step_speed[:1], step_speed])
    after = np.concatenate([step_speed, step_speed[-1:]])
    slow = np.maximum(before, after) < PLANTED_SPEED_M_S
    low = feet[..., 2] <= rest_height + PLANTED_HEIGHT_M
    return slow & low


def _runs(flags: np.ndarray) -> list[tuple[int, int]]:
    padded = np.concatenate([[False], flags, [False]])
    edges = np.flatnonzero(padded[1:] != padded[:-1])
    return list(zip(edges[::2].tolist(), edges[1::2].tolist()))


def gait_metrics(foot_joints, fps: float = 30.0, rest_height: float = 0.0) -> GaitMetrics:
    """The :class:`GaitMetrics` of one motion's feet.

    Args:
        foot_joints: (T, 2, 3) left and right foot joint positions per frame, metres, Z-up,
            ground at z = 0; T >= 2.
        fps: frames per second.
        rest_height: the foot joint's height above the ground when the foot stands flat
            (metres; the body model's standing pose gives it).
    Returns:
        GaitMetrics. Accelerations are second differences (x[t+1] - 2 x[t] + x[t-1]) * fps^2.
    """
    fps = check_fps(fps)
    feet = as_float_array("foot_joints", foot_joints, (None, 2, 3), min_frames=2)
    planted = planted_feet(feet, fps, rest_height)
    if len(feet) >= 3:
        acceleration = np.linalg.norm(feet[2:] - 2.0 * feet[1:-1] + feet[:-2], axis=-1) * fps**2  # (T-2, 2)
        p995 = float(np.percentile(acceleration, 99.5))
        pops = float((acceleration > POP_ACCELERATION_M_S2).mean())
    else:
        p995 = pops = float("nan")
    landings, strides = [], []
    for foot in range(2):
        runs = _runs(planted[:, foot])
        for k, (start, _) in enumerate(runs):
            if start == 0:
                continue
            landings.append(start)
            # where the foot stood before: its previous run's first frame, else the motion's first
            stood = runs[k - 1][0] if k > 0 else 0
            strides.append(float(np.linalg.norm(feet[start, foot, :2] - feet[stood, foot, :2])))
    landings.sort()
    if len(landings) >= 2 and landings[-1] > landings[0]:
        cadence = 60.0 * (len(landings) - 1) * fps / (landings[-1] - landings[0])
    else:
        cadence = float("nan")
    return GaitMetrics(
        no_planted_share=float((~planted.any(axis=1)).mean()),
        foot_acc_p995_m_s2=p995,
        pop_share=pops,
        steps=len(landings),
        cadence_steps_min=cadence,
        stride_m=float(np.median(strides)) if strides else float("nan"),
    )
