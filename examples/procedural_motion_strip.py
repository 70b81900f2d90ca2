"""Draw a few procedurally generated grasp motions as a PNG strip, so a person can look at them.

    python examples/procedural_motion_strip.py --out motion_strip.png            # generate 3 now
    python examples/procedural_motion_strip.py --dataset DIR --out strip.png     # or read a dataset

One row per sequence: the skeleton at a few instants from the start to the final grasp (the
target pose), the object's surface samples, the table top's height, the feet's tracks, and a red
dot on each foot labelled in contact.
"""

from __future__ import annotations

import argparse

import numpy as np


def draw_sequences(items, parents, feet, path, frames_per_row=6):
    """One row per sequence, ``frames_per_row`` instants from the start to the final grasp."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pykin_grasp import objects

    fig = plt.figure(figsize=(2.6 * frames_per_row, 2.9 * len(items)))
    for row, item in enumerate(items):
        joints = np.asarray(item["joints"])
        contacts = np.asarray(item["contacts"])
        T = len(joints)
        obj = objects.load(str(item["object_name"]))
        pose = np.asarray(item["object_pose"], dtype=np.float64)
        points = obj.points[::6] @ pose[:3, :3].T + pose[:3, 3]
        low = np.minimum(joints.reshape(-1, 3).min(0), points.min(0))
        high = np.maximum(joints.reshape(-1, 3).max(0), points.max(0))
        centre, half = (low + high) / 2, max((high - low).max() / 2, 0.9)
        table = np.asarray(item["table"])
        for column, t in enumerate(np.linspace(0, T - 1, frames_per_row).round().astype(int)):
            ax = fig.add_subplot(len(items), frames_per_row, row * frames_per_row + column + 1, projection="3d")
            for joint, parent in enumerate(parents):
                if parent >= 0:
                    ax.plot(*joints[t, [parent, joint]].T, color="tab:blue", lw=1.3)
            for side, foot in enumerate(feet):
                ax.plot(*joints[: t + 1, foot].T, color="tab:gray", lw=0.6)
                if contacts[t, side] > 0:
                    ax.scatter(*joints[t, foot], s=12, color="tab:red")
            ax.scatter(*points.T, s=1, color="tab:orange")
            if np.isfinite(table).all():
                ax.scatter(*points[:, :2].mean(0), table[0], marker="s", s=20, color="tab:brown")
            ax.set_xlim(centre[0] - half, centre[0] + half)
            ax.set_ylim(centre[1] - half, centre[1] + half)
            ax.set_zlim(0, 2 * half)
            ax.set_xticks([]), ax.set_yticks([]), ax.set_zticks([])
            ax.view_init(elev=20, azim=-70)
            label = f"{item['object_name']} " if column == 0 else ""
            ax.set_title(f"{label}t = {t / 30:.2f} s" + (" (target)" if t == T - 1 else ""), fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    print(f"wrote {path}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="motion_strip.png")
    parser.add_argument("--dataset", help="read sequences from this dataset instead of generating them")
    parser.add_argument("--n", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    from pykin_grasp import data
    from pykin_grasp.data import procedural

    settings = procedural.ProceduralSettings(starts_per_target=1)
    body_model = procedural.load_body_model(settings)
    if args.dataset:
        dataset = data.GraspMotionDataset(args.dataset, "all")
        items = [dataset[i] for i in range(min(args.n, len(dataset)))]
    else:
        source = procedural.ProceduralSource(settings)
        items = list(source.generate(args.seed, range(args.n)))
    draw_sequences(items, body_model.parents, body_model.feet, args.out)


if __name__ == "__main__":
    main()
