"""The scene-clearance stage ("clear") per 60-frame sequence against its peer: python-fcl on the
full body mesh, every frame (the body model's forward of all vertices, one fcl BVH per frame
collided with each solid of the furniture) -- the peer only finds the frames in a solid, the
stage also corrects them.

The motions are procedural walks (the generator's gait, 1.4 m with a turn) with furniture moved
into their path: a table's corner, a counter beside the walk, a shelf board, and one placement
that is clear. Times are medians over ``--repeats`` runs per motion, scaled to 60 frames.

    python benchmarks/clearance.py [--repeats 5] [--peer-repeats 1]
"""

from __future__ import annotations

import os

# one BLAS thread, as torch's one thread below: on a shared machine a second BLAS thread makes
# the stage's small products (1-2k vertices by ~20 bones) ten times slower, not faster
for _variable in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_variable, "1")

import argparse  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

from pykin_grasp import body, objects, post, rotations  # noqa: E402
from pykin_grasp.body import Pose  # noqa: E402
from pykin_grasp.data import procedural  # noqa: E402
from pykin_grasp.motion import BodyRef, Motion, ObjectRef  # noqa: E402

# (kind, top height, back along the walk from its end, to its side), m
PLACEMENTS = {
    "table corner": ("table", 0.75, 0.0, -0.55),
    "counter beside": ("counter", 0.9, 0.3, 0.7),
    "shelf board": ("shelf", 1.1, 0.15, 0.7),
    "clear": ("table", 0.75, 0.0, -1.5),
}


def walk(body_model, character, distance: float = 1.4, turn: float = 0.3, seed: int = 3) -> Motion:
    """A procedural walk of ``distance`` m ending turned by ``turn`` rad, with its contact labels."""
    rng = np.random.default_rng(seed)
    start = procedural._start_pose(character, np.zeros(2), 0.0, rng, procedural.ProceduralSettings())
    goal = distance * rotations.heading_vector(0.4)
    target = procedural.standing_pose_at(character, goal, turn)
    made = procedural.synthesize_motion(body_model, character, start, target, np.r_[goal * 1.3, 0.9], rng)
    return Motion(X=made["X"], joints=made["joints"], contacts=made["contacts"], body=BodyRef("anny", character.shape.numpy()), object=ObjectRef("mug", seed=0))


def furniture(motion: Motion, kind: str, height: float, back: float, across: float) -> objects.Table:
    joints = motion.joints.double().numpy()
    heading = joints[-1, 0, :2] - joints[0, 0, :2]
    heading /= np.linalg.norm(heading)
    centre = joints[-1, 0, :2] - back * heading + across * np.array([-heading[1], heading[0]])
    yaw = float(np.arctan2(heading[1], heading[0])) + np.pi
    return objects.Table(height=height, size=(0.8, 0.6), center=tuple(centre), yaw=yaw, kind=kind, top_thickness=0.04)


def fcl_frames_in_solids(fcl, body_model, motion: Motion, faces: np.ndarray) -> int:
    """The peer: frames whose full posed mesh meets a solid, by python-fcl frame by frame."""
    with torch.no_grad():
        pose = Pose.from_vector(motion.X.to(body_model.dtype), body_model)
        vertices = body_model.forward(pose, motion.body.shape_tensor(body_model.dtype), vertices=True).vertices.double().numpy()
    solids = [fcl.CollisionObject(fcl.Box(*(2 * np.asarray(b.half))), fcl.Transform(b.transform()[:3, :3], b.transform()[:3, 3])) for b in motion.table.solids()]
    request = fcl.CollisionRequest(num_max_contacts=8, enable_contact=True)
    hits = 0
    for frame in vertices:
        mesh = fcl.BVHModel()
        mesh.beginModel(len(frame), len(faces))
        mesh.addSubModel(frame, faces)
        mesh.endModel()
        body_object = fcl.CollisionObject(mesh, fcl.Transform())
        hit = False
        for solid in solids:
            result = fcl.CollisionResult()
            hit |= fcl.collide(body_object, solid, request, result) > 0
        hits += hit
    return hits


def median_seconds(run, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        run()
        times.append(time.perf_counter() - started)
    return statistics.median(times)


def main() -> None:
    import fcl

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--peer-repeats", type=int, default=1, help="runs of the (slow) fcl peer per motion")
    args = parser.parse_args()
    torch.set_num_threads(1)
    bm = body.load("anny")
    character = procedural.character_of(bm, bm.random_shapes(1, seed=7)[0])
    base = walk(bm, character)
    faces = bm.faces.numpy().astype(np.int32)
    post.clear_scene(base.replace(table=furniture(base, *PLACEMENTS["table corner"])), body=bm)  # the character's skin, built once
    print(
        f"# {platform.processor() or platform.machine()}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}, torch and BLAS threads 1; "
        f"{base.length}-frame walk, times per 60 frames, median of {args.repeats} (fcl: {args.peer_repeats})"
    )
    print(f"{'placement':<16} {'frames in':>9} {'left':>5} {'clear ms':>9} {'fcl ms':>8} {'fcl/clear':>9}")
    per_60 = 60.0 / base.length
    for name, placement in PLACEMENTS.items():
        motion = base.replace(table=furniture(base, *placement))
        _, report = post.clear_scene_with_report(motion, body=bm)
        stage = median_seconds(lambda: post.clear_scene(motion, body=bm), args.repeats) * per_60
        peer = median_seconds(lambda: fcl_frames_in_solids(fcl, bm, motion, faces), args.peer_repeats) * per_60
        print(f"{name:<16} {report.frames_in_solids:>9} {report.frames_left_in_solids:>5} {stage * 1e3:>9.1f} {peer * 1e3:>8.1f} {peer / stage:>9.1f}")


if __name__ == "__main__":
    main()
