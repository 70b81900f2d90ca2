"""Motions the post-processing tests work on: procedural walks into a standing target (no
grasp optimisation, so they are quick to make), and their feet made to slide."""

from __future__ import annotations

import numpy as np
import torch

from pykin_grasp import rotations
from pykin_grasp.body import Pose
from pykin_grasp.data import procedural
from pykin_grasp.motion import BodyRef, Motion, ObjectRef


def standing_target(character, xy, heading):
    """The standing pose (it faces heading 0, -Y) moved to ``xy`` and turned to ``heading``: a
    valid end pose without the grasp optimisation."""
    return procedural.standing_pose_at(character, xy, heading)


def walk_motion(body_model, character, distance=1.2, turn=0.4, seed=3) -> Motion:
    """A procedural walk of ``distance`` m ending turned by ``turn`` rad, with its contact labels."""
    rng = np.random.default_rng(seed)
    start = procedural._start_pose(character, np.zeros(2), 0.0, rng, procedural.ProceduralSettings())
    goal_xy = distance * rotations.heading_vector(0.4)  # ahead of the walker (it faces -Y), 0.4 rad to its side
    target = standing_target(character, goal_xy, turn)
    made = procedural.synthesize_motion(body_model, character, start, target, np.r_[goal_xy * 1.3, 0.9], rng)
    return Motion(
        X=made["X"],
        joints=made["joints"],
        contacts=made["contacts"],
        body=BodyRef("anny", character.shape.numpy()),
        object=ObjectRef("mug", seed=0),
        info={"method": "procedural"},
    )


def forward_joints(body_model, motion: Motion, X=None) -> np.ndarray:
    """(T, J, 3) float64 joints of ``X`` (default the motion's) by the body model's own forward."""
    X = motion.X if X is None else X
    with torch.no_grad():
        pose = Pose.from_vector(torch.as_tensor(X).double(), body_model.double())
        joints = body_model.forward(pose, motion.body.shape_tensor(torch.float64)).joints
    body_model.float()
    return joints.numpy()


def with_sliding_feet(body_model, motion: Motion, amplitude=0.06, seed=0) -> Motion:
    """The motion with each hip turned by a slow wobble of up to ``amplitude`` rad, so that a
    planted foot slides a few cm (the hip-to-foot distance is unchanged: still reachable). The
    wobble fades to zero at both ends: like the model's, the first and last frames stay the
    given poses."""
    rng = np.random.default_rng(seed)
    T = motion.length
    time = np.arange(T) / motion.fps
    X = motion.X.double().clone()
    for hip in (chain[0] for chain in body_model.leg_chains):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        angle = amplitude * np.sin(2 * np.pi * (0.7 * time + rng.uniform())) * np.sin(np.pi * np.arange(T) / (T - 1))
        columns = slice(3 + 6 * hip, 9 + 6 * hip)
        local = rotations.rotation_6d_to_matrix(X[:, columns])
        turned = rotations.axis_angle_to_matrix(torch.as_tensor(axis[None] * angle[:, None])) @ local
        X[:, columns] = rotations.matrix_to_rotation_6d(turned)
    X = X.float()
    return motion.replace(X=X, joints=forward_joints(body_model, motion, X).astype(np.float32))
