"""Metrics of a motion's joints: END-MJD, PSKL-J, foot skating, and the extras (foot-ground
penetration/float, bone-length drift, jerk). Plain functions over arrays, units in every name.

Conventions: metres and seconds in, world Z-up with the ground at z = 0, 30 fps unless told.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from pykin_grasp.metrics._arrays import as_float_array, as_index_list, check_fps

__all__ = [
    "BoneLengthDrift",
    "EndMJD",
    "FootGround",
    "PSKL",
    "Skating",
    "bone_length_drift",
    "end_mjd",
    "foot_ground",
    "jerk",
    "pskl_j",
    "skating",
]

# Added to every power spectrum bin before normalising, as the paper's definition does, so that
# empty bins give finite logarithms.
PSKL_EPSILON = 1e-8
# The skating ratio's thresholds (the values most published code uses).
SKATING_HEIGHT_M = 0.05
SKATING_STEP_M = 0.0025


@dataclass(frozen=True)
class EndMJD:
    """Mean joint distance between the last generated frame and the target, millimetres.

    body_mm: over the body joints of every sequence; hand_mm: over the right-hand joints.
    """

    body_mm: float
    hand_mm: float


def end_mjd(joints_last, target_joints, body_idx: Sequence[int], hand_idx: Sequence[int]) -> EndMJD:
    """END-MJD: mean Euclidean distance of the last frame's joints to the target's.

    Args:
        joints_last: (B, J, 3) joint positions of each sequence's last generated frame, metres.
        target_joints: (B, J, 3) the target pose's joint positions, metres.
        body_idx: indices of the body joints; hand_idx: of the right-hand joints.
    Returns:
        EndMJD in millimetres, body and right hand apart (each the mean over B x joints).
    """
    last = as_float_array("joints_last", joints_last, (None, None, 3))
    target = as_float_array("target_joints", target_joints, last.shape)
    if last.shape[0] == 0:
        raise ValueError("joints_last must hold at least one sequence, got B = 0")
    body = as_index_list("body_idx", body_idx, last.shape[1])
    hand = as_index_list("hand_idx", hand_idx, last.shape[1])
    distance_m = np.linalg.norm(last - target, axis=-1)
    return EndMJD(body_mm=float(distance_m[:, body].mean() * 1e3), hand_mm=float(distance_m[:, hand].mean() * 1e3))


@dataclass(frozen=True)
class PSKL:
    """Power-spectrum KL divergence of joint accelerations (natural log, nats).

    generated_to_reference: KL(gen || ref); reference_to_generated: KL(ref || gen).
    frames: the common length T both sets were cropped to (their last T frames).
    """

    generated_to_reference: float
    reference_to_generated: float
    frames: int


def _motion_set(name: str, motions) -> list[np.ndarray]:
    """A set of motions: an (N, T, J, 3) array or a list of (T_i, J, 3) arrays."""
    if hasattr(motions, "detach") or isinstance(motions, np.ndarray):
        array = as_float_array(name, motions, (None, None, None, 3), min_frames=1)
        items = list(array)
    elif isinstance(motions, (list, tuple)):
        items = [as_float_array(f"{name}[{i}]", m, (None, None, 3)) for i, m in enumerate(motions)]
    else:
        raise TypeError(f"{name} must be an (N, T, J, 3) array or a list of (T, J, 3) arrays, got {type(motions).__name__}")
    if not items:
        raise ValueError(f"{name} must hold at least one motion")
    joints = {m.shape[1] for m in items}
    if len(joints) != 1:
        raise ValueError(f"{name}: every motion needs the same number of joints J, got {sorted(joints)}")
    return items


def _acceleration_spectra(motions: list[np.ndarray], frames: int, fps: float) -> np.ndarray:
    """(frames - 2, F) per-feature power spectra of the set's accelerations, normalised to sum 1."""
    x = np.stack([m[len(m) - frames :] for m in motions])  # (N, T, J, 3), end-aligned
    acceleration = (x[:, 2:] - 2.0 * x[:, 1:-1] + x[:, :-2]) * fps**2
    features = acceleration.reshape(acceleration.shape[0], acceleration.shape[1], -1)  # (N, T-2, J*3)
    # The two-sided |FFT|^2 of a real signal is its one-sided (rfft) power mirrored: bin n - k
    # equals bin k. rfft computes half the bins, and numpy's complex fft of these short real
    # series costs several times more.
    spectrum = np.fft.rfft(features, axis=1)
    one_sided = (spectrum.real**2 + spectrum.imag**2).sum(axis=0)
    n = features.shape[1]
    power = np.concatenate([one_sided, one_sided[1 : (n + 1) // 2][::-1]], axis=0) + PSKL_EPSILON
    return power / power.sum(axis=0, keepdims=True)


def _kl(p: np.ndarray, q: np.ndarray) -> float:
    return float(np.mean(np.sum(p * np.log(p / q), axis=0)))


def pskl_j(generated, reference, fps: float = 30.0) -> PSKL:
    """PSKL-J: KL divergences between the power spectra of joint accelerations of two sets.

    Accelerations a = (x[t+2] - 2 x[t+1] + x[t]) * fps^2 (m/s^2); joints x axes are the features;
    the spectrum is the two-sided ``numpy.fft.fft`` along time (no window, no detrending, no mean
    removal); |FFT|^2 is summed over the set's sequences, 1e-8 added, and each feature's spectrum
    normalised to sum 1; KL(P||Q) = sum P ln(P/Q) per feature, then the mean over features.
    Sets (and sequences) of different lengths are compared on their common length: every motion
    is cropped to its last T = min length frames (end-aligned, so the reach and the grasp are
    always inside); equal lengths give the paper's definition exactly.

    Args:
        generated: (N, T, J, 3) array or list of (T_i, J, 3) joint positions, metres.
        reference: (M, T', J, 3) array or list of (T'_i, J, 3), the same J.
        fps: frames per second of both.
    Returns:
        PSKL with both directions and the common length used.
    Raises:
        ValueError: fewer than 3 common frames (no acceleration), different J, NaN/Inf.
    """
    fps = check_fps(fps)
    generated_set = _motion_set("generated", generated)
    reference_set = _motion_set("reference", reference)
    if generated_set[0].shape[1] != reference_set[0].shape[1]:
        raise ValueError(
            f"generated and reference must have the same joints: J = {generated_set[0].shape[1]} vs {reference_set[0].shape[1]}"
        )
    frames = min(m.shape[0] for m in generated_set + reference_set)
    if frames < 3:
        raise ValueError(f"accelerations need at least 3 frames in every motion; the shortest has {frames}")
    p = _acceleration_spectra(generated_set, frames, fps)
    q = _acceleration_spectra(reference_set, frames, fps)
    return PSKL(generated_to_reference=_kl(p, q), reference_to_generated=_kl(q, p), frames=frames)


@dataclass(frozen=True)
class Skating:
    """Foot skating of one motion.

    speed_cm_s: per frame the smaller of the two foot joints' speeds, mean over frames (the
        paper's SKATING), cm/s.
    ratio: fraction of frame steps in which a foot within 5 cm of the ground (at both ends of the
        step) moves more than 2.5 mm horizontally (the widely used skating ratio), in [0, 1].
    """

    speed_cm_s: float
    ratio: float


def skating(foot_joints, fps: float = 30.0) -> Skating:
    """SKATING and the skating ratio of one motion's feet.

    Args:
        foot_joints: (T, 2, 3) left and right foot joint positions per frame, metres, Z-up,
            ground at z = 0; T >= 2.
        fps: frames per second.
    """
    fps = check_fps(fps)
    feet = as_float_array("foot_joints", foot_joints, (None, 2, 3), min_frames=2)
    step = feet[1:] - feet[:-1]  # (T-1, 2, 3)
    speed_m_s = np.linalg.norm(step, axis=-1) * fps
    near_ground = (feet[1:, :, 2] < SKATING_HEIGHT_M) & (feet[:-1, :, 2] < SKATING_HEIGHT_M)
    sliding = np.linalg.norm(step[..., :2], axis=-1) > SKATING_STEP_M
    return Skating(
        speed_cm_s=float(speed_m_s.min(axis=1).mean() * 100.0),
        ratio=float((near_ground & sliding).any(axis=1).mean()),
    )


@dataclass(frozen=True)
class FootGround:
    """How the feet meet the ground, per frame using the lower foot, centimetres.

    penetration_cm: mean over frames of how far the lower foot is below its resting height.
    float_cm: mean over frames of how far the lower foot is above it (both feet in the air).
    """

    penetration_cm: float
    float_cm: float


def foot_ground(foot_joints, rest_height: float = 0.0) -> FootGround:
    """Foot-ground penetration and floating.

    Args:
        foot_joints: (T, 2, 3) foot joint positions, metres, ground at z = 0.
        rest_height: the foot joint's height above the ground when the foot stands flat
            (metres; a body model's standing pose gives it), so a planted foot scores 0.
    """
    feet = as_float_array("foot_joints", foot_joints, (None, 2, 3), min_frames=1)
    if not np.isfinite(rest_height):
        raise ValueError(f"rest_height must be finite (metres), got {rest_height}")
    lowest = feet[:, :, 2].min(axis=1) - rest_height
    return FootGround(
        penetration_cm=float(np.maximum(-lowest, 0.0).mean() * 100.0),
        float_cm=float(np.maximum(lowest, 0.0).mean() * 100.0),
    )


@dataclass(frozen=True)
class BoneLengthDrift:
    """How much bone lengths change over a motion, millimetres.

    mean_mm: mean over frames and bones of |length - reference length|; max_mm: the worst.
    """

    mean_mm: float
    max_mm: float


def bone_length_drift(joints, parents: Sequence[int], reference_lengths=None) -> BoneLengthDrift:
    """Bone-length drift of a motion whose joints should stay rigidly connected.

    Args:
        joints: (T, J, 3) joint positions, metres.
        parents: J parent indices (-1 for the root); bone j joins joint j to parents[j].
        reference_lengths: (K,) lengths of the bones in that order (K = number of non-root
            joints, the dataset's ``bone_lengths``), metres; default: the first frame's.
    """
    positions = as_float_array("joints", joints, (None, None, 3), min_frames=1)
    parent_array = np.asarray(parents)
    if parent_array.shape != (positions.shape[1],) or parent_array.dtype.kind not in "iu":
        raise ValueError(f"parents must be {positions.shape[1]} integer parent indices, got {parents!r}")
    children = np.flatnonzero(parent_array >= 0)
    if parent_array.max() >= positions.shape[1]:
        raise ValueError(f"parents must index joints in [0, {positions.shape[1]}) or be -1")
    lengths = np.linalg.norm(positions[:, children] - positions[:, parent_array[children]], axis=-1)  # (T, K)
    reference = lengths[0] if reference_lengths is None else as_float_array("reference_lengths", reference_lengths, (len(children),))
    drift = np.abs(lengths - reference)
    return BoneLengthDrift(mean_mm=float(drift.mean() * 1e3), max_mm=float(drift.max() * 1e3))


def jerk(joints, fps: float = 30.0) -> float:
    """Mean jerk magnitude of a motion, m/s^3.

    The third difference (x[t+3] - 3 x[t+2] + 3 x[t+1] - x[t]) * fps^3 of every joint, its norm
    averaged over joints and frames.

    Args:
        joints: (T, J, 3) joint positions, metres; T >= 4.
    """
    fps = check_fps(fps)
    x = as_float_array("joints", joints, (None, None, 3), min_frames=4)
    third = (x[3:] - 3.0 * x[2:-1] + 3.0 * x[1:-2] - x[:-3]) * fps**3
    return float(np.linalg.norm(third, axis=-1).mean())
