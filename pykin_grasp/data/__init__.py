"""Grasp-motion data: the sequence format, shards on disk, the dataset, splits, and the sources
that make sequences (the procedural generator, the GRAB loader).

    from pykin_grasp import data
    train = data.GraspMotionDataset("out/dataset", "train")
    loader = torch.utils.data.DataLoader(train, batch_size=32, collate_fn=data.collate_sequences)

Names load on first use (PEP 562), so that importing the package (e.g. for the CLI's
``--help``) does not import torch.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "GraspMotionDataset": "dataset",
    "collate_sequences": "dataset",
    "FPS": "format",
    "SEQUENCE_KEYS": "format",
    "SPLITS": "format",
    "SequenceDims": "format",
    "check_sequence": "format",
    "GRAB_SPLIT": "splits",
    "GRAB_TEST_OBJECTS": "splits",
    "GRAB_VAL_OBJECTS": "splits",
    "SplitRule": "splits",
    "seed_uniform": "splits",
    "BODY_BACKENDS": "format",
    "OBJECT_SOURCES": "format",
    "FORMAT_VERSION": "storage",
    "DatasetIndex": "storage",
    "SequenceSource": "storage",
    "ShardInfo": "storage",
    "build_dataset": "storage",
    "load_index": "storage",
    "read_shard_info": "storage",
    "sequence_seed": "storage",
    "write_dataset": "storage",
    "write_index": "storage",
    "write_shard": "storage",
    "ProceduralSettings": "procedural",
    "ProceduralSource": "procedural",
    "GrabLoader": "grab",
    "convert_grab": "grab",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'pykin_grasp.data' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return __all__
