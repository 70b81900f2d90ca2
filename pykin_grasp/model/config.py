"""The in-betweening network's and its training's settings, by name or from a JSON file.

    from pykin_grasp.model import ModelConfig
    config = ModelConfig.named("default")        # sized for a 2-core CPU
    config = ModelConfig.named("paper")          # 8 layers, 512 wide, 4 heads (paper III.A)
    config = ModelConfig.from_file("my.json")    # any field overridden
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any, Mapping

__all__ = ["ModelConfig", "CONFIG_NAMES"]

SKELETON_CONDITIONING = ("add", "token")
NAIVE_TIMINGS = ("linear", "smoothstep", "ramps")
SCENE_INPUTS = ("solids", "object")


# The largest sizes a config may ask for: far beyond any network of this kind (the paper's is
# 8 x 512), small enough that a forged checkpoint cannot make the loader allocate terabytes.
SIZE_LIMITS = {"layers": 64, "width": 4096, "heads": 64, "ffn": 16384, "max_length": 4096}


@dataclass(frozen=True)
class ModelConfig:
    """Network size and training settings (paper III.A, eqs. 1-7).

    Network:
        layers, width, heads, ffn: the transformer encoder (pre-LayerNorm) sizes.
        dropout: encoder dropout (0 keeps DDP and CPU runs bit-comparable).
        max_length: the longest T (frames) the model accepts; any T in [2, max_length] works
            because time enters only as the distances to the two given frames.
        skeleton: how the bone lengths k condition the frames: "add" (an embedding added to
            every frame) or "token" (one extra token every frame attends to).
        naive_timing: the timing of the naive in-between Z~ the network refines: "linear"
            (frame i at i / (T - 1) of the way, the paper's lerp/slerp) or "smoothstep" (the same
            lerp/slerp eased, s = 3u² - 2u³: it leaves and reaches the given poses at rest, as
            ``interp+smooth`` does) or "ramps" (at rest at both poses, the speed eased up and down
            over ``ramp_frames`` frames and constant between: the smoothstep's middle is 1.5
            times the linear speed, which the feet then slide at; ``network.frame_weights``).
        fade_frames: the network's change dX is eased in over this many frames after the first
            given frame and out over as many before the last (smoothstep of the distance to the
            nearer one; 0: not eased): the frames next to a given pose stay near the naive
            in-between, which with "smoothstep" timing is at rest at that pose.
        scene_inputs: which parts of the scene (in the frame of the given poses) the network
            sees, a subset of ``SCENE_INPUTS`` in that order: "solids" (the furniture's boxes,
            one token each) and "object" (the object's position, one token); () sees none.
    Loss weights (eqs. 1 and 7):
        w_translation, w_root, w_body, w_hand, w_contact: the L1 terms' weights.
        w_smooth, w_joints, w_fingers: omega_2, omega_3, omega_4 of eq. 7 (0 drops a term).
        w_feet: the foot term beyond the paper: the predicted feet's velocity (L1, m per frame)
            where the data's foot is in contact. w_foot_contact: the predicted contact
            probabilities times the predicted feet's speed (m per frame): contacts that agree
            with the feet. 0 drops either.
    Training:
        lr: Adam's learning rate; batch: sequences per step (over all processes);
        steps: optimiser steps; val_every / checkpoint_every: in steps; val_sequences: how many
        val sequences the validation generates; seed: drives the init and the data order.
    """

    layers: int = 3
    width: int = 128
    heads: int = 4
    ffn: int = 256
    dropout: float = 0.0
    max_length: int = 240
    skeleton: str = "add"
    naive_timing: str = "linear"
    fade_frames: int = 0
    ramp_frames: int = 20
    scene_inputs: tuple[str, ...] = ()
    w_translation: float = 1.0
    w_root: float = 1.0
    w_body: float = 1.0
    w_hand: float = 1.0
    w_contact: float = 1.0
    w_smooth: float = 1.0
    w_joints: float = 5.0
    w_fingers: float = 20.0
    w_feet: float = 0.0
    w_foot_contact: float = 0.0
    lr: float = 1e-4
    batch: int = 16
    steps: int = 5000
    val_every: int = 250
    checkpoint_every: int = 250
    val_sequences: int = 48
    seed: int = 0

    def __post_init__(self):
        for name in ("layers", "width", "heads", "ffn", "max_length", "batch", "steps", "val_every", "checkpoint_every", "val_sequences", "ramp_frames"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"ModelConfig.{name} must be an int >= 1, got {value!r}")
        for name, largest in SIZE_LIMITS.items():
            if getattr(self, name) > largest:
                raise ValueError(f"ModelConfig.{name} must be at most {largest}, got {getattr(self, name)} (no network of this kind is that large)")
        for field in fields(self):
            if (field.name.startswith("w_") or field.name in ("lr", "dropout")) and (
                isinstance(getattr(self, field.name), bool) or not isinstance(getattr(self, field.name), (int, float))
            ):
                raise TypeError(f"ModelConfig.{field.name} must be a number, got {getattr(self, field.name)!r}")
        if self.width % self.heads:
            raise ValueError(f"ModelConfig.width ({self.width}) must be divisible by heads ({self.heads})")
        if self.max_length < 2:
            raise ValueError(f"ModelConfig.max_length must be >= 2, got {self.max_length}")
        if self.skeleton not in SKELETON_CONDITIONING:
            raise ValueError(f"ModelConfig.skeleton must be one of {SKELETON_CONDITIONING}, got {self.skeleton!r}")
        if isinstance(self.fade_frames, bool) or not isinstance(self.fade_frames, int) or self.fade_frames < 0:
            raise ValueError(f"ModelConfig.fade_frames must be an int >= 0, got {self.fade_frames!r}")
        if self.naive_timing not in NAIVE_TIMINGS:
            raise ValueError(f"ModelConfig.naive_timing must be one of {NAIVE_TIMINGS}, got {self.naive_timing!r}")
        if isinstance(self.scene_inputs, str) or not isinstance(self.scene_inputs, (tuple, list)):
            raise TypeError(f"ModelConfig.scene_inputs must be a tuple of names from {SCENE_INPUTS}, got {self.scene_inputs!r}")
        scene = tuple(self.scene_inputs)
        if any(name not in SCENE_INPUTS for name in scene) or len(set(scene)) != len(scene):
            raise ValueError(f"ModelConfig.scene_inputs must name each of {SCENE_INPUTS} at most once, got {scene!r}")
        # one spelling per set (JSON gives a list), in SCENE_INPUTS order, so configs compare equal
        object.__setattr__(self, "scene_inputs", tuple(name for name in SCENE_INPUTS if name in scene))
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"ModelConfig.dropout must lie in [0, 1), got {self.dropout}")
        for field in fields(self):
            if field.name.startswith("w_") and not getattr(self, field.name) >= 0:
                raise ValueError(f"ModelConfig.{field.name} must be >= 0, got {getattr(self, field.name)}")
        if not self.lr > 0:
            raise ValueError(f"ModelConfig.lr must be > 0, got {self.lr}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"ModelConfig.seed must be an int >= 0, got {self.seed!r}")

    def to_json(self) -> dict[str, Any]:
        """The fields as JSON values (``scene_inputs`` a list, as JSON reads back)."""
        return {**asdict(self), "scene_inputs": list(self.scene_inputs)}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> "ModelConfig":
        if not isinstance(data, Mapping):
            raise TypeError(f"a model config must be a JSON object, got {type(data).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown model config keys {unknown}; known: {sorted(known)}")
        return cls(**dict(data))

    @classmethod
    def from_file(cls, path: str | os.PathLike) -> "ModelConfig":
        """A config from a JSON file; a ``"base"`` key names the config it overrides (default "default")."""
        try:
            data = json.loads(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as error:
            raise ValueError(f"cannot read the model config {path}: {error}") from error
        if not isinstance(data, dict):
            raise ValueError(f"the model config {path} must hold a JSON object")
        base = data.pop("base", "default")
        return cls.from_json({**cls.named(base).to_json(), **data})

    @classmethod
    def named(cls, name: str) -> "ModelConfig":
        """One of :data:`CONFIG_NAMES`."""
        if name not in _NAMED:
            raise ValueError(f"unknown model config {name!r}: expected one of {CONFIG_NAMES} or a JSON file")
        return _NAMED[name]

    @classmethod
    def resolve(cls, name_or_path: str | os.PathLike) -> "ModelConfig":
        """A named config, or the JSON file at that path."""
        text = os.fspath(name_or_path)
        if text in _NAMED:
            return _NAMED[text]
        if not Path(text).is_file():
            raise ValueError(f"--config must be one of {CONFIG_NAMES} or an existing JSON file, got {text!r}")
        return cls.from_file(text)


_NAMED = {
    # Chosen from step-time measurements on the 2-core CPU (README "Motion model"); the naive
    # in-between eased and the change faded next to the given poses (chosen on the val split);
    # the furniture's solids and the object as tokens, and the contact-weighted foot speed: at
    # w_feet = 20 its pull on a planted foot's velocity is about twice L3's (w_joints sqrt(3) per
    # joint) while the term is under 1 % of the loss (0.43 of 69 for the previous default on
    # procedural data, the data's own 0.004)
    "default": ModelConfig(naive_timing="ramps", fade_frames=20, scene_inputs=("solids", "object"), w_feet=20.0),
    # The default without the scene and the foot term (the network and losses of the paper).
    "plain": ModelConfig(naive_timing="ramps", fade_frames=20),
    # Paper III.A: 8 layers, 512 dims, 4 heads (for GPUs).
    "paper": ModelConfig(layers=8, width=512, heads=4, ffn=1024, batch=32, steps=30000, val_every=1000, checkpoint_every=1000),
    # Tests and CI: seconds per step.
    "tiny": ModelConfig(layers=1, width=32, heads=2, ffn=64, batch=4, steps=4, val_every=2, checkpoint_every=2, val_sequences=4),
}
CONFIG_NAMES = tuple(_NAMED)
