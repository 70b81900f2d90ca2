"""Time per target grasp pose, and the share spent in geometry queries, against a named peer.

    python benchmarks/grasp.py [--poses 12] [--threads 1] [--peer-queries 6]

Project: ``grasp.target_pose`` (Anny, 4 candidates) on procedural objects on 0.5-1.1 m tables in
varied directions; the signed-distance queries go to the compiled core.
Peer: the same signed-distance queries (recorded from those runs, replayed point set by point
set) answered by ``trimesh.proximity.signed_distance``, the library a user would reach for; with
it a pose would cost (time outside geometry) + (peer query time).
Target: <= 1 s per pose on a 2-core CPU.
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np
import torch
import trimesh

from pykin_grasp import body, geometry, grasp, objects


def _scenes(count: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    names = objects.names()
    scenes = []
    for index in range(count):
        name = names[index % len(names)]
        obj = objects.load(name, seed=index)
        scenes.append(objects.place_on_table(
            obj, distance=1.0, direction=float(rng.uniform(-1.2, 1.2)), height=float(rng.uniform(0.5, 1.1)),
            yaw=float(rng.uniform(-np.pi, np.pi)),
        ))
    return scenes


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--poses", type=int, default=12)
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads (small batches: 1 is fastest)")
    parser.add_argument("--peer-queries", type=int, default=6, help="recorded query sets replayed on trimesh per pose")
    arguments = parser.parse_args(argv)
    torch.set_num_threads(arguments.threads)
    body_model = body.load("anny")
    scenes = _scenes(arguments.poses)
    grasp.target_pose(body_model, scenes[0], seed=0)  # builds the rig once (hinge axes, cached posing)

    configurations = {
        "default (4 candidates, all refined)": grasp.GraspSettings(),
        "4 candidates, best 2 refined": grasp.GraspSettings(refined_candidates=2),
    }
    # the configurations alternate scene by scene, so that a noisy machine slows both alike
    summary = {label: ([], [], 0) for label in configurations}
    for scene in scenes:
        for label, settings in configurations.items():
            report = grasp.target_pose(body_model, scene, seed=0, settings=settings).report
            times, shares, reached = summary[label]
            times.append(report.time_s)
            shares.append(report.geometry_time_s / report.time_s)
            summary[label] = (times, shares, reached + report.reached)
            print(f"{scene.obj.name:11s} table {scene.table.height:.2f} m  {label[:18]:18s} {report.time_s * 1000:7.1f} ms  "
                  f"geometry {100 * report.geometry_time_s / report.time_s:4.1f}%  fingers {report.fingers_in_contact}/4  "
                  f"penetration {report.penetration_exact_cm3:.2f} cm3")
    totals, geometry_shares, passed = summary["default (4 candidates, all refined)"]

    # record the query point sets of each pose, then replay them on both backends
    original = geometry.signed_distance_torch
    recorded: list[tuple[objects.GraspObject, np.ndarray]] = []

    def recording(mesh, points):
        recorded.append((mesh, points.detach().double().numpy().copy()))
        return original(mesh, points)

    project_query, peer_query, per_pose_project, per_pose_peer = [], [], [], []
    magnitude_gaps, sign_disagreements = [], []
    for scene in scenes:
        recorded.clear()
        geometry.signed_distance_torch = recording
        try:
            grasp.target_pose(body_model, scene, seed=0)
        finally:
            geometry.signed_distance_torch = original
        mesh = scene.obj.mesh
        began = time.perf_counter()
        for core_mesh, points in recorded:
            core_mesh.signed_distance(points)
        per_pose_project.append(time.perf_counter() - began)
        # trimesh is slow: time a few of the query sets and scale by the points of all of them
        sample = np.linspace(0, len(recorded) - 1, min(arguments.peer_queries, len(recorded))).astype(int)
        peer_seconds, peer_points = 0.0, 0
        for index in sample:
            core_mesh, points = recorded[index]
            began = time.perf_counter()
            signed = core_mesh.signed_distance(points)
            project_query.append(time.perf_counter() - began)
            began = time.perf_counter()
            reference = -trimesh.proximity.signed_distance(mesh, points)  # trimesh: positive inside
            elapsed = time.perf_counter() - began
            peer_query.append(elapsed)
            peer_seconds += elapsed
            peer_points += len(points)
            magnitude_gaps.append(float(np.max(np.abs(np.abs(signed) - np.abs(reference)))))
            sign_disagreements.append(float(np.mean(np.sign(signed) != np.sign(reference))))
        per_pose_peer.append(peer_seconds / peer_points * sum(len(points) for _, points in recorded))

    total = float(np.median(totals))
    outside_geometry = float(np.median([t * (1 - s) for t, s in zip(totals, geometry_shares)]))
    print()
    print(f"machine: {platform.machine()}, {torch.get_num_threads()} torch thread(s), {len(scenes)} poses")
    for label, (times, shares, reached) in summary.items():
        print(f"{label:36s} median {1000 * np.median(times):7.1f} ms per pose, geometry {100 * np.median(shares):4.1f}%, "
              f"{reached}/{len(scenes)} reached (>= 3 fingers within 5 mm, < 1.5 cm3)")
    print("peer comparison below: default settings")
    print(f"{'':34s}{'project':>12s}{'peer (trimesh)':>16s}{'ratio':>8s}")
    print(f"{'signed-distance query, median':34s}{1000 * np.median(project_query):10.2f}ms"
          f"{1000 * np.median(peer_query):14.2f}ms{np.median(peer_query) / np.median(project_query):7.1f}x")
    print(f"{'queries per pose, median':34s}{1000 * np.median(per_pose_project):10.1f}ms"
          f"{1000 * np.median(per_pose_peer):14.1f}ms{np.median(per_pose_peer) / np.median(per_pose_project):7.1f}x")
    peer_total = outside_geometry + float(np.median(per_pose_peer))
    print(f"{'time per target pose, median':34s}{1000 * total:10.1f}ms{1000 * peer_total:14.1f}ms{peer_total / total:7.1f}x")
    print(f"answers: largest |distance| gap {1000 * max(magnitude_gaps):.4f} mm, "
          f"signs differing on {100 * np.mean(sign_disagreements):.2f}% of points (trimesh signs by ray casting)")
    print(f"share of the pose time in geometry queries (median): {100 * np.median(geometry_shares):.1f}%")
    print(f"target <= 1 s per pose: {'met' if total <= 1.0 else 'NOT met'} ({total:.2f} s)")


if __name__ == "__main__":
    main()
