"""The ``pykin-grasp make-dataset`` sub-command: write the procedural grasp-motion dataset.

Kept free of heavy imports so that ``pykin-grasp --help`` stays instant; the generator (torch,
the body model, the target-pose optimisation) loads inside :func:`run`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

# The dataset format version written (data.storage.FORMAT_VERSION; a test keeps them equal), here
# as a literal so that `pykin-grasp --help` imports nothing.
FORMAT_VERSION = 3
HELP = f"generate the procedural grasp-motion dataset (format v{FORMAT_VERSION}: shards + index.json; --resume continues)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = (
        f"{HELP}. Each sequence records its body (backend, gender, shape), its object (name, source, seed, mesh file) and "
        "its table (height, size, centre, yaw), starting in the canonical frame (root above the origin, facing -Y). "
        "A folder written by another format version is refused with the command that rebuilds it. "
        "GRAB is converted with pykin_grasp.data.convert_grab (Python)."
    )
    parser.add_argument("--out", required=True, type=Path, help="dataset folder (created; must be empty unless --resume)")
    parser.add_argument("--n", required=True, type=int, help="number of sequences")
    parser.add_argument("--seed", type=int, default=0, help="base seed (default 0); sequence i is made from (seed, i)")
    parser.add_argument("--workers", type=int, default=1, help="processes making shards in parallel (default 1)")
    parser.add_argument("--resume", action="store_true", help="keep the finished shards of an interrupted run (same settings, same format version) and make the rest")
    parser.add_argument("--shard-size", type=int, default=256, help="sequences per shard (default 256)")
    parser.add_argument("--starts-per-target", type=int, default=8, help="sequences sharing one target pose (default 8)")
    parser.add_argument("--body", default="anny", choices=("anny", "smplx"), help="body model (default anny)")
    parser.add_argument("--model-path", default=None, help="SMPL-X model folder (with --body smplx)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from pykin_grasp.data.procedural import ProceduralSettings, ProceduralSource
    from pykin_grasp.data.storage import build_dataset

    try:
        settings = ProceduralSettings(body=args.body, model_path=args.model_path, starts_per_target=args.starts_per_target)
        index = build_dataset(
            args.out,
            ProceduralSource(settings),
            n=args.n,
            seed=args.seed,
            shard_size=args.shard_size,
            workers=args.workers,
            resume=args.resume,
            progress=not args.no_progress,
        )
    except ValueError as error:
        print(f"pykin-grasp make-dataset: {error}", file=sys.stderr)
        return 2
    counts = {split: sum(shard.split_counts[split] for shard in index.shards) for split in ("train", "val", "test")}
    print(f"wrote {index.num_sequences} sequences to {args.out} ({counts})")
    return 0
