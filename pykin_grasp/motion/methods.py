"""Motion methods: anything that makes a motion from an initial and a target pose, by name.

A method is a callable ``method(initial_X, target_X, context, length) -> Motion`` (a bare
(length, D) tensor of pose vectors is accepted too and wrapped by ``context.motion``). Built
in: ``data`` (the sequence's own motion: the reference), ``interp`` (lerp of the translation,
slerp of every joint rotation at constant speed) and ``interp+smooth`` (the same eased by
smoothstep, so it starts and stops at rest). Later stages (the model, the post-processing
chains) register theirs with :func:`register_method`, or lazily with :func:`register_lazy`
so that importing the registry never imports them.
"""

from __future__ import annotations

import importlib
import time
from dataclasses import dataclass
from typing import Any, Callable

import torch

from pykin_grasp import rotations
from pykin_grasp.motion.motion import BodyRef, Motion, ObjectRef

__all__ = [
    "MethodContext",
    "MotionMethod",
    "METHODS",
    "register_method",
    "register_lazy",
    "get_method",
    "method_names",
    "interpolate_poses",
    "as_motion",
]


@dataclass(frozen=True)
class MethodContext:
    """What a motion method may look at besides the two poses.

    Attributes:
        body_model: the ``body.BodyModel`` the pose vectors are for.
        body: the character (backend, gender, shape).
        shaped_body: ``body_model.with_shape(shape)``: poses this character without redoing the
            shape work.
        object: the grasped object's ref and placement, or None.
        grasp_object: the loaded ``objects.GraspObject`` (its own frame), or None.
        table: the ``objects.Table``, or None.
        reference: the sequence's own motion, or None; only the ``data`` method reads it.
        fps: frames per second.
        device: where the method should run.
    """

    body_model: Any
    body: BodyRef
    shaped_body: Any
    object: ObjectRef | None = None
    grasp_object: Any = None
    table: Any = None
    reference: Motion | None = None
    fps: float = 30.0
    device: str | torch.device = "cpu"

    @property
    def shape(self) -> torch.Tensor:
        """(S,) the character's shape parameters, in the body model's dtype."""
        return self.body.shape_tensor(self.body_model.dtype)

    def joints_of(self, X: torch.Tensor) -> torch.Tensor:
        """(T, J, 3) joint positions of pose vectors (T, D), float32."""
        from pykin_grasp.body import Pose

        with torch.no_grad():
            return self.shaped_body.forward(Pose.from_vector(X.to(self.body_model.dtype), self.body_model)).joints.float()

    def motion(self, X: torch.Tensor, target_X: torch.Tensor | None = None, contacts=None, timings=None, info=None) -> Motion:
        """A :class:`Motion` of pose vectors (T, D) for this context's character and scene."""
        X = torch.as_tensor(X).detach().float().cpu()
        return Motion(
            X=X,
            joints=self.joints_of(X),
            body=self.body,
            contacts=contacts,
            target_X=target_X,
            object=self.object,
            table=self.table,
            fps=self.fps,
            timings=timings or {},
            info=info or {},
        )

    @classmethod
    def of(cls, body_model, motion_or_body, *, grasp_object=None, objects_dir=None, reference=None, device="cpu") -> "MethodContext":
        """The context of a motion's character and scene (``motion_or_body``: a Motion or a BodyRef).

        ``grasp_object``: the loaded object, else loaded from the motion's ObjectRef (looking in
        ``objects_dir`` for mesh files).
        """
        motion = motion_or_body if isinstance(motion_or_body, Motion) else None
        body = motion.body if motion is not None else motion_or_body
        obj = motion.object if motion is not None else None
        if grasp_object is None and obj is not None:
            grasp_object = obj.load(objects_dir)
        with torch.no_grad():
            shaped = body_model.with_shape(body.shape_tensor(body_model.dtype))
        return cls(
            body_model=body_model,
            body=body,
            shaped_body=shaped,
            object=obj,
            grasp_object=grasp_object,
            table=motion.table if motion is not None else None,
            reference=reference if reference is not None else motion,
            fps=motion.fps if motion is not None else 30.0,
            device=device,
        )


MotionMethod = Callable[[torch.Tensor, torch.Tensor, MethodContext, int], Any]
METHODS: dict[str, MotionMethod] = {}
_LAZY: dict[str, str] = {}


def register_method(name: str, method: MotionMethod) -> None:
    """Make ``method(initial_X, target_X, context, length) -> Motion`` available by name."""
    if not isinstance(name, str) or not name:
        raise TypeError(f"a method name must be a non-empty str, got {name!r}")
    if not callable(method):
        raise TypeError(f"method {name!r} must be callable, got {type(method).__name__}")
    METHODS[name] = method
    _LAZY.pop(name, None)


def register_lazy(name: str, module: str) -> None:
    """Name a method that ``module`` registers when imported (imported on first use only)."""
    if name not in METHODS:
        _LAZY[name] = module


def get_method(name: str) -> MotionMethod:
    """The method registered as ``name`` (importing the module of a lazy one)."""
    if name not in METHODS and name in _LAZY:
        importlib.import_module(_LAZY[name])
    if name not in METHODS:
        raise ValueError(f"unknown method {name!r}: expected one of {method_names()} or a callable")
    return METHODS[name]


def method_names() -> list[str]:
    """Every registered method name, lazy ones included."""
    return sorted(set(METHODS) | set(_LAZY))


def as_motion(result, context: MethodContext, target_X, name: str, seconds: float) -> Motion:
    """A method's result as a Motion whose timings hold the method's time (when it set none).

    ``result``: a Motion, or (length, D) pose vectors.
    """
    pose_dim = int(torch.as_tensor(target_X).shape[-1])
    if isinstance(result, Motion):
        if result.X.shape[1] != pose_dim:
            raise ValueError(f"method {name!r} must return a Motion of (T, {pose_dim}) pose vectors, got {tuple(result.X.shape)}")
        return result if result.timings else result.with_timing(name, seconds)
    if not isinstance(result, torch.Tensor):
        result = torch.as_tensor(result)
    if result.dim() != 2 or result.shape[0] < 2 or result.shape[1] != pose_dim:
        raise ValueError(f"method {name!r} must return a Motion or (T >= 2, {pose_dim}) pose vectors, got shape {tuple(result.shape)}")
    if not torch.isfinite(result).all():
        raise ValueError(f"method {name!r} returned NaN/Inf pose vectors")
    return context.motion(result, target_X=target_X, timings={name: seconds}, info={"method": name})


# ---- built-in methods ------------------------------------------------------------------------


def interpolate_poses(initial_X, target_X, weights, body_model) -> torch.Tensor:
    """Pose vectors between two poses: translation lerped, every rotation slerped.

    Args:
        initial_X, target_X: (D,) pose vectors of ``body_model``.
        weights: (T,) interpolation weights, 0 = initial, 1 = target.
    Returns:
        (T, D) pose vectors, same dtype as ``initial_X``.
    """
    from pykin_grasp.body import Pose

    start = Pose.from_vector(torch.as_tensor(initial_X), body_model)
    end = Pose.from_vector(torch.as_tensor(target_X, dtype=start.dtype), body_model)
    w = torch.as_tensor(weights, dtype=start.dtype)
    transl = start.transl[None] + w[:, None] * (end.transl - start.transl)[None]
    matrices = rotations.slerp(start.rotation_matrices(), end.rotation_matrices(), w)  # (T, R, 3, 3)
    return torch.cat([transl, rotations.matrix_to_rotation_6d(matrices).flatten(-2)], dim=-1)


def _frame_weights(length: int, dtype=torch.float64) -> torch.Tensor:
    return torch.linspace(0.0, 1.0, length, dtype=dtype) if length > 1 else torch.ones(1, dtype=dtype)


def _timed(name: str, make_X):
    def method(initial_X, target_X, context: MethodContext, length: int) -> Motion:
        started = time.perf_counter()
        X = make_X(initial_X, target_X, context, length)
        seconds = time.perf_counter() - started
        return context.motion(X, target_X=target_X, timings={name: seconds}, info={"method": name})

    method.__name__ = name
    method.__doc__ = make_X.__doc__
    return method


def _interp_X(initial_X, target_X, context: MethodContext, length: int):
    """Linear translation + slerp of every joint rotation, at constant speed."""
    return interpolate_poses(initial_X, target_X, _frame_weights(length), context.body_model)


def _interp_smooth_X(initial_X, target_X, context: MethodContext, length: int):
    """``interp`` eased by smoothstep 3s^2 - 2s^3: zero velocity at both ends."""
    s = _frame_weights(length)
    return interpolate_poses(initial_X, target_X, s * s * (3.0 - 2.0 * s), context.body_model)


def _data_method(initial_X, target_X, context: MethodContext, length: int) -> Motion:
    """The sequence's own motion, contacts and all (the reference of PSKL-J)."""
    if context.reference is None:
        raise ValueError("the 'data' method needs context.reference, the sequence's own motion")
    started = time.perf_counter()
    reference = context.reference
    seconds = time.perf_counter() - started
    return reference.replace(timings={"data": seconds}, info={**reference.info, "method": "data"})


register_method("data", _data_method)
register_method("interp", _timed("interp", _interp_X))
register_method("interp+smooth", _timed("interp+smooth", _interp_smooth_X))

# Methods that higher stages define, imported on first use only (metrics never imports them).
register_lazy("model", "pykin_grasp.model.inbetweener")
for _name in ("interp+p1", "interp+p1+p2", "interp+p1+p2+p3", "model+p1", "model+p1+p2", "model+p1+p2+p3"):
    register_lazy(_name, "pykin_grasp.post.methods")
