"""The triangle meshes of a motion's scene in world coordinates: the posed body at every frame,
the placed object and the table. The viewer and the video renderer both draw these.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

__all__ = ["MotionMeshes", "motion_meshes", "as_named_motions"]

# Frames posed per forward call: bounds the skinning's temporaries (about 0.1 GB for Anny).
_FRAMES_PER_CHUNK = 64


@dataclass(frozen=True)
class MotionMeshes:
    """A motion's scene as world-space triangle meshes (metres, Z-up, ground z = 0).

    Attributes:
        body_vertices: (T, V, 3) float32 the body mesh posed at every frame.
        body_faces: (F, 3) int64 its triangles.
        object_vertices: (Vo, 3) float32 the object placed by ``motion.object.pose``, or (0, 3).
        object_faces: (Fo, 3) int64, or (0, 3).
        table_vertices: (Vt, 3) float32 the furniture's solids (``Table.mesh``: top, legs), or (0, 3).
        table_faces: (Ft, 3) int64, or (0, 3).
        fps: frames per second.
    """

    body_vertices: np.ndarray
    body_faces: np.ndarray
    object_vertices: np.ndarray
    object_faces: np.ndarray
    table_vertices: np.ndarray
    table_faces: np.ndarray
    fps: float

    @property
    def length(self) -> int:
        """T, the number of frames."""
        return int(self.body_vertices.shape[0])

    def bounds(self) -> np.ndarray:
        """(2, 3) float64 lowest and highest corner of everything in the scene over all frames."""
        parts = [self.body_vertices.reshape(-1, 3), self.object_vertices, self.table_vertices]
        points = np.concatenate([p for p in parts if len(p)]).astype(np.float64)
        return np.stack([points.min(0), points.max(0)])


def _empty() -> tuple[np.ndarray, np.ndarray]:
    return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int64)


def motion_meshes(motion, body_model=None) -> MotionMeshes:
    """The world-space meshes of ``motion`` (a ``motion.Motion``).

    Args:
        motion: the motion; its object (if any) is loaded from its ``ObjectRef``.
        body_model: the ``body.BodyModel`` its pose vectors are for; default
            ``motion.body.load()`` (``body.load(motion.body.backend, ...)``).
    Returns:
        MotionMeshes; the body vertices are ``ShapedBody.forward(pose, vertices=True).vertices``.
    """
    from pykin_grasp.body import Pose
    from pykin_grasp.motion import Motion

    if not isinstance(motion, Motion):
        raise TypeError(f"motion must be a pykin_grasp.motion.Motion, got {type(motion).__name__}")
    model = motion.body.load() if body_model is None else body_model
    if getattr(model, "backend", None) != motion.body.backend:
        raise ValueError(
            f"the motion is for a {motion.body.backend!r} body but body_model is "
            f"{getattr(model, 'backend', type(model).__name__)!r}"
        )
    shaped = model.with_shape(motion.body.shape_tensor(model.dtype).to(model.device))
    chunks = []
    with torch.no_grad():
        for start in range(0, motion.length, _FRAMES_PER_CHUNK):
            X = motion.X[start : start + _FRAMES_PER_CHUNK].to(dtype=model.dtype, device=model.device)
            vertices = shaped.forward(Pose.from_vector(X, model), vertices=True).vertices
            chunks.append(vertices.float().cpu().numpy())
    object_vertices, object_faces = _empty()
    if motion.object is not None:
        mesh = motion.object.load().mesh
        pose = motion.object.pose
        object_vertices = (np.asarray(mesh.vertices) @ pose[:3, :3].T + pose[:3, 3]).astype(np.float32)
        object_faces = np.asarray(mesh.faces, dtype=np.int64)
    table_vertices, table_faces = _empty()
    if motion.table is not None:
        box = motion.table.mesh()
        table_vertices, table_faces = np.asarray(box.vertices, np.float32), np.asarray(box.faces, np.int64)
    return MotionMeshes(
        body_vertices=np.concatenate(chunks),
        body_faces=model.faces.cpu().numpy().astype(np.int64),
        object_vertices=object_vertices,
        object_faces=object_faces,
        table_vertices=table_vertices,
        table_faces=table_faces,
        fps=motion.fps,
    )


def as_named_motions(motions) -> dict:
    """``{name: Motion}`` from a Motion, a list of Motions or a dict name -> Motion.

    A list's names are each motion's ``info["method"]`` (else ``motion i``), made unique.
    """
    from pykin_grasp.motion import Motion

    if isinstance(motions, Motion):
        motions = [motions]
    if isinstance(motions, dict):
        named = dict(motions)
        for name in named:
            if not isinstance(name, str) or not name:
                raise TypeError(f"motion names must be non-empty str, got {name!r}")
    elif isinstance(motions, (list, tuple)):
        named = {}
        for index, motion in enumerate(motions):
            base = str(motion.info.get("method", f"motion {index}")) if isinstance(motion, Motion) else f"motion {index}"
            name, count = base, 2
            while name in named:
                name, count = f"{base} ({count})", count + 1
            named[name] = motion
    else:
        raise TypeError(f"motions must be a Motion, a list of Motions or a dict name -> Motion, got {type(motions).__name__}")
    if not named:
        raise ValueError("motions is empty: give at least one Motion")
    for name, motion in named.items():
        if not isinstance(motion, Motion):
            raise TypeError(f"motion {name!r} must be a pykin_grasp.motion.Motion, got {type(motion).__name__}")
    return named
