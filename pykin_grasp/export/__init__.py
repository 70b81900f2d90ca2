"""Motions taken elsewhere: .npz (AMASS's keys for SMPL-X), binary glTF (skinned and animated), BVH.

    from pykin_grasp import export
    export.write_npz(motion, "out/walk.npz")        # AMASS keys (SMPL-X) or the project's (Anny)
    export.write_glb(motion, "out/walk.glb")        # body skinned + animated, object, table
    export.write_bvh(motion, "out/walk.bvh")        # 37 joints, ZYX Euler degrees, Y-up, metres
    paths = export.export(motion, "out", formats=("npz", "glb", "bvh"))   # {"npz": out/motion.npz, ...}

Every writer checks the motion and the body model first, then writes atomically (a temporary
file in the same folder, then one rename), and returns the path written (the suffix is added
when the path has another). `body_model` defaults to `motion.body.load()`; `grasp_object` to
`motion.object.load()` when the motion has an object. The glTF writer needs `pygltflib`
(`pip install "pykin-grasp[export]"`).
"""

from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np

from pykin_grasp.export._common import check_motion, output_path, posed_rig, resolve_body_model, write_atomically

__all__ = ["EXPORT_FORMATS", "export", "write_bvh", "write_glb", "write_npz"]

EXPORT_FORMATS = ("npz", "glb", "bvh")


def write_npz(motion, path: str | os.PathLike, body_model=None) -> Path:
    """Write `motion` as a .npz: AMASS's keys for SMPL-X, the project's own for Anny (see the README).

    Args:
        motion: a `pykin_grasp.motion.Motion`.
        path: the file; ".npz" is appended when missing.
        body_model: the motion's `body.BodyModel`, default `motion.body.load()`.
    Returns:
        the path written.
    """
    return _write(motion, path, body_model, ".npz", _npz_writer)


def write_glb(motion, path: str | os.PathLike, body_model=None, grasp_object=None) -> Path:
    """Write `motion` as binary glTF: the body a skinned mesh with its skeleton and the animation
    (one key per frame, LINEAR), the object and the table static meshes; Y-up, metres.

    Args:
        motion: a `pykin_grasp.motion.Motion`.
        path: the file; ".glb" is appended when missing.
        body_model: the motion's `body.BodyModel`, default `motion.body.load()`.
        grasp_object: the `objects.GraspObject` placed by `motion.object.pose`, default
            `motion.object.load()` (none when the motion has no object).
    Returns:
        the path written.
    """
    _import_pygltflib()
    check_motion(motion)
    if grasp_object is None and motion.object is not None:
        grasp_object = motion.object.load()
    if grasp_object is not None and not hasattr(grasp_object, "mesh"):
        raise TypeError(f"grasp_object must be an objects.GraspObject (or None), got {type(grasp_object).__name__}")
    return _write(motion, path, body_model, ".glb", _glb_writer(grasp_object))


def write_bvh(motion, path: str | os.PathLike, body_model=None) -> Path:
    """Write `motion` as BVH: the 37 body and right-hand joints (fingertips as End Sites), the root's
    position and every joint's rotation as Z, Y, X Euler angles in degrees; Y-up, metres.

    Args:
        motion: a `pykin_grasp.motion.Motion`.
        path: the file; ".bvh" is appended when missing.
        body_model: the motion's `body.BodyModel`, default `motion.body.load()`.
    Returns:
        the path written.
    """
    return _write(motion, path, body_model, ".bvh", _bvh_writer)


def export(
    motion, folder: str | os.PathLike, formats=EXPORT_FORMATS, body_model=None, grasp_object=None
) -> dict[str, Path]:
    """Write `folder/motion.<ext>` for each of `formats` (loading the body model and object once).

    Args:
        motion: a `pykin_grasp.motion.Motion`.
        folder: where to write (created when missing).
        formats: names among `EXPORT_FORMATS` ("npz", "glb", "bvh"), or one comma-separated str.
        body_model, grasp_object: as the writers'.
    Returns:
        {format: path written}, in the order asked.
    Raises:
        ValueError: an unknown format (nothing is written then), or the writers' errors.
    """
    if isinstance(formats, str):
        formats = [name.strip() for name in formats.split(",") if name.strip()]
    formats = list(formats)
    if not formats:
        raise ValueError(f"no export format given: expected some of {EXPORT_FORMATS}")
    unknown = [name for name in formats if name not in EXPORT_FORMATS]
    if unknown:
        raise ValueError(f"unknown export format(s) {unknown!r}: expected some of {EXPORT_FORMATS}")
    check_motion(motion)
    if "glb" in formats:
        _import_pygltflib()  # before anything is written
    if not isinstance(folder, (str, os.PathLike)):
        raise TypeError(f"folder must be a str or os.PathLike, got {type(folder).__name__}")
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise ValueError(f"cannot export into {folder}: it is a file, expected a folder")
    body_model = resolve_body_model(motion, body_model)
    writers = {"npz": write_npz, "bvh": write_bvh}
    paths = {}
    for name in dict.fromkeys(formats):
        target = folder / f"motion.{name}"
        if name == "glb":
            paths[name] = write_glb(motion, target, body_model, grasp_object)
        else:
            paths[name] = writers[name](motion, target, body_model)
    return paths


# ---- the writers ---------------------------------------------------------------------------


def _write(motion, path, body_model, suffix: str, make_writer) -> Path:
    check_motion(motion)
    path = output_path(path, suffix)
    body_model = resolve_body_model(motion, body_model)
    rig = posed_rig(motion, body_model)
    return write_atomically(path, make_writer(motion, rig))


def _npz_writer(motion, rig):
    from pykin_grasp.export.npz import motion_arrays

    arrays = motion_arrays(motion, rig)

    def write(temporary: str) -> None:
        with open(temporary, "wb") as stream:
            np.savez(stream, **arrays)

    return write


def _glb_writer(grasp_object):
    def make(motion, rig):
        from pykin_grasp.export.gltf import build_gltf

        gltf = build_gltf(motion, rig, grasp_object)

        def write(temporary: str) -> None:
            with open(temporary, "wb") as stream:
                stream.write(b"".join(gltf.save_to_bytes()))

        return write

    return make


def _bvh_writer(motion, rig):
    from pykin_grasp.export.bvh import bvh_text

    text = bvh_text(motion, rig)

    def write(temporary: str) -> None:
        with io.open(temporary, "w", encoding="ascii", newline="\n") as stream:
            stream.write(text)

    return write


def _import_pygltflib():
    try:
        import pygltflib  # noqa: F401
    except ImportError as error:
        raise ImportError(
            'writing glTF needs pygltflib: pip install "pykin-grasp[export]" (or pip install pygltflib)'
        ) from error
