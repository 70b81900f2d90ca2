"""The shipped default model: it loads offline, fits the package's body model, records how it
was made, sees the scene its config names, and beats the naive in-between on procedural grasp
motions it never saw. And the scene-free model shipped before the network took scene inputs
(kept in tests/data) still loads and gives the output it gave then."""

from pathlib import Path

import numpy as np
import pytest
import torch

from pykin_grasp.model import default_checkpoint_path

needs_default = pytest.mark.skipif(not default_checkpoint_path().is_file(), reason="no default model shipped in this tree")
DATA = Path(__file__).parent / "data"


def test_the_scene_free_model_of_before_loads_and_gives_its_output_of_then(anny_body):
    """``model_scene_free_reference.npz``: that model's ``predict`` on a fixed 75-frame request,
    saved by the code before scene inputs existed; the same file read now must give it exactly."""
    from pykin_grasp.model import load

    old = load(DATA / "model_scene_free.safetensors", anny_body)
    assert old.config.scene_inputs == () and old.config.w_feet == 0.0
    assert not any(name.startswith(("solid", "object")) for name in old.network.state_dict())
    reference = np.load(DATA / "model_scene_free_reference.npz")
    shape = anny_body.default_shape()
    X0, XT = torch.as_tensor(reference["X0"])[None], torch.as_tensor(reference["XT"])[None]
    with torch.no_grad():
        bones = anny_body.bone_lengths(shape).float()
    result = old.predict(X0, XT, bones, torch.tensor([75]), anny_body.with_shape(shape))
    assert torch.equal(result.X[0], torch.as_tensor(reference["X"]))
    assert torch.equal(result.contacts[0], torch.as_tensor(reference["contacts"]))
    # it runs in the pipeline's way too: a scene given to a scene-free model changes nothing
    from pykin_grasp.model.scene import SceneInputs
    from pykin_grasp.objects import Table

    scene = SceneInputs.stack([SceneInputs.of(Table.draw("table", 0.8, (0.0, -1.2), 0.0, seed=0), np.eye(4))])
    assert torch.equal(old.predict(X0, XT, bones, torch.tensor([75]), anny_body.with_shape(shape), scene).X, result.X)


@pytest.fixture(scope="module")
def default_model(anny_body):
    from pykin_grasp.model import load_default

    return load_default(anny_body)


@needs_default
def test_default_model_loads_and_fits_the_body_model(default_model, anny_body):
    from pykin_grasp import __version__
    from pykin_grasp.model import BodySignature

    assert default_checkpoint_path().stat().st_size <= 20 * 2**20
    meta = default_model.metadata
    assert BodySignature.from_json(meta["body"]) == BodySignature.of(anny_body)
    assert meta["package_version"] == __version__
    training = meta["training"]
    assert training["command"].startswith("pykin-grasp train")
    assert training["data_command"].startswith("pykin-grasp make-dataset")
    assert len(training["data_index_hash"]) == 64 and training["step"] > 0
    assert default_model.config.max_length >= 180


@needs_default
def test_default_model_sees_the_scene_its_config_names(default_model, anny_body):
    from pykin_grasp.model.scene import SceneInputs
    from pykin_grasp.objects import Table

    if not default_model.config.scene_inputs:
        pytest.skip("the shipped model takes no scene inputs")
    shape = anny_body.default_shape()[0]
    X0 = anny_body.standing_pose(shape).to_vector()
    XT = X0.clone()
    XT[1] -= 1.2
    pose = np.eye(4)
    pose[:3, 3] = (0.0, -1.6, 0.8)
    near = default_model.generate(X0, XT, None, 60, shape=shape, scene=SceneInputs.of(Table.draw("table", 0.8, (0.0, -1.6), 0.0, seed=0), pose))
    far = default_model.generate(X0, XT, None, 60, shape=shape, scene=SceneInputs.of(Table.draw("counter", 0.8, (0.0, -1.9), 1.0, seed=0), pose))
    assert (near.X - far.X).abs().max() > 1e-4


@needs_default
def test_default_model_is_the_model_method(default_model, anny_body):
    import pykin_grasp.model.inbetweener  # noqa: F401  (registers "model")
    from pykin_grasp.motion import BodyRef, MethodContext, get_method

    shape = anny_body.default_shape()[0]
    context = MethodContext.of(anny_body, BodyRef("anny", shape.numpy()))
    X0 = anny_body.standing_pose(shape).to_vector()
    XT = X0.clone()
    XT[1] -= 1.2
    motion = get_method("model")(X0, XT, context, 75)
    assert motion.X.shape == (75, 225) and motion.contacts.shape == (75, 2)
    assert torch.equal(motion.X[-1], XT) and motion.info["method"] == "model"


@pytest.fixture(scope="module")
def procedural_sequences():
    """8 procedural walk-and-grasp sequences from a base seed the training data did not use."""
    from pykin_grasp.data import ProceduralSettings, ProceduralSource

    source = ProceduralSource(ProceduralSettings(starts_per_target=8))
    return list(source.generate(987_654, range(8)))


@needs_default
def test_default_model_beats_interp_on_procedural_sequences(default_model, anny_body, procedural_sequences):
    from pykin_grasp.body import Pose
    from pykin_grasp.metrics import pskl_j
    from pykin_grasp.motion import get_method, BodyRef, MethodContext

    generated, interpolated, reference = [], [], []
    for sequence in procedural_sequences:
        X = torch.as_tensor(sequence["X"])
        shape = torch.as_tensor(sequence["shape"])
        context = MethodContext.of(anny_body, BodyRef("anny", sequence["shape"]))
        ours = default_model.generate(X[0], X[-1], None, len(X), context=context)
        interp = get_method("interp")(X[0], X[-1], context, len(X))
        with torch.no_grad():
            reference.append(anny_body.forward(Pose.from_vector(X, anny_body), shape).joints.numpy())
        generated.append(ours.joints.numpy())
        interpolated.append(interp.joints.numpy())
    ours, theirs = pskl_j(generated, reference), pskl_j(interpolated, reference)
    assert ours.generated_to_reference < theirs.generated_to_reference
    assert ours.reference_to_generated < theirs.reference_to_generated
