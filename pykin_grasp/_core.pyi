"""Type stub of the compiled core ``pykin_grasp._core`` (private; use ``pykin_grasp.geometry``)."""

__version__: str

# Two-bone IK (wrapped by pykin_grasp.geometry.two_bone_ik): all (N, 3) C-contiguous, one float
# dtype; returns (mid (N, 3), end (N, 3), root_rotation (N, 3, 3), mid_rotation (N, 3, 3), reached (N,) bool).
import numpy

def two_bone_ik(
    root: numpy.ndarray,
    mid: numpy.ndarray,
    end: numpy.ndarray,
    target: numpy.ndarray,
    pole: numpy.ndarray | None = None,
) -> tuple[numpy.ndarray, numpy.ndarray, numpy.ndarray, numpy.ndarray, numpy.ndarray]: ...
