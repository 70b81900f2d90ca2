"""Post-processing stage times on the same motions: p1, p2, p3 per sequence (scaled to 60
frames), and p3 on the compiled core against its pure-torch peer "as in the paper" (brute-force
chamfer terms by ``torch.cdist``, signs from the nearest point's normal; the same body forward
and optimiser), with their ratio.

The motions are ``interp`` on the test split of a procedural dataset (make one with
``pykin-grasp make-dataset --out DIR --n 256``), each run through p1 and contact labelling first,
as ``interp+p1+p2+p3`` runs them. One run per stage and motion (p3 is 40 optimiser steps);
medians over the motions.

    python benchmarks/post.py --data DIR [--sequences 8] [--peer-sequences 3]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import numpy as np
import torch

from pykin_grasp import body, post
from pykin_grasp.data import GraspMotionDataset
from pykin_grasp.motion import BodyRef, MethodContext, Motion, ObjectRef, get_method


def item_motion(item) -> Motion:
    """A dataset item as a Motion (until the dataset format carries body and object refs)."""
    length = int(item["length"])
    return Motion(
        X=item["X"][:length],
        joints=item["joints"][:length],
        contacts=item["contacts"][:length],
        body=BodyRef("anny", np.asarray(item["shape"])),
        object=ObjectRef(str(item["object_name"]), seed=0, pose=np.asarray(item["object_pose"], dtype=np.float64)),
        target_X=item["target_X"],
        info={"seed": int(item["seed"]), "split": str(item["split"])},
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True, help="a procedural dataset folder (with a test split)")
    parser.add_argument("--sequences", type=int, default=8)
    parser.add_argument("--peer-sequences", type=int, default=3, help="sequences the (slow) torch peer also runs")
    args = parser.parse_args()
    torch.set_num_threads(1)
    bm = body.load("anny")
    dataset = GraspMotionDataset(args.data, "test")
    count = min(args.sequences, len(dataset))
    rows = {"p1": [], "p2": [], "p3": [], "p3 cpu": [], "p3-torch": []}
    frames = []
    for index in range(count):
        reference = item_motion(dataset[index])
        context = MethodContext.of(bm, reference)
        motion = get_method("interp")(reference.X[0], reference.target_X, context, reference.length)
        per_60 = 60.0 / motion.length
        frames.append(motion.length)
        filtered, report = post.mean_filter_with_report(motion, body=context.shaped_body)
        rows["p1"].append(report.seconds * per_60)
        labelled = filtered.replace(contacts=post.label_foot_contacts(filtered, slower_foot=True))  # as the chains label
        planted, report = post.fix_foot_skating_with_report(labelled)
        rows["p2"].append(report.seconds * per_60)
        cpu = time.process_time()
        _, report = post.refine_hand_with_report(planted, context.grasp_object, body=context.shaped_body)
        rows["p3 cpu"].append((time.process_time() - cpu) * per_60)
        rows["p3"].append(report.seconds * per_60)
        if index < args.peer_sequences:
            _, peer = post.refine_hand_with_report(planted, context.grasp_object, body=context.shaped_body, backend="torch")
            rows["p3-torch"].append((peer.seconds * per_60, report.seconds * per_60))
    print(f"machine: {platform.machine()}, {os.cpu_count()} CPUs, torch {torch.__version__} (1 thread); load {os.getloadavg()[0]:.1f}")
    print(f"{count} interp motions of the test split, {min(frames)}-{max(frames)} frames; times per 60-frame sequence (median)")
    print(f"{'stage':<10} {'median ms':>10} {'max ms':>10}")
    for stage in ("p1", "p2", "p3", "p3 cpu"):  # "p3 cpu": its process time (steadier on a shared machine)
        values = np.array(rows[stage]) * 1e3
        print(f"{stage:<10} {statistics.median(values):>10.1f} {values.max():>10.1f}")
    if rows["p3-torch"]:
        peer = np.array([p for p, _ in rows["p3-torch"]]) * 1e3
        core = np.array([c for _, c in rows["p3-torch"]]) * 1e3
        print(
            f"p3 core vs its pure-torch peer on {len(peer)} of them: {statistics.median(core):.0f} ms vs "
            f"{statistics.median(peer):.0f} ms, ratio peer/core {statistics.median(peer / core):.2f}x"
        )


if __name__ == "__main__":
    main()
