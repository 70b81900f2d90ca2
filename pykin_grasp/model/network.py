"""The in-betweening transformer of paper III.A (Fig. 1) and the naive in-between it refines.

Input per frame: ``[Z~_i, m_i]`` with ``Z = [X, J]`` (pose vector and joint positions), ``Z~`` the
naive in-between of ``Z_0`` and ``Z_T`` (lerp of translation and joints, slerp of rotations,
written as 6D), ``m_i`` = 0 on the two given frames and 1 between them; the bone lengths ``k``
condition every frame. Output per frame: ``dX`` added to the naive ``X`` on the in-between frames
only (the given frames are kept exactly), and two foot-contact probabilities (left, right).

Time enters only as each frame's distances to the two given frames (``i`` and ``T - 1 - i``,
sinusoidally encoded), so one network serves every T from 2 to ``config.max_length``.

Scene (``config.scene_inputs``, beyond the paper): each solid box of the furniture and the
object's position become one extra token each (``model.scene``), in the frame of the given poses,
that every frame attends to through the same encoder; masked tokens (no table, fewer solids) are
key-padding. A config without scene inputs builds exactly the network of the paper.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

from pykin_grasp import rotations
from pykin_grasp.model.config import ModelConfig
from pykin_grasp.model.scene import MAX_SOLIDS, SceneInputs, solid_features

__all__ = ["InBetweenTransformer", "NetworkOutput", "NaiveInBetween", "naive_inbetween", "frame_weights", "padding_mask"]


@dataclass
class NaiveInBetween:
    """The naive in-between of two poses, padded to a common T.

    X: (B, T, D) pose vectors (translation lerped, rotations slerped; padding repeats the target).
    joints: (B, T, J, 3) joint positions lerped between the two given frames' joints.
    given: (B, T) bool, True on the two given frames (m_i = 0).
    mask: (B, T) bool, True on real frames (False on padding).
    """

    X: torch.Tensor
    joints: torch.Tensor
    given: torch.Tensor
    mask: torch.Tensor


@dataclass
class NetworkOutput:
    """What :class:`InBetweenTransformer` returns.

    X: (B, T, D) the naive X plus dX on the in-between frames (given frames exact).
    delta: (B, T, D) the dX the network proposed (zero on the given frames and padding).
    contact_logits: (B, T, 2) foot-contact logits (left, right); sigmoid = probabilities.
    """

    X: torch.Tensor
    delta: torch.Tensor
    contact_logits: torch.Tensor

    @property
    def contacts(self) -> torch.Tensor:
        """(B, T, 2) foot-contact probabilities in [0, 1]."""
        return torch.sigmoid(self.contact_logits)


def padding_mask(lengths: torch.Tensor, frames: int | None = None) -> torch.Tensor:
    """(B, T) bool, True on the first ``lengths[b]`` frames. ``lengths``: (B,) int64."""
    frames = int(lengths.max()) if frames is None else frames
    return torch.arange(frames, device=lengths.device)[None, :] < lengths[:, None]


def frame_weights(lengths: torch.Tensor, frames: int, dtype=torch.float32, timing: str = "linear", ramp: int = 20) -> torch.Tensor:
    """(B, T) interpolation weights, 1 on padding. ``lengths``: (B,) >= 2.

    timing "linear": u = i / (L - 1). "smoothstep": 3u² - 2u³ (at rest at both ends, its speed
    at the middle 1.5 times the linear one). "ramps": at rest at both ends, the speed rising (and
    at the end falling) as a smoothstep over ``ramp`` frames and constant between (over
    min(ramp, (L - 1) / 3) frames for short motions): the position is the integral of that speed,
    r S(i / r) on the first ramp with S(t) = t³ - t⁴ / 2, then r / 2 + (i - r), symmetric at the
    end, divided by its total L - 1 - r.
    """
    i = torch.arange(frames, device=lengths.device, dtype=dtype)[None, :]
    steps = lengths[:, None].to(dtype) - 1
    u = (i / steps).clamp(max=1.0)
    if timing == "linear":
        return u
    if timing == "smoothstep":
        return u * u * (3.0 - 2.0 * u)
    if timing == "ramps":
        r = torch.minimum(torch.full_like(steps, float(ramp)), steps / 3)  # a third: at most the smoothstep's 1.5x speed
        x = torch.minimum(i, steps)

        def rise(d):  # the position gained over the first d <= r frames of a ramp
            t = (d / r).clamp(0.0, 1.0)
            return r * (t**3 - 0.5 * t**4)

        position = torch.where(x <= r, rise(x), torch.where(x >= steps - r, steps - r - rise(steps - x), r / 2 + (x - r)))
        return position / (steps - r)
    raise ValueError(f"timing must be 'linear', 'smoothstep' or 'ramps', got {timing!r}")


def naive_inbetween(initial_X, target_X, initial_joints, target_joints, lengths, body_counts: tuple[int, int], timing: str = "linear", ramp: int = 20) -> NaiveInBetween:
    """The naive in-between Z~ of paper III.A for a batch of (possibly different) lengths.

    Args:
        initial_X, target_X: (B, D) the given first and last pose vectors.
        initial_joints, target_joints: (B, J, 3) their joint positions.
        lengths: (B,) int64 frames of each sequence, each >= 2.
        body_counts: (Jb, Jh) body and right-hand joint counts (D = 9 + 6 (Jb + Jh)).
        timing, ramp: :func:`frame_weights`' (``ModelConfig.naive_timing``, ``ramp_frames``).
    Returns:
        NaiveInBetween padded to T = max(lengths).
    """
    B, D = initial_X.shape
    if D != 9 + 6 * sum(body_counts):
        raise ValueError(f"pose vectors must have D = 9 + 6 * {sum(body_counts)} = {9 + 6 * sum(body_counts)}, got {D}")
    if (lengths < 2).any():
        raise ValueError(f"every length must be >= 2, got {lengths.tolist()}")
    frames = int(lengths.max())
    weights = frame_weights(lengths, frames, initial_X.dtype, timing, ramp)  # (B, T)
    transl = initial_X[:, None, :3] + weights[..., None] * (target_X - initial_X)[:, None, :3]
    rotation_count = 1 + sum(body_counts)
    start = rotations.rotation_6d_to_matrix(initial_X[:, 3:].reshape(B, rotation_count, 6))
    end = rotations.rotation_6d_to_matrix(target_X[:, 3:].reshape(B, rotation_count, 6))
    six_d = initial_X.new_empty(B, frames, rotation_count * 6)
    # rotations.slerp takes one weight row for all its rotations: one call per distinct length.
    for length in torch.unique(lengths).tolist():
        rows = torch.nonzero(lengths == length).flatten()
        w = weights[rows[0]]  # (T,) the same for every row of this length
        slerped = rotations.slerp(start[rows], end[rows], w)  # (T, b, R, 3, 3)
        six_d[rows] = rotations.matrix_to_rotation_6d(slerped).flatten(-2).transpose(0, 1)
    X = torch.cat([transl, six_d], dim=-1)
    # The given frames are the given poses, exactly (slerp's round trip is not bit-exact).
    batch = torch.arange(B, device=lengths.device)
    X[:, 0] = initial_X
    X[batch, lengths - 1] = target_X
    joints = initial_joints[:, None] + weights[..., None, None] * (target_joints - initial_joints)[:, None]
    joints[:, 0] = initial_joints
    joints[batch, lengths - 1] = target_joints
    mask = padding_mask(lengths, frames)
    index = torch.arange(frames, device=lengths.device)[None, :]
    given = (index == 0) | (index == (lengths - 1)[:, None])
    # Padding repeats the target, so that a body forward of it stays finite (it is masked out).
    pad = ~mask
    X = torch.where(pad[..., None], target_X[:, None, :].expand_as(X), X)
    joints = torch.where(pad[..., None, None], target_joints[:, None].expand_as(joints), joints)
    return NaiveInBetween(X=X, joints=joints, given=given, mask=mask)


def _sinusoid(positions: torch.Tensor, dims: int, scale: float, dtype=torch.float32) -> torch.Tensor:
    """(..., dims) sin/cos encoding of integer-valued ``positions`` (...), wavelengths up to ``scale``."""
    half = dims // 2
    frequencies = torch.exp(-math.log(scale) * torch.arange(half, device=positions.device, dtype=dtype) / max(half, 1))
    angles = positions.to(dtype)[..., None] * frequencies
    return torch.cat([torch.sin(angles), torch.cos(angles)], dim=-1)


class InBetweenTransformer(nn.Module):
    """The network of Fig. 1: a pre-LayerNorm transformer encoder over the frames.

    Normalisation statistics (of the naive inputs, the bone lengths and the dX of the training
    data) are buffers, so they travel with the weights in a checkpoint.

    Args:
        config: the sizes (``ModelConfig``).
        pose_dim: D; num_joints: J; num_bones: K; body_counts: (Jb, Jh).
    """

    def __init__(self, config: ModelConfig, pose_dim: int, num_joints: int, num_bones: int, body_counts: tuple[int, int]):
        super().__init__()
        self.config = config
        self.pose_dim, self.num_joints, self.num_bones = pose_dim, num_joints, num_bones
        self.body_counts = tuple(body_counts)
        feature_dim = pose_dim + 3 * num_joints
        self.register_buffer("feature_mean", torch.zeros(feature_dim))
        self.register_buffer("feature_std", torch.ones(feature_dim))
        self.register_buffer("bones_mean", torch.zeros(num_bones))
        self.register_buffer("bones_std", torch.ones(num_bones))
        self.register_buffer("delta_std", torch.ones(pose_dim))
        width = config.width
        self.frame_in = nn.Linear(feature_dim + 1, width)
        self.time_in = nn.Linear(width, width)
        self.bones_in = nn.Linear(num_bones, width)
        if config.skeleton == "token":
            self.token_type = nn.Parameter(torch.zeros(width))
        # Scene tokens (only when asked for, so that a scene-free config keeps the paper's tensors).
        if "solids" in config.scene_inputs:
            self.register_buffer("solid_mean", torch.zeros(8))
            self.register_buffer("solid_std", torch.ones(8))
            self.solid_in = nn.Linear(8, width)
            # which of the MAX_SOLIDS slots (the top first, then the legs): a table's parts differ
            self.solid_slot = nn.Parameter(torch.zeros(MAX_SOLIDS, width))
        if "object" in config.scene_inputs:
            self.register_buffer("object_mean", torch.zeros(3))
            self.register_buffer("object_std", torch.ones(3))
            self.object_in = nn.Linear(3, width)
        layer = nn.TransformerEncoderLayer(
            width, config.heads, config.ffn, config.dropout, activation="gelu", batch_first=True, norm_first=True
        )
        self.encoder = nn.TransformerEncoder(layer, config.layers, norm=nn.LayerNorm(width), enable_nested_tensor=False)
        self.head = nn.Linear(width, pose_dim + 2)
        # Start from the naive in-between: dX = 0 until training says otherwise.
        nn.init.zeros_(self.head.weight)
        nn.init.zeros_(self.head.bias)

    def set_statistics(self, feature_mean, feature_std, bones_mean, bones_std, delta_std) -> None:
        """Set the normalisation buffers (stds are clamped away from 0)."""
        with torch.no_grad():
            self.feature_mean.copy_(feature_mean)
            self.feature_std.copy_(feature_std.clamp_min(1e-3))
            self.bones_mean.copy_(bones_mean)
            self.bones_std.copy_(bones_std.clamp_min(1e-3))
            self.delta_std.copy_(delta_std.clamp_min(1e-4))

    def set_scene_statistics(self, solids: torch.Tensor, objects: torch.Tensor) -> None:
        """Set the scene normalisation buffers from real solid rows (N, 7) and object positions
        (M, 3) of the training data (no rows: the buffers stay 0 / 1; stds clamped from 0)."""
        with torch.no_grad():
            if "solids" in self.config.scene_inputs and len(solids) > 1:
                features = solid_features(solids.double())
                self.solid_mean.copy_(features.mean(0))
                self.solid_std.copy_(features.std(0).clamp_min(1e-2))
            if "object" in self.config.scene_inputs and len(objects) > 1:
                self.object_mean.copy_(objects.double().mean(0))
                self.object_std.copy_(objects.double().std(0).clamp_min(1e-2))

    def _scene_tokens(self, scene: SceneInputs | None, B: int, like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor] | None:
        """(B, N, width) scene tokens and their (B, N) padding (True: masked), or None without scene inputs."""
        inputs = self.config.scene_inputs
        if not inputs:
            return None
        if scene is None:  # an empty room: every scene token masked
            scene = SceneInputs(
                like.new_zeros(B, MAX_SOLIDS, 7), torch.zeros(B, MAX_SOLIDS, dtype=torch.bool, device=like.device),
                like.new_zeros(B, 3), torch.zeros(B, dtype=torch.bool, device=like.device),
            )
        tokens, padding = [], []
        if "solids" in inputs:
            if scene.solids.shape != (B, MAX_SOLIDS, 7) or scene.solid_mask.shape != (B, MAX_SOLIDS):
                raise ValueError(f"scene solids must be ({B}, {MAX_SOLIDS}, 7) with a ({B}, {MAX_SOLIDS}) mask, got {tuple(scene.solids.shape)} and {tuple(scene.solid_mask.shape)}")
            features = (solid_features(scene.solids.to(like.dtype)) - self.solid_mean) / self.solid_std
            tokens.append(self.solid_in(features) + self.solid_slot)
            padding.append(~scene.solid_mask.bool())
        if "object" in inputs:
            if scene.object.shape != (B, 3) or scene.object_mask.shape != (B,):
                raise ValueError(f"the scene object must be ({B}, 3) with a ({B},) mask, got {tuple(scene.object.shape)} and {tuple(scene.object_mask.shape)}")
            tokens.append(self.object_in((scene.object.to(like.dtype) - self.object_mean) / self.object_std)[:, None])
            padding.append(~scene.object_mask.bool()[:, None])
        return torch.cat(tokens, dim=1), torch.cat(padding, dim=1)

    def forward(self, naive: NaiveInBetween, bone_lengths: torch.Tensor, scene: SceneInputs | None = None) -> NetworkOutput:
        """Refine a naive in-between.

        Args:
            naive: from :func:`naive_inbetween`, (B, T, ...) with T <= config.max_length.
            bone_lengths: (B, K) the skeleton code k, metres.
            scene: the batched ``SceneInputs`` in the frame of the given poses (read only when
                ``config.scene_inputs`` names some; None: an empty room, every scene token masked).
        Returns:
            NetworkOutput (B, T, ...).
        """
        B, T, D = naive.X.shape
        if T > self.config.max_length:
            raise ValueError(f"this model handles up to {self.config.max_length} frames, got T = {T}")
        if D != self.pose_dim or naive.joints.shape[2] != self.num_joints:
            raise ValueError(f"expected pose vectors of D = {self.pose_dim} and J = {self.num_joints} joints, got D = {D}, J = {naive.joints.shape[2]}")
        if bone_lengths.shape != (B, self.num_bones):
            raise ValueError(f"bone_lengths must have shape ({B}, {self.num_bones}), got {tuple(bone_lengths.shape)}")
        features = torch.cat([naive.X, naive.joints.flatten(-2)], dim=-1)
        features = (features - self.feature_mean) / self.feature_std
        flags = (~naive.given).to(features.dtype)[..., None]  # m_i
        h = self.frame_in(torch.cat([features, flags], dim=-1))
        lengths = naive.mask.sum(1)
        index = torch.arange(T, device=h.device)[None, :]
        to_first = index.expand(B, T)
        to_last = ((lengths - 1)[:, None] - index).clamp_min(0)
        half = self.config.width // 2
        scale = 2.0 * self.config.max_length
        time = torch.cat([_sinusoid(to_first, half, scale, h.dtype), _sinusoid(to_last, self.config.width - half, scale, h.dtype)], dim=-1)
        h = h + self.time_in(time)
        bones = self.bones_in((bone_lengths - self.bones_mean) / self.bones_std)  # (B, width)
        padding = ~naive.mask
        if self.config.skeleton == "add":
            h, first = h + bones[:, None], 0
        else:
            token = (bones + self.token_type)[:, None]
            h, first = torch.cat([token, h], dim=1), 1
            padding = torch.cat([padding.new_zeros(B, 1), padding], dim=1)
        extra = self._scene_tokens(scene, B, h)
        if extra is not None:  # after the frames: the frames keep their places
            h, padding = torch.cat([h, extra[0]], dim=1), torch.cat([padding, extra[1]], dim=1)
        h = self.encoder(h, src_key_padding_mask=padding)[:, first : first + T]
        out = self.head(h)
        inside = (~naive.given & naive.mask).to(out.dtype)[..., None]
        if self.config.fade_frames > 0:  # eased in and out next to the given frames
            u = (torch.minimum(to_first, to_last).to(out.dtype) / self.config.fade_frames).clamp(max=1.0)
            inside = inside * (u * u * (3.0 - 2.0 * u))[..., None]
        delta = out[..., :D] * self.delta_std * inside
        return NetworkOutput(X=naive.X + delta, delta=delta, contact_logits=out[..., D:])
