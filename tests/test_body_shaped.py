"""`BodyModel.with_shape(s).forward(p)` must give what `BodyModel.forward(p, s)` gives, grads included."""

import pytest
import torch

from pykin_grasp import body

from test_body_smplx import random_pose


@pytest.fixture(scope="module")
def smplx_body(synthetic_smplx_dir):
    return body.load("smplx", synthetic_smplx_dir)


@pytest.fixture(params=["anny", "smplx"])
def body_model(request, anny_body):
    return anny_body if request.param == "anny" else request.getfixturevalue("smplx_body")


def assert_same_output(actual: body.BodyOutput, expected: body.BodyOutput) -> None:
    for name in ("joints", "hand_vertices", "vertices", "joint_rotations"):
        a, e = getattr(actual, name), getattr(expected, name)
        assert (a is None) == (e is None), name
        if e is not None:
            torch.testing.assert_close(a, e, atol=1e-6, rtol=0, msg=name)


def test_shaped_forward_equals_forward_for_one_and_several_shapes(body_model):
    one = body_model.random_shapes(1, seed=1)
    shaped = body_model.with_shape(one[0])
    assert isinstance(shaped, body.ShapedBody) and shaped.shape_count == 1
    pose = random_pose(body_model, 3, seed=2)
    for _ in range(2):  # the cached rest data are reused, not consumed
        assert_same_output(shaped.forward(pose, vertices=True), body_model.forward(pose, one, vertices=True))
    assert_same_output(shaped.forward(pose[0]), body_model.forward(pose[0], one))

    several = body_model.random_shapes(2, seed=3)
    poses = random_pose(body_model, 8, seed=4).reshape(2, 4)
    assert_same_output(body_model.with_shape(several).forward(poses), body_model.forward(poses, several))


def test_forward_matrices_equals_forward_of_the_pose(body_model):
    shaped = body_model.with_shape()
    pose = random_pose(body_model, 4, seed=5)
    expected = body_model.forward(pose)
    assert_same_output(shaped.forward_matrices(pose.transl, pose.rotation_matrices()), expected)
    without_hand = shaped.forward_matrices(pose.transl, pose.rotation_matrices(), hand=False)
    assert without_hand.hand_vertices is None
    torch.testing.assert_close(without_hand.joints, expected.joints, atol=1e-6, rtol=0)
    # the root joint's bone turns with the root rotation alone
    torch.testing.assert_close(expected.joint_rotations[:, 0], pose.rotation_matrices()[:, 0], atol=1e-6, rtol=0)
    rest = body_model.forward(body_model.rest_pose((2,))).joint_rotations
    torch.testing.assert_close(rest, torch.eye(3).expand_as(rest), atol=1e-6, rtol=0)


def test_gradients_reach_pose_and_shape_as_through_forward(body_model):
    base_pose = random_pose(body_model, 2, seed=6)
    base_shape = body_model.random_shapes(1, seed=7)

    def gradients(use_shaped: bool):
        vector = base_pose.to_vector().clone().requires_grad_(True)
        shape = base_shape.clone().requires_grad_(True)
        pose = body.Pose.from_vector(vector, body_model)
        if use_shaped:
            output = body_model.with_shape(shape).forward(pose)
        else:
            output = body_model.forward(pose, shape)
        (output.joints.square().sum() + output.hand_vertices.sum()).backward()
        return vector.grad, shape.grad

    shaped_pose_grad, shaped_shape_grad = gradients(True)
    pose_grad, shape_grad = gradients(False)
    assert torch.isfinite(shaped_pose_grad).all() and shaped_pose_grad.abs().sum() > 0
    assert torch.isfinite(shaped_shape_grad).all() and shaped_shape_grad.abs().sum() > 0
    torch.testing.assert_close(shaped_pose_grad, pose_grad, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(shaped_shape_grad, shape_grad, atol=1e-5, rtol=1e-5)


def test_bad_input_is_refused(anny_body):
    with pytest.raises(ValueError, match="shape must have shape"):
        anny_body.with_shape(torch.zeros(3))
    shaped = anny_body.with_shape()
    pose = anny_body.rest_pose((2,))
    rotations = pose.rotation_matrices()
    with pytest.raises(ValueError, match="rotations must have shape"):
        shaped.forward_matrices(pose.transl, rotations[:, 1:])
    with pytest.raises(TypeError, match="float64"):
        shaped.forward_matrices(pose.transl.double(), rotations)
    with pytest.raises(ValueError, match="NaN"):
        shaped.forward_matrices(pose.transl, rotations.clone().fill_(float("nan")))
    with pytest.raises(TypeError, match="Pose"):
        shaped.forward(pose.transl)
    several = anny_body.with_shape(anny_body.random_shapes(2))
    with pytest.raises(ValueError, match="first leading dim must be 2"):
        several.forward(anny_body.rest_pose((3,)))
