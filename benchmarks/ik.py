"""Two-bone IK on 1e6 chains: the compiled core against the same analytic IK vectorised in
torch (float32) and numpy, the way a user would write it without the core.

Every implementation returns the new middle/end joints, both world rotations (N, 3, 3) and the
reached flags; the peers' answers are checked against the core's before timing. The core is timed
with fresh outputs and with ``out=`` (the arrays of an earlier call reused, as a per-frame loop
would), beside numpy's floors for writing that much output, fresh and preallocated.

    python benchmarks/ik.py [--chains 1000000] [--repeats 9]
"""

from __future__ import annotations

import argparse
import os
import platform

import numpy as np
import torch

from timing import median_ms  # benchmarks/timing.py (scripts run from this folder)

from pykin_grasp.geometry import two_bone_ik


def analytic_ik(root, mid, end, target, lib):
    """The same analytic solution (current bend plane swung by the smallest rotation, law of
    cosines, stretched/folded clamp), vectorised with ``lib`` = numpy or torch.

    Vectors are kept as (x, y, z) triples of (N,) arrays: element-wise kernels on contiguous
    columns are the fastest either library offers (reductions over a trailing axis of 3 and
    (N, 3, 3) broadcasts are several times slower in both)."""
    sqrt = lib.sqrt
    minimum, maximum = lib.minimum, lib.maximum

    def columns(points):
        return tuple(points[:, k] for k in range(3))

    def sub(a, b):
        return (a[0] - b[0], a[1] - b[1], a[2] - b[2])

    def add(a, b):
        return (a[0] + b[0], a[1] + b[1], a[2] + b[2])

    def scale(a, s):
        return (a[0] * s, a[1] * s, a[2] * s)

    def dot(a, b):
        return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]

    def cross(a, b):
        return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])

    def unit(a):
        return scale(a, 1.0 / sqrt(dot(a, a)))

    def frame_rotation(old_x, old_z, new_x, new_z):
        old_y, new_y = cross(old_z, old_x), cross(new_z, new_x)
        entries = [new_x[i] * old_x[j] + new_y[i] * old_y[j] + new_z[i] * old_z[j] for i in range(3) for j in range(3)]
        return lib.stack(entries, -1).reshape(-1, 3, 3)

    root, mid, end, target = columns(root), columns(mid), columns(end), columns(target)
    upper, lower = sub(mid, root), sub(end, mid)
    upper_length, lower_length = sqrt(dot(upper, upper)), sqrt(dot(lower, lower))
    upper_dir, lower_dir = scale(upper, 1.0 / upper_length), scale(lower, 1.0 / lower_length)
    old_x = unit(sub(end, root))
    old_y = unit(sub(upper, scale(old_x, dot(upper, old_x))))
    to_target = sub(target, root)
    distance = sqrt(dot(to_target, to_target))
    axis = scale(to_target, 1.0 / distance)
    shortest, longest = abs(upper_length - lower_length), upper_length + lower_length
    reach = minimum(maximum(distance, shortest), longest)
    reached = abs(distance - reach) <= 1e-6 * longest
    cos_root = (upper_length**2 + reach**2 - lower_length**2) / (2 * upper_length * reach)
    cos_root = minimum(maximum(cos_root, -1.0 + 0 * cos_root), 1.0 + 0 * cos_root)
    sin_root = sqrt(maximum(1.0 - cos_root**2, 0 * cos_root))
    cos_swing = dot(old_x, axis)
    k = cross(old_x, axis)
    bend = add(add(scale(old_y, cos_swing), cross(k, old_y)), scale(k, dot(k, old_y) / (1.0 + cos_swing)))
    bend = unit(sub(bend, scale(axis, dot(bend, axis))))
    new_upper_dir = add(scale(axis, cos_root), scale(bend, sin_root))
    new_mid = add(root, scale(new_upper_dir, upper_length))
    new_end = add(root, scale(axis, reach))
    new_lower_dir = scale(sub(new_end, new_mid), 1.0 / lower_length)
    old_normal, new_normal = cross(old_x, old_y), cross(axis, bend)
    root_rotation = frame_rotation(upper_dir, old_normal, new_upper_dir, new_normal)
    mid_rotation = frame_rotation(lower_dir, old_normal, new_lower_dir, new_normal)
    return lib.stack(new_mid, -1), lib.stack(new_end, -1), root_rotation, mid_rotation, reached


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--chains", type=int, default=1_000_000)
    parser.add_argument("--repeats", type=int, default=9)
    args = parser.parse_args()

    rng = np.random.default_rng(0)
    n = args.chains
    root = rng.normal(size=(n, 3)).astype(np.float32)
    mid = root + (rng.normal(size=(n, 3)) * 0.4).astype(np.float32)
    end = mid + (rng.normal(size=(n, 3)) * 0.4).astype(np.float32)
    target = root + (rng.normal(size=(n, 3)) * 0.5).astype(np.float32)
    torch_inputs = [torch.from_numpy(a) for a in (root, mid, end, target)]

    # Same answers first, in float64 (in float32 the peers' sqrt(1 - cos^2) and half-turn swings
    # are visibly rounded on some chains; that is not what is being compared here).
    check = [a[:100_000].astype(np.float64) for a in (root, mid, end, target)]
    ours = two_bone_ik(*check)
    for name, answer in (
        ("numpy", analytic_ik(*check, np)),
        ("torch", [t.numpy() for t in analytic_ik(*[torch.from_numpy(a) for a in check], torch)]),
    ):
        worst = max(
            float(np.abs(a - b).max())
            for a, b in zip(answer[:4], (ours.mid, ours.end, ours.root_rotation, ours.mid_rotation))
        )
        agree = float(np.mean(answer[4] == ours.reached))
        print(f"check {name} (float64, 100k chains): max |difference| to the core {worst:.1e}, reached agrees on {agree:.4%}")

    # The core's float32 path computes in float32 where that is well conditioned: how far it is
    # from its own float64 answer on the same chains (its stated bound: 16 float32 ulps).
    single = two_bone_ik(*[a[:100_000] for a in (root, mid, end, target)])
    worst32 = max(
        float(np.abs(getattr(single, name) - getattr(ours, name)).max())
        for name in ("mid", "end", "root_rotation", "mid_rotation")
    )
    print(f"check core float32 vs its float64 (same 100k chains): max |difference| {worst32:.1e}, reached agrees: {bool((single.reached == ours.reached).all())}")

    threads = torch.get_num_threads()
    print(f"two-bone IK, {n:,} chains, float32 in/out; {platform.machine()}, {os.cpu_count()} cores; load average {os.getloadavg()[0]:.2f}")
    core_ms = median_ms(lambda: two_bone_ik(root, mid, end, target), args.repeats)
    reused = two_bone_ik(root, mid, end, target)
    core_out_ms = median_ms(lambda: two_bone_ik(root, mid, end, target, out=reused), args.repeats)
    # torch's OpenMP pool spins badly when the 2 cores are shared, so both thread counts are
    # timed and the better one is the peer.
    torch_ms_by_threads = {}
    for torch_threads in sorted({1, threads}):
        torch.set_num_threads(torch_threads)
        torch_ms_by_threads[torch_threads] = median_ms(lambda: analytic_ik(*torch_inputs, torch), args.repeats)
    torch.set_num_threads(threads)
    best_threads = min(torch_ms_by_threads, key=torch_ms_by_threads.get)
    torch_ms = torch_ms_by_threads[best_threads]
    numpy_ms = median_ms(lambda: analytic_ik(root, mid, end, target, np), args.repeats)
    # The floors, nothing computed: writing the 97 MB of float32 output (and the reached flags)
    # once with numpy, into fresh arrays (page faults included) and into preallocated ones.
    shapes = [((n, 3), np.float32), ((n, 3), np.float32), ((n, 3, 3), np.float32), ((n, 3, 3), np.float32), ((n,), bool)]
    fresh_floor_ms = median_ms(lambda: [np.ones(shape, dtype) for shape, dtype in shapes], args.repeats)
    preallocated = [np.empty(shape, dtype) for shape, dtype in shapes]
    preallocated_floor_ms = median_ms(lambda: [a.fill(1) for a in preallocated], args.repeats)
    load_after = os.getloadavg()[0]

    print(f"{'implementation':<40}{'median ms':>10}{'core is x faster':>18}")
    print(f"{'pykin_grasp (Rust, rayon, SIMD), fresh':<40}{core_ms:>10.1f}{'':>18}")
    print(f"{'pykin_grasp, out= reused arrays':<40}{core_out_ms:>10.1f}{'':>18}")
    print(f"{f'torch float32, vectorised ({best_threads} thr)':<40}{torch_ms:>10.1f}{torch_ms / core_ms:>18.1f}")
    for torch_threads, ms in torch_ms_by_threads.items():
        if torch_threads != best_threads:
            print(f"{f'  (torch with {torch_threads} threads)':<40}{ms:>10.1f}")
    print(f"{'numpy, vectorised':<40}{numpy_ms:>10.1f}{numpy_ms / core_ms:>18.1f}")
    print(f"{'(write floor: numpy ones, fresh)':<40}{fresh_floor_ms:>10.1f}")
    print(f"{'(write floor: numpy fill, preallocated)':<40}{preallocated_floor_ms:>10.1f}")
    print(f"core / floor: fresh {core_ms / fresh_floor_ms:.2f}, out= {core_out_ms / preallocated_floor_ms:.2f}; load average after {load_after:.2f}")
    # The target is for 1e6 chains; scale it so that a smaller run is not called "met".
    target_ms = 10.0 * n / 1_000_000
    for label, ms in (("fresh outputs", core_ms), ("out= reused", core_out_ms)):
        print(f"target <= {target_ms:g} ms for {n:,} chains (10 ms per 1e6), {label}: {'met' if ms <= target_ms else 'NOT met'} ({ms:.1f} ms)")

if __name__ == "__main__":
    main()
