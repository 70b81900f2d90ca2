"""The loss ablation of the paper's Table II: the same config and step budget trained with all of
eq. 7, without L4, without L3 + L4, and without L2 + L3 + L4, then Table I on a split.

    python benchmarks/model_ablation.py --data DIR --out RUNS [--steps 250] [--batch 16] [--split test] [--limit 96]

Each variant is a ``pykin-grasp train`` run (the config's loss weights set to 0 for the dropped
terms) in RUNS/<variant>; an existing finished run is reused.
"""

from __future__ import annotations

import argparse
import os
import platform
from dataclasses import replace
from pathlib import Path

import torch

from model_eval import model_method, print_beside_paper  # benchmarks/model_eval.py (scripts run from this folder)

from pykin_grasp import metrics
from pykin_grasp.model import ModelConfig, TrainSettings, load, train

VARIANTS = {
    "full (L1+L2+L3+L4)": {},
    "w/o L4": {"w_fingers": 0.0},
    "w/o L3+L4": {"w_joints": 0.0, "w_fingers": 0.0},
    "w/o L2+L3+L4": {"w_smooth": 0.0, "w_joints": 0.0, "w_fingers": 0.0},
}
# Paper Table II (GRAB): PSKL-J both ways per variant, for orientation.
PAPER_TABLE_II = {"full (L1+L2+L3+L4)": (0.276, 0.251)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True)
    parser.add_argument("--out", required=True, type=Path)
    parser.add_argument("--config", default="default")
    parser.add_argument("--steps", type=int, default=250)
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--split", default="test")
    parser.add_argument("--limit", type=int, default=96)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    base = replace(ModelConfig.resolve(args.config), steps=args.steps, batch=args.batch, val_every=args.steps, checkpoint_every=args.steps)
    methods = ["interp", "interp+smooth"]
    for index, (name, weights) in enumerate(VARIANTS.items()):
        run = args.out / f"variant{index}"
        config = replace(base, **weights)
        done = run / "last.safetensors"
        finished = done.exists() and load(done).metadata["training"]["step"] >= args.steps
        if not finished:
            command = f"python benchmarks/model_ablation.py --data {args.data} --out {args.out} --steps {args.steps} --batch {args.batch}"
            train(TrainSettings(data=args.data, out=run, config=config, resume=(run / "train_state.safetensors").exists(), progress=False, threads=args.threads, command=command))
        methods.append(model_method(load(done), name))
    report = metrics.evaluate_dataset(args.data, args.split, methods=methods, limit=args.limit, exact=False, progress=False)
    print(f"# loss ablation: config {args.config}, {args.steps} steps at batch {args.batch}; {args.split} split of {args.data}, "
          f"{report.rows[0].sequences} sequences; {platform.machine()}, {os.cpu_count()} cores")
    print_beside_paper(report, "variant")


if __name__ == "__main__":
    main()
