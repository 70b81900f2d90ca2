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

from pathlib import Path

from pykin_grasp import body, data, rotations
from pykin_grasp.body.smplx_model import Y_UP_TO_Z_UP
from pykin_grasp.data import grab
from pykin_grasp.motion import table_from_array


smplx = pytest.importorskip("smplx")

FRAMES = 61  # 0.5 s at 120 fps
LIFT_START = 45  # the object rises 1.5 mm per frame from here: 4 mm is passed at frame 47
GRASP_FRAME = 47  # the first frame more than 4 mm up: the clip ends on frame 46
ARM_START = 10  # GOAL's start joint turns at 0.002 rad/frame up to here, at 0.01 rad/frame after
# R changes at ~1.7 /s from frame 11 on (GOAL's loc2vel compares frame t with t - 1): frames
# 11, 12, 13 are the first three above 0.6, so the clip starts on frame 14.
START_FRAME = 13
CLIP_FRAMES = np.arange(14, GRASP_FRAME, 4)  # 14, 18, ..., 46: counted back from frame 46
TABLE_YAW = 0.3  # the table's yaw in GRAB's world
HEADING = 1.0  # the subject's heading in GRAB's world at frame 0 (it then turns by 0.6 rad/s)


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


def start_joint_angles(arm_rate):
    """(FRAMES,) the angle of GOAL's start joint: slow until ARM_START, then ``arm_rate`` rad/frame."""
    frame = np.arange(FRAMES)
    return np.where(frame <= ARM_START, 0.002 * frame, 0.002 * ARM_START + arm_rate * (frame - ARM_START))


def grab_body_params(smplx_dir, gender, betas, seed, arm_rate=0.01, template=None):
    """SMPL-X parameters of a slow turn-and-walk, and smplx's own joints for them (GRAB world).

    ``template``: (10475, 3) the subject's own rest mesh: smplx poses it with zero betas, as
    GRAB does (``smplx.create(v_template=...)``)."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, FRAMES)[:, None]
    # GRAB's subjects stand in a Z-up world: the root turns SMPL-X's Y-up by +90 deg about x.
    global_orient = (Rotation.from_euler("z", HEADING + 0.6 * t) * Rotation.from_euler("x", np.pi / 2)).as_rotvec()
    body_pose = 0.2 * np.sin(3 * t + rng.uniform(0, 6, 63))
    body_pose[:, 51:54] = start_joint_angles(arm_rate)[:, None] * np.array([0.6, 0.0, 0.8])  # a unit axis
    params = {
        "global_orient": global_orient,
        "body_pose": body_pose,
        "right_hand_pose": 0.5 * np.sin(2 * t + rng.uniform(0, 6, 24)),
        "left_hand_pose": np.zeros((FRAMES, 24)),
        "transl": np.concatenate([0.4 * t, 0.1 * t, 0.9 + 0 * t], axis=1),
        "jaw_pose": np.zeros((FRAMES, 3)),
        "leye_pose": np.zeros((FRAMES, 3)),
        "reye_pose": np.zeros((FRAMES, 3)),
        "expression": np.zeros((FRAMES, 10)),
    }
    key = (gender, None if template is None else template.tobytes())
    if key not in _SMPLX_MODELS:
        _SMPLX_MODELS[key] = smplx.create(
            str(smplx_dir / f"SMPLX_{gender.upper()}.npz"), model_type="smplx", gender=gender, use_pca=True,
            num_pca_comps=24, flat_hand_mean=False, num_betas=10, ext="npz", batch_size=FRAMES,
            **({} if template is None else {"v_template": template}),
        ).double()  # fmt: skip
    model = _SMPLX_MODELS[key]
    tensors = {key: torch.as_tensor(value, dtype=torch.float64) for key, value in params.items()}
    shape = np.zeros(10) if template is not None else betas
    out = model(betas=torch.as_tensor(shape, dtype=torch.float64)[None].expand(FRAMES, -1), return_full_pose=True, **tensors)
    params["fullpose"] = out.full_pose.detach().numpy()
    joints = out.joints.detach().numpy()
    return params, np.concatenate([joints[:, :22], joints[:, 40:55]], axis=1)


def table_rotation_column():
    """The table's rotation (column vectors): its mesh is modelled lying on its side (thickness
    along y), stood up by +90 deg about x, then turned by TABLE_YAW about z."""
    return (Rotation.from_euler("z", TABLE_YAW) * Rotation.from_euler("x", np.pi / 2)).as_matrix()


def write_sequence(
    root, smplx_dir, name, subject="s1", gender="male", lifted=True, hand_ids=(41, 45), early_ids=(), seed=0, take=1,
    arm_rate=0.01, template=None,
):  # fmt: skip
    """grab/<subject>/<name>_lift_<take>.npz in GRAB's format; returns (path, smplx's joints).

    hand_ids: contact labels on the object from frame 40 on (through the grasp frame);
    early_ids: labels on frames 20..29 only (long before the grasp)."""
    object_name = name
    betas = np.load(root / "tools" / "subject_meshes" / gender / f"{subject}_betas.npy").reshape(-1)[:10]
    body_params, reference_joints = grab_body_params(smplx_dir, gender, betas, seed, arm_rate, template)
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
    for label in early_ids:
        contact_object[20:30, (label + 250) % 500] = label
    # GRAB's row-vector convention: v_world = v @ R + t, so R is the column rotation transposed.
    table_orient = Rotation.from_matrix(table_rotation_column().T).as_rotvec()
    table_params = {"transl": np.tile([0.8, 0.3, 0.725], (FRAMES, 1)), "global_orient": np.tile(table_orient, (FRAMES, 1))}
    rhand = {"params": {"global_orient": np.zeros((FRAMES, 3)), "hand_pose": np.zeros((FRAMES, 24)), "transl": np.zeros((FRAMES, 3)), "fullpose": body_params["fullpose"][:, 120:]}}
    lhand = {"params": {"global_orient": np.zeros((FRAMES, 3)), "hand_pose": np.zeros((FRAMES, 24)), "transl": np.zeros((FRAMES, 3)), "fullpose": body_params["fullpose"][:, 75:120]}}
    folder = root / "grab" / subject
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{name}_lift_{take}.npz"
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


def subject_template(synthetic_smplx_dir):
    """A subject's own rest mesh (SMPL-X's Y-up frame): the model's template, smoothly reshaped
    beyond what 10 betas can say (taller, a wider chest)."""
    template = np.load(synthetic_smplx_dir / "SMPLX_NEUTRAL.npz")["v_template"].astype(np.float64)
    return template * np.array([1.05, 1.12, 1.0]) + 0.03 * np.sin(3 * template[:, [1]])


@pytest.fixture(scope="module")
def grab_root(tmp_path_factory, smplx_dir, synthetic_smplx_dir):
    root = tmp_path_factory.mktemp("GRAB")
    meshes = root / "tools" / "object_meshes" / "contact_meshes"
    meshes.mkdir(parents=True)
    for name in ("mug", "fryingpan", "cubesmall", "camera"):
        trimesh.creation.cylinder(radius=0.04, height=0.1, sections=24).apply_translation([0.01, 0.02, 0.05]).export(meshes / f"{name}.ply")
    # Modelled lying on its side: 1.2 m along x, 0.05 m thick along y, 0.8 m along z.
    trimesh.creation.box(extents=(1.2, 0.05, 0.8)).export(meshes / "table.ply")
    for gender, subject in (("male", "s1"), ("female", "s2"), ("male", "s3")):
        folder = root / "tools" / "subject_meshes" / gender
        folder.mkdir(parents=True, exist_ok=True)
        np.save(folder / f"{subject}_betas.npy", np.random.default_rng(len(subject) + int(subject[1:])).normal(scale=0.8, size=(1, 10)))
    template = subject_template(synthetic_smplx_dir)
    faces = np.load(synthetic_smplx_dir / "SMPLX_NEUTRAL.npz")["f"]
    trimesh.Trimesh(template, faces, process=False).export(root / "tools" / "subject_meshes" / "male" / "s3.ply")
    template = np.asarray(trimesh.load(root / "tools/subject_meshes/male/s3.ply", process=False).vertices)  # as stored (float32)
    files = {
        "mug": write_sequence(root, smplx_dir, "mug", seed=1),
        "fryingpan": write_sequence(root, smplx_dir, "fryingpan", subject="s2", gender="female", seed=2),
        "cubesmall": write_sequence(root, smplx_dir, "cubesmall", seed=3),
        "left_hand": write_sequence(root, smplx_dir, "mug", subject="s2", gender="female", hand_ids=(41, 30), seed=4),
        "never_lifted": write_sequence(root, smplx_dir, "cubesmall", subject="s2", gender="female", lifted=False, seed=5),
        # GOAL looks at the grasp frame only: a left finger long before it does not exclude.
        "left_before": write_sequence(root, smplx_dir, "cubesmall", subject="s2", gender="female", hand_ids=(44,), early_ids=(30,), seed=6, take=2),
        "palm_and_thumb": write_sequence(root, smplx_dir, "mug", hand_ids=(22, 54), seed=7, take=2),
        "arm_still": write_sequence(root, smplx_dir, "mug", arm_rate=0.002, seed=8, take=3),
        "template": write_sequence(root, smplx_dir, "camera", subject="s3", seed=9, template=template),
    }
    return root, files


def canonical_transform(sequence, reference_joints, frame):
    """(4, 4) the canonical start frame from smplx's own output (independent of the loader):
    the pelvis at ``frame`` over the origin, and SMPL-X's native forward (+z) turned by the root
    orientation facing -y."""
    forward = Rotation.from_rotvec(sequence.body_global_orient[frame]).as_matrix() @ np.array([0.0, 0.0, 1.0])
    heading = np.arctan2(forward[0], -forward[1])
    turn = Rotation.from_euler("z", -heading).as_matrix()
    pelvis = reference_joints[frame, 0]
    transform = np.eye(4)
    transform[:3, :3] = turn
    transform[:3, 3] = -turn @ np.array([pelvis[0], pelvis[1], 0.0])
    return transform, heading


def moved(points, transform):
    return points @ transform[:3, :3].T + transform[:3, 3]


def goal_start_speed(body_pose, fps=120.0):
    """GOAL's filter_grasp_frames speed, transcribed with scipy: loc2vel of joint 17's matrices,
    .abs().norm(dim=-1).norm(dim=-1)."""
    R = Rotation.from_rotvec(body_pose[:, 17 * 3 : 18 * 3]).as_matrix()
    velocity = (R[1:] - R[:-1]) / (1 / fps)
    velocity = velocity[[0] + list(range(len(R) - 1))]
    return np.linalg.norm(np.linalg.norm(np.abs(velocity), axis=-1), axis=-1)


def test_clip_starts_after_goals_third_fast_frame_and_ends_before_the_lift(grab_root, smplx_dir):
    root, files = grab_root
    sequence = grab.read_grab_sequence(files["mug"][0])
    assert sequence.n_frames == FRAMES and sequence.framerate == 120 and sequence.object_name == "mug"
    speed = grab.start_joint_speed(sequence.body_pose, sequence.framerate)
    np.testing.assert_allclose(speed, goal_start_speed(sequence.body_pose), rtol=1e-9, atol=1e-12)
    assert (speed[: ARM_START + 1] < 0.6).all() and (speed[ARM_START + 1 :] > 0.6).all()
    assert grab.start_frame(sequence.body_pose, sequence.framerate) == START_FRAME
    assert grab.grasp_frame(sequence.object_transl) == GRASP_FRAME
    clip = grab.cut_clip(sequence)
    assert clip.skipped is None and clip.grasp_frame == GRASP_FRAME and clip.start_frame == START_FRAME
    # After the third fast frame, up to the last frame strictly before the lift, every 4th frame.
    np.testing.assert_array_equal(clip.frames, CLIP_FRAMES)
    assert clip.frames[0] > START_FRAME and clip.frames[-1] == GRASP_FRAME - 1
    heights = sequence.object_transl[:, 2]
    assert heights[clip.frames[-1]] <= heights[0] + 0.004 < heights[GRASP_FRAME]
    # GOAL's loc2vel gives frame 0 frame 1's speed: a joint turning from the start is fast on 0, 1, 2.
    moving = np.zeros((8, 63))
    moving[:, 51] = 0.01 * np.arange(8)
    assert grab.start_frame(moving, 120.0) == 2 and (goal_start_speed(moving) > 0.6).all()
    assert grab.start_frame(np.zeros((8, 63)), 120.0) == -1


def test_clip_is_kept_only_when_a_right_finger_and_no_left_finger_touch_at_the_grasp_frame(grab_root, smplx_dir):
    _, files = grab_root
    cut = {name: grab.cut_clip(grab.read_grab_sequence(files[name][0])) for name in files}
    for name in ("mug", "fryingpan", "cubesmall", "left_before", "template"):
        assert cut[name].skipped is None, (name, cut[name].skipped)
    assert cut["left_hand"].skipped == "a left-hand finger touches the object at the grasp frame"
    assert cut["palm_and_thumb"].skipped == "no right-hand finger (other than the thumb) touches the object at the grasp frame"
    assert cut["never_lifted"].skipped == "the object is never lifted"
    assert cut["arm_still"].skipped == "GOAL's start joint never turns faster than 0.6 on 3 frames"
    assert all(len(cut[name].frames) == 0 for name in ("left_hand", "palm_and_thumb", "never_lifted", "arm_still"))
    np.testing.assert_array_equal(grab.RIGHT_FINGER_IDS, np.arange(41, 53))
    np.testing.assert_array_equal(grab.LEFT_FINGER_IDS, np.arange(26, 41))


def test_converted_joints_match_smplx_on_grabs_parameters(grab_root, smplx_dir):
    root, files = grab_root
    loader = grab.GrabLoader(root, model_path=smplx_dir)
    path, reference = files["mug"]
    item, clip = loader.convert(path)
    sequence = data.check_sequence(item)
    T = len(clip.frames)
    assert sequence["length"] == T == len(CLIP_FRAMES) == 9
    assert sequence["X"].shape == (T, 225) and sequence["joints"].shape == (T, 42, 3)
    # The loader's Z-up joints are GRAB's world positions as smplx computes them, moved rigidly
    # into the canonical start frame.
    transform, _ = canonical_transform(grab.read_grab_sequence(path), reference, clip.frames[0])
    np.testing.assert_allclose(item["joints"][:, :37], moved(reference[clip.frames], transform), atol=2e-5)
    np.testing.assert_array_equal(item["target_X"], item["X"][-1])
    np.testing.assert_allclose(item["shape"], np.load(root / "tools/subject_meshes/male/s1_betas.npy").reshape(-1), atol=1e-6)
    assert loader.template_path(grab.read_grab_sequence(path)) is None  # s1 has no template mesh: betas
    bones = np.linalg.norm(item["joints"][:, 1:] - item["joints"][:, loader.body_model("male").parents[1:]], axis=-1)
    np.testing.assert_allclose(bones, np.broadcast_to(item["bone_lengths"], bones.shape), atol=1e-5)
    assert item["contacts"].shape == (T, 2) and set(np.unique(item["contacts"])) <= {0.0, 1.0}
    assert item["split"] == "test"  # GOAL holds the mug out for testing
    assert (item["body_backend"], item["body_gender"], item["object_source"], item["object_seed"]) == ("smplx", "male", "grab", 0)
    assert item["object_mesh"] == str((root / "tools/object_meshes/contact_meshes/mug.ply").resolve())


def test_clips_start_in_the_canonical_frame(grab_root, smplx_dir):
    root, files = grab_root
    loader = grab.GrabLoader(root, model_path=smplx_dir)
    model = loader.body_model("male")
    for name in ("mug", "cubesmall", "template"):
        item, clip = loader.convert(files[name][0])
        pose = body.Pose.from_vector(torch.as_tensor(item["X"]), model)
        root_rotation = pose.rotation_matrices()[0, 0].double().numpy()
        assert abs(rotations.yaw_of_matrix(root_rotation)) < 1e-5  # heading 0: facing -Y
        np.testing.assert_allclose(item["joints"][0, 0, :2], 0.0, atol=1e-5)  # the root above the origin
    # In GRAB's world this subject faced HEADING + 0.6 t (smplx's native forward +z turned by
    # its root): the clip really was turned. (The synthetic model's joints are not anatomical,
    # so the facing is read from the root, not from the hips.)
    _, heading = canonical_transform(grab.read_grab_sequence(files["mug"][0]), files["mug"][1], CLIP_FRAMES[0])
    np.testing.assert_allclose(heading, HEADING + 0.6 * CLIP_FRAMES[0] / (FRAMES - 1), atol=1e-9)


def test_a_subject_with_its_own_template_mesh_is_posed_with_it(grab_root, smplx_dir, synthetic_smplx_dir):
    root, files = grab_root
    loader = grab.GrabLoader(root, model_path=smplx_dir)
    path, reference = files["template"]
    sequence = grab.read_grab_sequence(path)
    assert sequence.body_template == "tools/subject_meshes/male/s3.ply"
    assert loader.template_path(sequence) == root / "tools/subject_meshes/male/s3.ply"
    item, clip = loader.convert(path)
    transform, _ = canonical_transform(sequence, reference, clip.frames[0])
    # smplx posed the template with zero betas (GRAB's way); the loader's joints are its joints.
    np.testing.assert_allclose(item["joints"][:, :37], moved(reference[clip.frames], transform), atol=2e-5)
    # The betas alone would give another skeleton: the template is really used.
    betas_only, _ = grab.GrabLoader(root, model_path=smplx_dir, use_templates=False).convert(path)
    assert np.abs(betas_only["joints"] - item["joints"]).max() > 0.01
    subject, shape, from_template = loader.subject_model(sequence)
    assert from_template and torch.count_nonzero(shape) == 0
    bones = np.linalg.norm(item["joints"][:, 1:] - item["joints"][:, subject.parents[1:]], axis=-1)
    np.testing.assert_allclose(bones, np.broadcast_to(item["bone_lengths"], bones.shape), atol=1e-5)
    np.testing.assert_allclose(item["shape"], np.load(root / "tools/subject_meshes/male/s3_betas.npy").reshape(-1), atol=1e-6)
    # The shared model keeps SMPL-X's own template.
    template = np.load(synthetic_smplx_dir / "SMPLX_NEUTRAL.npz")["v_template"]
    turned = template @ Y_UP_TO_Z_UP.numpy().T
    np.testing.assert_allclose(loader.body_model("male").template_vertices.double().numpy(), turned, atol=1e-6)
    with pytest.raises(ValueError, match=r"\(10475, 3\) finite vertices"):
        grab.subject_body_model(loader.body_model("male"), np.zeros((10, 3)))
    with pytest.raises(TypeError, match="needs an SMPL-X body model"):
        grab.subject_body_model(object(), template)


def test_gender_object_and_table_follow_grabs_conventions(grab_root, smplx_dir):
    root, files = grab_root
    loader = grab.GrabLoader(root, model_path=smplx_dir)
    female, _ = loader.convert(files["fryingpan"][0])
    assert female["body_gender"] == "female" and loader.body_model("female").gender == "female"
    path, reference = files["mug"]
    item, clip = loader.convert(path)
    sequence = grab.read_grab_sequence(path)
    transform, heading = canonical_transform(sequence, reference, clip.frames[0])
    last = clip.frames[-1]
    raw = trimesh.load(root / "tools/object_meshes/contact_meshes/mug.ply", process=False)
    R = Rotation.from_rotvec(sequence.object_global_orient[last]).as_matrix()
    grab_world = np.asarray(raw.vertices) @ R + sequence.object_transl[last]  # GRAB: v @ R + t
    obj = loader.grasp_object(sequence)
    pose = item["object_pose"].astype(np.float64)
    ours = np.asarray(obj.mesh.vertices) @ pose[:3, :3].T + pose[:3, 3]
    distance, _ = cKDTree(moved(grab_world, transform)).query(ours)
    assert distance.max() < 1e-5
    # The table: GRAB's mesh rotated and moved (v @ R + t), then into the start frame.
    table_mesh = trimesh.load(root / "tools/object_meshes/contact_meshes/table.ply", process=False)
    R_table = Rotation.from_rotvec(sequence.table_global_orient[last]).as_matrix()
    world = moved(np.asarray(table_mesh.vertices) @ R_table + sequence.table_transl[last], transform)
    table = table_from_array(item["table"])
    assert table is not None
    np.testing.assert_allclose([table.height, *table.size], [0.75, 1.2, 0.8], atol=1e-5)
    np.testing.assert_allclose(rotations.wrap_angle(table.yaw - (TABLE_YAW - heading)), 0.0, atol=1e-5)
    box = table.solids()[0].mesh()  # the top (first of the solids)
    top = np.asarray(box.vertices)[np.asarray(box.vertices)[:, 2] > table.height - 1e-6]
    distance, _ = cKDTree(world[world[:, 2] > world[:, 2].max() - 1e-6]).query(top)
    assert len(top) == 4 and distance.max() < 1e-5
    # Read from the unrotated mesh, the 5 cm thickness would have been a side of the top.
    assert min(table.size) > 0.5


def test_table_of_mesh_describes_the_same_box_whatever_the_rotation():
    rng = np.random.default_rng(3)
    for _ in range(20):
        yaw, center = rng.uniform(-np.pi, np.pi), rng.uniform(-2, 2, 2)
        mesh = trimesh.creation.box(extents=(1.0, 0.6, 0.04))
        column = Rotation.from_euler("z", yaw).as_matrix()
        world = np.asarray(mesh.vertices) @ column.T + np.array([*center, 0.7])
        table = grab.table_of_mesh(world, column)
        np.testing.assert_allclose(table[:5], [0.72, 1.0, 0.6, *center], atol=1e-6)
        np.testing.assert_allclose(rotations.wrap_angle(table[5] - yaw), 0.0, atol=1e-6)


def test_dataset_from_grab_has_goals_split(grab_root, smplx_dir, tmp_path):
    from pykin_grasp.motion import Motion

    root, _ = grab_root
    index = grab.convert_grab(root, tmp_path / "ds", model_path=smplx_dir, shard_size=2, progress=False)
    assert index.num_sequences == 5 and index.dims == data.SequenceDims(225, 42, 41, 10)
    names = {split: sorted(data.GraspMotionDataset(tmp_path / "ds", split)[i]["object_name"] for i in range(len(data.GraspMotionDataset(tmp_path / "ds", split)))) for split in data.SPLITS}
    assert names == {"train": ["cubesmall", "cubesmall"], "val": ["fryingpan"], "test": ["camera", "mug"]}
    dataset = data.GraspMotionDataset(tmp_path / "ds", "all")
    for i in range(len(dataset)):
        motion = Motion.from_item(dataset[i])
        assert motion.body.backend == "smplx" and motion.body.gender in ("male", "female")
        assert motion.object.source == "grab" and Path(motion.object.mesh_path).is_file()
        assert len(motion.object.load().mesh.vertices) > 0  # the GRAB mesh, found by its path
        assert motion.table is not None and abs(motion.table.height - 0.75) < 1e-5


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
