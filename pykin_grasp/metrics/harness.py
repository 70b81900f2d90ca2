"""The evaluation harness: run motion methods on a set of sequences and measure them the way the
paper's Table I does (END-MJD, PSKL-J both ways, V1/V5/V10, SKATING, TIME per stage), plus extras.

Methods come from :mod:`pykin_grasp.motion` (``register_method``; built in: ``data``, ``interp``,
``interp+smooth``): ``method(initial_X, target_X, context, length) -> Motion``. The harness only
consumes them: each sequence is posed with the body it was made with and measured against the
object mesh it was made with (its ``ObjectRef``).
"""

from __future__ import annotations

import json
import math
import os
import platform
import time
from dataclasses import asdict, dataclass, field
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np
import torch

from pykin_grasp.metrics.contact import fingertip_distances, inter_volume
from pykin_grasp.metrics.gait import GAIT_NOTE, gait_metrics
from pykin_grasp.metrics.motion import bone_length_drift, end_mjd, foot_ground, jerk, pskl_j, skating
from pykin_grasp.metrics.scene import COLLISION_DEPTH_M, TableCollider

__all__ = [
    "EvaluationReport",
    "SequenceResult",
    "TableRow",
    "evaluate",
    "evaluate_dataset",
    "format_table",
]


# What the table_collision columns are, as report.json's settings say it.
SCENE_COLLISION_NOTE = (
    f"table_collision_share: the share of frames with some body part (a posed body vertex, or a body triangle "
    f"crossed by a solid's edge) deeper than {COLLISION_DEPTH_M * 1e3:g} mm in any solid of the scene's furniture "
    f"(a table's top and legs, a counter's block, a shelf's board); table_depth_cm / table_max_depth_cm: the worst "
    f"depth over all frames, cm"
)


# ---- results -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class SequenceResult:
    """The metrics of one generated sequence (units in the names; None where not computed)."""

    index: int
    object_name: str
    frames: int
    end_mjd_body_mm: float
    end_mjd_hand_mm: float
    v1_cm3: float | None
    v5_cm3: float | None
    v10_cm3: float | None
    exact_v1_cm3: float | None
    exact_v5_cm3: float | None
    exact_v10_cm3: float | None
    skating_cm_s: float
    skating_ratio: float
    foot_penetration_cm: float
    foot_float_cm: float
    bone_drift_mean_mm: float
    bone_drift_max_mm: float
    jerk_m_s3: float
    no_planted_share: float
    foot_acc_p995_m_s2: float
    pop_share: float
    cadence_steps_min: float
    stride_m: float
    fingertip_distance_mm: list[float] | None
    # the share of frames with some body part deeper than COLLISION_DEPTH_M (5 mm) in any solid of
    # the furniture (a table's top and legs, a counter, a shelf), and the worst depth over all frames
    table_collision_share: float | None
    table_depth_cm: float | None
    generate_s: float
    metrics_s: float
    stage_s: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class TableRow:
    """One method's row of Table I (means over sequences) and the extras beside it."""

    method: str
    sequences: int
    end_mjd_body_mm: float
    end_mjd_hand_mm: float
    pskl_gen_data: float
    pskl_data_gen: float
    v1_cm3: float
    v5_cm3: float
    v10_cm3: float
    skating_cm_s: float
    time_s: float
    device: str
    exact_v1_cm3: float
    exact_v5_cm3: float
    exact_v10_cm3: float
    skating_ratio: float
    foot_penetration_cm: float
    foot_float_cm: float
    bone_drift_mean_mm: float
    jerk_m_s3: float
    no_planted_share: float
    foot_acc_p995_m_s2: float
    pop_share: float
    cadence_steps_min: float
    stride_m: float
    fingertip_abs_distance_mm: float
    table_collision_share: float  # mean over sequences of their share of frames deeper than 5 mm in a solid
    table_max_depth_cm: float  # the worst depth in any solid over every sequence
    pskl_frames: int
    stage_s: dict[str, float] = field(default_factory=dict)


@dataclass
class EvaluationReport:
    """Everything one evaluation produced: the table rows and every sequence's metrics."""

    rows: list[TableRow]
    per_sequence: dict[str, list[SequenceResult]] = field(default_factory=dict)
    settings: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {
            "settings": self.settings,
            "table": [asdict(row) for row in self.rows],
            "per_sequence": {name: [asdict(r) for r in results] for name, results in self.per_sequence.items()},
        }

    def write_json(self, path) -> None:
        with open(path, "w") as handle:
            json.dump(self.to_json(), handle, indent=2, default=_json_default)

    def to_markdown(self) -> str:
        return format_table(self.rows, markdown=True)

    def __str__(self) -> str:
        return format_table(self.rows, markdown=False)


def _json_default(value):
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"cannot write {type(value).__name__} to JSON")


_TABLE_COLUMNS = (
    ("Method", "method", "{}"),
    ("END-MJD body (mm)", "end_mjd_body_mm", "{:.1f}"),
    ("END-MJD rhand (mm)", "end_mjd_hand_mm", "{:.1f}"),
    ("PSKL-J (gen, data)", "pskl_gen_data", "{:.3f}"),
    ("PSKL-J (data, gen)", "pskl_data_gen", "{:.3f}"),
    ("V1 (cm3)", "v1_cm3", "{:.2f}"),
    ("V5 (cm3)", "v5_cm3", "{:.2f}"),
    ("V10 (cm3)", "v10_cm3", "{:.2f}"),
    ("SKATING (cm/s)", "skating_cm_s", "{:.2f}"),
    ("TIME (s)", "time_s", "{:.4f}"),
    ("device", "device", "{}"),
)
_EXTRA_COLUMNS = (
    ("Method", "method", "{}"),
    ("exact V1/V5/V10 (cm3)", None, None),
    ("skating ratio", "skating_ratio", "{:.3f}"),
    ("foot pen./float (cm)", None, None),
    ("bone drift (mm)", "bone_drift_mean_mm", "{:.3f}"),
    ("jerk (m/s3)", "jerk_m_s3", "{:.1f}"),
    ("no planted foot", "no_planted_share", "{:.3f}"),
    ("foot acc. p99.5 (m/s2)", "foot_acc_p995_m_s2", "{:.1f}"),
    ("pops > 60 m/s2", "pop_share", "{:.4f}"),
    ("cadence (steps/min)", "cadence_steps_min", "{:.0f}"),
    ("stride (m)", "stride_m", "{:.2f}"),
    ("fingertip dist. (mm)", "fingertip_abs_distance_mm", "{:.1f}"),
    (f"scene coll. >{COLLISION_DEPTH_M * 1e3:g} mm frames / depth (cm)", None, None),
    ("TIME per stage (s)", None, None),
    ("sequences", "sequences", "{}"),
)


def _cell(row: TableRow, attribute, pattern, title) -> str:
    if title.startswith("exact V1"):
        return "/".join(_number(v, "{:.2f}") for v in (row.exact_v1_cm3, row.exact_v5_cm3, row.exact_v10_cm3))
    if title.startswith("scene coll"):
        return f"{_number(row.table_collision_share, '{:.3f}')}/{_number(row.table_max_depth_cm, '{:.2f}')}"
    if title.startswith("TIME per stage"):
        return " + ".join(f"{stage} {seconds:.4f}" for stage, seconds in row.stage_s.items()) or "-"
    if title.startswith("foot pen"):
        return f"{_number(row.foot_penetration_cm, '{:.2f}')}/{_number(row.foot_float_cm, '{:.2f}')}"
    return _number(getattr(row, attribute), pattern)


def _number(value, pattern) -> str:
    if isinstance(value, float) and math.isnan(value):
        return "-"
    return pattern.format(value)


def format_table(rows: Sequence[TableRow], markdown: bool = False) -> str:
    """Table I (and the extras under it) as aligned text, or as Markdown tables."""
    blocks = []
    for columns in (_TABLE_COLUMNS, _EXTRA_COLUMNS):
        header = [title for title, _, _ in columns]
        body = [[_cell(row, attribute, pattern, title) for title, attribute, pattern in columns] for row in rows]
        if markdown:
            lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
            lines += ["| " + " | ".join(cells) + " |" for cells in body]
        else:
            widths = [max(len(h), *(len(cells[i]) for cells in body)) for i, h in enumerate(header)]
            lines = ["  ".join(h.ljust(w) for h, w in zip(header, widths))]
            lines.append("  ".join("-" * w for w in widths))
            lines += ["  ".join(c.ljust(w) for c, w in zip(cells, widths)) for cells in body]
        blocks.append("\n".join(lines))
    return "\n\n".join(blocks)


def device_name(device: torch.device | str = "cpu") -> str:
    """A readable name of the device a method ran on (the GPU model, or the CPU model and cores)."""
    device = torch.device(device)
    if device.type == "cuda" and torch.cuda.is_available():
        return torch.cuda.get_device_name(device)
    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as handle:
            for line in handle:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return f"CPU {model} ({os.cpu_count()} cores)"


# ---- the evaluation ---------------------------------------------------------------------------


def _world_to_object(points: np.ndarray, object_pose: np.ndarray) -> np.ndarray:
    rotation, translation = object_pose[:3, :3], object_pose[:3, 3]
    return (points - translation) @ rotation  # R^T (p - t), row-vector form


def _sequence_metrics(index, motion, context, target_joints, rest_foot_height, bone_lengths, collider, pitch, exact):
    """Every per-sequence metric of one generated Motion (posed with its context's body)."""
    from pykin_grasp.body import Pose

    started = time.perf_counter()
    bm = context.body_model
    pose = Pose.from_vector(motion.X.to(bm.dtype), bm)
    with torch.no_grad():
        output = context.shaped_body.forward(pose)
    joints = output.joints.double().numpy()
    hand_vertices = output.hand_vertices.double().numpy()
    mjd = end_mjd(joints[-1:], target_joints[None], bm.body_joints, bm.hand_joints)
    feet = joints[:, list(bm.feet)]
    skate = skating(feet, fps=motion.fps)
    ground = foot_ground(feet, rest_height=rest_foot_height)
    gait = gait_metrics(feet, fps=motion.fps, rest_height=rest_foot_height)
    drift = bone_length_drift(joints, bm.parents, bone_lengths)
    jerk_value = jerk(joints, fps=motion.fps) if len(joints) >= 4 else float("nan")
    volume = tips = None
    if context.grasp_object is not None and context.object is not None:
        hand_in_object = _world_to_object(hand_vertices, context.object.pose)
        volume = inter_volume(hand_in_object, bm.hand_faces.numpy(), context.grasp_object, pitch=pitch, exact=exact)
        tip_ids = [finger.tip for finger in bm.fingers]
        tips = fingertip_distances(_world_to_object(joints[-1, tip_ids], context.object.pose), context.grasp_object)
    table = None if collider is None else collider.collide(pose, joints, context.table)
    result = SequenceResult(
        index=index,
        object_name=context.object.name if context.object is not None else "",
        frames=len(joints),
        end_mjd_body_mm=mjd.body_mm,
        end_mjd_hand_mm=mjd.hand_mm,
        v1_cm3=None if volume is None else volume.v1_cm3,
        v5_cm3=None if volume is None else volume.v5_cm3,
        v10_cm3=None if volume is None else volume.v10_cm3,
        exact_v1_cm3=None if volume is None else volume.exact_v1_cm3,
        exact_v5_cm3=None if volume is None else volume.exact_v5_cm3,
        exact_v10_cm3=None if volume is None else volume.exact_v10_cm3,
        skating_cm_s=skate.speed_cm_s,
        skating_ratio=skate.ratio,
        foot_penetration_cm=ground.penetration_cm,
        foot_float_cm=ground.float_cm,
        bone_drift_mean_mm=drift.mean_mm,
        bone_drift_max_mm=drift.max_mm,
        jerk_m_s3=jerk_value,
        no_planted_share=gait.no_planted_share,
        foot_acc_p995_m_s2=gait.foot_acc_p995_m_s2,
        pop_share=gait.pop_share,
        cadence_steps_min=gait.cadence_steps_min,
        stride_m=gait.stride_m,
        fingertip_distance_mm=None if tips is None else tips.per_finger_mm.tolist(),
        table_collision_share=None if table is None else table.share,
        table_depth_cm=None if table is None else table.max_depth_cm,
        generate_s=motion.total_time,
        metrics_s=time.perf_counter() - started,
        stage_s=dict(motion.timings),
    )
    return result, joints


def _mean(values) -> float:
    values = [v for v in values if v is not None and not (isinstance(v, float) and math.isnan(v))]
    return float(np.mean(values)) if values else float("nan")


def _max(values) -> float:
    values = [v for v in values if v is not None and not (isinstance(v, float) and math.isnan(v))]
    return float(np.max(values)) if values else float("nan")


def _method_of(method) -> tuple[str, Callable]:
    from pykin_grasp.motion import get_method

    if isinstance(method, str):
        return method, get_method(method)
    if callable(method):
        return getattr(method, "__name__", "custom"), method
    raise TypeError(f"method must be a name or a callable, got {type(method).__name__}")


def _as_reference(index: int, sequence, fps: float):
    """A sequence (Motion or dataset item) as a Motion."""
    from pykin_grasp.motion import Motion

    if isinstance(sequence, Motion):
        return sequence
    if not isinstance(sequence, Mapping):
        raise TypeError(f"sequence {index} must be a Motion or a dataset item (dict), got {type(sequence).__name__}")
    try:
        return Motion.from_item(sequence, fps=fps)
    except (TypeError, ValueError) as error:
        raise ValueError(f"sequence {index}: {error}") from error


def _stage_means(results: Sequence[SequenceResult]) -> dict[str, float]:
    stages: dict[str, list[float]] = {}
    for result in results:
        for stage, seconds in result.stage_s.items():
            stages.setdefault(stage, []).append(seconds)
    return {stage: float(np.mean(values)) for stage, values in stages.items()}


def evaluate(
    sequences: Iterable[Any],
    methods: str | Callable | Sequence[str | Callable],
    body_model=None,
    object_for: Callable[[Any], Any] | None = None,
    *,
    objects_dir: str | os.PathLike | None = None,
    fps: float = 30.0,
    pitch: float = 0.005,
    exact: bool = True,
    device: str | torch.device = "cpu",
    progress: bool = True,
) -> EvaluationReport:
    """Evaluate motion methods on sequences; one Table I row per method.

    Args:
        sequences: ``motion.Motion`` values or dataset items (e.g. a ``data.GraspMotionDataset``);
            their own joints are the reference set of PSKL-J, their last frame's target the target.
        methods: a registered method name (``motion.method_names()``), a callable
            ``method(initial_X, target_X, context, length) -> Motion | (length, D) X``, or a list.
        body_model: the ``body.BodyModel`` to pose every sequence with; default (None) each
            sequence's own body (its ``BodyRef``: backend, gender, model files), loaded once.
        object_for: ``ObjectRef -> objects.GraspObject`` (in its own frame) or None; default
            ``ref.load(objects_dir)``, cached per mesh. Where it gives None the volume and
            fingertip columns stay empty (NaN).
        objects_dir: a folder holding the sequences' mesh files (GRAB objects, user meshes).
        fps: frames per second of dataset items. pitch: voxel pitch of INTER-VOLUME, metres.
        exact: also the manifold3d volumes. device: where the methods run (named in the table).
        progress: show a tqdm bar over sequences.
    Returns:
        EvaluationReport (rows, per-sequence results, settings).
    """
    from tqdm.auto import tqdm

    from pykin_grasp.body import Pose
    from pykin_grasp.motion import MethodContext, as_motion

    method_list = [methods] if isinstance(methods, str) or callable(methods) else list(methods)
    if not method_list:
        raise ValueError("methods must name at least one method")
    named = [_method_of(m) for m in method_list]
    references = [_as_reference(i, sequence, fps) for i, sequence in enumerate(sequences)]
    if not references:
        raise ValueError("sequences must hold at least one sequence")
    bodies: dict[tuple, Any] = {}
    object_cache: dict[tuple, Any] = {}
    colliders: dict[tuple, TableCollider] = {}

    def body_of(ref):
        if body_model is not None:
            if ref.backend != getattr(body_model, "backend", ref.backend):
                raise ValueError(f"a sequence was made with the {ref.backend!r} body, not the given {body_model.backend!r} model")
            return body_model
        key = (ref.backend, ref.gender, ref.model_path)
        if key not in bodies:
            bodies[key] = ref.load()
        return bodies[key]

    def grasp_object(ref):
        if ref is None:
            return None
        if ref.key() not in object_cache:
            object_cache[ref.key()] = ref.load(objects_dir) if object_for is None else object_for(ref)
        return object_cache[ref.key()]

    prepared = []
    for index, reference in enumerate(references):
        bm = body_of(reference.body)
        if reference.X.shape[1] != 9 + 6 * (len(bm.body_joints) - 1 + len(bm.hand_joints)):
            raise ValueError(f"sequence {index}: X has {reference.X.shape[1]} numbers per frame, not a pose vector of the {bm.backend!r} body")
        shape = reference.body.shape_tensor(bm.dtype)
        with torch.no_grad():
            # Every forward of this sequence (reference, target, each method's motion) poses one shape.
            shaped = bm.with_shape(shape)
            bone_lengths = bm.bone_lengths(shape)[0].double().numpy()
        context = MethodContext(
            body_model=bm,
            body=reference.body,
            shaped_body=shaped,
            object=reference.object,
            grasp_object=grasp_object(reference.object),
            table=reference.table,
            reference=reference,
            fps=reference.fps,
            device=device,
        )
        with torch.no_grad():
            target_joints = shaped.forward(Pose.from_vector(reference.target_X.to(bm.dtype), bm)).joints.double().numpy()
            standing = shaped.forward(bm.standing_pose(shape)).joints
            reference_joints = shaped.forward(reference.pose(bm)).joints.double().numpy()
        rest_foot_height = float(standing[list(bm.feet), 2].double().min())
        collider = None
        if reference.table is not None:
            # Sequences that share a character (a target pose's starts) share its collider.
            key = (id(bm), reference.body.shape.tobytes())
            if key not in colliders:
                colliders[key] = TableCollider(shaped)
            collider = colliders[key]
        prepared.append((index, reference, context, target_joints, rest_foot_height, bone_lengths, collider, reference_joints))

    reference_set = [p[-1] for p in prepared]
    rows, per_sequence = [], {}
    for name, method in named:
        results, generated_set = [], []
        bar = tqdm(prepared, desc=f"evaluate {name}", unit="seq", disable=not progress)
        for index, reference, context, target_joints, rest_height, bone_lengths, collider, _ in bar:
            initial_X = reference.X[0].to(context.body_model.dtype)
            target_X = reference.target_X.to(context.body_model.dtype)
            started = time.perf_counter()
            with torch.no_grad():
                result = method(initial_X, target_X, context, reference.length)
            seconds = time.perf_counter() - started
            try:
                motion = as_motion(result, context, target_X, name, seconds)
            except ValueError as error:
                raise ValueError(f"sequence {index}: {error}") from error
            result, joints = _sequence_metrics(index, motion, context, target_joints, rest_height, bone_lengths, collider, pitch, exact)
            results.append(result)
            generated_set.append(joints)
        pskl = pskl_j(generated_set, reference_set, fps=prepared[0][1].fps)
        rows.append(
            TableRow(
                method=name,
                sequences=len(results),
                end_mjd_body_mm=_mean(r.end_mjd_body_mm for r in results),
                end_mjd_hand_mm=_mean(r.end_mjd_hand_mm for r in results),
                pskl_gen_data=pskl.generated_to_reference,
                pskl_data_gen=pskl.reference_to_generated,
                v1_cm3=_mean(r.v1_cm3 for r in results),
                v5_cm3=_mean(r.v5_cm3 for r in results),
                v10_cm3=_mean(r.v10_cm3 for r in results),
                skating_cm_s=_mean(r.skating_cm_s for r in results),
                time_s=_mean(r.generate_s for r in results),
                device=device_name(device),
                exact_v1_cm3=_mean(r.exact_v1_cm3 for r in results),
                exact_v5_cm3=_mean(r.exact_v5_cm3 for r in results),
                exact_v10_cm3=_mean(r.exact_v10_cm3 for r in results),
                skating_ratio=_mean(r.skating_ratio for r in results),
                foot_penetration_cm=_mean(r.foot_penetration_cm for r in results),
                foot_float_cm=_mean(r.foot_float_cm for r in results),
                bone_drift_mean_mm=_mean(r.bone_drift_mean_mm for r in results),
                jerk_m_s3=_mean(r.jerk_m_s3 for r in results),
                no_planted_share=_mean(r.no_planted_share for r in results),
                foot_acc_p995_m_s2=_mean(r.foot_acc_p995_m_s2 for r in results),
                pop_share=_mean(r.pop_share for r in results),
                cadence_steps_min=_mean(r.cadence_steps_min for r in results),
                stride_m=_mean(r.stride_m for r in results),
                fingertip_abs_distance_mm=_mean(
                    float(np.mean(np.abs(r.fingertip_distance_mm))) if r.fingertip_distance_mm else None for r in results
                ),
                table_collision_share=_mean(r.table_collision_share for r in results),
                table_max_depth_cm=_max(r.table_depth_cm for r in results),
                pskl_frames=pskl.frames,
                stage_s=_stage_means(results),
            )
        )
        per_sequence[name] = results
    backends = sorted({p[2].body_model.backend for p in prepared})
    settings = {"fps": prepared[0][1].fps, "pitch_m": pitch, "exact": exact, "body": ",".join(backends), "sequences": len(references)}
    settings["gait"] = GAIT_NOTE
    settings["scene_collision"] = SCENE_COLLISION_NOTE
    return EvaluationReport(rows=rows, per_sequence=per_sequence, settings=settings)


def evaluate_dataset(
    data_dir,
    split: str = "test",
    methods: str | Sequence[str] = ("data", "interp", "interp+smooth"),
    limit: int | None = None,
    **options,
) -> EvaluationReport:
    """:func:`evaluate` on a ``data.GraspMotionDataset`` split written by this project.

    Every sequence is posed with the body it records and measured against its own object
    (``objects_dir=`` points at mesh files that have moved).

    Args:
        data_dir: the dataset folder (with index.json). split: "train", "val" or "test".
        methods: method names (or callables). limit: evaluate only the first ``limit`` sequences.
        options: passed on to :func:`evaluate` (body_model, objects_dir, pitch, exact, ...).
    """
    from pykin_grasp.data import FPS, GraspMotionDataset

    dataset = GraspMotionDataset(data_dir, split)
    if len(dataset) == 0:
        raise ValueError(f"the {split!r} split of {data_dir} holds no sequences")
    count = len(dataset) if limit is None else min(limit, len(dataset))
    report = evaluate((dataset[i] for i in range(count)), methods, fps=options.pop("fps", FPS), **options)
    report.settings |= {"data": str(data_dir), "split": split}
    return report
