"""A standalone HTML viewer of motions: one ``index.html`` that opens from disk, offline.

The page (``_page.PAGE``) is a small hand-written WebGL player; every mesh it shows is embedded
in it, so it needs no server, no network and no JavaScript package. The body is stored as its
posed vertices at every frame (the body model's own forward, exact for every backend, SMPL-X's
pose correctives included), on a 0.2 mm grid in 16 bits per coordinate, delta-coded frame to
frame and gzipped: about 1.8 MB of page for a 60-frame Anny motion (13 718 vertices).
"""

from __future__ import annotations

import base64
import gzip
import hashlib
import html
import json
import os
from pathlib import Path

import numpy as np

from pykin_grasp._files import atomic_write
from pykin_grasp.viz._page import PAGE
from pykin_grasp.viz.meshes import MotionMeshes, as_named_motions, motion_meshes
from pykin_grasp.viz.render import BODY_COLOR, OBJECT_COLOR, TABLE_COLOR

__all__ = ["write_viewer", "quantise_frames"]

# The body's position grid, metres: far below what a screen shows (a pixel covers a millimetre
# or more of a body in view), and coarse enough that frame-to-frame deltas compress (60 Anny
# frames gzip to 1.3 MB at 0.2 mm against 2.0 MB at the 0.05 mm of a 3 m box over 16 bits).
QUANTUM = 0.2e-3


def quantise_frames(vertices: np.ndarray, step: float = QUANTUM) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """16-bit codes of per-frame vertex positions on a grid of ``step`` metres from their lowest
    corner (coarser where the motion spans more than 65 535 steps on an axis).

    Args:
        vertices: (T, V, 3) float positions, metres.
        step: the finest grid step, metres (> 0).
    Returns:
        (codes (T, V, 3) uint16, lo (3,) float64, steps (3,) float64) with
        ``vertices ~= lo + steps * codes`` to within ``steps / 2`` per axis.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    if vertices.ndim != 3 or vertices.shape[-1] != 3 or not np.isfinite(vertices).all():
        raise ValueError(f"vertices must be finite (T, V, 3), got shape {vertices.shape}")
    if not (np.isfinite(step) and step > 0):
        raise ValueError(f"step must be a positive number of metres, got {step!r}")
    # Per-axis reductions: an axis-0 min over (N, 3) is several times slower.
    lo = np.array([vertices[..., k].min() for k in range(3)])
    hi = np.array([vertices[..., k].max() for k in range(3)])
    steps = np.maximum((hi - lo) / 65535.0, step)
    scaled = vertices - lo
    scaled /= steps
    np.rint(scaled, out=scaled)
    return np.clip(scaled, 0, 65535, out=scaled).astype(np.uint16), lo, steps


def _encode_codes(codes: np.ndarray) -> bytes:
    """The page's body layout: deltas between frames mod 2^16, all low bytes then all high bytes
    (smooth motion makes the deltas small and the high-byte half nearly constant: gzip then
    takes 60 Anny frames (4.9 MB of codes) to 1.3 MB, against 4.8 MB for the raw codes)."""
    deltas = codes.copy()
    deltas[1:] -= codes[:-1]  # uint16 wraps: the page undoes it with & 0xffff
    flat = deltas.reshape(-1)
    return (flat & 0xFF).astype(np.uint8).tobytes() + (flat >> 8).astype(np.uint8).tobytes()


class _Blobs:
    """Base64-of-gzip blobs by content hash, so parts shared by motions (the faces) go in once."""

    def __init__(self):
        self.table: dict[str, str] = {}

    def add(self, data: bytes) -> str:
        key = hashlib.sha1(data).hexdigest()[:16]
        if key not in self.table:
            self.table[key] = base64.b64encode(gzip.compress(data, compresslevel=6, mtime=0)).decode("ascii")
        return key


def _entry(name: str, motion, meshes: MotionMeshes, blobs: _Blobs) -> dict:
    codes, lo, step = quantise_frames(meshes.body_vertices)
    statics = []
    for vertices, faces, color in (
        (meshes.table_vertices, meshes.table_faces, TABLE_COLOR),
        (meshes.object_vertices, meshes.object_faces, OBJECT_COLOR),
    ):
        if len(faces):
            statics.append(
                {
                    "vertices": blobs.add(np.ascontiguousarray(vertices, dtype="<f4").tobytes()),
                    "faces": blobs.add(np.ascontiguousarray(faces, dtype="<u4").tobytes()),
                    "color": list(color),
                }
            )
    return {
        "name": name,
        "fps": float(meshes.fps),
        "frames": meshes.length,
        "bounds": meshes.bounds().tolist(),
        "body": {
            "vertexCount": int(meshes.body_vertices.shape[1]),
            "lo": lo.tolist(),
            "step": step.tolist(),
            "positions": blobs.add(_encode_codes(codes)),
            "faces": blobs.add(np.ascontiguousarray(meshes.body_faces, dtype="<u4").tobytes()),
            "color": list(BODY_COLOR),
        },
        "statics": statics,
        "info": {key: value for key, value in motion.info.items() if isinstance(value, (str, int, float, bool))},
    }


def write_viewer(motions, folder: str | os.PathLike, body_model=None, title: str = "pykin-grasp") -> Path:
    """Write ``folder/index.html``: a page that plays the motions offline, opened from disk.

    It shows the full body mesh posed at every frame, the object, the table and a ground grid,
    with play/pause (space), a scrub slider, the speed, an orbit camera (drag, wheel to zoom)
    and a selector between the motions. It needs WebGL and ``DecompressionStream`` (Chromium
    80+, Firefox 113+, Safari 16.4+). Scripts can drive it through ``window.pykinViewer``
    (``setFrame(i)``, ``select(name)``, ``ready``, ``error``).

    Args:
        motions: a ``motion.Motion``, a list of them (named by ``info["method"]``) or a dict
            name -> Motion.
        folder: the folder to write to (made if missing).
        body_model: the ``body.BodyModel`` the motions are for; default each motion's
            ``motion.body.load()``, loaded once per distinct body.
        title: the page's title.
    Returns:
        the path of ``index.html``.
    """
    named = as_named_motions(motions)
    if not isinstance(title, str):
        raise TypeError(f"title must be a str, got {type(title).__name__}")
    models = {}
    blobs = _Blobs()
    entries = []
    for name, motion in named.items():
        model = body_model
        if model is None:
            key = (motion.body.backend, motion.body.gender, motion.body.model_path)
            if key not in models:
                models[key] = motion.body.load()
            model = models[key]
        entries.append(_entry(name, motion, motion_meshes(motion, model), blobs))
    data = json.dumps({"title": title, "motions": entries, "blobs": blobs.table}, separators=(",", ":"))
    # JSON inside <script>: an escaped "<" can never close the element early.
    data = data.replace("<", "\\u003c")
    page = PAGE.replace("__TITLE__", html.escape(title)).replace("__DATA__", data)
    path = Path(folder) / "index.html"
    atomic_write(path, lambda temporary: Path(temporary).write_text(page, encoding="utf-8"))
    return path
