"""Draw a few target grasp poses with their objects and tables into one PNG.

    python examples/grasp_gallery.py --out grasp_gallery.png [--objects mug bottle donut ...]

Each object gets two panels: the whole body at the table, and a close-up of the hand on the
object, with the report's contact distances in the title.
"""

from __future__ import annotations

import argparse

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from mpl_toolkits.mplot3d.art3d import Poly3DCollection  # noqa: E402

from pykin_grasp import body, grasp, objects  # noqa: E402


def _draw_mesh(axis, vertices, faces, color, alpha, max_faces=1500):
    step = max(1, len(faces) // max_faces)
    polygons = vertices[faces[::step]]
    axis.add_collection3d(Poly3DCollection(polygons, facecolor=color, edgecolor="none", alpha=alpha))


def _draw_skeleton(axis, joints, parents):
    for child, parent in enumerate(parents):
        if parent >= 0:
            segment = joints[[parent, child]]
            axis.plot(segment[:, 0], segment[:, 1], segment[:, 2], color="tab:blue", linewidth=1.5)


def _set_box(axis, centre, half):
    for setter, value in zip((axis.set_xlim, axis.set_ylim, axis.set_zlim), centre):
        setter(value - half, value + half)
    axis.set_box_aspect((1, 1, 1))


def draw(targets, scenes, body_model, path):
    figure = plt.figure(figsize=(4.2 * len(targets), 8.4))
    hand_faces = body_model.hand_faces.numpy()
    for column, (target, scene) in enumerate(zip(targets, scenes)):
        joints = target.joints.numpy()
        hand = target.hand_vertices.numpy()
        world = scene.object_mesh()
        report = target.report
        for row, zoom in enumerate((False, True)):
            axis = figure.add_subplot(2, len(targets), 1 + column + row * len(targets), projection="3d")
            if scene.table is not None:
                table = scene.table.mesh(scene.ground_z)
                _draw_mesh(axis, table.vertices, table.faces, "burlywood", 0.25)
            _draw_mesh(axis, world.vertices, world.faces, "tab:orange", 0.6)
            _draw_mesh(axis, hand, hand_faces, "peachpuff", 0.7 if zoom else 0.9)
            _draw_skeleton(axis, joints, body_model.parents)
            if zoom:
                _set_box(axis, scene.object_center(), 0.14)
                contact = ", ".join(f"{name[:2]} {value:.0f}" for name, value in report.contact_mm.items())
                axis.set_title(f"contact mm: {contact}\npen {report.penetration_exact_cm3:.2f} cm3", fontsize=8)
                axis.view_init(elev=25, azim=-60 + 40 * column)
            else:
                centre = 0.5 * (joints[0] + scene.object_center())
                centre[2] = 0.9
                _set_box(axis, centre, 1.0)
                axis.set_title(f"{scene.obj.name}, table {scene.table.height:.2f} m, {report.candidate_kind}", fontsize=9)
                axis.view_init(elev=15, azim=-30)
            axis.tick_params(labelsize=5)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="grasp_gallery.png")
    parser.add_argument("--objects", nargs="+", default=["mug", "bottle", "donut", "camera"])
    parser.add_argument("--seed", type=int, default=0)
    arguments = parser.parse_args(argv)
    body_model = body.load("anny")
    rng = np.random.default_rng(arguments.seed)
    targets, scenes = [], []
    for name in arguments.objects:
        obj = objects.load(name, seed=arguments.seed)
        scene = objects.place_on_table(
            obj, distance=1.0, direction=float(rng.uniform(-0.8, 0.8)), height=float(rng.uniform(0.5, 1.1)),
            yaw=float(rng.uniform(-np.pi, np.pi)),
        )
        target = grasp.target_pose(body_model, scene, seed=arguments.seed)
        print(f"{name}: {target.report.fingers_in_contact} fingers in contact, "
              f"penetration {target.report.penetration_exact_cm3:.2f} cm3, {target.report.time_s:.2f} s")
        targets.append(target)
        scenes.append(scene)
    draw(targets, scenes, body_model, arguments.out)
    print(f"wrote {arguments.out}")


if __name__ == "__main__":
    main()
