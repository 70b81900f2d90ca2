"""Looking at motions: an offline HTML viewer, videos and pictures.

    from pykin_grasp.viz import write_viewer, write_video, draw_strip
    write_viewer({"model": motion, "interp": baseline}, "out/viewer")   # out/viewer/index.html
    write_video(motion, "out/motion.mp4")                               # .gif without an encoder
    draw_strip(motion, "out/motion.png")

``write_viewer`` needs nothing beyond the package; the video and the strips are rendered on the
CPU by ``render`` and written with Pillow and imageio-ffmpeg; ``draw_sequences`` (skeleton strips)
uses matplotlib. These optional parts (``pip install "pykin-grasp[viz]"``) are imported only when used.
"""

from __future__ import annotations

import numpy as np

from pykin_grasp.viz.meshes import MotionMeshes, motion_meshes
from pykin_grasp.viz.video import draw_strip, write_video
from pykin_grasp.viz.viewer import write_viewer

__all__ = ["draw_sequences", "draw_strip", "write_video", "write_viewer", "motion_meshes", "MotionMeshes"]


def _pyplot():
    try:
        import matplotlib
    except ImportError as error:  # optional dependency: fail only when used
        raise ImportError('drawing needs matplotlib: pip install "pykin-grasp[viz]"') from error
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def draw_sequences(items, parents, feet, path, frames_per_row=6):
    """Write a PNG with one row per sequence: the skeleton at ``frames_per_row`` instants from the
    start to the final grasp, the object's surface samples, the table top, the feet's tracks and
    a red dot on each foot labelled in contact.

    Args:
        items: ``motion.Motion`` values or dataset items (converted by ``Motion.from_item``);
            each one's object is loaded from its ``ObjectRef``.
        parents: (J,) parent index of each joint (-1 for the root). feet: the two foot joints.
        path: where to write the PNG.

    Returns:
        path.
    """
    plt = _pyplot()

    from pykin_grasp.motion import Motion

    motions = [item if isinstance(item, Motion) else Motion.from_item(item) for item in items]
    fig = plt.figure(figsize=(2.6 * frames_per_row, 2.9 * len(motions)))
    for row, motion in enumerate(motions):
        joints = motion.joints.double().numpy()
        contacts = np.zeros((motion.length, 2)) if motion.contacts is None else motion.contacts.numpy()
        T = len(joints)
        pose = motion.object.pose
        points = motion.object.load().points[::6] @ pose[:3, :3].T + pose[:3, 3]
        low = np.minimum(joints.reshape(-1, 3).min(0), points.min(0))
        high = np.maximum(joints.reshape(-1, 3).max(0), points.max(0))
        centre, half = (low + high) / 2, max((high - low).max() / 2, 0.9)
        top = None
        if motion.table is not None:
            corners = motion.table.solids()[0].mesh().vertices  # the top
            top = corners[corners[:, 2] > corners[:, 2].mean()]
            top = top[np.argsort(np.arctan2(*(top[:, :2] - top[:, :2].mean(0)).T[::-1]))]
        for column, t in enumerate(np.linspace(0, T - 1, frames_per_row).round().astype(int)):
            ax = fig.add_subplot(len(motions), frames_per_row, row * frames_per_row + column + 1, projection="3d")
            for joint, parent in enumerate(parents):
                if parent >= 0:
                    ax.plot(*joints[t, [parent, joint]].T, color="tab:blue", lw=1.3)
            for side, foot in enumerate(feet):
                ax.plot(*joints[: t + 1, foot].T, color="tab:gray", lw=0.6)
                if contacts[t, side] > 0:
                    ax.scatter(*joints[t, foot], s=12, color="tab:red")
            ax.scatter(*points.T, s=1, color="tab:orange")
            if top is not None:
                ax.plot(*np.vstack([top, top[:1]]).T, color="tab:brown", lw=1.0)
            ax.set_xlim(centre[0] - half, centre[0] + half)
            ax.set_ylim(centre[1] - half, centre[1] + half)
            ax.set_zlim(0, 2 * half)
            ax.set_xticks([]), ax.set_yticks([]), ax.set_zticks([])
            ax.view_init(elev=20, azim=-70)
            label = f"{motion.object.name} " if column == 0 else ""
            ax.set_title(f"{label}t = {t / 30:.2f} s" + (" (target)" if t == T - 1 else ""), fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
