"""The full metric suite on one 60-frame sequence of the Anny body grasping a mug: the project
(compiled voxel volume) against the same metrics computed the way the peers' published code does
(trimesh voxelisation of the object + ``trimesh.Trimesh.contains`` of the voxel centres in the
hand, per frame).

Suite per sequence: END-MJD, PSKL-J of the sequence against a 10-sequence reference set,
SKATING + ratio, foot-ground, bone-length drift, jerk, INTER-VOLUME V1/V5/V10 over the last 10
frames, fingertip distances, and the body-furniture collision column (every solid of the table:
its top and legs, or a counter's block with ``--kind counter``; the compiled core and python-fcl
on the body triangles near each solid; the peer: fcl on the whole posed mesh of every frame
against every solid). The body
model's forward pass (joints and hand vertices) is done once beforehand: it is not a metric.
The exact manifold3d volume is timed apart. One torch thread, as the pykin-grasp command runs
the metrics (``--threads`` to change it): on a shared 2-core machine two OpenMP threads spinning
at every barrier made the collision column 3-5x slower (measured, load 7).

    python benchmarks/metrics.py [--repeats 15] [--threads 1] [--kind table]
"""

from __future__ import annotations

import argparse
import os
import platform

import numpy as np
import torch
import trimesh

from timing import median_ms  # benchmarks/timing.py (scripts run from this folder)

from pykin_grasp import body, metrics, objects
from pykin_grasp.body import Pose
from pykin_grasp.metrics.scene import TableCollider

FRAMES = 60
PITCH = 0.005


def make_sequence(bm, kind="table"):
    """A 60-frame glide whose last frames put the right hand into a mug."""
    shape = bm.default_shape().reshape(-1)
    standing = bm.standing_pose(shape).to_vector()
    X = standing.repeat(FRAMES, 1).clone()
    X[:, 0] += torch.linspace(0.0, 1.0, FRAMES)
    with torch.no_grad():
        output = bm.forward(Pose.from_vector(X, bm), shape)
    joints = output.joints.double().numpy()
    hand = output.hand_vertices.double().numpy()
    mug = objects.load("mug")
    pose = np.eye(4)
    # the mug's centre 3 cm from the final hand centre: a partial overlap over the last frames
    pose[:3, 3] = hand[-1].mean(axis=0) - mug.mesh.centroid + [0.03, 0.0, 0.0]
    hand_in_mug = hand - pose[:3, 3]  # the mug is only translated
    # a 0.8 m table (or counter) in front of the body's final place (it faces -y), its near edge
    # 2 cm into the body's front at the end (the front at the top's height: a table's legroom
    # takes the feet; anywhere below the top for a counter); the glide starts 1 m to the side of it
    with torch.no_grad():
        final = bm.forward(Pose.from_vector(X[-1], bm), shape, vertices=True).vertices.double().numpy()
    reach = final[np.abs(final[:, 2] - 0.78) < 0.05] if kind == "table" else final[final[:, 2] < 0.8]
    centre = (float(final[:, 0].mean()), float(reach[:, 1].min() - 0.3 + 0.02))
    table = objects.Table(height=0.8, size=(0.5, 0.6), center=centre, yaw=0.0, kind=kind, leg_width=0.05, leg_inset=0.03)
    collider = TableCollider(bm.with_shape(shape))
    return joints, hand_in_mug, mug, bm.bone_lengths(shape)[0].numpy(), (Pose.from_vector(X, bm), table, collider)


def motion_metrics(bm, joints, bone_lengths, reference_set, target_joints):
    """The metrics that both ways compute alike (no mesh involved)."""
    metrics.end_mjd(joints[-1:], target_joints[None], bm.body_joints, bm.hand_joints)
    metrics.pskl_j([joints], reference_set)
    feet = joints[:, list(bm.feet)]
    metrics.skating(feet)
    metrics.foot_ground(feet)
    metrics.bone_length_drift(joints, bm.parents, bone_lengths)
    metrics.jerk(joints)


def project_suite(bm, joints, hand, faces, mug, bone_lengths, reference_set, target_joints, scene):
    motion_metrics(bm, joints, bone_lengths, reference_set, target_joints)
    volume = metrics.inter_volume(hand, faces, mug, pitch=PITCH, exact=False)
    metrics.fingertip_distances(joints[-1, [f.tip for f in bm.fingers]], mug)
    pose, table, collider = scene
    collider.collide(pose, joints, table)
    return volume


def peer_table_collision(bm, pose, table):
    """fcl on the whole posed body mesh of every frame against every solid: in collision or not, per frame."""
    import fcl

    with torch.no_grad():
        vertices = bm.forward(pose, bm.default_shape(), vertices=True).vertices.double().numpy()
    faces = bm.faces.numpy().astype(np.int32)
    boxes = [fcl.CollisionObject(fcl.Box(*(2 * np.asarray(s.half))), fcl.Transform(s.transform()[:3, :3], s.transform()[:3, 3])) for s in table.solids()]
    hits = []
    for frame in vertices:
        mesh = fcl.BVHModel()
        mesh.beginModel(len(frame), len(faces))
        mesh.addSubModel(frame, faces)
        mesh.endModel()
        body = fcl.CollisionObject(mesh, fcl.Transform())
        hits.append(any(fcl.collide(body, box, fcl.CollisionRequest(), fcl.CollisionResult()) > 0 for box in boxes))
    return np.array(hits)


def peer_volumes(hand, faces, object_points):
    """Per frame: voxel centres of the filled object inside the hand, times pitch^3 (cm^3)."""
    volumes = []
    for vertices in hand[-10:]:
        hand_mesh = trimesh.Trimesh(vertices, faces, process=False)
        volumes.append(hand_mesh.contains(object_points).sum() * PITCH**3 * 1e6)
    return np.array(volumes)


def peer_suite(bm, joints, hand, faces, mug, bone_lengths, reference_set, target_joints, scene):
    # the peers voxelise the object inside their metric, for every sequence
    object_points = mug.mesh.voxelized(pitch=PITCH).fill().points
    volumes = peer_volumes(hand, faces, object_points)
    motion_metrics(bm, joints, bone_lengths, reference_set, target_joints)
    trimesh.proximity.signed_distance(mug.mesh, joints[-1, [f.tip for f in bm.fingers]])
    peer_table_collision(bm, scene[0], scene[1])
    return volumes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads (the pykin-grasp command's default: 1)")
    parser.add_argument("--kind", default="table", choices=objects.FURNITURE_KINDS[:2], help="the furniture: a table on legs or a counter")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    bm = body.load("anny")
    joints, hand, mug, bone_lengths, scene = make_sequence(bm, args.kind)
    faces = bm.hand_faces.numpy()
    rng = np.random.default_rng(0)
    reference_set = [joints + rng.normal(scale=0.002, size=joints.shape) for _ in range(10)]
    target_joints = joints[-1] + 0.01
    arguments = (bm, joints, hand, faces, mug, bone_lengths, reference_set, target_joints, scene)

    ours = project_suite(*arguments)
    theirs = peer_suite(*arguments)
    exact = metrics.inter_volume(hand, faces, mug, pitch=PITCH, exact=True).exact_frames_cm3
    print(f"metric suite, one {FRAMES}-frame sequence (Anny hand: {hand.shape[1]} vertices, {len(faces)} faces; mug: {len(mug.mesh.faces)} faces)")
    print(f"{platform.machine()}, {os.cpu_count()} cores, {args.threads} torch thread(s), load average {os.getloadavg()[0]:.1f}; pitch {PITCH * 1e3:.0f} mm")
    print("last-10-frame volumes, cm^3 (oldest first):")
    print("  project voxel :", np.round(ours.frames_cm3, 2))
    print("  trimesh peer  :", np.round(theirs, 2))
    print("  exact manifold:", np.round(exact, 2))

    project_ms = median_ms(lambda: project_suite(*arguments), args.repeats)
    peer_ms = median_ms(lambda: peer_suite(*arguments), max(3, args.repeats // 5))
    exact_ms = median_ms(lambda: metrics.inter_volume(hand, faces, mug, pitch=PITCH, exact=True), max(3, args.repeats // 5))
    volume_ms = median_ms(lambda: metrics.inter_volume(hand, faces, mug, pitch=PITCH, exact=False), args.repeats)
    pose, table, collider = scene
    collision = collider.collide(pose, joints, table)
    peer_hits = peer_table_collision(bm, pose, table)
    table_ms = median_ms(lambda: collider.collide(pose, joints, table), args.repeats)
    peer_table_ms = median_ms(lambda: peer_table_collision(bm, pose, table), max(3, args.repeats // 5))
    print(f"body-{table.kind} collision ({len(table.solids())} solids): {collision.in_collision.sum()} of {FRAMES} frames deeper than "
          f"{collision.threshold_m * 1e3:g} mm, {(collision.depth_m > 0).sum()} touching (peer, any contact: {peer_hits.sum()}), "
          f"worst depth {collision.max_depth_cm:.2f} cm, {collision.frames_posed} frames posed")
    print(f"{'':<52}{'median ms':>10}{'ratio':>8}")
    print(f"{'project: full suite (compiled voxel volume)':<52}{project_ms:>10.2f}{'':>8}")
    print(f"{'  of which V1/V5/V10 over 10 frames':<52}{volume_ms:>10.2f}")
    print(f"{'  of which body-furniture collision (near solids)':<52}{table_ms:>10.2f}")
    print(f"{'peer: fcl on the whole posed mesh, every frame':<52}{peer_table_ms:>10.1f}{peer_table_ms / table_ms:>8.1f}")
    print(f"{'peers: same suite, trimesh voxelise + contains':<52}{peer_ms:>10.1f}{peer_ms / project_ms:>8.1f}")
    print(f"{'project: volume with the exact manifold3d value too':<52}{exact_ms:>10.1f}")
    print(f"target <= 20 ms per sequence: {'met' if project_ms <= 20 else 'NOT met'} (load average now {os.getloadavg()[0]:.1f})")


if __name__ == "__main__":
    main()
