"""Table I on a dataset split: a trained in-betweening model against interp and interp+smooth,
with the paper's "Ours w/o Opt." row beside it.

    python benchmarks/model_eval.py --data DIR --checkpoint RUN/last.safetensors [--split test] [--limit N]
    python benchmarks/model_eval.py --data DIR --checkpoint A.safetensors --checkpoint B.safetensors --name A --name B

Every model is run through ``InBetweener.predict`` on the harness's character (its shape and bone
lengths) and returns the (T, D) pose vectors, so it plugs into ``metrics.evaluate_dataset``.
"""

from __future__ import annotations

import argparse
import os
import platform

import torch

from pykin_grasp import metrics
from pykin_grasp.model import load

# Paper, Table I, "Ours w/o Opt." (GRAB test split, SMPL-X): PSKL-J (gen||data, data||gen),
# V1 / V5 / V10 cm^3, SKATING cm/s.
PAPER_ROW = {"pskl_gen_data": 0.276, "pskl_data_gen": 0.251, "v1_cm3": 2.67, "v5_cm3": 4.25, "v10_cm3": 4.44, "skating_cm_s": 4.72}


def print_beside_paper(report, first_column: str) -> None:
    """The report's rows as a Markdown table of the paper's columns, its "Ours w/o Opt." row first."""
    print(f"| {first_column} | PSKL-J gen||data | PSKL-J data||gen | V1 | V5 | V10 (cm^3) | SKATING (cm/s) |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    p = PAPER_ROW
    print(f"| paper, Ours w/o Opt. (GRAB, SMPL-X) | {p['pskl_gen_data']:.3f} | {p['pskl_data_gen']:.3f} | {p['v1_cm3']:.2f} | {p['v5_cm3']:.2f} | {p['v10_cm3']:.2f} | {p['skating_cm_s']:.2f} |")
    for row in report.rows:
        print(f"| {row.method} | {row.pskl_gen_data:.3f} | {row.pskl_data_gen:.3f} | {row.v1_cm3:.2f} | {row.v5_cm3:.2f} | {row.v10_cm3:.2f} | {row.skating_cm_s:.2f} |")


def model_method(inbetweener, name: str):
    """A harness method (initial_X, target_X, scene, length) -> (length, D) for a checkpoint."""

    def method(initial_X, target_X, scene, length):
        body_model = inbetweener.body_model
        shape = torch.as_tensor(scene.shape, dtype=body_model.dtype).reshape(1, -1)
        shaped = getattr(scene, "shaped_body", None) or body_model.with_shape(shape)
        with torch.no_grad():
            bones = body_model.bone_lengths(shape).float()
        result = inbetweener.predict(initial_X[None].float(), target_X[None].float(), bones, torch.tensor([int(length)]), shaped)
        return result.X[0, : int(length)].cpu()

    method.__name__ = name
    return method


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True)
    parser.add_argument("--checkpoint", action="append", required=True)
    parser.add_argument("--name", action="append", default=None, help="row name per --checkpoint (default: model, model2, ...)")
    parser.add_argument("--split", default="test")
    parser.add_argument("--limit", type=int, default=None)
    parser.add_argument("--no-baselines", action="store_true", help="only the models (not data / interp / interp+smooth)")
    parser.add_argument("--exact", action="store_true", help="also the manifold3d exact volumes (slow)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    names = args.name or ["model" if i == 0 else f"model{i + 1}" for i in range(len(args.checkpoint))]
    methods = [] if args.no_baselines else ["data", "interp", "interp+smooth"]
    methods += [model_method(load(path), name) for path, name in zip(args.checkpoint, names)]
    report = metrics.evaluate_dataset(args.data, args.split, methods=methods, limit=args.limit, exact=args.exact, progress=False)
    print(f"# {args.split} split of {args.data}, {report.rows[0].sequences} sequences; {platform.machine()}, {os.cpu_count()} cores")
    print(report.to_markdown())
    print()
    print_beside_paper(report, "row")


if __name__ == "__main__":
    main()
