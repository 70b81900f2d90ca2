"""The whole pipeline in one call: object + placement -> target pose -> model -> post-processing.

    from pykin_grasp.pipeline import generate, generate_many, Placement, GraspRequest
    motion = generate("mug", placement=Placement(distance=1.5, direction=0.5, height=0.8))
    motions = generate_many([GraspRequest("mug", seed=s) for s in range(16)])

Public names:
    generate(object, *, placement | scene, body, shape, init_pose, length, steps, device, seed,
             progress) -> motion.Motion
    generate_many(requests, *, body, steps, device, progress) -> list of motion.Motion
    Placement(distance, direction, height, yaw), GraspRequest(object, placement, shape,
        init_pose, length, seed), UnreachedGraspWarning, BeyondTrainingDataWarning (a request the
        data does not cover: motion.info["beyond_training_data"]), load_body(name)
    LengthRule, DEFAULT_LENGTH_RULE, length_features(initial_X, target_X) -> LengthFeatures
"""

from pykin_grasp.pipeline.generate import (
    STEPS,
    SUPPORTED_DISTANCE_M,
    SUPPORTED_HEIGHT_M,
    BeyondTrainingDataWarning,
    GraspRequest,
    Placement,
    UnreachedGraspWarning,
    generate,
    generate_many,
    load_body,
)
from pykin_grasp.pipeline.length import DEFAULT_LENGTH_RULE, LengthFeatures, LengthRule, length_features

__all__ = [
    "DEFAULT_LENGTH_RULE",
    "GraspRequest",
    "LengthFeatures",
    "LengthRule",
    "Placement",
    "STEPS",
    "UnreachedGraspWarning",
    "BeyondTrainingDataWarning",
    "SUPPORTED_DISTANCE_M",
    "SUPPORTED_HEIGHT_M",
    "generate",
    "generate_many",
    "length_features",
    "load_body",
]
