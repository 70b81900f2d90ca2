"""The dataset storage layer: shards written atomically, resume, lazy memory-mapped reading,
the padding collate, and the split rule — on sequences these tests make."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import torch

from pykin_grasp import data
from pykin_grasp.data import storage

D, J, K, S = 15, 7, 6, 4
OBJECTS = ("mug", "bowl", "camera", "box")
RULE = data.SplitRule(test_objects=("camera",), val_fraction=0.2, test_fraction=0.1)


def random_sequence(seed: int) -> dict:
    """A well-formed sequence of random content (the storage layer does not care what it means)."""
    rng = np.random.default_rng(seed)
    T = int(rng.integers(3, 12))
    X = rng.standard_normal((T, D)).astype(np.float32)
    name = OBJECTS[seed % len(OBJECTS)]
    pose = np.eye(4, dtype=np.float32)
    pose[:3, 3] = rng.uniform(-1, 1, 3)
    kind = float(seed % 3)  # the three furniture kinds (objects.FURNITURE_KINDS)
    table = (
        np.full(10, np.nan, np.float32)
        if seed % 3 == 0
        else np.array([0.7, 1.2, 0.8, *rng.uniform(-1, 1, 2), rng.uniform(-3, 3), kind, 0.04, 0.05, 0.05], np.float32)
    )
    # Hand-made items of format version 3: the three object sources, both body backends.
    source = ("procedural", "grab", "file")[seed % 3]
    mesh = {"procedural": "", "grab": f"/data/GRAB/tools/object_meshes/contact_meshes/{name}.ply", "file": f"meshes/{name}_{seed}.obj"}[source]
    backend, gender = ("anny", "neutral") if seed % 2 == 0 else ("smplx", ("male", "female", "neutral")[seed % 3])
    return {
        "X": X,
        "joints": rng.standard_normal((T, J, 3)).astype(np.float32),
        "contacts": (rng.random((T, 2)) > 0.5).astype(np.float32),
        "bone_lengths": rng.uniform(0.1, 0.5, K).astype(np.float32),
        "shape": rng.standard_normal(S).astype(np.float32),
        "body_backend": backend,
        "body_gender": gender,
        "object_name": name,
        "object_source": source,
        "object_seed": int(rng.integers(0, 2**31)),
        "object_mesh": mesh,
        "object_pose": pose,
        "table": table,
        "target_X": X[-1].copy(),
        "seed": seed,
        "length": T,
        "split": RULE.split_of(name, seed),
    }


class RandomSource:
    """A picklable sequence source; ``crash_at`` makes it fail like a killed run."""

    def __init__(self, crash_at: int | None = None) -> None:
        self.crash_at = crash_at

    def describe(self) -> dict:
        return {"kind": "test-random", "dims": [D, J, K, S]}

    def generate(self, base_seed, indices):
        for index in indices:
            if self.crash_at is not None and index >= self.crash_at:
                raise RuntimeError("simulated crash")
            yield random_sequence(data.sequence_seed(base_seed, index))


def read_all(root, split="all"):
    dataset = data.GraspMotionDataset(root, split)
    return {int(item["seed"]): item for item in (dataset[i] for i in range(len(dataset)))}


def test_round_trip_is_exact_and_items_are_tensors(tmp_path):
    written = [random_sequence(seed) for seed in range(23)]
    index = data.write_dataset(tmp_path / "ds", written, shard_size=5)
    assert [s.num_sequences for s in index.shards] == [5, 5, 5, 5, 3]
    assert index.dims == data.SequenceDims(D, J, K, S) and index.complete
    back = read_all(tmp_path / "ds")
    assert sorted(back) == list(range(23))
    for sequence in written:
        item = back[sequence["seed"]]
        for key in ("X", "joints", "contacts", "bone_lengths", "shape", "object_pose", "target_X"):
            assert item[key].dtype == torch.float32
            np.testing.assert_array_equal(item[key].numpy(), sequence[key])
        np.testing.assert_array_equal(item["table"].numpy(), sequence["table"])  # NaNs survive
        assert item["table"].shape == (10,)
        for key in ("body_backend", "body_gender", "object_name", "object_source", "object_mesh", "split"):
            assert type(item[key]) is str and item[key] == sequence[key]
        for key in ("seed", "object_seed"):
            assert item[key].dtype == torch.int64 and int(item[key]) == sequence[key]
        assert int(item["length"]) == sequence["length"] == item["X"].shape[0]
    assert {s["object_source"] for s in written} == {"procedural", "grab", "file"}
    assert {s["body_backend"] for s in written} == {"anny", "smplx"}
    assert data.load_index(tmp_path / "ds") and json.loads((tmp_path / "ds" / "index.json").read_text())["version"] == 3


def test_shards_are_memory_mapped_and_opened_lazily(tmp_path):
    data.write_dataset(tmp_path / "ds", [random_sequence(seed) for seed in range(12)], shard_size=4)
    dataset = data.GraspMotionDataset(tmp_path / "ds", "all")
    assert dataset._open == {}  # opening reads only the split labels
    dataset[0]
    arrays = dataset._open[0]
    assert list(dataset._open) == [0]
    assert isinstance(arrays["X"], np.memmap) and isinstance(arrays["joints"], np.memmap)
    item = dataset[1]
    item["X"][0, 0] = 123.0  # items own writable copies, the file is untouched
    assert float(data.GraspMotionDataset(tmp_path / "ds", "all")[1]["X"][0, 0]) != 123.0


def test_splits_partition_the_data_and_hold_out_objects(tmp_path):
    data.write_dataset(tmp_path / "ds", [random_sequence(seed) for seed in range(60)], shard_size=16)
    seeds = {split: set(read_all(tmp_path / "ds", split)) for split in data.SPLITS}
    assert set().union(*seeds.values()) == set(range(60))
    assert sum(len(s) for s in seeds.values()) == 60
    names = {split: {OBJECTS[s % 4] for s in seeds[split]} for split in data.SPLITS}
    assert "camera" not in names["train"] | names["val"] and "camera" in names["test"]
    assert len(seeds["val"]) > 0 and len(seeds["train"]) > len(seeds["val"])


def test_split_rule_depends_only_on_object_and_seed():
    rule = data.SplitRule(test_objects=("mug",), val_objects=("bowl",), val_fraction=0.25, test_fraction=0.25)
    assert {rule.split_of("mug", s) for s in range(50)} == {"test"}
    assert {rule.split_of("bowl", s) for s in range(50)} == {"val"}
    counts = {split: sum(rule.split_of("box", s) == split for s in range(4000)) for split in data.SPLITS}
    assert abs(counts["val"] / 4000 - 0.25) < 0.03 and abs(counts["test"] / 4000 - 0.25) < 0.03
    assert [rule.split_of("box", s) for s in range(100)] == [rule.split_of("box", s) for s in range(100)]
    assert data.GRAB_SPLIT.split_of("mug", 3) == "test" and data.GRAB_SPLIT.split_of("hand", 3) == "val"
    assert data.GRAB_SPLIT.split_of("cubesmall", 3) == "train"
    with pytest.raises(ValueError, match="both val and test"):
        data.SplitRule(test_objects=("mug",), val_objects=("mug",))
    with pytest.raises(ValueError, match="sum to <= 1"):
        data.SplitRule(val_fraction=0.7, test_fraction=0.6)


def test_collate_pads_with_a_mask(tmp_path):
    data.write_dataset(tmp_path / "ds", [random_sequence(seed) for seed in range(6)], shard_size=4)
    dataset = data.GraspMotionDataset(tmp_path / "ds", "all")
    items = [dataset[i] for i in range(len(dataset))]
    batch = data.collate_sequences(items)
    lengths = [item["X"].shape[0] for item in items]
    T = max(lengths)
    assert batch["X"].shape == (6, T, D) and batch["joints"].shape == (6, T, J, 3)
    assert batch["contacts"].shape == (6, T, 2) and batch["mask"].shape == (6, T)
    assert batch["mask"].dtype == torch.bool and batch["mask"].sum(1).tolist() == lengths
    for b, item in enumerate(items):
        assert torch.equal(batch["X"][b, : lengths[b]], item["X"])
        assert torch.all(batch["X"][b, lengths[b] :] == 0)
    assert batch["target_X"].shape == (6, D) and batch["seed"].dtype == torch.int64
    assert batch["table"].shape == (6, 10) and batch["object_seed"].shape == (6,) and batch["object_seed"].dtype == torch.int64
    assert batch["object_seed"].tolist() == [int(item["object_seed"]) for item in items]
    for key in ("body_backend", "body_gender", "object_name", "object_source", "object_mesh", "split"):
        assert batch[key] == [item[key] for item in items]
    loader = torch.utils.data.DataLoader(dataset, batch_size=4, collate_fn=data.collate_sequences)
    assert [b["X"].shape[0] for b in loader] == [4, 2]
    with pytest.raises(ValueError, match="at least one"):
        data.collate_sequences([])


def test_build_dataset_is_deterministic_and_independent_of_shard_size(tmp_path):
    a = data.build_dataset(tmp_path / "a", RandomSource(), n=10, seed=7, shard_size=3, progress=False)
    b = data.build_dataset(tmp_path / "b", RandomSource(), n=10, seed=7, shard_size=4, progress=False)
    assert a.complete and a.num_sequences == b.num_sequences == 10
    items_a, items_b = read_all(tmp_path / "a"), read_all(tmp_path / "b")
    assert sorted(items_a) == sorted(items_b)
    for seed in items_a:
        assert torch.equal(items_a[seed]["X"], items_b[seed]["X"])


def test_interrupted_run_leaves_only_whole_shards_and_resume_finishes_it(tmp_path):
    out = tmp_path / "ds"
    with pytest.raises(RuntimeError, match="simulated crash"):
        data.build_dataset(out, RandomSource(crash_at=7), n=11, seed=3, shard_size=3, progress=False)
    # Shards 0 and 1 finished; shard 2 (indices 6..8) crashed half-way and must not exist.
    assert sorted(p.name for p in out.iterdir()) == ["index.json", "shard_00000", "shard_00001"]
    index = data.load_index(out)
    assert not index.complete and [s.name for s in index.shards] == ["shard_00000", "shard_00001"]
    assert len(data.GraspMotionDataset(out, "all")) == 6  # a partial dataset is still readable
    kept = {name: (out / name / "X.npy").stat().st_mtime_ns for name in ("shard_00000", "shard_00001")}
    (out / ".tmp-shard_00002-999-deadbeef").mkdir()  # what a SIGKILL mid-write would leave
    with pytest.raises(ValueError, match="resume"):
        data.build_dataset(out, RandomSource(), n=11, seed=3, shard_size=3, progress=False)
    with pytest.raises(ValueError, match="other settings"):
        data.build_dataset(out, RandomSource(), n=11, seed=4, shard_size=3, resume=True, progress=False)
    index = data.build_dataset(out, RandomSource(), n=11, seed=3, shard_size=3, resume=True, progress=False)
    assert index.complete and index.num_sequences == 11
    assert not list(out.glob(".tmp-*"))
    assert {name: (out / name / "X.npy").stat().st_mtime_ns for name in kept} == kept
    fresh = data.build_dataset(tmp_path / "fresh", RandomSource(), n=11, seed=3, shard_size=3, progress=False)
    resumed_items, fresh_items = read_all(out), read_all(tmp_path / "fresh")
    assert sorted(resumed_items) == sorted(fresh_items) and fresh.num_sequences == 11
    for seed, item in fresh_items.items():
        assert torch.equal(item["joints"], resumed_items[seed]["joints"])


def test_workers_make_the_same_dataset(tmp_path):
    data.build_dataset(tmp_path / "one", RandomSource(), n=8, seed=1, shard_size=2, workers=1, progress=False)
    data.build_dataset(tmp_path / "two", RandomSource(), n=8, seed=1, shard_size=2, workers=2, progress=False)
    one, two = read_all(tmp_path / "one"), read_all(tmp_path / "two")
    assert sorted(one) == sorted(two)
    for seed in one:
        assert torch.equal(one[seed]["X"], two[seed]["X"])


@pytest.mark.parametrize(
    "key, value, message",
    [
        ("X", np.zeros((5, D, 1), np.float32), r"'X' must have shape \(\?, \?\)"),
        ("joints", np.zeros((4, J, 3), np.float32), r"'joints' must have shape"),
        ("contacts", np.full((5, 2), 2.0, np.float32), r"'contacts' must lie in \[0, 1\]"),
        ("bone_lengths", np.full(K, np.nan, np.float32), r"'bone_lengths' contains NaN"),
        ("table", np.array([0.7, np.nan, 1.0, 0, 0, 0, 0, 0.04, 0.05, 0.05], np.float32), r"'table' must be \(height, size_x, size_y, center_x, center_y, yaw, kind"),
        ("table", np.array([0.7, 1.2, 0.8], np.float32), r"'table' must have shape \(10,\)"),
        ("table", np.array([0.7, -1.2, 0.8, 0, 0, 0, 0, 0.04, 0.05, 0.05], np.float32), r"'table' must be .* positive height and sizes"),
        ("table", np.array([0.7, 1.2, 0.8, 0, 0, 0, 5, 0.04, 0.05, 0.05], np.float32), r"kind 0, 1 or 2"),
        ("body_backend", "mano", r"'body_backend' must be one of \('anny', 'smplx'\)"),
        ("body_gender", "other", r"'body_gender' must be one of \('neutral', 'male', 'female'\)"),
        ("body_gender", None, r"'body_gender' must be a str"),
        ("object_source", "web", r"'object_source' must be one of \('procedural', 'grab', 'file'\)"),
        ("object_seed", -3, r"'object_seed' must be >= 0"),
        ("object_seed", "7", r"'object_seed' must be an int"),
        ("object_mesh", "mug.ply", r"'object_mesh' must be '' for a procedural object"),
        ("object_mesh", 3, r"'object_mesh' must be a str"),
        ("object_pose", np.ones((4, 4), np.float32), r"'object_pose' must be a rigid"),
        ("length", 4, r"'length' \(4\) must equal"),
        ("seed", 1.5, r"'seed' must be an int"),
        ("split", "holdout", r"'split' must be one of"),
        ("X", np.array([["a"] * D] * 5), r"'X' must be a real-valued array"),
    ],
)
def test_malformed_sequences_are_rejected_naming_the_key(tmp_path, key, value, message):
    sequence = random_sequence(0)
    sequence["X"] = sequence["X"][:5] if sequence["length"] >= 5 else np.zeros((5, D), np.float32)
    sequence["joints"] = np.resize(sequence["joints"], (5, J, 3))
    sequence["contacts"] = np.resize(sequence["contacts"], (5, 2))
    sequence["length"] = 5
    sequence[key] = value
    with pytest.raises((ValueError, TypeError), match=message):
        data.write_shard(tmp_path, 0, [sequence])
    assert not list(tmp_path.iterdir())  # nothing half-written


def test_missing_keys_and_mismatched_dims_are_rejected(tmp_path):
    sequence = random_sequence(1)
    del sequence["shape"]
    with pytest.raises(ValueError, match=r"missing keys \['shape'\]"):
        data.write_shard(tmp_path, 0, [sequence])
    other = random_sequence(2)
    other["bone_lengths"] = np.ones(K + 1, np.float32)
    with pytest.raises(ValueError, match=r"sequence 1 of shard_00000: 'bone_lengths' must have shape \(6,\)"):
        data.write_shard(tmp_path, 0, [random_sequence(3), other])
    with pytest.raises(ValueError, match="at least one sequence"):
        data.write_shard(tmp_path, 0, [])


def test_damaged_datasets_give_errors_naming_the_file(tmp_path):
    with pytest.raises(ValueError, match="index.json: missing"):
        data.GraspMotionDataset(tmp_path)
    with pytest.raises(ValueError, match="split must be one of"):
        data.GraspMotionDataset(tmp_path, "training")
    data.write_dataset(tmp_path / "ds", [random_sequence(seed) for seed in range(4)], shard_size=2)
    with pytest.raises(ValueError, match="already holds a dataset"):
        data.write_dataset(tmp_path / "ds", [random_sequence(9)])
    (tmp_path / "ds" / "shard_00001" / "X.npy").unlink()
    dataset = data.GraspMotionDataset(tmp_path / "ds", "all")
    with pytest.raises(ValueError, match=r"shard_00001/X.npy: missing.*key 'X'"):
        [dataset[i] for i in range(len(dataset))]
    index = json.loads((tmp_path / "ds" / "index.json").read_text())
    index["format"] = "something-else"
    (tmp_path / "ds" / "index.json").write_text(json.dumps(index))
    with pytest.raises(ValueError, match="not a pykin-grasp-motion index"):
        data.GraspMotionDataset(tmp_path / "ds")


def test_bad_build_arguments(tmp_path):
    for kwargs, message in (({"n": 0}, "n must be"), ({"seed": -1}, "seed must be"), ({"workers": 0}, "workers must be")):
        args = {"n": 2, "seed": 0} | kwargs
        with pytest.raises(ValueError, match=message):
            data.build_dataset(tmp_path / "x", RandomSource(), progress=False, **args)
    assert storage.sequence_seed(0, 1) != storage.sequence_seed(1, 0)


def test_two_runs_never_write_one_dataset(tmp_path):
    import subprocess
    import sys

    out = tmp_path / "ds"
    out.mkdir()
    (out / ".lock").write_text(str(os.getppid()))  # a live process holds it
    with pytest.raises(ValueError, match=r"is being written by process"):
        data.build_dataset(out, RandomSource(), n=2, seed=0, progress=False)
    finished = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True, check=True)
    (out / ".lock").write_text(finished.stdout.strip())  # left by a process that is gone
    index = data.build_dataset(out, RandomSource(), n=2, seed=0, progress=False)
    assert index.complete and not (out / ".lock").exists()


def test_dataloader_workers_read_their_own_memory_maps(tmp_path):
    data.write_dataset(tmp_path / "ds", [random_sequence(seed) for seed in range(10)], shard_size=3)
    dataset = data.GraspMotionDataset(tmp_path / "ds", "all")
    dataset[0]  # the parent has a map open; workers must not inherit it through pickling
    loader = torch.utils.data.DataLoader(dataset, batch_size=4, num_workers=1, collate_fn=data.collate_sequences)
    seeds = sorted(int(seed) for batch in loader for seed in batch["seed"])
    assert seeds == list(range(10))


def test_a_mesh_object_must_name_its_file_and_the_names_match_the_library(tmp_path):
    from pykin_grasp import body, motion

    sequence = random_sequence(1)
    assert sequence["object_source"] == "grab"
    sequence["object_mesh"] = ""
    with pytest.raises(ValueError, match=r"'object_mesh' must name the mesh file of a 'grab' object"):
        data.write_shard(tmp_path, 0, [sequence])
    # data.format repeats these names so that it needs numpy only; they must stay the library's.
    from pykin_grasp.data import format as fmt

    assert fmt.BODY_BACKENDS == body.BACKENDS and fmt.OBJECT_SOURCES == motion.OBJECT_SOURCES


def test_motion_from_a_dataset_item_gives_back_body_object_and_table(tmp_path):
    from pykin_grasp.motion import BodyRef, Motion, ObjectRef, table_from_array, table_to_array
    from pykin_grasp.objects import Table

    written = [random_sequence(seed) for seed in range(6)]
    data.write_dataset(tmp_path / "ds", written, shard_size=4)
    back = read_all(tmp_path / "ds")
    for sequence in written:
        item = back[sequence["seed"]]
        motion = Motion.from_item(item)
        expected_body = BodyRef(backend=sequence["body_backend"], gender=sequence["body_gender"], shape=sequence["shape"])
        assert motion.body == expected_body
        expected_object = ObjectRef(
            name=sequence["object_name"],
            source=sequence["object_source"],
            seed=sequence["object_seed"],
            mesh_path=sequence["object_mesh"] or None,
            pose=sequence["object_pose"].astype(np.float64),
        )
        assert motion.object == expected_object and motion.object.key() == expected_object.key()
        if np.isnan(sequence["table"]).all():
            assert motion.table is None
        else:
            assert isinstance(motion.table, Table)
            np.testing.assert_allclose(table_to_array(motion.table), sequence["table"], rtol=1e-6)
            assert table_to_array(table_from_array(sequence["table"])).tolist() == sequence["table"].tolist()
        torch.testing.assert_close(motion.X, torch.from_numpy(sequence["X"]), rtol=0, atol=0)
        assert motion.info["seed"] == sequence["seed"] and motion.info["split"] == sequence["split"]
        # And back: the motion's item is the stored sequence again.
        again = motion.to_item(bone_lengths=sequence["bone_lengths"])
        checked = data.check_sequence(again)
        for key in ("body_backend", "body_gender", "object_name", "object_source", "object_seed", "object_mesh", "seed", "split"):
            assert checked[key] == sequence[key]
        np.testing.assert_array_equal(checked["table"], sequence["table"])


def test_a_dataset_of_format_version_1_names_the_command_that_rebuilds_it(tmp_path):
    data.build_dataset(tmp_path / "proc", RandomSource(), n=3, seed=5, shard_size=2, progress=False)
    index_path = tmp_path / "proc" / "index.json"
    index = json.loads(index_path.read_text())
    assert index["version"] == storage.FORMAT_VERSION == 3
    index["version"] = 1
    index["run"]["source"] = {"kind": "procedural", "version": 1, "settings": {"body": "smplx", "model_path": "/models", "starts_per_target": 4}}
    index_path.write_text(json.dumps(index))
    expected = r"dataset format version 1, but this pykin-grasp reads version 3.*rebuild it: pykin-grasp make-dataset --out <new folder> --n 3 --seed 5 --shard-size 2 --body smplx --model-path /models --starts-per-target 4"
    with pytest.raises(ValueError, match=expected):
        data.GraspMotionDataset(tmp_path / "proc", "all")
    with pytest.raises(ValueError, match=expected):
        data.build_dataset(tmp_path / "proc", RandomSource(), n=3, seed=5, shard_size=2, resume=True, progress=False)
    data.write_dataset(tmp_path / "grab", [random_sequence(1)], run={"source": {"kind": "grab", "root": "/data/GRAB"}})
    index_path = tmp_path / "grab" / "index.json"
    index = json.loads(index_path.read_text())
    del index["version"]
    index_path.write_text(json.dumps(index))
    with pytest.raises(ValueError, match=r"version None.*rebuild it: pykin_grasp\.data\.convert_grab\('/data/GRAB', <new folder>"):
        data.load_index(tmp_path / "grab")


def test_make_dataset_command_states_the_format_and_refuses_an_old_one(tmp_path, capsys):
    from pykin_grasp import cli
    from pykin_grasp.data import command

    assert command.FORMAT_VERSION == storage.FORMAT_VERSION
    with pytest.raises(SystemExit):
        cli.main(["make-dataset", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert f"format v{storage.FORMAT_VERSION}" in text and "--resume" in text and "convert_grab" in text
    data.write_dataset(tmp_path / "old", [random_sequence(0)], run={"n": 1, "seed": 0, "shard_size": 256, "source": {"kind": "procedural"}})
    index = json.loads((tmp_path / "old" / "index.json").read_text())
    index["version"] = 1
    (tmp_path / "old" / "index.json").write_text(json.dumps(index))
    assert cli.main(["make-dataset", "--out", str(tmp_path / "old"), "--n", "1", "--resume", "--no-progress"]) == 2
    error = capsys.readouterr().err
    assert "format version 1" in error and "pykin-grasp make-dataset --out <new folder> --n 1 --seed 0" in error
