"""Hand-object loss terms, shared by the target-pose optimisation (``grasp.target``) and the hand
refinement of a motion (``post.hand``, paper III.C eqs. 11-14). Pure functions over tensors;
distances and signs come from the compiled core (``geometry.signed_distance_torch``,
``geometry.nearest_neighbors``, ``geometry.Mesh.contains``), never from brute force.

Signed distances are negative inside a solid (penetration depth = -sdf).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

__all__ = [
    "to_frame",
    "box_outside",
    "row_norm",
    "ObjectInWorld",
    "tolerant_penetration",
    "hand_in_object",
    "object_in_hand",
    "HandObjectQueries",
    "HandObjectDistances",
    "HandObjectEnergies",
    "stacked_energies",
    "vertex_normals",
    "finger_contact",
    "finger_bone_points",
    "finger_separation",
    "finger_overlap",
    "joint_speed_floor",
    "finger_energies",
    "finger_vertex_groups",
]


# Per-point geometry of (..., n, 3) tensors written coordinate by coordinate: on the CPU, torch's
# ops that broadcast a (..., 1, 3) operand over them or reduce their last axis of 3 run their
# inner loop over the 3 coordinates, 4-12x slower than the same ops over (..., n) rows (64 x
# 1555 hand vertices: a broadcast subtraction 1.0 ms against 0.08, `norm(dim=-1)` 1.2 against 0.3).


def to_frame(points: torch.Tensor, rotation: torch.Tensor, translation: torch.Tensor) -> torch.Tensor:
    """(points - translation) @ rotation for points (..., 3), rotation (..., 3, 3) and
    translation (..., 3) whose leading dims broadcast against the points' (a (K, 1, 3, 3)
    rotation for (K, n, 3) points), coordinate by coordinate."""
    d = [points[..., k] - translation[..., k] for k in range(3)]
    return torch.stack([d[0] * rotation[..., 0, j] + d[1] * rotation[..., 1, j] + d[2] * rotation[..., 2, j] for j in range(3)], dim=-1)


def box_outside(local: torch.Tensor, low: torch.Tensor, high: torch.Tensor) -> torch.Tensor:
    """(...) distances of points (..., 3) to the boxes low..high ((..., 3), broadcast as in
    :func:`to_frame`), 0 inside; the gradient is 0 where the distance is (as ``norm``'s)."""
    total = 0.0
    for k in range(3):
        x = local[..., k]
        gap = torch.relu(low[..., k] - x) + torch.relu(x - high[..., k])
        total = total + gap * gap
    return _root(total)


def row_norm(vectors: torch.Tensor) -> torch.Tensor:
    """(...) lengths of vectors (..., 3) (``vectors.norm(dim=-1)``, coordinate by coordinate)."""
    return _root(vectors[..., 0] * vectors[..., 0] + vectors[..., 1] * vectors[..., 1] + vectors[..., 2] * vectors[..., 2])


def _root(squared: torch.Tensor) -> torch.Tensor:
    """sqrt with a zero gradient at 0 (not sqrt's infinite one)."""
    positive = squared > 0
    return torch.where(positive, torch.where(positive, squared, 1.0).sqrt(), 0.0)


@dataclass(frozen=True)
class ObjectInWorld:
    """A watertight object placed in the world, as the losses query it.

    mesh: the ``geometry.Mesh`` in the object's own frame.
    rotation: (3, 3), translation: (3,) object-to-world (column vectors), float32 tensors.
    points: (P, 3) float32 world points sampled on its surface (the paper's P_o, 4096).
    low, high: (3,) its bounding box in its own frame.
    """

    mesh: object
    rotation: torch.Tensor
    translation: torch.Tensor
    points: torch.Tensor
    low: torch.Tensor
    high: torch.Tensor

    @classmethod
    def of(cls, grasp_object, pose) -> "ObjectInWorld":
        """From an ``objects.GraspObject`` and its (4, 4) object-to-world pose."""
        mesh = grasp_object.core_mesh
        if not mesh.is_watertight:
            raise ValueError(
                f"object {grasp_object.name!r} is not watertight ({mesh.watertight_problem}); signed distances need a closed mesh"
            )
        pose = np.asarray(pose, dtype=np.float64)
        rotation = torch.tensor(pose[:3, :3], dtype=torch.float32)
        translation = torch.tensor(pose[:3, 3], dtype=torch.float32)
        points = torch.as_tensor(np.asarray(grasp_object.points, dtype=np.float32)) @ rotation.T + translation
        low, high = (torch.tensor(bound, dtype=torch.float32) for bound in grasp_object.mesh.bounds)
        return cls(mesh=mesh, rotation=rotation, translation=translation, points=points, low=low, high=high)

    def to_local(self, points: torch.Tensor) -> torch.Tensor:
        """(..., 3) world points in the object's frame."""
        return to_frame(points, self.rotation, self.translation)

    def box_distance(self, points: torch.Tensor) -> torch.Tensor:
        """(...) distance of world points (..., 3) to the object's bounding box (0 inside it):
        a lower bound of the distance to the object."""
        return box_outside(self.to_local(points), self.low, self.high)

    def signed_distance(self, points: torch.Tensor, near: float | None = 0.02, exact: torch.Tensor | None = None) -> torch.Tensor:
        """(...) differentiable signed distances of world points (..., 3), negative inside.

        With ``near``, points farther than that outside the bounding box take their box
        distance instead (a lower bound, exact in sign, with the right pull) and skip the query;
        ``exact``: an optional bool mask (broadcast to (...)) of points always queried (finger pads).
        """
        from pykin_grasp import geometry

        local = self.to_local(points)
        if near is None:
            return geometry.signed_distance_torch(self.mesh, local)
        outside = box_outside(local, self.low, self.high)
        mask = outside < near
        if exact is not None:
            mask = mask | exact
        if not bool(mask.any()):
            return outside
        return outside.masked_scatter(mask, geometry.signed_distance_torch(self.mesh, local[mask]))


def tolerant_penetration(signed: torch.Tensor, tolerance: float = 0.004) -> torch.Tensor:
    """Eq. 11's d(x) = |min(x + δ, 0)|: how much deeper than ``tolerance`` (m) a signed
    distance (negative inside) goes; 0 outside and in the first δ."""
    return torch.relu(-(signed + tolerance))


def hand_in_object(hand_vertices: torch.Tensor, obj: ObjectInWorld, tolerance: float = 0.004) -> torch.Tensor:
    """Eq. 11's second term per frame: Σ_v d(S±(v, object)) over hand vertices (..., V, 3).

    The signed distance is to the object's mesh (exact, from the compiled core), the limit of
    the paper's nearest sampled point. Returns (...) metres.
    """
    return tolerant_penetration(obj.signed_distance(hand_vertices), tolerance).sum(-1)


def vertex_normals(vertices: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """(T, V, 3) area-weighted outward vertex normals (unit) of meshes (T, V, 3) over
    ``faces`` (F, 3) int64 with outward winding."""
    a, b, c = (vertices[:, faces[:, k]] for k in range(3))
    face_normals = torch.linalg.cross(b - a, c - a)  # (T, F, 3)
    T, F = face_normals.shape[:2]
    # the sum over each vertex's faces as one sparse product (index_add_ is far slower here)
    summed = torch.sparse.mm(_incidence(faces, vertices.shape[1]), face_normals.transpose(0, 1).reshape(F, 3 * T))
    return torch.nn.functional.normalize(summed.reshape(-1, T, 3).transpose(0, 1), dim=-1)


_INCIDENCE: dict[tuple[int, int, int], torch.Tensor] = {}


def _incidence(faces: torch.Tensor, vertex_count: int) -> torch.Tensor:
    """(V, F) sparse 0/1 matrix: vertex v is a corner of face f."""
    key = (faces.data_ptr(), len(faces), vertex_count)
    if key not in _INCIDENCE:
        rows = faces.reshape(-1)
        columns = torch.arange(len(faces)).repeat_interleave(3)
        _INCIDENCE[key] = torch.sparse_coo_tensor(
            torch.stack([rows, columns]), torch.ones(len(rows)), (vertex_count, len(faces)), check_invariants=False
        ).coalesce()
    return _INCIDENCE[key]


# no point inside a hand is farther than this from the hand's surface vertices (m)
_HAND_THICKNESS = 0.025
# hand vertices whose signed distance may be below this (m) are measured exactly at each call
# of `HandObjectQueries`, and they are the ones an object point inside the hand must lie near
_SURFACE_BAND = 0.002


@dataclass(frozen=True)
class HandObjectDistances:
    """One call's hand-object distances (:class:`HandObjectQueries`).

    signed: (T, V) signed distances of the hand vertices to the object (negative inside): exact
        (as ``ObjectInWorld.signed_distance(hand, near)``) wherever they may be below 2 mm and for
        the ``always`` vertices; elsewhere a lower bound that is at least 2 mm (no penalty).
    object_in_hand: (T,) eq. 11's first term per frame (:func:`object_in_hand`), metres.
    """

    signed: torch.Tensor
    object_in_hand: torch.Tensor


@dataclass(frozen=True)
class HandObjectEnergies:
    """One call's summed hand-object terms (:meth:`HandObjectQueries.energies`), each a ()
    tensor differentiable in the hand vertices.

    into_hand: Σ over frames of eq. 11's first term (:func:`object_in_hand`). penetration:
    Σ over frames and vertices of eq. 11's second, :func:`tolerant_penetration` of the signed
    distances. contact: Σ over the contact fingers of :func:`finger_contact` at the last frame.
    """

    into_hand: torch.Tensor
    penetration: torch.Tensor
    contact: torch.Tensor


class _SparseGradients(torch.autograd.Function):
    """Scalars computed outside torch, joined to the graph of ``vertices`` (N, 3) by their
    gradients given as sparse rows: output k's gradient is ``vectors[k]`` at rows ``rows[k]``
    (repeats summed). One node instead of the dozens of small ops that would compute them."""

    @staticmethod
    def forward(ctx, vertices, values, rows, vectors):
        ctx.rows, ctx.vectors, ctx.count = rows, vectors, len(vertices)
        return values.clone()

    @staticmethod
    def backward(ctx, grad_values):
        grad = grad_values.new_zeros(ctx.count, 3)
        for k, (rows, vectors) in enumerate(zip(ctx.rows, ctx.vectors)):
            if len(rows):
                grad.index_add_(0, rows, vectors * grad_values[k])
        return grad, None, None, None


def stacked_energies(queries, hand_vertices: torch.Tensor, finger_vertex_ids, nearest: int = 4) -> torch.Tensor:
    """:meth:`HandObjectQueries.energies` of several motions whose windows are stacked in one
    tensor, joined to the graph as one node (no per-motion slices in the backward pass), their
    object-in-hand searches as one compiled call (``_inside_all``).

    Args:
        queries: B ``HandObjectQueries``, one per motion (each of T frames).
        hand_vertices: (B T, V, 3) float32, motion after motion. finger_vertex_ids: per motion,
            as ``energies``'. nearest: as ``energies``'.
    Returns:
        (B, 3): per motion eq. 11's two terms and eq. 12's, summed (``HandObjectEnergies``' order).
    """
    B = len(queries)
    T, V = len(hand_vertices) // B, hand_vertices.shape[1]
    # one copy per call (the body forward's hands are a transposed view), shared with the graph
    hand_vertices = hand_vertices.contiguous()
    hands = np.ascontiguousarray(hand_vertices.detach().numpy(), dtype=np.float32)
    windows = [hands[b * T : (b + 1) * T] for b in range(B)]
    measured = [query._measure(window, ids, nearest) for query, window, ids in zip(queries, windows, finger_vertex_ids)]
    inside = _inside_all(queries, hands, windows, [values.reshape(T, V) for values, _ in measured])
    totals, rows, vectors = [], [], []
    for b, (query, ids) in enumerate(zip(queries, finger_vertex_ids)):
        values, own_rows, own_vectors = query._terms(windows[b], *measured[b], inside[b], ids, nearest)
        totals.extend(values)
        rows.extend(torch.from_numpy(np.asarray(r, dtype=np.int64) + b * T * V) for r in own_rows)
        vectors.extend(torch.from_numpy(np.ascontiguousarray(v, dtype=np.float32)).to(hand_vertices.dtype) for v in own_vectors)
    totals = torch.tensor(totals, dtype=hand_vertices.dtype)
    if hand_vertices.requires_grad:
        totals = _SparseGradients.apply(hand_vertices.reshape(-1, 3), totals, rows, vectors)
    return totals.reshape(B, 3)


def _inside_all(queries, hands: np.ndarray, windows, signed) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Per motion (frame, object point, nearest vertex) of the object points inside its hands
    (``HandObjectQueries._inside``), all motions' frames searched by one compiled call (one
    wake-up of its threads, the frames of every motion shared among them): the hands stacked
    as given (``hands`` (B T, V, 3), ``windows`` its per-motion views, ``signed`` per motion
    (T, V)), each motion with its own candidates and object points."""
    from pykin_grasp import _core

    B, T = len(queries), len(windows[0])
    empty = (np.zeros(0, dtype=np.int64),) * 3
    searches = [query._search(window, own) for query, window, own in zip(queries, windows, signed)]
    if all(search is None for search in searches):
        return [empty] * B
    if B == 1 or len({(q.tolerance, q._faces.shape) for q in queries}) > 1 or any(
        not np.array_equal(q._faces, queries[0]._faces) for q in queries[1:]
    ):  # (motions of different hands or tolerances: one call each)
        return [q._found(w, search) for q, w, search in zip(queries, windows, searches)]
    at_surface = np.zeros(hands.shape[:2], dtype=bool)
    motions = []
    for b, search in enumerate(searches):
        if search is None:  # no frame of this motion at the surface: no candidates
            start, none = np.zeros(T + 1, dtype=np.int64), np.zeros(0, dtype=np.int64)
            motions.append((start, none, start, none, np.zeros((0, 3), dtype=np.float32)))
        else:
            surface, rows, object_points = search
            at_surface[b * T : (b + 1) * T] = surface
            motions.append((*rows, object_points))
    frame, point, vertex = _core.object_points_in_hand(hands, at_surface, queries[0]._faces, motions, queries[0].tolerance, _HAND_THICKNESS)
    cuts = np.searchsorted(frame // T, np.arange(B + 1))
    return [(frame[cuts[b] : cuts[b + 1]] - b * T, point[cuts[b] : cuts[b + 1]], vertex[cuts[b] : cuts[b + 1]]) for b in range(B)]


class HandObjectQueries:
    """The hand-object distances of eqs. 11-12 for an optimiser that moves the same T hands at
    each of many steps, querying only what can matter.

    - Signed distances of the hand vertices: each vertex keeps its last measured distance s and
      where it was then; a signed distance moves no faster than its point, so s - (how far it
      moved since) bounds the distance from below, and only the vertices whose bound may be
      under 2 mm (and the ``always`` ones) are measured again. The others cost nothing in
      eq. 11 (its penalty starts below -δ) and keep the bound.
    - Object points inside the hand: an object point inside the hand lies on the border of a
      region where hand and object overlap, and hand vertices inside (or at) the object bound
      that region, so only the object points within the hand's thickness of a vertex at most
      2 mm from the surface are candidates. (An object part that pierces a face between
      vertices, none of them at the surface, is left to eq. 11's other term.) A superset of those
      points is found once per frame and kept until the frame's hand moves 6 mm (`_Candidates`);
      each call tests only them.

    Args:
        obj: the placed object. hand_faces: (F, 3) int64 watertight triangles (outward).
        tolerance: δ of eq. 11, metres. near: see ``ObjectInWorld.signed_distance``.
        always: optional (T, V) bool mask of vertices whose signed distance is always measured
            where near (for :meth:`__call__`: the contact fingers' vertices of eq. 12, which pull
            from afar; :meth:`energies` measures of those only the ones that may be among each
            finger's nearest, by the same bounds).
    """

    def __init__(self, obj: ObjectInWorld, hand_faces: torch.Tensor, tolerance: float = 0.004, *, near: float = 0.02,
                 always: torch.Tensor | None = None):
        self.obj, self.hand_faces, self.tolerance, self.near, self.always = obj, hand_faces, float(tolerance), float(near), always
        self._faces = np.ascontiguousarray(hand_faces.numpy().astype(np.int64))
        self.known: np.ndarray | None = None  # (T V,) float32 last measured signed distances
        self.known_at: np.ndarray | None = None  # (T V, 3) float32 where the vertices were then
        self._always: np.ndarray | None = None  # (T V,) bool, `always` flat
        self._candidates: _Candidates | None = None  # object points that may be inside the hand, for a few steps

    def __call__(self, hand_vertices: torch.Tensor) -> HandObjectDistances:
        """Both terms for hand vertices (T, V, 3) float32 (differentiable)."""
        signed = self._signed(hand_vertices)
        return HandObjectDistances(signed, self._object_in_hand(hand_vertices, signed.detach()))

    def energies(self, hand_vertices: torch.Tensor, finger_vertex_ids, nearest: int = 4) -> HandObjectEnergies:
        """Eq. 11's two terms and eq. 12's (:func:`finger_contact` of ``finger_vertex_ids``,
        ``nearest``) for hand vertices (T, V, 3) float32, summed, with the same values and
        gradients as composing them from :meth:`__call__`, but each term and its gradient found
        in numpy and joined to the graph as one node (``_SparseGradients``)."""
        into_hand, penetration, contact = stacked_energies([self], hand_vertices, [finger_vertex_ids], nearest)[0]
        return HandObjectEnergies(into_hand=into_hand, penetration=penetration, contact=contact)

    def _measure(self, hands: np.ndarray, finger_vertex_ids, nearest: int) -> tuple[np.ndarray, np.ndarray]:
        """The signed distances and directions :meth:`energies` needs of hands (T, V, 3) float32
        (C order): ``_values_and_directions`` with the contact fingers' possible nearest."""
        return self._values_and_directions(hands, self._contact_candidates(hands, finger_vertex_ids, nearest))

    def _terms(self, hands: np.ndarray, values: np.ndarray, direction: np.ndarray, inside, finger_vertex_ids, nearest: int):
        """:meth:`energies` in numpy of hands (T, V, 3) float32 (C order), their ``_measure``d
        values and directions and the object points ``inside`` them (``_inside``): the three
        totals and per term its gradient's rows (into T V) and vectors."""
        T, V = hands.shape[:2]
        signed = values.reshape(T, V)
        rows, vectors = [], []  # per term, its gradient's rows (into T V) and vectors
        # eq. 11, first term: Σ max(|v - p| - δ, 0) over the object points p inside the hand, v
        # the nearest vertex of each; d/dv = (v - p) / |v - p| where beyond δ
        into_hand, vertex, offset = 0.0, np.zeros(0, dtype=np.int64), np.zeros((0, 3), dtype=np.float32)
        frame, point, nearest_vertex = inside
        if len(frame):
            vertex = frame * V + nearest_vertex
            offset = hands.reshape(-1, 3)[vertex] - self.obj.points.numpy()[point]
            distance = np.linalg.norm(offset, axis=1)
            far = distance > self.tolerance
            into_hand = float((distance[far] - self.tolerance).sum())
            vertex, offset = vertex[far], offset[far] / distance[far, None]
        rows.append(vertex)
        vectors.append(offset)
        # eq. 11, second term: |min(s + δ, 0)|, d/dv = -direction where s < -δ
        deep = np.flatnonzero(values < -self.tolerance)
        penetration = float(-(values[deep] + self.tolerance).sum())
        rows.append(deep)
        vectors.append(-direction[deep])
        # eq. 12: per finger the mean positive part of its `nearest` smallest distances at the last frame
        contact, picked, weights = 0.0, [], []
        for ids in finger_vertex_ids:
            ids = np.asarray(ids)
            if len(ids) == 0:  # a finger without vertices (a hand mesh that lacks it) pulls nothing
                continue
            k = min(nearest, len(ids))
            last = signed[-1, ids]
            chosen = np.argpartition(last, k - 1)[:k] if k < len(ids) else np.arange(len(ids))
            positive = chosen[last[chosen] > 0]
            contact += float(last[positive].sum()) / k
            picked.append((T - 1) * V + ids[positive])
            weights.append(np.full(len(positive), 1.0 / k, dtype=np.float32))
        picked = np.concatenate(picked) if picked else np.zeros(0, dtype=np.int64)
        rows.append(picked)
        vectors.append(direction[picked] * np.concatenate(weights)[:, None] if len(picked) else direction[:0])
        return (into_hand, penetration, contact), rows, vectors

    def _signed(self, hand_vertices: torch.Tensor) -> torch.Tensor:
        vertices = hand_vertices.detach()
        values, direction = self._values_and_directions(np.ascontiguousarray(vertices.numpy(), dtype=np.float32))
        values = torch.from_numpy(values).reshape(vertices.shape[:-1])
        if not hand_vertices.requires_grad:
            return values
        # joined to the vertices as value + (v - v₀)·direction: the same values and first
        # derivatives as differentiating the box distance and the signed distance, for a
        # backward pass of one product
        return values + ((hand_vertices - vertices) * torch.from_numpy(direction).reshape(vertices.shape)).sum(-1)

    def _values_and_directions(self, vertices: np.ndarray, also: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(T V,) signed distances and (T V, 3) their outward directions (world) of hand
        vertices (T, V, 3) float32 (C order), found by the compiled core: the box distance far
        out, the bound where it cannot matter, the mesh elsewhere (updating the bounds); ``also``
        (T V,) bool: more vertices measured where near, beside ``always``."""
        obj = self.obj
        points = vertices.reshape(-1, 3)
        self._start(points)
        always = self._always if also is None else also if self._always is None else also | self._always
        values, direction, _ = obj.mesh.bounded_signed_distances(
            points, obj.rotation, obj.translation, obj.low, obj.high, self.near, _SURFACE_BAND, self.known, self.known_at,
            always=always,
        )
        return values, direction

    def _start(self, points: np.ndarray) -> None:
        """The bounds (none known yet) for hands of these (T V, 3) points, unless they are kept."""
        if self.known is None or self.known.shape != points.shape[:1]:
            self.known = np.full(len(points), -np.inf, dtype=np.float32)
            self.known_at = points.copy()
            self._always = None if self.always is None else np.ascontiguousarray(self.always.reshape(-1).numpy())

    def _contact_candidates(self, hands: np.ndarray, finger_vertex_ids, nearest: int) -> np.ndarray:
        """(T V,) bool: the last frame's finger vertices that may be among their finger's
        ``nearest`` smallest signed distances (eq. 12), which are then measured exactly. A signed
        distance moves no faster than its point, so with s the last measured value and m how far
        the vertex moved since, it lies in [s - m, s + m]; a vertex whose lower end is above the
        ``nearest``-th smallest upper end cannot be among them (one never measured: (-inf, inf))."""
        T, V = hands.shape[:2]
        self._start(hands.reshape(-1, 3))
        wanted = np.zeros(T * V, dtype=bool)
        for ids in finger_vertex_ids:
            ids = np.asarray(ids, dtype=np.int64)
            if len(ids) == 0:
                continue
            rows = (T - 1) * V + ids
            moved = np.linalg.norm(hands[-1, ids] - self.known_at[rows], axis=1)
            known = self.known[rows]
            lower = known - moved
            upper = np.where(np.isfinite(known), known + moved, np.inf)
            k = min(nearest, len(ids))
            wanted[rows[lower <= np.partition(upper, k - 1)[k - 1]]] = True
        return wanted

    def _object_in_hand(self, hand_vertices: torch.Tensor, signed: torch.Tensor) -> torch.Tensor:
        totals = hand_vertices.new_zeros(len(hand_vertices))
        hands = np.ascontiguousarray(hand_vertices.detach().numpy(), dtype=np.float32)
        frame, point, vertex = (torch.from_numpy(rows) for rows in self._inside(hands, signed.numpy()))
        if len(frame) == 0:
            return totals
        distance = (hand_vertices[frame, vertex] - self.obj.points[point]).norm(dim=-1)
        return totals.index_add(0, frame, tolerant_penetration(-distance, self.tolerance))

    def _inside(self, vertices: np.ndarray, signed: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(frame, object point, nearest vertex) (K,) int64 of the object points inside the hand
        (vertices (T, V, 3) float32, C order; signed (T, V))."""
        return self._found(vertices, self._search(vertices, signed))

    def _found(self, vertices: np.ndarray, search):
        """``_inside`` of hands (T, V, 3) given their ``_search``."""
        from pykin_grasp import _core

        if search is None:
            return (np.zeros(0, dtype=np.int64),) * 3
        at_surface, rows, object_points = search
        # which candidates are inside is not differentiated: found by the compiled core, frame
        # by frame (rust/src/hand.rs), each with its nearest vertex
        return _core.object_points_in_hand(vertices, at_surface, self._faces, [(*rows, object_points)], self.tolerance, _HAND_THICKNESS)

    def _search(self, vertices: np.ndarray, signed: np.ndarray):
        """What the object-in-hand search of hands (T, V, 3) with signed distances (T, V) is
        given: (at_surface (T, V) bool, the candidates' compressed rows, the object points), the
        candidates refreshed first; None where no frame has a vertex at the surface."""
        at_surface = np.ascontiguousarray(signed < _SURFACE_BAND)
        active = at_surface.any(axis=1)  # a frame without a vertex at the surface has none inside
        if not active.any():
            return None
        if self._candidates is None or self._candidates.at.shape != vertices.shape:
            self._candidates = _Candidates(self.obj, vertices, signed, self.tolerance, np.flatnonzero(active))
        else:
            self._candidates.refresh(vertices, signed, np.flatnonzero(active))
        return at_surface, self._candidates.rows(), self._candidates.object_points


# the candidates of `HandObjectQueries`' object-in-hand term are kept until a hand vertex may have
# moved this far (m) from where they were found (a few optimiser steps)
_CANDIDATE_MARGIN = 0.006


class _Candidates:
    """Per frame, the object points that may be inside the hand (and the vertices that may be
    their nearest) while none of the frame's hand vertices moves more than ``_CANDIDATE_MARGIN``
    from where they were found; a frame whose hand moved farther is found again (`refresh`).

    Each step's candidates are the object points in the hand's box grown by δ and within the
    hand's thickness of a vertex whose signed distance is below 2 mm. A vertex moving at most
    m = the margin changes its signed distance by at most m, and a lower bound of it at most
    lowers it, so every later candidate is within thickness + m of a vertex whose bound was below
    2 mm + m here, and in the box grown by δ + m: those are kept. Their nearest vertex, where it
    is within the thickness, is within the thickness of the object's box, so within thickness + m
    of it here: those vertices are the references.

    Only the frames asked for (those with a vertex at the surface: the others have no object
    point inside) are found and kept fresh; the others' rows stay as they were (empty if never
    found) and are not read.

    at: (T, V, 3) float32 the vertices when each frame was found. points: per frame (n,) int64
    object-point rows. references: per frame (r,) int64 vertex rows. found: how many frames
    were found, over all calls.
    """

    def __init__(self, obj: "ObjectInWorld", vertices: np.ndarray, signed: np.ndarray, tolerance: float, frames):
        self.obj, self.tolerance = obj, tolerance
        self.object_points = np.ascontiguousarray(obj.points.numpy())
        self._to_local = (obj.rotation.numpy(), obj.translation.numpy(), obj.low.numpy(), obj.high.numpy())
        T = len(vertices)
        self.at = vertices.copy()
        empty = np.zeros(0, dtype=np.int64)
        self.points, self.references = [empty] * T, [empty] * T
        self.known = np.zeros(T, dtype=bool)  # frames found at least once
        self.found = 0
        self._rows = None
        self._find(vertices, signed, frames)

    def refresh(self, vertices: np.ndarray, signed: np.ndarray, frames) -> None:
        """Find again those of ``frames`` never found or whose hand moved farther than the margin."""
        frames = np.asarray(frames, dtype=np.int64)
        step = vertices[frames] - self.at[frames]
        moved = np.einsum("tvd,tvd->tv", step, step).max(1) > _CANDIDATE_MARGIN**2
        stale = frames[moved | ~self.known[frames]]
        if len(stale):
            self._find(vertices, signed, stale)

    def rows(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The candidates of all frames as compressed rows, for ``_core.object_points_in_hand``:
        (point_start (T + 1,), points, reference_start (T + 1,), references), int64."""
        if self._rows is None:
            def compressed(per_frame):
                start = np.concatenate([[0], np.cumsum([len(rows) for rows in per_frame])]).astype(np.int64)
                return start, np.concatenate(per_frame).astype(np.int64)

            self._rows = (*compressed(self.points), *compressed(self.references))
        return self._rows

    def _find(self, vertices: np.ndarray, signed: np.ndarray, frames) -> None:
        from pykin_grasp import _core

        frames = np.asarray(frames, dtype=np.int64)
        rotation, translation, low, high = self._to_local
        local = (vertices[frames] - translation) @ rotation  # the object's frame (ObjectInWorld.box_distance)
        outside = np.linalg.norm(np.maximum(low - local, 0.0) + np.maximum(local - high, 0.0), axis=-1)
        near_box = np.zeros(signed.shape, dtype=bool)
        near_box[frames] = outside < _HAND_THICKNESS + _CANDIDATE_MARGIN
        # the compiled core, frame by frame in parallel (rust/src/hand.rs)
        point_start, points, reference_start, references = _core.hand_candidates(
            vertices, np.ascontiguousarray(signed < _SURFACE_BAND + _CANDIDATE_MARGIN), near_box,
            frames, self.object_points, self.tolerance, _HAND_THICKNESS, _CANDIDATE_MARGIN,
        )
        for i, t in enumerate(frames.tolist()):
            self.found += 1
            self.at[t] = vertices[t]
            self.points[t] = points[point_start[i] : point_start[i + 1]]
            self.references[t] = references[reference_start[i] : reference_start[i + 1]]
        self.known[frames] = True
        self._rows = None


def finger_contact(signed: torch.Tensor, finger_vertex_ids, nearest: int = 4) -> torch.Tensor:
    """Eq. 12 per finger: how far a finger is from touching the object, as the mean positive
    part of the signed distances of its ``nearest`` vertices nearest the surface (its pad).

    The paper's one-way chamfer of the whole finger would pull all of its vertices onto the
    surface (wrapping the finger around it, and into it up to eq. 11's tolerance); this term is
    zero once the pad touches, so contact never pays for penetration.

    Args:
        signed: (..., V) signed distances (negative inside) of the hand vertices to the object.
        finger_vertex_ids: per contact finger, an int64 tensor of hand-vertex indices.
    Returns:
        (..., G) metres, one per finger.
    """
    terms = []
    for ids in finger_vertex_ids:
        values = signed[..., ids]
        k = min(nearest, values.shape[-1])
        if k == 0:  # a finger without vertices pulls nothing
            terms.append(signed.new_zeros(signed.shape[:-1]))
            continue
        terms.append(torch.relu(torch.topk(values, k, dim=-1, largest=False).values).mean(-1))
    return torch.stack(terms, dim=-1)


def finger_bone_points(joints: torch.Tensor, finger_chains) -> torch.Tensor:
    """(..., G, 6, 3) per finger, points along it: its second and third joints and tip and the
    middle of each bone from the first joint on (paper Fig. 3's red points; the first joint,
    which sits in the palm next to its neighbours', is left out).

    Args:
        joints: (..., J, 3). finger_chains: per finger, joint indices base..tip (4 of them).
    """
    chains = torch.tensor([list(chain) for chain in finger_chains], dtype=torch.int64)  # (G, 4)
    along = joints[..., chains[:, 1:], :]  # (..., G, 3, 3)
    middles = 0.5 * (joints[..., chains[:, :-1], :] + along)
    return torch.cat([along, middles], dim=-2)


def _between_fingers(joints: torch.Tensor, finger_chains) -> torch.Tensor:
    """(..., G P, G P) distances between the fingers' points (:func:`finger_bone_points`, P per
    finger, finger by finger), +inf between two points of one finger: one ``cdist`` for all
    pairs of fingers."""
    points = finger_bone_points(joints, finger_chains)
    G, P = points.shape[-3:-1]
    flat = points.flatten(-3, -2)
    finger = torch.arange(G).repeat_interleave(P)
    # (a point's distance to itself is 0; masked, its NaN-free zero gradient is dropped)
    return torch.cdist(flat, flat, compute_mode="donot_use_mm_for_euclid_dist").masked_fill(finger[:, None] == finger[None, :], float("inf"))


def finger_separation(joints: torch.Tensor, finger_chains, minimum: float = 0.012) -> torch.Tensor:
    """Eq. 13 per frame: Σ_g |min(S(H_g, H_others) - δ2, 0)|, S the smallest distance between
    finger g's points (:func:`finger_bone_points`) and the other fingers'. Returns (...) metres."""
    G = len(finger_chains)
    closest = _between_fingers(joints, finger_chains).amin(-1).unflatten(-1, (G, -1)).amin(-1)  # (..., G)
    return torch.relu(minimum - closest).sum(-1)


def finger_overlap(joints: torch.Tensor, finger_chains, radius: float = 0.008) -> torch.Tensor:
    """(...) Σ of squared overlaps of spheres of ``radius`` (m) at the points of different
    fingers (:func:`finger_bone_points`): the target pose's finger-finger term."""
    # each pair of fingers appears twice in the symmetric matrix
    return 0.5 * (torch.relu(2 * radius - _between_fingers(joints, finger_chains)) ** 2).sum((-1, -2))


def joint_speed_floor(joints: torch.Tensor, reference: torch.Tensor) -> torch.Tensor:
    """Eq. 14: Σ_i Σ_j |min(v_ij - v̂_ij, 0)|, v the per-frame displacement of each joint of
    ``joints`` (L, N, 3) and v̂ that of ``reference`` (L, N, 3): the refined hand joints may move
    faster than the generated ones, not slower (no freezing into place). Returns () metres."""
    speed = (joints[1:] - joints[:-1]).norm(dim=-1)
    reference_speed = (reference[1:] - reference[:-1]).norm(dim=-1)
    return torch.relu(reference_speed - speed).sum()


def finger_energies(joints: torch.Tensor, finger_chains, minimum: float, hand_joints, reference: torch.Tensor) -> torch.Tensor:
    """Eqs. 13 and 14 of several motions' windows, found in numpy with their gradients and joined
    to the graph as one node (``_SparseGradients``); the values and gradients of
    :func:`finger_separation` summed over each window's frames and of :func:`joint_speed_floor`.

    Args:
        joints: (B, L, J, 3) the windows' joints. finger_chains, minimum: as finger_separation's.
        hand_joints: (Jh,) the joints eq. 14 keeps moving. reference: (B, L + 1, Jh, 3) per
            motion the frame before the window and the generated window (eq. 14's v̂).
    Returns:
        (B, 2): per motion Σ over frames of eq. 13, and eq. 14, metres.
    """
    B, L, J = joints.shape[:3]
    x = joints.detach().numpy().astype(np.float64).reshape(B * L, J, 3)
    G = len(finger_chains)
    along = np.array([list(chain[1:]) for chain in finger_chains])  # (G, 3)
    bases = np.array([list(chain[:-1]) for chain in finger_chains])
    # finger_bone_points: per finger its 3 joints past the first, then its 3 bone middles
    points = np.concatenate([x[:, along], 0.5 * (x[:, bases] + x[:, along])], axis=2).reshape(B * L, G * 6, 3)
    squared = np.zeros((B * L, G * 6, G * 6))
    for k in range(3):
        step = points[:, :, None, k] - points[:, None, :, k]
        squared += step * step
    distance = np.sqrt(squared)
    finger = np.repeat(np.arange(G), 6)
    distance[:, finger[:, None] == finger[None, :]] = np.inf
    per_point = distance.reshape(B * L, G, 6, G * 6).reshape(B * L, G, -1)
    nearest = per_point.argmin(-1)  # (B L, G) over finger g's points x all points
    closest = np.take_along_axis(per_point, nearest[..., None], -1)[..., 0]
    short = closest < minimum
    separation = np.where(short, minimum - closest, 0.0).reshape(B, L, G).sum((1, 2))
    # d/dp of (minimum - |p - q|) = -(p - q)/|p - q|, d/dq its opposite
    frame, g = np.nonzero(short)
    p = g * 6 + nearest[frame, g] // (G * 6)
    q = nearest[frame, g] % (G * 6)
    unit = (points[frame, p] - points[frame, q]) / closest[frame, g, None]
    point_grad = np.zeros((B * L, G * 6, 3))
    np.add.at(point_grad, (frame, p), -unit)
    np.add.at(point_grad, (frame, q), unit)
    point_grad = point_grad.reshape(B * L, G, 6, 3)
    separation_grad = np.zeros((B * L, J, 3))
    for k in range(3):
        np.add.at(separation_grad, (slice(None), along[:, k]), point_grad[:, :, k] + 0.5 * point_grad[:, :, 3 + k])
        np.add.at(separation_grad, (slice(None), bases[:, k]), 0.5 * point_grad[:, :, 3 + k])
    # eq. 14: the steps of the hand joints from the frame before the window, not shorter than generated
    hand_joints = np.asarray(hand_joints)
    reference = reference.detach().numpy().astype(np.float64)
    moving = np.concatenate([reference[:, :1], x.reshape(B, L, J, 3)[:, :, hand_joints]], axis=1)  # (B, L + 1, Jh, 3)
    steps = moving[:, 1:] - moving[:, :-1]
    speed = np.sqrt((steps**2).sum(-1))
    reference_speed = np.sqrt(((reference[:, 1:] - reference[:, :-1]) ** 2).sum(-1))
    slow = reference_speed > speed
    speed_floor = np.where(slow, reference_speed - speed, 0.0).sum((1, 2))
    # d/d(step) of -|step| = -step/|step| (0 for a joint standing still, as torch's norm)
    step_grad = np.where((slow & (speed > 0))[..., None], -steps / np.maximum(speed, 1e-300)[..., None], 0.0)
    moving_grad = np.zeros_like(moving)
    moving_grad[:, 1:] += step_grad
    moving_grad[:, :-1] -= step_grad
    speed_grad = np.zeros((B, L, J, 3))
    speed_grad[:, :, hand_joints] = moving_grad[:, 1:]
    separation_grad = separation_grad.reshape(B, L * J, 3)
    speed_grad = speed_grad.reshape(B, L * J, 3)
    totals = torch.tensor(np.stack([separation, speed_floor], axis=1).reshape(-1), dtype=joints.dtype)
    if joints.requires_grad:
        rows, vectors = [], []
        for b in range(B):
            for grad in (separation_grad[b], speed_grad[b]):
                nonzero = np.flatnonzero(grad.any(-1))
                rows.append(torch.from_numpy(b * L * J + nonzero))
                vectors.append(torch.from_numpy(grad[nonzero]).to(joints.dtype))
        totals = _SparseGradients.apply(joints.reshape(-1, 3), totals, rows, vectors)
    return totals.reshape(B, 2)


def finger_vertex_groups(hand_vertices: torch.Tensor, joints: torch.Tensor, finger_chains, wrist: int) -> torch.Tensor:
    """(Vh,) per hand vertex the finger (index into ``finger_chains``) whose bones are nearest,
    -1 where the palm's bones (wrist to each finger's base) are nearer.

    Args:
        hand_vertices: (Vh, 3) and joints (J, 3) of one pose. finger_chains: base..tip per finger.
    """
    starts, ends, owners = [], [], []
    for number, chain in enumerate(finger_chains):
        starts.append(joints[wrist])
        ends.append(joints[chain[0]])
        owners.append(-1)
        for a, b in zip(chain[:-1], chain[1:]):
            starts.append(joints[a])
            ends.append(joints[b])
            owners.append(number)
    starts, ends = torch.stack(starts), torch.stack(ends)
    along = ends - starts
    t = (((hand_vertices[:, None] - starts) * along).sum(-1) / (along * along).sum(-1).clamp(min=1e-12)).clamp(0, 1)
    distance = (hand_vertices[:, None] - (starts + t[..., None] * along)).norm(dim=-1)
    return torch.tensor(owners)[distance.argmin(1)]
