"""The SMPL-X backend against the `smplx` package, on a synthetic file in SMPL-X's format.

The real model files are licensed, so the test writes an .npz with every key `smplx` reads,
SMPL-X's 10475 vertices and 55 joints (smplx picks extra joints by fixed vertex ids) and
random values; the triangles are a sphere's so that the hand cut out of it can be sealed.
"""

import numpy as np
import pytest
import torch
import trimesh

from pykin_grasp import body
from pykin_grasp.body.smplx_model import SMPLX_DIR_ENV, SMPLX_URL, Y_UP_TO_Z_UP

# The writer lives in a helper module (shared with conftest.py); imported here too, where
# other test files import it from.
from smplx_synthetic import SMPLX_PARENTS, write_synthetic_smplx  # noqa: F401

@pytest.fixture(scope="module")
def smplx_folder(synthetic_smplx_dir):
    return synthetic_smplx_dir


def random_pose(body_model, batch, seed, scale=0.4):
    generator = torch.Generator().manual_seed(seed)
    identity = body.matrix_to_rotation_6d(torch.eye(3, dtype=body_model.dtype))
    six_d = identity + scale * torch.randn(batch, body_model.slot_count, 6, generator=generator, dtype=body_model.dtype)
    return body.Pose(
        transl=0.5 * torch.randn(batch, 3, generator=generator, dtype=body_model.dtype),
        root_orient=six_d[:, 0],
        body_pose=six_d[:, 1:22],
        hand_pose=six_d[:, 22:],
    )


def test_forward_matches_the_smplx_package(smplx_folder):
    smplx = pytest.importorskip("smplx")
    ours = body.load("smplx", model_path=smplx_folder, dtype=torch.float64)
    pose, shapes = random_pose(ours, 3, seed=0), ours.random_shapes(3, seed=1)
    out = ours.forward(pose, shapes, vertices=True)
    reference_model = smplx.create(
        str(smplx_folder / "SMPLX_NEUTRAL.npz"), model_type="smplx", gender="neutral", use_pca=False,
        flat_hand_mean=True, num_betas=10, ext="npz", batch_size=3,
    ).double()  # fmt: skip
    reference = reference_model(**ours.to_native(pose, shapes))
    turn = Y_UP_TO_Z_UP
    joints = reference.joints @ turn.T
    vertices = reference.vertices @ turn.T
    kinematic = list(range(22)) + list(range(40, 55))
    torch.testing.assert_close(out.joints[:, :37], joints[:, kinematic], atol=1e-5, rtol=0)
    torch.testing.assert_close(out.hand_vertices, vertices[:, ours.hand_vertex_ids], atol=1e-5, rtol=0)
    torch.testing.assert_close(out.vertices, vertices, atol=1e-5, rtol=0)
    # The fingertips move rigidly with the distal joint: where smplx's skinned vertex is at rest.
    rest = ours.rest_pose((3,))
    rest_tips = ours.forward(rest, shapes).joints[:, 37:]
    rest_reference = reference_model(**ours.to_native(rest, shapes)).vertices @ turn.T
    torch.testing.assert_close(rest_tips, rest_reference[:, ours.tip_vertex_ids], atol=1e-5, rtol=0)


def test_hand_mesh_is_watertight(smplx_folder):
    bm = body.load("smplx", model_path=smplx_folder)
    out = bm.forward(random_pose(bm, 1, seed=3))
    mesh = trimesh.Trimesh(out.hand_vertices[0].numpy(), bm.hand_faces.numpy(), process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent


def test_without_mano_ids_the_hand_comes_from_the_skinning_weights(tmp_path):
    (tmp_path / "derived").mkdir()
    (tmp_path / "with_ids").mkdir()
    derived = body.load("smplx", model_path=write_synthetic_smplx(tmp_path / "derived", seed=2, mano_ids=False))
    from_file = body.load("smplx", model_path=write_synthetic_smplx(tmp_path / "with_ids", seed=2))
    assert set(derived.hand_vertex_ids.tolist()) == set(from_file.hand_vertex_ids.tolist())


def test_the_env_var_finds_the_model(smplx_folder, monkeypatch):
    monkeypatch.setenv(SMPLX_DIR_ENV, str(smplx_folder))
    assert body.load("smplx").backend == "smplx"


def test_missing_files_name_the_env_var_and_the_source(monkeypatch, tmp_path):
    monkeypatch.delenv(SMPLX_DIR_ENV, raising=False)
    with pytest.raises(FileNotFoundError, match=SMPLX_DIR_ENV) as error:
        body.load("smplx")
    assert SMPLX_URL in str(error.value)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        body.load("smplx", model_path=tmp_path)


def test_corrupt_or_foreign_files_raise_value_error(tmp_path):
    (tmp_path / "SMPLX_NEUTRAL.npz").write_bytes(b"not a zip archive")
    with pytest.raises(ValueError, match="not a readable SMPL-X"):
        body.load("smplx", model_path=tmp_path)
    np.savez(tmp_path / "SMPLX_NEUTRAL.npz", v_template=np.zeros((10, 3)))
    with pytest.raises(ValueError, match="lacks"):
        body.load("smplx", model_path=tmp_path)


def test_bone_lengths_and_gradients(smplx_folder):
    bm = body.load("smplx", model_path=smplx_folder, dtype=torch.float64)
    shapes = bm.random_shapes(2, seed=5)
    joints = bm.forward(random_pose(bm, 2, seed=6, scale=1.0), shapes).joints
    lengths = torch.linalg.norm(joints[:, 1:] - joints[:, bm.parents[1:]], dim=-1)
    torch.testing.assert_close(lengths, bm.bone_lengths(shapes), atol=1e-9, rtol=0)

    base = random_pose(bm, 1, seed=7, scale=0.3).to_vector()[0]
    chosen = torch.tensor([1, 5, 9 + 6 * 20 + 2, 9 + 6 * 22 + 4])  # transl, root, right wrist, a finger

    def joints_and_hand(values):
        out = bm.forward(body.Pose.from_vector(base.index_put((chosen,), values), bm), shapes[:1])
        return out.joints[bm.fingers[0].tip], out.hand_vertices[::40]

    assert torch.autograd.gradcheck(joints_and_hand, (base[chosen].clone().requires_grad_(True),), eps=1e-6, atol=1e-5, fast_mode=True)
