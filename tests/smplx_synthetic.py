"""A synthetic SMPL-X model file for the tests (the real files are licensed).

`write_synthetic_smplx` writes an .npz with every key `smplx` reads, SMPL-X's 10475 vertices
and 55 joints (smplx picks extra joints by fixed vertex ids) and random values; the triangles
are a sphere's so that the hand cut out of it can be sealed. Writing one takes about a second,
so tests share the session fixture `synthetic_smplx_dir` of conftest.py where they can.
"""

import pickle

import numpy as np
import trimesh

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
