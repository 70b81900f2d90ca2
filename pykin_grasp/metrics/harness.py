"""The evaluation harness: run any motion source on a set of sequences and measure it the way
the paper's Table I does (END-MJD, PSKL-J both ways, V1/V5/V10, SKATING, TIME), plus extras.

A method is a callable ``method(initial_X, target_X, scene, length) -> X`` from the first pose
vector (D,), the target pose vector (D,), the scene and the number of frames to an (length, D)
motion of pose vectors (layout: [t (3), root 6D (6), body joints 6D, right-hand joints 6D]).
Built in: ``data`` (the sequence's own motion: the reference), ``interp`` (linear translation and
slerp of every joint rotation from the initial to the target pose) and ``interp+smooth`` (the same
with smoothstep easing, so it starts and stops at rest). Later stages add theirs with
:func:`register_method`.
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
from pykin_grasp.metrics.motion import bone_length_drift, end_mjd, foot_ground, jerk, pskl_j, skating

__all__ = [
    "EvaluationReport",
    "EvaluationScene",
    "MotionMethod",
    "SequenceResult",
    "TableRow",
    "METHODS",
    "evaluate",
    "evaluate_dataset",
    "format_table",
    "interpolate_poses",
    "register_method",
]


@dataclass(frozen=True)
class EvaluationScene:
    """What a method may look at besides the two poses.

    Attributes:
        body_model: the ``pykin_grasp.body.BodyModel`` the pose vectors are for.
        shape: (S,) the character's shape parameters.
        object_name: the grasped object's name.
        grasp_object: the object (``objects.GraspObject``) in its own frame, or None.
        object_pose: (4, 4) object-to-world transform (column vectors), metres.
        table: (3,) (height, size_x, size_y) in metres, all NaN without a table.
        reference_X: (T, D) the sequence's own motion, or None; only the ``data`` method reads it.
        fps: frames per second.
        shaped_body: ``body_model.with_shape(shape)`` (a ``body.ShapedBody``), or None; a method
            posing the character many times uses it to skip the shape work on every forward.
    """

    body_model: Any
    shape: torch.Tensor
    object_name: str
    grasp_object: Any
    object_pose: np.ndarray
    table: np.ndarray
    reference_X: torch.Tensor | None = None
    fps: float = 30.0
    shaped_body: Any = None


MotionMethod = Callable[[torch.Tensor, torch.Tensor, EvaluationScene, int], Any]
METHODS: dict[str, MotionMethod] = {}


def register_method(name: str, method: MotionMethod) -> None:
    """Make ``method(initial_X, target_X, scene, length) -> (length, D) X`` available by name."""
    if not callable(method):
        raise TypeError(f"method {name!r} must be callable, got {type(method).__name__}")
    METHODS[name] = method


# ---- built-in methods ------------------------------------------------------------------------


def _matrix_to_quaternion(matrices: torch.Tensor) -> torch.Tensor:
    from pytorch_kinematics.transforms import matrix_to_quaternion

    return matrix_to_quaternion(matrices)


def interpolate_poses(initial_X, target_X, weights, body_model) -> torch.Tensor:
    """Pose vectors between two poses: translation lerped, every rotation slerped.

    Args:
        initial_X, target_X: (D,) pose vectors of ``body_model``.
        weights: (T,) interpolation weights, 0 = initial, 1 = target.
    Returns:
        (T, D) pose vectors, same dtype as ``initial_X``.
    """
    from pytorch_kinematics.transforms import quaternion_to_matrix

    from pykin_grasp.body import Pose, matrix_to_rotation_6d

    start = Pose.from_vector(torch.as_tensor(initial_X), body_model)
    end = Pose.from_vector(torch.as_tensor(target_X, dtype=start.dtype), body_model)
    w = torch.as_tensor(weights, dtype=start.dtype)
    transl = start.transl[None] + w[:, None] * (end.transl - start.transl)[None]
    q0 = _matrix_to_quaternion(start.rotation_matrices())  # (R, 4)
    q1 = _matrix_to_quaternion(end.rotation_matrices())
    # q and -q are one rotation: take the shorter arc.
    q1 = torch.where((q0 * q1).sum(-1, keepdim=True) < 0, -q1, q1)
    cos = (q0 * q1).sum(-1).clamp(-1.0, 1.0)
    angle = torch.acos(cos)  # (R,)
    sin = torch.sin(angle)
    # Nearly equal rotations: slerp's weights tend to lerp's; use them to avoid 0/0.
    near = sin < 1e-6
    safe_sin = torch.where(near, torch.ones_like(sin), sin)
    a = torch.where(near[None], 1 - w[:, None], torch.sin((1 - w[:, None]) * angle[None]) / safe_sin[None])
    b = torch.where(near[None], w[:, None], torch.sin(w[:, None] * angle[None]) / safe_sin[None])
    q = a[..., None] * q0[None] + b[..., None] * q1[None]
    q = q / q.norm(dim=-1, keepdim=True)
    six_d = matrix_to_rotation_6d(quaternion_to_matrix(q))  # (T, R, 6)
    return torch.cat([transl, six_d.flatten(-2)], dim=-1)


def _frame_weights(length: int, dtype=torch.float64) -> torch.Tensor:
    return torch.linspace(0.0, 1.0, length, dtype=dtype) if length > 1 else torch.ones(1, dtype=dtype)


def data_method(initial_X, target_X, scene: EvaluationScene, length: int):
    """The sequence's own motion (the reference every other method is compared with)."""
    if scene.reference_X is None:
        raise ValueError("the 'data' method needs scene.reference_X, the sequence's own motion")
    return scene.reference_X[:length]


def interp_method(initial_X, target_X, scene: EvaluationScene, length: int):
    """Linear translation + slerp of every joint rotation, at constant speed."""
    return interpolate_poses(initial_X, target_X, _frame_weights(length), scene.body_model)


def interp_smooth_method(initial_X, target_X, scene: EvaluationScene, length: int):
    """:func:`interp_method` eased by smoothstep 3s^2 - 2s^3: zero velocity at both ends."""
    s = _frame_weights(length)
    return interpolate_poses(initial_X, target_X, s * s * (3.0 - 2.0 * s), scene.body_model)


register_method("data", data_method)
register_method("interp", interp_method)
register_method("interp+smooth", interp_smooth_method)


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
    fingertip_distance_mm: list[float] | None
    generate_s: float
    metrics_s: float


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
    fingertip_abs_distance_mm: float
    pskl_frames: int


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
    ("fingertip dist. (mm)", "fingertip_abs_distance_mm", "{:.1f}"),
    ("sequences", "sequences", "{}"),
)


def _cell(row: TableRow, attribute, pattern, title) -> str:
    if title.startswith("exact V1"):
        return "/".join(_number(v, "{:.2f}") for v in (row.exact_v1_cm3, row.exact_v5_cm3, row.exact_v10_cm3))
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


def _as_tensor(name: str, value, dtype) -> torch.Tensor:
    if isinstance(value, np.ndarray):
        value = torch.from_numpy(value)
    if not isinstance(value, torch.Tensor):
        raise TypeError(f"{name} must be a tensor or array, got {type(value).__name__}")
    return value.to(dtype)


def _method_of(method) -> tuple[str, MotionMethod]:
    if isinstance(method, str):
        if method not in METHODS:
            raise ValueError(f"unknown method {method!r}: expected one of {sorted(METHODS)} or a callable")
        return method, METHODS[method]
    if callable(method):
        return getattr(method, "__name__", "custom"), method
    raise TypeError(f"method must be a name or a callable, got {type(method).__name__}")


def _world_to_object(points: np.ndarray, object_pose: np.ndarray) -> np.ndarray:
    rotation, translation = object_pose[:3, :3], object_pose[:3, 3]
    return (points - translation) @ rotation  # R^T (p - t), row-vector form


def _sequence_metrics(index, item, motion_X, generate_s, scene, target_joints, rest_foot_height, pitch, exact):
    """Joints, hand vertices and every per-sequence metric of one generated motion."""
    from pykin_grasp.body import Pose

    started = time.perf_counter()
    bm = scene.body_model
    with torch.no_grad():
        shaped = scene.shaped_body if scene.shaped_body is not None else bm.with_shape(scene.shape)
        output = shaped.forward(Pose.from_vector(motion_X, bm))
    joints = output.joints.double().numpy()
    hand_vertices = output.hand_vertices.double().numpy()
    mjd = end_mjd(joints[-1:], target_joints[None], bm.body_joints, bm.hand_joints)
    feet = joints[:, list(bm.feet)]
    skate = skating(feet, fps=scene.fps)
    ground = foot_ground(feet, rest_height=rest_foot_height)
    drift = bone_length_drift(joints, bm.parents, item.get("bone_lengths"))
    jerk_value = jerk(joints, fps=scene.fps) if len(joints) >= 4 else float("nan")
    volume = tips = None
    if scene.grasp_object is not None:
        hand_in_object = _world_to_object(hand_vertices, scene.object_pose)
        volume = inter_volume(hand_in_object, bm.hand_faces.numpy(), scene.grasp_object, pitch=pitch, exact=exact)
        tip_ids = [finger.tip for finger in bm.fingers]
        tips = fingertip_distances(_world_to_object(joints[-1, tip_ids], scene.object_pose), scene.grasp_object)
    result = SequenceResult(
        index=index,
        object_name=scene.object_name,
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
        fingertip_distance_mm=None if tips is None else tips.per_finger_mm.tolist(),
        generate_s=generate_s,
        metrics_s=time.perf_counter() - started,
    )
    return result, joints


def _mean(values) -> float:
    values = [v for v in values if v is not None and not (isinstance(v, float) and math.isnan(v))]
    return float(np.mean(values)) if values else float("nan")


def evaluate(
    sequences: Iterable[Mapping[str, Any]],
    methods: str | MotionMethod | Sequence[str | MotionMethod],
    body_model,
    object_for: Callable[[str], Any] | None = None,
    *,
    fps: float = 30.0,
    pitch: float = 0.005,
    exact: bool = True,
    device: str | torch.device = "cpu",
    progress: bool = True,
) -> EvaluationReport:
    """Evaluate motion methods on sequences; one Table I row per method.

    Args:
        sequences: dataset items (dicts with "X" (T, D), "target_X" (D,), "shape" (S,),
            "bone_lengths" (K,), "object_name", "object_pose" (4, 4), "table" (3,), "length"),
            e.g. a ``data.GraspMotionDataset``. Their own joints (forward of "X") are the
            reference set of PSKL-J.
        methods: a name in :data:`METHODS`, a callable, or a list of them.
        body_model: the ``body.BodyModel`` of the pose vectors.
        object_for: name -> ``objects.GraspObject`` in its own frame (for V1/V5/V10 and
            fingertip distances); default ``objects.load`` (cached). Where it returns None
            those columns stay empty (NaN).
        fps: frames per second of the sequences.
        pitch: voxel pitch of INTER-VOLUME, metres. exact: also the manifold3d volumes.
        device: where the methods run (named in the TIME column).
        progress: show a tqdm bar over sequences.
    Returns:
        EvaluationReport (rows, per-sequence results, settings).
    """
    from tqdm.auto import tqdm

    from pykin_grasp.body import Pose

    method_list = [methods] if isinstance(methods, str) or callable(methods) else list(methods)
    if not method_list:
        raise ValueError("methods must name at least one method")
    named = [_method_of(m) for m in method_list]
    items = list(sequences)
    if not items:
        raise ValueError("sequences must hold at least one sequence")
    object_cache: dict[str, Any] = {}

    def grasp_object(name: str):
        if name not in object_cache:
            if object_for is None:
                from pykin_grasp import objects

                object_cache[name] = objects.load(name)
            else:
                object_cache[name] = object_for(name)
        return object_cache[name]

    dtype = body_model.dtype
    prepared = []
    for index, item in enumerate(items):
        missing = [k for k in ("X", "target_X", "shape", "object_name", "object_pose") if k not in item]
        if missing:
            raise ValueError(f"sequence {index} lacks {missing}: expected a dataset item (see pykin_grasp.data.format)")
        X = _as_tensor(f"sequence {index} X", item["X"], dtype)
        if X.dim() != 2 or X.shape[0] < 2:
            raise ValueError(f"sequence {index} X must have shape (T >= 2, D), got {tuple(X.shape)}")
        length = int(item.get("length", X.shape[0]))
        target_X = _as_tensor(f"sequence {index} target_X", item["target_X"], dtype)
        shape = _as_tensor(f"sequence {index} shape", item["shape"], dtype)
        # Every forward of this sequence (reference, target, each method's motion) poses one shape.
        with torch.no_grad():
            shaped = body_model.with_shape(shape)
        scene = EvaluationScene(
            body_model=body_model,
            shape=shape,
            object_name=str(item["object_name"]),
            grasp_object=grasp_object(str(item["object_name"])),
            object_pose=np.asarray(item["object_pose"], dtype=np.float64),
            table=np.asarray(item.get("table", np.full(3, np.nan)), dtype=np.float64),
            reference_X=X[:length],
            fps=fps,
            shaped_body=shaped,
        )
        with torch.no_grad():
            target_joints = shaped.forward(Pose.from_vector(target_X, body_model)).joints.double().numpy()
            standing = shaped.forward(body_model.standing_pose(shape)).joints
            reference_joints = shaped.forward(Pose.from_vector(X[:length], body_model)).joints.double().numpy()
        rest_foot_height = float(standing[list(body_model.feet), 2].double().min())
        prepared.append((index, item, X[0], target_X, scene, length, target_joints, rest_foot_height, reference_joints))

    reference_set = [p[-1] for p in prepared]
    rows, per_sequence = [], {}
    for name, method in named:
        results, generated_set = [], []
        bar = tqdm(prepared, desc=f"evaluate {name}", unit="seq", disable=not progress)
        for index, item, initial_X, target_X, scene, length, target_joints, rest_height, _ in bar:
            started = time.perf_counter()
            with torch.no_grad():
                motion = method(initial_X, target_X, scene, length)
            generate_s = time.perf_counter() - started
            motion = _as_tensor(f"method {name!r} output", motion, dtype)
            if motion.dim() != 2 or motion.shape[1] != initial_X.shape[0] or motion.shape[0] < 2:
                raise ValueError(
                    f"method {name!r} must return ({length}, {initial_X.shape[0]}) pose vectors, got {tuple(motion.shape)}"
                )
            if not torch.isfinite(motion).all():
                raise ValueError(f"method {name!r} returned NaN/Inf pose vectors for sequence {index}")
            result, joints = _sequence_metrics(
                index, item, motion, generate_s, scene, target_joints, rest_height, pitch, exact
            )
            results.append(result)
            generated_set.append(joints)
        pskl = pskl_j(generated_set, reference_set, fps=fps)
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
                fingertip_abs_distance_mm=_mean(
                    float(np.mean(np.abs(r.fingertip_distance_mm))) if r.fingertip_distance_mm else None for r in results
                ),
                pskl_frames=pskl.frames,
            )
        )
        per_sequence[name] = results
    settings = {"fps": fps, "pitch_m": pitch, "exact": exact, "body": getattr(body_model, "backend", "?"), "sequences": len(items)}
    return EvaluationReport(rows=rows, per_sequence=per_sequence, settings=settings)


def evaluate_dataset(
    data_dir,
    split: str = "test",
    methods: str | Sequence[str] = ("data", "interp", "interp+smooth"),
    body: str = "anny",
    limit: int | None = None,
    **options,
) -> EvaluationReport:
    """:func:`evaluate` on a ``data.GraspMotionDataset`` split written by this project.

    Args:
        data_dir: the dataset folder (with index.json). split: "train", "val" or "test".
        methods: method names (or callables). body: the body model backend of the data.
        limit: evaluate only the first ``limit`` sequences.
        options: passed on to :func:`evaluate`.
    """
    from pykin_grasp import body as body_models
    from pykin_grasp.data import FPS, GraspMotionDataset

    dataset = GraspMotionDataset(data_dir, split)
    if len(dataset) == 0:
        raise ValueError(f"the {split!r} split of {data_dir} holds no sequences")
    count = len(dataset) if limit is None else min(limit, len(dataset))
    body_model = body_models.load(body)
    report = evaluate((dataset[i] for i in range(count)), methods, body_model, fps=options.pop("fps", FPS), **options)
    report.settings |= {"data": str(data_dir), "split": split}
    return report
