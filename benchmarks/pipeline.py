"""The whole pipeline per 60-frame sequence (target pose, model, p1, p2, p3), one request at a time
and batched (``generate_many``), beside the paper's figures and the project's targets.

    PYTHONPATH=. python benchmarks/pipeline.py [--sequences 6] [--batch 16] [--steps p1,p2,clear,p3] [--threads 1]

Requests: library objects in turn on tables 1.0-1.4 m away, within ±35° of ahead, 0.75-0.95 m
high (fixed seeds), length forced to 60 frames. One untimed warm-up request first (it loads
the body model and the shipped model and builds the grasp rig, as a first call does). Per-stage
figures are medians over the requests; "batched" is the wall time of one ``generate_many`` of
``--batch`` requests divided by the batch, and each stage's median share. The machine is shared
and noisy: the load average is printed before and after.

Peers (the paper's TIME column, per sequence): the paper's pipeline 36.5 s on a GPU without the
target pose; GOAL 47 s; SAGA 771 s. Targets: <= 1.5 s per sequence, <= 0.5 s batched at 16.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
import warnings

import numpy as np
import torch

PAPER_S = {"paper (GPU, without the target pose)": 36.5, "GOAL": 47.0, "SAGA": 771.0}
TARGET_SINGLE_S = 1.5
TARGET_BATCHED_S = 0.5
OBJECTS = ("mug", "bottle", "camera", "apple", "toothpaste", "binoculars")


def requests(count: int, first_seed: int):
    """``count`` requests of 60 frames (fixed placements drawn from the seeds)."""
    from pykin_grasp import objects
    from pykin_grasp.pipeline import GraspRequest, Placement

    names = [name for name in OBJECTS if name in objects.names()] or objects.names()
    made = []
    for i in range(count):
        rng = np.random.default_rng(first_seed + i)
        placement = Placement(
            distance=float(rng.uniform(1.0, 1.4)),
            direction=float(rng.uniform(-0.6, 0.6)),
            height=float(rng.uniform(0.75, 0.95)),
            yaw=float(rng.uniform(-np.pi, np.pi)),
        )
        made.append(GraspRequest(names[i % len(names)], placement, length=60, seed=first_seed + i))
    return made


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sequences", type=int, default=6, help="requests timed one at a time (default 6)")
    parser.add_argument("--batch", type=int, default=16, help="requests of the batched run (default 16; 0 skips it)")
    parser.add_argument("--steps", default="p1,p2,clear,p3", help="post-processing stages (default p1,p2,clear,p3)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1: the machine is shared)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    from pykin_grasp.metrics.harness import device_name
    from pykin_grasp.pipeline import UnreachedGraspWarning, generate, generate_many, load_body
    from pykin_grasp.pipeline.command import parse_steps

    steps = parse_steps(args.steps)
    warnings.simplefilter("ignore", UnreachedGraspWarning)
    load_before = os.getloadavg()
    started = time.perf_counter()
    body_model = load_body("anny")
    warm = requests(1, 1000)[0]
    generate(warm.object, placement=warm.placement, body=body_model, length=60, seed=warm.seed, steps=steps)
    first_call = time.perf_counter() - started

    stages = ("target", "model") + steps
    single = {stage: [] for stage in stages + ("total",)}
    reached = 0
    # CPU time as well as wall time: under a load of 6-8 on 2 cores the wall time is mostly waiting.
    cpu_started, wall_started = time.process_time(), time.perf_counter()
    for request in requests(args.sequences, 0):
        motion = generate(request.object, placement=request.placement, body=body_model, length=60, seed=request.seed, steps=steps)
        for stage in stages:
            single[stage].append(motion.timings[stage])
        single["total"].append(sum(motion.timings[stage] for stage in stages))
        reached += bool(motion.info["reached"])

    single_cpu = (time.process_time() - cpu_started) / args.sequences
    single_wall = (time.perf_counter() - wall_started) / args.sequences
    batched = {}
    batch_wall = batch_cpu = float("nan")
    if args.batch > 0:
        cpu_started, started = time.process_time(), time.perf_counter()
        motions = generate_many(requests(args.batch, 100), body=body_model, steps=steps)
        batch_wall = (time.perf_counter() - started) / args.batch
        batch_cpu = (time.process_time() - cpu_started) / args.batch
        batched = {stage: statistics.median(m.timings[stage] for m in motions) for stage in stages}
    load_after = os.getloadavg()

    print(f"device: {device_name('cpu')}, torch threads {args.threads}")
    print(f"load average (1/5/15 min) before {load_before[0]:.1f}/{load_before[1]:.1f}/{load_before[2]:.1f}, after {load_after[0]:.1f}/{load_after[1]:.1f}/{load_after[2]:.1f}")
    print(f"first call (loads Anny, the model, the grasp rig; one request): {first_call:.1f} s")
    print(f"{args.sequences} requests one at a time ({reached} target poses reached), batch of {args.batch}; 60 frames; steps {','.join(steps) or 'none'}\n")
    print("| stage | per sequence, median (s) | batched at %d, median share (s/seq) |" % args.batch)
    print("| --- | --- | --- |")
    for stage in stages:
        share = f"{batched[stage]:.3f}" if batched else "-"
        print(f"| {stage} | {statistics.median(single[stage]):.3f} | {share} |")
    total = statistics.median(single["total"])
    print(f"| **total** | **{total:.3f}** | **{batch_wall:.3f}** (wall / {args.batch}) |")
    print(f"| process CPU time per sequence | {single_cpu:.3f} (wall {single_wall:.3f}) | {batch_cpu:.3f} |")
    print()
    print("| pipeline | s per sequence | ours faster by |")
    print("| --- | --- | --- |")
    without_target = statistics.median(t - s for t, s in zip(single["total"], single["target"]))
    print(f"| ours, one at a time (CPU, target pose included) | {total:.2f} | - |")
    print(f"| ours, one at a time (CPU, without the target pose, as the paper) | {without_target:.2f} | {PAPER_S['paper (GPU, without the target pose)'] / without_target:.0f}x vs the paper |")
    if args.batch > 0:
        print(f"| ours, batched at {args.batch} (CPU) | {batch_wall:.2f} | - |")
    for name, seconds in PAPER_S.items():
        print(f"| {name} | {seconds:g} | {seconds / total:.0f}x |")
    print(f"\ntargets: <= {TARGET_SINGLE_S} s per sequence ({'met' if total <= TARGET_SINGLE_S else 'not met'}), "
          f"<= {TARGET_BATCHED_S} s batched at 16 ({'met' if batch_wall <= TARGET_BATCHED_S else 'not met'})")  # fmt: skip
    dominant = max(stages, key=lambda stage: statistics.median(single[stage]))
    print(f"largest stage: {dominant}, {statistics.median(single[dominant]):.2f} s of {total:.2f} s")


if __name__ == "__main__":
    main()
