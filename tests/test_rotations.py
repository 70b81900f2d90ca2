"""pykin_grasp.rotations against independent references (scipy's Rotation, hand-built matrices)."""

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation, Slerp

from pykin_grasp import rotations


@pytest.fixture
def random_rotations():
    return Rotation.random(64, random_state=3)


def test_axis_angle_round_trips_against_scipy(random_rotations):
    vectors = random_rotations.as_rotvec()
    matrices = rotations.axis_angle_to_matrix(vectors)
    assert isinstance(matrices, np.ndarray) and matrices.shape == (64, 3, 3)
    np.testing.assert_allclose(matrices, random_rotations.as_matrix(), atol=1e-12)
    np.testing.assert_allclose(rotations.matrix_to_axis_angle(matrices), vectors, atol=1e-9)
    # torch in, torch out, any leading dims
    as_torch = rotations.axis_angle_to_matrix(torch.as_tensor(vectors, dtype=torch.float32).reshape(8, 8, 3))
    assert isinstance(as_torch, torch.Tensor) and as_torch.shape == (8, 8, 3, 3) and as_torch.dtype == torch.float32
    np.testing.assert_allclose(rotations.axis_angle_to_matrix(np.zeros(3)), np.eye(3), atol=0)


def test_six_d_is_the_first_two_rows_and_round_trips(random_rotations):
    matrices = random_rotations.as_matrix()
    six_d = rotations.matrix_to_rotation_6d(matrices)
    np.testing.assert_allclose(six_d, matrices[:, :2, :].reshape(64, 6), atol=0)
    np.testing.assert_allclose(rotations.rotation_6d_to_matrix(six_d), matrices, atol=1e-12)
    noisy = matrices + 0.01 * np.random.default_rng(0).normal(size=matrices.shape)
    fixed = rotations.orthonormalize(noisy)
    np.testing.assert_allclose(fixed @ np.swapaxes(fixed, -1, -2), np.broadcast_to(np.eye(3), fixed.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(fixed), 1.0, atol=1e-12)


def test_quaternions_agree_with_scipy_up_to_order_and_sign(random_rotations):
    quaternions = rotations.matrix_to_quaternion(random_rotations.as_matrix())
    xyzw = random_rotations.as_quat()
    reference = np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=1)
    reference *= np.sign(reference[:, :1])
    np.testing.assert_allclose(quaternions, reference, atol=1e-9)
    np.testing.assert_allclose(rotations.quaternion_to_matrix(quaternions), random_rotations.as_matrix(), atol=1e-9)


def test_slerp_against_scipy_and_takes_the_short_arc(random_rotations):
    a, b = random_rotations[:32], random_rotations[32:]
    weights = np.linspace(0, 1, 7)
    result = rotations.slerp(a.as_matrix(), b.as_matrix(), weights)
    assert result.shape == (7, 32, 3, 3)
    for j in range(32):
        reference = Slerp([0, 1], Rotation.concatenate([a[j], b[j]]))(weights).as_matrix()
        np.testing.assert_allclose(result[:, j], reference, atol=1e-9)
    same = rotations.slerp(a.as_matrix(), a.as_matrix(), weights)  # equal rotations: no 0/0
    np.testing.assert_allclose(same, np.broadcast_to(a.as_matrix(), same.shape), atol=1e-12)


def test_rotation_between_takes_a_onto_b_by_the_smallest_angle():
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(50, 3)), rng.normal(size=(50, 3))
    a[0], b[0] = [1, 0, 0], [-1, 0, 0]  # opposite
    a[1], b[1] = [0, 0, 2], [0, 0, 1]  # parallel
    matrices = rotations.rotation_between(a, b)
    unit = lambda v: v / np.linalg.norm(v, axis=-1, keepdims=True)  # noqa: E731
    np.testing.assert_allclose(np.einsum("nij,nj->ni", matrices, unit(a)), unit(b), atol=1e-9)
    angles = np.linalg.norm(Rotation.from_matrix(matrices).as_rotvec(), axis=-1)
    expected = np.arccos(np.clip(np.sum(unit(a) * unit(b), -1), -1, 1))
    np.testing.assert_allclose(angles, expected, atol=1e-7)


def test_heading_convention_zero_faces_minus_y_and_quarter_turn_faces_plus_x():
    np.testing.assert_allclose(rotations.heading_vector(0.0), [0.0, -1.0], atol=1e-15)
    np.testing.assert_allclose(rotations.heading_vector(math.pi / 2), [1.0, 0.0], atol=1e-15)
    headings = np.linspace(-3.1, 3.1, 21)
    np.testing.assert_allclose(rotations.heading_of(rotations.heading_vector(headings)), headings, atol=1e-12)
    # a root turned by yaw ψ about +Z faces heading ψ
    np.testing.assert_allclose(rotations.yaw_of_matrix(rotations.yaw_matrix(headings)), headings, atol=1e-12)
    np.testing.assert_allclose(rotations.yaw_matrix(0.3), Rotation.from_euler("z", 0.3).as_matrix(), atol=1e-12)
    # the forward of heading ψ is the rest forward -Y turned by yaw ψ
    turned = np.einsum("nij,j->ni", rotations.yaw_matrix(headings), [0.0, -1.0, 0.0])[:, :2]
    np.testing.assert_allclose(turned, rotations.heading_vector(headings), atol=1e-12)
    assert rotations.wrap_angle(3 * math.pi) == pytest.approx(math.pi)
    np.testing.assert_allclose(rotations.wrap_angle(np.array([-math.pi, 4.0, -4.0])), [math.pi, 4.0 - 2 * math.pi, 2 * math.pi - 4.0])
