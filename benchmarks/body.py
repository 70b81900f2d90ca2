"""Joints + right-hand vertices of 64 sequences x 60 frames, forward and backward, against
Anny's own full forward (its default settings: float64, full-mesh skinning) on the same poses.

The training and refinement loops only need joints and the hand, so the project poses only
the bones those depend on and skins only the hand's vertices (float32). Anny's forward is run
one sequence (60 poses) at a time, which is how it fits in memory; its times are summed.

    python benchmarks/body.py [--sequences 64] [--frames 60] [--repeats 5] [--threads 1]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import torch

from pykin_grasp import body


def random_pose(body_model, sequences, frames, seed=0):
    generator = torch.Generator().manual_seed(seed)
    identity = body.matrix_to_rotation_6d(torch.eye(3))
    six_d = identity + 0.3 * torch.randn(sequences, frames, body_model.slot_count, 6, generator=generator)
    return body.Pose(
        transl=torch.randn(sequences, frames, 3, generator=generator),
        root_orient=six_d[..., 0, :],
        body_pose=six_d[..., 1:22, :],
        hand_pose=six_d[..., 22:, :],
    )


def time_ours(body_model, pose, shapes):
    vector = pose.to_vector().requires_grad_(True)
    started = time.perf_counter()
    out = body_model.forward(body.Pose.from_vector(vector, body_model), shapes)
    # Backpropagate ones into every output coordinate (any scalar loss does the same work).
    (out.joints.sum() + out.hand_vertices.sum()).backward()
    return time.perf_counter() - started


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sequences", type=int, default=64)
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--peer-repeats", type=int, default=3)
    parser.add_argument(
        "--threads", type=int, default=1,
        help="torch threads for both (default 1: on shared cores, spinning worker threads "
        "make every multi-threaded timing swing several-fold)",
    )  # fmt: skip
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    body_model = body.load("anny")
    import anny

    # Anny's own defaults (warp skinning when NVIDIA Warp is installed, float64).
    peer = anny.Anny()
    pose = random_pose(body_model, args.sequences, args.frames)
    shapes = body_model.random_shapes(args.sequences, seed=1)

    # The two agree before anything is timed.
    native = body_model.to_native(pose[0, :4], shapes[0])
    reference = peer(**native)["vertices"].float()
    ours = body_model.forward(pose[0, :4], shapes[0]).hand_vertices
    error = (ours - reference[:, body_model.hand_vertex_ids]).abs().max().item()
    assert error < 1e-4, f"hand vertices differ from Anny's by {error} m"

    time_ours(body_model, pose, shapes)  # warm-up
    ours_times = [time_ours(body_model, pose, shapes) for _ in range(args.repeats)]

    def time_peer():
        total = 0.0
        with torch.no_grad():
            for sequence in range(args.sequences):
                one = pose[sequence]
                native = body_model.to_native(one, shapes[sequence])
                started = time.perf_counter()
                peer(**native)
                total += time.perf_counter() - started
        return total

    peer_times = [time_peer() for _ in range(args.peer_repeats)]
    poses = args.sequences * args.frames
    ours_median, peer_median = statistics.median(ours_times), statistics.median(peer_times)
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}, {torch.get_num_threads()} threads")
    print(f"{poses} poses ({args.sequences} x {args.frames}), Anny rig, {len(body_model.hand_vertex_ids)} hand vertices")
    print(f"{'method':58s} {'median s':>9s} {'ms/pose':>8s}")
    print(f"{'pykin_grasp joints + hand vertices, forward + backward':58s} {ours_median:9.3f} {1e3 * ours_median / poses:8.3f}")
    print(f"{'Anny full forward (its defaults), forward only':58s} {peer_median:9.3f} {1e3 * peer_median / poses:8.3f}")
    print(f"ratio (Anny / ours): {peer_median / ours_median:.1f}x  (target >= 10x)")


if __name__ == "__main__":
    main()
