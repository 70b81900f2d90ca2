"""The ``pykin-grasp evaluate`` sub-command: Table I of any methods on a dataset split.

Kept free of heavy imports so that ``pykin-grasp --help`` stays instant; the harness (torch,
the body model, the dataset) loads inside :func:`run`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

HELP = "evaluate motion methods on a dataset split and print the paper's Table I"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", required=True, type=Path, help="dataset folder (with index.json)")
    parser.add_argument("--split", default="test", choices=("train", "val", "test"), help="which split (default test)")
    parser.add_argument(
        "--method",
        action="append",
        default=None,
        help="method name, repeatable or comma-separated (pykin_grasp.motion.method_names(); built in: data, interp, interp+smooth); default those three",
    )
    parser.add_argument(
        "--objects",
        type=Path,
        default=None,
        help="folder holding the sequences' object mesh files (GRAB objects, your meshes) when they are not where the data recorded them",
    )
    parser.add_argument("--limit", type=int, default=None, help="evaluate only the first N sequences")
    parser.add_argument("--pitch", type=float, default=0.005, help="voxel pitch of INTER-VOLUME, metres (default 0.005)")
    parser.add_argument("--no-exact", action="store_true", help="skip the exact (manifold3d) intersection volumes")
    parser.add_argument("--out", type=Path, default=None, help="write the report as JSON here (and Markdown beside it, .md)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from pykin_grasp.metrics.harness import evaluate_dataset
    from pykin_grasp.motion import method_names

    names = [name.strip() for group in (args.method or ["data,interp,interp+smooth"]) for name in group.split(",") if name.strip()]
    unknown = [name for name in names if name not in method_names()]
    if unknown:
        raise SystemExit(f"pykin-grasp evaluate: unknown method(s) {unknown}; choose from {method_names()}")
    if args.limit is not None and args.limit < 1:
        raise SystemExit("pykin-grasp evaluate: --limit must be >= 1")
    if not (args.data / "index.json").is_file():
        raise SystemExit(f"pykin-grasp evaluate: {args.data} is not a dataset folder (no index.json); write one with the data command")
    report = evaluate_dataset(
        args.data,
        args.split,
        names,
        limit=args.limit,
        objects_dir=args.objects,
        pitch=args.pitch,
        exact=not args.no_exact,
        progress=not args.no_progress,
    )
    print(report)
    if args.out is not None:
        report.write_json(args.out)
        args.out.with_suffix(".md").write_text(report.to_markdown() + "\n")
        print(f"\nwrote {args.out} and {args.out.with_suffix('.md')}")
    return 0
