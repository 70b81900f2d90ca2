"""p3: hand-object penetration removed (paper III.C, Figs. 3-4, eqs. 10-14).

1. The wrist path near the target is kept inside a cone: the wrists within 0.4 m of the target
   wrist O are corrected; if the largest angle AOB of the path (A its first corrected wrist)
   exceeds π/4, each wrist D is turned about O to D' with ∠AOD' = ∠AOD / ∠AOB · π/4 (eq. 10),
   and the shoulder-elbow-wrist chain follows by two-bone IK (``body.limb.solve_limb``, the hand
   keeping its world orientation).
2. 40 steps of gradient descent (Adam) on the rotations of the thumb, index, middle and ring
   joints (Fig. 3's joints 1-12) over the last L = 15 frames, on E1 (signed chamfer both ways
   between the object's points and the hand, tolerance δ, eq. 11: the paper's 4 mm in
   ``PAPER_SETTINGS``, 1 mm by default), E2 (each contact
   finger's distance to the object at the last frame, eq. 12), E3 (fingers at least 1.2 cm apart,
   eq. 13) and E4 (hand joints no slower than generated, eq. 14), weighted α1..α5 = 1, 1, 50,
   100, 10. The terms are ``grasp.losses``; distances and signs come from the compiled core.
3. A mean filter of size 3 over the changes of the joints that changed (ends kept): the
   changes, so that the generated motion's own finger timing is kept.

``refine_hands`` runs p3 of several motions at once: steps 1, 1b and 3 per motion, step 2 of all
of them as one optimisation (one forward of every motion's finger subtree, one backward, one
Adam over the stacked controls; the distance queries per motion's object), each motion getting
what ``refine_hand`` gives it alone up to float summation order (``generate_many`` uses it).

``backend="torch"`` runs the same refinement "as in the paper": brute-force chamfer terms with
``torch.cdist`` against the object's 4096 points, signs from the nearest point's normal (the
peer of the speed ratio in ``benchmarks/post.py``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from pykin_grasp import rotations
from pykin_grasp.body.limb import bend_poles, solve_limb, world_rotations
from pykin_grasp.body.model import ROLES, FrozenPose
from pykin_grasp.grasp import losses
from pykin_grasp.motion import Motion
from pykin_grasp.post._common import PARENTS, check_motion, filter_rows, joints_of, local_rotations, shaped_body, slot_columns

__all__ = ["PAPER_SETTINGS", "HandRefinementSettings", "HandRefinementReport", "refine_hand", "refine_hand_with_report", "refine_hands", "refine_hands_with_report", "cone_wrist_path"]

ARM_CHAIN = tuple(ROLES.index(f"right_{part}") for part in ("shoulder", "elbow", "wrist"))
FINGER_CHAINS = tuple(
    tuple(ROLES.index(f"right_{name}{s}") for s in (1, 2, 3)) + (ROLES.index(f"right_{name}_tip"),)
    for name in ("thumb", "index", "middle", "ring", "pinky")
)
CONTACT_FINGERS = 4  # thumb, index, middle, ring (the pinky is not asked to touch)
REFINED_JOINTS = tuple(j for chain in FINGER_CHAINS[:CONTACT_FINGERS] for j in chain[:3])
HAND_JOINTS = tuple(range(ROLES.index("right_index1"), len(ROLES)))


@dataclass(frozen=True)
class HandRefinementSettings:
    """The paper's parameters of p3 (section IV).

    reach_m: wrists this close to the target wrist are corrected (0.4 m).
    cone: the half-angle the wrist path is kept within (π/4).
    frames: L, the last frames optimised (15). steps: gradient steps (40).
    tolerance_m: δ of eq. 11: 1 mm here; the paper's 4 mm (:data:`PAPER_SETTINGS`) lets each
        finger sink that deep for free, which on our grasps leaves V1..V10 about twice as high
        (0.5-1 cm^3) as the 1 mm default. finger_gap_m: δ2 of eq. 13 (1.2 cm).
    weights: α1..α5 (1, 1, 50, 100, 10).
    learning_rate: Adam step on the finger rotations, radians.
    contact_vertices: per finger, how many of its vertices nearest the surface make its eq. 12
        term (``grasp.losses.finger_contact``: zero once they touch).
    palm_margin_m: before the fingers are refined, wherever the palm (the hand's vertices nearer
        the palm's bones than a finger's) is inside the object from where the wrist comes within
        ``reach_m`` of the target (at least the last L frames; the last frame is kept), the wrist is moved out along the surface normals until the palm is this far out, the arm
        following by two-bone IK (the hand keeping its orientation), eased in and out over
        ``palm_ease_frames``, up to ``palm_rounds`` times (the normals are those of the last
        round's hand); each kept only if it takes the hand less deep (the
        deepest hand vertex per frame, mean over the frames). None: not done (the
        paper moves only the fingers, which cannot lift a palm the approach sinks in).
    controls: the finger changes over the window are a smooth (raised-cosine) blend of this many
        control frames, the last at the last frame, from zero at the frame before the window:
        frame-by-frame changes would let Adam's steps make the fingers jitter (E4 only bounds
        them from below), and a change starting at once would jump.
    """

    reach_m: float = 0.4
    cone: float = math.pi / 4
    frames: int = 15
    steps: int = 40
    tolerance_m: float = 0.001
    finger_gap_m: float = 0.012
    weights: tuple[float, float, float, float, float] = (1.0, 1.0, 50.0, 100.0, 10.0)
    learning_rate: float = 0.01
    contact_vertices: int = 4
    controls: int = 4
    palm_margin_m: float | None = 0.002
    palm_ease_frames: int = 3
    palm_rounds: int = 3


@dataclass(frozen=True)
class HandRefinementReport:
    """What p3 did.

    wrist_frames: frames whose wrist was within reach of the target wrist.
    cone_angle_rad: the largest angle AOB of that wrist path before the correction.
    wrist_corrected: whether the path was turned into the cone (angle > π/4).
    wrist_refused: the turn was computed but not kept: it put the hand deeper into the object
        than the generated frames were (eq. 10 straightens the path towards OA, which can cut
        through an object the generated path curved around).
    wrist_depth_mm: (generated, turned) deepest hand vertex inside the object over those frames, mm.
    palm_cleared: the hand was carried out of the object on the way in (the palm passed through it
        near the target) and that was kept (it took the hand less deep, on average over the frames).
    palm_depth_mm: (before, after) per frame the deepest hand vertex inside, mean over those frames, mm.
    energies_before / energies_after: E1..E4 (weighted) at the first and the last step.
    steps: gradient steps taken. seconds: wall time of the stage.
    geometry_seconds: of which in the hand-object queries and their terms (E1, E2).
    """

    wrist_frames: int
    cone_angle_rad: float
    wrist_corrected: bool
    wrist_refused: bool = False
    wrist_depth_mm: tuple[float, float] = (0.0, 0.0)
    palm_cleared: bool = False
    palm_depth_mm: tuple[float, float] = (0.0, 0.0)
    energies_before: dict[str, float] = field(default_factory=dict)
    energies_after: dict[str, float] = field(default_factory=dict)
    steps: int = 0
    seconds: float = 0.0
    geometry_seconds: float = 0.0


PAPER_SETTINGS = HandRefinementSettings(tolerance_m=0.004)


def cone_wrist_path(wrists: np.ndarray, target: np.ndarray, cone: float = math.pi / 4) -> tuple[np.ndarray, float]:
    """Eq. 10: a wrist path (N, 3) turned about the target wrist O (3,) into the cone of
    half-angle ``cone`` around its first wrist A's direction; the path as it is if its largest
    angle AOB is within the cone.

    Returns (the new path (N, 3), the largest angle before, radians). Each wrist D keeps its
    distance to O and turns in the plane of A, O, D to ∠AOD' = ∠AOD / ∠AOB · cone.
    """
    offsets = wrists - target
    first = offsets[0] / max(np.linalg.norm(offsets[0]), 1e-12)
    length = np.linalg.norm(offsets, axis=-1)
    cosine = np.clip((offsets @ first) / np.maximum(length, 1e-12), -1.0, 1.0)
    angles = np.where(length > 1e-9, np.arccos(cosine), 0.0)
    largest = float(angles.max())
    if largest <= cone:
        return wrists.copy(), largest
    side = offsets - (offsets @ first)[:, None] * first
    side_length = np.linalg.norm(side, axis=-1, keepdims=True)
    side = np.where(side_length > 1e-12, side / np.maximum(side_length, 1e-300), 0.0)
    new_angles = angles / largest * cone
    turned = length[:, None] * (np.cos(new_angles)[:, None] * first + np.sin(new_angles)[:, None] * side)
    return np.where(length[:, None] > 1e-9, target + turned, wrists), largest


def _arm_to(local: np.ndarray, joints: np.ndarray, wrists: np.ndarray):
    """The shoulder-elbow-wrist chain of frames (local (N, R, 3, 3), joints (N, J, 3)) solved by
    two-bone IK onto ``wrists`` (N, 3), the hand keeping its world orientation."""
    shoulder, elbow, wrist = ARM_CHAIN
    world = world_rotations(local, PARENTS)
    # keep the elbow's bend plane; a stretched arm has none and bends its elbow back and down,
    # as the procedural data's arms do
    forward = np.zeros((len(local), 3))
    forward[:, :2] = rotations.heading_vector(rotations.yaw_of_matrix(local[:, 0]))
    elbow_out = -forward - np.array([0.0, 0.0, 0.5])
    elbow_out /= np.linalg.norm(elbow_out, axis=-1, keepdims=True)
    pole = bend_poles(joints[:, shoulder], joints[:, elbow], joints[:, wrist], elbow_out, 0.3)
    return solve_limb(local, ARM_CHAIN, wrists, pole, world=world, joints=joints, parents=PARENTS, end_rotation="world")


def _palm_pushes(hand: torch.Tensor, palm: torch.Tensor, obj, margin: float, rounds: int = 16) -> np.ndarray:
    """(N, 3) per frame a translation taking every palm vertex (``hand`` (N, Vh, 3), ``palm``
    their indices) at least ``margin`` out of the object, linearised at the vertices: each
    vertex v of signed distance s and outward normal n (the distance's gradient) asks n . d >=
    margin - s; d is found by projecting onto the most violated of these half-spaces in turn
    (zero where none is violated)."""
    with torch.enable_grad():
        points = hand[:, palm].detach().float().requires_grad_(True)
        signed = obj.signed_distance(points, near=margin + 1e-9)  # farther out: no push asked
        (normals,) = torch.autograd.grad(signed.sum(), points)
    normals = torch.nn.functional.normalize(normals, dim=-1).double().numpy()
    need = margin - signed.detach().double().numpy()
    push = np.zeros((len(hand), 3))
    rows = np.arange(len(hand))
    for _ in range(rounds):
        violation = need - np.einsum("npd,nd->np", normals, push)
        worst = violation.argmax(axis=1)
        amount = violation[rows, worst]
        active = amount > 1e-6
        if not active.any():
            break
        push[active] += amount[active, None] * normals[rows, worst][active]
    return push


def _spread_pushes(push: np.ndarray, reach: int) -> np.ndarray:
    """(N, 3) pushes spread in time so that the hand eases out of and back onto its path: each
    frame takes the largest of its neighbours' pushes within ``reach`` frames, scaled down
    linearly with the distance (1 at the frame itself), then a mean filter of size 3."""
    N = len(push)
    size = np.linalg.norm(push, axis=-1)
    offsets = np.arange(-reach, reach + 1)
    frames = np.clip(np.arange(N)[:, None] + offsets, 0, N - 1)
    weights = 1.0 - np.abs(offsets) / (reach + 1.0)
    pick = np.argmax(size[frames] * weights, axis=1)
    spread = push[frames[np.arange(N), pick]] * weights[pick][:, None]
    smooth = spread.copy()
    smooth[1:-1] = (spread[:-2] + spread[1:-1] + spread[2:]) / 3.0
    return smooth


def _posed_hand(shaped, transl: torch.Tensor, local: np.ndarray):
    """The BodyOutput (joints, right-hand vertices) of frames given by local rotations (N, R, 3, 3)."""
    dtype = shaped.model.dtype
    with torch.no_grad():
        return shaped.forward_matrices(transl.to(dtype), torch.as_tensor(local, dtype=dtype))


def _frame_depths_mm(hand: torch.Tensor, obj) -> np.ndarray:
    """(N,) per frame of hand vertices (N, Vh, 3) the deepest one inside the object, mm."""
    with torch.no_grad():
        # only vertices inside the bounding box can be inside: the others skip the query
        return (1000.0 * (-obj.signed_distance(hand.float(), near=1e-9)).clamp(min=0.0)).amax(-1).double().numpy()


def _hand_depth_mm(shaped, transl: torch.Tensor, local: np.ndarray, obj) -> float:
    """The deepest right-hand vertex inside the object over frames (local rotations (N, R, 3, 3)), mm."""
    return float(_frame_depths_mm(_posed_hand(shaped, transl, local).hand_vertices, obj).max())


def _window_basis(frames: int, controls: int) -> torch.Tensor:
    """(frames, controls) weights of the control changes at each window frame: raised-cosine
    steps between knots spread from the frame before the window (weight 0) to the last frame."""
    knots = np.linspace(-1.0, frames - 1.0, controls + 1)
    t = np.arange(frames, dtype=np.float64)
    basis = np.zeros((frames, controls))
    for k in range(controls):
        left, centre = knots[k], knots[k + 1]
        right = knots[k + 2] if k + 2 <= controls else None
        rise = np.clip((t - left) / (centre - left), 0.0, 1.0)
        weight = 0.5 - 0.5 * np.cos(np.pi * rise)
        if right is not None:
            fall = np.clip((t - centre) / (right - centre), 0.0, 1.0)
            weight = np.where(t > centre, 0.5 + 0.5 * np.cos(np.pi * fall), weight)
        basis[:, k] = weight
    return torch.from_numpy(basis)


def _rodrigues(w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(..., 3) axis-angle (float64) -> rotations (..., 3, 3) = exp(K(w)) by Rodrigues' formula
    cos θ I + sin θ/θ K + (1 - cos θ)/θ² w wᵀ, and the coefficients (1 - cos θ)/θ², (θ - sin θ)/θ³
    of the exponential's Jacobian; each coefficient by its series below θ = 1e-3, where the
    quotients lose precision."""
    squared = (w * w).sum(-1)
    small = squared < 1e-6
    theta = np.sqrt(np.where(small, 1.0, squared))
    a = np.where(small, 1.0 - squared / 6.0, np.sin(theta) / theta)
    b = np.where(small, 0.5 - squared / 24.0, (1.0 - np.cos(theta)) / np.where(small, 1.0, squared))
    c = np.where(small, 1.0 / 6.0 - squared / 120.0, (theta - np.sin(theta)) / (np.where(small, 1.0, squared) * theta))
    K = np.zeros(w.shape + (3,))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -w[..., 2], w[..., 1], -w[..., 0]
    K[..., 1, 0], K[..., 2, 0], K[..., 2, 1] = w[..., 2], -w[..., 1], w[..., 0]
    rotation = (1.0 - b * squared)[..., None, None] * np.eye(3) + a[..., None, None] * K + b[..., None, None] * (w[..., :, None] * w[..., None, :])
    return rotation, b, c


class _Turned(torch.autograd.Function):
    """base @ exp(K(w)): rotations (..., 3, 3) turned by axis-angles w (..., 3) (``base``
    fixed), in numpy, as one graph node. Backward: a change dw turns the result by
    exp(K(J dw)) on the right, J = I - b K + c K² the exponential's Jacobian, so
    dE/dw = Jᵀ axial(Rᵀ dE/dR) = a + b w × a + c w × (w × a), a = axial(Rᵀ dE/dR)."""

    @staticmethod
    def forward(ctx, w, base):
        w64 = w.detach().numpy().astype(np.float64)
        turn, b, c = _rodrigues(w64)
        turned = base.detach().numpy().astype(np.float64) @ turn
        ctx.saved = (w64, turned, b, c)
        return torch.from_numpy(turned).to(w.dtype)

    @staticmethod
    def backward(ctx, grad):
        w, turned, b, c = ctx.saved
        X = np.swapaxes(turned, -1, -2) @ grad.numpy().astype(np.float64)
        a = np.stack([X[..., 2, 1] - X[..., 1, 2], X[..., 0, 2] - X[..., 2, 0], X[..., 1, 0] - X[..., 0, 1]], axis=-1)
        wa = np.cross(w, a)
        return torch.from_numpy(a + b[..., None] * wa + c[..., None] * np.cross(w, wa)).to(grad.dtype), None


class _TorchObject:
    """The paper's brute-force terms: nearest of the object's points by ``torch.cdist``, the
    sign from that point's outward normal (the peer of the compiled queries)."""

    def __init__(self, grasp_object, pose):
        pose = np.asarray(pose, dtype=np.float64)
        rotation = torch.tensor(pose[:3, :3], dtype=torch.float32)
        self.points = torch.as_tensor(np.asarray(grasp_object.points, np.float32)) @ rotation.T + torch.tensor(pose[:3, 3], dtype=torch.float32)
        self.normals = torch.as_tensor(np.asarray(grasp_object.normals, np.float32)) @ rotation.T

    def signed_distance(self, points: torch.Tensor) -> torch.Tensor:
        flat = points.reshape(-1, 3)
        distance = torch.cdist(flat, self.points)
        nearest = distance.argmin(-1)
        offset = flat - self.points[nearest]
        sign = torch.sign((offset * self.normals[nearest]).sum(-1)).detach()
        return (sign * offset.norm(dim=-1)).reshape(points.shape[:-1])

    def object_in_hand(self, hand_vertices: torch.Tensor, hand_faces: torch.Tensor, tolerance: float) -> torch.Tensor:
        # each object point's nearest vertex (brute force) decides its sign by its normal
        normals = losses.vertex_normals(hand_vertices.detach(), hand_faces)
        totals = []
        for frame in range(len(hand_vertices)):
            distance = torch.cdist(self.points, hand_vertices[frame])
            nearest = distance.argmin(-1)
            offset = self.points - hand_vertices[frame, nearest]
            inside = (offset * normals[frame, nearest]).sum(-1) < 0
            totals.append(losses.tolerant_penetration(-offset.norm(dim=-1)[inside], tolerance).sum())
        return torch.stack(totals)


@dataclass
class _MotionState:
    """One motion inside p3: what steps 1 and 1b left and what step 2 and 3 need."""

    motion: Motion
    shaped: object
    obj: object
    peer: object
    local: np.ndarray  # (T, R, 3, 3) local rotations, changed in place by the steps
    generated: np.ndarray  # (T, R, 3, 3) the motion's own
    joints: np.ndarray  # (T, J, 3)
    changed: set
    wrist_frames: int
    cone_angle: float
    corrected: bool
    refused: bool
    depths: tuple
    cleared: bool
    palm_depths: tuple
    seconds: float  # wall time of this motion's own steps (1, 1b, 3)
    geometry_seconds: float = 0.0
    first_terms: dict | None = None
    last_terms: dict | None = None


def _check_settings(settings, backend):
    if not isinstance(settings, HandRefinementSettings):
        raise TypeError(f"settings must be a HandRefinementSettings, got {type(settings).__name__}")
    if backend not in ("core", "torch"):
        raise ValueError(f"backend must be 'core' (compiled queries) or 'torch' (the paper's brute force), got {backend!r}")


def _wrist_and_palm(motion: Motion, grasp_object, settings: HandRefinementSettings, body, backend: str) -> _MotionState:
    """The checks and steps 1 and 1b of one motion (numpy and two-bone IK, per motion)."""
    started = time.perf_counter()
    check_motion(motion, "refine_hand")
    L = settings.frames
    if motion.length < L + 1:
        raise ValueError(f"refine_hand optimises the last L = {L} frames and needs a motion of at least {L + 1}, got {motion.length}")
    if motion.object is None:
        raise ValueError("refine_hand needs the motion's object placement (motion.object, an ObjectRef with its pose)")
    if grasp_object is None:
        grasp_object = motion.object.load()
    if not hasattr(grasp_object, "core_mesh") or not hasattr(grasp_object, "points"):
        raise TypeError(f"grasp_object must be an objects.GraspObject, got {type(grasp_object).__name__}")
    obj = losses.ObjectInWorld.of(grasp_object, motion.object.pose)  # refuses a non-watertight mesh
    peer = _TorchObject(grasp_object, motion.object.pose) if backend == "torch" else None
    shaped = shaped_body(motion, body)
    T = motion.length

    # 1. the wrist path into the cone (eq. 10), the arm following by two-bone IK
    local = local_rotations(motion.X)
    generated = local.copy()
    joints = motion.joints.double().numpy()
    shoulder, elbow, wrist = ARM_CHAIN
    target_wrist = joints_of(shaped, motion.target_X[None])[0, wrist].double().numpy()
    near = np.linalg.norm(joints[:, wrist] - target_wrist, axis=-1) < settings.reach_m
    changed = set()
    wrist_frames, cone_angle, corrected, refused, depths = 0, 0.0, False, False, (0.0, 0.0)
    if near[-1]:
        first = T - int(np.argmin(near[::-1])) if not near.all() else 0
        frames = np.arange(first, T)
        wrist_frames = len(frames)
        path, cone_angle = cone_wrist_path(joints[frames, wrist], target_wrist, settings.cone)
        if cone_angle > settings.cone:
            solution = _arm_to(local[frames], joints[frames], path)
            transl = motion.X[frames, :3]
            depths = (_hand_depth_mm(shaped, transl, local[frames], obj), _hand_depth_mm(shaped, transl, solution.local, obj))
            if depths[1] > depths[0] + 1000 * settings.tolerance_m:
                refused = True
            else:
                local[frames] = solution.local
                joints[frames] = solution.moved_joints(joints[frames], PARENTS)
                changed |= set(ARM_CHAIN)
                corrected = True

    # 1b. the hand carried out of the object where its palm passes through it on the way in:
    # the fingers (step 2) cannot lift a palm that the approach sinks into the object
    cleared, palm_depths = False, (0.0, 0.0)
    if settings.palm_margin_m is not None:
        # from where the wrist comes near the target (at least the last L frames); the last
        # frame is the target pose: kept
        first = min(T - L, T - int(np.argmin(near[::-1])) if not near.all() else 0)
        frames = np.arange(first, T - 1)
        transl = motion.X[frames, :3].to(shaped.model.dtype)
        posed = _posed_hand(shaped, transl, local[frames])
        groups = losses.finger_vertex_groups(posed.hand_vertices[-1].float(), posed.joints[-1].float(), FINGER_CHAINS, wrist)
        palm = torch.nonzero(groups < 0).flatten()
        depth = float(_frame_depths_mm(posed.hand_vertices, obj).mean())
        palm_depths = (depth, depth)
        for _ in range(settings.palm_rounds):
            pushes = _palm_pushes(posed.hand_vertices, palm, obj, settings.palm_margin_m)
            if np.abs(pushes).max() == 0.0:
                break
            pushes = _spread_pushes(np.concatenate([pushes, np.zeros((1, 3))]), settings.palm_ease_frames)[:-1]
            solution = _arm_to(local[frames], joints[frames], joints[frames, wrist] + pushes)
            moved = _posed_hand(shaped, transl, solution.local)
            depth = float(_frame_depths_mm(moved.hand_vertices, obj).mean())
            if depth >= palm_depths[1]:
                break
            local[frames] = solution.local
            joints[frames] = solution.moved_joints(joints[frames], PARENTS)
            changed |= set(ARM_CHAIN)
            cleared, palm_depths, posed = True, (palm_depths[0], depth), moved
            wrist_frames = max(wrist_frames, len(frames) + 1)
    return _MotionState(
        motion=motion, shaped=shaped, obj=obj, peer=peer, local=local, generated=generated, joints=joints, changed=changed,
        wrist_frames=wrist_frames, cone_angle=cone_angle, corrected=corrected, refused=refused, depths=depths,
        cleared=cleared, palm_depths=palm_depths, seconds=time.perf_counter() - started,
    )


def _refine_fingers(states: list[_MotionState], settings: HandRefinementSettings) -> None:
    """Step 2 of several motions as one optimisation: their finger controls stacked in one tensor
    under one Adam, the loss the sum of the motions' energies (Adam is element-wise, so each
    motion takes the steps it takes alone, up to float summation order); the finger subtrees of
    all motions posed by one ``forward_frozen`` (``FrozenPose.stack``), the distance queries per
    motion's object. Writes each state's refined rotations, energies and geometry time."""
    L, B = settings.frames, len(states)
    wrist = ARM_CHAIN[2]
    model = states[0].shaped.model
    dtype = model.dtype
    slots = torch.tensor(REFINED_JOINTS)
    a1, a2, a3, a4, a5 = settings.weights
    basis = _window_basis(L, settings.controls).to(dtype)
    torch_faces = model.hand_faces
    hand_joints = list(HAND_JOINTS)
    frozen_pose = not model.has_pose_correctives
    bases, transls, parts, contact_ids, references, queries = [], [], [], [], [], []
    for state in states:
        T = state.motion.length
        base = torch.as_tensor(state.local[T - L :], dtype=dtype)
        transl = state.motion.X[T - L :, :3].to(dtype)
        # only the refined fingers' subtree is re-posed at each step (the rest of the body is fixed)
        frozen = state.shaped.freeze(transl, base, REFINED_JOINTS) if frozen_pose else None
        with torch.no_grad():
            start = frozen.base if frozen is not None else state.shaped.forward_matrices(transl, base)
        finger_ids = losses.finger_vertex_groups(start.hand_vertices[-1].float(), start.joints[-1].float(), FINGER_CHAINS, wrist)
        ids = [torch.nonzero(finger_ids == g).flatten() for g in range(CONTACT_FINGERS)]
        before = torch.as_tensor(state.joints[T - L - 1, hand_joints], dtype=torch.float32)
        bases.append(base)
        transls.append(transl)
        parts.append((state.shaped, frozen))
        contact_ids.append(ids)
        references.append(torch.cat([before[None], start.joints[:, hand_joints].float()]))
        queries.append(None if state.peer is not None else losses.HandObjectQueries(state.obj, torch_faces, settings.tolerance_m))
    base = torch.cat(bases)  # (B L, R, 3, 3)
    reference_all = torch.stack(references)  # (B, L + 1, Jh, 3)
    base_slots = base[:, slots]
    frozen = None
    if frozen_pose:
        frozen = parts[0][1] if B == 1 else FrozenPose.stack(parts)
    controls = torch.zeros(B, settings.controls, len(REFINED_JOINTS), 3, dtype=dtype, requires_grad=True)
    optimizer = torch.optim.Adam([controls], lr=settings.learning_rate)

    def turns() -> torch.Tensor:  # (B L, k, 3) the window's finger turns of every motion
        return torch.einsum("lk,bkjd->bljd", basis, controls).reshape(B * L, len(REFINED_JOINTS), 3)

    def energies() -> list[dict[str, torch.Tensor]]:
        turned = _Turned.apply(turns(), base_slots)
        if frozen is not None:
            out = states[0].shaped.forward_frozen(frozen, turned)
            joints_all, hand_all = out.joints, out.hand_vertices
        else:  # a backend whose hand changes with every rotation (SMPL-X's pose correctives)
            outs = [
                state.shaped.forward_matrices(transls[b], bases[b].index_copy(1, slots, turned[b * L : (b + 1) * L]))
                for b, state in enumerate(states)
            ]
            joints_all, hand_all = torch.cat([o.joints for o in outs]), torch.cat([o.hand_vertices for o in outs])
        hand_all, joints_all = hand_all.float(), joints_all.float()
        if states[0].peer is None:  # eqs. 13-14 of every motion and their gradients in numpy, one graph node
            fingers = losses.finger_energies(joints_all.unflatten(0, (B, L)), FINGER_CHAINS, settings.finger_gap_m, hand_joints, reference_all)
        else:  # the peer: torch's ops
            separation = losses.finger_separation(joints_all, FINGER_CHAINS, settings.finger_gap_m).reshape(B, L).sum(1)
            speed = [
                losses.joint_speed_floor(torch.cat([references[b][:1], joints_all[b * L : (b + 1) * L, hand_joints]]), references[b])
                for b in range(B)
            ]
            fingers = torch.stack([separation, torch.stack(speed)], dim=1)
        began = time.perf_counter()
        if states[0].peer is None:  # every motion's terms and their gradients in numpy, one graph node
            hand_object = losses.stacked_energies(queries, hand_all, contact_ids, settings.contact_vertices)
            share = (time.perf_counter() - began) / B
            for state in states:
                state.geometry_seconds += share
        else:
            per_motion = []
            for b, state in enumerate(states):
                hand = hand_all[b * L : (b + 1) * L]
                signed = state.peer.signed_distance(hand)
                per_motion.append(torch.stack([
                    state.peer.object_in_hand(hand, torch_faces, settings.tolerance_m).sum(),
                    losses.tolerant_penetration(signed, settings.tolerance_m).sum(),
                    losses.finger_contact(signed[-1], contact_ids[b], settings.contact_vertices).sum(),
                ]))
                state.geometry_seconds += time.perf_counter() - began
                began = time.perf_counter()
            hand_object = torch.stack(per_motion)
        return [
            {
                "E1": a1 * hand_object[b, 0] + a2 * hand_object[b, 1],
                "E2": a3 * hand_object[b, 2],
                "E3": a4 * fingers[b, 0],
                "E4": a5 * fingers[b, 1],
            }
            for b in range(B)
        ]

    with torch.enable_grad():  # also when called under no_grad (e.g. by the evaluation harness)
        for step in range(settings.steps):
            optimizer.zero_grad()
            terms = energies()
            if step == 0:
                for state, own in zip(states, terms):
                    state.first_terms = {k: float(v.detach()) for k, v in own.items()}
            sum(sum(own.values()) for own in terms).backward()
            optimizer.step()
    with torch.no_grad():
        for state, own in zip(states, energies()):
            state.last_terms = {k: float(v) for k, v in own.items()}
        refined = _Turned.apply(turns(), base_slots).double().numpy()
    for b, state in enumerate(states):
        T = state.motion.length
        state.local[T - L :, list(REFINED_JOINTS)] = refined[b * L : (b + 1) * L]
        state.changed |= set(REFINED_JOINTS)


def _finish(state: _MotionState, settings: HandRefinementSettings, backend: str, shared_seconds: float) -> tuple[Motion, HandRefinementReport]:
    """Step 3 and the report of one motion; ``shared_seconds`` its share of step 2's time."""
    started = time.perf_counter()
    motion, shaped, local, generated = state.motion, state.shaped, state.local, state.generated
    T, L = motion.length, settings.frames
    # 3. a mean filter of size 3 over the fingers' changes, from the window's first frame on:
    # filtering the rotations themselves would also pull the generated motion's own finger
    # closing a frame early (onto a hand not yet at the grasp, into the object). The arm is left
    # as the IK put it: its path is eq. 10's smooth turn of the generated one, and filtering the
    # three arm rotations apart moved the wrist off that path into the object (0 -> 11 mm deep
    # on a bottle grasp of the demo's data).
    span = slice(T - L - 1, T)
    fingers = sorted(REFINED_JOINTS)
    change = local[span, fingers] @ np.swapaxes(generated[span, fingers], -1, -2)
    local[span, fingers] = filter_rows(change, 3, rotation=True) @ generated[span, fingers]
    columns = sorted(state.changed)
    span = slice(min(T - L - 1, T - state.wrist_frames) if state.corrected or state.cleared else T - L - 1, T)
    new_X = motion.X.clone()
    six_d = torch.from_numpy(rotations.matrix_to_rotation_6d(local[:, columns])).float()
    for k, joint in enumerate(columns):
        new_X[span, slot_columns(joint)] = six_d[span, k]
    new_joints = joints_of(shaped, new_X)
    seconds = state.seconds + shared_seconds + time.perf_counter() - started
    report = HandRefinementReport(
        wrist_frames=state.wrist_frames,
        cone_angle_rad=state.cone_angle,
        wrist_corrected=state.corrected,
        wrist_refused=state.refused,
        wrist_depth_mm=state.depths,
        palm_cleared=state.cleared,
        palm_depth_mm=state.palm_depths,
        energies_before=state.first_terms or {},
        energies_after=state.last_terms,
        steps=settings.steps,
        seconds=seconds,
        geometry_seconds=state.geometry_seconds,
    )
    stage = "p3" if backend == "core" else "p3-torch"
    return motion.replace(X=new_X, joints=new_joints).with_timing(stage, seconds), report

def refine_hand_with_report(
    motion: Motion,
    grasp_object=None,
    settings: HandRefinementSettings = HandRefinementSettings(),
    *,
    body=None,
    backend: str = "core",
) -> tuple[Motion, HandRefinementReport]:
    """:func:`refine_hand` and its :class:`HandRefinementReport`."""
    return refine_hands_with_report([motion], [grasp_object], settings, bodies=[body], backend=backend)[0]


def refine_hands_with_report(
    motions,
    grasp_objects=None,
    settings: HandRefinementSettings = HandRefinementSettings(),
    *,
    bodies=None,
    backend: str = "core",
) -> list[tuple[Motion, HandRefinementReport]]:
    """:func:`refine_hands` and each motion's :class:`HandRefinementReport` (its ``seconds`` its
    own steps 1, 1b and 3 plus its share of the batched step 2, ``geometry_seconds`` its share
    of the hand-object queries: the compiled backend answers all motions' in one call per step)."""
    if isinstance(motions, Motion) or not isinstance(motions, (list, tuple)):
        raise TypeError(f"motions must be a list of Motions, got {type(motions).__name__}")
    if len(motions) == 0:
        raise ValueError("motions must hold at least one Motion")
    _check_settings(settings, backend)
    B = len(motions)

    def per_motion(value, name):
        if value is None:
            return [None] * B
        if isinstance(value, (list, tuple)):
            if len(value) != B:
                raise ValueError(f"{name} must hold one entry per motion ({B}), got {len(value)}")
            return list(value)
        return [value] * B

    grasp_objects = per_motion(grasp_objects, "grasp_objects")
    bodies = per_motion(bodies, "bodies")
    states = [_wrist_and_palm(m, o, settings, b, backend) for m, o, b in zip(motions, grasp_objects, bodies)]
    models = {id(state.shaped.model) for state in states}
    started = time.perf_counter()
    if len(models) == 1:
        _refine_fingers(states, settings)
    else:  # different body models cannot share one forward
        for state in states:
            _refine_fingers([state], settings)
    shared = (time.perf_counter() - started) / B
    return [_finish(state, settings, backend, shared) for state in states]


def refine_hands(
    motions,
    grasp_objects=None,
    settings: HandRefinementSettings = HandRefinementSettings(),
    *,
    bodies=None,
    backend: str = "core",
) -> list[Motion]:
    """p3 of several motions at once: :func:`refine_hand` of each, the 40 finger steps of all of
    them run as one batched optimisation (one forward, one backward, one Adam per step; the
    distance queries per motion's object). Each result equals ``refine_hand`` of its motion
    within float tolerance.

    Args:
        motions: a list of Motions (as :func:`refine_hand`'s), any characters and objects.
        grasp_objects: None (each ``motion.object.load()``), one GraspObject for all, or a list
            of one per motion (None entries loaded).
        settings: as refine_hand's, shared by all.
        bodies: None, one ``BodyModel`` / ``ShapedBody`` for all (a ShapedBody only if all share
            its shape), or a list of one per motion.
        backend: "core" or "torch", as refine_hand's.
    Returns:
        the refined Motions, in order, each with its "p3" timing (its share of the batch).
    Raises:
        as refine_hand, for the first motion at fault; ValueError: lists of the wrong length.
    """
    return [m for m, _ in refine_hands_with_report(motions, grasp_objects, settings, bodies=bodies, backend=backend)]


def refine_hand(
    motion: Motion,
    grasp_object=None,
    settings: HandRefinementSettings = HandRefinementSettings(),
    *,
    body=None,
    backend: str = "core",
) -> Motion:
    """p3: the hand taken out of the object at the end of a motion (paper III.C).

    Args:
        motion: any Motion with ``object`` (its placement) and at least L + 1 frames.
        grasp_object: the ``objects.GraspObject`` (its own frame), else ``motion.object.load()``;
            it must be watertight.
        settings: the paper's parameters (:class:`HandRefinementSettings`).
        body: the ``BodyModel`` / ``ShapedBody`` of the character, else loaded from ``motion.body``.
        backend: "core" (compiled distances and signs) or "torch" (the paper's brute force).
    Returns:
        the Motion with the right arm (where the wrist path was turned) and the thumb, index,
        middle and ring rotations changed; its timings holding "p3" ("p3-torch").
    Raises:
        ValueError: a motion shorter than L + 1, no object placement, a non-watertight object,
            an unknown backend; TypeError: not a Motion / GraspObject.
    """
    return refine_hand_with_report(motion, grasp_object, settings, body=body, backend=backend)[0]
