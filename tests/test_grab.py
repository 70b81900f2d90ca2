"""The GRAB loader on small files written here in exactly GRAB's format (GRAB is licensed).

The body parameters are made the way GRAB made them: the `smplx` package with 24 PCA hand
components and the hand mean (``flat_hand_mean=False``), keeping its ``full_pose``. The loader's
joints are checked against `smplx`'s own forward of those parameters, on the synthetic SMPL-X
model of the body tests.
"""

from __future__ import annotations

import os
import shutil

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from pykin_grasp import data
from pykin_grasp.data import grab


smplx = pytest.importorskip("smplx")

FRAMES = 61  # 0.5 s at 120 fps
LIFT_START = 45  # the object rises 1.5 mm per frame from here: 4 mm is passed at frame 47
GRASP_FRAME = 47


@pytest.fixture(scope="module")
def smplx_dir(tmp_path_factory, synthetic_smplx_dir):
    """The session's synthetic SMPL-X model, linked (not rewritten) under all three genders."""
    folder = tmp_path_factory.mktemp("smplx")
    for name, source in (
        ("SMPLX_NEUTRAL.npz", "SMPLX_NEUTRAL.npz"),
        ("SMPLX_MALE.npz", "SMPLX_NEUTRAL.npz"),
        ("SMPLX_FEMALE.npz", "SMPLX_NEUTRAL.npz"),
        ("MANO_SMPLX_vertex_ids.pkl", "MANO_SMPLX_vertex_ids.pkl"),
    ):
        try:
            os.link(synthetic_smplx_dir / source, folder / name)
        except OSError:  # another filesystem, or no hard links: copy
            shutil.copy(synthetic_smplx_dir / source, folder / name)
    return folder


_SMPLX_MODELS: dict = {}  # GRAB's way of posing: 24 PCA hand components, the hand mean added


def grab_body_params(smplx_dir, gender, betas, seed):
    """SMPL-X parameters of a slow turn-and-walk, and smplx's own joints for them (GRAB world)."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, FRAMES)[:, None]
    # GRAB's subjects stand in a Z-up world: the root turns SMPL-X's Y-up by +90 deg about x.
    global_orient = (Rotation.from_euler("z", 0.6 * t) * Rotation.from_euler("x", np.pi / 2)).as_rotvec()
    params = {
        "global_orient": global_orient,
        "body_pose": 0.2 * np.sin(3 * t + rng.uniform(0, 6, 63)),
        "right_hand_pose": 0.5 * np.sin(2 * t + rng.uniform(0, 6, 24)),
        "left_hand_pose": np.zeros((FRAMES, 24)),
        "transl": np.concatenate([0.4 * t, 0.1 * t, 0.9 + 0 * t], axis=1),
        "jaw_pose": np.zeros((FRAMES, 3)),
        "leye_pose": np.zeros((FRAMES, 3)),
        "reye_pose": np.zeros((FRAMES, 3)),
        "expression": np.zeros((FRAMES, 10)),
    }
    if gender not in _SMPLX_MODELS:
        _SMPLX_MODELS[gender] = smplx.create(
            str(smplx_dir / f"SMPLX_{gender.upper()}.npz"), model_type="smplx", gender=gender, use_pca=True,
            num_pca_comps=24, flat_hand_mean=False, num_betas=10, ext="npz", batch_size=FRAMES,
        ).double()  # fmt: skip
    model = _SMPLX_MODELS[gender]
    tensors = {key: torch.as_tensor(value, dtype=torch.float64) for key, value in params.items()}
    out = model(betas=torch.as_tensor(betas, dtype=torch.float64)[None].expand(FRAMES, -1), return_full_pose=True, **tensors)
    params["fullpose"] = out.full_pose.detach().numpy()
    joints = out.joints.detach().numpy()
    return params, np.concatenate([joints[:, :22], joints[:, 40:55]], axis=1)


def write_sequence(root, smplx_dir, name, subject="s1", gender="male", lifted=True, hand_ids=(41, 45), seed=0):
    """grab/<subject>/<name>_lift_1.npz in GRAB's format; returns smplx's joints of its body."""
    object_name = name
    betas = np.load(root / "tools" / "subject_meshes" / gender / f"{subject}_betas.npy").reshape(-1)[:10]
    body_params, reference_joints = grab_body_params(smplx_dir, gender, betas, seed)
    height = np.full(FRAMES, 0.75)
    if lifted:
        height[LIFT_START:] += 0.0015 * np.arange(1, FRAMES - LIFT_START + 1)
    object_params = {
        "transl": np.stack([np.full(FRAMES, 0.8), np.full(FRAMES, 0.3), height], axis=1),
        "global_orient": np.tile([0.1, -0.2, 1.3], (FRAMES, 1)),
    }
    contact_object = np.zeros((FRAMES, 500), dtype=np.int64)
    for label in hand_ids:
        contact_object[40:, label % 500] = label
    table_params = {"transl": np.tile([0.8, 0.3, 0.0], (FRAMES, 1)), "global_orient": np.zeros((FRAMES, 3))}
    rhand = {"params": {"global_orient": np.zeros((FRAMES, 3)), "hand_pose": np.zeros((FRAMES, 24)), "transl": np.zeros((FRAMES, 3)), "fullpose": body_params["fullpose"][:, 120:]}}
    lhand = {"params": {"global_orient": np.zeros((FRAMES, 3)), "hand_pose": np.zeros((FRAMES, 24)), "transl": np.zeros((FRAMES, 3)), "fullpose": body_params["fullpose"][:, 75:120]}}
    folder = root / "grab" / subject
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{name}_lift_1.npz"
    obj = lambda value: np.array(value, dtype=object)  # noqa: E731 -- GRAB's 0-d object arrays
    np.savez(
        path,
        body=obj({"params": body_params, "vtemp": f"tools/subject_meshes/{gender}/{subject}.ply"}),
        rhand=obj(rhand),
        lhand=obj(lhand),
        object=obj({"params": object_params, "object_mesh": f"tools/object_meshes/contact_meshes/{object_name}.ply"}),
        table=obj({"params": table_params, "table_mesh": "tools/object_meshes/contact_meshes/table.ply"}),
        contact=obj({"body": np.zeros((FRAMES, 10475), dtype=np.int8), "object": contact_object}),
        framerate=obj(120.0),
        n_frames=obj(FRAMES),
        gender=obj(gender),
        sbj_id=obj(subject),
        obj_name=obj(object_name),
        motion_intent=obj("lift"),
    )
    return path, reference_joints


@pytest.fixture(scope="module")
def grab_root(tmp_path_factory, smplx_dir):
    root = tmp_path_factory.mktemp("GRAB")
    meshes = root / "tools" / "object_meshes" / "contact_meshes"
    meshes.mkdir(parents=True)
    for name in ("mug", "fryingpan", "cubesmall"):
        trimesh.creation.cylinder(radius=0.04, height=0.1, sections=24).apply_translation([0.01, 0.02, 0.05]).export(meshes / f"{name}.ply")
    trimesh.creation.box(extents=(1.2, 0.8, 0.05)).apply_translation([0, 0, 0.725]).export(meshes / "table.ply")
    for gender, subject in (("male", "s1"), ("female", "s2")):
        folder = root / "tools" / "subject_meshes" / gender
        folder.mkdir(parents=True)
        np.save(folder / f"{subject}_betas.npy", np.random.default_rng(len(subject)).normal(scale=0.8, size=(1, 10)))
    files = {
        "mug": write_sequence(root, smplx_dir, "mug", seed=1),
        "fryingpan": write_sequence(root, smplx_dir, "fryingpan", subject="s2", gender="female", seed=2),
        "cubesmall": write_sequence(root, smplx_dir, "cubesmall", seed=3),
        "left_hand": write_sequence(root, smplx_dir, "mug", subject="s2", gender="female", hand_ids=(41, 30), seed=4),
        "never_lifted": write_sequence(root, smplx_dir, "cubesmall", subject="s2", gender="female", lifted=False, seed=5),
    }
    return root, files


def test_clip_is_cut_at_the_grasp_frame_at_30_fps(grab_root, smplx_dir):
    root, files = grab_root
    sequence = grab.read_grab_sequence(files["mug"][0])
    assert sequence.n_frames == FRAMES and sequence.framerate == 120 and sequence.object_name == "mug"
    assert grab.grasp_frame(sequence.object_transl) == GRASP_FRAME
    clip = grab.cut_clip(sequence)
    assert clip.skipped is None and clip.grasp_frame == GRASP_FRAME
    np.testing.assert_array_equal(clip.frames, np.arange(GRASP_FRAME % 4, GRASP_FRAME + 1, 4))
    assert grab.cut_clip(grab.read_grab_sequence(files["left_hand"][0])).skipped == "the left hand touches the object before the grasp"
    assert grab.cut_clip(grab.read_grab_sequence(files["never_lifted"][0])).skipped == "the object is never lifted"


def test_converted_joints_match_smplx_on_grabs_parameters(grab_root, smplx_dir):
    root, files = grab_root
    loader = grab.GrabLoader(root, model_path=smplx_dir)
    path, reference = files["mug"]
    item, clip = loader.convert(path)
    sequence = data.check_sequence(item)
    T = len(clip.frames)
    assert sequence["length"] == T == 12
    assert sequence["X"].shape == (T, 225) and sequence["joints"].shape == (T, 42, 3)
    # The loader's Z-up joints are GRAB's world positions, as smplx computes them.
    np.testing.assert_allclose(item["joints"][:, :37], reference[clip.frames], atol=2e-5)
    np.testing.assert_array_equal(item["target_X"], item["X"][-1])
    np.testing.assert_allclose(item["shape"], np.load(root / "tools/subject_meshes/male/s1_betas.npy").reshape(-1), atol=1e-6)
    bones = np.linalg.norm(item["joints"][:, 1:] - item["joints"][:, loader.body_model("male").parents[1:]], axis=-1)
    np.testing.assert_allclose(bones, np.broadcast_to(item["bone_lengths"], bones.shape), atol=1e-5)
    assert item["contacts"].shape == (T, 2) and set(np.unique(item["contacts"])) <= {0.0, 1.0}
    assert item["split"] == "test"  # GOAL holds the mug out for testing


def test_object_pose_and_table_follow_grabs_conventions(grab_root, smplx_dir):
    root, files = grab_root
    loader = grab.GrabLoader(root, model_path=smplx_dir)
    item, _ = loader.convert(files["mug"][0])
    sequence = grab.read_grab_sequence(files["mug"][0])
    raw = trimesh.load(root / "tools/object_meshes/contact_meshes/mug.ply", process=False)
    R = Rotation.from_rotvec(sequence.object_global_orient[GRASP_FRAME]).as_matrix()
    grab_world = np.asarray(raw.vertices) @ R + sequence.object_transl[GRASP_FRAME]  # GRAB: v @ R + t
    obj = loader.grasp_object(sequence)
    pose = item["object_pose"].astype(np.float64)
    ours = np.asarray(obj.mesh.vertices) @ pose[:3, :3].T + pose[:3, 3]
    distance, _ = cKDTree(grab_world).query(ours)
    assert distance.max() < 1e-5
    np.testing.assert_allclose(item["table"], [0.75, 1.2, 0.8], atol=1e-6)


def test_dataset_from_grab_has_goals_split(grab_root, smplx_dir, tmp_path):
    root, _ = grab_root
    index = grab.convert_grab(root, tmp_path / "ds", model_path=smplx_dir, shard_size=2, progress=False)
    assert index.num_sequences == 3 and index.dims == data.SequenceDims(225, 42, 41, 10)
    names = {split: sorted(data.GraspMotionDataset(tmp_path / "ds", split)[i]["object_name"] for i in range(len(data.GraspMotionDataset(tmp_path / "ds", split)))) for split in data.SPLITS}
    assert names == {"train": ["cubesmall"], "val": ["fryingpan"], "test": ["mug"]}


def test_foot_contact_labels_from_motion():
    T = 30
    joints = np.zeros((T, 3, 3))
    joints[:, 1, 0] = np.linspace(0, 1, T)  # left foot slides at 1 m/s: not planted
    joints[:, 2, 2] = np.where(np.arange(T) < 15, 0.0, 0.3)  # right foot lifted for the second half
    labels = grab.foot_contact_labels(joints, (1, 2), fps=30)
    assert labels[:, 0].sum() == 0
    assert labels[:14, 1].all() and not labels[16:, 1].any()


def rewrite(path, tmp_path, **changes):
    with np.load(path, allow_pickle=True) as npz:
        content = {key: npz[key] for key in npz.files}
    for key, value in changes.items():
        if value is None:
            del content[key]
        else:
            content[key] = value
    out = tmp_path / path.name
    np.savez(out, **content)
    return out


def test_malformed_files_name_the_file_and_the_key(grab_root, smplx_dir, tmp_path):
    root, files = grab_root
    path = files["mug"][0]
    with pytest.raises(ValueError, match=r"not found.*nothere\.npz"):
        grab.read_grab_sequence(tmp_path / "nothere.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match=r"junk\.npz: not a readable \.npz"):
        grab.read_grab_sequence(tmp_path / "junk.npz")
    with pytest.raises(ValueError, match=r"mug_lift_1\.npz: missing keys \['n_frames'\]"):
        grab.read_grab_sequence(rewrite(path, tmp_path, n_frames=None))
    with np.load(path, allow_pickle=True) as npz:
        body = npz["body"].item()
    body["params"]["fullpose"] = body["params"]["fullpose"][:, :99]
    with pytest.raises(ValueError, match=r"mug_lift_1\.npz: body\['params'\]\['fullpose'\] must be a \(61, 165\)"):
        grab.read_grab_sequence(rewrite(path, tmp_path, body=np.array(body, dtype=object)))
    body["params"]["fullpose"] = np.zeros((FRAMES, 165))
    del body["params"]["transl"]
    with pytest.raises(ValueError, match=r"missing key body\['params'\]\['transl'\]"):
        grab.read_grab_sequence(rewrite(path, tmp_path, body=np.array(body, dtype=object)))
    with pytest.raises(ValueError, match=r"key 'body' must hold a dict"):
        grab.read_grab_sequence(rewrite(path, tmp_path, body=np.array(3.0, dtype=object)))
    with pytest.raises(ValueError, match=r"key 'framerate' \(100.0\) must be a whole multiple of 30"):
        grab.cut_clip(grab.read_grab_sequence(rewrite(path, tmp_path, framerate=np.array(100.0, dtype=object))))
    with pytest.raises(ValueError, match=r"no 'grab/' folder"):
        grab.GrabLoader(tmp_path)
    broken = tmp_path / "broken"
    shutil.copytree(root, broken)
    (broken / "tools/subject_meshes/male/s1_betas.npy").unlink()
    with pytest.raises(ValueError, match=r"betas of subject 's1'.*s1_betas\.npy not found"):
        grab.GrabLoader(broken, model_path=smplx_dir).convert(broken / "grab/s1/mug_lift_1.npz")
    shutil.copy(root / "tools/subject_meshes/male/s1_betas.npy", broken / "tools/subject_meshes/male/s1_betas.npy")
    (broken / "tools/object_meshes/contact_meshes/cubesmall.ply").unlink()
    with pytest.raises(ValueError, match=r"key object\['object_mesh'\].*cubesmall\.ply not found"):
        grab.GrabLoader(broken, model_path=smplx_dir).convert(broken / "grab/s1/cubesmall_lift_1.npz")
