"""The registered post-processing chains."""

from __future__ import annotations

import pytest
import torch
from post_motions import walk_motion

import pykin_grasp.post.methods as chains
from pykin_grasp.data import procedural
from pykin_grasp.motion import METHODS, MethodContext, get_method


def test_every_chain_is_registered():
    assert set(chains.CHAINS) == {
        "interp+p1", "interp+p1+p2", "interp+p1+p2+p3", "model+p1", "model+p1+p2", "model+p1+p2+p3",
    }  # fmt: skip
    assert all(name in METHODS for name in chains.CHAINS)


def test_interp_chain_labels_contacts_and_times_each_stage(anny_body):
    character = procedural.character_of(anny_body, anny_body.random_shapes(1, seed=7)[0])
    reference = walk_motion(anny_body, character, 1.0, 0.3, 2)
    context = MethodContext.of(anny_body, reference)
    motion = get_method("interp+p1+p2")(reference.X[0], reference.target_X, context, reference.length)
    assert set(motion.timings) == {"interp", "p1", "contacts", "p2"}
    assert motion.info["method"] == "interp+p1+p2" and motion.contacts is not None
    plain = get_method("interp")(reference.X[0], reference.target_X, context, reference.length)
    assert torch.equal(motion.X[0], plain.X[0]) and torch.equal(motion.X[-1], plain.X[-1])


def test_model_chains_say_the_model_is_missing(anny_body):
    try:  # the model registers itself lazily: ask for it, not for its name in METHODS
        get_method("model")
    except ValueError:
        pass
    else:
        pytest.skip("a model is installed (the shipped default model)")
    character = procedural.character_of(anny_body, anny_body.random_shapes(1, seed=7)[0])
    reference = walk_motion(anny_body, character, 0.6, 0.0, 1)
    context = MethodContext.of(anny_body, reference)
    with pytest.raises(ValueError, match="'model' method is not installed"):
        get_method("model+p1+p2+p3")(reference.X[0], reference.target_X, context, reference.length)
