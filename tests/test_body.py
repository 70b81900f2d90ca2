"""Invariants of the body interface (Anny backend): bone lengths, the pose vector, gradients, input checks."""

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from pykin_grasp import body
from pykin_grasp.body.kinematics import depth_levels, forward_kinematics, seal_boundary_with_fan


def random_pose(body_model, batch_shape, seed, scale=0.5, dtype=None):
    dtype = dtype or body_model.dtype
    generator = torch.Generator().manual_seed(seed)
    identity = body.matrix_to_rotation_6d(torch.eye(3, dtype=dtype))
    six_d = identity + scale * torch.randn(*batch_shape, body_model.slot_count, 6, generator=generator, dtype=dtype)
    return body.Pose(
        transl=torch.randn(*batch_shape, 3, generator=generator, dtype=dtype),
        root_orient=six_d[..., 0, :],
        body_pose=six_d[..., 1:22, :],
        hand_pose=six_d[..., 22:, :],
    )


def test_the_interface_describes_the_skeleton(anny_body):
    assert len(anny_body.joint_names) == len(anny_body.parents) == 42
    assert len(anny_body.body_joints) == 22 and anny_body.body_joints[0] == 0 and len(anny_body.hand_joints) == 15
    assert [f.name for f in anny_body.fingers] == ["thumb", "index", "middle", "ring", "pinky"]
    assert all(anny_body.parents[f.tip] == f.joints[2] for f in anny_body.fingers)
    assert all(anny_body.parents[f.joints[0]] == anny_body.arm_chain[2] for f in anny_body.fingers)
    for hip, knee, ankle, foot in anny_body.leg_chains:
        assert anny_body.parents[knee] == hip and anny_body.parents[ankle] == knee and anny_body.parents[foot] == ankle
    assert tuple(chain[3] for chain in anny_body.leg_chains) == anny_body.feet
    assert anny_body.rest_pose().to_vector().shape == (225,)


@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_bone_lengths_are_the_same_in_every_pose(anny_body, seed):
    shapes = anny_body.random_shapes(2, seed=seed)
    joints = anny_body.forward(random_pose(anny_body, (2, 3), seed=seed, scale=1.0), shapes).joints
    lengths = torch.linalg.norm(joints[..., 1:, :] - joints[..., anny_body.parents[1:], :], dim=-1)
    expected = anny_body.bone_lengths(shapes)[:, None].expand_as(lengths)
    # float32 chains of ~15 rotations, metres-large coordinates: ~1e-6 m round-off.
    torch.testing.assert_close(lengths, expected, atol=1e-5, rtol=0)


def test_shapes_change_bone_lengths(anny_body):
    lengths = anny_body.bone_lengths(anny_body.random_shapes(4, seed=0))
    assert lengths.shape == (4, 41) and (lengths > 0).all()
    assert (lengths.std(0) > 1e-4).any()


def test_pose_vector_round_trip(anny_body):
    pose = random_pose(anny_body, (4, 5), seed=0)
    vector = pose.to_vector()
    assert vector.shape == (4, 5, 225)
    back = body.Pose.from_vector(vector, anny_body)
    for original, restored in zip(pose.fields(), back.fields()):
        assert torch.equal(original, restored)


def test_pose_indexing_and_reshape(anny_body):
    pose = random_pose(anny_body, (4, 5), seed=1)
    assert torch.equal(pose[2, 3].body_pose, pose.body_pose[2, 3])
    assert pose[:, 1:3].batch_shape == (4, 2)
    flat = pose.reshape(20)
    assert torch.equal(flat[7].hand_pose, pose[1, 2].hand_pose)
    with pytest.raises(IndexError, match="leading dims"):
        pose[0, 0, 0]


def test_gradients_flow_through_pose_and_translation(anny_body):
    bm64 = body.load("anny", dtype=torch.float64)
    base = random_pose(bm64, (), seed=5, scale=0.3).to_vector()
    # A few coordinates (translation, root, a shoulder, a finger) keep gradcheck quick.
    chosen = torch.tensor([0, 2, 4, 9 + 6 * 16 + 1, 9 + 6 * 21 + 3])
    shape = bm64.default_shape()

    def joints_and_hand(values):
        vector = base.index_put((chosen,), values)
        out = bm64.forward(body.Pose.from_vector(vector, bm64), shape)
        return out.joints[bm64.fingers[1].tip], out.hand_vertices[::200]

    values = base[chosen].clone().requires_grad_(True)
    assert torch.autograd.gradcheck(joints_and_hand, (values,), eps=1e-6, atol=1e-5, fast_mode=True)


def test_kinematics_core_against_a_naive_chain():
    parents = [-1, 0, 1, 1, 3, 0]
    generator = torch.Generator().manual_seed(0)
    rotations = body.rotation_6d_to_matrix(torch.randn(2, 6, 6, generator=generator, dtype=torch.float64))
    offsets = torch.randn(2, 6, 3, generator=generator, dtype=torch.float64)
    root = torch.randn(2, 3, generator=generator, dtype=torch.float64)
    world, heads = forward_kinematics(depth_levels(parents), rotations.movedim(1, 0), offsets.movedim(1, 0), root)
    world, heads = world.movedim(0, 1), heads.movedim(0, 1)
    for b in range(2):
        expected_world, expected_heads = [rotations[b, 0]], [root[b]]
        for bone in range(1, 6):
            p = parents[bone]
            expected_heads.append(expected_heads[p] + expected_world[p] @ offsets[b, bone])
            expected_world.append(expected_world[p] @ rotations[b, bone])
        torch.testing.assert_close(world[b], torch.stack(expected_world))
        torch.testing.assert_close(heads[b], torch.stack(expected_heads))


def test_fan_seals_an_open_box():
    import trimesh

    box = trimesh.creation.box()
    top = box.triangles_center[:, 2] > 0.49
    opened = box.faces[~top]
    caps = seal_boundary_with_fan(opened)
    assert len(caps) == 2
    closed = trimesh.Trimesh(box.vertices, np.concatenate([opened, caps]), process=False)
    assert closed.is_watertight and closed.is_winding_consistent
    assert math.isclose(closed.volume, box.volume, rel_tol=1e-9)


def test_works_on_cuda_when_present(anny_body):
    if not torch.cuda.is_available():
        pytest.skip("no CUDA device here")
    on_gpu = body.load("anny", device="cuda")
    pose = random_pose(anny_body, (2,), seed=0)
    torch.testing.assert_close(
        on_gpu.forward(pose.to("cuda")).joints.cpu(), anny_body.forward(pose).joints, atol=1e-5, rtol=0
    )


# ---- bad input --------------------------------------------------------------------------


def test_unknown_backend_raises():
    with pytest.raises(ValueError, match="unknown body backend"):
        body.load("mano")
    with pytest.raises(TypeError, match="dtype"):
        body.load("anny", dtype=torch.float16)


def test_bad_pose_fields_raise(anny_body):
    good = anny_body.rest_pose((2,))
    with pytest.raises(ValueError, match=r"root_orient must have shape \(\.\.\., 6\)"):
        body.Pose(good.transl, good.root_orient[..., :3], good.body_pose, good.hand_pose)
    with pytest.raises(ValueError, match="leading dims"):
        body.Pose(good.transl[:1], good.root_orient, good.body_pose, good.hand_pose)
    with pytest.raises(TypeError, match="floating point"):
        body.Pose(good.transl.long(), good.root_orient, good.body_pose, good.hand_pose)
    with pytest.raises(TypeError, match="torch.Tensor"):
        body.Pose(np.zeros((2, 3)), good.root_orient, good.body_pose, good.hand_pose)
    short = body.Pose(good.transl, good.root_orient, good.body_pose[:, :20], good.hand_pose)
    with pytest.raises(ValueError, match=r"body_pose \(\.\.\., 21, 6\)"):
        anny_body.forward(short)
    with pytest.raises(TypeError, match="float64"):
        anny_body.forward(good.to(torch.float64))
    with pytest.raises(ValueError, match=r"shape \(\.\.\., 225\)"):
        body.Pose.from_vector(torch.zeros(2, 224), anny_body)


def test_nan_pose_or_shape_raises(anny_body):
    pose = anny_body.rest_pose()
    pose.body_pose[3, 0] = float("nan")
    with pytest.raises(ValueError, match="NaN or Inf"):
        anny_body.forward(pose)
    shape = anny_body.default_shape()
    shape[0, 1] = float("inf")
    with pytest.raises(ValueError, match="NaN or Inf"):
        anny_body.forward(anny_body.rest_pose(), shape)


def test_bad_shapes_raise(anny_body):
    with pytest.raises(ValueError, match=r"\(6,\) or \(B, 6\)"):
        anny_body.forward(anny_body.rest_pose(), torch.zeros(1, 5))
    with pytest.raises(ValueError, match="first leading dim must be 3"):
        anny_body.forward(anny_body.rest_pose((2,)), anny_body.random_shapes(3))
    with pytest.raises(ValueError, match="positive int"):
        anny_body.random_shapes(0)
    with pytest.raises(ValueError, match="model_path is for SMPL-X only"):
        body.load("anny", model_path="/nowhere")
