"""The format of one grasp-motion sequence, shared by the procedural generator, the GRAB loader,
the shard writer and the dataset.

A sequence is a plain dict (numpy arrays when written, torch tensors when read back):

=================  ==================  =====================================================
key                shape / type        meaning
=================  ==================  =====================================================
``X``              (T, D) float32      pose vector per frame: [t (3), root 6D (6), body joints
                                       (Jb×6), right-hand joints (Jh×6)] (see ``body.Pose``)
``joints``         (T, J, 3) float32   joint positions (body + right hand), metres, Z-up
``contacts``       (T, 2) float32      foot-contact labels (left, right), 1 = planted
``bone_lengths``   (K,) float32        the skeleton code k of the character, metres
``shape``          (S,) float32        the body model's shape parameters
``body_backend``   str                 the body model: ``"anny"`` or ``"smplx"``
``body_gender``    str                 ``"neutral"``, ``"male"`` or ``"female"`` (the SMPL-X file;
                                       Anny is ``"neutral"``)
``object_name``    str                 which object is grasped
``object_source``  str                 ``"procedural"`` (the object library), ``"grab"`` (a GRAB
                                       mesh) or ``"file"`` (any mesh file)
``object_seed``    int >= 0            the library variant seed (procedural), else the seed of
                                       the file's surface samples (``objects.load(path, seed)``)
``object_mesh``    str                 the mesh file (grab / file): absolute, or relative to the
                                       folder of the dataset's objects; ``""`` for procedural
``object_pose``    (4, 4) float32      object-to-world transform (column-vector convention) of
                                       the object in its ``objects.load`` frame
``table``          (10,) float32       the furniture: (height, size_x, size_y, center_x, center_y,
                                       yaw, kind, top_thickness, leg_width, leg_inset) in metres
                                       and radians, kind an index into ``objects.FURNITURE_KINDS``;
                                       all NaN if none (``motion.table_to_array`` / ``table_from_array``)
``target_X``       (D,) float32        the target grasp pose (``X[-1]`` in our data)
``seed``           int                 the seed the sequence was made from (drives the split)
``length``         int                 T, the number of frames (30 fps)
``split``          str                 ``"train"``, ``"val"`` or ``"test"``
=================  ==================  =====================================================

Every sequence starts in the canonical start frame (``docs/DESIGN.md``): the root above the origin
at heading ψ = 0, i.e. facing −Y. ``motion.Motion.from_item`` turns an item into a ``Motion``
(body ref, object ref, table).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Mapping

import numpy as np

FPS = 30
SPLITS = ("train", "val", "test")
PER_FRAME_KEYS = ("X", "joints", "contacts")
PER_SEQUENCE_ARRAY_KEYS = ("bone_lengths", "shape", "object_pose", "table", "target_X")
INT_KEYS = ("seed", "length", "object_seed")
STRING_KEYS = ("body_backend", "body_gender", "object_name", "object_source", "object_mesh", "split")
SCALAR_KEYS = INT_KEYS + STRING_KEYS
SEQUENCE_KEYS = PER_FRAME_KEYS + PER_SEQUENCE_ARRAY_KEYS + SCALAR_KEYS
TABLE_SIZE = 10  # motion.TABLE_ARRAY_SIZE: (height, size_x, size_y, center_x, center_y, yaw, kind, top, leg width, leg inset)
# The same names as body.BACKENDS and motion.OBJECT_SOURCES (tests check it); repeated here so
# that this module needs numpy only.
BODY_BACKENDS = ("anny", "smplx")
BODY_GENDERS = ("neutral", "male", "female")
OBJECT_SOURCES = ("procedural", "grab", "file")


@dataclass(frozen=True)
class SequenceDims:
    """The sizes every sequence of one dataset shares (they follow from the body model).

    pose_dim: D, the length of a pose vector X.
    num_joints: J, joint positions per frame.
    num_bones: K, the length of the bone-length code.
    shape_dim: S, the number of shape parameters.
    """

    pose_dim: int
    num_joints: int
    num_bones: int
    shape_dim: int

    @classmethod
    def of(cls, sequence: Mapping[str, Any]) -> "SequenceDims":
        return cls(
            pose_dim=int(np.shape(sequence["X"])[1]),
            num_joints=int(np.shape(sequence["joints"])[1]),
            num_bones=int(np.shape(sequence["bone_lengths"])[0]),
            shape_dim=int(np.shape(sequence["shape"])[0]),
        )

    def to_json(self) -> dict[str, int]:
        return asdict(self)

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> "SequenceDims":
        try:
            return cls(**{name: int(data[name]) for name in ("pose_dim", "num_joints", "num_bones", "shape_dim")})
        except (KeyError, TypeError, ValueError) as error:
            raise ValueError(f"dims must be a mapping with integer pose_dim, num_joints, num_bones, shape_dim; got {data!r}") from error


def _float_array(sequence: Mapping[str, Any], key: str, shape: tuple[int | None, ...], where: str) -> np.ndarray:
    value = sequence[key]
    if hasattr(value, "detach"):  # a torch tensor
        value = value.detach().cpu().numpy()
    array = np.asarray(value)
    if array.dtype.kind not in "fiu":
        raise TypeError(f"{where}: {key!r} must be a real-valued array, got dtype {array.dtype}")
    expected = "(" + ", ".join("?" if n is None else str(n) for n in shape) + (",)" if len(shape) == 1 else ")")
    if array.ndim != len(shape) or any(n is not None and n != m for n, m in zip(shape, array.shape)):
        raise ValueError(f"{where}: {key!r} must have shape {expected}, got {array.shape}")
    return np.ascontiguousarray(array, dtype=np.float32)


def _as_int(value: Any, key: str, where: str) -> int:
    if hasattr(value, "detach"):
        value = value.detach().cpu().numpy()
    array = np.asarray(value)
    if isinstance(value, bool) or array.ndim != 0 or array.dtype.kind not in "iu":
        raise TypeError(f"{where}: {key!r} must be an int, got {value!r}")
    return int(array)


def check_sequence(sequence: Mapping[str, Any], dims: SequenceDims | None = None, where: str = "sequence") -> dict[str, Any]:
    """Validate one sequence and return it normalised (C-contiguous float32 arrays, Python scalars).

    Args:
        sequence: a dict with the keys of this module's table.
        dims: the sizes the dataset expects; ``None`` takes them from this sequence.
        where: names the sequence in error messages (e.g. ``"sequence 12 of shard 3"``).

    Raises:
        ValueError / TypeError naming the key and what was expected.
    """
    if not isinstance(sequence, Mapping):
        raise TypeError(f"{where}: a sequence must be a dict, got {type(sequence).__name__}")
    missing = [key for key in SEQUENCE_KEYS if key not in sequence]
    if missing:
        raise ValueError(f"{where}: missing keys {missing}; a sequence needs {list(SEQUENCE_KEYS)}")
    D = J = K = S = None
    if dims is not None:
        D, J, K, S = dims.pose_dim, dims.num_joints, dims.num_bones, dims.shape_dim
    X = _float_array(sequence, "X", (None, D), where)
    T = X.shape[0]
    out: dict[str, Any] = {
        "X": X,
        "joints": _float_array(sequence, "joints", (T, J, 3), where),
        "contacts": _float_array(sequence, "contacts", (T, 2), where),
        "bone_lengths": _float_array(sequence, "bone_lengths", (K,), where),
        "shape": _float_array(sequence, "shape", (S,), where),
        "object_pose": _float_array(sequence, "object_pose", (4, 4), where),
        "table": _float_array(sequence, "table", (TABLE_SIZE,), where),
        "target_X": _float_array(sequence, "target_X", (X.shape[1],), where),
    }
    if T < 2:
        raise ValueError(f"{where}: 'X' must have at least 2 frames, got {T}")
    for key in ("X", "joints", "contacts", "bone_lengths", "shape", "object_pose", "target_X"):
        if not np.isfinite(out[key]).all():
            raise ValueError(f"{where}: {key!r} contains NaN or Inf")
    if ((out["contacts"] < 0) | (out["contacts"] > 1)).any():
        raise ValueError(f"{where}: 'contacts' must lie in [0, 1]")
    if (out["bone_lengths"] <= 0).any():
        raise ValueError(f"{where}: 'bone_lengths' must be positive")
    if not np.allclose(out["object_pose"][3], (0, 0, 0, 1)):
        raise ValueError(f"{where}: 'object_pose' must be a rigid (4, 4) transform with last row (0, 0, 0, 1)")
    table = out["table"]
    if not (np.isnan(table).all() or (np.isfinite(table).all() and (table[:3] > 0).all() and table[6] in (0, 1, 2))):
        raise ValueError(
            f"{where}: 'table' must be (height, size_x, size_y, center_x, center_y, yaw, kind, top_thickness, leg_width, "
            f"leg_inset) with positive height and sizes and kind 0, 1 or 2, or all NaN for no table; got {table}"
        )
    for key in INT_KEYS:
        out[key] = _as_int(sequence[key], key, where)
    for key in ("seed", "object_seed"):
        if out[key] < 0:
            raise ValueError(f"{where}: {key!r} must be >= 0, got {out[key]}")
    if out["length"] != T:
        raise ValueError(f"{where}: 'length' ({out['length']}) must equal the number of frames of 'X' ({T})")
    for key in STRING_KEYS:
        value = sequence[key]
        if not isinstance(value, str):
            raise TypeError(f"{where}: {key!r} must be a str, got {value!r}")
        out[key] = value
    choices = {"body_backend": BODY_BACKENDS, "body_gender": BODY_GENDERS, "object_source": OBJECT_SOURCES, "split": SPLITS}
    for key, allowed in choices.items():
        if out[key] not in allowed:
            raise ValueError(f"{where}: {key!r} must be one of {allowed}, got {out[key]!r}")
    if not out["object_name"]:
        raise TypeError(f"{where}: 'object_name' must be a non-empty str, got ''")
    if out["object_source"] == "procedural" and out["object_mesh"]:
        raise ValueError(f"{where}: 'object_mesh' must be '' for a procedural object (it is rebuilt from object_name and object_seed), got {out['object_mesh']!r}")
    if out["object_source"] != "procedural" and not out["object_mesh"]:
        raise ValueError(f"{where}: 'object_mesh' must name the mesh file of a {out['object_source']!r} object, got ''")
    return out
