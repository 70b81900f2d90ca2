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
    """The definition spelled out: explicit DFT sums, loops over features; unequal lengths
    cropped to their last common frames."""
    frames = min(len(m) for m in list(generated) + list(reference))

    def spectra(motions):
        motions = [m[len(m) - frames :] for m in motions]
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


@pytest.mark.parametrize("frames", [16, 17])  # an even and an odd number of accelerations
def test_pskl_matches_the_definition_spelled_out(frames):
    rng = np.random.default_rng(2)
    generated = np.cumsum(rng.normal(size=(3, frames, 4, 3)) * 0.01, axis=1)
    reference = np.cumsum(rng.normal(size=(5, frames, 4, 3)) * 0.02, axis=1) + np.sin(np.arange(frames) / 3.0)[:, None, None]
    result = metrics.pskl_j(generated, reference, fps=FPS)
    expected = naive_pskl(generated, reference, FPS)
    assert result.generated_to_reference == pytest.approx(expected[0], rel=1e-9)
    assert result.reference_to_generated == pytest.approx(expected[1], rel=1e-9)
    assert result.frames == frames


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


def test_pskl_crops_sets_of_different_length_to_their_last_common_frames():
    rng = np.random.default_rng(4)
    generated = np.cumsum(rng.normal(size=(3, 25, 2, 3)), axis=1)
    reference = [np.cumsum(rng.normal(size=(t, 2, 3)), axis=1) for t in (18, 22)]
    result = metrics.pskl_j(generated, reference)
    assert result.frames == 18
    cropped = metrics.pskl_j(generated[:, -18:], [r[-18:] for r in reference])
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


# ---- hand-object metrics -------------------------------------------------------------------


def hand_sized_ellipsoid():
    """A closed hand-sized solid (~9 x 4 x 2.5 cm, 642 vertices)."""
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=3)
    return np.asarray(sphere.vertices) * [0.045, 0.02, 0.0125], np.asarray(sphere.faces)


def object_cylinder():
    import trimesh

    from pykin_grasp import geometry

    can = trimesh.creation.cylinder(radius=0.035, height=0.12, sections=64)
    return geometry.Mesh(np.asarray(can.vertices), np.asarray(can.faces))


def test_inter_volume_is_monotone_in_the_window_and_close_to_exact():
    from pykin_grasp import geometry

    vertices, faces = hand_sized_ellipsoid()
    can = object_cylinder()
    # the hand pushes into the can over 10 frames, then backs out a little over the last 5
    depth = np.concatenate([np.linspace(0.0, 0.07, 10), [0.065, 0.06, 0.055, 0.05, 0.045]])
    frames = np.stack([vertices + [0.035 + 0.045 - d, 0.0, 0.0] for d in depth])
    result = metrics.inter_volume(frames, faces, can)
    assert result.v1_cm3 <= result.v5_cm3 <= result.v10_cm3
    assert result.exact_v1_cm3 <= result.exact_v5_cm3 <= result.exact_v10_cm3
    assert result.frames_cm3.shape == (10,)
    # the deepest frame is within the last 10, not within the last 5
    assert result.v10_cm3 > result.v5_cm3 > result.v1_cm3
    assert result.exact_v10_cm3 > 30.0  # a hand-sized overlap (cm^3)
    overlapping = result.exact_frames_cm3 > 5.0
    error = np.abs(result.frames_cm3 - result.exact_frames_cm3) / result.exact_frames_cm3
    assert overlapping.sum() >= 8 and (error[overlapping] <= 0.15).all(), error
    # and the voxel count converges on the exact volume as the pitch shrinks
    finer = geometry.intersection_volumes(frames[-10:], faces, can, pitch=0.0025) * 1e6
    finer_error = np.abs(finer - result.exact_frames_cm3) / result.exact_frames_cm3
    assert finer_error[overlapping].mean() < error[overlapping].mean()
    assert (finer_error[overlapping] <= 0.05).all(), finer_error
    no_exact = metrics.inter_volume(frames, faces, can, exact=False)
    assert no_exact.exact_v1_cm3 is None and no_exact.v10_cm3 == result.v10_cm3


def test_inter_volume_of_apart_solids_is_zero():
    vertices, faces = hand_sized_ellipsoid()
    frames = np.stack([vertices + [0.5, 0.0, 0.0]] * 3)
    result = metrics.inter_volume(frames, faces, object_cylinder())
    assert result.v10_cm3 == 0.0 and result.exact_v10_cm3 == 0.0


def test_fingertip_distances_are_signed_millimetres():
    can = object_cylinder()
    tips = np.array([[0.045, 0, 0], [0.035, 0, 0.0], [0.025, 0, 0], [0, 0.04, 0], [0, 0, 0.07]])
    result = metrics.fingertip_distances(tips, can)
    np.testing.assert_allclose(result.per_finger_mm, [10.0, 0.0, -10.0, 5.0, 10.0], atol=0.3)


def test_hand_object_bad_input_raises():
    vertices, faces = hand_sized_ellipsoid()
    can = object_cylinder()
    with pytest.raises(ValueError, match=r"hand_vertices must have shape"):
        metrics.inter_volume(vertices, faces, can)
    with pytest.raises(ValueError, match="hand_faces must be an"):
        metrics.inter_volume(vertices[None], faces[:, :2], can)
    with pytest.raises(TypeError, match="obj must be"):
        metrics.inter_volume(vertices[None], faces, "a can")
    with pytest.raises(ValueError, match="at least 1 frames"):
        metrics.inter_volume(np.zeros((0, 5, 3)), faces, can)


from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), frames=st.integers(3, 24), scale=st.floats(1e-3, 10.0))
def test_property_pskl_is_non_negative_and_zero_on_itself(seed, frames, scale):
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(2, frames, 3, 3)) * scale
    b = rng.normal(size=(3, frames + 2, 3, 3))
    result = metrics.pskl_j(a, b)
    assert result.generated_to_reference >= -1e-12 and result.reference_to_generated >= -1e-12
    assert metrics.pskl_j(a, a).generated_to_reference == pytest.approx(0.0, abs=1e-12)
