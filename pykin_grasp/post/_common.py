"""What the post-processing stages share: the pose layout of a Motion as rotation matrices, and
one ShapedBody per character (posing the same character again skips its shape work)."""

from __future__ import annotations

import weakref

import numpy as np
import torch

from pykin_grasp import rotations
from pykin_grasp.body.model import BODY_ROLES, HAND_ROLES, ROLE_PARENTS, ROLES
from pykin_grasp.motion import Motion

BODY_COUNT = len(BODY_ROLES) - 1
ROTATION_COUNT = 1 + BODY_COUNT + len(HAND_ROLES)
POSE_SIZE = 9 + 6 * (BODY_COUNT + len(HAND_ROLES))
PARENTS = tuple(ROLE_PARENTS)


def check_motion(motion, stage: str) -> Motion:
    """``motion`` itself, or a TypeError/ValueError naming what ``stage`` expects."""
    if not isinstance(motion, Motion):
        raise TypeError(f"{stage} takes a pykin_grasp.motion.Motion, got {type(motion).__name__}")
    if motion.X.shape[1] != POSE_SIZE or motion.joints.shape[1] != len(ROLES):
        raise ValueError(
            f"{stage} needs pose vectors (T, {POSE_SIZE}) and joints (T, {len(ROLES)}, 3) of the body roles, "
            f"got {tuple(motion.X.shape)} and {tuple(motion.joints.shape)}"
        )
    return motion


def slot_columns(slot: int) -> slice:
    """The 6 columns of X holding rotation slot ``slot`` (0 = root; joint j < 37 is slot j)."""
    return slice(3 + 6 * slot, 9 + 6 * slot)


def local_rotations(X: torch.Tensor) -> np.ndarray:
    """(T, R, 3, 3) float64 local rotations of pose vectors (T, D)."""
    six_d = X[:, 3:].double().reshape(X.shape[0], ROTATION_COUNT, 6)
    return rotations.rotation_6d_to_matrix(six_d).numpy()


def filter_rows(values: np.ndarray, size: int, rotation: bool = False) -> np.ndarray:
    """Centred mean filter of ``size`` (odd) frames along axis 0 of (T, ...) values, the window
    shrunk symmetrically near the ends so that the first and last frames stay exactly as they
    are; with ``rotation`` the values are (T, ..., 3, 3) rotations and each average is
    re-orthonormalised (the 6D Gram-Schmidt projection)."""
    values = np.asarray(values, dtype=np.float64)
    count = len(values)
    half = size // 2
    cumulative = np.concatenate([np.zeros((1,) + values.shape[1:]), np.cumsum(values, axis=0)])
    reach = np.minimum(np.minimum(np.arange(count), count - 1 - np.arange(count)), half)
    start, stop = np.arange(count) - reach, np.arange(count) + reach + 1
    shape = (count,) + (1,) * (values.ndim - 1)
    out = (cumulative[stop] - cumulative[start]) / (stop - start).reshape(shape)
    if rotation:
        out = rotations.orthonormalize(out)
    # single-frame windows are the frames themselves, exactly (not a sum's rounding)
    out[reach == 0] = values[reach == 0]
    return out


_SHAPED: dict[tuple[int, bytes], tuple[weakref.ref, object]] = {}


def shaped_body(motion: Motion, body=None):
    """A ``ShapedBody`` of the motion's character.

    ``body``: a ``ShapedBody`` (used as is), a ``BodyModel`` of the motion's backend, or None
    (``motion.body.load()``). One ShapedBody is kept per (body model, shape).
    """
    from pykin_grasp.body import BodyModel, ShapedBody

    if isinstance(body, ShapedBody):
        return body
    if body is None:
        body = _body_model(motion.body)
    if not isinstance(body, BodyModel):
        raise TypeError(f"body must be a body.BodyModel, a body.ShapedBody or None, got {type(body).__name__}")
    if body.backend != motion.body.backend:
        raise ValueError(f"the motion is for a {motion.body.backend!r} body, the body model given is {body.backend!r}")
    key = (id(body), motion.body.shape.tobytes())
    cached = _SHAPED.get(key)
    if cached is not None and cached[0]() is body:
        return cached[1]
    with torch.no_grad():
        shaped = body.with_shape(motion.body.shape_tensor(body.dtype).to(body.device))
    _SHAPED[key] = (weakref.ref(body), shaped)
    return shaped


_MODELS: dict[tuple, object] = {}


def _body_model(ref):
    key = (ref.backend, ref.gender, ref.model_path)
    if key not in _MODELS:
        _MODELS[key] = ref.load()
    return _MODELS[key]


def joints_of(shaped, X: torch.Tensor) -> torch.Tensor:
    """(T, J, 3) float32 joints of pose vectors (T, D) through the body model's forward."""
    from pykin_grasp.body import Pose

    model = shaped.model
    with torch.no_grad():
        pose = Pose.from_vector(X.to(dtype=model.dtype, device=model.device), model)
        return shaped.forward(pose).joints.float().cpu()
