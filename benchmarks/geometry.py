"""Speed of the compiled geometry core against the libraries a user could pick instead, on the
same inputs in the same run: medians of repeated runs, and the ratio peer / project.

    python benchmarks/geometry.py [--repeats 30]

Workloads (issue 2): closest points of a 775-vertex hand on a 14.6k-triangle mug; signed
distance of 100k points around the mug; chamfer (nearest neighbours both ways) between the
hand's vertices and 4096 points on the mug; voxel intersection volume (5 mm) of the mug with a
hand that moves every frame. Peers: open3d (if importable), trimesh, scipy, manifold3d.
"""

from __future__ import annotations

import argparse
import os
import platform

import numpy as np
import trimesh

from timing import median_ms  # benchmarks/timing.py (scripts run from this folder)

from pykin_grasp import geometry as geo
from pykin_grasp.geometry import reference_meshes


def try_open3d():
    try:
        import open3d  # noqa: F401

        return open3d
    except Exception:  # noqa: BLE001 -- any import failure just drops this peer
        return None


ROWS: list[tuple] = []


def report(task, ours_ms, peer, peer_ms, target_ms=None, note=""):
    ratio = peer_ms / ours_ms if peer_ms is not None else float("nan")
    met = "" if target_ms is None else ("met" if ours_ms <= target_ms else "NOT met")
    ROWS.append((task, ours_ms, peer, peer_ms, ratio, target_ms, met, note))
    peer_text = f"{peer_ms:10.3f}" if peer_ms is not None else "       n/a"
    target_text = f"<= {target_ms:g} ms {met}" if target_ms is not None else ""
    print(
        f"{task:<34} {ours_ms:10.3f} ms | {peer:<30} {peer_text} ms | x{ratio:7.1f} | {target_text} {note}",
        flush=True,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=30)
    args = parser.parse_args()
    repeats = args.repeats
    o3d = try_open3d()

    mug_solid = reference_meshes.mug()
    hand_solid = reference_meshes.hand_proxy().translate([0.0, -0.05, 0.05])
    mug_vertices, mug_faces = reference_meshes.to_arrays(mug_solid)
    hand_vertices, hand_faces = reference_meshes.to_arrays(hand_solid)
    mug_trimesh = trimesh.Trimesh(mug_vertices, mug_faces, process=False)
    mug = geo.Mesh(mug_vertices, mug_faces).prepare()
    hand32 = hand_vertices.astype(np.float32)

    print(
        f"machine: {platform.machine()}, {os.cpu_count()} logical CPUs, "
        f"load average {os.getloadavg()[0]:.1f} at start (other work on the machine slows both sides); "
        f"mug {len(mug_faces)} triangles, hand {len(hand_vertices)} vertices; open3d: "
        f"{o3d.__version__ if o3d else 'not importable'}"
    )
    print(f"{'task':<34} {'project':>13} | {'peer':<30} {'peer':>13} | {'ratio':>8} | target")

    # Closest points of the hand's vertices on the mug.
    ours = median_ms(lambda: mug.closest_points(hand32), repeats)
    if o3d is not None:
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(
            o3d.core.Tensor(mug_vertices.astype(np.float32)),
            o3d.core.Tensor(mug_faces.astype(np.uint32)),
        )
        query = o3d.core.Tensor(hand32)
        peer = median_ms(lambda: scene.compute_closest_points(query), repeats)
        report("closest points, 775 on 14.6k tris", ours, "open3d RaycastingScene", peer, peer / 5.0, "(target: 5x open3d)")
    peer = median_ms(lambda: trimesh.proximity.closest_point(mug_trimesh, hand_vertices), 3, warmup=1)
    report("closest points, 775 on 14.6k tris", ours, "trimesh.proximity", peer)

    # Signed distance of 100k points around the mug.
    rng = np.random.default_rng(0)
    low, high = mug_vertices.min(axis=0) - 0.01, mug_vertices.max(axis=0) + 0.01
    points = rng.uniform(low, high, size=(100_000, 3)).astype(np.float32)
    ours = median_ms(lambda: mug.signed_distance(points), max(5, repeats // 3))
    if o3d is not None:
        query = o3d.core.Tensor(points)
        peer = median_ms(lambda: scene.compute_signed_distance(query), max(5, repeats // 3))
        report("signed distance, 100k points", ours, "open3d RaycastingScene", peer, 40.0)
    else:
        report("signed distance, 100k points", ours, "(open3d not importable)", None, 40.0)

    # Chamfer: nearest neighbours both ways between the hand and 4096 points on the mug.
    surface = np.asarray(mug_trimesh.sample(4096, seed=0), dtype=np.float32)

    def chamfer_two_calls():
        geo.nearest_neighbors(hand32, surface)
        geo.nearest_neighbors(surface, hand32)

    def chamfer_scipy():
        from scipy.spatial import cKDTree

        cKDTree(surface).query(hand32)
        cKDTree(hand32).query(surface)

    ours = median_ms(lambda: geo.chamfer(hand32, surface), repeats * 10)
    two_calls = median_ms(chamfer_two_calls, repeats * 10)
    scipy_ms = median_ms(chamfer_scipy, repeats)
    report("chamfer 775 <-> 4096, both ways", ours, "scipy cKDTree (build+query)", scipy_ms, 0.5, "(geo.chamfer)")
    if o3d is not None:
        hand_cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(hand32.astype(np.float64)))
        mug_cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(surface.astype(np.float64)))

        def chamfer_open3d():
            hand_cloud.compute_point_cloud_distance(mug_cloud)
            mug_cloud.compute_point_cloud_distance(hand_cloud)

        peer = median_ms(chamfer_open3d, repeats)
        report("chamfer 775 <-> 4096, both ways", ours, "open3d compute_point_cloud_distance", peer, 0.5, "(geo.chamfer)")
    report("chamfer, as two nearest_neighbors", two_calls, "scipy cKDTree (build+query)", scipy_ms, 0.5)

    # Voxel intersection volume at 5 mm, the hand moved every frame.
    frames = 100
    path = np.linspace(0.0, 0.02, frames)
    frames_vertices = np.stack([hand_vertices + [0.0, s, 0.0] for s in path])
    mug.voxel_volume(0.005)  # the object's voxelisation is built once and cached

    ours_batch = median_ms(lambda: geo.intersection_volumes(frames_vertices, hand_faces, mug, 0.005), max(5, repeats // 3)) / frames

    def one_frame_at_a_time():
        for frame in frames_vertices[:20]:
            geo.intersection_volume(geo.Mesh(frame, hand_faces), mug, 0.005)

    ours_single = median_ms(one_frame_at_a_time, max(5, repeats // 3)) / 20

    def manifold_exact():
        for s in path[:10]:
            (mug_solid ^ hand_solid.translate([0.0, s, 0.0])).volume()

    peer_exact = median_ms(manifold_exact, 3, warmup=1) / 10
    report("volume/frame, 5 mm, batch of 100", ours_batch, "manifold3d exact boolean", peer_exact, 0.3)
    report("volume/frame, 5 mm, Mesh per frame", ours_single, "manifold3d exact boolean", peer_exact, 0.3)

    def trimesh_voxels():
        hand_mesh = trimesh.Trimesh(frames_vertices[0], hand_faces, process=False)
        grid = mug_trimesh.voxelized(0.005).fill()
        return hand_mesh.contains(grid.points).sum() * 0.005**3

    peer_voxel = median_ms(trimesh_voxels, 1, warmup=0)
    report("volume/frame, 5 mm, batch of 100", ours_batch, "trimesh voxelized+fill+contains", peer_voxel)
    exact = (mug_solid ^ hand_solid).volume()
    print(
        f"volume check, frame 0: project {geo.intersection_volumes(frames_vertices[:1], hand_faces, mug)[0] * 1e6:.2f} cm³, "
        f"trimesh voxels {trimesh_voxels() * 1e6:.2f} cm³, manifold3d exact {exact * 1e6:.2f} cm³"
    )

    # Sliver triangles: a box whose faces are fans of 1e-7 m slivers (accuracy and speed).
    sliver_vertices, sliver_faces = reference_meshes.sliver_box()
    slivers = geo.Mesh(sliver_vertices, sliver_faces).prepare()
    sliver_trimesh = trimesh.Trimesh(sliver_vertices, sliver_faces, process=False)
    around = np.random.default_rng(1).uniform(-0.1, 0.1, (4000, 3))
    ours = median_ms(lambda: slivers.closest_points(around), repeats)
    peer = median_ms(lambda: trimesh.proximity.closest_point(sliver_trimesh, around), 3, warmup=1)
    report("closest points, 4000 on sliver box", ours, "trimesh.proximity", peer)
    q = np.abs(around) - np.array([0.1, 0.08, 0.06]) / 2
    exact = np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)
    _, trimesh_distance, _ = trimesh.proximity.closest_point(sliver_trimesh, around)
    print(
        f"sliver check, 4000 points: max |error| vs the exact box distance: project "
        f"{np.abs(slivers.closest_points(around).distances - np.abs(exact)).max():.1e} m, "
        f"signed {np.abs(slivers.signed_distance(around) - exact).max():.1e} m; "
        f"trimesh float64 {np.abs(trimesh_distance - np.abs(exact)).max():.1e} m"
    )
    print(f"load average {os.getloadavg()[0]:.1f} at the end")


if __name__ == "__main__":
    main()
