"""The Motion value: validation, npz round trips (atomic, refusing foreign files), dataset items,
and the method registry."""

import json
import os

import numpy as np
import pytest
import torch

from pykin_grasp.motion import BodyRef, MethodContext, Motion, ObjectRef, get_method, method_names, register_lazy, register_method
from pykin_grasp.objects import Table


def a_motion(frames=6, contacts=True):
    rng = np.random.default_rng(0)
    return Motion(
        X=torch.as_tensor(rng.normal(size=(frames, 225)), dtype=torch.float32),
        joints=torch.as_tensor(rng.normal(size=(frames, 42, 3)), dtype=torch.float32),
        body=BodyRef("anny", np.full(6, 0.5)),
        contacts=torch.full((frames, 2), 0.25) if contacts else None,
        object=ObjectRef("mug", seed=3, pose=np.eye(4)),
        table=Table(0.8, (1.0, 0.6), (0.1, -0.9), 0.3),
        timings={"interp": 0.01},
        info={"seed": 4, "split": "test"},
    )


def test_save_load_round_trip_keeps_everything(tmp_path):
    motion = a_motion()
    path = motion.save(tmp_path / "walk")
    assert path.name == "walk.npz" and not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
    back = Motion.load(path)
    for name in ("X", "joints", "contacts", "target_X"):
        assert torch.equal(getattr(back, name), getattr(motion, name))
    assert back.body == motion.body and back.object == motion.object and back.table == motion.table
    assert dict(back.timings) == {"interp": 0.01} and dict(back.info) == {"seed": 4, "split": "test"}
    assert back.fps == 30.0 and back.length == 6 and back.duration == pytest.approx(5 / 30)
    no_contacts = Motion.load(a_motion(contacts=False).replace(object=None, table=None).save(tmp_path / "b.npz"))
    assert no_contacts.contacts is None and no_contacts.object is None and no_contacts.table is None


def test_load_refuses_foreign_corrupt_and_newer_files(tmp_path):
    with pytest.raises(ValueError, match="no motion file"):
        Motion.load(tmp_path / "missing.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a readable"):
        Motion.load(tmp_path / "junk.npz")
    np.savez(tmp_path / "other.npz", X=np.zeros((3, 225)))
    with pytest.raises(ValueError, match="not a pykin-grasp motion"):
        Motion.load(tmp_path / "other.npz")
    path = a_motion().save(tmp_path / "m.npz")
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    meta = json.loads(str(arrays["meta"]))
    meta["version"] = 99
    np.savez(tmp_path / "newer.npz", **(arrays | {"meta": np.array(json.dumps(meta))}))
    with pytest.raises(ValueError, match="version 99"):
        Motion.load(tmp_path / "newer.npz")
    del arrays["joints"]
    np.savez(tmp_path / "partial.npz", **arrays)
    with pytest.raises(ValueError, match="lacks 'joints'"):
        Motion.load(tmp_path / "partial.npz")


def test_a_saved_file_has_the_permissions_of_a_plain_write(tmp_path):
    import os

    plain = tmp_path / "plain.txt"
    plain.write_text("x")
    path = a_motion().save(tmp_path / "m.npz")
    assert os.stat(path).st_mode & 0o777 == os.stat(plain).st_mode & 0o777


def test_a_failed_save_leaves_no_partial_file(tmp_path, monkeypatch):
    def broken(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", broken)
    with pytest.raises(OSError, match="disk full"):
        a_motion().save(tmp_path / "m.npz")
    assert list(tmp_path.iterdir()) == []


def test_validation_names_what_was_expected():
    good = a_motion()
    with pytest.raises(ValueError, match="at least 2 frames"):
        good.replace(X=good.X[:1], joints=good.joints[:1], contacts=None)
    with pytest.raises(ValueError, match=r"joints must have shape \(6, \?, 3\)"):
        good.replace(joints=good.joints[:5])
    with pytest.raises(ValueError, match="NaN"):
        good.replace(X=good.X * float("nan"))
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        good.replace(contacts=good.contacts + 1)
    with pytest.raises(TypeError, match="BodyRef"):
        good.replace(body="anny")
    with pytest.raises(ValueError, match="backend"):
        BodyRef("nope", np.zeros(6))
    with pytest.raises(ValueError, match="mesh_path"):
        ObjectRef("mug", source="grab")
    with pytest.raises(ValueError, match="rigid"):
        ObjectRef("mug", pose=np.zeros((4, 4)))
    with pytest.raises(ValueError, match="timings"):
        good.replace(timings={"p2": -1.0})
    assert good.with_timing("p2", 0.5).with_timing("p2", 0.25).timings["p2"] == 0.75
    assert good.with_timing("p2", 0.5).total_time == pytest.approx(0.51)
    with pytest.raises(TypeError):
        good.timings["x"] = 1.0  # read-only


def test_dataset_items_round_trip():
    motion = a_motion()
    item = motion.to_item(bone_lengths=np.ones(41))
    assert item["table"].shape == (10,) and item["body_backend"] == "anny" and item["object_seed"] == 3
    assert item["seed"] == 4 and item["split"] == "test"
    back = Motion.from_item(item)
    assert torch.equal(back.X, motion.X) and back.body == motion.body and back.object == motion.object
    np.testing.assert_allclose([back.table.height, *back.table.size, *back.table.center, back.table.yaw], [0.8, 1.0, 0.6, 0.1, -0.9, 0.3], atol=1e-6)
    grab = item | {"object_source": "grab", "object_mesh": "tools/object_meshes/mug.ply", "body_backend": "smplx", "body_gender": "female"}
    grab_motion = Motion.from_item(grab | {"shape": np.zeros(10, np.float32)})
    assert grab_motion.object.mesh_path.endswith("mug.ply") and grab_motion.body.gender == "female"
    with pytest.raises(ValueError, match="body_backend"):
        Motion.from_item({k: v for k, v in item.items() if k != "body_backend"})


def test_pose_and_context_motion_match_the_body_model(anny_body):
    bm = anny_body
    shape = bm.default_shape().reshape(-1)
    standing = bm.standing_pose(shape).to_vector()
    X = standing.repeat(4, 1)
    context = MethodContext(bm, BodyRef("anny", shape), bm.with_shape(shape))
    motion = context.motion(X, timings={"hold": 0.0})
    with torch.no_grad():
        expected = bm.forward(motion.pose(bm), shape).joints
    torch.testing.assert_close(motion.joints, expected)
    assert torch.equal(motion.target_X, X[-1])


def test_registry_names_methods_and_loads_lazy_ones():
    assert {"data", "interp", "interp+smooth"} <= set(method_names())
    with pytest.raises(ValueError, match="unknown method"):
        get_method("no-such-method")
    with pytest.raises(TypeError):
        register_method("bad", 3)
    register_lazy("from-json", "json")  # a module that registers nothing: still a clear error
    assert "from-json" in method_names()
    with pytest.raises(ValueError, match="unknown method"):
        get_method("from-json")


# ---- hostile motion files: refused before anything large is read ----------------------------


def _rewrite(path, out, change):
    """A copy of the npz at ``path`` with ``change(arrays, meta)`` applied, as np.savez writes it."""
    with np.load(path, allow_pickle=False) as data:
        arrays = {key: data[key] for key in data.files}
    meta = json.loads(str(arrays["meta"]))
    change(arrays, meta)
    arrays["meta"] = np.array(json.dumps(meta) if not isinstance(meta, str) else meta)
    np.savez(out, **arrays)
    return out


@pytest.mark.parametrize(
    "change, words",
    [
        (lambda a, m: a.update(X=a["X"][:, :10], target_X=a["target_X"][:10]), "'X' must have shape (T, 225)"),
        (lambda a, m: a.update(joints=a["joints"][:, :5]), "'joints' must have shape (T, 42, 3)"),
        (lambda a, m: a.update(shape=a["shape"][:3]), "'shape' must have shape (6,)"),
        (lambda a, m: a.update(shape=a["shape"][:0]), "'shape' must have shape (6,)"),
        (lambda a, m: a.update(X=a["X"].astype(np.int64)), "'X' must be float32"),
        (lambda a, m: a.update(X=a["X"].astype(np.float16)), "'X' must be float32"),
        (lambda a, m: a.update(contacts=a["contacts"][:3]), "'contacts' has 3 frames"),
        (lambda a, m: m.update(version=True), "motion format version True"),
        (lambda a, m: m.update(fps=1e300), "'fps' must be a number in (0, 1000]"),
        (lambda a, m: m.update(info=[1, 2]), "meta 'info' must be a JSON object"),
        (lambda a, m: m.update(timings=[1]), "meta 'timings' must be a JSON object"),
        (lambda a, m: m.update(body={"backend": "robot"}), "'backend' must be one of"),
    ],
)
def test_load_refuses_arrays_and_meta_that_fit_no_body(tmp_path, change, words):
    path = a_motion().save(tmp_path / "good.npz")
    bad = _rewrite(path, tmp_path / "bad.npz", change)
    with pytest.raises(ValueError) as error:
        Motion.load(bad)
    assert words in str(error.value)


def test_load_refuses_deep_json_without_recursing(tmp_path):
    path = a_motion().save(tmp_path / "good.npz")

    def deep(arrays, meta):
        meta["info"] = {"nest": json.loads("[" * 200 + "]" * 200)}

    with pytest.raises(ValueError, match="nests 202 levels deep"):
        Motion.load(_rewrite(path, tmp_path / "deep.npz", deep))
    bomb = tmp_path / "bomb.npz"

    def text_bomb(arrays, meta):
        meta.clear()

    _rewrite(path, bomb, text_bomb)
    with np.load(bomb) as data:
        arrays = {key: data[key] for key in data.files}
    arrays["meta"] = np.array("[" * 100_000 + "]" * 100_000)  # json.loads would raise RecursionError
    np.savez(bomb, **arrays)
    with pytest.raises(ValueError, match="nests 100000 levels deep"):
        Motion.load(bomb)


def test_load_reads_only_known_entries_and_checks_sizes_before_reading(tmp_path):
    path = a_motion().save(tmp_path / "good.npz")
    # An unknown entry whose header claims 12 GB: ignored unread (a sparse header, no 12 GB on disk).
    import zipfile

    extra = tmp_path / "extra.npz"
    extra.write_bytes(path.read_bytes())
    header = np.lib.format.header_data_from_array_1_0(np.zeros(1))
    header["shape"] = (1_500_000_000,)
    with zipfile.ZipFile(extra, "a") as archive, archive.open("huge.npy", "w", force_zip64=True) as stream:
        np.lib.format.write_array_header_1_0(stream, header)
    back = Motion.load(extra)
    assert back.length == 6
    # A known entry claiming more frames than the file holds: refused from its header.
    liar = tmp_path / "liar.npz"
    with zipfile.ZipFile(path) as source, zipfile.ZipFile(liar, "w") as archive:
        for item in source.infolist():
            if item.filename in ("X.npy", "joints.npy", "contacts.npy"):
                continue
            archive.writestr(item, source.read(item))
        for key, row in (("X", (225,)), ("joints", (42, 3)), ("contacts", (2,))):
            header = np.lib.format.header_data_from_array_1_0(np.zeros((1, *row), np.float32))
            header["shape"] = (90_000, *row)
            with archive.open(f"{key}.npy", "w") as stream:
                np.lib.format.write_array_header_1_0(stream, header)
    with pytest.raises(ValueError, match="far more than the file's"):
        Motion.load(liar)


def test_a_killed_save_leaves_temporaries_that_the_next_save_removes(tmp_path):
    from pykin_grasp import _files

    target = tmp_path / "walk.npz"
    stale = tmp_path / ".walk.npz.abc123.tmp"
    stale.write_bytes(b"x" * 1000)
    fresh = tmp_path / ".walk.npz.def456.tmp"  # a save still writing: kept
    fresh.write_bytes(b"y")
    old = os.stat(stale).st_mtime - 2 * _files.STALE_SECONDS
    os.utime(stale, (old, old))
    other = tmp_path / ".other.npz.zzz.tmp"  # another target's: not ours to remove
    other.write_bytes(b"z")
    os.utime(other, (old, old))
    a_motion().save(target)
    assert not stale.exists() and fresh.exists() and other.exists() and target.exists()


def test_a_version_1_file_reads_its_table_as_the_block_it_was(tmp_path):
    path = a_motion().save(tmp_path / "new.npz")

    def old_format(arrays, meta):
        meta["version"] = 1
        arrays["table"] = np.array([0.8, 1.0, 0.6, 0.1, -0.9, 0.3])

    back = Motion.load(_rewrite(path, tmp_path / "old.npz", old_format))
    assert back.table == Table(0.8, (1.0, 0.6), (0.1, -0.9), 0.3, kind="counter")
    assert len(back.table.solids()) == 1 and back.table.solids()[0].half[2] == pytest.approx(0.4)
