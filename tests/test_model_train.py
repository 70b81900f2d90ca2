"""``pykin-grasp train``: the run folder, exact resume, determinism, refusals, and DDP (torchrun,
gloo, 2 processes) against one process with the doubled batch."""

import csv
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

REPO = Path(__file__).resolve().parents[1]
TINY_ARGS = ["--config", "tiny", "--batch", "4", "--threads", "1", "--no-progress"]


@pytest.fixture(scope="module")
def dataset_dir(anny_body, tmp_path_factory):
    from model_cases import write_small_dataset

    return write_small_dataset(tmp_path_factory.mktemp("train_data") / "ds", anny_body)


def run_train(*args) -> int:
    from pykin_grasp import cli

    return cli.main(["train", *map(str, args)])


def weights(run_dir):
    from pykin_grasp.model.checkpoint import load_checkpoint

    return load_checkpoint(Path(run_dir) / "last.safetensors")


@pytest.fixture(scope="module")
def straight_run(dataset_dir, tmp_path_factory):
    """4 steps of the tiny config in one go."""
    out = tmp_path_factory.mktemp("runs") / "straight"
    assert run_train("--data", dataset_dir, "--out", out, "--steps", 4, *TINY_ARGS) == 0
    return out


def test_a_run_leaves_its_log_plot_and_a_recorded_checkpoint(straight_run, dataset_dir):
    rows = list(csv.DictReader((straight_run / "log.csv").open()))
    assert [int(r["step"]) for r in rows] == [1, 2, 3, 4]
    assert all(float(r["loss"]) > 0 for r in rows)
    validated = [r for r in rows if r["val_pskl_gen_data"]]
    assert [int(r["step"]) for r in validated] == [2, 4]  # val_every = 2 in the tiny config
    assert float(validated[-1]["val_end_mjd_body_mm"]) < 1e-2  # the given frames are kept
    assert (straight_run / "loss.png").stat().st_size > 1000
    checkpoint = weights(straight_run)
    training = checkpoint.metadata["training"]
    assert training["command"].startswith("pykin-grasp train --data") and "--steps 4" in training["command"]
    assert training["step"] == 4 and training["seed"] == 0 and len(training["data_index_hash"]) == 64
    assert checkpoint.metadata["config"]["batch"] == 4 and checkpoint.metadata["body"]["backend"] == "anny"
    from pykin_grasp.model import load

    inbetweener = load(straight_run / "last.safetensors")
    assert inbetweener.config.layers == 1


def test_resume_continues_exactly_and_runs_are_deterministic(straight_run, dataset_dir, tmp_path):
    out = tmp_path / "interrupted"
    assert run_train("--data", dataset_dir, "--out", out, "--steps", 2, *TINY_ARGS) == 0
    assert run_train("--data", dataset_dir, "--out", out, "--steps", 4, "--resume", *TINY_ARGS) == 0
    a, b = weights(straight_run).tensors, weights(out).tensors
    assert a.keys() == b.keys()
    for name in a:
        assert torch.equal(a[name], b[name]), name
    commands = weights(out).metadata["training"]["commands"]
    assert len(commands) == 2 and "--steps 2" in commands[0] and "--resume" in commands[1]
    rows = list(csv.DictReader((out / "log.csv").open()))
    straight = list(csv.DictReader((straight_run / "log.csv").open()))
    assert [r["loss"] for r in rows] == [r["loss"] for r in straight]


def test_train_refusals(straight_run, dataset_dir, tmp_path, capsys):
    assert run_train("--data", dataset_dir, "--out", straight_run, "--steps", 4, *TINY_ARGS) == 2
    assert "already holds a run" in capsys.readouterr().err
    assert run_train("--data", dataset_dir, "--out", straight_run, "--steps", 4, "--lr", "0.01", "--resume", *TINY_ARGS) == 2
    assert "another config (differs in ['lr'])" in capsys.readouterr().err
    assert run_train("--data", dataset_dir, "--out", tmp_path / "none", "--resume", *TINY_ARGS) == 2
    assert "holds no run" in capsys.readouterr().err
    assert run_train("--data", tmp_path, "--out", tmp_path / "x", *TINY_ARGS) == 2
    assert "no index.json" in capsys.readouterr().err
    assert run_train("--data", dataset_dir, "--out", tmp_path / "y", "--config", "nope", "--no-progress") == 2
    assert "--config must be one of" in capsys.readouterr().err


def test_init_starts_a_new_run_from_a_checkpoints_weights(straight_run, dataset_dir, tmp_path, capsys):
    """--init (fine-tuning): the new run's first loss is the checkpoint's own loss on that batch
    (its weights, not a fresh init), it trains at its own --lr, and it records its lineage;
    another architecture and --init with --resume are refused."""
    import hashlib

    start = straight_run / "last.safetensors"
    tuned = tmp_path / "tuned"
    assert run_train("--data", dataset_dir, "--out", tuned, "--steps", 2, "--lr", "1e-5", "--init", start, *TINY_ARGS) == 0
    fresh = tmp_path / "fresh"
    assert run_train("--data", dataset_dir, "--out", fresh, "--steps", 2, "--lr", "1e-5", *TINY_ARGS) == 0
    tuned_rows = list(csv.DictReader((tuned / "log.csv").open()))
    fresh_rows = list(csv.DictReader((fresh / "log.csv").open()))
    straight_rows = list(csv.DictReader((straight_run / "log.csv").open()))
    # the same first batch (seed 0): trained weights give a lower loss than the fresh init did
    assert float(tuned_rows[0]["loss"]) < float(fresh_rows[0]["loss"]) and float(straight_rows[0]["loss"]) == float(fresh_rows[0]["loss"])
    a, b = weights(straight_run).tensors, weights(tuned).tensors
    moved = max(float((a[k] - b[k]).abs().max()) for k in a if a[k].is_floating_point())
    assert 0.0 < moved < 1e-2  # two small steps from the checkpoint's weights
    record = weights(tuned).metadata["training"]
    assert record["init"]["sha256"] == hashlib.sha256(start.read_bytes()).hexdigest()
    assert record["init"]["step"] == 4 and "--steps 4" in record["init"]["commands"][0]
    assert weights(tuned).metadata["config"]["lr"] == 1e-5
    # a resumed fine-tuning run keeps its lineage
    assert run_train("--data", dataset_dir, "--out", tuned, "--steps", 3, "--lr", "1e-5", "--resume", *TINY_ARGS) == 0
    assert weights(tuned).metadata["training"]["init"] == record["init"]
    assert run_train("--data", dataset_dir, "--out", tmp_path / "z", "--init", start, "--resume", *TINY_ARGS) == 2
    assert "pass one of them" in capsys.readouterr().err
    assert run_train("--data", dataset_dir, "--out", tmp_path / "w", "--config", "default", "--batch", "4", "--steps", 1, "--threads", "1", "--no-progress", "--init", start) == 2
    assert "another architecture" in capsys.readouterr().err


@pytest.mark.skipif(shutil.which("torchrun") is None, reason="torchrun is not installed")
def test_ddp_two_processes_equal_one_process_with_the_doubled_batch(dataset_dir, tmp_path):
    """In float64 (--double): in float32 the round-off of the batch split flips the sign of
    near-zero L1 residuals, and Adam's normalised first steps turn those into lr-sized moves."""
    single = tmp_path / "single"
    assert run_train("--data", dataset_dir, "--out", single, "--steps", 4, "--double", *TINY_ARGS) == 0
    out = tmp_path / "ddp"
    env = {**os.environ, "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""), "PYKIN_GRASP_DDP_BACKEND": "gloo", "OMP_NUM_THREADS": "1"}
    command = [shutil.which("torchrun"), "--nproc_per_node", "2", "--master_port", "29517", "-m", "pykin_grasp.cli", "train",
               "--data", str(dataset_dir), "--out", str(out), "--steps", "4", "--double", *TINY_ARGS]
    done = subprocess.run(command, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    ddp = weights(out)
    # Every checkpoint measured the ranks' weights against rank 0's: DDP kept them equal.
    assert ddp.metadata["training"]["world_size"] == 2
    assert ddp.metadata["training"]["rank_weight_difference"] == 0.0
    # Batch 4 over 2 processes (2 each) = one process with batch 4, within float tolerance.
    one = weights(single).tensors
    assert ddp.metadata["training"]["dtype"] == "float64"
    for name, tensor in ddp.tensors.items():
        assert torch.allclose(tensor, one[name], atol=1e-6, rtol=1e-6), name
    # The runs did train: the weights moved from their initialisation by far more than that.
    assert float((one["head.weight"]).abs().max()) > 1e-4


def test_a_run_with_scene_inputs_and_the_foot_term_round_trips(anny_body, tmp_path):
    """A few steps of the tiny config seeing the furniture and the object, with the foot term,
    on sequences with a table, a counter or a shelf ahead: its checkpoint records the scene
    inputs and loads with ``model.load`` to the same weights and the same scene-dependent output."""
    import json

    import numpy as np

    from model_cases import write_small_dataset
    from pykin_grasp import data
    from pykin_grasp.model import load
    from pykin_grasp.model.scene import SceneInputs

    tables = write_small_dataset(tmp_path / "tables", anny_body, count=12, tables=True)
    config = tmp_path / "scene.json"
    config.write_text(json.dumps({"base": "tiny", "scene_inputs": ["solids", "object"], "w_feet": 10.0}))
    out = tmp_path / "run"
    assert run_train("--data", tables, "--out", out, "--steps", 3, "--config", config, "--batch", "4", "--threads", "1", "--no-progress") == 0
    rows = list(csv.DictReader((out / "log.csv").open()))
    assert [int(r["step"]) for r in rows] == [1, 2, 3] and all(float(r["feet"]) > 0 for r in rows)
    checkpoint = weights(out)
    assert checkpoint.metadata["config"]["scene_inputs"] == ["solids", "object"] and checkpoint.metadata["config"]["w_feet"] == 10.0
    model = load(out / "last.safetensors", anny_body)
    assert model.config.scene_inputs == ("solids", "object")
    for name, tensor in checkpoint.tensors.items():
        assert torch.equal(model.network.state_dict()[name], tensor), name
    # the statistics of the scene came from the data: the solids' centres lie ahead (-Y)
    assert float(model.network.solid_mean[1]) < -0.5 and float(model.network.solid_std[0]) < 1.0
    item = data.GraspMotionDataset(tables, "val")[0]
    X = item["X"]
    scene = SceneInputs.of(item["table"].numpy(), item["object_pose"].numpy())
    seen = model.generate(X[0], X[-1], item["bone_lengths"], len(X), shape=item["shape"], scene=scene)
    empty = model.generate(X[0], X[-1], item["bone_lengths"], len(X), shape=item["shape"])
    assert seen.X.shape == X.shape and torch.equal(seen.X[-1], X[-1]) and not torch.allclose(seen.X, empty.X)
    # trained 3 steps from the zero head: the scene already moves the in-between frames
    assert np.isfinite(seen.X.numpy()).all()
