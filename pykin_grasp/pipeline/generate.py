"""``generate``: one call from an object on a table to a finished grasping motion.

    from pykin_grasp import generate, generate_many, Placement, GraspRequest
    motion = generate("mug", placement=Placement(distance=1.5, direction=0.5, height=0.8))
    motion.save("mug.npz"); motion.timings   # {"target", "model", "p1", "p2", "clear", "p3", "total"} s
    motions = generate_many([GraspRequest("mug", seed=s) for s in range(16)])   # one model forward

The stages, each the library's own function (``docs/DESIGN.md``, the flow of data):
1. the scene: ``objects.load`` and ``objects.place_on_table`` (or the caller's ``objects.Scene``);
2. the target grasp pose: ``grasp.target_pose`` (a best effort, ``report.reached`` False, is kept,
   warned about with :class:`UnreachedGraspWarning` and recorded in ``motion.info``);
3. the length: forced, or :data:`length.DEFAULT_LENGTH_RULE` of the distance and turn to cover;
4. the in-between: the shipped model (``model.load_default``), all requests in one batched
   forward, in the canonical start frame it was trained in (the start root above the origin at
   heading 0) and moved back to the world;
5. post-processing, stage by stage in the order asked: p1 (mean filter), p2 (foot skating) and
   clear (the body out of the furniture, ``post.clear_scene``) per motion
   (``post.methods.post_process``), p3 (hand refinement) over all motions of the call
   at once (``post.refine_hands``: their finger optimisations as one).

Every request is checked before any stage runs, so bad input costs nothing and no half-made
motion is ever returned.
"""

from __future__ import annotations

import math
import os
import time
import warnings
import weakref
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from pykin_grasp._devices import check_device
from pykin_grasp.pipeline.length import DEFAULT_LENGTH_RULE, LengthRule, length_features

__all__ = ["BeyondTrainingDataWarning", "GraspRequest", "Placement", "STEPS", "SUPPORTED_DISTANCE_M", "SUPPORTED_HEIGHT_M", "UnreachedGraspWarning", "generate", "generate_many", "load_body"]

STEPS = ("p1", "p2", "clear", "p3")


class BeyondTrainingDataWarning(UserWarning):
    """The request is inside what the pipeline accepts but outside what the shipped model's
    training data covers (``motion.info["beyond_training_data"]`` names what)."""


class UnreachedGraspWarning(UserWarning):
    """The target pose is a best effort (``grasp.GraspReport.reached`` is False): the motion is
    made anyway and ``motion.info["reached"]`` says so."""


# The requests the pipeline accepts: the walk (object distance from the start, m) and the
# furniture's top (m). Inside them but beyond the training data is warned about
# (``BeyondTrainingDataWarning``) and named in ``motion.info["beyond_training_data"]``.
SUPPORTED_DISTANCE_M = (0.0, 6.0)
SUPPORTED_HEIGHT_M = (0.0, 2.0)


@dataclass(frozen=True)
class Placement:
    """Where the object stands, around the character's start at the world origin (facing −Y).

    Attributes (None: drawn from the request's seed, as ``objects.place_on_table`` draws them):
        distance: horizontal distance of the object's centre from the origin, m.
        direction: radians about +Z from the facing −Y (0 ahead, +π/2 the character's left).
        height: the table top's height above the ground, m.
        yaw: the object's rotation about +Z on the table, radians.
        kind: the furniture under the object, one of ``objects.FURNITURE_KINDS``: "table" (a top
            on four legs, the default), "counter" (a closed block) or "shelf" (a board); its
            sizes are drawn from the request's seed.
    """

    distance: float | None = None
    direction: float | None = None
    height: float | None = None
    yaw: float | None = None
    kind: str = "table"

    def __post_init__(self):
        from pykin_grasp.objects import FURNITURE_KINDS

        if self.kind not in FURNITURE_KINDS:
            raise ValueError(f"Placement.kind must be one of {FURNITURE_KINDS}, got {self.kind!r}")
        for name in ("distance", "direction", "height", "yaw"):
            value = getattr(self, name)
            if value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
                raise TypeError(f"Placement.{name} must be a number or None, got {type(value).__name__}")
            if not math.isfinite(float(value)):
                raise ValueError(f"Placement.{name} must be finite, got {value}")
            object.__setattr__(self, name, float(value))
        low, high = SUPPORTED_DISTANCE_M
        if self.distance is not None and not low < self.distance <= high:
            raise ValueError(
                f"Placement.distance must be in ({low:g}, {high:g}] m (the walk the motion model makes), got {self.distance}"
            )
        low, high = SUPPORTED_HEIGHT_M
        if self.height is not None and not low < self.height <= high:
            raise ValueError(f"Placement.height must be in ({low:g}, {high:g}] m (a top within a person's reach), got {self.height}")


@dataclass(frozen=True)
class GraspRequest:
    """One motion to make (``generate_many``); the fields mean what ``generate``'s arguments do.

    object: a library name, a mesh path or an ``objects.GraspObject`` (None with a Scene).
    placement: a :class:`Placement`, a ready ``objects.Scene``, or None (all drawn from ``seed``).
    shape: (S,) the body shape, None = the body model's default.
    init_pose: the start, an unbatched ``body.Pose``; None = standing at the origin, heading 0.
    length: frames T, None = the length rule. seed: the placement draws and the target pose.
    """

    object: Any = None
    placement: Any = None
    shape: torch.Tensor | None = None
    init_pose: Any = None
    length: int | None = None
    seed: int = 0


@dataclass
class _Prepared:
    """A checked request with everything the stages need."""

    grasp_object: Any
    object_ref: Any
    scene: Any
    shape: torch.Tensor
    init_pose: Any
    init_X: torch.Tensor
    forced_length: int | None
    seed: int
    beyond_training_data: tuple[str, ...] = ()


# ---- loading, once per process -------------------------------------------------------------

_BODIES: dict[tuple[str, str], Any] = {}


def load_body(body="anny", device: str | torch.device = "cpu"):
    """The body model ``body`` names ("anny", "smplx"), loaded once per process and device (so
    the model and the grasp rig cached for it are found again); a loaded model is returned as is."""
    from pykin_grasp import body as body_module

    if isinstance(body, body_module.BodyModel):
        return body
    if not isinstance(body, str):
        raise TypeError(f"body must be a body-model name {body_module.BACKENDS} or a loaded body.BodyModel, got {type(body).__name__}")
    if body not in body_module.BACKENDS:
        raise ValueError(f"unknown body model {body!r}: expected one of {body_module.BACKENDS} or a loaded body.BodyModel")
    key = (body, str(device))
    if key not in _BODIES:
        _BODIES[key] = body_module.load(body, device=device)
    return _BODIES[key]


def _inbetweener(body_model, device, given=None):
    """``given`` (an ``model.InBetweener`` for ``body_model``), else the shipped model, which
    ``model.load_default`` keeps per body model."""
    from pykin_grasp import model

    if given is not None:
        if not isinstance(given, model.InBetweener):
            raise TypeError(f"model must be a model.InBetweener (model.load(path, body_model)) or None, got {type(given).__name__}")
        if given.body_model is not body_model:
            raise ValueError("model was loaded for another body model: pass the same one as body= (model.load(path, body_model))")
        return given
    if body_model.backend != "anny":
        raise ValueError(
            f"the shipped model is for Anny; for {body_model.backend!r} train one (pykin-grasp train) and pass it as "
            "model=model.load(path, body_model)"
        )
    return model.load_default(body_model, device)


# ---- checking a request ----------------------------------------------------------------------


def _object_of(value):
    """(GraspObject, ObjectRef without pose) of a library name, a mesh path or a GraspObject."""
    from pykin_grasp import objects
    from pykin_grasp.motion import ObjectRef

    if isinstance(value, objects.GraspObject):
        grasp_object = value
    elif isinstance(value, (str, os.PathLike)):
        grasp_object = objects.load(value)  # its ValueError names the known objects / the bad file
    else:
        raise TypeError(f"object must be a library name {objects.names()}, a mesh path or an objects.GraspObject, got {type(value).__name__}")
    if grasp_object.source is not None:
        ref = ObjectRef(name=grasp_object.name, source="file", seed=grasp_object.seed, mesh_path=str(Path(grasp_object.source).resolve()))
    elif grasp_object.name in objects.LIBRARY:
        ref = ObjectRef(name=grasp_object.name, source="procedural", seed=grasp_object.seed)
    else:
        raise ValueError(
            f"object {grasp_object.name!r} has no file and no library name, so a saved motion could not name it: "
            "save the mesh to a file and pass its path"
        )
    return grasp_object, ref


def _scene_of(request: GraspRequest):
    """(GraspObject, ObjectRef with the placement, Scene) of a request."""
    from pykin_grasp import objects
    from pykin_grasp.motion import ObjectRef

    placement = request.placement
    if isinstance(placement, objects.Scene):
        grasp_object, ref = _object_of(placement.obj)
        if request.object is not None:
            given = request.object if isinstance(request.object, objects.GraspObject) else None
            if given is not None and given is not placement.obj:
                raise ValueError("object and scene name different objects: pass scene= alone, or the scene's own obj")
            if given is None and _object_of(request.object)[1].key() != ref.key():
                raise ValueError(f"object {request.object!r} is not the scene's object {placement.obj.name!r}: pass scene= alone")
        scene = placement
    else:
        if placement is None:
            placement = Placement()
        if not isinstance(placement, Placement):
            raise TypeError(f"placement must be a pipeline.Placement, an objects.Scene or None, got {type(placement).__name__}")
        if request.object is None:
            raise ValueError("object is required unless a ready scene is given")
        grasp_object, ref = _object_of(request.object)
        scene = objects.place_on_table(
            grasp_object, placement.distance, placement.direction, placement.height, placement.yaw, seed=request.seed, kind=placement.kind
        )
    ref = ObjectRef(name=ref.name, source=ref.source, seed=ref.seed, mesh_path=ref.mesh_path, pose=scene.object_pose)
    return grasp_object, ref, scene


@dataclass(frozen=True)
class _Character:
    """What the pipeline needs of one body shape, computed once: its shaped body, the canonical
    start (``docs/DESIGN.md``: the standing pose, root above the origin, heading 0) and the root
    joint's position at transl 0, (3,) float64."""

    shaped: Any
    start: Any
    root_rest: torch.Tensor


# Per (body model, shape): building one costs a few body forwards (0.1-0.2 s), repeated per
# request otherwise. The weak reference keeps a new model that reuses a dead one's id() from
# getting its entry; the oldest entries go first past _CHARACTER_CACHE_SIZE.
_CHARACTERS: dict[tuple[int, bytes], tuple[weakref.ref, _Character]] = {}
_CHARACTER_CACHE_SIZE = 64


def _character(body_model, shape: torch.Tensor) -> _Character:
    from pykin_grasp.body import Pose

    key = (id(body_model), shape.detach().cpu().numpy().tobytes())
    cached = _CHARACTERS.get(key)
    if cached is not None and cached[0]() is body_model:
        return cached[1]
    with torch.no_grad():
        shaped = body_model.with_shape(shape)
        root_rest = shaped.forward(body_model.rest_pose()).joints[0].double()
        pose = body_model.standing_pose(shape)
        root = shaped.forward(pose).joints[0]
    transl = pose.transl.clone()
    transl[:2] -= root[:2]
    character = _Character(shaped, Pose(transl, pose.root_orient, pose.body_pose, pose.hand_pose), root_rest)
    if len(_CHARACTERS) >= _CHARACTER_CACHE_SIZE:
        _CHARACTERS.pop(next(iter(_CHARACTERS)))
    _CHARACTERS[key] = (weakref.ref(body_model), character)
    return character


def _prepare(request: GraspRequest, body_model, pose_dim: int, max_length: int, steps: tuple[str, ...], index: int) -> _Prepared:
    from pykin_grasp.body import Pose

    where = "" if index < 0 else f"request {index}: "
    try:
        if not isinstance(request, GraspRequest):
            raise TypeError(f"a request must be a pipeline.GraspRequest, got {type(request).__name__}")
        seed = request.seed
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise TypeError(f"seed must be an int >= 0, got {seed!r}")
        shape = body_model.default_shape()[0] if request.shape is None else request.shape
        if not isinstance(shape, torch.Tensor) or not shape.is_floating_point():
            raise TypeError(f"shape must be a floating-point tensor ({body_model.shape_size},), got {type(shape).__name__}")
        if shape.dim() == 2 and shape.shape[0] == 1:
            shape = shape[0]
        if tuple(shape.shape) != (body_model.shape_size,):
            raise ValueError(f"shape must have shape ({body_model.shape_size},), got {tuple(shape.shape)}")
        if not torch.isfinite(shape).all():
            raise ValueError("shape holds NaN or Inf")
        shape = shape.to(body_model.dtype)
        length = request.length
        if length is not None:
            if isinstance(length, bool) or not isinstance(length, (int, np.integer)):
                raise TypeError(f"length must be an int number of frames or None, got {type(length).__name__}")
            if not 2 <= int(length) <= max_length:
                raise ValueError(f"length must lie in [2, {max_length}] frames (the model's range), got {length}")
            length = int(length)
        if "p3" in steps:
            from pykin_grasp.post import HandRefinementSettings

            needed = HandRefinementSettings().frames + 1
            if length is not None and length < needed:
                raise ValueError(f"p3 refines the last {needed - 1} frames and needs length >= {needed}, got {length}")
        if request.init_pose is None:
            init_pose = _character(body_model, shape).start
        else:
            init_pose = request.init_pose
            if not isinstance(init_pose, Pose):
                raise TypeError(f"init_pose must be a body.Pose or None, got {type(init_pose).__name__}")
            if init_pose.batch_shape != ():
                raise ValueError(f"init_pose must be one pose (no leading dims), got batch shape {tuple(init_pose.batch_shape)}")
            init_pose.check_finite()
            init_pose = init_pose.to(body_model.dtype)
        init_X = init_pose.to_vector().detach()
        if init_X.shape != (pose_dim,):
            raise ValueError(f"init_pose is not a pose of the {body_model.backend!r} body: its vector has {init_X.shape[0]} numbers, not {pose_dim}")
        grasp_object, ref, scene = _scene_of(request)
    except (TypeError, ValueError) as error:
        if not where:
            raise
        raise type(error)(f"{where}{error}") from error
    beyond = _beyond_training_data(scene, init_X)
    if beyond:
        warnings.warn(f"{where}the request lies beyond the training data: {'; '.join(beyond)}", BeyondTrainingDataWarning, stacklevel=4)
    return _Prepared(grasp_object, ref, scene, shape, init_pose, init_X, length, int(seed), beyond)


def _beyond_training_data(scene, init_X: torch.Tensor) -> tuple[str, ...]:
    """What of a request lies outside the procedural training data's ranges (the walk from the
    start root to the object, the furniture's height), in words; empty if nothing does."""
    from pykin_grasp.data.procedural import ProceduralSettings

    settings = ProceduralSettings()
    found = []
    distance = float(np.hypot(*(scene.object_center()[:2] - init_X[:2].double().cpu().numpy())))
    low, high = settings.start_distance
    if not low <= distance <= high:
        found.append(f"a walk of {distance:.2f} m to the object (the data covers {low:g}-{high:g} m)")
    if scene.table is not None:
        low, high = settings.table_height
        if not low <= scene.table.height <= high:
            found.append(f"a {scene.table.height:.2f} m top (the data covers {low:g}-{high:g} m)")
    return tuple(found)


def _check_steps(steps) -> tuple[str, ...]:
    if isinstance(steps, str) or not isinstance(steps, (tuple, list)):
        raise TypeError(f"steps must be a tuple of post-processing stages from {STEPS}, e.g. ('p1', 'p2'), got {steps!r}")
    steps = tuple(steps)
    unknown = [s for s in steps if s not in STEPS]
    if unknown:
        raise ValueError(f"unknown post-processing stage(s) {unknown}: expected a subset of {STEPS}")
    if len(set(steps)) != len(steps):
        raise ValueError(f"steps must name each stage once, got {steps}")
    # the clearance moves the body out of the furniture after the feet are planted (p2) and
    # before the hand is refined on the object (p3), which it would otherwise undo
    order = [s for s in STEPS if s in steps]
    if "clear" in steps and [s for s in steps if s in ("p2", "clear", "p3")] != [s for s in order if s in ("p2", "clear", "p3")]:
        raise ValueError(f"'clear' runs after 'p2' and before 'p3', got the order {steps}")
    return steps


# ---- the start frame the model was trained in -----------------------------------------------


@dataclass(frozen=True)
class _StartFrame:
    """The rigid motion from the world to the canonical start frame: x -> R(-ψ0) (x - (p0x, p0y, 0))."""

    origin: torch.Tensor  # (3,) float64: (p0x, p0y, 0)
    heading: float
    root_rest: torch.Tensor  # (3,) float64: the root joint at transl 0

    @classmethod
    def of(cls, init_X: torch.Tensor, root_rest: torch.Tensor) -> "_StartFrame":
        """The start frame of the initial pose vector (D,) of a character whose root joint is at
        ``root_rest`` (3,) for transl 0."""
        from pykin_grasp import rotations

        X = init_X.double()
        origin = torch.cat([X[:2] + root_rest[:2], torch.zeros(1, dtype=torch.float64)])
        heading = float(rotations.yaw_of_matrix(rotations.rotation_6d_to_matrix(X[3:9])))
        return cls(origin, heading, root_rest)

    @property
    def is_identity(self) -> bool:
        return bool(self.origin.abs().max() < 1e-9 and abs(self.heading) < 1e-9)

    def _apply(self, X: torch.Tensor, turn: torch.Tensor, before: torch.Tensor, after: torch.Tensor) -> torch.Tensor:
        from pykin_grasp import rotations

        X = X.double()
        root = X[..., :3] + self.root_rest
        transl = (root + before) @ turn.T + after - self.root_rest
        orient = turn @ rotations.rotation_6d_to_matrix(X[..., 3:9])
        return torch.cat([transl, rotations.matrix_to_rotation_6d(orient), X[..., 9:]], dim=-1)

    def to_start(self, X: torch.Tensor) -> torch.Tensor:
        """World pose vectors (..., D) -> the start frame, float64."""
        from pykin_grasp import rotations

        turn = rotations.yaw_matrix(torch.tensor(-self.heading, dtype=torch.float64))
        return self._apply(X, turn, -self.origin, torch.zeros(3, dtype=torch.float64))

    def to_world_X(self, X: torch.Tensor) -> torch.Tensor:
        """Start-frame pose vectors (..., D) -> the world, float64."""
        from pykin_grasp import rotations

        turn = rotations.yaw_matrix(torch.tensor(self.heading, dtype=torch.float64))
        return self._apply(X, turn, torch.zeros(3, dtype=torch.float64), self.origin)

    def to_world_points(self, points: torch.Tensor) -> torch.Tensor:
        """Start-frame points (..., 3) -> the world, float64."""
        from pykin_grasp import rotations

        turn = rotations.yaw_matrix(torch.tensor(self.heading, dtype=torch.float64))
        return points.double() @ turn.T + self.origin


# ---- the pipeline ------------------------------------------------------------------------------


def _placement_info(scene) -> dict[str, float | None]:
    """The placement a scene realises (what ``Placement`` would give it), for ``motion.info``."""
    centre = scene.object_center()
    rotation = scene.object_pose[:3, :3]
    return {
        "distance": float(np.hypot(centre[0], centre[1])),
        "direction": float(math.atan2(centre[0], -centre[1])),
        "height": None if scene.table is None else float(scene.table.height),
        "yaw": float(math.atan2(rotation[1, 0], rotation[0, 0])),
    }


def _motion_info(p: _Prepared, report, steps: tuple[str, ...], length: dict, device) -> dict[str, Any]:
    """``motion.info`` of a finished request (JSON-able): what was asked and what came of it."""
    return {
        "method": "+".join(("model",) + steps),
        "object": p.object_ref.name,
        "object_source": p.object_ref.source,
        "placement": _placement_info(p.scene),
        "reached": bool(report.reached),
        "fingers_in_contact": int(report.fingers_in_contact),
        "target_penetration_cm3": float(report.penetration_exact_cm3),
        "length": length,
        "steps": list(steps),
        "seed": p.seed,
        "device": str(device),
        "beyond_training_data": list(p.beyond_training_data),
    }


class _Progress:
    """A tqdm bar over the stages (or nothing)."""

    def __init__(self, total: int, enabled: bool):
        self.bar = None
        if enabled:
            from tqdm.auto import tqdm

            self.bar = tqdm(total=total, desc="generate", unit="stage")

    def stage(self, name: str) -> None:
        if self.bar is not None:
            self.bar.set_postfix_str(name)

    def done(self, count: int = 1) -> None:
        if self.bar is not None:
            self.bar.update(count)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _run(requests: Sequence[GraspRequest], body, steps, device, progress: bool, length_rule: LengthRule, single: bool, model=None) -> list:
    from pykin_grasp import grasp
    from pykin_grasp.model.scene import SceneInputs, scene_in_frame
    from pykin_grasp.motion import BodyRef, MethodContext
    from pykin_grasp.post.hand import refine_hands
    from pykin_grasp.post.methods import post_process

    if not isinstance(length_rule, LengthRule):
        raise TypeError(f"length_rule must be a pipeline.LengthRule, got {type(length_rule).__name__}")
    steps = _check_steps(steps)
    device = check_device(device)
    started_all = time.perf_counter()
    # the body model on the CPU, where the target pose and p1-p3 run (their queries are the
    # compiled core's, on numpy arrays); only the in-betweening network goes to `device` (an
    # InBetweener keeps its own copy of the body model there and returns its motions on the CPU)
    body_model = load_body(body, "cpu")
    if str(body_model.device) != "cpu":
        raise ValueError(
            f"body must be a body model on the CPU (the target pose and p1-p3 run there), got one on {body_model.device}; "
            "device= places the in-betweening model"
        )
    inbetweener = _inbetweener(body_model, device, model)
    max_length = int(inbetweener.config.max_length)
    pose_dim = int(inbetweener.network.pose_dim)
    prepared = [_prepare(r, body_model, pose_dim, max_length, steps, -1 if single else i) for i, r in enumerate(requests)]
    B = len(prepared)
    bar = _Progress(B * (1 + len(steps)) + 1, progress)
    try:
        # 1. target poses: the candidates of all requests optimised as one batch
        bar.stage("target")
        started = time.perf_counter()
        targets = grasp.target_poses(
            body_model, [grasp.TargetRequest(p.scene, shape=p.shape, init_pose=p.init_pose, seed=p.seed) for p in prepared]
        )
        target_seconds = [(time.perf_counter() - started) / B] * B
        bar.done(B)

        # 2. lengths, then one batched forward of the model in the start frame
        bar.stage("model")
        started = time.perf_counter()
        frames, length_info = [], []
        starts, initial, final, scenes = [], [], [], []
        for p, target in zip(prepared, targets):
            target_X = target.pose.to_vector().detach().to(body_model.dtype)
            features = length_features(p.init_X, target_X)
            T = p.forced_length if p.forced_length is not None else length_rule.frames(features, max_length)
            if "p3" in steps and p.forced_length is None:
                from pykin_grasp.post import HandRefinementSettings

                T = max(T, HandRefinementSettings().frames + 1)
            frames.append(T)
            length_info.append(
                {
                    "frames": T,
                    "rule": "forced" if p.forced_length is not None else "fitted",
                    "distance_m": features.distance,
                    "turn_rad": features.turn,
                    "fitted_rule": length_rule.describe(),
                }
            )
            frame = _StartFrame.of(p.init_X, _character(body_model, p.shape).root_rest)
            starts.append(frame)
            initial.append(p.init_X if frame.is_identity else frame.to_start(p.init_X))
            final.append(target_X if frame.is_identity else frame.to_start(target_X))
            # the model sees the request's furniture and object where they are in its start frame
            scenes.append(SceneInputs.of(*scene_in_frame(p.scene.table, p.scene.object_pose, frame.origin.numpy(), frame.heading)))
        with torch.no_grad():
            generated = inbetweener.generate(
                torch.stack(initial).float(), torch.stack(final).float(), None, frames, shape=torch.stack([p.shape for p in prepared]), scene=scenes
            )
        model_share = (time.perf_counter() - started) / B
        bar.done()

        # 3. back to the world, into each request's scene, and the post-processing stages: p1 and
        # p2 per motion, p3 batched over all of them (``post.refine_hands``: one optimisation)
        motions, contexts, timings = [], [], []
        for b, (p, target, motion) in enumerate(zip(prepared, targets, generated)):
            frame = starts[b]
            target_X = target.pose.to_vector().detach().float()
            if not frame.is_identity:
                motion = motion.replace(X=frame.to_world_X(motion.X).float(), joints=frame.to_world_points(motion.joints).float(), target_X=target_X)
            body_ref = BodyRef(backend=body_model.backend, shape=p.shape.float().cpu().numpy(), gender=str(getattr(body_model, "gender", None) or "neutral"))
            with torch.no_grad():
                contexts.append(
                    MethodContext(
                        body_model=body_model,
                        body=body_ref,
                        shaped_body=_character(body_model, p.shape).shaped,
                        object=p.object_ref,
                        grasp_object=p.grasp_object,
                        table=p.scene.table,
                    )
                )
            motions.append(motion.replace(body=body_ref, object=p.object_ref, table=p.scene.table, target_X=target_X))
            timings.append({"target": target_seconds[b], "model": model_share})
        for stage in steps:
            bar.stage(stage)
            if stage == "p3":
                started = time.perf_counter()
                with torch.no_grad():
                    motions = refine_hands(
                        motions, [c.grasp_object for c in contexts], bodies=[c.shaped_body for c in contexts]
                    )
                share = (time.perf_counter() - started) / B
                for timing in timings:
                    timing[stage] = share
                bar.done(B)
                continue
            for b, context in enumerate(contexts):
                started = time.perf_counter()
                with torch.no_grad():
                    motions[b] = post_process(motions[b], (stage,), context)
                timings[b][stage] = time.perf_counter() - started
                bar.done()
        for b, (p, target) in enumerate(zip(prepared, targets)):
            timing = timings[b]
            timing["total"] = sum(timing.values())
            report = target.report
            info = _motion_info(p, report, steps, length_info[b], device)
            if not report.reached:
                where = "" if single else f"request {b}: "
                warnings.warn(
                    f"{where}the target pose of {p.object_ref.name!r} is a best effort ({report.fingers_in_contact} fingers in contact, "
                    f"{report.penetration_exact_cm3:.2f} cm^3 inside the object); motion.info['reached'] is False",
                    UnreachedGraspWarning,
                    stacklevel=3,
                )
            motions[b] = motions[b].replace(timings=timing, info=info)
    finally:
        bar.close()
    if single:
        # One request: its total is the whole call's wall time (loading and checks included).
        motions[0] = motions[0].replace(timings={**motions[0].timings, "total": time.perf_counter() - started_all})
    return motions


def generate(
    object=None,
    *,
    placement: Placement | None = None,
    scene=None,
    body="anny",
    shape: torch.Tensor | None = None,
    init_pose=None,
    length: int | None = None,
    steps: Sequence[str] = STEPS,
    device: str | torch.device = "cpu",
    seed: int = 0,
    progress: bool = False,
    length_rule: LengthRule = DEFAULT_LENGTH_RULE,
    model=None,
):
    """A whole-body grasping motion of ``object``: target pose, in-between, post-processing.

    Args:
        object: a library name (``objects.names()``; its default variant ``objects.load(name)``),
            a mesh file path, or an ``objects.GraspObject``; may be left out when ``scene`` is given.
        placement: a :class:`Placement` around the origin (None: every value drawn from ``seed``).
        scene: a ready ``objects.Scene`` instead of ``placement`` (not both).
        body: "anny" (default) or "smplx", or a loaded ``body.BodyModel``.
        shape: (S,) the body shape; None = ``body_model.default_shape()``.
        init_pose: the start, an unbatched ``body.Pose`` in the world; None = the standing pose
            with its root above the origin at heading 0 (the canonical start frame).
        length: frames T in [2, the model's max_length]; None = ``length_rule`` of the distance
            and turn from the start to the target pose (at least 16 frames with p3).
        steps: post-processing stages, a subset of ("p1", "p2", "clear", "p3"), in the order to
            run them ("clear": the body moved out of the furniture's solids, after p2).
        device: where the in-betweening model runs ("cuda" for a GPU); the target pose and
            p1-p3 run on the CPU, in the compiled geometry core, and the Motion is on the CPU.
            seed: the placement draws and the target pose's choice among equal candidates.
            progress: a tqdm bar over the stages.
        length_rule: the :class:`length.LengthRule` used when ``length`` is None.
        model: a ``model.InBetweener`` for ``body`` (e.g. ``model.load(path, body_model)``);
            None = the shipped model (Anny only).
    Returns:
        a ``motion.Motion`` of T frames at 30 fps: ``X`` (T, D), ``joints`` (T, J, 3), foot
        ``contacts`` (T, 2), ``target_X`` the target pose, ``object`` its ObjectRef and placement,
        ``table``; ``timings`` seconds of "target", "model", each step and "total" (the call);
        ``info`` the object, the realised placement, ``reached``, the length and its rule.
    Raises:
        ValueError: an unknown object name, a mesh ``objects.load`` refuses, both ``placement``
            and ``scene``, a NaN pose or shape, a length outside the model's range, an unknown
            step, an unreachable placement (``grasp.target_pose``'s error).
        TypeError: arguments of the wrong kind.
    """
    if placement is not None and scene is not None:
        raise ValueError("pass placement= or scene=, not both")
    if scene is not None:
        from pykin_grasp import objects

        if not isinstance(scene, objects.Scene):
            raise TypeError(f"scene must be an objects.Scene, got {type(scene).__name__}")
    if object is None and scene is None:
        raise ValueError("object is required unless a ready scene is given")
    request = GraspRequest(object=object, placement=scene if scene is not None else placement, shape=shape, init_pose=init_pose, length=length, seed=seed)
    return _run([request], body, steps, device, progress, length_rule, single=True, model=model)[0]


def generate_many(
    requests: Sequence[GraspRequest],
    *,
    body="anny",
    steps: Sequence[str] = STEPS,
    device: str | torch.device = "cpu",
    progress: bool = False,
    length_rule: LengthRule = DEFAULT_LENGTH_RULE,
    model=None,
) -> list:
    """Motions for several requests (:class:`GraspRequest`), sharing the body model and one batched
    forward of the model (motions of different lengths are padded and masked inside it).
    ``body``, ``steps``, ``device``, ``progress``, ``length_rule`` and ``model`` as in ``generate``.

    The target poses are optimised as one batch (``grasp.target_poses``), p3 too
    (``post.refine_hands``); p1 and p2 run per request. Each Motion is what ``generate`` gives for its request, within float
    tolerance; its ``timings["target"]``, ``timings["model"]`` and ``timings["p3"]`` are its
    shares of the batched target poses, forward and p3, and ``"total"`` the sum of its stages.

    Raises:
        ValueError / TypeError: as ``generate``, the message naming the request; every request is
        checked before any stage runs.
    """
    if isinstance(requests, GraspRequest) or not isinstance(requests, Sequence) or isinstance(requests, str):
        raise TypeError(f"requests must be a list of pipeline.GraspRequest, got {type(requests).__name__}")
    if len(requests) == 0:
        raise ValueError("requests must hold at least one GraspRequest")
    return _run(list(requests), body, steps, device, progress, length_rule, single=False, model=model)
