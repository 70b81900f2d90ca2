"""Reading a dataset back: ``GraspMotionDataset`` (lazy, memory-mapped) and the padding collate.

Only the small per-shard split labels are read when a dataset is opened; the arrays of a shard
are memory-mapped the first time one of its sequences is asked for, and an item copies just its
own frames. So a dataset of 100k sequences opens in a fraction of a second and does not need to
fit in RAM.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from .format import INT_KEYS, PER_FRAME_KEYS, PER_SEQUENCE_ARRAY_KEYS, SPLITS, STRING_KEYS, SequenceDims
from .storage import DatasetIndex, load_index

_ARRAY_FILES = PER_FRAME_KEYS + PER_SEQUENCE_ARRAY_KEYS + ("offsets",) + INT_KEYS + STRING_KEYS


class GraspMotionDataset(torch.utils.data.Dataset):
    """The sequences of one split of a dataset written by ``build_dataset`` / ``write_dataset``.

    Args:
        root: the dataset directory (holds ``index.json``).
        split: ``"train"``, ``"val"``, ``"test"``, or ``"all"``.

    Items are dicts (see ``data.format``): ``X`` (T, D), ``joints`` (T, J, 3), ``contacts`` (T, 2),
    ``bone_lengths`` (K,), ``shape`` (S,), ``object_pose`` (4, 4), ``table`` (10,), ``target_X`` (D,)
    as float32 tensors; ``seed``, ``length`` and ``object_seed`` as int64 0-d tensors; the
    scene as the model sees it (``model.scene.SceneInputs`` of ``table`` and ``object_pose``):
    ``scene_solids`` (5, 7) float32, ``scene_solid_mask`` (5,) bool, ``scene_object`` (3,)
    float32, ``scene_object_mask`` () bool;
    ``body_backend``, ``body_gender``, ``object_name``, ``object_source``, ``object_mesh`` and
    ``split`` as str. ``motion.Motion.from_item(item)`` makes a ``Motion`` of one; use
    ``collate_sequences`` to batch them.
    """

    def __init__(self, root: str | os.PathLike, split: str = "train") -> None:
        if split not in SPLITS + ("all",):
            raise ValueError(f"split must be one of {SPLITS + ('all',)}, got {split!r}")
        self.root = Path(root)
        self.split = split
        self.index: DatasetIndex = load_index(self.root)
        shard_ids, local_ids = [], []
        for shard_id, shard in enumerate(self.index.shards):
            labels = self._load(shard.name, "split", mmap=False)
            if labels.shape != (shard.num_sequences,):
                raise ValueError(f"{self.root / shard.name / 'split.npy'}: expected shape ({shard.num_sequences},), got {labels.shape}")
            chosen = np.arange(shard.num_sequences) if split == "all" else np.flatnonzero(labels == split)
            shard_ids.append(np.full(len(chosen), shard_id, dtype=np.int64))
            local_ids.append(chosen.astype(np.int64))
        self._shard_of = np.concatenate(shard_ids) if shard_ids else np.zeros(0, np.int64)
        self._local_of = np.concatenate(local_ids) if local_ids else np.zeros(0, np.int64)
        self._open: dict[int, dict[str, np.ndarray]] = {}

    @property
    def dims(self) -> SequenceDims | None:
        return self.index.dims

    def __len__(self) -> int:
        return len(self._shard_of)

    def _load(self, shard: str, key: str, mmap: bool) -> np.ndarray:
        path = self.root / shard / f"{key}.npy"
        try:
            return np.load(path, mmap_mode="r" if mmap else None, allow_pickle=False)
        except FileNotFoundError as error:
            raise ValueError(f"{path}: missing; the dataset at {self.root} is damaged (key {key!r})") from error
        except ValueError as error:
            raise ValueError(f"{path}: not a readable .npy file for key {key!r} ({error})") from error

    def _shard_arrays(self, shard_id: int) -> dict[str, np.ndarray]:
        arrays = self._open.get(shard_id)
        if arrays is None:
            name = self.index.shards[shard_id].name
            arrays = {key: self._load(name, key, mmap=True) for key in _ARRAY_FILES}
            self._open[shard_id] = arrays
        return arrays

    def __getitem__(self, i: int) -> dict[str, Any]:
        if not -len(self) <= i < len(self):
            raise IndexError(f"index {i} out of range for a dataset of {len(self)} sequences")
        shard_id, j = int(self._shard_of[i]), int(self._local_of[i])
        arrays = self._shard_arrays(shard_id)
        start, stop = int(arrays["offsets"][j]), int(arrays["offsets"][j + 1])
        # np.array copies out of the read-only memory map, so the tensors own writable memory.
        item: dict[str, Any] = {key: torch.from_numpy(np.array(arrays[key][start:stop])) for key in PER_FRAME_KEYS}
        item |= {key: torch.from_numpy(np.array(arrays[key][j])) for key in PER_SEQUENCE_ARRAY_KEYS}
        item |= {key: torch.tensor(int(arrays[key][j]), dtype=torch.int64) for key in INT_KEYS}
        item["length"] = torch.tensor(stop - start, dtype=torch.int64)
        item |= {key: str(arrays[key][j]) for key in STRING_KEYS}
        from pykin_grasp.model.scene import SceneInputs

        item |= SceneInputs.of(item["table"].numpy(), item["object_pose"].numpy()).as_item()
        return item

    def __getstate__(self) -> dict[str, Any]:
        # DataLoader workers re-open their own memory maps rather than pickling the arrays.
        state = self.__dict__.copy()
        state["_open"] = {}
        return state


def collate_sequences(items: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Batch variable-length sequences, padding at the end with zeros.

    Args:
        items: dataset items (``GraspMotionDataset.__getitem__``), at least one.

    Returns:
        dict with ``X`` (B, T, D), ``joints`` (B, T, J, 3), ``contacts`` (B, T, 2) padded to the
        longest T; ``mask`` (B, T) bool, True on real frames; ``length`` (B,) int64; the
        per-sequence arrays stacked to (B, ...) (``table`` (B, 10)), and the scene entries
        (``scene_*``) where the items have them; ``seed`` and ``object_seed``
        (B,) int64; ``body_backend``, ``body_gender``, ``object_name``, ``object_source``,
        ``object_mesh`` and ``split`` as lists of str.
    """
    if len(items) == 0:
        raise ValueError("collate_sequences needs at least one item")
    lengths = torch.tensor([int(item["X"].shape[0]) for item in items], dtype=torch.int64)
    longest = int(lengths.max())
    batch: dict[str, Any] = {}
    for key in PER_FRAME_KEYS:
        first = items[0][key]
        padded = first.new_zeros((len(items), longest) + tuple(first.shape[1:]))
        for b, item in enumerate(items):
            padded[b, : item[key].shape[0]] = item[key]
        batch[key] = padded
    batch["mask"] = torch.arange(longest)[None, :] < lengths[:, None]
    batch["length"] = lengths
    for key in PER_SEQUENCE_ARRAY_KEYS:
        batch[key] = torch.stack([item[key] for item in items])
    for key in INT_KEYS:
        if key != "length":
            batch[key] = torch.stack([torch.as_tensor(item[key], dtype=torch.int64) for item in items])
    for key in ("scene_solids", "scene_solid_mask", "scene_object", "scene_object_mask"):
        if all(key in item for item in items):
            batch[key] = torch.stack([torch.as_tensor(item[key]) for item in items])
    for key in STRING_KEYS:
        batch[key] = [str(item[key]) for item in items]
    return batch
