"""The SMPL-X backend: the paper's body model, read from the user's (licensed) model files.

The files come from https://smpl-x.is.tue.mpg.de (register, download "SMPL-X", take
SMPLX_NEUTRAL.npz etc.; for the exact MANO hand also MANO_SMPLX_vertex_ids.pkl). Point
`model_path` or $PYKIN_GRASP_SMPLX_DIR at the file or its folder. This module reads the
`.npz` itself (same keys as the `smplx` package) and poses it with the shared kinematics;
the `smplx` package is needed only to compare against, through `to_native`.

Conventions: the joint order of the `smplx` package; no hand PCA (`use_pca=False`); the
hand rotations are absolute, so the identity is the flat hand (`flat_hand_mean=True`); jaw,
eyes, left hand and expression stay at zero; 10 betas. SMPL-X is Y-up: the model is turned
to Z-up once, at load (`Y_UP_TO_Z_UP`), so every output is in this package's Z-up world.
Fingertips are the rest positions of SMPL-X's fingertip vertices, moved rigidly with the
distal joint (so bone lengths stay exact; `smplx` blends those vertices instead).
"""

from __future__ import annotations

import os
import pickle
import zipfile
from pathlib import Path

import numpy as np
import torch

from pykin_grasp.body import kinematics
from pykin_grasp.body.model import BODY_ROLES, HAND_ROLES, TIP_ROLES, BodyModel, RestSkeleton
from pykin_grasp.body.pose import Pose

SMPLX_DIR_ENV = "PYKIN_GRASP_SMPLX_DIR"
SMPLX_URL = "https://smpl-x.is.tue.mpg.de"
SMPLX_VERTEX_COUNT = 10475
SMPLX_JOINT_COUNT = 55
SMPLX_BETAS = 10
# Keys the `smplx` package reads from an SMPL-X .npz (this module needs the first six).
SMPLX_KEYS = (
    "v_template", "shapedirs", "posedirs", "J_regressor", "kintree_table", "weights", "f",
    "hands_componentsl", "hands_componentsr", "hands_meanl", "hands_meanr",
    "lmk_faces_idx", "lmk_bary_coords", "dynamic_lmk_faces_idx", "dynamic_lmk_bary_coords",
)  # fmt: skip
# (x, y, z) Y-up -> (x, -z, y) Z-up: a quarter turn about x. SMPL-X then faces -Y, like Anny.
Y_UP_TO_Z_UP = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]], dtype=torch.float64)
# smplx's joint indices: body 0..21, right hand 40..54 (index, middle, pinky, ring, thumb).
_RIGHT_HAND_FIRST = 40
# Fingertip vertices of SMPL-X (smplx.vertex_ids["smplx"]) and their distal joints, thumb..pinky.
SMPLX_TIP_VERTICES = {"thumb": 8079, "index": 7669, "middle": 7794, "ring": 7905, "pinky": 8022}
_DISTAL_JOINT = {"index": 42, "middle": 45, "pinky": 48, "ring": 51, "thumb": 54}
_HAND_JOINTS = [21] + list(range(_RIGHT_HAND_FIRST, SMPLX_JOINT_COUNT))
# Without MANO_SMPLX_vertex_ids.pkl the hand is the vertices that the wrist and fingers carry.
_HAND_WEIGHT_THRESHOLD = 0.9
_SMPLX_JOINT_NAMES = [
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar",
    "right_collar", "head", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
    "left_wrist", "right_wrist",
]  # fmt: skip


def find_smplx_file(model_path: str | os.PathLike | None, gender: str) -> Path:
    """The SMPLX_<GENDER>.npz to load: `model_path` (file or folder), else $PYKIN_GRASP_SMPLX_DIR."""
    if gender not in ("neutral", "male", "female"):
        raise ValueError(f"gender must be 'neutral', 'male' or 'female', got {gender!r}")
    how_to_get = (
        f"SMPL-X model files are licensed and not shipped: register at {SMPLX_URL}, download "
        f"SMPL-X (npz), then pass model_path= or set ${SMPLX_DIR_ENV} to the folder holding "
        f"SMPLX_{gender.upper()}.npz"
    )
    if model_path is None:
        model_path = os.environ.get(SMPLX_DIR_ENV)
        if not model_path:
            raise FileNotFoundError(f"no SMPL-X model given and ${SMPLX_DIR_ENV} is not set. {how_to_get}")
    path = Path(model_path)
    if path.is_dir():
        path = path / f"SMPLX_{gender.upper()}.npz"
    if not path.is_file():
        raise FileNotFoundError(f"SMPL-X model file {path} does not exist. {how_to_get}")
    return path


def read_smplx_npz(path: Path) -> dict[str, np.ndarray]:
    """The arrays of an SMPL-X .npz, checked (ValueError for a corrupt or foreign file)."""
    try:
        with np.load(path, allow_pickle=True) as archive:
            data = {key: archive[key] for key in archive.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, pickle.UnpicklingError) as error:
        raise ValueError(f"{path} is not a readable SMPL-X .npz file ({error})") from error
    missing = [key for key in SMPLX_KEYS[:7] if key not in data]
    if missing:
        raise ValueError(f"{path} is not an SMPL-X model: it lacks {missing}")
    expected = {
        "v_template": (SMPLX_VERTEX_COUNT, 3),
        "J_regressor": (SMPLX_JOINT_COUNT, SMPLX_VERTEX_COUNT),
        "weights": (SMPLX_VERTEX_COUNT, SMPLX_JOINT_COUNT),
        "kintree_table": (2, SMPLX_JOINT_COUNT),
    }
    for key, shape in expected.items():
        if tuple(np.shape(data[key])) != shape:
            raise ValueError(f"{path}: {key} has shape {np.shape(data[key])}, SMPL-X has {shape}")
    shapedirs = data["shapedirs"]
    if shapedirs.ndim != 3 or shapedirs.shape[:2] != (SMPLX_VERTEX_COUNT, 3) or shapedirs.shape[2] < SMPLX_BETAS:
        raise ValueError(f"{path}: shapedirs has shape {shapedirs.shape}, expected ({SMPLX_VERTEX_COUNT}, 3, >= {SMPLX_BETAS})")
    pose_basis = 9 * (SMPLX_JOINT_COUNT - 1)
    if data["posedirs"].shape != (SMPLX_VERTEX_COUNT, 3, pose_basis):
        raise ValueError(f"{path}: posedirs has shape {data['posedirs'].shape}, expected ({SMPLX_VERTEX_COUNT}, 3, {pose_basis})")
    for key in ("v_template", "shapedirs", "posedirs", "J_regressor", "weights"):
        if not np.isfinite(np.asarray(data[key], dtype=np.float64)).all():
            raise ValueError(f"{path}: {key} holds NaN or Inf values")
    return data


class SmplxBodyModel(BodyModel):
    """SMPL-X behind the `BodyModel` interface (shape = 10 betas)."""

    backend = "smplx"
    has_pose_correctives = True

    def __init__(self, model_path: str | os.PathLike | None = None, gender: str = "neutral") -> None:
        self.model_file = find_smplx_file(model_path, gender)
        data = read_smplx_npz(self.model_file)
        to_z_up = Y_UP_TO_Z_UP
        parents = [int(p) for p in np.asarray(data["kintree_table"])[0]]
        parents[0] = -1  # the files store 2**32 - 1 for the root
        if any(not 0 <= p < c for c, p in enumerate(parents) if c > 0):
            raise ValueError(f"{self.model_file}: kintree_table is not a tree in depth order")
        slot_of_bone = [-1] * SMPLX_JOINT_COUNT
        for joint in range(len(BODY_ROLES)):
            slot_of_bone[joint] = joint
        for offset in range(len(HAND_ROLES)):
            slot_of_bone[_RIGHT_HAND_FIRST + offset] = len(BODY_ROLES) + offset
        weights = torch.as_tensor(np.asarray(data["weights"], dtype=np.float64))
        faces = torch.as_tensor(np.asarray(data["f"], dtype=np.int64))
        hand_ids = _mano_right_hand_ids(self.model_file.parent)
        is_hand = weights[:, _HAND_JOINTS].sum(1) >= _HAND_WEIGHT_THRESHOLD
        if hand_ids is not None:
            is_hand = torch.zeros(SMPLX_VERTEX_COUNT, dtype=torch.bool)
            is_hand[hand_ids] = True
        hand_vertex_ids, hand_faces = kinematics.cut_and_seal_patch(faces, is_hand)
        tip_names = [role[6:-4] for role in TIP_ROLES]
        super().__init__(
            joint_names=_SMPLX_JOINT_NAMES + [f"right_{n}{s}" for n in ("index", "middle", "pinky", "ring", "thumb") for s in (1, 2, 3)]
            + [f"right_{name}" for name in tip_names],
            bone_parents=parents,
            slot_of_bone=slot_of_bone,
            joint_bones=list(range(len(BODY_ROLES))) + list(range(_RIGHT_HAND_FIRST, SMPLX_JOINT_COUNT)),
            tip_bones=[_DISTAL_JOINT[name] for name in tip_names],
            tip_vertex_ids=[SMPLX_TIP_VERTICES[name] for name in tip_names],
            hand_vertex_ids=hand_vertex_ids,
            hand_faces=hand_faces,
            faces=faces,
            vertex_bone_weights=weights,
            shape_size=SMPLX_BETAS,
        )
        self.gender = gender
        as64 = lambda key: torch.as_tensor(np.asarray(data[key], dtype=np.float64))  # noqa: E731
        # Turned to Z-up once: positions and their blend directions rotate; the regressor is linear.
        self.register_buffer("template_vertices", as64("v_template") @ to_z_up.T, persistent=False)
        shape_dirs = as64("shapedirs")[:, :, :SMPLX_BETAS]
        self.register_buffer("shape_dirs", torch.einsum("ij,vjs->vis", to_z_up, shape_dirs), persistent=False)
        # posedirs: (V, 3, 486) -> (486, V, 3), the output axis turned; the features stay in SMPL-X's frame.
        pose_dirs = as64("posedirs").permute(2, 0, 1) @ to_z_up.T
        self.register_buffer("pose_dirs", pose_dirs.contiguous(), persistent=False)
        # The hand's columns, gathered once: a strided gather of them costs more than the product.
        self.register_buffer("hand_pose_dirs", pose_dirs[:, self.hand_vertex_ids].flatten(1).contiguous(), persistent=False)
        self.register_buffer("joint_regressor", as64("J_regressor"), persistent=False)
        self.register_buffer("y_up_to_z_up", to_z_up.clone(), persistent=False)
        self.register_buffer("parent_of_bone", torch.tensor([0] + parents[1:]), persistent=False)

    def default_shape(self) -> torch.Tensor:
        """(1, 10) zero betas: the mean shape."""
        return torch.zeros(1, SMPLX_BETAS, dtype=self.dtype, device=self.device)

    def random_shapes(self, n: int, seed: int = 0) -> torch.Tensor:
        """(n, 10) betas drawn from N(0, 1), clipped to +-2 (plausible bodies)."""
        if not isinstance(n, int) or n < 1:
            raise ValueError(f"n must be a positive int, got {n!r}")
        generator = torch.Generator().manual_seed(seed)
        betas = torch.randn(n, SMPLX_BETAS, generator=generator, dtype=torch.float64).clamp(-2.0, 2.0)
        return betas.to(dtype=self.dtype, device=self.device)

    def _shaped_vertices(self, shape: torch.Tensor, vertex_ids: torch.Tensor | None) -> torch.Tensor:
        template, dirs = self.template_vertices, self.shape_dirs
        if vertex_ids is not None:
            template, dirs = template[vertex_ids], dirs[vertex_ids]
        return template + torch.einsum("vds,bs->bvd", dirs, shape)

    def _rest_skeleton(self, shape: torch.Tensor) -> RestSkeleton:
        joints = self.joint_regressor @ self._shaped_vertices(shape, None)
        offsets = joints - joints[:, self.parent_of_bone]
        return RestSkeleton(heads=joints, offsets=offsets, rotation_offsets=None)

    def _rest_vertices(self, shape: torch.Tensor, vertex_ids: torch.Tensor | None) -> torch.Tensor:
        return self._shaped_vertices(shape, vertex_ids)

    def _pose_corrected(self, rest_vertices, vertex_ids, rotations):
        """SMPL-X's pose blend shapes: (R - I) of the 54 non-root joints, in SMPL-X's Y-up frame.

        rest_vertices: (..., V', 3); rotations: (..., 37, 3, 3) the pose's."""
        identity = torch.eye(3, dtype=self.dtype, device=self.device)
        slots = torch.cat([rotations, identity.expand(*rotations.shape[:-3], 1, 3, 3)], dim=-3)
        local = slots.index_select(-3, self.slot_of_bone[1:])
        native = self.y_up_to_z_up.T @ local @ self.y_up_to_z_up
        features = (native - identity).flatten(-3)
        if vertex_ids is None:
            dirs = self.pose_dirs.flatten(1)
        elif vertex_ids is self.hand_vertex_ids:
            dirs = self.hand_pose_dirs
        else:
            dirs = self.pose_dirs[:, vertex_ids].flatten(1)
        offsets = (features @ dirs).reshape(*features.shape[:-1], -1, 3)
        return rest_vertices + offsets

    def to_native(self, pose: Pose, shape: torch.Tensor | None = None) -> dict:
        """Keyword arguments of an `smplx.SMPLX` (use_pca=False, flat_hand_mean=True) forward.

        Leading dims are flattened to B. smplx answers in its Y-up frame: multiply its
        vertices and joints by `Y_UP_TO_Z_UP` (x @ M.T) to compare with `forward`.
        Returns:
            betas (B, 10), global_orient (B, 3), body_pose (B, 63), right_hand_pose (B, 45),
            left_hand_pose, jaw_pose, leye_pose, reye_pose and expression at zero, transl (B, 3).
        """
        from pytorch_kinematics.transforms import matrix_to_axis_angle

        self._check_pose(pose)
        shape = self._check_shape(self.default_shape() if shape is None else shape)
        rotations = pose.rotation_matrices().reshape(-1, self.slot_count, 3, 3)
        count = rotations.shape[0]
        turn = self.y_up_to_z_up
        axis_angles = matrix_to_axis_angle(turn.T @ rotations @ turn)
        zeros = lambda size: torch.zeros(count, size, dtype=self.dtype, device=self.device)  # noqa: E731
        body_count = len(BODY_ROLES) - 1
        return {
            "betas": shape.expand(count, -1) if shape.shape[0] == 1 else shape.repeat_interleave(count // shape.shape[0], 0),
            "global_orient": axis_angles[:, 0],
            "body_pose": axis_angles[:, 1 : 1 + body_count].reshape(count, -1),
            "right_hand_pose": axis_angles[:, 1 + body_count :].reshape(count, -1),
            "left_hand_pose": zeros(45),
            "jaw_pose": zeros(3),
            "leye_pose": zeros(3),
            "reye_pose": zeros(3),
            "expression": zeros(10),
            "transl": pose.transl.reshape(-1, 3) @ turn,
        }


def _mano_right_hand_ids(folder: Path) -> torch.Tensor | None:
    """SMPL-X's MANO right-hand vertex ids, from MANO_SMPLX_vertex_ids.pkl beside the model."""
    path = folder / "MANO_SMPLX_vertex_ids.pkl"
    if not path.is_file():
        return None
    try:
        with open(path, "rb") as file:
            ids = np.asarray(pickle.load(file, encoding="latin1")["right_hand"], dtype=np.int64)
    except (OSError, KeyError, TypeError, pickle.UnpicklingError, EOFError) as error:
        raise ValueError(f"{path} is not a readable MANO_SMPLX_vertex_ids.pkl ({error})") from error
    if ids.ndim != 1 or len(ids) == 0 or ids.min() < 0 or ids.max() >= SMPLX_VERTEX_COUNT:
        raise ValueError(f"{path}: right_hand must be vertex ids in [0, {SMPLX_VERTEX_COUNT})")
    return torch.from_numpy(ids)
