"""Which split a sequence belongs to: by object first, then by seed.

Objects named in a held-out list never appear in train (so a test measures generalisation to
unseen shapes, as GOAL's GRAB split does); every other object's sequences are spread over the
splits by a hash of the sequence seed, so the split of a sequence never depends on how many
sequences were generated or how they were sharded.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# GOAL's object split of GRAB (Taheri et al. 2022); every other GRAB object is train.
GRAB_TEST_OBJECTS = ("mug", "camera", "binoculars", "apple", "toothpaste")
GRAB_VAL_OBJECTS = ("fryingpan", "toothbrush", "elephant", "hand")


@dataclass(frozen=True)
class SplitRule:
    """Held-out objects per split, and the share of the remaining objects' seeds in val/test.

    test_objects / val_objects: objects whose sequences all go to that split.
    val_fraction / test_fraction: of the sequences of the other objects, the share (by seed
        hash) that goes to val / test; the rest is train.
    """

    test_objects: tuple[str, ...] = ()
    val_objects: tuple[str, ...] = ()
    val_fraction: float = 0.0
    test_fraction: float = 0.0
    _held_out: dict[str, str] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        overlap = set(self.test_objects) & set(self.val_objects)
        if overlap:
            raise ValueError(f"objects cannot be held out for both val and test: {sorted(overlap)}")
        if not (0 <= self.val_fraction and 0 <= self.test_fraction and self.val_fraction + self.test_fraction <= 1):
            raise ValueError(
                f"val_fraction and test_fraction must be >= 0 and sum to <= 1, got {self.val_fraction}, {self.test_fraction}"
            )
        held_out = {name: "test" for name in self.test_objects} | {name: "val" for name in self.val_objects}
        object.__setattr__(self, "_held_out", held_out)

    def split_of(self, object_name: str, seed: int) -> str:
        """The split (one of ``"train"``, ``"val"``, ``"test"``) of a sequence of ``object_name``
        made from ``seed``."""
        if object_name in self._held_out:
            return self._held_out[object_name]
        u = seed_uniform(seed)
        if u < self.test_fraction:
            return "test"
        if u < self.test_fraction + self.val_fraction:
            return "val"
        return "train"

    def to_json(self) -> dict:
        return {
            "test_objects": list(self.test_objects),
            "val_objects": list(self.val_objects),
            "val_fraction": self.val_fraction,
            "test_fraction": self.test_fraction,
        }


def seed_uniform(seed: int) -> float:
    """A number in [0, 1) that depends only on ``seed`` (a hash, so neighbouring seeds scatter)."""
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    state = np.random.SeedSequence([int(seed), 0x5EED5]).generate_state(1, dtype=np.uint64)[0]
    return float(state >> np.uint64(11)) / float(1 << 53)


GRAB_SPLIT = SplitRule(test_objects=GRAB_TEST_OBJECTS, val_objects=GRAB_VAL_OBJECTS)
