"""Videos and picture strips of a motion, rendered headless on the CPU (``render.MotionRenderer``).

MP4 goes through the ffmpeg binary that ``imageio-ffmpeg`` ships (``pip install
"pykin-grasp[viz]"``); without it the video is a GIF written by Pillow.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from pykin_grasp._files import atomic_write
from pykin_grasp.viz.meshes import motion_meshes
from pykin_grasp.viz.render import MotionRenderer

__all__ = ["write_video", "draw_strip", "ffmpeg_path"]

_PANEL = 360  # pixels per side of a strip's square panels


def _pillow():
    try:
        from PIL import Image, ImageDraw
    except ImportError as error:  # optional dependency: fail only when used
        raise ImportError('writing pictures needs Pillow: pip install "pykin-grasp[viz]"') from error
    return Image, ImageDraw


def ffmpeg_path() -> str | None:
    """The ffmpeg binary imageio-ffmpeg finds (its own, or $IMAGEIO_FFMPEG_EXE), or None."""
    try:
        import imageio_ffmpeg

        return imageio_ffmpeg.get_ffmpeg_exe()
    except (ImportError, RuntimeError):
        return None


def _check_size(size) -> tuple[int, int]:
    if (
        not isinstance(size, (tuple, list))
        or len(size) != 2
        or not all(isinstance(s, (int, np.integer)) and s >= 16 and s % 2 == 0 for s in size)
    ):
        # Even sides: H.264's yuv420p halves both for its colour planes.
        raise ValueError(f"size must be (width, height), even integers >= 16, got {size!r}")
    return int(size[0]), int(size[1])


def side_view_yaw(motion) -> float:
    """The camera azimuth (radians) that looks at a grasp from the character's right side, a
    little from in front: across its walk from the start to the object, with the right hand (the
    grasping one) and the table top in view. -1.1 (the viewer's opening view) without an object."""
    if motion.object is None:
        return -1.1
    start = motion.joints[0, 0, :2].double().numpy()
    walk = np.asarray(motion.object.pose, dtype=np.float64)[:2, 3] - start
    if np.linalg.norm(walk) < 1e-6:
        return -1.1
    walk /= np.linalg.norm(walk)
    right = np.array([walk[1], -walk[0]])  # the character faces the object: its right hand side
    eye = right + 0.35 * walk
    return float(np.arctan2(eye[1], eye[0]))


def write_video(motion, path: str | os.PathLike, body_model=None, fps: float | None = None, size=(640, 480)) -> Path:
    """Render ``motion`` (a ``motion.Motion``) to a video, seen from the character's right side
    (:func:`side_view_yaw`).

    Every frame shows the body mesh, the object, the table and the ground. The file is an H.264
    MP4 when an ffmpeg encoder is found (imageio-ffmpeg ships one); otherwise, or when ``path``
    ends in ``.gif``, a looping GIF written by Pillow, and the returned path's extension is
    ``.gif`` even if ``.mp4`` was asked (GIF frame times are whole hundredths of a second, so
    30 fps plays at about 33 fps there).

    Args:
        motion: the motion to show.
        path: where to write; ``.mp4`` or ``.gif``.
        body_model: the ``body.BodyModel`` its pose vectors are for; default ``motion.body.load()``.
        fps: frames per second of the video; default the motion's.
        size: (width, height) in pixels, even.
    Returns:
        the path written (``.mp4``, or ``.gif``), whole or not at all (a temporary file moved
        into place).
    """
    path = Path(path)
    if path.suffix.lower() not in (".mp4", ".gif"):
        raise ValueError(f"path must end in .mp4 or .gif, got {path.name!r}")
    width, height = _check_size(size)
    fps = motion.fps if fps is None else fps
    if not (isinstance(fps, (int, float)) and np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be a positive number, got {fps!r}")
    renderer = MotionRenderer(motion_meshes(motion, body_model), (width, height), yaw=side_view_yaw(motion))
    frames = (renderer.frame(t) for t in range(renderer.meshes.length))
    ffmpeg = ffmpeg_path() if path.suffix.lower() == ".mp4" else None
    if ffmpeg is not None:
        import imageio_ffmpeg

        def encode(temporary: str) -> None:
            # macro_block_size=1: keep the asked size (imageio-ffmpeg would round it to 16s);
            # -f mp4: the temporary file's name says nothing of the format.
            writer = imageio_ffmpeg.write_frames(
                temporary, (width, height), fps=float(fps), codec="libx264", pix_fmt_out="yuv420p",
                macro_block_size=1, ffmpeg_log_level="error", output_params=["-crf", "20", "-preset", "veryfast", "-f", "mp4"],
            )  # fmt: skip
            writer.send(None)
            try:
                for image in frames:
                    writer.send(np.ascontiguousarray(image))
            finally:
                writer.close()

        atomic_write(path, encode)
        return path
    Image, _ = _pillow()
    path = path.with_suffix(".gif")
    images = [Image.fromarray(image) for image in frames]
    duration = max(int(round(1000 / fps, -1)), 20)

    def save(temporary: str) -> None:
        images[0].save(temporary, format="GIF", save_all=True, append_images=images[1:], duration=duration, loop=0)

    atomic_write(path, save)
    return path


def draw_strip(motion, path: str | os.PathLike, body_model=None, frames: int = 6) -> Path:
    """Write a PNG of the body mesh at ``frames`` instants from the first frame to the last,
    side by side, each panel seen from the character's right side (:func:`side_view_yaw`) and
    labelled with its time.

    Args:
        motion: a ``motion.Motion``.
        path: the PNG to write.
        body_model: the ``body.BodyModel``; default ``motion.body.load()``.
        frames: how many instants (>= 1).
    Returns:
        path.
    """
    if isinstance(frames, bool) or not isinstance(frames, (int, np.integer)) or frames < 1:
        raise ValueError(f"frames must be an int >= 1, got {frames!r}")
    Image, ImageDraw = _pillow()
    renderer = MotionRenderer(motion_meshes(motion, body_model), (_PANEL, _PANEL), yaw=side_view_yaw(motion))
    T = renderer.meshes.length
    instants = np.unique(np.linspace(0, T - 1, int(frames)).round().astype(int))
    strip = Image.fromarray(np.concatenate([renderer.frame(int(t)) for t in instants], axis=1))
    pen = ImageDraw.Draw(strip)
    for column, t in enumerate(instants):
        pen.text((_PANEL * column + 8, 6), f"t = {t / renderer.meshes.fps:.2f} s", fill=(40, 40, 40))
    path = Path(path)
    atomic_write(path, lambda temporary: strip.save(temporary, format="PNG"))
    return path
