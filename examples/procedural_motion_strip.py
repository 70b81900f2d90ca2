"""Draw a few procedurally generated grasp motions as a PNG strip, so a person can look at them.

    python examples/procedural_motion_strip.py --out motion_strip.png            # generate 3 now
    python examples/procedural_motion_strip.py --dataset DIR --out strip.png     # or read a dataset

One row per sequence: the skeleton at a few instants from the start to the final grasp (the
target pose), the object's surface samples, the table top's height, the feet's tracks, and a red
dot on each foot labelled in contact.
"""

from __future__ import annotations

import argparse


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="motion_strip.png")
    parser.add_argument("--dataset", help="read sequences from this dataset instead of generating them")
    parser.add_argument("--n", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    from pykin_grasp import data
    from pykin_grasp.data import procedural
    from pykin_grasp.viz import draw_sequences

    settings = procedural.ProceduralSettings(starts_per_target=1)
    body_model = procedural.load_body_model(settings)
    if args.dataset:
        dataset = data.GraspMotionDataset(args.dataset, "all")
        items = [dataset[i] for i in range(min(args.n, len(dataset)))]
    else:
        source = procedural.ProceduralSource(settings)
        items = list(source.generate(args.seed, range(args.n)))
    draw_sequences(items, body_model.parents, body_model.feet, args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
