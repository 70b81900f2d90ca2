"""The GRAB loader: GRAB's per-sequence ``.npz`` files in, clips in this project's sequence format out.

GRAB (Taheri et al., ECCV 2020) is licensed; users download it from https://grab.is.tue.mpg.de
and point ``grab_root`` at the folder that holds ``grab/`` (the sequences, ``grab/s1/mug_pass_1.npz``)
and ``tools/`` (``tools/subject_meshes/<gender>/<sbj>_betas.npy``,
``tools/object_meshes/contact_meshes/<obj>.ply``).

Each sequence file holds 0-d object arrays (so it is read with ``allow_pickle=True``: only open
files you trust): ``body``, ``rhand``, ``lhand``, ``object``, ``table`` (dicts with ``params``),
``contact`` (``body`` and ``object`` per-vertex labels), and ``framerate`` (120), ``n_frames``,
``gender``, ``sbj_id``, ``obj_name``, ``motion_intent``. GRAB's world is already Z-up with the
floor at z = 0. Object poses use the row-vector convention ``v = v0 @ R(global_orient) + transl``.

Clips are cut as GOAL cuts them (its ``data/process_mnet_data.py``, ``filter_grasp_frames``):

- start: the clip starts after the third frame at which the rotation of GOAL's start joint
  (``body_pose`` joint 17, 0-based: SMPL-X joint 18, the left elbow; GOAL's code calls it the
  hand) changes faster than 0.6, the Frobenius norm of (R[t] − R[t−1]) × framerate, as GOAL's
  ``loc2vel`` gives it (frame 0 takes frame 1's value);
- end: the last frame strictly before the grasp frame, the first frame at which the object is
  more than 4 mm above its height at frame 0;
- kept only if, at the grasp frame, the object's contact labels include a right-hand finger
  (labels 41–52: index, middle, pinky, ring) and no left-hand finger (26–40);
- taken every ``framerate / 30`` frames counted back from the end, so that the clip's last
  frame (the target pose) is the last frame before the lift.

The subject is posed with its own template mesh (the file ``body['vtemp']`` names, GRAB's
``tools/subject_meshes/<gender>/<sbj>.ply``) when that file is present, as GRAB and GOAL do
(``smplx.create(v_template=...)``, zero betas); otherwise with its betas. The table is read from
its mesh, rotated and moved into the world. Every clip is finally moved into the canonical start
frame (``docs/DESIGN.md``): its first frame's root above the origin at heading ψ = 0 (facing −Y), and
the object and the table with it.
"""

from __future__ import annotations

import copy
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from pykin_grasp import rotations

from .format import FPS
from .splits import GRAB_SPLIT, SplitRule

# GRAB labels a contact with the SMPL-X joint index + 1 of the touching body part
# (GRAB's ``contact_ids``): the left wrist is 21 and the left fingers 26..40 (thumb 38..40), the
# right wrist 22 and the right fingers 41..55 (thumb 53..55). GOAL keeps a clip when a right
# finger other than the thumb touches at the grasp frame (its include_joints, 41..52) and no left
# finger does (its exclude_joints, 26..40); the palm or the thumb alone do not qualify.
LEFT_FINGER_IDS = np.arange(26, 41)
RIGHT_FINGER_IDS = np.arange(41, 53)
GRASP_RISE = 0.004  # m above the initial height at which GOAL calls the object lifted
START_JOINT = 17  # GOAL's start joint, 0-based within body_pose (SMPL-X joint 18, the left elbow)
START_SPEED = 0.6  # GOAL's threshold on loc2vel's norm of the rotation matrix's rate
START_COUNT = 3  # GOAL starts after the third frame above that threshold
SEQUENCE_KEYS = ("body", "rhand", "lhand", "object", "table", "contact", "framerate", "n_frames", "gender", "sbj_id", "obj_name", "motion_intent")
BODY_PARAM_KEYS = ("transl", "global_orient", "body_pose", "fullpose")
OBJECT_PARAM_KEYS = ("transl", "global_orient")


@dataclass(frozen=True)
class GrabSequence:
    """One GRAB recording, as read from its ``.npz`` (all arrays at the file's frame rate).

    path: the file. subject / gender / object_name / motion_intent: as GRAB names them.
    framerate: frames per second (120). n_frames: T.
    body_transl (T, 3), body_global_orient (T, 3), body_pose (T, 63): SMPL-X parameters
        (axis-angle, radians; metres).
    right_hand_pose: (T, 45) axis-angle of the 15 right-hand joints, taken from ``fullpose``
        (which holds the absolute rotations: the hand mean is already added).
    object_transl (T, 3), object_global_orient (T, 3): the object pose, row-vector convention.
    object_contact: (T, V_obj) int, GRAB's per-object-vertex contact labels (body part id + 1, 0 = none).
    object_mesh / table_mesh: the meshes' paths relative to the GRAB root, as the file names them.
    table_transl (T, 3), table_global_orient (T, 3): the table pose, row-vector convention.
    body_template: the subject's template mesh (``body['vtemp']``) relative to the GRAB root, or None.
    """

    path: Path
    subject: str
    gender: str
    object_name: str
    motion_intent: str
    framerate: float
    n_frames: int
    body_transl: np.ndarray
    body_global_orient: np.ndarray
    body_pose: np.ndarray
    right_hand_pose: np.ndarray
    object_transl: np.ndarray
    object_global_orient: np.ndarray
    object_contact: np.ndarray
    object_mesh: str
    table_transl: np.ndarray
    table_global_orient: np.ndarray
    table_mesh: str | None
    body_template: str | None = None


@dataclass(frozen=True)
class GrabClip:
    """Where GOAL's clip of a sequence lies, or why there is none.

    grasp_frame: the first frame with the object more than 4 mm above its initial height, or -1
        if never.
    start_frame: the third frame at which GOAL's start joint turns faster than 0.6 (the clip
        starts after it), or -1 if there is no such frame (or it was not looked for).
    frames: the frame indices of the clip at 30 fps (from after ``start_frame`` to the last
        frame before ``grasp_frame``), or empty.
    skipped: None for a kept clip, else the reason (e.g. ``"a left-hand finger touches the object
        at the grasp frame"``).
    """

    grasp_frame: int
    frames: np.ndarray
    skipped: str | None
    start_frame: int = -1


def _scalar(npz: Any, key: str, path: Path) -> Any:
    value = npz[key]
    if value.ndim != 0:
        raise ValueError(f"{path}: key {key!r} must be a 0-d array (a scalar), got shape {value.shape}")
    return value.item()


def _dict(npz: Any, key: str, path: Path) -> dict:
    value = _scalar(npz, key, path)
    if not isinstance(value, dict):
        raise ValueError(f"{path}: key {key!r} must hold a dict (GRAB's 0-d object array), got {type(value).__name__}")
    return value


def _param(params: Any, owner: str, key: str, width: int, frames: int, path: Path) -> np.ndarray:
    if not isinstance(params, dict):
        raise ValueError(f"{path}: {owner}['params'] must be a dict, got {type(params).__name__}")
    if key not in params:
        raise ValueError(f"{path}: missing key {owner}['params'][{key!r}]")
    array = np.asarray(params[key])
    if array.dtype.kind not in "fiu" or array.shape != (frames, width):
        raise ValueError(f"{path}: {owner}['params'][{key!r}] must be a ({frames}, {width}) real array, got {array.dtype} {array.shape}")
    if not np.isfinite(array).all():
        raise ValueError(f"{path}: {owner}['params'][{key!r}] contains NaN or Inf")
    return array.astype(np.float64)


def read_grab_sequence(path: str | os.PathLike) -> GrabSequence:
    """Read one GRAB sequence file.

    Raises:
        ValueError: the file is missing or unreadable, or a key is missing or malformed (the
            message names the file and the key).
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"GRAB sequence file not found: {path}")
    try:
        npz = np.load(path, allow_pickle=True)
    except Exception as error:  # numpy raises several types for a corrupt archive
        raise ValueError(f"{path}: not a readable .npz file ({error})") from error
    with npz:
        missing = [key for key in SEQUENCE_KEYS if key not in npz.files]
        if missing:
            raise ValueError(f"{path}: missing keys {missing}; a GRAB sequence has {list(SEQUENCE_KEYS)}")
        framerate = float(_scalar(npz, "framerate", path))
        n_frames = int(_scalar(npz, "n_frames", path))
        if not np.isfinite(framerate) or framerate <= 0:
            raise ValueError(f"{path}: key 'framerate' must be positive, got {framerate}")
        if n_frames < 2:
            raise ValueError(f"{path}: key 'n_frames' must be >= 2, got {n_frames}")
        text = {key: _scalar(npz, key, path) for key in ("gender", "sbj_id", "obj_name", "motion_intent")}
        for key, value in text.items():
            if not isinstance(value, str) or not value:
                raise ValueError(f"{path}: key {key!r} must be a non-empty str, got {value!r}")
        if text["gender"] not in ("male", "female", "neutral"):
            raise ValueError(f"{path}: key 'gender' must be 'male', 'female' or 'neutral', got {text['gender']!r}")
        body, obj, table, contact = (_dict(npz, key, path) for key in ("body", "object", "table", "contact"))
        for key in ("rhand", "lhand"):
            _dict(npz, key, path)  # present and well-formed; the body's fullpose holds the hands
        for owner, value in (("body", body), ("object", obj), ("table", table)):
            if "params" not in value:
                raise ValueError(f"{path}: missing key {owner}['params']")
        fullpose = _param(body["params"], "body", "fullpose", 165, n_frames, path)
        if "object" not in contact:
            raise ValueError(f"{path}: missing key contact['object']")
        object_contact = np.asarray(contact["object"])
        if object_contact.ndim != 2 or object_contact.shape[0] != n_frames or object_contact.dtype.kind not in "iuf":
            raise ValueError(f"{path}: contact['object'] must be a ({n_frames}, V_obj) array of labels, got {object_contact.dtype} {object_contact.shape}")
        object_mesh = obj.get("object_mesh", f"tools/object_meshes/contact_meshes/{text['obj_name']}.ply")
        table_mesh = table.get("table_mesh")
        template = body.get("vtemp")
        if template is not None and not isinstance(template, str):
            raise ValueError(f"{path}: key body['vtemp'] must be the path (str) of the subject's template mesh, got {type(template).__name__}")
        return GrabSequence(
            path=path,
            subject=text["sbj_id"],
            gender=text["gender"],
            object_name=text["obj_name"],
            motion_intent=text["motion_intent"],
            framerate=framerate,
            n_frames=n_frames,
            body_transl=_param(body["params"], "body", "transl", 3, n_frames, path),
            body_global_orient=_param(body["params"], "body", "global_orient", 3, n_frames, path),
            body_pose=_param(body["params"], "body", "body_pose", 63, n_frames, path),
            right_hand_pose=fullpose[:, 120:165],
            object_transl=_param(obj["params"], "object", "transl", 3, n_frames, path),
            object_global_orient=_param(obj["params"], "object", "global_orient", 3, n_frames, path),
            object_contact=object_contact.astype(np.int64),
            object_mesh=str(object_mesh),
            table_transl=_param(table["params"], "table", "transl", 3, n_frames, path),
            table_global_orient=_param(table["params"], "table", "global_orient", 3, n_frames, path),
            table_mesh=None if table_mesh is None else str(table_mesh),
            body_template=template or None,
        )


def grasp_frame(object_transl: np.ndarray, rise: float = GRASP_RISE) -> int:
    """The first frame at which the object is more than ``rise`` metres (4 mm) above its height
    at frame 0, or -1 if it never is. ``object_transl``: (T, 3), Z-up, metres."""
    heights = np.asarray(object_transl)[:, 2]
    lifted = np.flatnonzero(heights > heights[0] + rise)
    return int(lifted[0]) if len(lifted) else -1


def start_joint_speed(body_pose: np.ndarray, framerate: float) -> np.ndarray:
    """GOAL's speed of its start joint per frame: (T,) the Frobenius norm of
    (R[t] − R[t−1]) × framerate, R the rotation matrix of ``body_pose`` joint 17; frame 0 takes
    frame 1's value (GOAL's ``loc2vel`` index shift).

    body_pose: (T, 63) axis-angle of SMPL-X's 21 body joints (T >= 2).
    """
    matrices = rotations.axis_angle_to_matrix(np.asarray(body_pose, np.float64)[:, 3 * START_JOINT : 3 * START_JOINT + 3])
    rate = np.linalg.norm((matrices[1:] - matrices[:-1]) * framerate, axis=(-2, -1))
    return np.concatenate([rate[:1], rate])


def start_frame(body_pose: np.ndarray, framerate: float) -> int:
    """The third frame at which GOAL's start joint turns faster than 0.6 (``start_joint_speed``):
    GOAL's clip starts after it. -1 if fewer than three frames do."""
    fast = np.flatnonzero(start_joint_speed(body_pose, framerate) > START_SPEED)
    return int(fast[START_COUNT - 1]) if len(fast) >= START_COUNT else -1


def cut_clip(sequence: GrabSequence, fps: int = FPS, min_frames: int = 2) -> GrabClip:
    """GOAL's clip of ``sequence`` at ``fps`` (the rules are in the module's docstring)."""
    step = sequence.framerate / fps
    if abs(step - round(step)) > 1e-6 or round(step) < 1:
        raise ValueError(f"{sequence.path}: key 'framerate' ({sequence.framerate}) must be a whole multiple of {fps} fps")
    none = np.zeros(0, dtype=np.int64)
    grasp = grasp_frame(sequence.object_transl)
    if grasp < 0:
        return GrabClip(-1, none, "the object is never lifted")
    labels = sequence.object_contact[grasp]
    if np.isin(labels, LEFT_FINGER_IDS).any():
        return GrabClip(grasp, none, "a left-hand finger touches the object at the grasp frame")
    if not np.isin(labels, RIGHT_FINGER_IDS).any():
        return GrabClip(grasp, none, "no right-hand finger (other than the thumb) touches the object at the grasp frame")
    start = start_frame(sequence.body_pose, sequence.framerate)
    if start < 0:
        return GrabClip(grasp, none, f"GOAL's start joint never turns faster than {START_SPEED} on {START_COUNT} frames", start)
    frames = np.arange(grasp - 1, start, -int(round(step)))[::-1].copy()
    if len(frames) < min_frames:
        return GrabClip(grasp, none, f"the clip has fewer than {min_frames} frames at {fps} fps", start)
    return GrabClip(grasp, frames, None, start)


def rotation_row_to_column(global_orient: np.ndarray) -> np.ndarray:
    """GRAB object orientation (..., 3) axis-angle in the row-vector convention ``v @ R`` ->
    the (..., 3, 3) rotation for column vectors ``R_col @ v`` (that is, ``R.T``)."""
    matrix = rotations.axis_angle_to_matrix(np.asarray(global_orient, dtype=np.float64))
    return np.swapaxes(matrix, -1, -2)


def table_of_mesh(world_vertices: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """(10,) the table (``motion.table_to_array``) of its mesh in the world: the "counter" kind
    (a solid block from the ground to the top) around the mesh, which keeps a body that is clear
    of it clear of the real table.

    The top's rectangle is the smallest-area rectangle around the vertices seen from above, so
    a mesh modelled lying on its side and stood up by ``rotation`` gives the same table. Of the
    four equal descriptions of a rectangle (yaw + k·π/2, sizes swapped for odd k) the one whose
    yaw is nearest the heading of the mesh's own x axis under ``rotation`` is chosen.

    Args:
        world_vertices: (V, 3) the table mesh's vertices in the world, metres, Z-up.
        rotation: (3, 3) the table's rotation (column vectors).
    """
    import trimesh

    points = np.asarray(world_vertices, np.float64)
    transform, extents = trimesh.bounds.oriented_bounds_2D(points[:, :2])
    # transform moves the points into the rectangle's frame, centred: its inverse places it.
    placed = np.linalg.inv(transform)
    center = placed[:2, 2]
    yaw = float(np.arctan2(placed[1, 0], placed[0, 0]))
    axis = np.asarray(rotation, np.float64)[:2, 0]
    hint = float(np.arctan2(axis[1], axis[0])) if np.linalg.norm(axis) > 0.5 else yaw
    turns = int(np.round((hint - yaw) / (np.pi / 2)))
    yaw = float(rotations.wrap_angle(yaw + turns * np.pi / 2))
    size = extents[::-1] if turns % 2 else extents
    # kind 1 ("counter"; objects.FURNITURE_KINDS); the last three are unused by a counter.
    return np.array([points[:, 2].max(), size[0], size[1], center[0], center[1], yaw, 1.0, 0.04, 0.05, 0.05], np.float32)


def foot_contact_labels(
    joints: np.ndarray, feet: tuple[int, int], fps: float = FPS, max_speed: float = 0.2, max_height: float = 0.05
) -> np.ndarray:
    """Foot-contact labels from motion alone (GRAB records hand-object contact, not the floor's).

    A foot is planted where its joint moves slower than ``max_speed`` (m/s, horizontally, central
    differences) and is within ``max_height`` (m) of its lowest height in the clip.

    Args:
        joints: (T, J, 3) joint positions, Z-up, metres. feet: (left, right) joint indices.
    Returns:
        (T, 2) float32, 1 = planted.
    """
    feet_positions = joints[:, list(feet)]
    velocity = np.gradient(feet_positions[..., :2], axis=0) * fps if len(joints) > 1 else np.zeros_like(feet_positions[..., :2])
    slow = np.linalg.norm(velocity, axis=-1) < max_speed
    low = feet_positions[..., 2] < feet_positions[..., 2].min(axis=0) + max_height
    return (slow & low).astype(np.float32)


def _grab_pose(sequence: GrabSequence, frames: np.ndarray, body_model, shape):
    """Our Z-up pose of GRAB's SMPL-X parameters at ``frames`` (T,), in GRAB's world: the root
    translations (T, 3), the local rotations (T, 37, 3, 3) (root, 21 body, 15 right hand) and the
    model's rest pelvis (3,) for ``shape`` (1, S).

    GRAB's SMPL-X output is already Z-up, but our SMPL-X backend turns SMPL-X's Y-up frame to
    Z-up with C = ``Y_UP_TO_Z_UP`` (our joints = C · smplx's). So GRAB's body is turned by C^T
    first: local rotations become C R C^T for every joint except the root, whose world rotation
    R_g becomes R_g C^T, and the translation t becomes t + C^T j0 - j0 (j0: our rest pelvis).
    """
    import torch

    from pykin_grasp.body.smplx_model import Y_UP_TO_Z_UP

    turn = Y_UP_TO_Z_UP.numpy()
    T = len(frames)
    axis_angles = np.concatenate(
        [
            sequence.body_global_orient[frames, None],
            sequence.body_pose[frames].reshape(T, 21, 3),
            sequence.right_hand_pose[frames].reshape(T, 15, 3),
        ],
        axis=1,
    )
    native = rotations.axis_angle_to_matrix(axis_angles)
    local = turn @ native @ turn.T
    local[:, 0] = native[:, 0] @ turn.T
    with torch.no_grad():
        rest_pelvis = body_model.forward(body_model.rest_pose(), shape).joints.reshape(-1, 3)[0].double().numpy()
    transl = sequence.body_transl[frames] + turn.T @ rest_pelvis - rest_pelvis
    return transl, local, rest_pelvis


def start_frame_transform(root_position: np.ndarray, root_rotation: np.ndarray) -> np.ndarray:
    """(4, 4) the rigid motion into the canonical start frame (``docs/DESIGN.md``): a turn about +Z
    and a horizontal shift that put the root at ``root_position`` (3,) above the origin with
    heading ψ = 0 (facing −Y) when its world rotation is ``root_rotation`` (3, 3)."""
    heading = float(rotations.yaw_of_matrix(np.asarray(root_rotation, np.float64)))
    turn = rotations.yaw_matrix(np.array(-heading))
    transform = np.eye(4)
    transform[:3, :3] = turn
    transform[:3, 3] = -turn @ np.array([root_position[0], root_position[1], 0.0])
    return transform


def move_table(table: np.ndarray, transform: np.ndarray) -> np.ndarray:
    """(10,) a table (``motion.table_to_array``) moved by a rigid ``transform`` (4, 4) that turns
    about +Z only; all-NaN (no table) stays NaN."""
    table = np.asarray(table, np.float64)
    if np.isnan(table).all():
        return table.astype(np.float32)
    center = transform[:2, :2] @ table[3:5] + transform[:2, 3]
    yaw = rotations.wrap_angle(table[5] + float(np.arctan2(transform[1, 0], transform[0, 0])))
    return np.array([table[0] + transform[2, 3], table[1], table[2], center[0], center[1], yaw, *table[6:]], np.float32)


def subject_body_model(body_model, template_vertices: np.ndarray):
    """The SMPL-X ``body_model`` with a subject's own rest mesh in place of SMPL-X's template,
    as ``smplx.create(v_template=...)`` does: posed with zero betas, its joints are regressed from
    that mesh. Shares every other buffer with ``body_model`` (no copy of the blend shapes).

    Args:
        body_model: a loaded ``body.load("smplx", ...)`` model.
        template_vertices: (10475, 3) the subject's rest mesh in SMPL-X's own (Y-up) frame, as
            GRAB's ``tools/subject_meshes/<gender>/<sbj>.ply`` holds it, metres.

    Raises:
        TypeError: ``body_model`` is not an SMPL-X model. ValueError: a wrong vertex array.
    """
    import torch

    from pykin_grasp.body.smplx_model import SMPLX_VERTEX_COUNT, Y_UP_TO_Z_UP

    current = getattr(body_model, "_buffers", {}).get("template_vertices")
    if getattr(body_model, "backend", None) != "smplx" or current is None:
        raise TypeError(f"a subject's template mesh needs an SMPL-X body model, got {type(body_model).__name__}")
    vertices = np.asarray(template_vertices, np.float64)
    if vertices.shape != (SMPLX_VERTEX_COUNT, 3) or not np.isfinite(vertices).all():
        raise ValueError(f"a subject's template mesh must be ({SMPLX_VERTEX_COUNT}, 3) finite vertices (SMPL-X's), got {vertices.shape}")
    # SmplxBodyModel reads its rest mesh only through the template_vertices buffer (shaped =
    # template + shape_dirs · betas), so a shallow copy with that one buffer replaced poses the
    # subject; nothing else in the model depends on the template.
    subject = copy.copy(body_model)
    subject._buffers = dict(body_model._buffers)
    turned = torch.as_tensor(vertices) @ Y_UP_TO_Z_UP.T
    subject._buffers["template_vertices"] = turned.to(dtype=current.dtype, device=current.device)
    return subject


_SMPLX_CACHE: dict[tuple[str, int, str], Any] = {}


class GrabLoader:
    """Reads a GRAB download and converts its clips to sequences (``data.format``).

    Args:
        grab_root: the folder holding ``grab/`` (sequence files) and ``tools/`` (meshes, betas).
        model_path: the folder with SMPL-X's SMPLX_MALE.npz / SMPLX_FEMALE.npz (GRAB's subjects
            are gendered), else ``$PYKIN_GRASP_SMPLX_DIR``.
        split: the split rule, GOAL's by default.
        use_templates: pose each subject with its own template mesh when the sequence names one
            that exists (GRAB's and GOAL's way); False poses every subject with its betas.

    Raises:
        ValueError: ``grab_root`` does not exist or holds no ``grab/`` folder.
    """

    def __init__(
        self,
        grab_root: str | os.PathLike,
        model_path: str | os.PathLike | None = None,
        split: SplitRule = GRAB_SPLIT,
        use_templates: bool = True,
    ) -> None:
        self.root = Path(grab_root)
        if not (self.root / "grab").is_dir():
            raise ValueError(f"{self.root} is not a GRAB download: it has no 'grab/' folder of sequences (get GRAB from https://grab.is.tue.mpg.de)")
        self.model_path = model_path
        self.split = split
        self.use_templates = use_templates
        self._models: dict[str, Any] = {}
        self._subjects: dict[str, Any] = {}
        self._objects: dict[str, Any] = {}

    def sequence_files(self) -> list[Path]:
        """Every sequence file, ``grab/<subject>/<object>_<intent>_<n>.npz``, sorted."""
        return sorted((self.root / "grab").glob("*/*.npz"))

    def body_model(self, gender: str):
        """The SMPL-X model of ``gender``, loaded once per process (the files are large)."""
        if gender not in self._models:
            from pykin_grasp import body
            from pykin_grasp.body.smplx_model import find_smplx_file

            path = find_smplx_file(self.model_path, gender)
            key = (str(path.resolve()), path.stat().st_mtime_ns, gender)
            if key not in _SMPLX_CACHE:
                _SMPLX_CACHE[key] = body.load("smplx", model_path=path, gender=gender)
            self._models[gender] = _SMPLX_CACHE[key]
        return self._models[gender]

    def template_path(self, sequence: GrabSequence) -> Path | None:
        """The subject's template mesh file (``body['vtemp']``) if the sequence names one that exists."""
        if not self.use_templates or sequence.body_template is None:
            return None
        path = self.root / sequence.body_template
        return path if path.is_file() else None

    def subject_model(self, sequence: GrabSequence):
        """(the body model that poses this subject, its shape (1, S), whether it is the template's).

        With the subject's template mesh: ``subject_body_model`` of it and zero betas; otherwise
        the gender's SMPL-X model and the subject's betas."""
        import torch

        model = self.body_model(sequence.gender)
        template = self.template_path(sequence)
        if template is None:
            return model, torch.as_tensor(self.betas(sequence, model.shape_size)[None], dtype=model.dtype), False
        key = f"{sequence.gender}/{sequence.subject}/{template}"
        if key not in self._subjects:
            import trimesh

            try:
                mesh = trimesh.load(template, force="mesh", process=False)
            except Exception as error:  # trimesh raises several types for an unreadable file
                raise ValueError(f"{template}: not a readable mesh (the template of subject {sequence.subject!r}, key body['vtemp']) ({error})") from error
            try:
                self._subjects[key] = subject_body_model(model, np.asarray(mesh.vertices))
            except ValueError as error:
                raise ValueError(f"{template} (key body['vtemp']): {error}") from error
        return self._subjects[key], model.default_shape(), True

    def betas(self, sequence: GrabSequence, count: int) -> np.ndarray:
        """(count,) the subject's betas from ``tools/subject_meshes/<gender>/<sbj>_betas.npy``."""
        path = self.root / "tools" / "subject_meshes" / sequence.gender / f"{sequence.subject}_betas.npy"
        if not path.is_file():
            raise ValueError(f"{sequence.path}: the betas of subject {sequence.subject!r} (keys 'sbj_id', 'gender') are missing: {path} not found")
        try:
            betas = np.load(path, allow_pickle=False)
        except ValueError as error:
            raise ValueError(f"{path}: not a readable .npy array of betas ({error})") from error
        betas = np.asarray(betas, dtype=np.float64).reshape(-1)
        if len(betas) < count or not np.isfinite(betas).all():
            raise ValueError(f"{path}: expected at least {count} finite betas, got shape {np.shape(betas)}")
        return betas[:count]

    def object_mesh_path(self, sequence: GrabSequence) -> Path:
        """The object's mesh file (absolute), as the sequence names it (key object['object_mesh'])."""
        path = (self.root / sequence.object_mesh).resolve()
        if not path.is_file():
            raise ValueError(f"{sequence.path}: the mesh of object {sequence.object_name!r} (key object['object_mesh']) is missing: {path} not found")
        return path

    def grasp_object(self, sequence: GrabSequence):
        """The object as ``objects.load`` gives it (its frame: bottom at z = 0, centred on z)."""
        if sequence.object_name not in self._objects:
            from pykin_grasp import objects

            self._objects[sequence.object_name] = objects.load(self.object_mesh_path(sequence))
        return self._objects[sequence.object_name]

    def table(self, sequence: GrabSequence, frame: int) -> np.ndarray:
        """(10,) the table at ``frame`` in GRAB's world (``table_of_mesh`` of its rotated, moved
        mesh), or NaNs when the file names no table mesh."""
        if sequence.table_mesh is None:
            return np.full(10, np.nan, np.float32)
        import trimesh

        path = self.root / sequence.table_mesh
        if not path.is_file():
            raise ValueError(f"{sequence.path}: the table mesh (key table['table_mesh']) is missing: {path} not found")
        mesh = trimesh.load(path, force="mesh", process=False)
        rotation = rotation_row_to_column(sequence.table_global_orient[frame])
        world = np.asarray(mesh.vertices) @ rotation.T + sequence.table_transl[frame]
        return table_of_mesh(world, rotation)

    def convert(self, path: str | os.PathLike) -> tuple[dict[str, Any] | None, GrabClip]:
        """One sequence file -> (the sequence in ``data.format``, or None if skipped; its clip).

        The clip is moved into the canonical start frame; its object pose and table are those of
        the clip's last frame (the last before the lift)."""
        import torch

        from pykin_grasp.body.pose import Pose

        sequence = read_grab_sequence(path)
        clip = cut_clip(sequence)
        if clip.skipped is not None:
            return None, clip
        body_model, shape, _ = self.subject_model(sequence)
        betas = self.betas(sequence, body_model.shape_size)
        transl, local, rest_pelvis = _grab_pose(sequence, clip.frames, body_model, shape)
        # Into the canonical start frame: the first frame's root (pelvis = rest pelvis + transl).
        to_start = start_frame_transform(transl[0] + rest_pelvis, local[0, 0])
        turn, shift = to_start[:3, :3], to_start[:3, 3]
        local[:, 0] = turn @ local[:, 0]
        transl = (transl + rest_pelvis) @ turn.T + shift - rest_pelvis
        pose = Pose.from_matrices(
            torch.as_tensor(transl, dtype=body_model.dtype),
            torch.as_tensor(local, dtype=body_model.dtype),
            len(body_model.body_joints) - 1,
        )
        with torch.no_grad():
            joints = body_model.forward(pose, shape).joints.numpy()
            bone_lengths = body_model.bone_lengths(shape)[0].numpy()
        X = pose.to_vector().numpy().astype(np.float32)
        last = int(clip.frames[-1])
        obj = self.grasp_object(sequence)
        rotation = rotation_row_to_column(sequence.object_global_orient[last])
        object_pose = np.eye(4)
        object_pose[:3, :3] = rotation
        # objects.load moved the file's vertices by obj.offset; undo that inside the pose.
        object_pose[:3, 3] = sequence.object_transl[last] - rotation @ obj.offset
        # GOAL's split is by object alone; the seed only names the clip, stably across runs.
        seed = _stable_hash(f"{sequence.subject}/{Path(path).stem}")
        return {
            "X": X,
            "joints": joints.astype(np.float32),
            "contacts": foot_contact_labels(joints, body_model.feet),
            "bone_lengths": bone_lengths.astype(np.float32),
            # The subject's betas (GRAB's fit of its template) also when the template posed it:
            # a BodyRef needs shape parameters, and these are the nearest SMPL-X has.
            "shape": betas.astype(np.float32),
            "body_backend": "smplx",
            "body_gender": sequence.gender,
            "object_name": sequence.object_name,
            "object_source": "grab",
            "object_seed": 0,  # objects.load's default surface samples
            "object_mesh": str(self.object_mesh_path(sequence)),
            "object_pose": (to_start @ object_pose).astype(np.float32),
            "table": move_table(self.table(sequence, last), to_start),
            "target_X": X[-1].copy(),
            "seed": seed,
            "length": len(X),
            "split": self.split.split_of(sequence.object_name, seed),
        }, clip

    def sequences(self, progress: bool = False) -> Iterator[dict[str, Any]]:
        """Every kept clip of the download, converted."""
        from tqdm.auto import tqdm

        for path in tqdm(self.sequence_files(), disable=not progress, unit="file", desc="GRAB"):
            item, _ = self.convert(path)
            if item is not None:
                yield item


def _stable_hash(text: str) -> int:
    """A stable 32-bit number of ``text`` (Python's ``hash`` changes between runs)."""
    import zlib

    return zlib.crc32(text.encode())


def convert_grab(grab_root: str | os.PathLike, out_dir: str | os.PathLike, model_path: str | os.PathLike | None = None, shard_size: int = 256, progress: bool = True):
    """Convert a GRAB download into a dataset directory that ``GraspMotionDataset`` reads.

    Returns:
        the written ``storage.DatasetIndex``.
    """
    from .storage import write_dataset

    loader = GrabLoader(grab_root, model_path)
    return write_dataset(out_dir, loader.sequences(progress), shard_size=shard_size, run={"source": {"kind": "grab", "root": str(Path(grab_root).resolve())}})
