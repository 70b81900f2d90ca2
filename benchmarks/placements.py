"""Motions at placements a user would try: the body against the furniture and the feet's gait, for
the raw model and the full pipeline, with any in-betweening checkpoint.

    PYTHONPATH=. python benchmarks/placements.py [--model PATH] [--set scene|gait|all] [--steps p1,p2,clear,p3]

Sets (the mug, seed 0, the placement's furniture sizes drawn from the seed):
- scene: ahead 1.2 m, behind 1.5 m, 3 m away, 0.6 m away, 90 deg left and right, a 0.55 m and a
  0.95 m table, a counter, a shelf;
- gait: 0.3, 1, 2, 3 and 4 m ahead, behind, to the left and to the right.

Per placement and per method (``raw``: the model alone, ``full``: the pipeline's steps): the share
of frames with some body part deeper than 5 mm in the furniture and the worst depth, SKATING,
the share of frames with no planted foot, pops (foot |a| > 60 m/s^2), the feet's 99.5th
percentile acceleration, cadence and stride, V5 / V10 and END-MJD; then the means per method.
"""

from __future__ import annotations

import argparse
import math
import statistics
import warnings

import numpy as np

SCENE = [
    ("ahead 1.2 m", dict(distance=1.2, direction=0.0, height=0.8)),
    ("behind 1.5 m", dict(distance=1.5, direction=math.pi, height=0.8)),
    ("3 m away", dict(distance=3.0, direction=0.3, height=0.8)),
    ("0.6 m away", dict(distance=0.6, direction=0.0, height=0.8)),
    ("90 deg left", dict(distance=1.2, direction=math.pi / 2, height=0.8)),
    ("90 deg right", dict(distance=1.2, direction=-math.pi / 2, height=0.8)),
    ("0.55 m table", dict(distance=1.2, direction=0.3, height=0.55)),
    ("0.95 m table", dict(distance=1.2, direction=-0.3, height=0.95)),
    ("counter", dict(distance=1.3, direction=0.2, height=0.9, kind="counter")),
    ("shelf", dict(distance=1.3, direction=-0.2, height=1.0, kind="shelf")),
]
GAIT = [
    (f"{distance:g} m {name}", dict(distance=distance, direction=direction, height=0.8))
    for distance in (0.3, 1.0, 2.0, 3.0, 4.0)
    for name, direction in (("ahead", 0.0), ("behind", math.pi), ("left", math.pi / 2), ("right", -math.pi / 2))
]
COLUMNS = (
    ("coll. %", "table_collision_share", 100.0, "{:.1f}"),
    ("depth cm", "table_depth_cm", 1.0, "{:.2f}"),
    ("SKATING", "skating_cm_s", 1.0, "{:.2f}"),
    ("no plant %", "no_planted_share", 100.0, "{:.1f}"),
    ("pops %", "pop_share", 100.0, "{:.2f}"),
    ("a99.5", "foot_acc_p995_m_s2", 1.0, "{:.1f}"),
    ("cadence", "cadence_steps_min", 1.0, "{:.0f}"),
    ("stride", "stride_m", 1.0, "{:.2f}"),
    ("V5", "v5_cm3", 1.0, "{:.2f}"),
    ("V10", "v10_cm3", 1.0, "{:.2f}"),
    ("END body", "end_mjd_body_mm", 1.0, "{:.2f}"),
)


def _value(result, attribute, scale):
    value = getattr(result, attribute)
    return None if value is None or not np.isfinite(value) else value * scale


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default=None, help="an in-betweening checkpoint (default: the shipped model)")
    parser.add_argument("--set", choices=("scene", "gait", "all"), default="all")
    parser.add_argument("--steps", default=None, help="the full pipeline's steps (default: generate's)")
    parser.add_argument("--object", default="mug")
    args = parser.parse_args()

    from pykin_grasp import model as model_module
    from pykin_grasp import objects
    from pykin_grasp.pipeline import STEPS, Placement, generate, load_body
    from pykin_grasp.pipeline.command import measure

    body_model = load_body("anny")
    inbetweener = model_module.load_default(body_model) if args.model is None else model_module.load(args.model, body_model)
    grasp_object = objects.load(args.object)
    steps = STEPS if args.steps is None else tuple(s for s in args.steps.split(",") if s)
    placements = {"scene": SCENE, "gait": GAIT, "all": SCENE + GAIT}[args.set]
    methods = (("raw", ()), ("full", steps))
    print(f"model: {args.model or 'shipped default'}; full steps: {','.join(steps)}; object: {args.object}")
    header = "| placement | method | " + " | ".join(title for title, *_ in COLUMNS) + " |"
    print(header)
    print("|" + "---|" * (2 + len(COLUMNS)))
    collected = {name: [] for name, _ in methods}
    for label, values in placements:
        for name, method_steps in methods:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                motion = generate(grasp_object, placement=Placement(yaw=0.0, **values), body=body_model, steps=method_steps, seed=0, model=inbetweener)
                result = measure(motion, body_model, grasp_object)
            collected[name].append(result)
            cells = []
            for _, attribute, scale, pattern in COLUMNS:
                value = _value(result, attribute, scale)
                cells.append("n/a" if value is None else pattern.format(value))
            print(f"| {label} | {name} | " + " | ".join(cells) + " |", flush=True)
    print()
    print("| means | " + " | ".join(title for title, *_ in COLUMNS) + " | frames in collision (any) | worst depth cm |")
    print("|" + "---|" * (3 + len(COLUMNS)))
    for name, results in collected.items():
        cells = []
        for _, attribute, scale, pattern in COLUMNS:
            present = [v for v in (_value(r, attribute, scale) for r in results) if v is not None]
            cells.append(pattern.format(statistics.fmean(present)) if present else "n/a")
        colliding = sum(1 for r in results if (r.table_collision_share or 0) > 0)
        worst = max((r.table_depth_cm or 0.0) for r in results)
        print(f"| {name} | " + " | ".join(cells) + f" | {colliding} of {len(results)} | {worst:.2f} |")


if __name__ == "__main__":
    main()
