"""Checkpoints of the in-betweening network: ``safetensors`` weights with JSON metadata.

A checkpoint is one ``.safetensors`` file: the network's tensors (weights and normalisation
buffers) and, under the metadata key ``pykin_grasp``, a JSON object with the magic string, the
checkpoint format version, the model config, the body model it was trained for (backend, joint
names, D / J / K / S dims), the package and dataset format versions and the training record (the
exact train and make-dataset commands, the seed, the data index hash, the step). Files are
written atomically (a temporary file in the same folder, then ``os.replace``). Loading checks all
of it and never unpickles anything.

The training state beside it (``train_state.safetensors``: Adam's moments, the step, the RNG
state) uses the same format, so ``--resume`` continues exactly.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import torch

from pykin_grasp._files import atomic_write

__all__ = [
    "CHECKPOINT_FORMAT_VERSION",
    "CheckpointError",
    "Checkpoint",
    "BodySignature",
    "save_tensors",
    "read_tensors",
    "save_checkpoint",
    "load_checkpoint",
    "index_hash",
    "tensors_digest",
]

CHECKPOINT_FORMAT_VERSION = 1
_MAGIC = "pykin-grasp in-betweener"
_STATE_MAGIC = "pykin-grasp training state"
_KEY = "pykin_grasp"


class CheckpointError(ValueError):
    """A checkpoint that cannot be used: missing, corrupt, or made for another body model / dims."""


@dataclass(frozen=True)
class BodySignature:
    """What a checkpoint's body model must match.

    backend: "anny" / "smplx"; joint_names: the J joint names in order; pose_dim: D;
    num_joints: J; num_bones: K; shape_dim: S; body_counts: (Jb, Jh).
    """

    backend: str
    joint_names: tuple[str, ...]
    pose_dim: int
    num_joints: int
    num_bones: int
    shape_dim: int
    body_counts: tuple[int, int]

    @classmethod
    def of(cls, body_model) -> "BodySignature":
        Jb, Jh = len(body_model.body_joints) - 1, len(body_model.hand_joints)
        J = len(body_model.joint_names)
        return cls(
            backend=body_model.backend,
            joint_names=tuple(body_model.joint_names),
            pose_dim=9 + 6 * (Jb + Jh),
            num_joints=J,
            num_bones=J - 1,
            shape_dim=int(body_model.shape_size),
            body_counts=(Jb, Jh),
        )

    def to_json(self) -> dict[str, Any]:
        return {
            "backend": self.backend,
            "joint_names": list(self.joint_names),
            "pose_dim": self.pose_dim,
            "num_joints": self.num_joints,
            "num_bones": self.num_bones,
            "shape_dim": self.shape_dim,
            "body_counts": list(self.body_counts),
        }

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> "BodySignature":
        for name in ("pose_dim", "num_joints", "num_bones", "shape_dim"):
            value = data.get(name) if isinstance(data, Mapping) else None
            if isinstance(value, bool) or not isinstance(value, int) or not 0 < value <= 100_000:
                raise CheckpointError(f"the checkpoint's body record needs {name} as an int in [1, 100000], got {value!r}")
        try:
            return cls(
                backend=str(data["backend"]),
                joint_names=tuple(str(name) for name in data["joint_names"]),
                pose_dim=int(data["pose_dim"]),
                num_joints=int(data["num_joints"]),
                num_bones=int(data["num_bones"]),
                shape_dim=int(data["shape_dim"]),
                body_counts=(int(data["body_counts"][0]), int(data["body_counts"][1])),
            )
        except (KeyError, TypeError, ValueError, IndexError) as error:
            raise CheckpointError(f"the checkpoint's body record is incomplete ({error!r}): {dict(data)!r}") from error

    def mismatch(self, other: "BodySignature") -> str | None:
        """A sentence naming the first difference from ``other``, or None when they match."""
        if self.backend != other.backend:
            return f"it was trained for the {self.backend!r} body model, not {other.backend!r}"
        for name in ("pose_dim", "num_joints", "num_bones", "shape_dim", "body_counts"):
            if getattr(self, name) != getattr(other, name):
                return f"its {name} is {getattr(self, name)}, the body model's is {getattr(other, name)}"
        if self.joint_names != other.joint_names:
            first = next(i for i, (a, b) in enumerate(zip(self.joint_names, other.joint_names)) if a != b)
            return f"its joint {first} is {self.joint_names[first]!r}, the body model's is {other.joint_names[first]!r}"
        return None


@dataclass(frozen=True)
class Checkpoint:
    """A loaded checkpoint: ``tensors`` (name -> tensor) and its ``metadata`` (the JSON object)."""

    tensors: dict[str, torch.Tensor]
    metadata: dict[str, Any]

    @property
    def body(self) -> BodySignature:
        return BodySignature.from_json(self.metadata["body"])


def save_tensors(path: str | os.PathLike, tensors: Mapping[str, torch.Tensor], metadata: Mapping[str, Any], magic: str = _MAGIC) -> None:
    """Write ``tensors`` with JSON ``metadata`` to a safetensors file, atomically."""
    from safetensors.torch import save_file

    # safetensors refuses shared or non-contiguous storage: store independent copies.
    state = {name: tensor.detach().cpu().contiguous().clone() for name, tensor in tensors.items()}
    # safetensors has no checksum: the digest lets a load see flipped bytes in any tensor.
    record = {"magic": magic, "format_version": CHECKPOINT_FORMAT_VERSION, **metadata, "tensors_sha256": tensors_digest(state)}
    text = json.dumps(record, sort_keys=True)
    atomic_write(Path(path), lambda temporary: save_file(state, temporary, metadata={_KEY: text}))


def read_tensors(path: str | os.PathLike, magic: str = _MAGIC) -> Checkpoint:
    """Read a file written by :func:`save_tensors`, checking its magic and format version.

    Raises:
        CheckpointError: missing file, not a safetensors file, no or bad metadata, wrong kind.
    """
    from safetensors import SafetensorError, safe_open

    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"no checkpoint at {path}")
    try:
        with safe_open(str(path), framework="pt") as handle:
            metadata = handle.metadata() or {}
            if _KEY in metadata:
                _check_json_text(metadata[_KEY], path)
            tensors = {name: handle.get_tensor(name) for name in handle.keys()}
    except (SafetensorError, OSError, RuntimeError, ValueError, OverflowError) as error:
        if isinstance(error, CheckpointError):
            raise
        raise CheckpointError(f"{path} is not a readable safetensors checkpoint (corrupt or truncated?): {error}") from error
    if _KEY not in metadata:
        raise CheckpointError(f"{path} has no {_KEY!r} metadata: it was not written by pykin-grasp")
    try:
        record = json.loads(metadata[_KEY])
    except json.JSONDecodeError as error:
        raise CheckpointError(f"{path}: its metadata is not valid JSON ({error})") from error
    if not isinstance(record, dict) or record.get("magic") != magic:
        raise CheckpointError(f"{path} is not a {magic!r} file (its magic is {record.get('magic') if isinstance(record, dict) else None!r})")
    if record.get("format_version") != CHECKPOINT_FORMAT_VERSION:
        raise CheckpointError(
            f"{path} has checkpoint format version {record.get('format_version')!r}; this package reads version {CHECKPOINT_FORMAT_VERSION}"
        )
    recorded = record.get("tensors_sha256")
    if recorded is not None and recorded != tensors_digest(tensors):
        raise CheckpointError(f"{path}: its tensors do not match the digest recorded when it was saved (the file was changed or corrupted)")
    return Checkpoint(tensors=tensors, metadata=record)


# A checkpoint's metadata is a small JSON object: bounded before it is parsed, so that a forged
# one can neither exhaust memory nor the parser's stack.
MAX_METADATA_BYTES = 1 << 20
MAX_METADATA_DEPTH = 32
# No weight of a trained network is anywhere near this; a larger one is corruption or forgery.
MAX_WEIGHT = 1e4


def _check_json_text(text: str, path: Path) -> None:
    from pykin_grasp.motion.motion import _json_depth

    if len(text) > MAX_METADATA_BYTES:
        raise CheckpointError(f"{path}: its metadata is {len(text)} characters; a checkpoint's holds at most {MAX_METADATA_BYTES}")
    depth = _json_depth(text)
    if depth > MAX_METADATA_DEPTH:
        raise CheckpointError(f"{path}: its metadata nests {depth} levels deep; a checkpoint's nests at most {MAX_METADATA_DEPTH}")


def tensors_digest(tensors: Mapping[str, torch.Tensor]) -> str:
    """sha256 over the tensors' names, dtypes, shapes and bytes, in name order."""
    digest = hashlib.sha256()
    for name in sorted(tensors):
        tensor = tensors[name].detach().cpu().contiguous()
        digest.update(f"{name}|{tensor.dtype}|{tuple(tensor.shape)}|".encode())
        # (a 0-d tensor cannot be viewed as bytes; its 1-element reshape can)
        digest.update(tensor.reshape(-1).view(torch.uint8).numpy().tobytes() if tensor.numel() else b"")
    return digest.hexdigest()


def save_checkpoint(path: str | os.PathLike, state_dict: Mapping[str, torch.Tensor], *, config: Mapping[str, Any], body: BodySignature, training: Mapping[str, Any]) -> None:
    """Write a model checkpoint (see the module docstring)."""
    from pykin_grasp import __version__
    from pykin_grasp.data.storage import FORMAT_VERSION as DATA_FORMAT_VERSION

    save_tensors(
        path,
        state_dict,
        {
            "config": dict(config),
            "body": body.to_json(),
            "package_version": __version__,
            "data_format_version": DATA_FORMAT_VERSION,
            "training": dict(training),
        },
    )


def load_checkpoint(path: str | os.PathLike, body=None) -> Checkpoint:
    """Read and check a model checkpoint.

    Args:
        path: the ``.safetensors`` file.
        body: a ``BodySignature`` or body model it must match, or None (no body check).
    Raises:
        CheckpointError naming what is wrong: missing, corrupt, incomplete metadata, or made
        for another body model / other dims.
    """
    checkpoint = read_tensors(path)
    for key in ("config", "body", "package_version", "training"):
        if key not in checkpoint.metadata:
            raise CheckpointError(f"{path}: its metadata lacks {key!r}")
    for name, tensor in checkpoint.tensors.items():
        if tensor.is_floating_point() and tensor.numel():
            if not torch.isfinite(tensor).all():
                raise CheckpointError(f"{path}: tensor {name!r} holds NaN or Inf values")
            largest = float(tensor.abs().max())
            if largest > MAX_WEIGHT:
                raise CheckpointError(f"{path}: tensor {name!r} holds a value of {largest:.3g}; trained weights stay under {MAX_WEIGHT:g}")
    signature = checkpoint.body
    if body is not None:
        expected = body if isinstance(body, BodySignature) else BodySignature.of(body)
        problem = signature.mismatch(expected)
        if problem is not None:
            raise CheckpointError(f"{path} does not fit this body model: {problem}")
    return checkpoint


def index_hash(dataset_dir: str | os.PathLike) -> str:
    """sha256 of a dataset's ``index.json`` (its canonical JSON), naming the exact data trained on."""
    path = Path(dataset_dir) / "index.json"
    data = json.loads(path.read_text())
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()
