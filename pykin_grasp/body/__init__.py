"""Body models behind one interface: skeleton, pose (6D), joints and the right-hand mesh.

    from pykin_grasp import body
    bm = body.load("anny")                    # the default; open, ships with pip
    bm = body.load("smplx", model_path=None)  # model_path, else $PYKIN_GRASP_SMPLX_DIR
    pose = bm.standing_pose()
    out = bm.forward(pose, bm.default_shape())   # BodyOutput(joints, hand_vertices, vertices)
    shaped = bm.with_shape(bm.default_shape())   # one shape posed many times: the shape work once
    out = shaped.forward(pose)                   # the same BodyOutput as bm.forward(pose, shape)

World Z-up, ground z = 0, metres; rotations are 6D (first two rows of the matrix).
"""

from __future__ import annotations

import copy

import torch

from pykin_grasp.body.model import ROLES, BodyModel, BodyOutput, Finger, MeshVertices, RestSkeleton, ShapedBody
from pykin_grasp.body.pose import Pose, matrix_to_rotation_6d, rotation_6d_to_matrix

__all__ = [
    "load",
    "BodyModel",
    "BodyOutput",
    "MeshVertices",
    "ShapedBody",
    "RestSkeleton",
    "Finger",
    "Pose",
    "ROLES",
    "BACKENDS",
    "matrix_to_rotation_6d",
    "rotation_6d_to_matrix",
]

BACKENDS = ("anny", "smplx")
_ANNY_TEMPLATE: BodyModel | None = None


def load(
    backend: str = "anny",
    model_path: str | None = None,
    *,
    dtype: torch.dtype = torch.float32,
    device: str | torch.device = "cpu",
    gender: str = "neutral",
) -> BodyModel:
    """Load a body model.

    Args:
        backend: "anny" (default: open, installed with the package) or "smplx".
        model_path: SMPL-X only: a SMPLX_<GENDER>.npz file or the folder holding it; default
            $PYKIN_GRASP_SMPLX_DIR. The files are licensed: https://smpl-x.is.tue.mpg.de
        dtype: float32 (default) or float64.
        device: where the model's tensors live ("cpu", "cuda", ...).
        gender: SMPL-X only: "neutral", "male" or "female".
    Returns:
        a `BodyModel`. Anny is built once per process (its first load ever builds a cache,
        about a minute); later calls copy it.
    """
    global _ANNY_TEMPLATE
    if not isinstance(backend, str) or backend not in BACKENDS:
        raise ValueError(f"unknown body backend {backend!r}: expected one of {BACKENDS}")
    if dtype not in (torch.float32, torch.float64):
        raise TypeError(f"dtype must be torch.float32 or torch.float64, got {dtype}")
    if backend == "anny":
        if model_path is not None:
            raise ValueError("model_path is for SMPL-X only: Anny ships with its package")
        if _ANNY_TEMPLATE is None:
            from pykin_grasp.body.anny_model import AnnyBodyModel

            _ANNY_TEMPLATE = AnnyBodyModel()
        return copy.deepcopy(_ANNY_TEMPLATE).to(dtype=dtype, device=device)
    from pykin_grasp.body.smplx_model import SmplxBodyModel

    return SmplxBodyModel(model_path, gender=gender).to(dtype=dtype, device=device)
