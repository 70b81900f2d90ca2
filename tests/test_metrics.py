"""The motion metrics against hand-computed values and naive references; bad input raises."""

import numpy as np
import pytest

from pykin_grasp import metrics

FPS = 30.0


def test_end_mjd_one_centimetre_offset_is_ten_millimetres():
    rng = np.random.default_rng(0)
    target = rng.normal(size=(4, 42, 3))
    direction = rng.normal(size=(4, 42, 3))
    direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
    result = metrics.end_mjd(target + 0.01 * direction, target, body_idx=range(22), hand_idx=range(22, 37))
    assert result.body_mm == pytest.approx(10.0, abs=1e-9)
    assert result.hand_mm == pytest.approx(10.0, abs=1e-9)


def test_end_mjd_against_a_loop():
    rng = np.random.default_rng(1)
    last, target = rng.normal(size=(3, 10, 3)), rng.normal(size=(3, 10, 3))
    body, hand = [0, 2, 4], [5, 9]
    expected_body = np.mean([np.sqrt(np.sum((last[b, j] - target[b, j]) ** 2)) for b in range(3) for j in body]) * 1e3
    expected_hand = np.mean([np.sqrt(np.sum((last[b, j] - target[b, j]) ** 2)) for b in range(3) for j in hand]) * 1e3
    result = metrics.end_mjd(last, target, body, hand)
    assert result.body_mm == pytest.approx(expected_body, rel=1e-12)
    assert result.hand_mm == pytest.approx(expected_hand, rel=1e-12)


def naive_pskl(generated, reference, fps):
    """The definition spelled out: explicit DFT sums, loops over features."""
    frames = min(len(m) for m in list(generated) + list(reference))

    def spectra(motions):
        accelerations = [(m[2:frames] - 2 * m[1 : frames - 1] + m[: frames - 2]) * fps**2 for m in motions]
        n = frames - 2
        features = accelerations[0].shape[1] * 3
        power = np.zeros((n, features))
        k = np.arange(n)
        dft = np.exp(-2j * np.pi * np.outer(k, k) / n)
        for a in accelerations:
            flat = a.reshape(n, -1)
            for f in range(features):
                power[:, f] += np.abs(dft @ flat[:, f]) ** 2
        power += 1e-8
        return power / power.sum(axis=0)

    p, q = spectra(generated), spectra(reference)
    kl = lambda a, b: np.mean([np.sum(a[:, f] * np.log(a[:, f] / b[:, f])) for f in range(a.shape[1])])  # noqa: E731
    return kl(p, q), kl(q, p)


def test_pskl_matches_the_definition_spelled_out():
    rng = np.random.default_rng(2)
    generated = np.cumsum(rng.normal(size=(3, 16, 4, 3)) * 0.01, axis=1)
    reference = np.cumsum(rng.normal(size=(5, 16, 4, 3)) * 0.02, axis=1) + np.sin(np.arange(16) / 3.0)[:, None, None]
    result = metrics.pskl_j(generated, reference, fps=FPS)
    expected = naive_pskl(generated, reference, FPS)
    assert result.generated_to_reference == pytest.approx(expected[0], rel=1e-9)
    assert result.reference_to_generated == pytest.approx(expected[1], rel=1e-9)
    assert result.frames == 16


def test_pskl_of_a_set_with_itself_is_zero_and_asymmetric_between_sets():
    rng = np.random.default_rng(3)
    smooth = np.cumsum(np.cumsum(rng.normal(size=(4, 30, 5, 3)), axis=1), axis=1) * 1e-3
    jittery = smooth + rng.normal(size=smooth.shape) * 1e-3
    same = metrics.pskl_j(smooth, smooth)
    assert same.generated_to_reference == pytest.approx(0.0, abs=1e-12)
    assert same.reference_to_generated == pytest.approx(0.0, abs=1e-12)
    different = metrics.pskl_j(smooth, jittery)
    assert different.generated_to_reference > 0.01 and different.reference_to_generated > 0.01
    assert abs(different.generated_to_reference - different.reference_to_generated) > 1e-3


def test_pskl_crops_sets_of_different_length_to_their_first_common_frames():
    rng = np.random.default_rng(4)
    generated = np.cumsum(rng.normal(size=(3, 25, 2, 3)), axis=1)
    reference = [np.cumsum(rng.normal(size=(t, 2, 3)), axis=1) for t in (18, 22)]
    result = metrics.pskl_j(generated, reference)
    assert result.frames == 18
    cropped = metrics.pskl_j(generated[:, :18], [r[:18] for r in reference])
    assert result.generated_to_reference == cropped.generated_to_reference
    assert result.reference_to_generated == cropped.reference_to_generated
    assert result.generated_to_reference == pytest.approx(naive_pskl(generated, reference, FPS)[0], rel=1e-9)


def feet_path(velocity_m_s, frames=31, height=0.0):
    t = np.arange(frames) / FPS
    feet = np.zeros((frames, 2, 3))
    feet[:, 0, 0] = velocity_m_s * t
    feet[:, 1, 0] = 0.3 + velocity_m_s * t
    feet[:, 1, 1] = 0.2
    feet[:, :, 2] = height
    return feet


def test_feet_sliding_at_one_metre_per_second_skate_at_100_cm_per_second():
    result = metrics.skating(feet_path(1.0), fps=FPS)
    assert result.speed_cm_s == pytest.approx(100.0, rel=1e-9)
    assert result.ratio == 1.0


def test_skating_takes_the_slower_foot_and_the_ratio_its_thresholds():
    feet = feet_path(1.0)
    feet[:, 1, 0] = 0.3  # the right foot stays planted: walking, not skating
    assert metrics.skating(feet).speed_cm_s == pytest.approx(0.0, abs=1e-12)
    assert metrics.skating(feet).ratio == 1.0  # but the left one slides on the ground
    assert metrics.skating(feet_path(1.0, height=0.2)).ratio == 0.0  # in the air
    assert metrics.skating(feet_path(0.001 * FPS)).ratio == 0.0  # 1 mm/frame is under 2.5 mm
    assert metrics.skating(feet_path(0.004 * FPS)).ratio == 1.0  # 4 mm/frame is over it


def test_foot_ground_penetration_and_float():
    feet = feet_path(0.0, height=-0.01)
    assert metrics.foot_ground(feet).penetration_cm == pytest.approx(1.0)
    assert metrics.foot_ground(feet).float_cm == 0.0
    lifted = feet_path(0.0, height=0.07)
    assert metrics.foot_ground(lifted, rest_height=0.05).float_cm == pytest.approx(2.0)


def test_bone_length_drift_zero_for_rigid_motion_and_exact_for_a_stretch():
    parents = [-1, 0, 1]
    rest = np.array([[0, 0, 0], [0.3, 0, 0], [0.3, 0.2, 0]], dtype=float)
    angles = np.linspace(0, 1, 20)
    rotations = np.stack(
        [np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]) for a in angles]
    )
    rigid = np.einsum("tij,kj->tki", rotations, rest) + np.array([0.1, 0.2, 0.3])
    assert metrics.bone_length_drift(rigid, parents).max_mm == pytest.approx(0.0, abs=1e-9)
    stretched = rigid.copy()
    stretched[10:, 2] += (stretched[10:, 2] - stretched[10:, 1]) / 0.2 * 0.001  # 1 mm longer
    drift = metrics.bone_length_drift(stretched, parents, reference_lengths=[0.3, 0.2])
    assert drift.max_mm == pytest.approx(1.0, rel=1e-6)
    assert drift.mean_mm == pytest.approx(1.0 * 10 / 20 / 2, rel=1e-6)


def test_jerk_of_a_cubic_is_six_times_its_coefficient():
    t = np.arange(40) / FPS
    joints = np.zeros((40, 2, 3))
    joints[:, :, 0] = (2.0 * t**3)[:, None]
    assert metrics.jerk(joints, fps=FPS) == pytest.approx(12.0, rel=1e-6)


@pytest.mark.parametrize(
    "call, error, message",
    [
        (lambda: metrics.end_mjd(np.zeros((2, 5, 3)), np.zeros((2, 4, 3)), [0], [1]), ValueError, r"target_joints must have shape \(2, 5, 3\)"),
        (lambda: metrics.end_mjd(np.zeros((2, 5)), np.zeros((2, 5)), [0], [1]), ValueError, r"joints_last must have shape"),
        (lambda: metrics.end_mjd(np.zeros((2, 5, 3)), np.zeros((2, 5, 3)), [0], [7]), ValueError, r"hand_idx must index joints"),
        (lambda: metrics.end_mjd(np.full((1, 5, 3), np.nan), np.zeros((1, 5, 3)), [0], [1]), ValueError, "finite"),
        (lambda: metrics.pskl_j(np.zeros((2, 2, 4, 3)), np.zeros((2, 9, 4, 3))), ValueError, "at least 3 frames"),
        (lambda: metrics.pskl_j(np.zeros((2, 9, 4, 3)), np.zeros((2, 9, 5, 3))), ValueError, "same joints"),
        (lambda: metrics.pskl_j(np.zeros((2, 9, 4)), np.zeros((2, 9, 4, 3))), ValueError, r"generated must have shape"),
        (lambda: metrics.pskl_j([], np.zeros((2, 9, 4, 3))), ValueError, "at least one motion"),
        (lambda: metrics.pskl_j(np.zeros((2, 9, 4, 3)), np.zeros((2, 9, 4, 3)), fps=0), ValueError, "fps"),
        (lambda: metrics.pskl_j("motions", np.zeros((2, 9, 4, 3))), TypeError, "list of"),
        (lambda: metrics.skating(np.zeros((1, 2, 3))), ValueError, "at least 2 frames"),
        (lambda: metrics.skating(np.zeros((10, 3, 3))), ValueError, r"foot_joints must have shape \(\*, 2, 3\)"),
        (lambda: metrics.skating(np.array([["a", "b", "c"]] * 2)), TypeError, "numeric"),
        (lambda: metrics.jerk(np.zeros((3, 4, 3))), ValueError, "at least 4 frames"),
        (lambda: metrics.bone_length_drift(np.zeros((3, 3, 3)), [-1, 0]), ValueError, "parents must be 3"),
    ],
)
def test_bad_input_raises(call, error, message):
    with pytest.raises(error, match=message):
        call()
