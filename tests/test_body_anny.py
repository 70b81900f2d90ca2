"""The Anny backend against Anny's own forward, and the invariants of the interface."""

import pytest
import torch
import trimesh

from pykin_grasp import body
from pykin_grasp.body.anny_model import ANNY_BONE_OF_ROLE
from pykin_grasp.body.model import BODY_ROLES, HAND_ROLES


def random_pose(body_model, batch_shape, seed, scale=0.4):
    """Rotations near identity (6D noise) and translations around the origin."""
    generator = torch.Generator().manual_seed(seed)
    dtype = body_model.dtype
    identity = body.matrix_to_rotation_6d(torch.eye(3, dtype=dtype))
    noise = torch.randn(*batch_shape, body_model.slot_count, 6, generator=generator, dtype=dtype) * scale
    six_d = identity + noise
    body_count = len(body_model.body_joints) - 1
    return body.Pose(
        transl=torch.randn(*batch_shape, 3, generator=generator, dtype=dtype) * 0.5,
        root_orient=six_d[..., 0, :],
        body_pose=six_d[..., 1 : 1 + body_count, :],
        hand_pose=six_d[..., 1 + body_count :, :],
    )


@pytest.fixture(scope="module")
def anny_body64():
    return body.load("anny", dtype=torch.float64)


def test_joints_and_hand_vertices_match_annys_own_forward(anny_body):
    shapes = anny_body.random_shapes(3, seed=4)
    pose = random_pose(anny_body, (3, 2), seed=0)
    ours = anny_body.forward(pose, shapes, vertices=True)
    flat = pose.reshape(6)
    reference = anny_body.anny_model(**anny_body.to_native(flat, shapes.repeat_interleave(2, 0)))
    heads = reference["bone_poses"][..., :3, 3].float().reshape(3, 2, -1, 3)
    vertices = reference["vertices"].float().reshape(3, 2, -1, 3)
    bones = [anny_body.bone_labels.index(ANNY_BONE_OF_ROLE[role]) for role in BODY_ROLES + HAND_ROLES]
    torch.testing.assert_close(ours.joints[..., :37, :], heads[..., bones, :], atol=1e-5, rtol=0)
    torch.testing.assert_close(ours.joints[..., 37:, :], vertices[..., anny_body.tip_vertex_ids, :], atol=1e-5, rtol=0)
    torch.testing.assert_close(ours.hand_vertices, vertices[..., anny_body.hand_vertex_ids, :], atol=1e-5, rtol=0)
    torch.testing.assert_close(ours.vertices, vertices, atol=1e-5, rtol=0)


def test_one_shape_broadcasts_over_any_leading_dims(anny_body):
    pose = random_pose(anny_body, (2, 3), seed=1)
    batched = anny_body.forward(pose).joints
    single = anny_body.forward(pose[1, 2]).joints
    torch.testing.assert_close(batched[1, 2], single, atol=1e-6, rtol=0)


def test_hand_mesh_is_watertight(anny_body):
    out = anny_body.forward(random_pose(anny_body, (), seed=2))
    mesh = trimesh.Trimesh(out.hand_vertices.numpy(), anny_body.hand_faces.numpy(), process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert anny_body.hand_faces.max() == len(anny_body.hand_vertex_ids) - 1


def test_standing_pose_has_feet_on_the_ground(anny_body):
    pose = anny_body.standing_pose()
    out = anny_body.forward(pose, vertices=True)
    assert abs(float(out.vertices[:, 2].min())) < 1e-5
    feet_height = out.joints[list(anny_body.feet), 2]
    assert (feet_height > 0).all() and (feet_height < 0.1).all()
    wrist, hip = out.joints[anny_body.arm_chain[2]], out.joints[anny_body.leg_chains[1][0]]
    assert wrist[2] < hip[2] + 0.05, "relaxed arms hang near the hips"
