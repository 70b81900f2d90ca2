"""The target grasp pose: a whole-body pose holding the object in the right hand, by optimisation.

Public names:
    target_pose(body_model, scene, shape=None, init_pose=None, seed=0) -> GraspTarget
    target_poses(body_model, [TargetRequest(scene, shape, init_pose, seed), ...]) -> [GraspTarget]
        (the candidates of all requests optimised as one batch)
    GraspTarget(pose, joints, hand_vertices, frames, report), GraspReport, GraspSettings
    grasp_frames(scene, character_xy, count, seed) -> GraspFrames (candidate palm frames)
"""

from pykin_grasp.grasp.candidates import GraspFrames, grasp_frames
from pykin_grasp.grasp.target import GraspReport, GraspSettings, GraspTarget, TargetRequest, target_pose, target_poses

__all__ = ["GraspFrames", "GraspReport", "GraspSettings", "GraspTarget", "TargetRequest", "grasp_frames", "target_pose", "target_poses"]
