"""Grasp-motion data: the sequence format, shards on disk, the dataset, splits, and the sources
that make sequences (the procedural generator, the GRAB loader).

    from pykin_grasp import data
    train = data.GraspMotionDataset("out/dataset", "train")
    loader = torch.utils.data.DataLoader(train, batch_size=32, collate_fn=data.collate_sequences)
"""

from .dataset import GraspMotionDataset, collate_sequences
from .format import FPS, SEQUENCE_KEYS, SPLITS, SequenceDims, check_sequence
from .splits import GRAB_SPLIT, GRAB_TEST_OBJECTS, GRAB_VAL_OBJECTS, SplitRule, seed_uniform
from .storage import (
    DatasetIndex,
    SequenceSource,
    ShardInfo,
    build_dataset,
    load_index,
    read_shard_info,
    sequence_seed,
    write_dataset,
    write_index,
    write_shard,
)

__all__ = [
    "FPS",
    "GRAB_SPLIT",
    "GRAB_TEST_OBJECTS",
    "GRAB_VAL_OBJECTS",
    "SEQUENCE_KEYS",
    "SPLITS",
    "DatasetIndex",
    "GraspMotionDataset",
    "SequenceDims",
    "SequenceSource",
    "ShardInfo",
    "SplitRule",
    "build_dataset",
    "check_sequence",
    "collate_sequences",
    "load_index",
    "read_shard_info",
    "seed_uniform",
    "sequence_seed",
    "write_dataset",
    "write_index",
    "write_shard",
]
