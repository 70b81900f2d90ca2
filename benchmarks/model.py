"""Speed of the in-betweening model: inference per sequence (T = 60 and 150, batch 1 and 64) and
training throughput (sequences/s), against the project's ``interp`` method in the same process
and the paper's published figure (27.8 ms per sequence on a GPU; its code is not public).

    python benchmarks/model.py [--checkpoint PATH] [--repeats 7] [--train-data DIR] [--device cpu]

Inference is ``InBetweener.predict`` (the two given frames' joints, the naive in-between, the
network, 6D re-orthonormalisation) and, apart, ``generate`` (adds every frame's joints by the
body model's forward and the Motion values). Training is full steps of ``pykin-grasp train``'s
loss (network, body forward + backward of every frame for L3/L4, Adam) on real batches.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from dataclasses import replace

import torch

from pykin_grasp import body
from pykin_grasp.model import InBetweener, InBetweenTransformer, ModelConfig, load
from pykin_grasp.model.inbetweener import BodyKinematics
from pykin_grasp.motion import MethodContext, BodyRef, get_method

PAPER_GPU_MS = 27.8


def median_s(function, repeats: int) -> float:
    function()  # warm-up
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        function()
        times.append(time.perf_counter() - started)
    return statistics.median(times)


def random_model(config: ModelConfig, body_model) -> InBetweener:
    sig = BodyKinematics(body_model).signature
    torch.manual_seed(0)
    network = InBetweenTransformer(config, sig.pose_dim, sig.num_joints, sig.num_bones, sig.body_counts)
    return InBetweener(network, body_model)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default=None, help="a trained model (default: the shipped one, else a fresh default-config network)")
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--train-data", default=None, help="a dataset folder: also time training steps on its batches")
    parser.add_argument("--train-configs", default="default,paper")
    parser.add_argument("--train-batches", default="16,32", help="batch sizes of the training rows")
    parser.add_argument("--no-inference", action="store_true", help="only the training rows")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    body_model = body.load("anny", device=device)
    if args.checkpoint:
        inbetweener = load(args.checkpoint, body_model, device)
    else:
        try:
            from pykin_grasp.model import load_default

            inbetweener = load_default(body_model, device)
        except ValueError:
            inbetweener = random_model(ModelConfig.named("default"), body_model)
    config = inbetweener.config
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else f"{platform.machine()} CPU, {args.threads} thread(s) of {os.cpu_count()} cores"
    print(f"# model {config.layers} layers x {config.width} wide, {sum(p.numel() for p in inbetweener.network.parameters()) / 1e6:.2f} M parameters; {name}")
    shape = body_model.default_shape()
    standing = body_model.standing_pose(shape).to_vector().to(device)
    target = standing.clone()
    target[1] -= 1.5
    bones = body_model.bone_lengths(shape).float()
    context = MethodContext.of(body_model, BodyRef("anny", shape[0].cpu().numpy() if shape.dim() == 2 else shape.cpu().numpy()))
    interp = get_method("interp")
    if not args.no_inference:
        print("| T | batch | predict ms/seq | generate (Motion) ms/seq | interp ms/seq | paper GPU ms/seq |")
        print("| --- | --- | --- | --- | --- | --- |")
    for T in () if args.no_inference else (60, 150):
        for B in (1, 64):
            X0, XT = standing.expand(B, -1).contiguous(), target.expand(B, -1).contiguous()
            k = bones.expand(B, -1).contiguous()
            lengths = torch.full((B,), T, dtype=torch.int64)
            shaped = body_model.with_shape(shape)
            sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)

            def run_predict():
                inbetweener.predict(X0, XT, k, lengths, shaped)
                sync()

            def run_generate():
                inbetweener.generate(X0, XT, k, T, shape=shape)

            predict = median_s(run_predict, args.repeats) / B * 1e3
            generate = median_s(run_generate, max(3, args.repeats // 2)) / B * 1e3
            interp_ms = median_s(lambda: interp(standing.cpu(), target.cpu(), context, T), args.repeats) * 1e3 if B == 1 else float("nan")
            print(f"| {T} | {B} | {predict:.2f} | {generate:.2f} | {interp_ms:.2f} | {PAPER_GPU_MS} (T fixed, batch 1) |")
    if args.train_data:
        from pykin_grasp import data
        from pykin_grasp.model.training import _batch_to, compute_statistics, training_loss

        dataset = data.GraspMotionDataset(args.train_data, "train")
        kinematics = BodyKinematics(body_model)
        print()
        print("| config | batch | mean T | s/step | sequences/s | device |")
        print("| --- | --- | --- | --- | --- | --- |")
        for config_name in args.train_configs.split(","):
            train_config = ModelConfig.named(config_name)
            for batch_size in [int(b) for b in args.train_batches.split(",")]:
                network = random_model(train_config, body_model).network
                compute_statistics(network, kinematics, dataset, 64)
                network.to(device).train()
                optimizer = torch.optim.Adam(network.parameters(), lr=train_config.lr)
                batches = [_batch_to(data.collate_sequences([dataset[(s * batch_size + i) % len(dataset)] for i in range(batch_size)]), device) for s in range(4)]
                times = []
                for batch in batches:
                    started = time.perf_counter()
                    terms = training_loss(network, kinematics, batch, train_config)
                    optimizer.zero_grad()
                    terms.total.backward()
                    optimizer.step()
                    if device.type == "cuda":
                        torch.cuda.synchronize()
                    times.append(time.perf_counter() - started)
                step = statistics.median(times[1:])
                mean_T = statistics.mean(float(b["length"].float().mean()) for b in batches)
                print(f"| {config_name} ({train_config.layers}x{train_config.width}) | {batch_size} | {mean_T:.0f} | {step:.2f} | {batch_size / step:.1f} | {name} |")


if __name__ == "__main__":
    main()
