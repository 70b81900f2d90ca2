"""``InBetweener``: the trained network with its body model, from two poses to a ``Motion``.

    from pykin_grasp import model
    inbetweener = model.load_default()                 # the shipped model (offline)
    motion = inbetweener.generate(initial_X, target_X, k, 90, shape=shape)
    motions = inbetweener.generate(X0s, XTs, ks, lengths, shape=shapes)   # batched: a list
    motion = inbetweener.generate(X0, XT, None, 90, scene=SceneInputs.of(table, object_pose))

The two given frames are kept exactly, so the motion ends on the target (END-MJD 0).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Sequence

import torch

from pykin_grasp import rotations
from pykin_grasp.model.checkpoint import BodySignature, CheckpointError, load_checkpoint, save_checkpoint
from pykin_grasp.model.config import ModelConfig
from pykin_grasp.model.network import InBetweenTransformer, NetworkOutput, naive_inbetween
from pykin_grasp.model.scene import SceneInputs

__all__ = ["InBetweener", "InBetweenResult", "BodyKinematics", "load", "load_default", "default_checkpoint_path", "model_method"]

DEFAULT_CHECKPOINT = "default/model.safetensors"


@dataclass
class InBetweenResult:
    """A batch of generated motions, padded to the longest.

    X: (B, T, D) pose vectors (the in-between rotations re-orthonormalised as 6D);
    contacts: (B, T, 2) foot-contact probabilities (left, right); mask: (B, T) bool real frames;
    lengths: (B,) int64.
    """

    X: torch.Tensor
    contacts: torch.Tensor
    mask: torch.Tensor
    lengths: torch.Tensor


class BodyKinematics:
    """The body-model quantities the network and its losses use, for one body model.

    body_counts: (Jb, Jh); wrist: the right wrist's joint index; fingers: the finger joints
    (hand joints and fingertips) whose wrist-frame positions L4 compares; feet: the (left,
    right) foot joints, in the order of the contact labels.
    """

    def __init__(self, body_model):
        self.body_model = body_model
        self.signature = BodySignature.of(body_model)
        self.body_counts = self.signature.body_counts
        self.wrist = int(body_model.arm_chain[2])
        tips = [finger.tip for finger in body_model.fingers]
        self.fingers = [int(j) for j in body_model.hand_joints] + [int(t) for t in tips]
        self.feet = [int(j) for j in body_model.feet]
        # joint_rotations covers the joints that pose rotations drive, in joint order.
        self.wrist_rotation_index = self.wrist

    def forward(self, shaped_body, X: torch.Tensor):
        """``BodyOutput`` of pose vectors X (..., D) of ``shaped_body``: joints and joint rotations
        only (no hand skinning: nothing here needs the hand vertices). Differentiable."""
        from pykin_grasp.body import Pose

        pose = Pose.from_vector(X.to(self.body_model.dtype), self.body_model)
        return shaped_body.forward_matrices(pose.transl, pose.rotation_matrices(), hand=False)

    def joints_and_fingers(self, shaped_body, X: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Joints (..., J, 3) and finger joints in the wrist frame (..., F, 3) of X (..., D)."""
        from pykin_grasp.model.losses import fingers_in_wrist_frame

        out = self.forward(shaped_body, X)
        wrist_rotation = out.joint_rotations[..., self.wrist_rotation_index, :, :]
        return out.joints, fingers_in_wrist_frame(out.joints, wrist_rotation, self.wrist, self.fingers)


def _as_batch(value, name: str, trailing: int, dtype=torch.float32) -> tuple[torch.Tensor, bool]:
    tensor = torch.as_tensor(value)
    if not tensor.is_floating_point():
        raise TypeError(f"{name} must be a floating-point tensor, got {tensor.dtype}")
    single = tensor.dim() == 1
    tensor = tensor[None] if single else tensor
    if tensor.dim() != 2 or tensor.shape[1] != trailing:
        raise ValueError(f"{name} must have shape ({trailing},) or (B, {trailing}), got {tuple(torch.as_tensor(value).shape)}")
    if not torch.isfinite(tensor).all():
        raise ValueError(f"{name} contains NaN or Inf")
    return tensor.to(dtype), single


def _orthonormal_6d(X: torch.Tensor, keep: torch.Tensor) -> torch.Tensor:
    """X (B, T, D) with its 6D parts re-orthonormalised where ``keep`` (B, T) is False."""
    B, T, D = X.shape
    six_d = X[..., 3:].reshape(B, T, -1, 6)
    clean = rotations.matrix_to_rotation_6d(rotations.rotation_6d_to_matrix(six_d)).reshape(B, T, -1)
    return torch.where(keep[..., None], X, torch.cat([X[..., :3], clean], dim=-1))


class InBetweener:
    """A trained :class:`InBetweenTransformer` bound to its body model.

    Args:
        network: the network (its normalisation buffers set).
        body_model: the ``body.BodyModel`` it was trained for.
        metadata: the checkpoint's metadata (config, training record), if loaded from one.
    """

    def __init__(self, network: InBetweenTransformer, body_model, metadata: dict[str, Any] | None = None):
        self.network = network.eval()
        self.body_model = body_model
        self.kinematics = BodyKinematics(body_model)
        self.metadata = metadata or {}
        problem = self.kinematics.signature.mismatch(
            BodySignature(body_model.backend, self.kinematics.signature.joint_names, network.pose_dim, network.num_joints, network.num_bones, self.kinematics.signature.shape_dim, tuple(network.body_counts))
        )
        if problem is not None:
            raise ValueError(f"the network does not fit the body model: {problem}")

    @property
    def config(self) -> ModelConfig:
        return self.network.config

    @property
    def device(self) -> torch.device:
        return next(self.network.parameters()).device

    # ---- checkpoints ---------------------------------------------------------------------

    @classmethod
    def from_checkpoint(cls, path: str | os.PathLike, body_model=None, device: str | torch.device = "cpu") -> "InBetweener":
        """Load a checkpoint, checked against ``body_model`` (default: the one it names, loaded).

        Raises:
            CheckpointError: missing or corrupt file, another body model, other dims, or
            tensors that do not fit the config.
        """
        from pykin_grasp import body as body_module

        checkpoint = load_checkpoint(path)
        signature = checkpoint.body
        if body_model is None:
            if signature.backend != "anny":
                raise CheckpointError(f"{path} is for the {signature.backend!r} body model: pass body_model= (e.g. body.load('smplx', path))")
            body_model = body_module.load("anny")
        problem = signature.mismatch(BodySignature.of(body_model))
        if problem is not None:
            raise CheckpointError(f"{path} does not fit this body model: {problem}")
        try:
            config = ModelConfig.from_json(checkpoint.metadata["config"])
        except (TypeError, ValueError) as error:
            raise CheckpointError(f"{path}: its config is invalid ({error})") from error
        # The shapes first, on the meta device (nothing allocated): only a network whose tensors are
        # those of the file is then built, so a forged config cannot make the loader allocate more
        # than the file holds.
        with torch.device("meta"):
            blueprint = InBetweenTransformer(config, signature.pose_dim, signature.num_joints, signature.num_bones, signature.body_counts)
        expected = blueprint.state_dict()
        missing = sorted(set(expected) - set(checkpoint.tensors))
        unexpected = sorted(set(checkpoint.tensors) - set(expected))
        if missing or unexpected:
            raise CheckpointError(f"{path}: its tensors do not fit its config (missing {missing[:5]}, unexpected {unexpected[:5]})")
        for name, tensor in checkpoint.tensors.items():
            if tuple(tensor.shape) != tuple(expected[name].shape) or tensor.dtype != expected[name].dtype:
                raise CheckpointError(
                    f"{path}: tensor {name!r} is {tuple(tensor.shape)} {tensor.dtype}, the config needs {tuple(expected[name].shape)} {expected[name].dtype}"
                )
            if not torch.isfinite(tensor).all():
                raise CheckpointError(f"{path}: tensor {name!r} holds NaN or Inf")
        network = InBetweenTransformer(config, signature.pose_dim, signature.num_joints, signature.num_bones, signature.body_counts)
        network.load_state_dict(checkpoint.tensors)
        return cls(network.to(device), body_model.to(device=device) if str(device) != "cpu" else body_model, checkpoint.metadata)

    def save(self, path: str | os.PathLike, training: dict[str, Any] | None = None) -> None:
        """Write this model as a checkpoint (atomically); ``training``: the training record."""
        # Weights are stored in float32 whatever the training precision.
        state = {name: tensor.float() if tensor.is_floating_point() else tensor for name, tensor in self.network.state_dict().items()}
        save_checkpoint(path, state, config=self.config.to_json(), body=self.kinematics.signature, training=training or self.metadata.get("training", {}))

    # ---- generation ------------------------------------------------------------------------

    def predict(self, initial_X, target_X, bone_lengths, lengths, shaped_body, scene: SceneInputs | None = None) -> InBetweenResult:
        """Generate a batch (tensors in, tensors out).

        Args:
            initial_X, target_X: (B, D) the given poses.
            bone_lengths: (B, K) the skeleton codes k.
            lengths: (B,) int64 frames per motion, each in [2, config.max_length].
            shaped_body: ``body_model.with_shape(shapes)`` with 1 or B shapes (the joints of
                the two given frames come from its forward).
            scene: batched ``SceneInputs`` (B, ...) in the frame of the given poses, read when
                ``config.scene_inputs`` names some (None: an empty room).
        """
        device, dtype = self.device, self.network.head.weight.dtype
        initial_X, target_X = initial_X.to(device, dtype), target_X.to(device, dtype)
        lengths = torch.as_tensor(lengths, dtype=torch.int64, device=device)
        if lengths.dim() != 1 or lengths.shape[0] != initial_X.shape[0]:
            raise ValueError(f"lengths must have shape ({initial_X.shape[0]},), got {tuple(lengths.shape)}")
        if (lengths < 2).any() or (lengths > self.config.max_length).any():
            raise ValueError(f"every length must lie in [2, {self.config.max_length}] frames, got {lengths.tolist()}")
        with torch.no_grad():
            ends = torch.stack([initial_X, target_X], dim=1)  # (B, 2, D)
            joints = self.kinematics.forward(shaped_body, ends).joints.to(dtype)
            naive = naive_inbetween(initial_X, target_X, joints[:, 0], joints[:, 1], lengths, self.kinematics.body_counts, self.config.naive_timing, self.config.ramp_frames)
            if scene is not None:
                scene = scene.to(device, dtype)
            out: NetworkOutput = self.network(naive, bone_lengths.to(device, dtype), scene)
            X = _orthonormal_6d(out.X, naive.given | ~naive.mask)
        return InBetweenResult(X=X, contacts=out.contacts * naive.mask[..., None], mask=naive.mask, lengths=lengths)

    def generate(self, initial_X, target_X, k=None, length: int | Sequence[int] = 60, *, shape=None, context=None, scene=None):
        """Motions from initial to target poses.

        Args:
            initial_X, target_X: (D,) or (B, D) pose vectors of this body model.
            k: (K,) or (B, K) bone lengths (the skeleton code); default ``bone_lengths(shape)``.
            length: frames of each motion (an int, or B ints), in [2, config.max_length].
            shape: (S,) or (B, S) the characters' shape parameters (default: the context's,
                else the body model's default shape).
            context: a ``motion.MethodContext`` (its character and scene go into the Motion).
            scene: what a model with ``config.scene_inputs`` sees, in the frame of the given
                poses: a ``SceneInputs`` of one scene (for every motion) or a sequence of B, or
                a batched one; default: the context's table and object pose, else an empty room.
        Returns:
            a ``motion.Motion`` for (D,) inputs, else a list of B Motions, each with contacts
            and ``timings["model"]`` (its share of the batch's wall time).
        """
        from pykin_grasp.motion import BodyRef, Motion

        started = time.perf_counter()
        D, K = self.network.pose_dim, self.network.num_bones
        initial, single = _as_batch(initial_X, "initial_X", D)
        target, _ = _as_batch(target_X, "target_X", D)
        if target.shape[0] != initial.shape[0]:
            raise ValueError(f"initial_X and target_X must hold the same number of poses, got {initial.shape[0]} and {target.shape[0]}")
        B = initial.shape[0]
        model = self.body_model
        from_context = shape is None and context is not None
        if shape is None:
            shape = context.shape if context is not None else model.default_shape()
        shapes = torch.as_tensor(shape, dtype=model.dtype)
        shapes = shapes[None] if shapes.dim() == 1 else shapes
        if shapes.dim() != 2 or shapes.shape[0] not in (1, B):
            raise ValueError(f"shape must have shape ({model.shape_size},), (1, {model.shape_size}) or ({B}, {model.shape_size}), got {tuple(shapes.shape)}")
        shaped = context.shaped_body if from_context else model.with_shape(shapes)
        if k is None:
            with torch.no_grad():
                k = model.bone_lengths(shapes).float()
        bones, _ = _as_batch(k, "k", K)
        bones = bones.expand(B, K) if bones.shape[0] == 1 else bones
        if bones.shape[0] != B:
            raise ValueError(f"k must have shape ({K},) or ({B}, {K}), got {tuple(bones.shape)}")
        lengths = torch.full((B,), int(length), dtype=torch.int64) if isinstance(length, int) else torch.as_tensor(list(length), dtype=torch.int64)
        result = self.predict(initial, target, bones, lengths, shaped, self._scene_batch(scene, context, B))
        with torch.no_grad():
            joints = self.kinematics.forward(shaped, result.X).joints.float().cpu()
        seconds = (time.perf_counter() - started) / B
        motions = []
        for b in range(B):
            L = int(result.lengths[b])
            X = result.X[b, :L].cpu()
            contacts = result.contacts[b, :L].cpu().clamp(0, 1)
            timings = {"model": seconds}
            info = {"method": "model"}
            if context is not None:
                motions.append(context.motion(X, target_X=target[b], contacts=contacts, timings=timings, info=info))
            else:
                body = BodyRef(backend=model.backend, shape=shapes[0 if shapes.shape[0] == 1 else b].float().cpu().numpy())
                motions.append(Motion(X=X, joints=joints[b, :L], body=body, contacts=contacts, target_X=target[b], timings=timings, info=info))
        return motions[0] if single else motions


    def _scene_batch(self, scene, context, B: int) -> SceneInputs | None:
        if not self.config.scene_inputs:
            return None
        if scene is None:
            if context is None or (context.table is None and context.object is None):
                return None
            scene = SceneInputs.of(context.table, None if context.object is None else context.object.pose)
        if isinstance(scene, SceneInputs):
            if isinstance(scene.solids, torch.Tensor) and scene.solids.dim() == 3:
                if scene.solids.shape[0] != B:
                    raise ValueError(f"a batched scene must hold {B} scenes, got {scene.solids.shape[0]}")
                return scene
            scene = [scene] * B
        scene = list(scene)
        if len(scene) != B or not all(isinstance(one, SceneInputs) for one in scene):
            raise ValueError(f"scene must be a SceneInputs or a sequence of {B} of them")
        return SceneInputs.stack(scene)


def default_checkpoint_path() -> Path:
    """Where the shipped default model lives inside the package."""
    return Path(str(resources.files("pykin_grasp.model").joinpath(DEFAULT_CHECKPOINT)))


def load(path: str | os.PathLike, body_model=None, device: str | torch.device = "cpu") -> InBetweener:
    """An :class:`InBetweener` from a checkpoint file (see :meth:`InBetweener.from_checkpoint`)."""
    return InBetweener.from_checkpoint(path, body_model, device)


_DEFAULTS: dict[tuple[str, str], InBetweener] = {}


def load_default(body_model=None, device: str | torch.device = "cpu") -> InBetweener:
    """The shipped default model (trained for Anny), loaded once per process and device."""
    path = default_checkpoint_path()
    if not path.is_file():
        raise CheckpointError(f"the shipped default model is missing from the package ({path}); train one with `pykin-grasp train`")
    key = (str(device), "default" if body_model is None else str(id(body_model)))
    if key not in _DEFAULTS:
        _DEFAULTS[key] = InBetweener.from_checkpoint(path, body_model, device)
    return _DEFAULTS[key]


def model_method(initial_X, target_X, context, length: int):
    """The ``model`` motion method: the shipped default model, on the context's character."""
    backend = context.body_model.backend
    if backend != "anny":
        raise CheckpointError(f"the shipped default model is for Anny; for {backend!r} train one and register it with motion.register_method")
    inbetweener = load_default(context.body_model, context.device)
    return inbetweener.generate(initial_X, target_X, None, int(length), context=context)


def _register() -> None:
    from pykin_grasp.motion import register_method

    register_method("model", model_method)


_register()
