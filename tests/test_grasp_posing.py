"""The grasp stage's cached posing path must equal the body model's own forward."""

import torch

from pykin_grasp.body.pose import matrix_to_rotation_6d
from pykin_grasp.grasp.posing import FixedShapePosing
from pykin_grasp.rotations import axis_angle_to_matrix


def test_fixed_shape_posing_matches_body_forward(anny_body):
    shape = anny_body.default_shape()
    posing = FixedShapePosing(anny_body, shape)
    standing = anny_body.standing_pose()
    generator = torch.Generator().manual_seed(0)
    rotations = standing.rotation_matrices().expand(3, -1, -1, -1)
    rotations = rotations @ axis_angle_to_matrix(0.4 * torch.randn(3, rotations.shape[1], 3, generator=generator))
    transl = standing.transl + 0.3 * torch.randn(3, 3, generator=generator)
    joints, hand = posing(transl, rotations)
    pose = type(standing)(
        transl=transl,
        root_orient=matrix_to_rotation_6d(rotations[:, 0]),
        body_pose=matrix_to_rotation_6d(rotations[:, 1 : 1 + standing.body_pose.shape[-2]]),
        hand_pose=matrix_to_rotation_6d(rotations[:, 1 + standing.body_pose.shape[-2] :]),
    )
    reference = anny_body.forward(pose, shape)
    torch.testing.assert_close(joints, reference.joints, atol=2e-5, rtol=0)
    torch.testing.assert_close(hand, reference.hand_vertices, atol=2e-5, rtol=0)


def test_axis_angle_matches_pytorch_kinematics_and_has_finite_gradient_at_zero():
    from pytorch_kinematics.transforms import axis_angle_to_quaternion, quaternion_to_matrix

    vectors = torch.tensor([[0.3, -0.2, 0.9], [1e-7, 0.0, 0.0], [0.0, 2.5, 0.0]], dtype=torch.float64)
    reference = quaternion_to_matrix(axis_angle_to_quaternion(vectors))
    torch.testing.assert_close(axis_angle_to_matrix(vectors), reference, atol=1e-12, rtol=0)
    zero = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    axis_angle_to_matrix(zero).sum().backward()
    assert torch.isfinite(zero.grad).all()
