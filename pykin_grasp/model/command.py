"""The ``pykin-grasp train`` sub-command: train the in-betweening network (also under torchrun).

Kept free of heavy imports so that ``pykin-grasp --help`` stays instant.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from dataclasses import replace
from pathlib import Path

HELP = "train the in-betweening transformer on a dataset (checkpoints, logs; --resume continues; runs under torchrun)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", required=True, type=Path, help="dataset folder (from make-dataset)")
    parser.add_argument("--out", required=True, type=Path, help="run folder: log.csv, last.safetensors, train_state.safetensors, loss.png")
    parser.add_argument("--config", default="default", help="default | plain | paper | tiny | a JSON file of ModelConfig fields (default: default)")
    parser.add_argument("--steps", type=int, default=None, help="optimiser steps (default: the config's)")
    parser.add_argument("--batch", type=int, default=None, help="sequences per step over all processes (default: the config's)")
    parser.add_argument("--lr", type=float, default=None, help="Adam learning rate (default: the config's, 1e-4)")
    parser.add_argument("--seed", type=int, default=None, help="seed of the init and the data order (default: the config's)")
    parser.add_argument("--device", default="cpu", help="cpu (default), cuda, cuda:1, ...")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's)")
    parser.add_argument("--time-limit", type=float, default=None, help="stop after this many minutes with a checkpoint (continue with --resume)")
    parser.add_argument("--resume", action="store_true", help="continue the run in --out exactly (weights, Adam, step, RNG)")
    parser.add_argument(
        "--init", type=Path, default=None,
        help="start from this checkpoint's weights (a run's last.safetensors or the shipped default; same --config): fine-tuning, e.g. at a lower --lr",
    )
    parser.add_argument("--double", action="store_true", help="train in float64 (for exact comparisons; the checkpoint stays float32)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from pykin_grasp.model.checkpoint import CheckpointError
    from pykin_grasp.model.config import ModelConfig
    from pykin_grasp.model.training import TrainSettings, train

    from pykin_grasp._devices import check_device

    try:
        check_device(args.device, "--device")
        if args.threads is not None and args.threads < 1:
            raise ValueError(f"--threads must be an int >= 1 (torch CPU threads), got {args.threads}")
        config = ModelConfig.resolve(args.config)
        overrides = {name: getattr(args, name) for name in ("steps", "batch", "lr", "seed") if getattr(args, name) is not None}
        config = replace(config, **overrides)
        argv = getattr(args, "argv", None) or ["train"]
        command = "pykin-grasp " + shlex.join(argv[argv.index("train") :] if "train" in argv else ["train", *argv])
        result = train(
            TrainSettings(
                data=args.data,
                out=args.out,
                config=config,
                device=args.device,
                resume=args.resume,
                progress=not args.no_progress,
                threads=args.threads,
                time_limit_s=None if args.time_limit is None else 60.0 * args.time_limit,
                command=command,
                double=args.double,
                init=args.init,
            )
        )
    except (TypeError, ValueError, CheckpointError) as error:
        print(f"pykin-grasp train: {error}", file=sys.stderr)
        return 2
    import os

    if int(os.environ.get("RANK", "0")) == 0:
        print(f"step {result.step} of {config.steps} in {result.seconds:.0f} s, loss {result.last_loss:.4f}; model: {result.checkpoint}")
    return 0
