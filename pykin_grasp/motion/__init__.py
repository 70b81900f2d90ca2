"""Motions as values, and the registry of the methods that make them.

    from pykin_grasp.motion import Motion, BodyRef, ObjectRef, MethodContext, register_method
    motion = Motion.load("walk.npz")
    method = get_method("interp")              # method(initial_X, target_X, context, length) -> Motion

Every stage from the model on takes and returns a :class:`Motion`.
"""

from pykin_grasp.motion.methods import (
    METHODS,
    MethodContext,
    MotionMethod,
    as_motion,
    get_method,
    interpolate_poses,
    method_names,
    register_lazy,
    register_method,
)
from pykin_grasp.motion.motion import (
    MOTION_FORMAT_VERSION,
    OBJECT_SOURCES,
    BodyRef,
    Motion,
    ObjectRef,
    table_from_array,
    table_to_array,
)

__all__ = [
    "METHODS",
    "MOTION_FORMAT_VERSION",
    "OBJECT_SOURCES",
    "BodyRef",
    "MethodContext",
    "Motion",
    "MotionMethod",
    "ObjectRef",
    "as_motion",
    "get_method",
    "interpolate_poses",
    "method_names",
    "register_lazy",
    "register_method",
    "table_from_array",
    "table_to_array",
]
