"""The main job, end to end on the default body model (Anny) and the default data (procedural).

    pykin-grasp demo --out demo_out

1. writes a small procedural grasp-motion dataset (objects on tables, target grasp poses found
   by optimisation on the compiled geometry, walk + reach motions with foot-contact labels);
2. evaluates motion methods on it and prints the paper's Table I (END-MJD, PSKL-J,
   INTER-VOLUME, SKATING, TIME): the data itself, the naive in-betweens (lerp + slerp, eased)
   that the motion model starts from, the shipped in-betweening model, and the model with the
   mean filter (p1) and the foot clean-up (p2);
3. draws a PNG strip of a few of the motions.

Everything it needs ships with the package or is made here; nothing is downloaded.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

HELP = "run the main job: make a small procedural dataset, evaluate interp, the shipped model and its clean-up, draw the motions"

# The rows of the demo's Table I (p3, 1-2 s per sequence on a CPU, is left to `evaluate`).
DEMO_METHODS = ("data", "interp", "interp+smooth", "model", "model+p1", "model+p1+p2")

# Objects of the demo: two the procedural split holds out for test, two it trains on.
DEMO_OBJECTS = ("mug", "camera", "bottle", "binoculars")


@dataclass
class DemoResult:
    """What the demo wrote. report: the ``metrics.EvaluationReport`` it printed."""

    dataset_dir: Path
    report_json: Path
    report_markdown: Path
    picture: Path
    report: object


def run_demo(out: str | Path, n: int = 16, seed: int = 0, starts_per_target: int = 4, progress: bool = True) -> DemoResult:
    """Run the demo into ``out`` (created). A second run with the same arguments reuses the
    dataset it finished (``build_dataset(..., resume=True)``).

    Args:
        out: output folder. n: sequences to generate (>= 1). seed: base seed (>= 0).
        starts_per_target: sequences sharing one target pose (different starting points).
        progress: show progress bars.
    """
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    if starts_per_target < 1:
        raise ValueError(f"starts_per_target must be >= 1, got {starts_per_target}")
    from pykin_grasp.data import GraspMotionDataset
    from pykin_grasp.data.procedural import ProceduralSettings, ProceduralSource, load_body_model
    from pykin_grasp.data.storage import build_dataset
    from pykin_grasp.metrics.harness import evaluate_dataset
    from pykin_grasp.viz import draw_sequences

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    dataset_dir = out / "dataset"
    settings = ProceduralSettings(objects=DEMO_OBJECTS, starts_per_target=starts_per_target)
    resume = (dataset_dir / "index.json").is_file()
    build_dataset(dataset_dir, ProceduralSource(settings), n=n, seed=seed, resume=resume, progress=progress)

    # The demo set is small, so all of it is evaluated: the split rule would leave a handful of
    # sequences in test.
    report = evaluate_dataset(dataset_dir, "all", DEMO_METHODS, progress=progress)
    report_json = out / "report.json"
    report_markdown = out / "report.md"
    report.write_json(report_json)
    report_markdown.write_text(report.to_markdown() + "\n")

    dataset = GraspMotionDataset(dataset_dir, "all")
    # One sequence per target pose, so the strip shows different objects.
    shown = [dataset[i] for i in range(0, len(dataset), starts_per_target)][:4]
    body_model = load_body_model(settings)
    picture = draw_sequences(shown, body_model.parents, body_model.feet, out / "motions.png")
    return DemoResult(dataset_dir, report_json, report_markdown, Path(picture), report)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=Path("demo_out"), help="output folder (default demo_out)")
    parser.add_argument("--n", type=int, default=16, help="sequences to generate (default 16)")
    parser.add_argument("--seed", type=int, default=0, help="base seed (default 0)")
    parser.add_argument("--starts-per-target", type=int, default=4, help="sequences sharing one target pose (default 4)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")


def run(args: argparse.Namespace) -> int:
    try:
        result = run_demo(args.out, n=args.n, seed=args.seed, starts_per_target=args.starts_per_target, progress=not args.no_progress)
    except ValueError as error:
        print(f"pykin-grasp demo: {error}", file=sys.stderr)
        return 2
    print(result.report)
    print(f"\nwrote {result.dataset_dir}/, {result.report_json}, {result.report_markdown}, {result.picture}")
    return 0
