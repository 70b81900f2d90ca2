"""The post-processing chains as motion methods (Table I's rows): ``interp+p1``,
``interp+p1+p2``, ``interp+p1+p2+p3`` and the same after ``model``; the ``+p3`` chains run the
scene clearance ("clear") between p2 and p3, as ``generate`` does.

The model is looked up by name when a chain runs (``motion.get_method("model")``), so these
chains exist before a model is installed and fail with a clear error until one is. Before p2
the foot contacts are labelled from the motion itself (:func:`post.label_foot_contacts`), also
for a motion that carries the network's probabilities (``post_process(..., contacts="motion")``
keeps those: the paper's rule).
"""

from __future__ import annotations

import time

from pykin_grasp.motion import MethodContext, Motion, get_method, register_method
from pykin_grasp.post.clearance import clear_scene
from pykin_grasp.post.feet import fix_foot_skating, label_foot_contacts
from pykin_grasp.post.filter import mean_filter
from pykin_grasp.post.hand import refine_hand

__all__ = ["CHAINS", "CHAIN_STAGES", "CONTACT_RULES", "STAGES", "post_process", "chain_method"]

STAGES = ("p1", "p2", "clear", "p3")
# Table I's rows by the paper's names; the full chain also keeps the body out of the furniture
CHAIN_STAGES = {"p1": ("p1",), "p1+p2": ("p1", "p2"), "p1+p2+p3": ("p1", "p2", "clear", "p3")}
CHAINS = tuple(f"{base}+{name}" for base in ("interp", "model") for name in CHAIN_STAGES)


CONTACT_RULES = ("labels", "motion")


def post_process(motion: Motion, stages=STAGES, context: MethodContext | None = None, contacts: str = "labels") -> Motion:
    """``motion`` through the named stages, in order ("p1", "p2", "clear", "p3").

    ``context`` (optional) lends its shaped body and loaded object, so nothing is rebuilt.
    ``contacts`` says which foot contacts p2 pins: "labels" (default) labels them from the motion
    itself (:func:`label_foot_contacts` with ``slower_foot=True``); "motion" takes the motion's
    own (the paper's rule: the network's probabilities), labelling only a motion that has none.
    The labels are the default because the network's contact runs outlast the plant (most pins
    then lie out of the leg's reach: model+p1+p2 leaves SKATING near 10 cm/s with them, under
    1 cm/s with the labels). The labelling is timed as "contacts".
    """
    if contacts not in CONTACT_RULES:
        raise ValueError(f"contacts must be one of {CONTACT_RULES}, got {contacts!r}")
    body = None if context is None else context.shaped_body
    for stage in stages:
        if stage == "p1":
            motion = mean_filter(motion, body=body)
        elif stage == "p2":
            if motion.contacts is None or contacts == "labels":
                started = time.perf_counter()
                labels = label_foot_contacts(motion, slower_foot=True)
                motion = motion.replace(contacts=labels).with_timing("contacts", time.perf_counter() - started)
            motion = fix_foot_skating(motion)
        elif stage == "clear":
            motion = clear_scene(motion, body=body)
        elif stage == "p3":
            grasp_object = None if context is None else context.grasp_object
            motion = refine_hand(motion, grasp_object, body=body)
        else:
            raise ValueError(f"unknown post-processing stage {stage!r}: expected one of {STAGES}")
    return motion


def _base_method(name: str):
    try:
        return get_method(name)
    except ValueError as error:
        if name == "model":
            raise ValueError(
                "the 'model' method is not installed: the model+p... chains need pykin_grasp.model "
                "(a trained checkpoint registered as 'model'); interp+p1+p2+p3 runs without it"
            ) from error
        raise


def chain_method(base: str, stages, name: str | None = None):
    """The method ``base`` followed by ``stages``: ``method(initial_X, target_X, context, length) -> Motion``,
    recorded as ``name`` (default ``base+stage+...``)."""
    stages = tuple(stages)
    name = f"{base}+{'+'.join(stages)}" if name is None else name

    def method(initial_X, target_X, context: MethodContext, length: int) -> Motion:
        from pykin_grasp.motion import as_motion

        started = time.perf_counter()
        result = _base_method(base)(initial_X, target_X, context, length)
        motion = as_motion(result, context, target_X, base, time.perf_counter() - started)
        motion = post_process(motion, stages, context)
        return motion.replace(info={**motion.info, "method": name})

    method.__name__ = name.replace("+", "_")
    method.__doc__ = f"``{base}`` then post-processing {', '.join(stages)}."
    return method


for _chain in CHAINS:
    _base, _name = _chain.split("+", 1)
    register_method(_chain, chain_method(_base, CHAIN_STAGES[_name], _chain))
