"""Hostile files and absurd requests: each refused with a ValueError / TypeError that names the
field and what was expected, before any large allocation."""

import warnings

import numpy as np
import pytest
import trimesh

from pykin_grasp import objects


def test_a_nan_vertex_is_named_as_such_not_as_an_open_sheet(tmp_path):
    path = tmp_path / "nan.obj"
    box = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
    lines = [f"v {x} {y} {z}" for x, y, z in box.vertices]
    lines[3] = "v nan 0.05 0.05"
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in box.faces]
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match="NaN or infinite vertex coordinates"):
        objects.load(path)
    lines[3] = "v inf 0.05 0.05"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match="NaN or infinite vertex coordinates"):
        objects.load(path)


def test_a_huge_closed_box_is_refused_with_the_scale_that_would_fit(tmp_path):
    path = tmp_path / "huge.stl"
    trimesh.creation.box(extents=(1e12, 1e12, 1e12)).export(path)
    with pytest.raises(ValueError, match=r"across after scale=1; a graspable object is under 3 m.*pass its scale"):
        objects.load(path)
    millimetres = tmp_path / "mm.stl"
    trimesh.creation.box(extents=(80.0, 80.0, 120.0)).export(millimetres)  # a box modelled in mm
    with pytest.raises(ValueError, match=r"scale=0\.001 would make it 0\.12 m"):
        objects.load(millimetres)
    assert objects.load(millimetres, scale=0.001).extents == pytest.approx((0.08, 0.08, 0.12))


def test_scale_and_seed_of_the_wrong_kind_name_themselves(tmp_path):
    path = tmp_path / "box.stl"
    trimesh.creation.box(extents=(0.1, 0.1, 0.1)).export(path)
    with pytest.raises(TypeError, match="scale must be a number"):
        objects.load(path, scale="1")
    with pytest.raises(ValueError, match=r"seed must be in \[0, 2\*\*32\), got -1"):
        objects.load("mug", seed=-1)


def test_disjoint_parts_load_with_a_warning(tmp_path):
    spheres = [trimesh.creation.icosphere(subdivisions=1, radius=0.002).apply_translation((0.01 * i, 0.0, 0.0)) for i in range(50)]
    path = tmp_path / "dust.stl"
    trimesh.util.concatenate(spheres).export(path)
    with pytest.warns(objects.MeshRepairWarning, match="50 disjoint parts loaded as one object"):
        objects.load(path)
    single = tmp_path / "one.stl"
    trimesh.creation.box(extents=(0.1, 0.1, 0.1)).export(single)
    with warnings.catch_warnings():
        warnings.simplefilter("error", objects.MeshRepairWarning)
        objects.load(single)


def test_generate_names_a_device_that_is_not_here():
    import torch

    import pykin_grasp

    with pytest.raises(ValueError, match=r"device must be 'cpu', 'cuda' or 'cuda:N', got 'banana'"):
        pykin_grasp.generate("mug", device="banana", steps=())
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="no CUDA device"):
            pykin_grasp.generate("mug", device="cuda:7", steps=())
    with pytest.raises(TypeError, match="device must be a device name"):
        pykin_grasp.generate("mug", device=3, steps=())


@pytest.mark.parametrize(
    "arguments, words",
    [
        (["--export", "npz,,glb"], "has an empty entry"),
        (["--steps", ""], "has an empty entry"),
        (["--steps", "p1,,p2"], "has an empty entry"),
    ],
)
def test_the_grasp_command_refuses_empty_list_entries_before_generating(tmp_path, capsys, arguments, words):
    from pykin_grasp.cli import main

    assert main(["grasp", "--object", "mug", "--out", str(tmp_path / "out"), *arguments]) == 2
    assert words in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_the_grasp_command_refuses_an_out_that_is_a_file_before_generating(tmp_path, capsys, monkeypatch):
    import importlib

    from pykin_grasp.cli import main

    generate_module = importlib.import_module("pykin_grasp.pipeline.generate")

    def never(*args, **kwargs):  # the check must come first: nothing is generated
        raise AssertionError("generate ran before --out was checked")

    monkeypatch.setattr(generate_module, "generate", never)
    target = tmp_path / "taken"
    target.write_text("a user's file")
    assert main(["grasp", "--object", "mug", "--out", str(target)]) == 2
    assert "is a file; expected a folder" in capsys.readouterr().err
    assert target.read_text() == "a user's file"


def test_absurd_placements_are_refused_with_the_range():
    from pykin_grasp import Placement

    for distance in (50.0, 1e300):
        with pytest.raises(ValueError, match=r"Placement.distance must be in \(0, 6\] m"):
            Placement(distance=distance)
    with pytest.raises(ValueError, match=r"Placement.height must be in \(0, 2\] m"):
        Placement(height=3.5)


def test_the_grasp_command_refuses_a_walk_of_50_m(tmp_path, capsys):
    from pykin_grasp.cli import main

    assert main(["grasp", "--object", "mug", "--distance", "50", "--out", str(tmp_path / "out")]) == 2
    assert "Placement.distance must be in (0, 6] m" in capsys.readouterr().err


def test_a_request_beyond_the_training_data_is_warned_about_and_recorded(anny_body):
    import pykin_grasp
    from pykin_grasp import Placement
    from pykin_grasp.data.procedural import ProceduralSettings

    far = ProceduralSettings().start_distance[1] + 0.8
    with pytest.warns(pykin_grasp.BeyondTrainingDataWarning, match="beyond the training data: a walk of"):
        motion = pykin_grasp.generate("mug", placement=Placement(far, 0.0, 0.8, 0.0), body=anny_body, steps=())
    assert motion.info["beyond_training_data"] and "walk of" in motion.info["beyond_training_data"][0]
    with warnings.catch_warnings():
        warnings.simplefilter("error", pykin_grasp.BeyondTrainingDataWarning)
        near = pykin_grasp.generate("mug", placement=Placement(1.2, 0.0, 0.8, 0.0), body=anny_body, steps=())
    assert near.info["beyond_training_data"] == []


# ---- checkpoints: refused from their metadata and digest, before anything large is built ------


def _forged(tmp_path, name, change=None, tensors_change=None):
    """The shipped checkpoint re-saved (with a digest) after ``change(metadata)`` and
    ``tensors_change(tensors)``."""
    from pykin_grasp.model import checkpoint as ckpt
    from pykin_grasp.model.inbetweener import default_checkpoint_path

    loaded = ckpt.read_tensors(default_checkpoint_path())
    metadata = {k: v for k, v in loaded.metadata.items() if k not in ("magic", "format_version", "tensors_sha256")}
    tensors = dict(loaded.tensors)
    if change is not None:
        change(metadata)
    if tensors_change is not None:
        tensors_change(tensors)
    path = tmp_path / f"{name}.safetensors"
    ckpt.save_tensors(path, tensors, metadata)
    return path


@pytest.mark.parametrize(
    "field, value, words",
    [
        ("width", 10**9, "ModelConfig.width must be at most 4096"),
        ("ffn", 10**12, "ModelConfig.ffn must be at most 16384"),
        ("layers", 10**6, "ModelConfig.layers must be at most 64"),
        ("width", 10**30, "ModelConfig.width must be at most 4096"),
        ("max_length", 10**9, "ModelConfig.max_length must be at most 4096"),
        ("lr", "fast", "ModelConfig.lr must be a number"),
        ("layers", 60, "its tensors do not fit its config"),
    ],
)
def test_a_forged_config_is_refused_before_the_network_is_built(tmp_path, anny_body, field, value, words):
    import time

    from pykin_grasp import model
    from pykin_grasp.model.checkpoint import CheckpointError

    path = _forged(tmp_path, "forged", lambda metadata: metadata["config"].update({field: value}))
    started = time.perf_counter()
    with pytest.raises(CheckpointError, match=words):
        model.load(path, anny_body)
    assert time.perf_counter() - started < 5.0  # nothing of the claimed size was built


def test_a_body_record_with_a_string_dim_is_refused(tmp_path, anny_body):
    from pykin_grasp import model
    from pykin_grasp.model.checkpoint import CheckpointError

    path = _forged(tmp_path, "string_dim", lambda metadata: metadata["body"].update(pose_dim="225"))
    with pytest.raises(CheckpointError, match="pose_dim as an int"):
        model.load(path, anny_body)


def test_flipped_bytes_in_a_checkpoint_are_seen_by_its_digest(tmp_path, anny_body):
    from pykin_grasp import model
    from pykin_grasp.model.checkpoint import CheckpointError

    path = _forged(tmp_path, "good")
    assert model.load(path, anny_body) is not None  # the re-saved checkpoint is sound
    raw = bytearray(path.read_bytes())
    header = int.from_bytes(raw[:8], "little")
    raw[8 + header + 1000] ^= 0x40  # one exponent bit of a weight, inside the data
    path.write_bytes(bytes(raw))
    with pytest.raises(CheckpointError, match="do not match the digest"):
        model.load(path, anny_body)


def test_absurd_finite_weights_are_refused(tmp_path, anny_body):
    import torch

    from pykin_grasp import model
    from pykin_grasp.model.checkpoint import CheckpointError

    def huge(tensors):
        name = next(n for n, t in tensors.items() if t.is_floating_point() and t.numel() > 10)
        tensors[name] = tensors[name].clone()
        tensors[name].view(-1)[:10] = 1e30

    with pytest.raises(CheckpointError, match="holds a value of 1e"):
        model.load(_forged(tmp_path, "huge", tensors_change=huge), anny_body)
    assert torch.isfinite(torch.tensor(1e30))  # finite: only the bound catches it


def test_deeply_nested_checkpoint_metadata_is_refused_without_recursing(tmp_path, anny_body):
    import json

    from pykin_grasp import model
    from pykin_grasp.model.checkpoint import CheckpointError

    deep = json.loads("[" * 100 + "]" * 100)
    with pytest.raises(CheckpointError, match="nests 10[0-9] levels deep"):
        model.load(_forged(tmp_path, "deep", lambda metadata: metadata["training"].update(nest=deep)), anny_body)


@pytest.mark.parametrize(
    "arguments, words",
    [(["--device", "banana"], "--device must be 'cpu', 'cuda' or 'cuda:N', got 'banana'"), (["--threads", "0"], "--threads must be an int >= 1")],
)
def test_train_refuses_a_bad_device_or_thread_count(tmp_path, capsys, arguments, words):
    from pykin_grasp.cli import main

    assert main(["train", "--data", str(tmp_path / "none"), "--out", str(tmp_path / "run"), *arguments]) == 2
    assert words in capsys.readouterr().err


def test_the_grasp_command_refuses_a_length_it_cannot_measure_before_generating(tmp_path, capsys):
    from pykin_grasp.cli import main

    assert main(["grasp", "--object", "mug", "--length", "2", "--out", str(tmp_path / "out")]) == 2
    assert "--length must be at least 3 frames" in capsys.readouterr().err and not (tmp_path / "out").exists()


def test_a_negative_placement_seed_is_named():
    with pytest.raises(ValueError, match="seed must be an int >= 0, got -1"):
        objects.place_on_table(objects.load("mug"), seed=-1)


def test_a_flipped_byte_in_a_training_state_stops_the_resume(tmp_path):
    import torch

    from pykin_grasp.model.checkpoint import CheckpointError, read_tensors, save_tensors
    from pykin_grasp.model.training import _STATE_MAGIC

    path = tmp_path / "train_state.safetensors"
    state = {"rng": torch.arange(256, dtype=torch.uint8), "adam.exp_avg": torch.ones(64)}
    save_tensors(path, state, {"step": 7}, magic=_STATE_MAGIC)
    assert torch.equal(read_tensors(path, magic=_STATE_MAGIC).tensors["rng"], state["rng"])
    raw = bytearray(path.read_bytes())
    raw[-100] ^= 0x01  # inside the tensors' bytes, at the end of the file
    path.write_bytes(bytes(raw))
    with pytest.raises(CheckpointError, match="do not match the digest"):
        read_tensors(path, magic=_STATE_MAGIC)
