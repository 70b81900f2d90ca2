"""Input checks shared by the geometry wrappers: the Rust core takes C-contiguous, aligned,
native-endian float32/float64 coordinates and int64 faces; everything else is converted here
(copying only when needed) or rejected with a message naming what was expected."""

from __future__ import annotations

import numpy as np



def _native_contiguous(array: np.ndarray) -> np.ndarray:
    if not array.dtype.isnative:
        array = array.astype(array.dtype.newbyteorder("="))
    # No copy when the array is already C-contiguous and aligned.
    return np.require(array, requirements=("C_CONTIGUOUS", "ALIGNED"))


def as_coordinates(name: str, value, trailing_shape: str = "(N, 3)", ndim: int = 2) -> np.ndarray:
    """``value`` as a C-contiguous float32/float64 array of ``ndim`` dims ending in 3.

    Raises:
        TypeError: not an array of float32/float64.
        ValueError: wrong shape.
    """
    array = np.asarray(value)
    # Compare kind and size, not dtype equality: a byte-swapped float64 is still accepted.
    if array.dtype.kind != "f" or array.dtype.itemsize not in (4, 8):
        raise TypeError(
            f"{name} must be a float32 or float64 array of shape {trailing_shape}, "
            f"got dtype {array.dtype}"
        )
    if array.ndim != ndim or array.shape[-1] != 3:
        raise ValueError(f"{name} must have shape {trailing_shape}, got {array.shape}")
    return _native_contiguous(array)


def as_points(name: str, value) -> np.ndarray:
    """``value`` as C-contiguous ``(N, 3)`` float32/float64 points."""
    return as_coordinates(name, value, "(N, 3)", 2)


def as_faces(value) -> np.ndarray:
    """``value`` as C-contiguous ``(F, 3)`` int64 vertex indices."""
    array = np.asarray(value)
    if array.dtype.kind not in "iu":
        raise TypeError(f"faces must be an integer array of shape (F, 3), got dtype {array.dtype}")
    if array.ndim != 2 or array.shape[1] != 3:
        raise ValueError(f"faces must have shape (F, 3), got {array.shape}")
    if array.dtype.kind == "u" and array.size and array.max() > np.iinfo(np.int64).max:
        raise ValueError("faces: vertex indices must fit in int64")
    return _native_contiguous(array.astype(np.int64, copy=False))


def check_pitch(pitch) -> float:
    """``pitch`` as a positive finite float (metres)."""
    try:
        value = float(pitch)
    except (TypeError, ValueError):
        raise TypeError(f"pitch must be a number (metres), got {type(pitch).__name__}") from None
    if not np.isfinite(value) or value <= 0.0:
        raise ValueError(f"pitch must be a finite number > 0 (metres), got {pitch}")
    return value
