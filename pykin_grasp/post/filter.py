"""p1: a mean filter over time of a whole motion (paper Table I, "+p1")."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch

from pykin_grasp import rotations
from pykin_grasp.motion import Motion
from pykin_grasp.post._common import ROTATION_COUNT, check_motion, filter_rows, joints_of, shaped_body

__all__ = ["MeanFilterReport", "mean_filter", "mean_filter_with_report"]


@dataclass(frozen=True)
class MeanFilterReport:
    """What p1 did.

    size: the window (frames). frames_changed: frames whose pose vector changed.
    max_translation_change_m: largest change of the root translation, metres.
    max_rotation_change_rad: largest change of any joint rotation, radians.
    seconds: wall time of the stage (the filter and the joints' forward).
    """

    size: int
    frames_changed: int
    max_translation_change_m: float
    max_rotation_change_rad: float
    seconds: float


def mean_filter_with_report(motion: Motion, size: int = 3, *, body=None) -> tuple[Motion, MeanFilterReport]:
    """:func:`mean_filter` and its :class:`MeanFilterReport`."""
    started = time.perf_counter()
    check_motion(motion, "mean_filter")
    if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or size < 1 or size % 2 == 0:
        raise ValueError(f"size must be an odd int >= 1 (a centred window), got {size!r}")
    if size == 1 or motion.length <= 2:  # nothing to average: the motion as it is
        seconds = time.perf_counter() - started
        return motion.with_timing("p1", seconds), MeanFilterReport(int(size), 0, 0.0, 0.0, seconds)
    X = motion.X.double().numpy()
    T = len(X)
    transl = filter_rows(X[:, :3], size)
    local = rotations.rotation_6d_to_matrix(X[:, 3:].reshape(T, ROTATION_COUNT, 6))
    filtered = filter_rows(local, size, rotation=True)
    new_X = np.concatenate([transl, rotations.matrix_to_rotation_6d(filtered).reshape(T, -1)], axis=1)
    new_X = torch.from_numpy(new_X).float()
    # the first and last frames are kept bit for bit (also through the float32 round trip)
    new_X[0], new_X[-1] = motion.X[0], motion.X[-1]
    joints = joints_of(shaped_body(motion, body), new_X)
    joints[0], joints[-1] = motion.joints[0], motion.joints[-1]
    seconds = time.perf_counter() - started
    angle = rotations.matrix_to_axis_angle(np.swapaxes(local, -1, -2) @ filtered)
    report = MeanFilterReport(
        size=int(size),
        frames_changed=int((new_X != motion.X).any(dim=1).sum()),
        max_translation_change_m=float(np.abs(transl - X[:, :3]).max()),
        max_rotation_change_rad=float(np.linalg.norm(angle, axis=-1).max()),
        seconds=seconds,
    )
    return motion.replace(X=new_X, joints=joints).with_timing("p1", seconds), report


def mean_filter(motion: Motion, size: int = 3, *, body=None) -> Motion:
    """p1: every frame's translation and joint rotations averaged with its neighbours.

    A centred window of ``size`` frames (odd); near the ends the window shrinks symmetrically,
    so the first and last frames are kept exactly (the given poses). Rotations are averaged as
    matrices and re-orthonormalised (the 6D Gram-Schmidt projection). The joints are recomputed
    by the body model's forward.

    Args:
        motion: any Motion (T >= 2).
        size: the window, an odd number of frames (1 changes nothing).
        body: the ``BodyModel`` or ``ShapedBody`` of the motion's character, else loaded from
            ``motion.body``.
    Returns:
        the filtered Motion, its timings holding "p1".
    """
    return mean_filter_with_report(motion, size, body=body)[0]
