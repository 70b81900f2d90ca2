"""The target grasp pose: a whole-body pose of the character holding the object in its right hand,
found by optimisation on the compiled geometry (the paper takes it from a network trained on
licensed data; optimisation needs no data and works on any mesh).

How it goes, for K candidate grasp frames at once (one batch):
1. stance: for each frame, stand facing the object with the right shoulder an arm's reach
   behind the palm target, then moved along the facing until the standing body (trunk, legs,
   head: its mesh) is ``STANCE_GAP`` from the furniture's solids: at a table or under a shelf
   the thighs and knees go under the top, at a counter the body stops a hand's breadth from its face;
2. reach, in closed form: lean the spine forward just enough for the shoulder to reach, solve
   the arm by two-bone IK (``body.solve_limb``) and turn the wrist so the palm frame lands
   exactly on the grasp frame;
3. close each finger (a hinge per joint) until its pad meets the surface, one batched look over
   curl angles, fingers closed in turn and kept a finger's width apart;
4. refine with Adam (arm, spine, root position, finger hinges): pad contact, hand-object
   non-penetration (signed distance of the hand vertices through
   ``geometry.signed_distance_torch``), palm on the frame, table clearance of body joints and
   hand, centre of the body over the feet, finger-finger separation, a prior towards the reach;
5. close the fingers once more, finely, from where the refinement left them; keep the candidate
   with the best contact and penetration whose whole mesh is clear of the furniture (every
   vertex at most ``SCENE_TOLERANCE_M`` inside a solid), and measure it.
The legs are never moved, so the feet keep the standing pose's flat contact with the ground.

``target_poses`` runs all of this for several requests at once: the candidates of all requests
(of one body shape) are one batch, each request's object and table queried for its own rows; a
candidate's numbers never depend on the others', so each result is ``target_pose``'s (bit for
bit on the tests' and the benchmark's requests).
"""

from __future__ import annotations

import time
import weakref
from dataclasses import dataclass, field

import numpy as np
import torch

from pykin_grasp.body.limb import solve_limb
from pykin_grasp.body.pose import Pose
from pykin_grasp.grasp import losses as losses_module
from pykin_grasp.grasp import measure
from pykin_grasp.grasp.candidates import GraspFrames, grasp_frames
from pykin_grasp.grasp.rig import CONTACT_FINGERS, FINGERS, GraspRig, build_rig, palm_frame
from pykin_grasp.objects.scene import Scene, boxes_signed_distance
from pykin_grasp.rotations import axis_angle_to_matrix, heading_of, heading_vector, yaw_matrix

CONTACT_TOLERANCE_MM = 5.0
# Deepest (m) a body vertex may be inside a furniture solid for the pose to count as clear.
SCENE_TOLERANCE_M = 0.005
# Gap (m) between the standing trunk and legs and the furniture at the stance, per kind: a table
# or a shelf is open below its top, so the thighs and knees go under it and only a little room is
# left; a counter is a closed block, which a person stands a hand's breadth from.
STANCE_GAP = {"table": 0.03, "shelf": 0.03, "counter": 0.09}
# Farthest (m) the stance moves towards the furniture from where the arm's reach puts it: closer
# than that, the arm would have to fold up to grasp.
STANCE_APPROACH_LIMIT = 0.2
# (forward, up) m: how far a knee swings ahead of and above where it stands in the last
# step of a walk-up (the stance keeps that swung leg clear of a low top too).
LEG_SWING = (0.08, 0.06)
# How far (m) the free arm's vertices stay from the furniture in the closed-form reach (the
# refinement moves the spine, and the free arm with it, by a little).
FREE_ARM_CLEARANCE = 0.03


@dataclass
class GraspReport:
    """How good a target pose is, measured on the final pose.

    Attributes:
        contact_mm: finger name -> distance of its pad to the surface, mm (0 = touching).
        fingers_in_contact: how many of thumb, index, middle, ring are within 5 mm.
        penetration_voxel_cm3: hand-object intersection, voxel method at 5 mm pitch, cm^3.
        penetration_exact_cm3: the same from a manifold3d boolean, cm^3 (NaN if the posed hand
            mesh is not a manifold3d manifold).
        max_penetration_mm: deepest hand vertex inside the object, mm (depth = -signed distance).
        foot_height_error_m: largest |z - z_standing| over the foot joints, m.
        table_clearance_m: smallest signed distance of any vertex of the body's full mesh to the
            furniture's solids, m (negative: that deep inside one; inf: no furniture).
        palm_error_m: distance of the palm centre from the chosen grasp frame's target, m.
        time_s: wall time of the whole call, s (of a ``target_poses`` batch: its wall time shared out
            equally over the requests).
        geometry_time_s: of which in geometry queries (signed distances in the optimisation, and
            the final measurements: distances, voxel and exact volumes), s.
        iterations: optimisation steps taken.
        converged: the loss stopped improving (relative change < 1e-3 over the last steps).
        reached: >= 3 of the 4 contact fingers touch, the exact penetration is under 1.5 cm^3 and
            no body vertex is more than SCENE_TOLERANCE_M inside the furniture; False marks a
            best effort.
        candidate: index of the chosen grasp frame; candidate_kind "side" or "top".
        candidate_scores: final score of every candidate (lower is better; inf: not refined).
    """

    contact_mm: dict[str, float]
    fingers_in_contact: int
    penetration_voxel_cm3: float
    penetration_exact_cm3: float
    max_penetration_mm: float
    foot_height_error_m: float
    table_clearance_m: float
    palm_error_m: float
    time_s: float
    geometry_time_s: float
    iterations: int
    converged: bool
    reached: bool
    candidate: int
    candidate_kind: str
    candidate_scores: list[float] = field(default_factory=list)


@dataclass
class GraspTarget:
    """A target grasp pose.

    Attributes:
        pose: the pose, batch shape () float32.
        joints: (J, 3) its joints, metres.
        hand_vertices: (Vh, 3) its right-hand vertices, metres.
        frames: the candidate grasp frames that were tried.
        report: the measurements.
    """

    pose: Pose
    joints: torch.Tensor
    hand_vertices: torch.Tensor
    frames: GraspFrames
    report: GraspReport


@dataclass(frozen=True)
class GraspSettings:
    """Knobs of the optimisation (defaults are what the tests and the benchmark use).

    Attributes:
        candidates: grasp frames tried at once.
        grasp_steps: Adam steps after the closed-form reach and the finger closing.
        curl_samples: curl angles looked at when closing the fingers.
        refined_candidates: how many of the candidates, best first after the closing, are refined.
        learning_rate: scale of the Adam steps: arm rotations take 0.1x (rad), the root 0.02x (m),
            finger hinges 0.5x (rad).
        palm_gap: skin-to-surface gap the palm aims for, m.
    """

    candidates: int = 4
    grasp_steps: int = 30
    curl_samples: int = 16
    refined_candidates: int = 4
    learning_rate: float = 0.04
    palm_gap: float = 0.004


# One rig per (body model, shape): building it costs about 15 body-model Jacobians. The weak
# reference makes sure a new model that reuses a dead one's id() never gets its rig.
_RIG_CACHE: dict[tuple[int, bytes], tuple[weakref.ref, GraspRig]] = {}


def _rig_for(body_model, shape: torch.Tensor) -> GraspRig:
    key = (id(body_model), shape.detach().cpu().numpy().tobytes())
    cached = _RIG_CACHE.get(key)
    if cached is None or cached[0]() is not body_model:
        _RIG_CACHE[key] = (weakref.ref(body_model), build_rig(body_model, shape))
    return _RIG_CACHE[key][1]


@dataclass(frozen=True)
class _BodyParts:
    """Vertex sets of one rig's full mesh, for the furniture checks.

    Attributes:
        profile: (P, 3) float64 the standing mesh's trunk, legs and head (no arms, every
            ``stride``-th vertex): x, y relative to the root joint at heading 0, z in the world.
        free_arm: (A,) int64 full-mesh ids of the free (left) arm's vertices, upper arm to hand.
    """

    profile: np.ndarray
    free_arm: torch.Tensor


_PARTS_CACHE: dict[int, tuple[weakref.ref, _BodyParts]] = {}


def _parts_for(body_model, rig: GraspRig, stride: int = 6) -> _BodyParts:
    """The ``_BodyParts`` of ``rig`` (cached with it): each vertex belongs to its nearest joint
    of the standing pose; the arms are the shoulders' joints down to the hands."""
    from pykin_grasp.body.model import ROLES

    cached = _PARTS_CACHE.get(id(rig))
    if cached is not None and cached[0]() is rig:
        return cached[1]
    with torch.no_grad():
        output = rig.posing.shaped.forward(rig.standing, vertices=True)
    vertices = output.vertices.reshape(-1, 3).double()
    joints = output.joints.reshape(-1, 3).double()
    nearest = torch.cdist(vertices, joints).argmin(dim=1).numpy()
    left = [ROLES.index(role) for role in ("left_shoulder", "left_elbow", "left_wrist")]
    right_shoulder = ROLES.index("right_shoulder")
    # every joint from the right shoulder down (the arm, the hand and its fingers)
    right = [j for j in range(len(joints)) if _descends_from(body_model.parents, j, right_shoulder)]
    in_arms = np.isin(nearest, left + right)
    root = int(body_model.body_joints[0])
    knees = np.isin(nearest, [int(chain[1]) for chain in body_model.leg_chains])
    # The walk-up's last step swings a knee up and forward under the top: the knees are also
    # checked where that swing takes them.
    forward = np.append(heading_vector(np.zeros(())), 0.0)
    swung = vertices.numpy()[knees][::stride] + LEG_SWING[0] * forward + [0.0, 0.0, LEG_SWING[1]]
    profile = np.concatenate([vertices.numpy()[~in_arms][::stride], swung])
    profile[:, :2] -= joints[root, :2].numpy()
    free_arm = torch.as_tensor(np.flatnonzero(np.isin(nearest, left)), dtype=torch.long)
    parts = _BodyParts(profile=profile, free_arm=free_arm)
    _PARTS_CACHE[id(rig)] = (weakref.ref(rig), parts)
    return parts


def _descends_from(parents, joint: int, ancestor: int) -> bool:
    """Whether ``joint`` is ``ancestor`` or below it in the tree of ``parents`` (J,)."""
    while joint >= 0:
        if joint == ancestor:
            return True
        joint = int(parents[joint])
    return False


@dataclass(frozen=True)
class TargetRequest:
    """One target pose to find (:func:`target_poses`); the fields are ``target_pose``'s arguments.

    Attributes:
        scene: the placed object (``objects.Scene``).
        shape: (S,) or (1, S) body shape; None = ``body_model.default_shape()``.
        init_pose: the character's initial ``body.Pose`` (only its root xy is used), or None.
        seed: picks the candidate frames among equally good ones.
    """

    scene: Scene
    shape: torch.Tensor | None = None
    init_pose: Pose | None = None
    seed: int = 0


def target_pose(
    body_model,
    scene: Scene,
    shape: torch.Tensor | None = None,
    init_pose: Pose | None = None,
    seed: int = 0,
    settings: GraspSettings = GraspSettings(),
) -> GraspTarget:
    """Find a whole-body pose of ``body_model`` grasping ``scene``'s object with the right hand.

    Args:
        body_model: a loaded body model (``pykin_grasp.body.load``).
        scene: the placed object (``objects.place_on_table`` or ``objects.Scene``).
        shape: the body shape (backend parameters, as ``body_model.default_shape()``); None = default.
        init_pose: the character's initial pose; only where it stands (root xy) is used, to
            decide which side of the object is near. None = standing at the origin.
        seed: picks the candidate frames among equally good ones; the result is deterministic
            for a seed.
        settings: optimisation knobs.

    Returns:
        GraspTarget; ``report.reached`` is False when the result is a best effort (the object
        was too far, too high or too low for a standing grasp).

    Raises:
        TypeError: ``scene`` is not an ``objects.Scene`` or ``init_pose`` not a ``body.Pose``.
        ValueError: the object is hopelessly out of reach (more than an arm above the head, or
            below the knees), with the heights in the message.
    """
    return target_poses(body_model, [TargetRequest(scene, shape, init_pose, seed)], settings)[0]


def target_poses(body_model, requests, settings: GraspSettings = GraspSettings()) -> list[GraspTarget]:
    """``target_pose`` for several requests (:class:`TargetRequest`) at once: the candidates of
    all requests that share a body shape are optimised together, one batched forward, backward
    and Adam step per iteration over all of them (each request's object and table queried for
    its own candidates). Each result is what ``target_pose`` gives for its request.

    Returns:
        one GraspTarget per request, in order; ``report.time_s`` is the call's wall time shared
        out equally over the requests.
    Raises:
        TypeError / ValueError: as ``target_pose``, for a batch of more than one the message
        starting "request i: "; every request is checked before any optimisation runs.
    """
    started = time.perf_counter()
    requests = list(requests)
    if len(requests) == 0:
        raise ValueError("requests must hold at least one TargetRequest")
    problems = []
    for index, request in enumerate(requests):
        try:
            if not isinstance(request, TargetRequest):
                raise TypeError(f"requests must hold grasp.TargetRequest, got {type(request).__name__}")
            problems.append(_problem(body_model, request, settings))
        except (TypeError, ValueError) as error:
            if len(requests) == 1:
                raise
            raise type(error)(f"request {index}: {error}") from error
    groups: dict[bytes, list[int]] = {}
    for index, problem in enumerate(problems):
        groups.setdefault(problem.shape_key, []).append(index)
    results: list[GraspTarget | None] = [None] * len(problems)
    for indices in groups.values():
        for index, target in zip(indices, _solve(body_model, [problems[i] for i in indices], settings)):
            results[index] = target
    share = (time.perf_counter() - started) / len(problems)
    for target in results:
        target.report.time_s = share
    return results


@dataclass
class _Problem:
    """One request, checked, with its candidate frames and stances (numpy, float64)."""

    scene: Scene
    shape: torch.Tensor
    shape_key: bytes
    rig: GraspRig
    frames: GraspFrames
    palm_targets: np.ndarray  # (K, 3)
    stand_xy: np.ndarray  # (K, 2) root xy of each candidate's stance
    stand_yaw: np.ndarray  # (K,)
    root_rest_xy: np.ndarray  # (2,)
    geometry_time: float = 0.0


def _arm(body_model, rig: GraspRig) -> tuple[int, int, int, float]:
    """Shoulder, elbow, wrist and the arm's reach to the palm centre (m) of the standing rig."""
    joints0 = rig.standing_joints
    shoulder, elbow, wrist = (int(j) for j in body_model.arm_chain)
    centre0, _, _, _ = palm_frame(joints0, rig.wrist, rig.finger_bases)
    arm_length = float(
        (joints0[shoulder] - joints0[elbow]).norm() + (joints0[elbow] - joints0[wrist]).norm()
        + (joints0[wrist] - centre0).norm()
    )
    return shoulder, elbow, wrist, arm_length


def _problem(body_model, request: TargetRequest, settings: GraspSettings) -> _Problem:
    """Check one request and place its candidates: frames, and a stance per frame facing the
    object with the right shoulder an arm's reach behind the palm target, clear of the table."""
    scene, init_pose, seed = request.scene, request.init_pose, request.seed
    if not isinstance(scene, Scene):
        raise TypeError(f"scene must be an objects.Scene, got {type(scene).__name__}")
    if init_pose is not None and not isinstance(init_pose, Pose):
        raise TypeError(f"init_pose must be a body.Pose or None, got {type(init_pose).__name__}")
    shape = body_model.default_shape() if request.shape is None else request.shape
    if not isinstance(shape, torch.Tensor) or not torch.isfinite(shape).all():
        raise ValueError("shape must be a finite tensor of the body model's shape parameters")
    rig = _rig_for(body_model, shape)
    joints0 = rig.standing_joints
    shoulder, elbow, wrist, arm_length = _arm(body_model, rig)
    root = int(body_model.body_joints[0])
    root_rest_xy = (joints0[root, :2] - rig.standing.transl[:2]).numpy().astype(np.float64)
    start_xy = np.zeros(2)
    if init_pose is not None:
        start_xy = init_pose.transl.detach().reshape(-1, 3)[0, :2].cpu().numpy().astype(np.float64) + root_rest_xy

    frames = grasp_frames(scene, start_xy, count=settings.candidates, seed=seed)
    _check_reach(scene, rig, shoulder, elbow, wrist)

    palm_offset = rig.palm_half_thickness + settings.palm_gap
    palm_targets = frames.points + frames.normals * palm_offset
    # The standing pose faces the rest facing, heading 0 (-Y): a stance of heading psi is it turned by psi.
    shoulder_local = _in_heading_frame(joints0[shoulder, :2].numpy() - joints0[root, :2].numpy(), 0.0)
    object_xy = scene.object_center()[:2]
    heading = object_xy - start_xy
    heading = heading / max(np.linalg.norm(heading), 1e-9)
    right = np.array([heading[1], -heading[0]])
    stand_xy = []
    for target in palm_targets:
        drop = float(joints0[shoulder, 2]) - target[2]
        reach = np.sqrt(max((0.75 * arm_length) ** 2 - drop**2, 0.0))
        reach = max(reach, 0.15)
        stand_xy.append(target[:2] - heading * (shoulder_local[1] + reach) - right * shoulder_local[0])
    stand_xy = _stance(scene, _parts_for(body_model, rig).profile, np.array(stand_xy), heading)
    stand_yaw = np.full(len(frames), float(heading_of(heading)))
    return _Problem(
        scene=scene, shape=shape, shape_key=shape.detach().cpu().numpy().tobytes(), rig=rig, frames=frames,
        palm_targets=palm_targets, stand_xy=stand_xy, stand_yaw=stand_yaw, root_rest_xy=root_rest_xy,
    )


class _TableDistance:
    """``Table.signed_distance`` of one scene's furniture with its solids read once (the
    optimisation asks it twice per step)."""

    def __init__(self, scene: Scene):
        self.solids = scene.table.solid_array(scene.ground_z)
        self.top = scene.ground_z + scene.table.height  # m: every solid lies below this height

    def __call__(self, points: torch.Tensor) -> torch.Tensor:
        return boxes_signed_distance(points, self.solids)


def _furniture_distance(points: torch.Tensor, counts, tables, below: float | None = None) -> torch.Tensor:
    """(K, n) signed distances of points (K, n, 3) to each candidate's furniture (inf: none), the
    rows ``counts`` per request in order, ``tables`` one ``_TableDistance`` (or None) per request.
    With ``below`` (m), only those that may be under it are computed, the others are inf: a
    point higher than that above the top is at least that far from every solid."""
    parts = []
    for block, table in zip(points.split(list(counts)), tables):
        if table is None:
            parts.append(block.new_full(block.shape[:-1], float("inf")))
        elif below is None:
            parts.append(table(block))
        else:
            low = block.detach()[..., 2] < table.top + below
            values = block.new_full(block.shape[:-1], float("inf"))
            parts.append(values.masked_scatter(low, table(block[low])) if bool(low.any()) else values)
    return torch.cat(parts) if len(parts) > 1 else parts[0]


def _solve(body_model, problems: list[_Problem], settings: GraspSettings) -> list[GraspTarget]:
    """The optimisation of every candidate of ``problems`` (one body shape) as one batch."""
    rig = problems[0].rig
    shape = problems[0].shape
    shoulder, elbow, wrist, arm_length = _arm(body_model, rig)
    counts = [len(p.frames) for p in problems]  # candidates per request, contiguous in the batch

    def blocks(rows_per_candidate: int = 1):
        """(request, slice of its rows) for tensors of ``rows_per_candidate`` rows per candidate."""
        start = 0
        for problem, count in zip(problems, counts):
            yield problem, slice(start, start + count * rows_per_candidate)
            start += count * rows_per_candidate

    count = sum(counts)
    targets = {
        "centre": torch.tensor(np.concatenate([p.palm_targets for p in problems]), dtype=torch.float32),
        "normal": torch.tensor(np.concatenate([p.frames.palm_normals for p in problems]), dtype=torch.float32),
        "fingers": torch.tensor(np.concatenate([p.frames.fingers for p in problems]), dtype=torch.float32),
        "thumb": torch.tensor(np.concatenate([p.frames.thumbs for p in problems]), dtype=torch.float32),
    }
    stand_xy = torch.tensor(np.concatenate([p.stand_xy for p in problems]), dtype=torch.float32)
    stand_yaw = torch.tensor(np.concatenate([p.stand_yaw for p in problems]), dtype=torch.float32)
    posing = rig.posing
    body_count = rig.body_count
    root_rest = torch.tensor(problems[0].root_rest_xy, dtype=torch.float32)
    transl = torch.cat([stand_xy - root_rest, rig.standing.transl[2:].expand(count, 1)], dim=-1)

    # 2. reach, in closed form: lean the spine just enough, then two-bone IK for the arm and the
    # wrist rotation that turns the palm onto the frame
    forward_rest = torch.tensor(np.append(heading_vector(np.zeros(())), 0.0), dtype=torch.float32)
    tables = [_TableDistance(p.scene) if p.scene.table is not None else None for p in problems]
    any_table = any(table is not None for table in tables)
    initial = _reach(
        rig, body_model, transl, stand_yaw, targets, forward_rest, arm_length, _parts_for(body_model, rig).free_arm,
        (lambda points, counts=tuple(counts): _furniture_distance(points, counts, tables)) if any_table else None,
    )

    moved_joints = rig.free_joints + rig.hinge_joints
    moved_slots = torch.tensor([rig.matrix_slot(j) for j in moved_joints])
    moved_rest = initial[:, moved_slots]
    variables = {
        "root_xy": torch.zeros(count, 2, requires_grad=True),
        "free": torch.zeros(count, len(rig.free_joints), 3, requires_grad=True),
    }

    def pose_matrices() -> tuple[torch.Tensor, torch.Tensor]:
        """(K, 3) translations and (K, slots, 3, 3) local rotations of the candidates' poses."""
        rotation_vectors = torch.cat(
            [variables["free"], variables["hinge"][..., None] * rig.hinge_axes], dim=1
        )
        moved = moved_rest @ axis_angle_to_matrix(rotation_vectors)
        rotations = initial.index_copy(1, moved_slots, moved)
        moved_transl = torch.cat([transl[:, :2] + variables["root_xy"], transl[:, 2:]], dim=-1)
        return moved_transl, rotations

    pad_mask = torch.zeros(rig.standing_hand_vertices.shape[0], dtype=torch.bool)
    for name in CONTACT_FINGERS:
        pad_mask[torch.as_tensor(rig.pad_vertex_ids[name])] = True
    # per request: object-to-world rotation (3, 3) and translation (1, 3), its box low and high
    # (1, 3) in its own frame, stacked (R, ...) to be read per candidate row
    objects = tuple(
        torch.stack(values)
        for values in zip(
            *(
                (
                    torch.tensor(p.scene.object_pose[:3, :3], dtype=torch.float32),
                    *(torch.tensor(v, dtype=torch.float32)[None] for v in (p.scene.object_pose[:3, 3], *p.scene.obj.mesh.bounds)),
                )
                for p in problems
            )
        )
    )

    def signed_distance_world(
        points: torch.Tensor, rows_per_candidate: int = 1, query: torch.Tensor | None = None, fallback: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(K, Vh) signed distances of hand vertices (K, Vh, 3) to each candidate's object
        (negative inside), and the (K, Vh) mask of those measured exactly. Vertices more than
        2 cm outside the object's bounding box skip the exact query and take their distance to
        the box, a lower bound that is exact in sign and pulls pads the right way; so do the
        others outside ``query`` (K, Vh) (None: all), which take ``fallback`` (K, Vh) instead."""
        from pykin_grasp import geometry

        # the box distances of the whole batch at once, each row with its request's object
        # (bit for bit what one request's tensors give alone); then one exact query per object
        owner = torch.repeat_interleave(torch.arange(len(problems)), torch.tensor(counts) * rows_per_candidate)
        rotation, translation, low, high = (value[owner] for value in objects)
        local = losses_module.to_frame(points, rotation[:, None], translation)
        outside = losses_module.box_outside(local, low, high)
        near = (outside < 0.02) | pad_mask
        signed = outside.clone() if fallback is None else torch.where(near, fallback, outside)
        if query is not None:
            near = near & query
        queried = local[near]
        # rows are in request order, so the queried points are too: split by request
        per_request = near.reshape(len(owner), -1).sum(-1)
        sizes = torch.zeros(len(problems), dtype=torch.int64).index_add_(0, owner, per_request).tolist()
        exact = []
        for problem, block in zip(problems, queried.split(sizes)):
            if len(block) == 0:
                continue
            began = time.perf_counter()
            exact.append(geometry.signed_distance_torch(problem.scene.obj.core_mesh, block))
            problem.geometry_time += time.perf_counter() - began
        if exact:
            signed = signed.masked_scatter(near, torch.cat(exact) if len(exact) > 1 else exact[0])
        return signed, near

    # What the losses need of a signed distance s is exact only below a small band: the
    # penetration terms are zero from 0.5 mm up, a finger's pad term is the smallest of its
    # pad vertices'. A signed distance moves no faster than its point, so each vertex keeps its
    # last exact distance and where it was then, and a vertex is measured again only where its
    # bound s - (how far it moved) may be under the band or may be its finger pad's smallest:
    # every loss value and gradient is what measuring all of them gives.
    band = 0.001  # m: twice the penetration term's 0.5 mm, a margin far above float rounding
    known = {"signed": None, "at": None}  # (K, Vh) last exact distances, (K, Vh, 3) positions
    finger_pads = {name: torch.as_tensor(rig.pad_vertex_ids[name]) for name in FINGERS}

    def bounded_query(hand: torch.Tensor, pads, below: float, repeat: int = 1) -> tuple[torch.Tensor, torch.Tensor] | tuple[None, None]:
        """(query, fallback) for hand vertices (K * repeat, Vh, 3) near the last measured ones
        (each measured row repeated ``repeat`` times): measure a vertex whose lower bound is
        under ``below`` m or, for a vertex of ``pads``' fingers, not above the smallest upper
        bound of its finger's pad; the others take their lower bound. (None, None) before any
        measurement."""
        if known["signed"] is None:
            return None, None
        last, at = known["signed"].repeat_interleave(repeat, 0), known["at"].repeat_interleave(repeat, 0)
        moved = losses_module.row_norm(hand.detach() - at)
        # a vertex never measured (-inf) has no upper bound: +inf, so it never lets another
        # pad vertex be skipped
        lower, upper = last - moved, torch.where(last > float("-inf"), last + moved, float("inf"))
        query = lower < below
        for name in pads:
            ids = finger_pads[name]
            smallest = upper[:, ids].amin(-1, keepdim=True)
            query[:, ids] |= lower[:, ids] <= smallest
        return query, lower

    def remember(hand: torch.Tensor, signed: torch.Tensor, measured: torch.Tensor) -> None:
        """Keep the exact distances of the vertices just measured (rows of ``hand`` (K, Vh, 3))."""
        if known["signed"] is None:
            known["signed"] = torch.full(signed.shape, float("-inf"))
            known["at"] = hand.detach().clone()
        known["signed"][measured] = signed.detach()[measured]
        known["at"][measured] = hand.detach()[measured]

    def table_distance(points: torch.Tensor, below: float | None = None) -> torch.Tensor:
        """``_furniture_distance`` of the candidates' rows as they are now."""
        return _furniture_distance(points, counts, tables, below)

    # 3. close each finger until its pad meets the surface: one batched look over curl angles
    hinge_slots = torch.tensor([rig.matrix_slot(j) for j in rig.hinge_joints])

    finger_vertices = rig.finger_of_vertex >= 0

    def close_fingers(rotations: torch.Tensor, moved_transl: torch.Tensor, start: torch.Tensor, curls: torch.Tensor) -> torch.Tensor:
        """(K, H) hinge angles: per finger, ``start`` (K, H) plus the curl from ``curls`` (C,)
        whose pad is nearest the surface without the finger going in; the hinges' own rotations
        in ``rotations`` are replaced. Of the trial hands' distances only the fingers' going in
        (below 0) and each pad's smallest count: the rest are bounded (the bound of
        ``bounded_query``), and the palm's are not measured."""
        with torch.no_grad():
            trial = rotations.repeat_interleave(len(curls), 0)
            angles = start.repeat_interleave(len(curls), 0) + curls.repeat(count)[:, None]
            bent = initial[:, hinge_slots].repeat_interleave(len(curls), 0) @ axis_angle_to_matrix(angles[..., None] * rig.hinge_axes)
            trial = trial.index_copy(1, hinge_slots, bent)
            joints_trial, hand_trial = posing(moved_transl.repeat_interleave(len(curls), 0), trial)
            joints_trial = joints_trial.reshape(count, len(curls), *joints_trial.shape[1:])
            # the curls one after another, each bounding the next from its distances (exact where
            # measured, lower bounds elsewhere) and the first from the last exact ones if any
            hands = hand_trial.reshape(count, len(curls), *hand_trial.shape[1:])
            in_use = finger_vertices.expand(count, -1).clone()
            for ids in finger_pads.values():
                in_use[:, ids] = True
            last, at = known["signed"], known["at"]
            upper_last = None if last is None else torch.where(last > float("-inf"), last, float("inf"))
            rows = []
            for c in range(len(curls)):
                points = hands[:, c]
                query, fallback = in_use, None
                if last is not None:
                    moved = losses_module.row_norm(points - at)
                    fallback, upper = last - moved, upper_last + moved
                    query = fallback < 0.0005
                    for ids in finger_pads.values():
                        query[:, ids] |= fallback[:, ids] <= upper[:, ids].amin(-1, keepdim=True)
                    query &= in_use
                signed, measured = signed_distance_world(points, 1, query, fallback)
                rows.append(signed)
                upper_last = torch.where(measured, signed, float("inf") if last is None else upper)
                last, at = signed, points
            signed_trial = torch.stack(rows, dim=1)
            chosen = torch.zeros(count, len(FINGERS))
            placed = []  # (K, n, 3) bone points of the fingers already closed
            # fingers are closed one after another, each kept a finger's width from those before
            for number in (1, 2, 3, 4, 0):
                name = FINGERS[number]
                pad = signed_trial[..., rig.pad_vertex_ids[name]].min(-1).values
                depth = torch.relu(-signed_trial[..., rig.finger_of_vertex == number]).amax(-1)
                cost = (pad - 0.0005).abs() + 4.0 * depth + 0.001 * curls.abs()
                bones = joints_trial[:, :, rig.finger_chains[name][1:]]
                if placed:
                    others = torch.cat(placed, dim=1)
                    gap = (bones[:, :, :, None] - others[:, None, None]).norm(dim=-1).amin((-1, -2))
                    cost = cost + 4.0 * torch.relu(0.014 - gap)
                best = cost.argmin(1)
                chosen[:, number] = curls[best]
                placed.append(bones[torch.arange(count), best])
            return start + chosen[:, rig.hinge_finger]

    variables["hinge"] = close_fingers(
        initial, transl, torch.zeros(count, len(rig.hinge_joints)), torch.linspace(0.0, 1.5, settings.curl_samples)
    ).requires_grad_(True)

    table_radius = torch.tensor([rig.table_clearance.get(j, 0.1) for j in rig.body_joint_ids])
    finger_chains = list(rig.finger_chains.values())
    with torch.no_grad():
        joints_initial, _ = posing(*pose_matrices(), hand=False)
    feet_centre0 = joints_initial[:, rig.foot_joint_ids, :2].mean(1)

    def losses() -> dict[str, torch.Tensor]:
        """(K,) each loss term per candidate."""
        moved_transl, rotations = pose_matrices()
        joints, hand = posing(moved_transl, rotations)
        centre, normal, fingers, _ = palm_frame(joints, rig.wrist, rig.finger_bases)
        terms = {
            "palm": 0.3 * ((centre - targets["centre"]) ** 2).sum(-1) / 0.01**2,
            "palm_normal": 10.0 * (1.0 - (normal * targets["normal"]).sum(-1)),
            "palm_fingers": 2.0 * (1.0 - (fingers * targets["fingers"]).sum(-1)),
            "prior": 2.0 * (variables["free"] ** 2).sum((-1, -2)),
            "hinge_limits": 100.0 * (torch.relu(variables["hinge"] - 1.6) ** 2 + torch.relu(-0.1 - variables["hinge"]) ** 2).sum(-1),
        }
        body_points = joints[:, rig.body_joint_ids]
        feet_centre = feet_centre0 + variables["root_xy"]
        offset = body_points[..., :2].mean(-2) - feet_centre
        terms["balance"] = torch.relu(offset.norm(dim=-1) - 0.1) ** 2 / 0.01**2
        if any_table:
            # no table: an infinite distance, whose terms are exactly 0
            table_sd = table_distance(body_points)
            terms["table"] = (torch.relu(table_radius - table_sd) ** 2).sum(-1) / 0.01**2
            # the hand's term is zero for vertices 2 mm or more from the table: only the ones
            # low enough to be nearer are computed (with a 0.1 mm margin over float rounding)
            hand_table = table_distance(hand, below=0.0021)
            terms["hand_table"] = (torch.relu(0.002 - hand_table) ** 2).sum(-1) / 0.002**2
        terms["finger_overlap"] = losses_module.finger_overlap(joints, finger_chains) / 0.002**2
        query, fallback = bounded_query(hand, CONTACT_FINGERS, band)
        signed, measured = signed_distance_world(hand, 1, query, fallback)
        remember(hand, signed, measured)
        pads = torch.stack(
            [signed[:, rig.pad_vertex_ids[name]].min(-1).values for name in CONTACT_FINGERS], dim=-1
        )
        terms["contact"] = (torch.relu(pads) ** 2).sum(-1) / 0.002**2
        terms["penetration"] = (torch.relu(0.0005 - signed) ** 2).sum(-1) / 0.001**2
        return terms

    # only the most promising candidates of each request after the closing are refined: the
    # refinement is the expensive part, and it rarely reorders candidates that far apart
    with torch.no_grad():
        early = losses()
        early_scores = early["contact"] + early["penetration"] + early.get("table", 0.0)
    survivors, candidate_ids = [], []
    for (_, rows), size in zip(blocks(), counts):
        kept = torch.argsort(early_scores[rows])[: min(settings.refined_candidates, size)].sort().values
        candidate_ids.append(kept.tolist())
        survivors.append(kept + rows.start)
    survivors = torch.cat(survivors)
    counts = [len(ids) for ids in candidate_ids]
    count = len(survivors)
    initial, transl, moved_rest, feet_centre0 = initial[survivors], transl[survivors], moved_rest[survivors], feet_centre0[survivors]
    known.update(signed=known["signed"][survivors], at=known["at"][survivors])
    targets = {name: value[survivors] for name, value in targets.items()}
    variables = {name: value.detach()[survivors].clone().requires_grad_(True) for name, value in variables.items()}

    optimizer = torch.optim.Adam(
        [
            # a shoulder turn of 0.004 rad moves the hand 2-3 mm: the arm must take small steps
            {"params": [variables["free"]], "lr": settings.learning_rate * 0.1},
            {"params": [variables["root_xy"]], "lr": settings.learning_rate * 0.02},
            {"params": [variables["hinge"]], "lr": settings.learning_rate * 0.5},
        ]
    )
    histories = [[] for _ in problems]
    steps = 0
    for _ in range(settings.grasp_steps):
        optimizer.zero_grad()
        # the candidates' losses are independent: the gradient of their sum is each one's own
        per_candidate = sum(losses().values())
        per_candidate.sum().backward()
        optimizer.step()
        for history, (_, rows) in zip(histories, blocks()):
            history.append(float(per_candidate[rows].detach().sum()))
        steps += 1

    # 5. a last fine closing of each finger from where the refinement left it
    with torch.no_grad():
        moved_transl, rotations = pose_matrices()
        variables["hinge"] = close_fingers(
            rotations, moved_transl, variables["hinge"].detach(), torch.linspace(-0.15, 0.25, settings.curl_samples)
        )
        terms = losses()
        final_transl, final_rotations = pose_matrices()
        _, final_hands = posing(final_transl, final_rotations)
    all_scores = (terms["contact"] + terms["penetration"] + terms["palm"] + terms.get("table", 0.0)).tolist()
    # the whole mesh of every refined candidate against its furniture (the terms above see the
    # joints and the hand only): one deeper than SCENE_TOLERANCE_M is kept only if none is clear
    clearances = [float("inf")] * count
    if any_table:
        with torch.no_grad():
            mesh = rig.posing.shaped.forward(Pose.from_matrices(final_transl, final_rotations, body_count), vertices=True).vertices
            clearances = table_distance(mesh.contiguous()).amin(-1).tolist()
    for index, clearance in enumerate(clearances):
        all_scores[index] += 1e6 * max(0.0, -clearance - SCENE_TOLERANCE_M)
    hand_faces = np.asarray(body_model.hand_faces)
    results = []
    for (problem, rows), ids in zip(blocks(), candidate_ids):
        scores = all_scores[rows]
        # a thin wall (a mug's, a glass's) can pass between hand vertices unseen by the vertex
        # term: the voxel volume of the whole hand mesh catches it
        began = time.perf_counter()
        for index, hand in enumerate(final_hands[rows].numpy().astype(np.float64)):
            volume = measure.penetration_volume_voxel_cm3(problem.scene, hand, hand_faces)
            scores[index] += 1000.0 * max(0.0, volume - 0.5)
        problem.geometry_time += time.perf_counter() - began
        if not np.all(np.isfinite(scores)):
            raise FloatingPointError("the grasp optimisation produced NaN; please report the scene and seed")
        best_refined = int(np.argmin(scores))
        best = ids[best_refined]
        candidate_scores = [float("inf")] * len(problem.frames)
        for candidate, score in zip(ids, scores):
            candidate_scores[candidate] = score
        chosen = rows.start + best_refined
        with torch.no_grad():
            pose = Pose.from_matrices(final_transl[chosen], final_rotations[chosen], body_count)
            # the final numbers come from the body model's forward of the returned 6D pose (the
            # rig's ShapedBody: exactly body_model.forward(pose, shape), without redoing the shape)
            output = rig.posing.shaped.forward(pose)
        joints = output.joints.detach()
        hand_vertices = output.hand_vertices.detach()
        report = _measure(
            problem.scene, rig, body_model, joints, hand_vertices, targets["centre"][chosen], problem.frames, best,
            candidate_scores, steps, histories[len(results)], problem.geometry_time, clearances[chosen],
        )
        results.append(GraspTarget(pose=pose, joints=joints, hand_vertices=hand_vertices, frames=problem.frames, report=report))
    return results


def _rotation_about(axis: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotations by ``angle`` (...) about the unit ``axis`` (3,)."""
    return axis_angle_to_matrix(angle[..., None] * axis)


def _reach(rig: GraspRig, body_model, transl, yaw, targets, forward_rest, arm_length, free_arm=None, furniture_distance=None) -> torch.Tensor:
    """Closed-form reach: (K, slots, 3, 3) local rotations with the body turned by ``yaw`` (K,),
    the spine leaned forward as little as lets the shoulder reach the wrist target, the arm solved
    by two-bone IK (elbow towards a pole below and behind it) and the wrist turned so the palm
    frame matches ``targets`` exactly when the wrist target is reachable. The free arm hangs as
    upright, or swung clear of the furniture (``_free_arm_clear``) when ``furniture_distance``
    (points (K, n, 3) -> (K, n) signed distances) is given with the arm's vertex ids ``free_arm``."""
    count = transl.shape[0]
    shoulder, elbow, wrist = (int(j) for j in body_model.arm_chain)
    standing = rig.standing.rotation_matrices()
    turn = yaw_matrix(yaw)
    rotations = standing.expand(count, -1, -1, -1).clone()
    rotations[:, 0] = turn @ standing[0]
    lean_axis = torch.linalg.cross(torch.tensor([0.0, 0.0, 1.0]), forward_rest)
    lean_axis = lean_axis / lean_axis.norm()
    spine_slots = [rig.matrix_slot(j) for j in rig.spine_joints]

    def wrist_goal(joints, world, repeat=1):
        """Wrist target and world wrist rotation that put the palm frame on the target."""
        centre, normal, fingers, thumb = palm_frame(joints, rig.wrist, rig.finger_bases)
        current = torch.stack([normal, fingers, thumb], dim=-1)
        wanted = torch.stack([targets["normal"], targets["fingers"], targets["thumb"]], dim=-1)
        wanted = wanted.repeat_interleave(repeat, 0)
        turn_hand = wanted @ current.transpose(-1, -2)
        goal_rotation = turn_hand @ world[:, wrist]
        goal_position = targets["centre"].repeat_interleave(repeat, 0) - (turn_hand @ (centre - joints[:, wrist])[..., None])[..., 0]
        return goal_position, goal_rotation

    leans = torch.linspace(0.0, 1.1, 12)
    trial = rotations[:, None].repeat(1, len(leans), 1, 1, 1)
    for slot in spine_slots:
        trial[:, :, slot] = _rotation_about(lean_axis, leans / len(spine_slots))[None] @ trial[:, :, slot]
    with torch.no_grad():
        joints, world = rig.posing(transl.repeat_interleave(len(leans), 0), trial.flatten(0, 1), world_rotations=True)
        goal_position, _ = wrist_goal(joints, world, repeat=len(leans))
        reach = (joints[:, shoulder] - goal_position).norm(dim=-1).reshape(count, len(leans))
    fits = reach <= 0.92 * arm_length
    chosen = torch.where(fits.any(1), fits.float().argmax(1), reach.argmin(1))
    rotations = trial[torch.arange(count), chosen]

    with torch.no_grad():
        # the free arm keeps hanging as it did upright instead of swinging back with the lean
        from pykin_grasp.body.model import ROLES

        left_shoulder = ROLES.index("left_shoulder")
        _, upright_world = rig.posing(transl, trial[:, 0], world_rotations=True)
        _, leaned_world = rig.posing(transl, rotations, world_rotations=True)
        left_parent = body_model.parents[left_shoulder]
        rotations[:, rig.matrix_slot(left_shoulder)] = (
            leaned_world[:, left_parent].transpose(-1, -2) @ upright_world[:, left_shoulder]
        )
        if furniture_distance is not None:
            rotations = _free_arm_clear(rig, transl, rotations, yaw, forward_rest, left_shoulder, left_parent, free_arm, furniture_distance)
        joints, world = rig.posing(transl, rotations, world_rotations=True)
        goal_position, _ = wrist_goal(joints, world)
        down_back = torch.tensor([0.0, 0.0, -0.3]) - 0.15 * _turned(forward_rest, yaw)
        pole = joints[:, elbow] + down_back
        # the shared limb solve (two-bone IK, elbow towards the pole); it reads the rotations by
        # joint index, which the body's rotation slots are up to the wrist
        if any(rig.matrix_slot(j) != j for j in range(1, wrist + 1)):
            raise ValueError("the grasp reach needs a body whose rotation slots are its joint indices")
        solution = solve_limb(
            rotations.double().numpy(), (shoulder, elbow, wrist), goal_position.double().numpy(), pole.double().numpy(),
            world=world.double().numpy(), joints=joints.double().numpy(), parents=body_model.parents,
        )
        # its world turns composed here in float32, as the rest of the optimisation runs
        upper = torch.as_tensor(solution.root_delta, dtype=torch.float32)
        lower = torch.as_tensor(solution.mid_delta, dtype=torch.float32)
        shoulder_world = upper @ world[:, shoulder]
        elbow_world = lower @ world[:, elbow]
        rotations[:, shoulder] = world[:, body_model.parents[shoulder]].transpose(-1, -2) @ shoulder_world
        rotations[:, elbow] = shoulder_world.transpose(-1, -2) @ elbow_world
        # the palm frame measured after the arm moved, so the wrist turn is exact
        joints, world = rig.posing(transl, rotations, world_rotations=True)
        _, goal_rotation = wrist_goal(joints, world)
        rotations[:, wrist] = world[:, elbow].transpose(-1, -2) @ goal_rotation
    return rotations


# Ways for the free arm to keep out of the furniture, tried in order: (swing back about the body's
# right axis, swing out sideways about its forward axis), radians, applied to the hanging arm.
FREE_ARM_SWINGS = ((0.0, 0.0), (0.3, 0.0), (0.3, 0.2), (0.6, 0.15), (0.0, 0.35), (0.6, 0.35), (0.9, 0.3), (0.9, 0.5))


def _free_arm_clear(rig: GraspRig, transl, rotations, yaw, forward_rest, shoulder: int, parent: int, free_arm, furniture_distance):
    """``rotations`` (K, slots, 3, 3) with each candidate's free arm turned at its shoulder by the
    first of ``FREE_ARM_SWINGS`` whose arm vertices (``free_arm`` ids) are ``FREE_ARM_CLEARANCE``
    from the furniture (else the one farthest from it): a hanging hand beside a body that leans
    over a table top would sink into it."""
    count, options = rotations.shape[0], len(FREE_ARM_SWINGS)
    forward = _turned(forward_rest, yaw)  # (K, 3)
    right = torch.stack([forward[:, 1], -forward[:, 0], torch.zeros_like(forward[:, 0])], dim=-1)
    back, out = (torch.tensor(values, dtype=rotations.dtype) for values in zip(*FREE_ARM_SWINGS))
    # a turn by +angle about the right axis swings a hanging arm forward; about the forward axis,
    # +angle swings the left arm out to the left
    delta = _rotation_about_each(right[:, None], -back[None]) @ _rotation_about_each(forward[:, None], out[None])  # (K, O, 3, 3)
    _, world = rig.posing(transl, rotations, world_rotations=True)
    slot = rig.matrix_slot(shoulder)
    trial = rotations[:, None].repeat(1, options, 1, 1, 1)
    trial[:, :, slot] = world[:, None, parent].transpose(-1, -2) @ delta @ world[:, None, shoulder]
    pose = Pose.from_matrices(transl.repeat_interleave(options, 0), trial.flatten(0, 1), rig.body_count)
    arm = rig.posing.shaped.mesh_vertices(pose, free_arm).vertices.reshape(count, options, -1, 3)
    clearance = furniture_distance(arm.flatten(1, 2)).reshape(count, options, -1).amin(-1)
    clear = clearance >= FREE_ARM_CLEARANCE
    chosen = torch.where(clear.any(1), clear.float().argmax(1), clearance.argmax(1))
    # the first way (no swing) keeps the rotations as they were, bit for bit (a request's result
    # must not depend on whether others in its batch have furniture)
    swung = rotations.clone()
    rows = torch.nonzero(chosen > 0).flatten()
    swung[rows] = trial[rows, chosen[rows]]
    return swung


def _rotation_about_each(axes: torch.Tensor, angles: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotations about unit ``axes`` (..., 3) by ``angles`` (...), broadcast."""
    return axis_angle_to_matrix(axes * angles[..., None])


def _turned(vector: torch.Tensor, yaw: torch.Tensor) -> torch.Tensor:
    """(3,) vector turned about z by each of (K,) yaws -> (K, 3)."""
    return yaw_matrix(yaw) @ vector


def _in_heading_frame(vector_xy: np.ndarray, yaw: float) -> np.ndarray:
    """World xy vector -> (along the body's right, along its forward) for a body of heading ``yaw``."""
    forward = heading_vector(np.asarray(yaw, dtype=np.float64))
    right = np.array([forward[1], -forward[0]])
    return np.array([vector_xy @ right, vector_xy @ forward])


def _stance(scene: Scene, profile: np.ndarray, root_xy: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """Move each of the roots (K, 2) along ``heading`` (2,), the way the body faces, to where the
    standing ``profile`` (P, 3) (``_BodyParts.profile``) is ``STANCE_GAP`` of the kind from the
    furniture's solids: back where it is nearer, forward (at most ``STANCE_APPROACH_LIMIT``)
    where it is farther, the legs passing under a top that is open below."""
    if scene.table is None:
        return root_xy
    solids = scene.table.solid_array(scene.ground_z)
    gap = STANCE_GAP[scene.table.kind]
    turned = profile.copy()
    turned[:, :2] = profile[:, :2] @ yaw_matrix(np.asarray(heading_of(heading), dtype=np.float64))[:2, :2].T
    start = np.array(root_xy, dtype=np.float64)
    moved = np.zeros(len(start))  # along heading, m
    for _ in range(12):
        points = turned[None] + np.concatenate([start + moved[:, None] * heading, np.zeros((len(start), 1))], axis=-1)[:, None]
        distance = boxes_signed_distance(points, solids).min(axis=-1)
        # a signed distance changes no faster than the body moves: stepping by the excess never
        # overshoots into the furniture (it may stop short, and the next step goes on)
        change = np.clip(distance - gap, -0.5, 0.5)
        settled = np.abs(change) < 0.002
        proposed = np.minimum(moved + change, STANCE_APPROACH_LIMIT)
        if np.all(settled | (proposed == moved)):
            break
        moved = np.where(settled, moved, proposed)
    return start + moved[:, None] * heading


def _check_reach(scene: Scene, rig: GraspRig, shoulder: int, elbow: int, wrist: int) -> None:
    joints = rig.standing_joints
    arm = float((joints[shoulder] - joints[elbow]).norm() + (joints[elbow] - joints[wrist]).norm())
    low, high = scene.object_mesh().bounds[:, 2]
    top_reach = float(joints[shoulder, 2]) + arm
    knee_height = 0.3 * float(joints[:, 2].max())
    if low > top_reach:
        raise ValueError(
            f"object out of reach: its bottom is at {low:.2f} m, above the {top_reach:.2f} m a standing "
            "character reaches with a stretched arm"
        )
    if high < knee_height:
        raise ValueError(
            f"object out of reach: its top is at {high:.2f} m, below knee height ({knee_height:.2f} m); "
            "a standing grasp cannot reach it (crouching is not modelled)"
        )


def grasp_reached(fingers_in_contact: int, exact_cm3: float, table_clearance_m: float) -> bool:
    """The ``GraspReport.reached`` rule: >= 3 contact fingers within 5 mm, an exact penetration
    under 1.5 cm^3 and no vertex of the body's mesh more than ``SCENE_TOLERANCE_M`` inside the
    furniture (``table_clearance_m``, its smallest signed distance, m). An unknown (NaN) volume
    or clearance fails: a grasp that could not be measured is not known to be good."""
    return bool(fingers_in_contact >= 3 and exact_cm3 < 1.5 and table_clearance_m >= -SCENE_TOLERANCE_M)


def _measure(scene, rig, body_model, joints, hand_vertices, palm_target, frames, best, scores, steps, history, geometry_time, clearance) -> GraspReport:
    """The report of a chosen pose, whose full mesh is ``clearance`` m from the furniture (inf:
    none); its ``time_s`` is filled in by the caller."""
    hand_np = hand_vertices.numpy().astype(np.float64)
    began = time.perf_counter()
    contact = measure.contact_distances_mm(scene, hand_np, rig.pad_vertex_ids)
    signed = scene.obj.core_mesh.signed_distance(np.ascontiguousarray(measure.hand_in_object_frame(scene, hand_np)))
    hand_faces = np.asarray(body_model.hand_faces)
    voxel = measure.penetration_volume_voxel_cm3(scene, hand_np, hand_faces)
    exact = measure.penetration_volume_exact_cm3(scene, hand_np, hand_faces)
    geometry_time += time.perf_counter() - began
    in_contact = sum(contact[name] <= CONTACT_TOLERANCE_MM for name in CONTACT_FINGERS)
    feet_now = joints[rig.foot_joint_ids, 2]
    feet_standing = rig.standing_joints[rig.foot_joint_ids, 2]
    foot_error = float((feet_now - feet_standing).abs().max())
    centre, _, _, _ = palm_frame(joints, rig.wrist, rig.finger_bases)
    palm_error = float((centre - palm_target).norm())
    tail = history[-10:]
    converged = len(tail) >= 2 and abs(tail[0] - tail[-1]) <= 1e-3 * max(abs(tail[0]), 1e-9) * len(tail)
    return GraspReport(
        contact_mm=contact,
        fingers_in_contact=int(in_contact),
        penetration_voxel_cm3=voxel,
        penetration_exact_cm3=exact,
        max_penetration_mm=float(max(0.0, -signed.min()) * 1000.0),
        foot_height_error_m=foot_error,
        table_clearance_m=clearance,
        palm_error_m=palm_error,
        time_s=0.0,
        geometry_time_s=geometry_time,
        iterations=steps,
        converged=bool(converged),
        reached=grasp_reached(int(in_contact), exact, clearance),
        candidate=best,
        candidate_kind=frames.kinds[best],
        candidate_scores=[float(s) for s in scores],
    )
