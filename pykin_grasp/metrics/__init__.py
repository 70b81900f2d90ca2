"""The paper's metrics (END-MJD, PSKL-J, INTER-VOLUME, SKATING) and the extras, as functions over
arrays, plus the evaluation harness that prints Table I for any motion source.

    from pykin_grasp import metrics
    metrics.end_mjd(joints_last, target_joints, body_idx, hand_idx)   # EndMJD(body_mm, hand_mm)
    metrics.pskl_j(generated, reference, fps=30)                       # PSKL(gen->ref, ref->gen)
    metrics.inter_volume(hand_vertices, hand_faces, obj)               # InterVolume(v1/v5/v10 cm^3)
    metrics.skating(foot_joints, fps=30)                               # Skating(cm/s, ratio)
    report = metrics.evaluate(motions_or_items, ["interp", "interp+smooth"])   # methods: pykin_grasp.motion
"""

from pykin_grasp.metrics.contact import FingertipDistances, InterVolume, fingertip_distances, inter_volume
from pykin_grasp.metrics.motion import (
    PSKL,
    BoneLengthDrift,
    EndMJD,
    FootGround,
    Skating,
    bone_length_drift,
    end_mjd,
    foot_ground,
    jerk,
    pskl_j,
    skating,
)

__all__ = [
    "PSKL",
    "BoneLengthDrift",
    "EndMJD",
    "FingertipDistances",
    "FootGround",
    "InterVolume",
    "Skating",
    "bone_length_drift",
    "end_mjd",
    "fingertip_distances",
    "foot_ground",
    "inter_volume",
    "jerk",
    "pskl_j",
    "skating",
    "evaluate",
    "evaluate_dataset",
]

# The harness needs torch and the body model: load it only when one of its names is used.
_HARNESS_NAMES = ("evaluate", "evaluate_dataset")


def __getattr__(name):
    if name in _HARNESS_NAMES:
        from pykin_grasp.metrics import harness

        return getattr(harness, name)
    raise AttributeError(f"module 'pykin_grasp.metrics' has no attribute {name!r}")
