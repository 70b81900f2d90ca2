"""Input checks shared by the metric functions: arrays (or torch tensors) of a stated shape."""

from __future__ import annotations

import numpy as np


def as_float_array(name: str, value, shape: tuple, *, min_frames: int | None = None, frame_axis: int = 0) -> np.ndarray:
    """``value`` as a float64 array of ``shape`` (an int fixes that axis' size, None allows any).

    Raises TypeError for non-numeric input, ValueError for a wrong shape, NaN/Inf, or fewer than
    ``min_frames`` entries along ``frame_axis``.
    """
    if hasattr(value, "detach"):  # a torch tensor
        value = value.detach().cpu().numpy()
    try:
        array = np.asarray(value)
    except Exception as error:  # ragged lists and the like
        raise TypeError(f"{name} must be a numeric array of shape {_describe(shape)}: {error}") from error
    if array.dtype.kind not in "fiu":
        raise TypeError(f"{name} must be a numeric array of shape {_describe(shape)}, got dtype {array.dtype}")
    if array.ndim != len(shape) or any(s is not None and a != s for a, s in zip(array.shape, shape)):
        raise ValueError(f"{name} must have shape {_describe(shape)}, got {array.shape}")
    array = array.astype(np.float64, copy=False)
    if not np.isfinite(array).all():
        raise ValueError(f"{name} must be finite (found NaN or Inf)")
    if min_frames is not None and array.shape[frame_axis] < min_frames:
        raise ValueError(
            f"{name} needs at least {min_frames} frames along axis {frame_axis}, got {array.shape[frame_axis]}"
        )
    return array


def as_index_list(name: str, value, upper: int) -> np.ndarray:
    """A non-empty 1-D integer index array with entries in [0, upper)."""
    array = np.asarray(value)
    if array.ndim != 1 or array.size == 0 or array.dtype.kind not in "iu":
        raise ValueError(f"{name} must be a non-empty 1-D list of integer joint indices, got {value!r}")
    if array.min() < 0 or array.max() >= upper:
        raise ValueError(f"{name} must index joints in [0, {upper}), got range [{array.min()}, {array.max()}]")
    return array.astype(np.int64)


def check_fps(fps: float) -> float:
    if not isinstance(fps, (int, float)) or isinstance(fps, bool) or not np.isfinite(fps) or fps <= 0:
        raise ValueError(f"fps must be a finite number > 0 (frames per second), got {fps!r}")
    return float(fps)


def _describe(shape: tuple) -> str:
    return "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
