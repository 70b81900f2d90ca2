"""Batched analytic two-bone IK (hip-knee-ankle, shoulder-elbow-wrist) on the compiled core.

The foot-contact clean-up plants ankles with it and the hand refinement can place wrists; it is
a plain function over arrays so it can be called, tested and timed alone.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pykin_grasp import _core

__all__ = ["TwoBoneIK", "two_bone_ik"]


@dataclass(frozen=True)
class TwoBoneIK:
    """The solved chains, in the dtype of the input.

    Attributes:
        mid: (N, 3) new middle-joint positions (metres).
        end: (N, 3) new end-joint positions; on the target where ``reached``.
        root_rotation: (N, 3, 3) world-frame rotation taking the old upper bone direction
            (root -> mid) to the new one: ``new_mid = root + root_rotation @ (old_mid - root)``.
        mid_rotation: (N, 3, 3) world-frame rotation taking the old lower bone direction
            (mid -> end) to the new one: ``new_end = new_mid + mid_rotation @ (old_end - old_mid)``.
            ``root_rotation.T @ mid_rotation`` is a pure hinge about the old bend-plane normal.
        reached: (N,) bool, False where the target was out of reach (too far: the chain is fully
            stretched towards it; too close: fully folded towards it).
    """

    mid: np.ndarray
    end: np.ndarray
    root_rotation: np.ndarray
    mid_rotation: np.ndarray
    reached: np.ndarray


def _as_chain_points(name: str, value: object, dtype: np.dtype | None) -> np.ndarray:
    array = np.asarray(value)
    if array.dtype not in (np.float32, np.float64):
        raise TypeError(f"{name} must be a float32 or float64 array of shape (N, 3), got dtype {array.dtype}")
    if dtype is not None and array.dtype != dtype:
        raise TypeError(f"{name} must have the same dtype as root ({dtype}), got {array.dtype}")
    if array.ndim != 2 or array.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3), got {array.shape}")
    # Strided or Fortran-ordered input is copied once rather than read wrongly by the core.
    # (NaN/Inf are checked by the core, which names the chain.)
    return np.ascontiguousarray(array)


_OUTPUT_FIELDS = ("mid", "end", "root_rotation", "mid_rotation", "reached")


def _check_out(out: object, count: int, dtype: np.dtype, inputs: list[np.ndarray]) -> tuple[np.ndarray, ...]:
    if not isinstance(out, TwoBoneIK):
        raise TypeError(f"out must be a TwoBoneIK (the result of an earlier call), got {type(out).__name__}")
    shapes = {"mid": (count, 3), "end": (count, 3), "root_rotation": (count, 3, 3), "mid_rotation": (count, 3, 3), "reached": (count,)}
    arrays = tuple(getattr(out, name) for name in _OUTPUT_FIELDS)
    for name, array in zip(_OUTPUT_FIELDS, arrays):
        if not isinstance(array, np.ndarray):
            raise TypeError(f"out.{name} must be a numpy array, got {type(array).__name__}")
        expected_dtype = np.dtype(bool) if name == "reached" else dtype
        if array.dtype != expected_dtype:
            raise TypeError(f"out.{name} must have dtype {expected_dtype} (like the inputs), got {array.dtype}")
        if array.shape != shapes[name]:
            raise ValueError(f"out.{name} must have shape {shapes[name]}, got {array.shape}")
        if not array.flags.c_contiguous:
            raise ValueError(f"out.{name} must be C-contiguous")
        if not array.flags.writeable:
            raise ValueError(f"out.{name} must be writeable")
        for input_name, given in zip(("root", "mid", "end", "target", "pole"), inputs):
            if np.shares_memory(array, given):
                raise ValueError(f"out.{name} shares memory with the input {input_name}; the outputs must be separate arrays")
    for i, first in enumerate(_OUTPUT_FIELDS):
        for j in range(i + 1, len(arrays)):
            if np.shares_memory(arrays[i], arrays[j]):
                raise ValueError(f"out.{first} and out.{_OUTPUT_FIELDS[j]} share memory; the outputs must be separate arrays")
    return arrays


def two_bone_ik(root, mid, end, target, pole=None, out: TwoBoneIK | None = None) -> TwoBoneIK:
    """Moves each chain's middle and end joints so that the end reaches the target.

    Both bone lengths are kept exactly. Without ``pole`` each chain keeps its bend plane, carried
    along by the smallest swing of the chain towards the target (a knee keeps bending the way it
    bent); with ``pole`` the middle joint bends towards that point (where a pole lies on the
    root-target line the chain's own plane is kept). A target out of reach gives the fully
    stretched chain (or, when closer than ``|upper - lower|``, the fully folded one) pointing at
    it, with ``reached = False``.

    Args:
        root: (N, 3) float32 or float64, root joints (hip/shoulder), metres; they do not move.
        mid: (N, 3) same dtype, current middle joints (knee/elbow).
        end: (N, 3) same dtype, current end joints (ankle/wrist).
        target: (N, 3) same dtype, where each end joint should go.
        pole: optional (N, 3) same dtype, points the middle joints should bend towards.
        out: optional :class:`TwoBoneIK` of an earlier call with the same N and dtype, whose
            arrays (C-contiguous, writeable, sharing no memory with the inputs or each other)
            are overwritten with this solution: a per-frame loop that reuses them allocates and
            page-faults nothing. If the call raises, their contents are unspecified.

    Returns:
        :class:`TwoBoneIK` in the input dtype (``out`` itself when given). float64 input is
        solved in float64. float32 input is solved in float32 where that is well conditioned
        (the cancelling lengths and normals in float64) and in float64 near the degenerate
        cases; it agrees with the float64 solution of the same chains to 16 float32 ulps
        (1.9e-6) on rotation entries and that times the chain's size (``|root|`` + both bones)
        on positions, with the same ``reached``; a reached end equals the target exactly.

    Raises:
        TypeError: a non-float dtype, or dtypes that differ; an ``out`` that is not a
            TwoBoneIK or whose arrays have another dtype than the inputs (bool for ``reached``).
        ValueError: shapes other than a common (N, 3); NaN/Inf; a bone shorter than 1e-9 m;
            a straight (or flat-folded) chain that must bend to reach its target but has no bend
            plane and no usable ``pole``; an ``out`` array of the wrong shape, not C-contiguous,
            read-only or sharing memory.
    """
    root_array = _as_chain_points("root", root, None)
    arrays = [root_array] + [
        _as_chain_points(name, value, root_array.dtype)
        for name, value in (("mid", mid), ("end", end), ("target", target))
    ]
    if pole is not None:
        arrays.append(_as_chain_points("pole", pole, root_array.dtype))
    count = root_array.shape[0]
    for name, array in zip(("mid", "end", "target", "pole"), arrays[1:]):
        if array.shape[0] != count:
            raise ValueError(f"{name} must have shape ({count}, 3) like root, got {array.shape}")
    if out is not None:
        _core.two_bone_ik(*arrays, out=_check_out(out, count, root_array.dtype, arrays))
        return out
    new_mid, new_end, root_rotation, mid_rotation, reached = _core.two_bone_ik(*arrays)
    return TwoBoneIK(mid=new_mid, end=new_end, root_rotation=root_rotation, mid_rotation=mid_rotation, reached=reached)
