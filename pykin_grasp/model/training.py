"""Training the in-betweening network (``pykin-grasp train``), on one process or under torchrun.

    from pykin_grasp.model import TrainSettings, train
    result = train(TrainSettings(data="out/dataset", out="runs/a", config=ModelConfig.named("default")))

One step: a batch of training sequences (the global batch split over the processes by a
``DistributedSampler`` whose order depends only on the seed and the epoch), the naive in-between
of each sequence's first and last frames, the network (with the sequence's scene when the config
names scene inputs), the body model's differentiable forward of the predicted poses with each
sequence's shape, the losses of eqs. 1-7 and the foot terms, one Adam step. The
loss terms are divided by the frame counts of the whole global batch, so two processes with
batch B each compute the gradient of one process with batch 2 B.

Rank 0 writes into ``out``: ``log.csv`` (and TensorBoard events when installed), ``last.safetensors``
(the model, every ``checkpoint_every`` steps and at the end), ``train_state.safetensors`` (Adam,
step, RNG: what ``--resume`` continues from) and ``loss.png`` at the end.
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import os
import shlex
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import torch

from pykin_grasp.model.checkpoint import CheckpointError, index_hash, read_tensors, save_tensors
from pykin_grasp.model.config import ModelConfig
from pykin_grasp.model.inbetweener import BodyKinematics, InBetweener
from pykin_grasp.model.losses import LossCounts, LossTerms, loss_counts, loss_terms
from pykin_grasp.model.network import InBetweenTransformer, naive_inbetween
from pykin_grasp.model.scene import SceneInputs

__all__ = ["TrainSettings", "TrainResult", "train", "compute_statistics", "training_loss", "LOG_COLUMNS"]

_STATE_MAGIC = "pykin-grasp training state"
STATISTICS_SEQUENCES = 256
# Config fields a resumed run may change: they say how long to run and how often to look, not what to compute.
_SCHEDULE_FIELDS = ("steps", "val_every", "checkpoint_every", "val_sequences")
LOG_COLUMNS = (
    "step", "epoch", "seconds", "loss", "l1", "l2", "l3", "l4", "contact", "feet", "foot_contact",
    "val_loss", "val_end_mjd_body_mm", "val_end_mjd_hand_mm", "val_pskl_gen_data", "val_pskl_data_gen",
)


@dataclass(frozen=True)
class TrainSettings:
    """What ``train`` needs.

    data: the dataset folder (``make-dataset`` output); out: the run folder (created).
    config: the model and training config; device: "cpu", "cuda", ... (under torchrun each
    rank takes cuda:LOCAL_RANK); resume: continue the run in ``out``; progress: a progress bar;
    threads: torch CPU threads (None: torch's default); time_limit_s: stop (with a checkpoint)
    after this many seconds; command: the exact command line, recorded in the checkpoint;
    double: train in float64 (the checkpoint still stores float32): float32 round-off flips the
    sign of near-zero L1 residuals, which Adam's normalised steps amplify, so only float64 runs
    compare tightly across batch splits (the DDP test). init: a checkpoint (``last.safetensors``
    of a run, or the shipped default) whose weights start this new run (fine-tuning: same
    architecture and body model; Adam, step and RNG start afresh; its lineage is recorded).
    """

    data: str | os.PathLike
    out: str | os.PathLike
    config: ModelConfig = field(default_factory=ModelConfig)
    device: str = "cpu"
    resume: bool = False
    progress: bool = True
    threads: int | None = None
    time_limit_s: float | None = None
    command: str = ""
    double: bool = False
    init: str | os.PathLike | None = None


@dataclass
class TrainResult:
    """What a finished (or time-limited) run left: the checkpoint, the step reached, the last logs."""

    checkpoint: Path
    step: int
    seconds: float
    last_loss: float
    validation: dict[str, float]


# ---- the loss of one batch --------------------------------------------------------------


def _batch_to(batch: dict[str, Any], device, dtype=torch.float32) -> dict[str, Any]:
    def move(value):
        if not isinstance(value, torch.Tensor):
            return value
        return value.to(device=device, dtype=dtype) if value.is_floating_point() else value.to(device)

    return {key: move(value) for key, value in batch.items()}


def _ends(batch: dict[str, Any]):
    X, joints, lengths = batch["X"], batch["joints"], batch["length"]
    rows = torch.arange(X.shape[0], device=X.device)
    return X[:, 0], X[rows, lengths - 1], joints[:, 0], joints[rows, lengths - 1]


def training_loss(network, kinematics: BodyKinematics, batch: dict[str, Any], config: ModelConfig, counts: LossCounts | None = None) -> LossTerms:
    """The loss of eq. 7 on one collated batch (``data.collate_sequences`` on the network's device).

    The predicted joints come from the body model's differentiable forward of the predicted
    pose vectors, posed with each sequence's own shape; the batch's ``scene_*`` entries are the
    network's scene inputs.
    """
    initial_X, target_X, initial_joints, target_joints = _ends(batch)
    naive = naive_inbetween(initial_X, target_X, initial_joints, target_joints, batch["length"], kinematics.body_counts, config.naive_timing, config.ramp_frames)
    out = network(naive, batch["bone_lengths"], SceneInputs.from_batch(batch) if config.scene_inputs else None)
    need_body = config.w_joints > 0 or config.w_fingers > 0 or config.w_feet > 0 or config.w_foot_contact > 0
    pred_joints = pred_fingers = true_fingers = None
    if need_body:
        shaped = kinematics.body_model.with_shape(batch["shape"])
        pred_joints, pred_fingers = kinematics.joints_and_fingers(shaped, out.X)
        if config.w_fingers > 0:
            with torch.no_grad():
                _, true_fingers = kinematics.joints_and_fingers(shaped, batch["X"])
    return loss_terms(
        out.X, out.contacts, batch["X"], batch["contacts"], batch["mask"], config, kinematics.body_counts[0],
        pred_joints=pred_joints, true_joints=batch["joints"], pred_fingers=pred_fingers, true_fingers=true_fingers, counts=counts,
        feet=kinematics.feet,
    )


def compute_statistics(network: InBetweenTransformer, kinematics: BodyKinematics, dataset, count: int = STATISTICS_SEQUENCES) -> None:
    """Set the network's normalisation buffers (the scene's too) from the first ``count`` sequences of ``dataset``."""
    from pykin_grasp.data import collate_sequences

    items = [dataset[i] for i in range(min(count, len(dataset)))]
    if not items:
        raise ValueError("the training split is empty: nothing to compute normalisation statistics from")
    features, deltas, bones, solids, positions = [], [], [], [], []
    for start in range(0, len(items), 64):
        batch = collate_sequences(items[start : start + 64])
        initial_X, target_X, initial_joints, target_joints = _ends(batch)
        naive = naive_inbetween(
            initial_X, target_X, initial_joints, target_joints, batch["length"], kinematics.body_counts,
            network.config.naive_timing, network.config.ramp_frames,
        )
        mask = naive.mask
        features.append(torch.cat([naive.X, naive.joints.flatten(-2)], dim=-1)[mask])
        deltas.append((batch["X"] - naive.X)[mask & ~naive.given])
        bones.append(batch["bone_lengths"])
        if "scene_solids" in batch:
            solids.append(batch["scene_solids"][batch["scene_solid_mask"]])
            positions.append(batch["scene_object"][batch["scene_object_mask"]])
    features, deltas, bones = torch.cat(features).double(), torch.cat(deltas).double(), torch.cat(bones).double()
    network.set_statistics(
        features.mean(0).float(), features.std(0).float(), bones.mean(0).float(), bones.std(0).float() if len(bones) > 1 else torch.ones(bones.shape[1]),
        deltas.abs().mean(0).float() if len(deltas) else torch.ones(deltas.shape[1]),
    )
    if network.config.scene_inputs and solids:
        network.set_scene_statistics(torch.cat(solids), torch.cat(positions))


# ---- validation -------------------------------------------------------------------------


def validate(inbetweener: InBetweener, dataset, config: ModelConfig) -> dict[str, float]:
    """Val loss, END-MJD (mm) and PSKL-J both ways on the first ``config.val_sequences`` val sequences."""
    from pykin_grasp.data import collate_sequences
    from pykin_grasp.metrics.motion import end_mjd, pskl_j

    count = min(config.val_sequences, len(dataset))
    if count == 0:
        return {}
    network, kinematics = inbetweener.network, inbetweener.kinematics
    device = inbetweener.device
    was_training = network.training
    network.eval()
    generated, reference, last, target = [], [], [], []
    loss_sum, frames = 0.0, 0.0
    with torch.no_grad():
        for start in range(0, count, 16):
            batch = _batch_to(collate_sequences([dataset[i] for i in range(start, min(start + 16, count))]), device, network.head.weight.dtype)
            terms = training_loss(network, kinematics, batch, config)
            n = float(batch["mask"].sum())
            loss_sum, frames = loss_sum + float(terms.total) * n, frames + n
            initial_X, target_X, _, _ = _ends(batch)
            shaped = kinematics.body_model.with_shape(batch["shape"])
            result = inbetweener.predict(initial_X, target_X, batch["bone_lengths"], batch["length"], shaped, SceneInputs.from_batch(batch))
            joints = kinematics.forward(shaped, result.X).joints.float().cpu()
            for b, L in enumerate(batch["length"].tolist()):
                generated.append(joints[b, :L].numpy())
                reference.append(batch["joints"][b, :L].cpu().numpy())
                last.append(joints[b, L - 1].numpy())
                target.append(batch["joints"][b, L - 1].cpu().numpy())
    network.train(was_training)
    import numpy as np

    model = kinematics.body_model
    mjd = end_mjd(np.stack(last), np.stack(target), list(model.body_joints), list(model.hand_joints))
    pskl = pskl_j(generated, reference)
    return {
        "val_loss": loss_sum / max(frames, 1.0),
        "val_end_mjd_body_mm": mjd.body_mm,
        "val_end_mjd_hand_mm": mjd.hand_mm,
        "val_pskl_gen_data": pskl.generated_to_reference,
        "val_pskl_data_gen": pskl.reference_to_generated,
    }


# ---- the run ------------------------------------------------------------------------------


def _distributed() -> tuple[int, int, int]:
    """(rank, world size, local rank), initialising the process group under torchrun."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return 0, 1, 0
    import torch.distributed as dist

    if not dist.is_initialized():
        backend = "nccl" if torch.cuda.is_available() and os.environ.get("PYKIN_GRASP_DDP_BACKEND", "") != "gloo" else "gloo"
        dist.init_process_group(backend=backend)
    return dist.get_rank(), dist.get_world_size(), int(os.environ.get("LOCAL_RANK", "0"))


def _data_command(index_path: Path) -> str:
    """The make-dataset command that wrote a dataset, rebuilt from its index's run record."""
    run = json.loads(index_path.read_text()).get("run") or {}
    settings = (run.get("source") or {}).get("settings") or {}
    if not run:
        return ""
    parts = ["pykin-grasp", "make-dataset", "--out", str(index_path.parent), "--n", str(run.get("n")), "--seed", str(run.get("seed")),
             "--shard-size", str(run.get("shard_size")), "--starts-per-target", str(settings.get("starts_per_target")), "--body", str(settings.get("body"))]
    if settings.get("model_path"):
        parts += ["--model-path", str(settings["model_path"])]
    return shlex.join(parts)


def _body_of_dataset(data_dir: Path, device, dtype):
    from pykin_grasp import body

    run = json.loads((data_dir / "index.json").read_text()).get("run") or {}
    settings = (run.get("source") or {}).get("settings") or {}
    backend = settings.get("body", "anny")
    if backend == "anny":
        return body.load("anny", device=device, dtype=dtype)
    return body.load(backend, settings.get("model_path"), device=device, dtype=dtype)


def _optimizer_tensors(optimizer: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    state = optimizer.state_dict()
    tensors = {}
    for index, values in state["state"].items():
        for name, value in values.items():
            tensors[f"optimizer.{index}.{name}"] = torch.as_tensor(value)
    return tensors, {"param_groups": state["param_groups"]}


def _optimizer_state(tensors: dict[str, torch.Tensor], record: dict[str, Any], device) -> dict[str, Any]:
    state: dict[int, dict[str, torch.Tensor]] = {}
    for key, value in tensors.items():
        if key.startswith("optimizer."):
            _, index, name = key.split(".", 2)
            # Adam keeps "step" on the CPU (unless capturable); the moments live with the params.
            state.setdefault(int(index), {})[name] = value if name == "step" else value.to(device)
    return {"state": state, "param_groups": record["param_groups"]}


def _write_state(path: Path, network, optimizer, step: int, epoch_seed: int, config: ModelConfig, data_hash: str) -> None:
    tensors, record = _optimizer_tensors(optimizer)
    tensors |= {f"model.{name}": value for name, value in network.state_dict().items()}
    tensors["rng.torch"] = torch.get_rng_state()
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        tensors["rng.cuda"] = torch.cuda.get_rng_state()
    save_tensors(path, tensors, {"step": step, "config": config.to_json(), "data_index_hash": data_hash, **record}, magic=_STATE_MAGIC)


def _plot_losses(log_path: Path, png_path: Path) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    rows = list(csv.DictReader(log_path.open()))
    if not rows:
        return
    figure, axes = plt.subplots(1, 2, figsize=(11, 4))
    steps = [int(r["step"]) for r in rows]
    for name in ("loss", "l1", "l2", "l3", "l4"):
        values = [float(r[name]) if r[name] else math.nan for r in rows]
        axes[0].plot(steps, values, label=name)
    val = [(int(r["step"]), float(r["val_loss"])) for r in rows if r["val_loss"]]
    if val:
        axes[0].plot(*zip(*val), "o-", label="val loss")
    axes[0].set_yscale("log"); axes[0].set_xlabel("step"); axes[0].legend(); axes[0].set_title("training loss (eq. 7 and its terms)")
    for name in ("val_pskl_gen_data", "val_pskl_data_gen"):
        points = [(int(r["step"]), float(r[name])) for r in rows if r[name]]
        if points:
            axes[1].plot(*zip(*points), "o-", label=name)
    axes[1].set_xlabel("step"); axes[1].legend(); axes[1].set_title("validation PSKL-J")
    figure.tight_layout()
    figure.savefig(png_path, dpi=100)
    plt.close(figure)


_ARCHITECTURE_FREE = (*_SCHEDULE_FIELDS, "lr", "batch", "seed")


def _load_init(network: InBetweenTransformer, path: Path, config: ModelConfig, body_model) -> dict[str, Any]:
    """Loads a checkpoint's weights (and input statistics) into ``network`` for a new run; returns
    its lineage (path, sha256, step, the commands that made it). The checkpoint is validated as
    ``InBetweener.from_checkpoint`` validates any (body model, dims, tensors); another
    architecture is refused with the fields that differ."""
    start = InBetweener.from_checkpoint(path, body_model)
    stored = {key: value for key, value in start.config.to_json().items() if key not in _ARCHITECTURE_FREE}
    current = {key: value for key, value in config.to_json().items() if key not in _ARCHITECTURE_FREE}
    if stored != current:
        changed = sorted(key for key in set(stored) | set(current) if stored.get(key) != current.get(key))
        raise CheckpointError(f"--init {path} has another architecture (differs in {changed}); pass its --config (only --steps/--batch/--lr/--seed may change)")
    expected = network.state_dict()
    network.load_state_dict({key: value.to(expected[key].dtype) for key, value in start.network.state_dict().items()})
    training = start.metadata.get("training") or {}
    return {
        "path": str(path),
        "sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
        "step": training.get("step"),
        "commands": list(training.get("commands") or []),
        "data_index_hash": training.get("data_index_hash"),
    }


def train(settings: TrainSettings) -> TrainResult:
    """Train (or resume) a run; see the module docstring."""
    from pykin_grasp.data import GraspMotionDataset, collate_sequences

    started = time.perf_counter()
    config = settings.config
    rank, world, local_rank = _distributed()
    device = torch.device(settings.device)
    if device.type == "cuda" and world > 1:
        device = torch.device("cuda", local_rank)
    if settings.threads:
        torch.set_num_threads(settings.threads)
    if config.batch % world:
        raise ValueError(f"the batch ({config.batch}) must be divisible by the number of processes ({world})")
    data_dir, out = Path(settings.data), Path(settings.out)
    if not (data_dir / "index.json").is_file():
        raise ValueError(f"--data {data_dir} is not a dataset folder (no index.json); make one with `pykin-grasp make-dataset`")
    state_path, model_path, log_path = out / "train_state.safetensors", out / "last.safetensors", out / "log.csv"
    if settings.init is not None and settings.resume:
        raise ValueError("--init starts a new run from a checkpoint's weights and --resume continues a run: pass one of them")
    if not settings.resume and state_path.exists():
        raise ValueError(f"{out} already holds a run: pass --resume to continue it, or choose another --out")
    if settings.resume and not state_path.exists():
        raise ValueError(f"--resume: {out} holds no run to continue ({state_path.name} is missing)")
    train_set, val_set = GraspMotionDataset(data_dir, "train"), GraspMotionDataset(data_dir, "val")
    local_batch = config.batch // world
    steps_per_epoch = (len(train_set) // world) // local_batch
    if steps_per_epoch == 0:
        raise ValueError(f"the training split has {len(train_set)} sequences, fewer than the batch {config.batch}")
    dtype = torch.float64 if settings.double else torch.float32
    body_model = _body_of_dataset(data_dir, device, dtype)
    kinematics = BodyKinematics(body_model)
    dims = train_set.dims
    signature = kinematics.signature
    if dims is not None and (dims.pose_dim, dims.num_joints, dims.num_bones, dims.shape_dim) != (signature.pose_dim, signature.num_joints, signature.num_bones, signature.shape_dim):
        raise ValueError(f"the dataset's dims {dims} do not match the {signature.backend} body model's")
    data_hash = index_hash(data_dir)

    torch.manual_seed(config.seed)
    network = InBetweenTransformer(config, signature.pose_dim, signature.num_joints, signature.num_bones, signature.body_counts).to(dtype=dtype)
    optimizer_step = 0
    lineage = None
    if settings.init is not None:
        lineage = _load_init(network, Path(settings.init), config, body_model)
    if settings.resume:
        saved = read_tensors(state_path, magic=_STATE_MAGIC)
        # through ModelConfig, so that a run saved before a field existed reads with its default
        try:
            stored_config = ModelConfig.from_json(saved.metadata.get("config") or {}).to_json()
        except (TypeError, ValueError) as error:
            raise CheckpointError(f"--resume: the run in {out} has an unreadable config ({error})") from error
        stored = {key: value for key, value in stored_config.items() if key not in _SCHEDULE_FIELDS}
        current = {key: value for key, value in config.to_json().items() if key not in _SCHEDULE_FIELDS}
        if stored != current:
            changed = sorted(key for key in set(stored) | set(current) if stored.get(key) != current.get(key))
            raise CheckpointError(f"--resume: the run in {out} was made with another config (differs in {changed}); pass the same --config/--batch/--lr/--seed (only --steps may change)")
        if saved.metadata.get("data_index_hash") != data_hash:
            raise CheckpointError(f"--resume: the run in {out} was trained on other data (index hash differs from {data_dir})")
        network.load_state_dict({key[len("model."):]: value for key, value in saved.tensors.items() if key.startswith("model.")})
        optimizer_step = int(saved.metadata["step"])
    elif lineage is None:
        compute_statistics(network, kinematics, train_set)
    network.to(device=device)
    optimizer = torch.optim.Adam(network.parameters(), lr=config.lr)
    if settings.resume:
        optimizer.load_state_dict(_optimizer_state(saved.tensors, saved.metadata, device))
        torch.set_rng_state(saved.tensors["rng.torch"])
        if "rng.cuda" in saved.tensors and device.type == "cuda":
            torch.cuda.set_rng_state(saved.tensors["rng.cuda"])
    model = network
    if world > 1:
        from torch.nn.parallel import DistributedDataParallel

        model = DistributedDataParallel(network, device_ids=[device.index] if device.type == "cuda" else None)
    sampler = torch.utils.data.DistributedSampler(train_set, num_replicas=world, rank=rank, shuffle=True, seed=config.seed, drop_last=True)
    inbetweener = InBetweener(network, body_model)
    network.train()

    # A resumed run keeps the commands of its earlier invocations.
    earlier: list[str] = []
    previous: dict[str, Any] = {}
    if settings.resume and model_path.exists():
        previous = read_tensors(model_path).metadata.get("training", {})
        earlier = list(previous.get("commands") or ([previous["command"]] if previous.get("command") else []))
    training_record = {
        "command": settings.command,
        "commands": [*earlier, settings.command],
        "data_command": _data_command(data_dir / "index.json"),
        "data_dir": str(data_dir),
        "data_index_hash": data_hash,
        "data_sequences": {"train": len(train_set), "val": len(val_set)},
        "seed": config.seed,
        "world_size": world,
        "device": str(device),
        "dtype": str(dtype).replace("torch.", ""),
    }
    if lineage is not None:
        training_record["init"] = lineage
    elif "init" in previous:
        training_record["init"] = previous["init"]
    writer = None
    # Seconds of training before this invocation (a resumed run's log and record count on).
    elapsed_before = 0.0
    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)
        rows = []
        if settings.resume and log_path.exists():
            rows = [row for row in csv.DictReader(log_path.open()) if int(row["step"]) <= optimizer_step]
            elapsed_before = float(rows[-1]["seconds"]) if rows else 0.0
        with log_path.open("w", newline="") as handle:
            log = csv.DictWriter(handle, LOG_COLUMNS)
            log.writeheader()
            log.writerows(rows)
        try:
            from torch.utils.tensorboard import SummaryWriter

            writer = SummaryWriter(str(out / "tensorboard"))
        except ImportError:
            writer = None
        (out / "config.json").write_text(json.dumps(config.to_json(), indent=1))
    progress = None
    if rank == 0 and settings.progress:
        from tqdm import tqdm

        progress = tqdm(total=config.steps, initial=optimizer_step, desc="train", unit="step", file=sys.stderr)

    def rank_difference() -> float:
        """The largest weight difference of any rank from rank 0 (DDP keeps them equal)."""
        if world == 1:
            return 0.0
        import torch.distributed as dist

        worst = torch.zeros((), device=device)
        for parameter in network.parameters():
            reference = parameter.detach().clone()
            dist.broadcast(reference, 0)
            worst = torch.maximum(worst, (parameter.detach() - reference).abs().max())
        dist.all_reduce(worst, op=dist.ReduceOp.MAX)
        return float(worst)

    def save(step: int) -> None:
        difference = rank_difference()
        if rank != 0:
            return
        record = {**training_record, "step": step, "seconds": elapsed_before + time.perf_counter() - started, "rank_weight_difference": difference}
        inbetweener.metadata = {"training": record}
        inbetweener.save(model_path, record)
        _write_state(state_path, network, optimizer, step, config.seed, config, data_hash)

    order: list[int] = []
    order_epoch = -1
    last_loss, validation = math.nan, {}
    step = optimizer_step
    stopped_early = False
    while step < config.steps:
        epoch, position = divmod(step, steps_per_epoch)
        if epoch != order_epoch:
            sampler.set_epoch(epoch)
            order, order_epoch = list(iter(sampler)), epoch
        indices = order[position * local_batch : (position + 1) * local_batch]
        batch = _batch_to(collate_sequences([train_set[i] for i in indices]), device, dtype)
        counts = loss_counts(batch["mask"])
        if world > 1:
            import torch.distributed as dist

            packed = torch.stack([counts.frames, counts.pairs, counts.triples]).to(device)
            dist.all_reduce(packed)
            counts = LossCounts(*packed.unbind())
        terms = training_loss(model, kinematics, batch, config, counts)
        optimizer.zero_grad(set_to_none=True)
        # DDP averages the ranks' gradients; the terms are already over the global counts.
        (terms.total * world).backward()
        optimizer.step()
        step += 1
        logged = torch.stack([terms.total, terms.l1, terms.l2, terms.l3, terms.l4, terms.contact, terms.feet, terms.foot_contact]).detach()
        if world > 1:
            dist.all_reduce(logged)
        last_loss = float(logged[0])
        row = dict(zip(("loss", "l1", "l2", "l3", "l4", "contact", "feet", "foot_contact"), logged.tolist()))
        if rank == 0:
            if step % config.val_every == 0 or step == config.steps:
                validation = validate(inbetweener, val_set, config)
                row |= validation
            with log_path.open("a", newline="") as handle:
                csv.DictWriter(handle, LOG_COLUMNS).writerow({"step": step, "epoch": epoch, "seconds": round(elapsed_before + time.perf_counter() - started, 3), **row})
            if writer is not None:
                for name, value in row.items():
                    writer.add_scalar(name, value, step)
            if progress is not None:
                progress.update(1)
                progress.set_postfix(loss=f"{last_loss:.4f}", **({"pskl": f"{validation['val_pskl_gen_data']:.3f}"} if validation else {}))
        out_of_time = settings.time_limit_s is not None and time.perf_counter() - started > settings.time_limit_s
        if world > 1:
            flag = torch.tensor([1.0 if out_of_time else 0.0], device=device)
            dist.all_reduce(flag)
            out_of_time = bool(flag > 0)
        if step % config.checkpoint_every == 0 or step == config.steps or out_of_time:
            save(step)
        if out_of_time:
            stopped_early = True
            break
    if step == optimizer_step:  # nothing left to train: still leave a checkpoint of what there is
        save(step)
    if progress is not None:
        progress.close()
    if rank == 0:
        if writer is not None:
            writer.close()
        if not stopped_early:
            _plot_losses(log_path, out / "loss.png")
    if world > 1:
        import torch.distributed as dist

        dist.barrier()
    return TrainResult(checkpoint=model_path, step=step, seconds=time.perf_counter() - started, last_loss=last_loss, validation=validation)
