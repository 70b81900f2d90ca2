"""body.limb.solve_limb: two-bone IK results as local rotations, checked against the body
model's own forward of the returned rotations (not against the solver's own positions)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pykin_grasp import rotations
from pykin_grasp.body import Pose
from pykin_grasp.body.limb import hinge_plane_normals, solve_limb, subtree, world_rotations


@pytest.fixture(scope="module")
def posed(anny_body):
    """(local (N, R, 3, 3), joints (N, J, 3), shape) of N randomly bent standing poses, float64."""
    bm = anny_body.double()
    try:
        shape = bm.default_shape()
        standing = bm.standing_pose(shape)
        rng = np.random.default_rng(0)
        N = 16
        local = standing.rotation_matrices()[None].repeat(N, 1, 1, 1).numpy()
        for joint in (*bm.leg_chains[0][:3], *bm.leg_chains[1][:3], *bm.arm_chain, 3, 6, 9):
            local[:, joint] = local[:, joint] @ rotations.axis_angle_to_matrix(rng.normal(scale=0.25, size=(N, 3)))
        joints = forward(bm, local, shape)[0]
    finally:
        anny_body.float()
    return local, joints, shape


def forward(bm, local, shape):
    pose = Pose.from_matrices(torch.zeros(len(local), 3, dtype=torch.float64), torch.as_tensor(local), len(bm.body_joints) - 1)
    with torch.no_grad():
        out = bm.forward(pose, shape)
    return out.joints.numpy(), out.joint_rotations.numpy()


def bones(joints, parents):
    return np.linalg.norm(joints[:, 1:] - joints[:, parents[1:]], axis=-1)


def test_world_rotations_match_the_body_model(anny_body, posed):
    local, _, shape = posed
    bm = anny_body.double()
    try:
        _, reference = forward(bm, local, shape)
    finally:
        anny_body.float()
    np.testing.assert_allclose(world_rotations(local, bm.parents), reference, atol=1e-12)


@pytest.mark.parametrize("mode", ["plain", "pole", "hinge"])
def test_leg_reaches_its_target_and_keeps_its_bones(anny_body, posed, mode):
    local, joints, shape = posed
    bm = anny_body.double()
    hip, knee, ankle, foot = bm.leg_chains[1]
    rng = np.random.default_rng(1)
    # targets a few cm from the foot, inside the leg's reach (towards the hip)
    target = joints[:, foot] + rng.normal(scale=0.03, size=(len(local), 3)) + 0.05 * (joints[:, hip] - joints[:, foot])
    options = {}
    if mode == "pole":
        options["pole"] = joints[:, knee] + np.array([0.0, -0.3, 0.0])
    if mode == "hinge":
        options["hinge_axis"] = hinge_plane_normals(joints[:, knee], joints[:, ankle], joints[:, foot])
    world = world_rotations(local, bm.parents)
    try:
        solution = solve_limb(local, (hip, knee, foot), target, world=world, joints=joints, parents=bm.parents, **options)
        new_joints, _ = forward(bm, solution.local, shape)
    finally:
        anny_body.float()
    assert solution.reached.all()
    np.testing.assert_allclose(new_joints[:, foot], target, atol=1e-9)
    np.testing.assert_allclose(bones(new_joints, bm.parents), bones(joints, bm.parents), atol=1e-9)
    np.testing.assert_allclose(solution.moved_joints(joints, bm.parents), new_joints, atol=1e-9)
    # only the hip's and knee's rotations changed
    changed = np.abs(solution.local - local).max(axis=(0, 2, 3)) > 0
    assert set(np.flatnonzero(changed)) <= {hip, knee}
    # joints outside the hip's subtree did not move
    still = [j for j in range(joints.shape[1]) if j not in subtree(hip, bm.parents)]
    np.testing.assert_allclose(new_joints[:, still], joints[:, still], atol=1e-12)
    if mode == "hinge":
        # the knee turned about its hinge axis only: the knee-ankle-foot plane turned with the hip
        old_axis = options["hinge_axis"]
        new_axis = hinge_plane_normals(new_joints[:, knee], new_joints[:, ankle], new_joints[:, foot])
        np.testing.assert_allclose(new_axis, np.einsum("nij,nj->ni", solution.root_delta, old_axis), atol=1e-9)


def test_arm_keeps_the_hand_orientation_when_asked(anny_body, posed):
    local, joints, shape = posed
    bm = anny_body.double()
    shoulder, elbow, wrist = bm.arm_chain
    target = joints[:, wrist] + 0.15 * (joints[:, shoulder] - joints[:, wrist]) + np.array([0.03, -0.02, 0.02])
    world = world_rotations(local, bm.parents)
    try:
        solution = solve_limb(local, bm.arm_chain, target, world=world, joints=joints, parents=bm.parents, end_rotation="world")
        new_joints, new_world = forward(bm, solution.local, shape)
    finally:
        anny_body.float()
    assert solution.reached.all()
    np.testing.assert_allclose(new_joints[:, wrist], target, atol=1e-9)
    np.testing.assert_allclose(new_world[:, wrist], world[:, wrist], atol=1e-9)
    np.testing.assert_allclose(solution.moved_joints(joints, bm.parents), new_joints, atol=1e-9)


def test_bad_input_is_refused(anny_body, posed):
    local, joints, _ = posed
    parents = anny_body.parents
    hip, knee, ankle, foot = anny_body.leg_chains[0]
    world = world_rotations(local, parents)
    target = joints[:, foot].copy()
    with pytest.raises(ValueError, match="either pole or hinge_axis"):
        solve_limb(local, (hip, knee, foot), target, joints[:, knee], world=world, joints=joints, parents=parents, hinge_axis=target)
    with pytest.raises(ValueError, match="down the joint tree"):
        solve_limb(local, (knee, hip, foot), target, world=world, joints=joints, parents=parents)
    bad = target.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="target contains NaN"):
        solve_limb(local, (hip, knee, foot), bad, world=world, joints=joints, parents=parents)
    with pytest.raises(ValueError, match="target must have shape"):
        solve_limb(local, (hip, knee, foot), target[:3], world=world, joints=joints, parents=parents)
    with pytest.raises(ValueError, match="collinear"):
        hinge_plane_normals(np.zeros((1, 3)), np.ones((1, 3)), 2 * np.ones((1, 3)))


def test_a_straight_chain_in_its_hinge_plane_bends_in_that_plane():
    """A stretched leg whose foot must come closer has no bend plane of its own: the hinge solve
    bends it in the hinge plane (the compiled IK alone refuses it), and leaves bent chains of the
    same batch exactly as the plain solve does."""
    from pykin_grasp import geometry
    from pykin_grasp.body.limb import _planar_ik

    root = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    mid = np.array([[0.0, 0.0, 0.5], [0.0, 0.1, 0.5]])  # straight; bent
    end = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    target = np.array([[0.0, 0.05, 0.2], [0.0, 0.05, 0.2]])
    axis = np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    with pytest.raises(ValueError, match="straight"):
        geometry.two_bone_ik(root[:1], mid[:1], end[:1], target[:1])
    solved = _planar_ik(root, mid, end, target, axis)
    assert np.asarray(solved.reached).all()
    np.testing.assert_allclose(np.asarray(solved.end), target, atol=1e-9)
    new_mid = np.asarray(solved.mid)
    assert abs(new_mid[0, 0]) < 1e-12  # in the hinge plane x = 0
    np.testing.assert_allclose(np.linalg.norm(new_mid - root, axis=1), np.linalg.norm(mid - root, axis=1), atol=1e-9)
    plain = geometry.two_bone_ik(root[1:], mid[1:], end[1:], target[1:])
    np.testing.assert_allclose(new_mid[1:], np.asarray(plain.mid), atol=0)
