"""Post-processing of motions (paper III.B and III.C, Table I): each stage is a function
``Motion -> Motion`` that works on any motion (the model's, ``interp``'s, a user's) and asks the
compiled geometry its geometric questions.

    from pykin_grasp import post
    smooth = post.mean_filter(motion)                   # p1
    planted = post.fix_foot_skating(smooth)             # p2 (needs motion.contacts)
    cleared = post.clear_scene(planted)                 # "clear": the body out of motion.table's solids
    labelled = motion.replace(contacts=post.label_foot_contacts(motion))   # for contact-less motions
    clean = post.refine_hand(cleared, grasp_object)     # p3 (needs motion.object's placement)

Each stage also has a ``*_with_report`` form returning (Motion, report dataclass): what it
changed and how long it took. The chained methods (``interp+p1+p2+p3``, ``model+p1``, ...) are
registered in :mod:`pykin_grasp.post.methods`.
"""

from pykin_grasp.post.clearance import ClearanceReport, clear_scene, clear_scene_with_report, scene_depths
from pykin_grasp.post.feet import (
    ContactGroup,
    FootSkatingReport,
    fix_foot_skating,
    fix_foot_skating_with_report,
    foot_contact_groups,
    label_foot_contacts,
)
from pykin_grasp.post.filter import MeanFilterReport, mean_filter, mean_filter_with_report
from pykin_grasp.post.hand import (
    HandRefinementReport,
    HandRefinementSettings,
    cone_wrist_path,
    refine_hand,
    refine_hand_with_report,
    refine_hands,
    refine_hands_with_report,
)

__all__ = [
    "ClearanceReport",
    "ContactGroup",
    "clear_scene",
    "clear_scene_with_report",
    "scene_depths",
    "HandRefinementReport",
    "HandRefinementSettings",
    "cone_wrist_path",
    "refine_hand",
    "refine_hand_with_report",
    "refine_hands",
    "refine_hands_with_report",
    "FootSkatingReport",
    "MeanFilterReport",
    "fix_foot_skating",
    "fix_foot_skating_with_report",
    "foot_contact_groups",
    "label_foot_contacts",
    "mean_filter",
    "mean_filter_with_report",
]
