"""The in-betweening transformer of paper III.A, its losses, checkpoints and training.

    from pykin_grasp import model
    inbetweener = model.load_default()                  # the shipped model (Anny), offline
    motion = inbetweener.generate(initial_X, target_X, k, 90)   # -> motion.Motion with contacts
    model.train(model.TrainSettings(data="out/dataset", out="runs/a"))   # or `pykin-grasp train`

Importing ``pykin_grasp.model.inbetweener`` (``load``, ``load_default``, ``InBetweener``, ``train``
do) registers the ``model`` motion method; the registry names it lazily. Names load on first use (PEP 562), so that the
CLI's ``--help`` does not import torch.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "CHECKPOINT_FORMAT_VERSION": "checkpoint",
    "BodySignature": "checkpoint",
    "Checkpoint": "checkpoint",
    "CheckpointError": "checkpoint",
    "load_checkpoint": "checkpoint",
    "save_checkpoint": "checkpoint",
    "CONFIG_NAMES": "config",
    "ModelConfig": "config",
    "BodyKinematics": "inbetweener",
    "InBetweener": "inbetweener",
    "InBetweenResult": "inbetweener",
    "default_checkpoint_path": "inbetweener",
    "load": "inbetweener",
    "load_default": "inbetweener",
    "model_method": "inbetweener",
    "LossCounts": "losses",
    "LossTerms": "losses",
    "fingers_in_wrist_frame": "losses",
    "loss_counts": "losses",
    "loss_terms": "losses",
    "pose_parts": "losses",
    "InBetweenTransformer": "network",
    "NaiveInBetween": "network",
    "NetworkOutput": "network",
    "naive_inbetween": "network",
    "SceneInputs": "scene",
    "TrainResult": "training",
    "TrainSettings": "training",
    "train": "training",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'pykin_grasp.model' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return __all__
