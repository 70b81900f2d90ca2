"""The ``Motion`` value: one character's grasping motion and everything needed to rebuild its
scene (which body, which object, which table), as every stage from the model on takes and
returns it.

    from pykin_grasp.motion import Motion
    motion = Motion.from_item(dataset[0])     # a dataset item (see ``data.format``)
    motion.save("walk.npz"); Motion.load("walk.npz")
    pose = motion.pose(body_model)            # body.Pose with leading dim (T,)
    later = motion.with_timing("p2", 0.004)   # frozen: stages return changed copies

Pose vectors X are [t (3), root 6D (6), body joints 6D (Jb×6), right-hand joints 6D (Jh×6)],
30 fps, metres, Z-up; see ``body.Pose``.
"""

from __future__ import annotations

import json
import os
import zipfile
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import MappingProxyType
from typing import Any, Mapping

import numpy as np
import torch

from pykin_grasp._files import atomic_write

__all__ = [
    "BodyRef",
    "ObjectRef",
    "Motion",
    "MOTION_FORMAT_VERSION",
    "OBJECT_SOURCES",
    "TABLE_ARRAY_SIZE",
    "table_from_array",
    "table_to_array",
]

# 2: the table array gained the furniture kind and sizes (10 values); version 1 files are read
# with their (6,) table as the solid block it was.
MOTION_FORMAT_VERSION = 2
_READABLE_MOTION_VERSIONS = (1, 2)
OBJECT_SOURCES = ("procedural", "grab", "file")
_MAGIC = "pykin-grasp motion"


def _array(value, name: str, shape: tuple[int | None, ...], dtype=np.float32) -> np.ndarray:
    """``value`` as a C-contiguous numpy array of ``shape`` (None = any size), or a clear error."""
    if isinstance(value, torch.Tensor):
        value = value.detach().cpu().numpy()
    array = np.asarray(value)
    if array.dtype.kind not in "fiu" or array.dtype == bool:
        raise TypeError(f"{name} must be a real-valued array, got dtype {array.dtype}")
    if array.ndim != len(shape) or any(n is not None and n != m for n, m in zip(shape, array.shape)):
        expected = "(" + ", ".join("?" if n is None else str(n) for n in shape) + (",)" if len(shape) == 1 else ")")
        raise ValueError(f"{name} must have shape {expected}, got {array.shape}")
    array = np.ascontiguousarray(array, dtype=dtype)
    if not np.isfinite(array).all():
        raise ValueError(f"{name} contains NaN or Inf")
    return array


def _tensor(value, name: str, shape: tuple[int | None, ...]) -> torch.Tensor:
    if isinstance(value, torch.Tensor):
        if not value.is_floating_point():
            raise TypeError(f"{name} must be a floating-point tensor, got {value.dtype}")
        value = value.detach()
        expected_ok = value.dim() == len(shape) and all(n is None or n == m for n, m in zip(shape, value.shape))
        if not expected_ok:
            expected = "(" + ", ".join("?" if n is None else str(n) for n in shape) + ")"
            raise ValueError(f"{name} must have shape {expected}, got {tuple(value.shape)}")
        if not torch.isfinite(value).all():
            raise ValueError(f"{name} contains NaN or Inf")
        return value
    return torch.from_numpy(_array(value, name, shape))


@dataclass(frozen=True, eq=False)
class BodyRef:
    """Which character a motion is for.

    backend: ``body.load`` name ("anny" or "smplx"). gender: "neutral", "male" or "female"
    (SMPL-X picks its model file by it; Anny's gender is a shape phenotype, so "neutral").
    shape: (S,) float32 shape parameters (Anny phenotypes or SMPL-X betas).
    model_path: the SMPL-X files the motion was made with, or None (Anny; or $PYKIN_GRASP_SMPLX_DIR).
    """

    backend: str
    shape: np.ndarray
    gender: str = "neutral"
    model_path: str | None = None

    def __post_init__(self):
        from pykin_grasp.body import BACKENDS

        if self.backend not in BACKENDS:
            raise ValueError(f"BodyRef.backend must be one of {BACKENDS}, got {self.backend!r}")
        if self.gender not in ("neutral", "male", "female"):
            raise ValueError(f"BodyRef.gender must be 'neutral', 'male' or 'female', got {self.gender!r}")
        object.__setattr__(self, "shape", _array(self.shape, "BodyRef.shape", (None,)))
        if self.model_path is not None:
            object.__setattr__(self, "model_path", os.fspath(self.model_path))

    def load(self, **options):
        """The ``body.BodyModel`` this ref names (``options``: dtype, device)."""
        from pykin_grasp import body

        if self.backend == "anny":
            return body.load("anny", **options)
        return body.load(self.backend, self.model_path, gender=self.gender, **options)

    def shape_tensor(self, dtype=torch.float32) -> torch.Tensor:
        """(S,) the shape as a tensor."""
        return torch.from_numpy(self.shape.copy()).to(dtype)

    def __eq__(self, other) -> bool:
        return (
            isinstance(other, BodyRef)
            and (self.backend, self.gender, self.model_path) == (other.backend, other.gender, other.model_path)
            and np.array_equal(self.shape, other.shape)
        )


@dataclass(frozen=True, eq=False)
class ObjectRef:
    """Which object a motion grasps, and where it is.

    name: the object's name (a library name for ``procedural``).
    source: "procedural" (the library, rebuilt by ``objects.load(name, seed)``), "grab" (a GRAB
        object mesh file) or "file" (any mesh file).
    seed: the library variant seed (procedural), else the surface-sampling seed.
    mesh_path: the mesh file for "grab" / "file", else None.
    pose: (4, 4) float64 object-to-world transform (column vectors), metres.
    """

    name: str
    source: str = "procedural"
    seed: int = 0
    mesh_path: str | None = None
    pose: np.ndarray = field(default_factory=lambda: np.eye(4))

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise TypeError(f"ObjectRef.name must be a non-empty str, got {self.name!r}")
        if self.source not in OBJECT_SOURCES:
            raise ValueError(f"ObjectRef.source must be one of {OBJECT_SOURCES}, got {self.source!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise TypeError(f"ObjectRef.seed must be an int >= 0, got {self.seed!r}")
        object.__setattr__(self, "seed", int(self.seed))
        if self.source != "procedural" and not self.mesh_path:
            raise ValueError(f"an ObjectRef of source {self.source!r} needs the mesh_path it was loaded from")
        if self.mesh_path is not None:
            object.__setattr__(self, "mesh_path", os.fspath(self.mesh_path))
        pose = _array(self.pose, "ObjectRef.pose", (4, 4), dtype=np.float64)
        if not np.allclose(pose[3], (0, 0, 0, 1)) or not np.allclose(pose[:3, :3] @ pose[:3, :3].T, np.eye(3), atol=1e-4):
            raise ValueError("ObjectRef.pose must be a rigid (4, 4) transform with last row (0, 0, 0, 1)")
        object.__setattr__(self, "pose", pose)

    def load(self, objects_dir: str | os.PathLike | None = None):
        """The ``objects.GraspObject`` in its own frame.

        ``objects_dir``: a folder to look for the mesh file in (by file name) when ``mesh_path``
        is relative or has moved (``evaluate --objects DIR``).
        """
        from pykin_grasp import objects

        if self.source == "procedural":
            return objects.load(self.name, seed=self.seed)
        path = Path(self.mesh_path)
        if objects_dir is not None:
            candidate = Path(objects_dir) / path.name
            if candidate.exists() or not path.exists():
                path = candidate
        if not path.exists():
            raise ValueError(
                f"the mesh of object {self.name!r} ({self.source}) is not at {path}; pass the folder that holds "
                f"{Path(self.mesh_path).name} as objects_dir (CLI: --objects DIR)"
            )
        return objects.load(path, seed=self.seed)

    def key(self) -> tuple:
        """What identifies the mesh (not its placement): equal keys load the same object."""
        return (self.source, self.name, self.seed, self.mesh_path)

    def __eq__(self, other) -> bool:
        return isinstance(other, ObjectRef) and self.key() == other.key() and np.allclose(self.pose, other.pose)


TABLE_ARRAY_SIZE = 10  # (height, size_x, size_y, center_x, center_y, yaw, kind, top, leg width, leg inset)
TABLE_ARRAY_FIELDS = "(height, size_x, size_y, center_x, center_y, yaw, kind, top_thickness, leg_width, leg_inset)"


def table_to_array(table, dtype=np.float32) -> np.ndarray:
    """(10,) ``TABLE_ARRAY_FIELDS`` of an ``objects.Table`` (kind as its index in
    ``objects.FURNITURE_KINDS``), all NaN for None."""
    if table is None:
        return np.full(TABLE_ARRAY_SIZE, np.nan, dtype=dtype)
    return np.array(
        [table.height, *table.size, *table.center, table.yaw, table.kind_code, table.top_thickness, table.leg_width, table.leg_inset],
        dtype=dtype,
    )


def table_from_array(values) -> Any:
    """The ``objects.Table`` of a (10,) array as :func:`table_to_array` writes it (None if all NaN).

    A (6,) array (height, size_x, size_y, center_x, center_y, yaw), as files before the furniture
    kinds stored it, is read as the block it described then: a "counter" (solid to the ground).
    """
    from pykin_grasp.objects import FURNITURE_KINDS, Table

    values = np.asarray(values.detach().cpu().numpy() if isinstance(values, torch.Tensor) else values, dtype=np.float64)
    if values.shape not in ((TABLE_ARRAY_SIZE,), (6,)):
        raise ValueError(f"a table array must have shape ({TABLE_ARRAY_SIZE},) = {TABLE_ARRAY_FIELDS}, got {values.shape}")
    if np.isnan(values).all():
        return None
    if not np.isfinite(values).all():
        raise ValueError(f"a table array must be all finite or all NaN (no table), got {values}")
    placement = dict(height=float(values[0]), size=(float(values[1]), float(values[2])), center=(float(values[3]), float(values[4])), yaw=float(values[5]))
    if values.shape == (6,):
        return Table(kind="counter", **placement)
    code = int(round(values[6]))
    if code != values[6] or not 0 <= code < len(FURNITURE_KINDS):
        raise ValueError(f"a table array's kind must be an index into {FURNITURE_KINDS}, got {values[6]}")
    return Table(
        kind=FURNITURE_KINDS[code], top_thickness=float(values[7]), leg_width=float(values[8]), leg_inset=float(values[9]), **placement
    )


def _scalar(value) -> Any:
    if isinstance(value, torch.Tensor):
        value = value.item()
    if isinstance(value, np.ndarray):
        value = value.item()
    if isinstance(value, np.generic):
        value = value.item()
    return value


@dataclass(frozen=True, eq=False)
class Motion:
    """One grasping motion.

    Attributes:
        X: (T, D) float32 pose vectors (T >= 2).
        joints: (T, J, 3) float32 joint positions (body + right hand + fingertips), metres.
        body: the character (:class:`BodyRef`).
        contacts: (T, 2) float32 foot contacts (left, right): labels or planted
            probabilities in [0, 1], or None when unknown.
        target_X: (D,) the target pose the motion was asked to reach (default ``X[-1]``).
        object: the grasped object and its placement (:class:`ObjectRef`), or None.
        table: the ``objects.Table`` under it, or None.
        fps: frames per second.
        timings: stage name -> wall seconds spent making this motion (filled by each stage).
        info: free JSON-able metadata (the method, the sequence's seed and split, ...).
    """

    X: torch.Tensor
    joints: torch.Tensor
    body: BodyRef
    contacts: torch.Tensor | None = None
    target_X: torch.Tensor | None = None
    object: ObjectRef | None = None
    table: Any = None
    fps: float = 30.0
    timings: Mapping[str, float] = field(default_factory=dict)
    info: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        X = _tensor(self.X, "Motion.X", (None, None)).float()
        if X.shape[0] < 2:
            raise ValueError(f"Motion.X must have at least 2 frames, got shape {tuple(X.shape)}")
        T, D = X.shape
        joints = _tensor(self.joints, "Motion.joints", (T, None, 3)).float()
        contacts = None if self.contacts is None else _tensor(self.contacts, "Motion.contacts", (T, 2)).float()
        if contacts is not None and ((contacts < 0) | (contacts > 1)).any():
            raise ValueError("Motion.contacts must lie in [0, 1] (labels or probabilities)")
        target = X[-1].clone() if self.target_X is None else _tensor(self.target_X, "Motion.target_X", (D,)).float()
        if not isinstance(self.body, BodyRef):
            raise TypeError(f"Motion.body must be a BodyRef, got {type(self.body).__name__}")
        if self.object is not None and not isinstance(self.object, ObjectRef):
            raise TypeError(f"Motion.object must be an ObjectRef or None, got {type(self.object).__name__}")
        if self.table is not None:
            from pykin_grasp.objects import Table

            if not isinstance(self.table, Table):
                raise TypeError(f"Motion.table must be an objects.Table or None, got {type(self.table).__name__}")
        if not (isinstance(self.fps, (int, float)) and np.isfinite(self.fps) and self.fps > 0):
            raise ValueError(f"Motion.fps must be a positive number, got {self.fps!r}")
        timings = {}
        for stage, seconds in dict(self.timings).items():
            if not isinstance(stage, str) or not np.isfinite(float(seconds)) or float(seconds) < 0:
                raise ValueError(f"Motion.timings must map stage names to seconds >= 0, got {stage!r}: {seconds!r}")
            timings[stage] = float(seconds)
        for name, value in (("X", X), ("joints", joints), ("contacts", contacts), ("target_X", target)):
            object.__setattr__(self, name, value)
        object.__setattr__(self, "fps", float(self.fps))
        object.__setattr__(self, "timings", MappingProxyType(timings))
        object.__setattr__(self, "info", MappingProxyType(dict(self.info)))

    # ---- shape ---------------------------------------------------------------------------

    @property
    def length(self) -> int:
        """T, the number of frames."""
        return int(self.X.shape[0])

    @property
    def duration(self) -> float:
        """Seconds from the first frame to the last."""
        return (self.length - 1) / self.fps

    def __len__(self) -> int:
        return self.length

    # ---- derived values ------------------------------------------------------------------

    def pose(self, body_model=None):
        """The motion as a ``body.Pose`` with leading dim (T,); ``body_model`` defaults to
        ``self.body.load()``."""
        from pykin_grasp.body import Pose

        bm = self.body.load() if body_model is None else body_model
        return Pose.from_vector(self.X.to(bm.dtype), bm)

    def replace(self, **changes) -> "Motion":
        """A copy with some fields changed (validated again), e.g. ``motion.replace(X=new_X, joints=new_joints)``."""
        return replace(self, **changes)

    def with_timing(self, stage: str, seconds: float) -> "Motion":
        """A copy whose timings also hold ``stage`` (added to any earlier time of that stage)."""
        timings = dict(self.timings)
        timings[stage] = timings.get(stage, 0.0) + float(seconds)
        return replace(self, timings=timings)

    @property
    def total_time(self) -> float:
        """Seconds of every stage together."""
        return float(sum(self.timings.values()))

    # ---- the dataset format --------------------------------------------------------------

    @classmethod
    def from_item(cls, item: Mapping[str, Any], fps: float = 30.0) -> "Motion":
        """The motion of a dataset item (the keys of ``data.format``)."""
        missing = [k for k in ("X", "joints", "shape", "body_backend", "object_name", "object_pose", "table") if k not in item]
        if missing:
            raise ValueError(f"a dataset item needs {missing} to become a Motion (see pykin_grasp.data.format)")
        source = str(_scalar(item.get("object_source", "procedural")))
        mesh = _scalar(item.get("object_mesh", "")) or None
        length = int(_scalar(item.get("length", len(item["X"]))))
        X = item["X"][:length]
        contacts = item.get("contacts")
        return cls(
            X=X,
            joints=item["joints"][:length],
            contacts=None if contacts is None else contacts[:length],
            target_X=item.get("target_X"),
            body=BodyRef(
                backend=str(_scalar(item["body_backend"])),
                gender=str(_scalar(item.get("body_gender", "neutral"))),
                shape=item["shape"],
            ),
            object=ObjectRef(
                name=str(_scalar(item["object_name"])),
                source=source,
                seed=int(_scalar(item.get("object_seed", 0))),
                mesh_path=mesh,
                pose=_array(item["object_pose"], "object_pose", (4, 4), dtype=np.float64),
            ),
            table=table_from_array(item["table"]),
            fps=fps,
            info={key: _scalar(item[key]) for key in ("seed", "split") if key in item},
        )

    def to_item(self, bone_lengths=None, *, seed: int | None = None, split: str | None = None) -> dict[str, Any]:
        """This motion as a dataset item (numpy arrays; see ``data.format``).

        ``bone_lengths``: (K,) the character's skeleton code, default computed by the body model.
        ``seed`` / ``split``: default ``info["seed"]`` / ``info["split"]`` (else 0 / "train").
        """
        if bone_lengths is None:
            with torch.no_grad():
                bone_lengths = self.body.load().bone_lengths(self.body.shape_tensor())[0]
        if self.object is None:
            raise ValueError("a dataset item needs the grasped object: this Motion has object=None")
        return {
            "X": self.X.numpy().copy(),
            "joints": self.joints.numpy().copy(),
            "contacts": (torch.zeros(self.length, 2) if self.contacts is None else self.contacts).numpy().copy(),
            "bone_lengths": _array(bone_lengths, "bone_lengths", (None,)),
            "shape": self.body.shape.copy(),
            "body_backend": self.body.backend,
            "body_gender": self.body.gender,
            "object_name": self.object.name,
            "object_source": self.object.source,
            "object_seed": self.object.seed,
            "object_mesh": self.object.mesh_path or "",
            "object_pose": self.object.pose.astype(np.float32),
            "table": table_to_array(self.table),
            "target_X": self.target_X.numpy().copy(),
            "seed": int(self.info.get("seed", 0)) if seed is None else int(seed),
            "length": self.length,
            "split": str(self.info.get("split", "train")) if split is None else split,
        }

    # ---- files ---------------------------------------------------------------------------

    def save(self, path: str | os.PathLike) -> Path:
        """Write the motion to one ``.npz`` (atomically: a temporary file, then one rename).

        Returns the path written (``.npz`` is appended when missing).
        """
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_name(path.name + ".npz")
        meta = {
            "magic": _MAGIC,
            "version": MOTION_FORMAT_VERSION,
            "fps": self.fps,
            "body": {"backend": self.body.backend, "gender": self.body.gender, "model_path": self.body.model_path},
            "object": None
            if self.object is None
            else {"name": self.object.name, "source": self.object.source, "seed": self.object.seed, "mesh_path": self.object.mesh_path},
            "timings": dict(self.timings),
            "info": dict(self.info),
        }
        arrays = {
            "meta": np.array(json.dumps(meta)),
            "X": self.X.numpy(),
            "joints": self.joints.numpy(),
            "target_X": self.target_X.numpy(),
            "shape": self.body.shape,
            "table": table_to_array(self.table, np.float64),
        }
        if self.contacts is not None:
            arrays["contacts"] = self.contacts.numpy()
        if self.object is not None:
            arrays["object_pose"] = self.object.pose
        def write(temporary: str) -> None:
            with open(temporary, "wb") as stream:
                np.savez(stream, **arrays)

        atomic_write(path, write)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> "Motion":
        """Read a motion written by :meth:`save`; a foreign, corrupt, hostile or newer file is a
        ValueError naming what was expected.

        Only the known arrays are read, each after its header (dtype, shape, size) was checked
        against the layout of the recorded body (``MOTION_LAYOUT``) and against the file's own
        size, so a file never makes the reader allocate much more than it holds; other entries
        are ignored unread. ``meta`` is bounded in size and nesting (``MAX_META_BYTES``,
        ``MAX_META_DEPTH``).
        """
        path = Path(path)
        if not path.is_file():
            raise ValueError(f"no motion file at {path}")
        try:
            with zipfile.ZipFile(path) as archive:
                meta = _read_meta(archive, path)
                body_meta = meta["body"]
                layout = _layout_of(body_meta, path)
                arrays = _read_arrays(archive, path, layout, os.path.getsize(path))
        except (OSError, zipfile.BadZipFile, EOFError) as error:
            raise ValueError(f"{path} is not a readable .npz motion file: {error}") from error
        try:
            object_meta = meta["object"]
            obj = None
            if object_meta is not None:
                if not isinstance(object_meta, dict):
                    raise ValueError(f"meta 'object' must be an object or null, got {type(object_meta).__name__}")
                if "object_pose" not in arrays:
                    raise KeyError("object_pose")
                obj = ObjectRef(pose=arrays["object_pose"], **object_meta)
            return cls(
                X=arrays["X"],
                joints=arrays["joints"],
                contacts=arrays.get("contacts"),
                target_X=arrays["target_X"],
                body=BodyRef(shape=arrays["shape"], **body_meta),
                object=obj,
                table=table_from_array(arrays["table"]),
                fps=meta["fps"],
                timings=meta.get("timings", {}),
                info=meta.get("info", {}),
            )
        except KeyError as error:
            raise ValueError(f"{path}: the motion file lacks {error.args[0]!r}") from error
        except (TypeError, ValueError) as error:
            raise ValueError(f"{path}: invalid motion data: {error}") from error


# ---- reading motion files defensively ---------------------------------------------------------

# The pose layout every body model of the project shares (``body.ROLES``): X is
# [t (3), root 6D (6), 21 body joints 6D, 15 right-hand joints 6D] = 225 numbers, joints are the
# 42 role joints; the shape is Anny's 6 phenotypes or SMPL-X's 10 betas.
POSE_DIM = 225
JOINT_COUNT = 42
SHAPE_SIZES = {"anny": 6, "smplx": 10}
MAX_FRAMES = 100_000  # an hour at 30 fps: far past any motion the project makes
MAX_META_BYTES = 1 << 20
MAX_META_DEPTH = 32
MAX_FPS = 1000.0
_FLOATS = ("f4", "f8")


def _read_meta(archive: zipfile.ZipFile, path: Path) -> dict:
    """The ``meta`` entry's JSON, checked: bounded size and depth, the magic, a readable version."""
    header = _array_header(archive, "meta", path)
    if header is None:
        raise ValueError(f"{path} is not a pykin-grasp motion (no readable 'meta' entry)")
    shape, dtype = header
    if shape != () or dtype.kind != "U" or dtype.itemsize > 4 * MAX_META_BYTES:
        raise ValueError(f"{path}: 'meta' must be one JSON string of at most {MAX_META_BYTES} bytes, got dtype {dtype} shape {shape}")
    text = str(_read_array(archive, "meta"))
    if len(text) > MAX_META_BYTES:
        raise ValueError(f"{path}: 'meta' is {len(text)} characters, more than the {MAX_META_BYTES} a motion's meta may hold")
    depth = _json_depth(text)
    if depth > MAX_META_DEPTH:
        raise ValueError(f"{path}: 'meta' nests {depth} levels deep; a motion's meta nests at most {MAX_META_DEPTH}")
    try:
        meta = json.loads(text)
    except json.JSONDecodeError as error:
        raise ValueError(f"{path} is not a pykin-grasp motion (its 'meta' is not JSON: {error})") from error
    if not isinstance(meta, dict) or meta.get("magic") != _MAGIC:
        raise ValueError(f"{path} is not a pykin-grasp motion file")
    version = meta.get("version")
    if isinstance(version, bool) or not isinstance(version, int) or version not in _READABLE_MOTION_VERSIONS:
        raise ValueError(f"{path} has motion format version {version!r}; this pykin-grasp reads versions {_READABLE_MOTION_VERSIONS}")
    for key, kind in (("body", dict), ("timings", dict), ("info", dict)):
        if key in meta and not isinstance(meta[key], kind):
            raise ValueError(f"{path}: meta '{key}' must be a JSON object, got {type(meta[key]).__name__}")
    fps = meta.get("fps")
    if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not (0 < fps <= MAX_FPS):
        raise ValueError(f"{path}: meta 'fps' must be a number in (0, {MAX_FPS:g}], got {fps!r}")
    if "body" not in meta:
        raise ValueError(f"{path}: the motion file lacks 'body'")
    return meta


def _json_depth(text: str) -> int:
    """The deepest nesting of ``[`` / ``{`` in JSON ``text``, strings skipped (no recursion, so
    a hostile file cannot exhaust the stack of the parser that would measure it)."""
    depth = deepest = 0
    in_string = escaped = False
    for char in text:
        if in_string:
            if escaped:
                escaped = False
            elif char == "\\":
                escaped = True
            elif char == '"':
                in_string = False
        elif char == '"':
            in_string = True
        elif char in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif char in "]}":
            depth -= 1
    return deepest


def _layout_of(body_meta, path: Path) -> dict[str, tuple[tuple[str, ...], list[tuple]]]:
    """Per known array: (allowed dtypes, allowed shapes with None for T) for the recorded body."""
    if not isinstance(body_meta, dict):
        raise ValueError(f"{path}: meta 'body' must be a JSON object, got {type(body_meta).__name__}")
    backend = body_meta.get("backend")
    if backend not in SHAPE_SIZES:
        raise ValueError(f"{path}: meta body 'backend' must be one of {tuple(SHAPE_SIZES)}, got {backend!r}")
    return {
        "X": (("f4",), [(None, POSE_DIM)]),
        "joints": (("f4",), [(None, JOINT_COUNT, 3)]),
        "contacts": (("f4",), [(None, 2)]),
        "target_X": (("f4",), [(POSE_DIM,)]),
        "shape": (("f4",), [(SHAPE_SIZES[backend],)]),
        "table": (_FLOATS, [(TABLE_ARRAY_SIZE,), (6,)]),  # (6,): version 1's block table
        "object_pose": (_FLOATS, [(4, 4)]),
    }


def _array_header(archive: zipfile.ZipFile, key: str, path: Path):
    """(shape, dtype) of the ``key`` array of an npz from its header alone, or None if absent."""
    try:
        member = archive.getinfo(f"{key}.npy")
    except KeyError:
        return None
    with archive.open(member) as stream:
        try:
            version = np.lib.format.read_magic(stream)
            if version == (1, 0):
                shape, _, dtype = np.lib.format.read_array_header_1_0(stream)
            elif version == (2, 0):
                shape, _, dtype = np.lib.format.read_array_header_2_0(stream)
            else:
                raise ValueError(f"npy format version {version}")
        except ValueError as error:
            raise ValueError(f"{path}: the '{key}' entry is not a readable array: {error}") from error
    if dtype.hasobject:
        raise ValueError(f"{path}: '{key}' holds Python objects; motion files hold numbers and text only")
    return tuple(shape), dtype


def _read_array(archive: zipfile.ZipFile, key: str) -> np.ndarray:
    with archive.open(f"{key}.npy") as stream:
        return np.lib.format.read_array(stream, allow_pickle=False)


def _read_arrays(archive: zipfile.ZipFile, path: Path, layout: dict, file_size: int) -> dict[str, np.ndarray]:
    """The arrays of ``layout`` that the file has, each header checked before it is read."""
    headers = {}
    frames = None
    for key, (dtypes, shapes) in layout.items():
        header = _array_header(archive, key, path)
        if header is None:
            continue
        found, dtype = header
        if dtype.kind + str(dtype.itemsize) not in dtypes:
            raise ValueError(f"{path}: '{key}' must be {' or '.join('float' + str(8 * int(d[1])) for d in dtypes)}, got {dtype}")
        if not any(len(found) == len(s) and all(n is None or n == m for n, m in zip(s, found)) for s in shapes):
            expected = " or ".join("(" + ", ".join("T" if n is None else str(n) for n in s) + (",)" if len(s) == 1 else ")") for s in shapes)
            raise ValueError(f"{path}: '{key}' must have shape {expected} for this body, got {found}")
        if shapes[0][0] is None:
            if frames is None:
                frames = found[0]
            if found[0] != frames:
                raise ValueError(f"{path}: '{key}' has {found[0]} frames, 'X' {frames}")
            if not 2 <= found[0] <= MAX_FRAMES:
                raise ValueError(f"{path}: a motion has 2 to {MAX_FRAMES} frames, '{key}' has {found[0]}")
        headers[key] = int(np.prod(found, dtype=np.int64)) * dtype.itemsize
    # npz entries are stored, not compressed, by Motion.save: what they hold cannot exceed the
    # file (8x leaves room for a compressed copy of real motion data, which compresses 2-3x).
    if sum(headers.values()) > 8 * file_size + (1 << 16):
        raise ValueError(f"{path}: its arrays would take {sum(headers.values())} bytes, far more than the file's {file_size}")
    for key in ("X", "joints", "target_X", "shape", "table"):
        if key not in headers:
            raise ValueError(f"{path}: the motion file lacks {key!r}")
    return {key: _read_array(archive, key) for key in headers}
