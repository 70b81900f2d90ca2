"""Shards of sequences on disk, written atomically, and the index that lists them.

A dataset directory::

    index.json        dims, fps, the settings of the run that wrote it, the finished shards
    shard_00000/      many sequences; per-frame arrays are concatenated along time
        X.npy (F, D) float32, joints.npy (F, J, 3) float32, contacts.npy (F, 2) float32
        offsets.npy (N + 1,) int64      sequence i is frames offsets[i]:offsets[i + 1]
        bone_lengths.npy (N, K), shape.npy (N, S), object_pose.npy (N, 4, 4), table.npy (N, 6),
        target_X.npy (N, D) float32; seed.npy, length.npy, object_seed.npy (N,) int64;
        body_backend.npy, body_gender.npy, object_name.npy, object_source.npy, object_mesh.npy,
        split.npy (N,) fixed-width unicode
        shard.json        counts and dims of this shard

``index.json`` names the format and its version (``FORMAT_VERSION``, 3: the keys of
``data.format`` that record the body, the object's source and the furniture, its kind and sizes
included). A dataset of another version is refused with the command that rebuilds it.

Every file is a plain ``.npy`` so that readers can memory-map it (``np.load(mmap_mode="r")``).
A shard is built in a hidden temporary directory and moved into place with one ``os.replace``,
and ``index.json`` is replaced the same way, so an interrupted run never leaves a half-written
shard or index: a shard directory either is complete or does not exist. ``resume=True`` keeps
the finished shards and makes only the missing ones.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import shutil
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Iterator, Protocol, Sequence

import numpy as np

from .format import FPS, INT_KEYS, PER_FRAME_KEYS, PER_SEQUENCE_ARRAY_KEYS, SPLITS, STRING_KEYS, SequenceDims, check_sequence

INDEX_NAME = "index.json"
FORMAT_NAME = "pykin-grasp-motion"
FORMAT_VERSION = 3
_TMP_PREFIX = ".tmp-"


@dataclass(frozen=True)
class ShardInfo:
    """What one finished shard holds.

    name: its directory name inside the dataset (``shard_00012``).
    num_sequences / num_frames: how many sequences and frames (all sequences together).
    split_counts: sequences per split.
    dims: the sizes of its sequences.
    """

    name: str
    num_sequences: int
    num_frames: int
    split_counts: dict[str, int]
    dims: SequenceDims

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "num_sequences": self.num_sequences,
            "num_frames": self.num_frames,
            "split_counts": dict(self.split_counts),
            "dims": self.dims.to_json(),
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> "ShardInfo":
        return cls(
            name=str(data["name"]),
            num_sequences=int(data["num_sequences"]),
            num_frames=int(data["num_frames"]),
            split_counts={split: int(data["split_counts"].get(split, 0)) for split in SPLITS},
            dims=SequenceDims.from_json(data["dims"]),
        )


@dataclass(frozen=True)
class DatasetIndex:
    """The contents of ``index.json``.

    dims: the sizes every sequence shares. fps: frames per second (30).
    shards: the finished shards, in order. complete: whether the run that wrote them finished.
    run: the settings of that run (what ``resume`` must match), e.g. n, seed, shard size, source.
    """

    dims: SequenceDims | None
    fps: int
    shards: tuple[ShardInfo, ...]
    complete: bool
    run: dict[str, Any] = field(default_factory=dict)

    @property
    def num_sequences(self) -> int:
        return sum(shard.num_sequences for shard in self.shards)


def shard_name(shard_id: int) -> str:
    return f"shard_{shard_id:05d}"


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # some platforms cannot open a directory; the rename is still atomic
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _save_npy(path: Path, array: np.ndarray) -> None:
    with open(path, "wb") as file:
        np.save(file, array, allow_pickle=False)
        file.flush()
        os.fsync(file.fileno())


def _write_json_atomic(path: Path, data: dict[str, Any]) -> None:
    tmp = path.with_name(f"{_TMP_PREFIX}{path.name}-{os.getpid()}-{uuid.uuid4().hex[:8]}")
    with open(tmp, "w") as file:
        json.dump(data, file, indent=1)
        file.flush()
        os.fsync(file.fileno())
    os.replace(tmp, path)
    _fsync_dir(path.parent)


def _unicode_array(values: Sequence[str]) -> np.ndarray:
    width = max(1, max(len(value) for value in values))
    return np.array(values, dtype=f"<U{width}")


def write_shard(out_dir: str | os.PathLike, shard_id: int, sequences: Iterable[dict[str, Any]], dims: SequenceDims | None = None) -> ShardInfo:
    """Write sequences as shard ``shard_id`` of the dataset in ``out_dir``, atomically.

    Args:
        out_dir: the dataset directory (created if missing).
        shard_id: the shard number; the shard is ``out_dir/shard_{shard_id:05d}``.
        sequences: at least one sequence dict in the format of ``data.format`` (checked).
        dims: the sizes the sequences must have; ``None`` takes them from the first sequence.

    Returns:
        ShardInfo of the written shard.

    Raises:
        ValueError: a sequence is malformed, no sequence was given, or the shard already exists.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    name = shard_name(int(shard_id))
    final = out / name
    if final.exists():
        raise ValueError(f"shard {final} already exists; remove it or resume the run that wrote it")
    checked: list[dict[str, Any]] = []
    for number, sequence in enumerate(sequences):
        item = check_sequence(sequence, dims, where=f"sequence {number} of {name}")
        dims = dims or SequenceDims.of(item)
        checked.append(item)
    if not checked or dims is None:
        raise ValueError(f"{name}: a shard needs at least one sequence")
    lengths = np.array([item["length"] for item in checked], dtype=np.int64)
    arrays: dict[str, np.ndarray] = {key: np.concatenate([item[key] for item in checked]) for key in PER_FRAME_KEYS}
    arrays |= {key: np.stack([item[key] for item in checked]) for key in PER_SEQUENCE_ARRAY_KEYS}
    arrays["offsets"] = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
    arrays |= {key: np.array([item[key] for item in checked], dtype=np.int64) for key in INT_KEYS}
    arrays |= {key: _unicode_array([item[key] for item in checked]) for key in STRING_KEYS}
    info = ShardInfo(
        name=name,
        num_sequences=len(checked),
        num_frames=int(lengths.sum()),
        split_counts={split: sum(item["split"] == split for item in checked) for split in SPLITS},
        dims=dims,
    )
    tmp = out / f"{_TMP_PREFIX}{name}-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    tmp.mkdir()
    try:
        for key, array in arrays.items():
            _save_npy(tmp / f"{key}.npy", array)
        with open(tmp / "shard.json", "w") as file:
            json.dump(info.to_json(), file, indent=1)
            file.flush()
            os.fsync(file.fileno())
        _fsync_dir(tmp)
        os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    _fsync_dir(out)
    return info


def read_shard_info(shard_dir: str | os.PathLike) -> ShardInfo:
    """Read ``shard.json`` of a shard directory. Raises ValueError if it is missing or malformed."""
    path = Path(shard_dir) / "shard.json"
    try:
        with open(path) as file:
            return ShardInfo.from_json(json.load(file))
    except FileNotFoundError as error:
        raise ValueError(f"{path}: missing; {Path(shard_dir)} is not a finished shard") from error
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as error:
        raise ValueError(f"{path}: malformed shard description ({error})") from error


def write_index(out_dir: str | os.PathLike, shards: Sequence[ShardInfo], complete: bool, run: dict[str, Any] | None = None) -> DatasetIndex:
    """Write ``index.json`` atomically and return what it says.

    Raises:
        ValueError: the shards disagree on their dims.
    """
    dims_set = {shard.dims for shard in shards}
    if len(dims_set) > 1:
        raise ValueError(f"shards of one dataset must share their dims, got {sorted(map(str, dims_set))}")
    dims = next(iter(dims_set)) if dims_set else None
    index = DatasetIndex(dims=dims, fps=FPS, shards=tuple(shards), complete=bool(complete), run=dict(run or {}))
    _write_json_atomic(
        Path(out_dir) / INDEX_NAME,
        {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "fps": index.fps,
            "dims": None if dims is None else dims.to_json(),
            "complete": index.complete,
            "run": index.run,
            "num_sequences": index.num_sequences,
            "shards": [shard.to_json() for shard in shards],
        },
    )
    return index


def load_index(dataset_dir: str | os.PathLike) -> DatasetIndex:
    """Read a dataset's ``index.json``.

    Raises:
        ValueError: the file is missing, is not a pykin-grasp motion index, or is malformed.
    """
    path = Path(dataset_dir) / INDEX_NAME
    try:
        with open(path) as file:
            data = json.load(file)
    except FileNotFoundError as error:
        raise ValueError(f"{path}: missing; write a dataset with `pykin-grasp make-dataset --out {dataset_dir}`") from error
    except json.JSONDecodeError as error:
        raise ValueError(f"{path}: not valid JSON ({error})") from error
    if not isinstance(data, dict) or data.get("format") != FORMAT_NAME:
        raise ValueError(f"{path}: not a {FORMAT_NAME} index (key 'format' must be {FORMAT_NAME!r})")
    if data.get("version") != FORMAT_VERSION:
        raise ValueError(
            f"{path}: dataset format version {data.get('version')!r}, but this pykin-grasp reads version {FORMAT_VERSION} "
            f"(which records the body backend and gender, the object's source, seed and mesh, and the table's placement); "
            f"rebuild it: {rebuild_command(dataset_dir, data.get('run'))}"
        )
    try:
        return DatasetIndex(
            dims=None if data["dims"] is None else SequenceDims.from_json(data["dims"]),
            fps=int(data["fps"]),
            shards=tuple(ShardInfo.from_json(shard) for shard in data["shards"]),
            complete=bool(data["complete"]),
            run=dict(data.get("run") or {}),
        )
    except (KeyError, TypeError, ValueError) as error:
        raise ValueError(f"{path}: malformed index ({error!r})") from error


def rebuild_command(dataset_dir: str | os.PathLike, run: Any) -> str:
    """The command that rebuilds the dataset in ``dataset_dir`` from the settings ``run`` its index
    recorded (a GRAB conversion, or a ``make-dataset`` run), for error messages."""
    source = run.get("source") if isinstance(run, dict) else None
    if isinstance(source, dict) and source.get("kind") == "grab":
        root = source.get("root", "GRAB_ROOT")
        return f"pykin_grasp.data.convert_grab({str(root)!r}, <new folder>, model_path=<SMPL-X folder>)"
    command = "pykin-grasp make-dataset --out <new folder>"
    if isinstance(run, dict) and "n" in run:
        command += f" --n {run['n']} --seed {run.get('seed', 0)} --shard-size {run.get('shard_size', 256)}"
        settings = source.get("settings") if isinstance(source, dict) else None
        if isinstance(settings, dict):
            if settings.get("body") in ("anny", "smplx"):
                command += f" --body {settings['body']}"
            if settings.get("model_path"):
                command += f" --model-path {settings['model_path']}"
            if isinstance(settings.get("starts_per_target"), int):
                command += f" --starts-per-target {settings['starts_per_target']}"
    else:
        command += " --n N"
    return command + f" (the old one stays in {dataset_dir} until you delete it)"


def write_dataset(out_dir: str | os.PathLike, sequences: Iterable[dict[str, Any]], shard_size: int = 256, run: dict[str, Any] | None = None) -> DatasetIndex:
    """Write already-made sequences (e.g. converted GRAB clips) as a dataset in one go.

    Args:
        out_dir: an empty or new directory.
        sequences: sequence dicts (``data.format``); consumed lazily, ``shard_size`` at a time.
        shard_size: sequences per shard.
        run: free-form settings recorded in the index.
    """
    if shard_size < 1:
        raise ValueError(f"shard_size must be >= 1, got {shard_size}")
    out = Path(out_dir)
    if (out / INDEX_NAME).exists():
        raise ValueError(f"{out} already holds a dataset ({INDEX_NAME} exists); choose an empty directory")
    out.mkdir(parents=True, exist_ok=True)
    shards: list[ShardInfo] = []
    batch: list[dict[str, Any]] = []
    dims: SequenceDims | None = None
    for sequence in sequences:
        batch.append(sequence)
        if len(batch) == shard_size:
            shards.append(write_shard(out, len(shards), batch, dims))
            dims, batch = shards[-1].dims, []
    if batch:
        shards.append(write_shard(out, len(shards), batch, dims))
    return write_index(out, shards, complete=True, run=run)


def sequence_seed(base_seed: int, index: int) -> int:
    """The seed of sequence ``index`` of a run seeded ``base_seed``: independent of sharding and
    of the number of workers, so a resumed or re-sharded run makes the same sequences."""
    if base_seed < 0 or index < 0:
        raise ValueError(f"base_seed and index must be >= 0, got {base_seed}, {index}")
    return int(np.random.SeedSequence([int(base_seed), int(index)]).generate_state(1, dtype=np.uint32)[0] >> np.uint32(1))


class SequenceSource(Protocol):
    """Makes sequences for ``build_dataset``. Must be picklable (it is sent to worker processes);
    load heavy state (a body model) lazily, on the first ``generate`` in each process."""

    def describe(self) -> dict[str, Any]:
        """JSON-able settings; a resumed run must have the same."""
        ...

    def generate(self, base_seed: int, indices: Sequence[int]) -> Iterator[dict[str, Any]]:
        """Yield one sequence per index, in order."""
        ...


_WORKER_SOURCE: SequenceSource | None = None


def _init_worker(source: SequenceSource) -> None:
    global _WORKER_SOURCE
    _WORKER_SOURCE = source


def _make_shard_in_worker(job: tuple[str, int, int, list[int]]) -> dict[str, Any]:
    out_dir, shard_id, base_seed, indices = job
    assert _WORKER_SOURCE is not None, "worker started without a source"
    return write_shard(out_dir, shard_id, _WORKER_SOURCE.generate(base_seed, indices)).to_json()


_LOCK_NAME = ".lock"


def _process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, but someone else's
        return True
    return True


def _acquire_lock(out: Path) -> Path:
    """Claim ``out`` for this process (``.lock`` holds the pid), so two runs never write one
    dataset at once; a lock left by a process that no longer exists is taken over."""
    path = out / _LOCK_NAME
    for _ in range(2):
        try:
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            try:
                owner = int(path.read_text().strip() or "0")
            except (OSError, ValueError):
                owner = 0
            if owner > 0 and owner != os.getpid() and _process_alive(owner):
                raise ValueError(f"{out} is being written by process {owner} ({path}); wait for it, or delete the lock if that process is not a make-dataset run") from None
            path.unlink(missing_ok=True)
            continue
        with os.fdopen(fd, "w") as file:
            file.write(str(os.getpid()))
        return path
    raise ValueError(f"could not claim {path}")


def build_dataset(
    out_dir: str | os.PathLike,
    source: SequenceSource,
    n: int,
    seed: int,
    shard_size: int = 256,
    workers: int = 1,
    resume: bool = False,
    progress: bool = True,
) -> DatasetIndex:
    """Make ``n`` sequences with ``source`` and write them as shards plus ``index.json``.

    Sequence ``i`` is made from ``sequence_seed(seed, i)`` and lands in shard ``i // shard_size``.
    The index is rewritten after every finished shard, so a reader always sees a consistent
    (possibly incomplete, ``complete=False``) dataset.

    Args:
        out_dir: the dataset directory; must not hold a dataset unless ``resume``.
        source: what makes the sequences (see ``SequenceSource``).
        n: number of sequences (>= 1). seed: base seed (>= 0).
        shard_size: sequences per shard.
        workers: processes making shards in parallel (1 = in this process).
        resume: keep the finished shards of an interrupted run with the same settings and make
            only the missing ones.
        progress: show a tqdm progress bar (sequences made).

    Raises:
        ValueError: bad arguments; ``out_dir`` holds a dataset and ``resume`` is off; or the
            dataset there was written with other settings.
    """
    for name, value, low in (("n", n, 1), ("seed", seed, 0), ("shard_size", shard_size, 1), ("workers", workers, 1)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
            raise ValueError(f"{name} must be an int >= {low}, got {value!r}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    lock = _acquire_lock(out)
    try:
        return _build_dataset_locked(out, source, n, seed, shard_size, workers, resume, progress)
    finally:
        lock.unlink(missing_ok=True)


def _build_dataset_locked(out: Path, source: SequenceSource, n: int, seed: int, shard_size: int, workers: int, resume: bool, progress: bool) -> DatasetIndex:
    run = {"n": int(n), "seed": int(seed), "shard_size": int(shard_size), "source": source.describe()}
    num_shards = -(-n // shard_size)
    existing = sorted(path.name for path in out.glob("shard_*") if path.is_dir())
    done: dict[int, ShardInfo] = {}
    if (out / INDEX_NAME).exists() or existing:
        if not resume:
            raise ValueError(f"{out} already holds a dataset; pass resume=True (--resume) to continue it, or choose an empty directory")
        if (out / INDEX_NAME).exists():
            previous = load_index(out).run
            if previous != json.loads(json.dumps(run)):
                raise ValueError(f"{out}: cannot resume, it was written with other settings: {previous} != {run}")
        for stale in out.glob(f"{_TMP_PREFIX}*"):
            # Left by a run that was killed while writing; never referenced by the index.
            shutil.rmtree(stale, ignore_errors=True) if stale.is_dir() else stale.unlink(missing_ok=True)
        for name in existing:
            shard_id = int(name.split("_")[1])
            info = read_shard_info(out / name)
            expected = min(shard_size, n - shard_id * shard_size)
            if shard_id >= num_shards or info.num_sequences != expected:
                raise ValueError(f"{out / name}: does not belong to a run with n={n}, shard_size={shard_size}")
            done[shard_id] = info
    jobs = [
        (str(out), shard_id, int(seed), list(range(shard_id * shard_size, min(n, (shard_id + 1) * shard_size))))
        for shard_id in range(num_shards)
        if shard_id not in done
    ]
    write_index(out, [done[k] for k in sorted(done)], complete=not jobs, run=run)

    from tqdm.auto import tqdm

    bar = tqdm(total=n, initial=sum(info.num_sequences for info in done.values()), unit="seq", disable=not progress, desc="make-dataset")

    def finished(info: ShardInfo, shard_id: int) -> None:
        done[shard_id] = info
        write_index(out, [done[k] for k in sorted(done)], complete=len(done) == num_shards, run=run)

    try:
        if workers == 1 or len(jobs) <= 1:
            for _, shard_id, base_seed, indices in jobs:

                def counted(stream: Iterable[dict[str, Any]]) -> Iterator[dict[str, Any]]:
                    for sequence in stream:
                        yield sequence
                        bar.update(1)

                finished(write_shard(out, shard_id, counted(source.generate(base_seed, indices))), shard_id)
        else:
            # spawn, not fork: torch and the body models hold threads and caches that fork copies badly.
            context = multiprocessing.get_context("spawn")
            with context.Pool(min(workers, len(jobs)), initializer=_init_worker, initargs=(source,)) as pool:
                for info_json in pool.imap_unordered(_make_shard_in_worker, jobs):
                    info = ShardInfo.from_json(info_json)
                    finished(info, int(info.name.split("_")[1]))
                    bar.update(info.num_sequences)
    finally:
        bar.close()
    return load_index(out)
