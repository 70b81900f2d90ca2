"""Procedural grasp-motion data: how fast it is made, and what its motion is like.

Times the generator on this machine — the target pose of each group (``grasp.target_pose``,
shared by ``--starts`` sequences) and the motion synthesis of each sequence — and prints the
sequences per minute that gives (target >= 200 / min on a 2-core CPU). No published tool makes
this kind of data, so the reference line is the paper's naive input on the same start/target
pairs: lerp of the translation + slerp of every joint (``motion.interpolate_poses``),
at the same length. Both are scored with the project's metrics: SKATING (cm/s) and the skating
ratio, foot-ground penetration (cm), and hand-object penetration at the last frame (INTER-VOLUME
V1, voxel and exact, cm^3; the last frame is the target pose in both).

The storage part writes ``--storage`` random sequences and times opening the dataset and
reading random items through its memory maps, against np.load of every shard (eager).

    python benchmarks/data.py [--groups 3] [--starts 8] [--seed 0] [--storage 5000]
"""

from __future__ import annotations

import argparse
import os
import platform
import pathlib
import statistics
import time

import numpy as np
import torch


def machine() -> str:
    return f"{platform.machine()} {platform.processor() or ''} {os.cpu_count()} cores, torch {torch.__version__}".replace("  ", " ")


def score(body_model, X: np.ndarray, shape: torch.Tensor, rest_foot_height: float) -> dict[str, float]:
    from pykin_grasp import body, metrics

    pose = body.Pose.from_vector(torch.as_tensor(X, dtype=torch.float32), body_model)
    with torch.no_grad():
        joints = body_model.forward(pose, shape).joints.numpy()
    feet = joints[:, list(body_model.feet)]
    skating = metrics.skating(feet)
    ground = metrics.foot_ground(feet, rest_height=rest_foot_height)
    return {"skating_cm_s": skating.speed_cm_s, "skating_ratio": skating.ratio, "foot_penetration_cm": ground.penetration_cm}


def last_frame_penetration(body_model, item: dict) -> tuple[float, float]:
    from pykin_grasp import body, metrics, objects

    pose = body.Pose.from_vector(torch.as_tensor(item["X"][-1:], dtype=torch.float32), body_model)
    with torch.no_grad():
        hand = body_model.forward(pose, torch.as_tensor(item["shape"])).hand_vertices.double().numpy()
    object_pose = item["object_pose"].astype(np.float64)
    hand_in_object = (hand - object_pose[:3, 3]) @ object_pose[:3, :3]
    volume = metrics.inter_volume(hand_in_object, body_model.hand_faces.numpy(), objects.load(item["object_name"], seed=int(item["object_seed"])))
    return volume.v1_cm3, volume.exact_v1_cm3


def reach_quality(body_model, items: list[dict]) -> dict[str, float]:
    """What the issue's acceptance asks of the data, measured on ``items``: the largest per-frame
    voxel hand-object intersection (cm^3), the set's V10 (mean over sequences, cm^3), how far the
    hand dips below the table top (mm, < 0 = above), and the arm-swing phase: the correlation of
    the left wrist's forward offset with the left ankle's over the walking frames (< 0: opposite)."""
    from pykin_grasp import body, geometry, metrics, objects
    from pykin_grasp.body.model import ROLES
    from pykin_grasp.motion import table_from_array

    faces = body_model.hand_faces.numpy()
    left_hip, right_hip = body_model.leg_chains[0][0], body_model.leg_chains[1][0]
    worst, v10, dip, wrists, ankles = 0.0, [], -np.inf, [], []
    for item in items:
        pose = body.Pose.from_vector(torch.as_tensor(item["X"], dtype=torch.float32), body_model)
        with torch.no_grad():
            hand = body_model.forward(pose, torch.as_tensor(item["shape"])).hand_vertices.double().numpy()
        object_pose = item["object_pose"].astype(np.float64)
        in_object = (hand - object_pose[:3, 3]) @ object_pose[:3, :3]
        obj = objects.load(item["object_name"], seed=int(item["object_seed"]))
        worst = max(worst, float(geometry.intersection_volumes(in_object, faces, obj.core_mesh).max() * 1e6))
        v10.append(metrics.inter_volume(in_object, faces, obj, exact=False).v10_cm3)
        table = table_from_array(item["table"])
        if table is not None:
            dip = max(dip, -float(table.signed_distance(torch.as_tensor(hand.reshape(-1, 3))).min()) * 1000)
        joints = item["joints"].astype(np.float64)
        walking = np.flatnonzero(item["contacts"].min(axis=1) == 0)
        if len(walking) > 10:
            frames = joints[walking[0] : walking[-1] + 1]
            across = frames[:, left_hip] - frames[:, right_hip]
            forward = np.cross(across, [0.0, 0.0, 1.0])[:, :2]
            forward /= np.linalg.norm(forward, axis=-1, keepdims=True)
            for out, joint in ((wrists, ROLES.index("left_wrist")), (ankles, ROLES.index("left_ankle"))):
                offset = np.sum((frames[:, joint, :2] - frames[:, 0, :2]) * forward, axis=-1)
                out.append(offset - offset.mean())
    swing = float(np.corrcoef(np.concatenate(wrists), np.concatenate(ankles))[0, 1]) if wrists else float("nan")
    return {"max_frame_voxel_cm3": worst, "v10_cm3": float(np.mean(v10)), "table_dip_mm": dip, "arm_swing_correlation": swing}


def storage_benchmark(count: int) -> None:
    """Open and read a dataset of ``count`` sequences (random content, 90 frames, Anny's sizes):
    the memory-mapped ``GraspMotionDataset`` against loading every shard eagerly with np.load."""
    import tempfile

    def anonymous_mb() -> float:
        """Private (anonymous) resident memory: what must fit in RAM. File-backed pages of a
        memory map are page cache the kernel can drop, so they are not counted."""
        for line in pathlib.Path("/proc/self/status").read_text().splitlines():
            if line.startswith("RssAnon:"):
                return int(line.split()[1]) / 1024
        return float("nan")

    from pykin_grasp import data

    rng = np.random.default_rng(0)
    T, D, J = 90, 225, 42

    def sequences():
        for seed in range(count):
            X = rng.standard_normal((T, D), dtype=np.float32)
            yield {
                "X": X, "joints": rng.standard_normal((T, J, 3), dtype=np.float32), "contacts": np.ones((T, 2), np.float32),
                "bone_lengths": np.ones(J - 1, np.float32), "shape": np.zeros(11, np.float32),
                "body_backend": "anny", "body_gender": "neutral", "object_name": "mug", "object_source": "procedural",
                "object_seed": seed, "object_mesh": "", "object_pose": np.eye(4, dtype=np.float32),
                "table": np.array([0.8, 1.0, 0.6, 0.0, 0.5, 0.0], np.float32),
                "target_X": X[-1], "seed": seed, "length": T, "split": "train",
            }  # fmt: skip

    with tempfile.TemporaryDirectory() as folder:
        t0 = time.perf_counter()
        data.write_dataset(folder, sequences(), shard_size=256)
        write_s = time.perf_counter() - t0
        size_mb = sum(f.stat().st_size for f in pathlib.Path(folder).rglob("*.npy")) / 1e6
        rss0 = anonymous_mb()
        t0 = time.perf_counter()
        dataset = data.GraspMotionDataset(folder, "train")
        open_s = time.perf_counter() - t0
        order = rng.permutation(len(dataset))[:500]
        times = []
        for i in order:
            t0 = time.perf_counter()
            dataset[int(i)]
            times.append(time.perf_counter() - t0)
        rss_lazy = anonymous_mb()
        t0 = time.perf_counter()
        eager = [np.load(path) for path in sorted(pathlib.Path(folder).rglob("*.npy"))]
        eager_s = time.perf_counter() - t0
        rss_eager = anonymous_mb()
        del eager
    print(f"\nstorage: {count} sequences x {T} frames, {size_mb:.0f} MB of .npy, written in {write_s:.1f} s")
    print(f"{'open GraspMotionDataset (split labels only)':<48}{open_s * 1e3:>10.1f} ms")
    print(f"{'one random item (memory-mapped), median':<48}{statistics.median(times) * 1e3:>10.2f} ms")
    print(f"{'private memory after 500 random items':<48}{rss_lazy - rss0:>10.0f} MB more")
    print(f"{'peer: np.load of every shard (eager)':<48}{eager_s * 1e3:>10.0f} ms, {rss_eager - rss_lazy:.0f} MB more")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--groups", type=int, default=3, help="target poses to solve (default 3)")
    parser.add_argument("--starts", type=int, default=8, help="sequences per target pose (default 8)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--storage", type=int, default=5000, help="sequences in the storage benchmark (0 = skip)")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (default 0: one per core; 1 on a shared, loaded machine)")
    args = parser.parse_args()
    if args.storage:
        storage_benchmark(args.storage)
    if args.groups < 1 or args.starts < 1:
        return

    from pykin_grasp.data import procedural
    from pykin_grasp.data.storage import sequence_seed
    from pykin_grasp.motion import interpolate_poses

    torch.set_num_threads(args.threads or max(1, os.cpu_count() or 1))
    settings = procedural.ProceduralSettings(starts_per_target=args.starts)
    started = time.perf_counter()
    body_model = procedural.load_body_model(settings)
    print(f"machine: {machine()}, {torch.get_num_threads()} torch threads, load average {os.getloadavg()[0]:.1f} at the start")
    print(f"body model {settings.body} loaded in {time.perf_counter() - started:.1f} s (once per process, not counted)")

    group_s, sequence_s, interp_s, items, reached = [], [], [], [], 0
    wall = time.perf_counter()
    for g in range(args.groups):
        t0 = time.perf_counter()
        group = procedural.make_target_group(body_model, sequence_seed(args.seed, g * args.starts), settings)
        group_s.append(time.perf_counter() - t0)
        reached += bool(group.target.report.reached)
        for k in range(args.starts):
            t0 = time.perf_counter()
            item = procedural.make_sequence(body_model, group, sequence_seed(args.seed, g * args.starts + k), settings)
            sequence_s.append(time.perf_counter() - t0)
            items.append(item)
    wall = time.perf_counter() - wall
    for item in items:
        t0 = time.perf_counter()
        naive = interpolate_poses(item["X"][0], item["X"][-1], torch.linspace(0, 1, item["length"], dtype=torch.float32), body_model)
        interp_s.append(time.perf_counter() - t0)
        item["interp_X"] = naive.numpy()

    per_group = statistics.median(group_s)
    per_sequence = statistics.median(sequence_s)
    per_interp = statistics.median(interp_s)
    amortised = per_group / args.starts + per_sequence
    print(f"\n{len(items)} sequences ({args.groups} target poses x {args.starts} starts), {reached}/{args.groups} targets reached")
    print(f"{'stage':<44}{'median':>12}")
    print(f"{'target pose + scene, per group':<44}{per_group * 1e3:>10.0f} ms")
    print(f"{'motion synthesis, per sequence':<44}{per_sequence * 1e3:>10.1f} ms")
    print(f"{'peer: lerp+slerp in-between, per sequence':<44}{per_interp * 1e3:>10.2f} ms   (synthesis / peer = {per_sequence / per_interp:.2f}x)")
    print(f"sequences per minute, amortised medians:   {60 / amortised:7.0f}  (target >= 200)")
    print(f"sequences per minute, synthesis alone:     {60 / per_sequence:7.0f}")
    print(f"sequences per minute, this run's wall time:{60 * len(items) / wall:7.0f}")

    rows = {"procedural data": [], "peer: lerp+slerp": []}
    penetration = []
    lengths = []
    for item in items:
        shape = torch.as_tensor(item["shape"])
        with torch.no_grad():  # the foot joint's height when this character stands flat
            rest_foot = float(body_model.forward(body_model.standing_pose(shape), shape).joints[list(body_model.feet), 2].mean())
        rows["procedural data"].append(score(body_model, item["X"], shape, rest_foot))
        rows["peer: lerp+slerp"].append(score(body_model, item["interp_X"], shape, rest_foot))
        penetration.append(last_frame_penetration(body_model, item))
        lengths.append(item["length"] / 30)
    print(f"\nlength: median {statistics.median(lengths):.2f} s, range {min(lengths):.2f}-{max(lengths):.2f} s")
    print(f"{'motion':<20}{'SKATING cm/s':>14}{'skate ratio':>13}{'foot pen. cm':>14}")
    for name, values in rows.items():
        mean = {key: float(np.mean([v[key] for v in values])) for key in values[0]}
        print(f"{name:<20}{mean['skating_cm_s']:>14.2f}{mean['skating_ratio']:>13.3f}{mean['foot_penetration_cm']:>14.2f}")
    voxel, exact = np.array(penetration, dtype=float).T
    print(f"last-frame hand-object penetration (= the target pose's): V1 voxel median {np.median(voxel):.2f} cm^3 (max {voxel.max():.2f}), exact median {np.nanmedian(exact):.2f} cm^3")
    quality = reach_quality(body_model, items)
    print(
        f"every frame: hand-object voxel volume max {quality['max_frame_voxel_cm3']:.2f} cm^3 (<= 1.0), "
        f"V10 {quality['v10_cm3']:.2f} cm^3 (<= 0.5), hand below the table top at most {quality['table_dip_mm']:.1f} mm (< 0: above); "
        f"arm swing: left wrist vs left ankle forward offset correlation {quality['arm_swing_correlation']:+.2f} (< 0: opposite)"
    )


if __name__ == "__main__":
    main()
