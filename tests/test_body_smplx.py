"""The SMPL-X backend against the `smplx` package, on a synthetic file in SMPL-X's format.

The real model files are licensed, so the test writes an .npz with every key `smplx` reads,
SMPL-X's 10475 vertices and 55 joints (smplx picks extra joints by fixed vertex ids) and
random values; the triangles are a sphere's so that the hand cut out of it can be sealed.
"""

import pickle

import numpy as np
import pytest
import torch
import trimesh

from pykin_grasp import body
from pykin_grasp.body.smplx_model import SMPLX_DIR_ENV, SMPLX_URL, Y_UP_TO_Z_UP

SMPLX_PARENTS = [
    -1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 15, 15, 15,
    20, 25, 26, 20, 28, 29, 20, 31, 32, 20, 34, 35, 20, 37, 38,
    21, 40, 41, 21, 43, 44, 21, 46, 47, 21, 49, 50, 21, 52, 53,
]  # fmt: skip


def write_synthetic_smplx(folder, seed=0, mano_ids=True):
    """SMPLX_NEUTRAL.npz (+ MANO_SMPLX_vertex_ids.pkl) with random values in SMPL-X's format.

    The sphere's cap z > 0.6 plays the right hand: its vertices are skinned to the right
    wrist and fingers only, the others to the other joints."""
    rng = np.random.default_rng(seed)
    sphere = trimesh.creation.icosphere(subdivisions=5)  # 10242 vertices
    vertex_count, joint_count = 10475, 55
    vertices = rng.normal(scale=0.3, size=(vertex_count, 3))
    vertices[: len(sphere.vertices)] = sphere.vertices * 0.5
    regressor = np.zeros((joint_count, vertex_count))
    for joint in range(joint_count):
        chosen = rng.choice(len(sphere.vertices), size=12, replace=False)
        regressor[joint, chosen] = rng.dirichlet(np.ones(12))
    hand = np.nonzero(sphere.vertices[:, 2] > 0.6)[0]
    hand_joints = np.array([21] + list(range(40, 55)))
    body_joints, hand_set = np.setdiff1d(np.arange(joint_count), hand_joints), set(hand.tolist())
    weights = np.zeros((vertex_count, joint_count))
    for vertex in range(vertex_count):
        pool = hand_joints if vertex in hand_set else body_joints
        chosen = rng.choice(pool, size=4, replace=False)
        weights[vertex, chosen] = rng.dirichlet(np.ones(4))
    weights[len(sphere.vertices):] = 0.0
    weights[len(sphere.vertices):, 0] = 1.0  # unused vertices, kept off the hand
    kintree = np.array([[2**32 - 1] + SMPLX_PARENTS[1:], list(range(joint_count))], dtype=np.int64)
    faces_count = len(sphere.faces)
    np.savez(
        folder / "SMPLX_NEUTRAL.npz",
        v_template=vertices,
        f=sphere.faces.astype(np.uint32),
        # 10 shape + 10 expression directions (as in SMPL-X v1.0 files) keep the file small.
        shapedirs=rng.normal(scale=0.01, size=(vertex_count, 3, 20)).astype(np.float32),
        posedirs=rng.normal(scale=0.005, size=(vertex_count, 3, 486)).astype(np.float32),
        J_regressor=regressor,
        kintree_table=kintree,
        weights=weights,
        hands_componentsl=rng.normal(size=(45, 45)),
        hands_componentsr=rng.normal(size=(45, 45)),
        hands_meanl=rng.normal(scale=0.1, size=45),
        hands_meanr=rng.normal(scale=0.1, size=45),
        lmk_faces_idx=rng.integers(0, faces_count, size=51),
        lmk_bary_coords=rng.dirichlet(np.ones(3), size=51),
        dynamic_lmk_faces_idx=rng.integers(0, faces_count, size=(79, 17)),
        dynamic_lmk_bary_coords=rng.dirichlet(np.ones(3), size=(79, 17)),
    )
    if mano_ids:
        with open(folder / "MANO_SMPLX_vertex_ids.pkl", "wb") as file:
            pickle.dump({"right_hand": hand, "left_hand": np.nonzero(sphere.vertices[:, 2] < -0.6)[0]}, file)
    return folder


@pytest.fixture(scope="module")
def smplx_folder(tmp_path_factory):
    return write_synthetic_smplx(tmp_path_factory.mktemp("smplx"))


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
