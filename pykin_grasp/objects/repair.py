"""Mesh repair: a mesh as users have it (open seams, small holes, several overlapping or touching
parts, self-intersections, flipped faces) in, one watertight outward-wound solid out, with a
report of what was wrong, what was done, and how far the surface moved.

The route, chosen by measurement (README, objects section):

1. merge vertices closer than 1e-6 of the bounding-box diagonal (open seams), drop degenerate
   and duplicate faces, make the winding consistent within each connected part;
2. close each part's boundary loops with a fan of triangles (small holes, open tube ends), and
   refuse a part whose patches would be most of its surface (an open sheet has no inside);
3. turn each closed part outward and union the parts with manifold3d (exact booleans: the
   overlaps and touching joins of a body and its handle become one solid, and a part wound
   inwards inside another stays a cavity);
4. a part that manifold3d cannot take (edges shared by more than two faces, triangles crossing
   each other) is rebuilt from its generalized winding number on a grid (Barill et al. 2018),
   its 0.5 level set extracted by manifold3d's marching tetrahedra.

Public names: ``repair_mesh``, ``RepairResult``, ``RepairReport``, ``MeshRepairWarning``,
``diagnose``, ``MeshProblems``, ``crossing_face_pairs``, ``winding_numbers``,
``surface_distances``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np
import trimesh

# A part whose hole patches would add more than this fraction of its own surface area is an
# open sheet (a plane, a disc, a bowl without thickness): closing it would invent the inside.
SHEET_FILL_FRACTION = 0.5
# Vertices closer than this fraction of the bounding-box diagonal are one vertex (open seams of
# exported files are exact duplicates or float32 round-offs, far below this).
MERGE_FRACTION = 1e-6
# Grid cells along the longest side for the winding-number rebuild.
WINDING_RESOLUTION = 64
# Broad-phase grid cell for crossing faces, as a multiple of the median face size (measured on
# the library objects: 0.5 to 1 equally fast, 0.25 and 2 slower).
BROAD_PHASE_CELL = 1.0


class MeshRepairWarning(UserWarning):
    """Issued once per repaired mesh: the loaded solid differs from the file's surface."""


@dataclass(frozen=True)
class MeshProblems:
    """What makes a mesh not a clean solid.

    Attributes:
        open_edges: edges used by one face only (holes, open seams).
        nonmanifold_edges: edges used by more than two faces.
        parts: connected parts (by shared edges).
        inconsistent_winding: neighbouring faces disagree about which side is out.
        inverted: the enclosed volume is negative (every face wound inwards).
        self_intersections: pairs of faces, not sharing a vertex, that cross each other.
        overlapping_parts: closed parts that overlap (their volumes are counted twice).
    """

    open_edges: int
    nonmanifold_edges: int
    parts: int
    inconsistent_winding: bool
    inverted: bool
    self_intersections: int
    overlapping_parts: int

    @property
    def clean(self) -> bool:
        return not (
            self.open_edges
            or self.nonmanifold_edges
            or self.inconsistent_winding
            or self.inverted
            or self.self_intersections
            or self.overlapping_parts
        )

    def describe(self) -> str:
        found = []
        if self.open_edges:
            found.append(f"{self.open_edges} open boundary edges")
        if self.nonmanifold_edges:
            found.append(f"{self.nonmanifold_edges} edges shared by more than two faces")
        if self.inconsistent_winding:
            found.append("inconsistent face winding")
        if self.inverted:
            found.append("faces wound inwards")
        if self.self_intersections:
            found.append(f"{self.self_intersections} pairs of crossing faces")
        if self.overlapping_parts:
            found.append(f"{self.overlapping_parts} overlapping parts")
        found.append(f"{self.parts} connected part{'s' if self.parts != 1 else ''}")
        return ", ".join(found)


@dataclass(frozen=True)
class RepairReport:
    """What a repair found and changed.

    Attributes:
        label: the file or name the mesh came from.
        problems: MeshProblems of the input: its open edges as given, the rest once vertices a
            float round-off apart were merged (so that unmerged seams do not count as crossings).
        actions: what was done, in order, in words.
        method: ``"union"`` (hole fans + manifold3d union), ``"winding"`` (some part rebuilt from
            its generalized winding number), ``"reoriented"`` (faces turned outward only) or
            ``"merged"`` (open seams closed by merging vertices only).
        volume_before: the input's enclosed volume in m^3 where it has one (closed input), else None.
        volume_after: the result's volume in m^3.
        hausdorff: metres, the larger of the two directed distances below.
        distance_to_input: metres, the farthest point of the result's surface from the input's.
        distance_from_input: metres, the farthest point of the input's surface from the result's,
            leaving out input surface buried inside the result (the inner walls of overlapping
            parts, which a union removes by design).
        buried_area: m^2 of input surface that ended up inside the result.
        added_area: m^2 of hole patches added.
        seconds: wall time of the check and the repair.
    """

    label: str
    problems: MeshProblems
    actions: tuple[str, ...]
    method: str
    volume_before: float | None
    volume_after: float
    hausdorff: float
    distance_to_input: float
    distance_from_input: float
    buried_area: float
    added_area: float
    seconds: float

    def summary(self) -> str:
        before = "undefined (open)" if self.volume_before is None else f"{self.volume_before * 1e6:.2f} cm^3"
        return (
            f"{self.label}: mesh repaired ({self.problems.describe()}): {'; '.join(self.actions)}; "
            f"volume {before} -> {self.volume_after * 1e6:.2f} cm^3, Hausdorff distance to the input "
            f"{self.hausdorff * 1e3:.3f} mm, {self.seconds * 1e3:.0f} ms"
        )


@dataclass(frozen=True)
class RepairResult:
    """``mesh``: the solid (a new ``trimesh.Trimesh``, or the input itself when it was clean);
    ``report``: RepairReport, or None when nothing was needed."""

    mesh: trimesh.Trimesh
    report: RepairReport | None


def repair_mesh(mesh: trimesh.Trimesh, label: str = "mesh", repair: bool = True) -> RepairResult:
    """Make ``mesh`` one watertight, outward-wound solid, or raise saying why it has no inside.

    Args:
        mesh: any triangle mesh (metres); it is cleaned in place (exact duplicate vertices
            merged, degenerate and duplicate faces dropped), otherwise left alone.
        label: names the mesh in messages and in the report.
        repair: False refuses any mesh that is not already a clean solid (ValueError naming its
            problems) instead of repairing it.

    Returns:
        RepairResult; its ``report`` is None when the mesh was already a clean solid, and then
        ``mesh`` is the input object itself.

    Raises:
        ValueError: no faces, NaN/Inf vertices, an open sheet (no inside), or ``repair=False``
            and the mesh is not a clean solid.
    """
    if not isinstance(mesh, trimesh.Trimesh):
        raise TypeError(f"mesh must be a trimesh.Trimesh, got {type(mesh).__name__}")
    if len(mesh.faces) == 0:
        raise ValueError(f"{label}: the mesh has no faces")
    start = time.perf_counter()
    if not np.all(np.isfinite(mesh.vertices)):
        raise ValueError(f"{label}: the mesh has NaN or infinite vertex coordinates")
    _clean_in_place(mesh)
    if len(mesh.faces) == 0:
        raise ValueError(f"{label}: every face is degenerate (zero area)")
    merged, open_before = 0, _open_edge_count(mesh)
    if open_before:
        # seams of exporters are duplicates a float round-off apart: one vertex before anything else
        before = len(mesh.vertices)
        _merge_close_vertices(mesh, MERGE_FRACTION * float(np.linalg.norm(mesh.extents)))
        merged = before - len(mesh.vertices)
    problems = diagnose(mesh)
    if problems.clean and merged == 0:
        if mesh.volume <= 1e-12:
            raise ValueError(f"{label}: the mesh encloses no volume (flat or degenerate)")
        return RepairResult(mesh, None)
    if not repair:
        raise ValueError(
            f"{label}: the mesh is not a clean solid ({problems.describe()}); "
            "a closed surface is needed for signed distances and volumes (repair=True repairs it)"
        )
    closed = not (problems.open_edges or problems.nonmanifold_edges or problems.inconsistent_winding)
    volume_before = abs(float(mesh.volume)) if closed else None
    seams_only = problems.clean
    problems = replace(problems, open_edges=open_before)  # the input's, before the seams were merged
    if seams_only:
        solid, actions, method, added = mesh, [], "merged", 0.0
    elif problems.parts == 1 and not (problems.open_edges or problems.nonmanifold_edges or problems.self_intersections):
        # only the winding is wrong: turning faces keeps every vertex and the surface exactly
        fixed = mesh.copy()
        trimesh.repair.fix_winding(fixed)
        if fixed.volume < 0:
            fixed.invert()
        solid, actions, method, added = fixed, ["faces turned outward"], "reoriented", 0.0
    else:
        solid, actions, method, added = _rebuild(mesh, label)
    if merged:
        actions.insert(0, f"merged {merged} vertices closer than {MERGE_FRACTION * float(np.linalg.norm(mesh.extents)) * 1e3:.2g} mm")
    from pykin_grasp import geometry

    # the compiled core's own test of a solid is the one the signs and the metrics rely on
    problem = geometry.Mesh(np.asarray(solid.vertices, dtype=np.float64), np.asarray(solid.faces, dtype=np.int64)).solid_problem
    if problem is not None:
        raise ValueError(f"{label}: the repair ({'; '.join(actions)}) did not give a solid: {problem}")
    distances = surface_distances(mesh, solid)
    report = RepairReport(
        label=label,
        problems=problems,
        actions=tuple(actions),
        method=method,
        volume_before=volume_before,
        volume_after=float(solid.volume),
        hausdorff=max(distances.to_input, distances.from_input),
        distance_to_input=distances.to_input,
        distance_from_input=distances.from_input,
        buried_area=distances.buried_area,
        added_area=added,
        seconds=time.perf_counter() - start,
    )
    return RepairResult(solid, report)


def _clean_in_place(mesh: trimesh.Trimesh) -> None:
    mesh.merge_vertices()
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.update_faces(mesh.unique_faces())
    mesh.remove_unreferenced_vertices()


def _open_edge_count(mesh: trimesh.Trimesh) -> int:
    return int(np.sum(_edge_counts(np.asarray(mesh.faces))[2] == 1))


def _edge_counts(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Directed edges (3F, 2), the index of each one's undirected edge, and each undirected edge's use count."""
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]).astype(np.int64)
    # one int64 key per undirected edge: np.unique on a 1-D array is far faster than on rows
    key = np.minimum(directed[:, 0], directed[:, 1]) * (int(faces.max(initial=0)) + 1) + np.maximum(directed[:, 0], directed[:, 1])
    _, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
    return directed, inverse.reshape(-1), counts


def diagnose(mesh: trimesh.Trimesh) -> MeshProblems:
    """MeshProblems of ``mesh`` (as it is: call after merging duplicate vertices)."""
    faces = np.asarray(mesh.faces)
    _, _, counts = _edge_counts(faces)
    open_edges, nonmanifold = int(np.sum(counts == 1)), int(np.sum(counts > 2))
    labels = trimesh.graph.connected_component_labels(mesh.face_adjacency, node_count=len(faces))
    parts = int(labels.max()) + 1 if len(labels) else 0
    closed = not open_edges and not nonmanifold
    consistent = bool(mesh.is_winding_consistent)
    inverted = closed and consistent and mesh.volume < 0
    crossings = len(crossing_face_pairs(mesh.vertices, faces))
    overlapping = 0
    if closed and consistent and parts > 1 and not crossings:
        overlapping = _nested_parts(mesh, labels, parts)
    return MeshProblems(
        open_edges=open_edges,
        nonmanifold_edges=nonmanifold,
        parts=parts,
        inconsistent_winding=not consistent,
        inverted=bool(inverted),
        self_intersections=crossings,
        overlapping_parts=overlapping,
    )


def _nested_parts(mesh: trimesh.Trimesh, labels: np.ndarray, parts: int) -> int:
    """Closed parts whose surfaces do not cross can still nest: a part wound the same way as the
    part around it counts its volume twice (a cavity is wound the other way, and is fine)."""
    nested = 0
    pieces = [mesh.submesh([np.flatnonzero(labels == k)], append=True) for k in range(parts)]
    signs = [np.sign(piece.volume) for piece in pieces]
    for k, piece in enumerate(pieces):
        probe = np.asarray(piece.vertices[:1], dtype=np.float64)
        for j, other in enumerate(pieces):
            if j == k or signs[j] != signs[k]:
                continue
            low, high = other.bounds
            if np.all(probe >= low) and np.all(probe <= high):
                # the parts do not cross, so one vertex tells whether this part lies inside the other
                if abs(winding_numbers(other.vertices, other.faces, probe)[0]) > 0.5:
                    nested += 1
                    break
    return nested


def _rebuild(mesh: trimesh.Trimesh, label: str):
    """Per-part hole fans, outward orientation, manifold3d union; the winding-number rebuild for
    what manifold3d cannot take. Returns (solid, actions, method, added_area)."""
    import manifold3d

    actions: list[str] = []
    work = mesh.copy()
    labels = trimesh.graph.connected_component_labels(work.face_adjacency, node_count=len(work.faces))
    pieces = [work.submesh([np.flatnonzero(labels == k)], append=True) for k in range(int(labels.max()) + 1)]
    solids, cavities, rebuild, sheets = [], [], [], []
    added_area, filled_loops = 0.0, 0
    for piece in pieces:
        trimesh.repair.fix_winding(piece)
        closed, loops, patch_area = _fill_boundary_loops(piece)
        if loops and patch_area > SHEET_FILL_FRACTION * piece.area:
            sheets.append((piece.area, patch_area))
            continue
        filled_loops += loops
        added_area += patch_area
        piece = closed
        if abs(piece.volume) <= 1e-9 * max(piece.area, 1e-30) ** 1.5:
            sheets.append((piece.area, 0.0))  # closed but flat: faces back to back
            continue
        inward = piece.volume < 0
        manifold = _as_manifold(piece, invert=inward)
        if manifold is None or len(crossing_face_pairs(piece.vertices, piece.faces)):
            if inward:
                piece.invert()
            rebuild.append(piece)
        elif inward:
            cavities.append(manifold)
        else:
            solids.append(manifold)
    if not solids and not cavities and not rebuild:
        area, patch = (sum(values) for values in zip(*sheets))
        if patch == 0:
            raise ValueError(f"{label}: the mesh encloses no volume (closed but flat: faces back to back); a solid is needed")
        raise ValueError(
            f"{label}: the mesh is an open sheet and has no inside: closing its boundary would add "
            f"{patch:.3g} m^2 of invented surface to {area:.3g} m^2 of its own (more than "
            f"{SHEET_FILL_FRACTION:.0%}), so the solid would be mostly made up; a closed surface is "
            "needed, e.g. give the sheet a thickness (solidify) in a modelling tool and export the closed model"
        )
    if filled_loops:
        actions.append(f"closed {filled_loops} boundary loop{'s' if filled_loops != 1 else ''} ({added_area * 1e4:.3g} cm^2 of patches)")
    if sheets:
        actions.append(f"dropped {len(sheets)} part{'s' if len(sheets) != 1 else ''} with no inside (open sheets)")
    method = "union"
    if rebuild:
        method = "winding"
        soup = trimesh.util.concatenate(rebuild)
        rebuilt = winding_remesh(soup.vertices, soup.faces)
        solids.append(rebuilt)
        actions.append(
            f"rebuilt {len(rebuild)} part{'s' if len(rebuild) != 1 else ''} (crossing or shared-edge faces) "
            f"from the generalized winding number on a {WINDING_RESOLUTION}-cell grid"
        )
    # a part wound inwards that lies inside the others is a cavity; elsewhere it is a flipped part
    union = manifold3d.Manifold.batch_boolean(solids, manifold3d.OpType.Add) if solids else manifold3d.Manifold()
    flipped = 0
    for outward in cavities:
        inside = (union ^ outward).volume() if solids else 0.0
        if inside > 0.5 * outward.volume():
            union = union - outward
        else:
            union = union + outward
            flipped += 1
    if flipped:
        actions.append(f"turned {flipped} inward-wound part{'s' if flipped != 1 else ''} outward")
    if len(solids) + flipped > 1:
        actions.append(f"united {len(solids) + flipped} parts into one solid (manifold3d)")
    if len(cavities) > flipped:
        kept = len(cavities) - flipped
        actions.append(f"kept {kept} inward-wound part{'s' if kept != 1 else ''} inside as cavit{'ies' if kept != 1 else 'y'}")
    if union.status() != manifold3d.Error.NoError or union.volume() <= 0:
        raise ValueError(f"{label}: repair did not give a solid (manifold3d: {union.status()}); the mesh has no clear inside")
    return _to_trimesh(union), actions, method, added_area


def _merge_close_vertices(mesh: trimesh.Trimesh, tolerance: float) -> None:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    pairs = cKDTree(mesh.vertices).query_pairs(tolerance, output_type="ndarray")
    if not len(pairs):
        return
    count = len(mesh.vertices)
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(count, count))
    _, group = connected_components(graph, directed=False)
    # every vertex of a group moves onto the group's first (its coordinates unchanged)
    first = np.full(group.max() + 1, count)
    np.minimum.at(first, group, np.arange(count))
    mesh.faces = first[group][np.asarray(mesh.faces)]
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.update_faces(mesh.unique_faces())
    mesh.remove_unreferenced_vertices()


def _fill_boundary_loops(piece: trimesh.Trimesh) -> tuple[trimesh.Trimesh, int, float]:
    """Closes every boundary loop with a fan from the loop's centroid (one triangle for a loop of
    three). The fan's triangles run each boundary edge backwards, so the winding stays
    consistent. Returns (closed piece, loops, patch area m^2)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    faces = np.asarray(piece.faces)
    directed, inverse, counts = _edge_counts(faces)
    boundary = directed[counts[inverse] == 1]
    if not len(boundary):
        return piece, 0, 0.0
    count = len(piece.vertices)
    graph = coo_matrix((np.ones(len(boundary)), (boundary[:, 0], boundary[:, 1])), shape=(count, count))
    _, loop_of_vertex = connected_components(graph, directed=False)
    loop = loop_of_vertex[boundary[:, 0]]
    loop_ids, loop = np.unique(loop, return_inverse=True)
    vertices = np.asarray(piece.vertices, dtype=np.float64)
    new_vertices, new_faces = [], []
    for k in range(len(loop_ids)):
        edges = boundary[loop == k]
        if len(edges) == 3 and len(np.unique(edges)) == 3:
            a, b = edges[0]
            (c,) = set(edges.ravel()) - {a, b}
            new_faces.append([[b, a, c]])
            continue
        centre = count + len(new_vertices)
        new_vertices.append(vertices[np.unique(edges)].mean(axis=0))
        new_faces.append(np.column_stack([edges[:, 1], edges[:, 0], np.full(len(edges), centre)]))
    all_vertices = np.concatenate([vertices, np.reshape(new_vertices, (-1, 3))])
    patch = np.concatenate(new_faces)
    patched = trimesh.Trimesh(all_vertices, np.concatenate([faces, patch]), process=False)
    patch_area = float(patched.area_faces[len(faces):].sum())
    return patched, len(loop_ids), patch_area


def _as_manifold(piece: trimesh.Trimesh, invert: bool = False):
    """``manifold3d.Manifold`` of a closed piece, or None when manifold3d refuses it."""
    import manifold3d

    faces = np.asarray(piece.faces, dtype=np.uint32)
    if invert:
        faces = faces[:, ::-1]
    solid = manifold3d.Manifold(
        manifold3d.Mesh(
            vert_properties=np.ascontiguousarray(piece.vertices, dtype=np.float32),
            tri_verts=np.ascontiguousarray(faces),
        )
    )
    return solid if solid.status() == manifold3d.Error.NoError and not solid.is_empty() else None


def _to_trimesh(solid) -> trimesh.Trimesh:
    data = solid.to_mesh()
    # manifold3d's output is already one indexed manifold; trimesh's merging would fuse the
    # near-coincident vertices a level set snaps together and leave degenerate faces
    return trimesh.Trimesh(
        np.asarray(data.vert_properties, dtype=np.float64)[:, :3],
        np.asarray(data.tri_verts, dtype=np.int64),
        process=False,
    )


def crossing_face_pairs(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Pairs of faces that share no vertex and cross: an edge of one passes through the inside
    of the other. Touching (an edge ending on a face, coplanar faces) is not crossing.

    Args:
        vertices: (V, 3) float64. faces: (F, 3) int.

    Returns:
        (P, 2) int64 face index pairs, i < j.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    triangles = vertices[faces]
    low, high = triangles.min(axis=1), triangles.max(axis=1)
    first, second = _overlapping_boxes(low, high)
    shared = (faces[first][:, :, None] == faces[second][:, None, :]).any(axis=(1, 2))
    first, second = first[~shared], second[~shared]
    if not len(first):
        return np.zeros((0, 2), dtype=np.int64)
    scale = float(np.linalg.norm(vertices.max(axis=0) - vertices.min(axis=0)))
    hit = np.zeros(len(first), dtype=bool)
    for a, b in ((first, second), (second, first)):
        for i, j in ((0, 1), (1, 2), (2, 0)):
            hit |= _segment_crosses_triangle(triangles[a, i], triangles[a, j], triangles[b], scale)
    pairs = np.sort(np.column_stack([first[hit], second[hit]]), axis=1)
    return np.unique(pairs, axis=0)


def _overlapping_boxes(low: np.ndarray, high: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pairs (i < j) of axis-aligned boxes that overlap or touch, by a uniform grid whose cell is
    the typical box size: every box goes into each cell it covers, pairs come from shared cells
    (one sort, no Python loop over boxes). low, high: (N, 3) float64. Returns two (P,) int64."""
    count = len(low)
    size = BROAD_PHASE_CELL * float(np.median((high - low).max(axis=1)))
    span = float((high.max(axis=0) - low.min(axis=0)).max())
    cell = max(size, span * 1e-6, 1e-300)
    origin = low.min(axis=0)
    while True:
        first_cell = np.floor((low - origin) / cell).astype(np.int64)
        last_cell = np.floor((high - origin) / cell).astype(np.int64)
        widths = last_cell - first_cell + 1
        per_box = widths.prod(axis=1)
        if per_box.sum() <= 64 * count + 1024:
            break
        cell *= 2  # a few huge boxes would fill too many cells: coarser cells
    box = np.repeat(np.arange(count), per_box)
    local = np.arange(int(per_box.sum())) - np.repeat(np.cumsum(per_box) - per_box, per_box)
    w = widths[box]
    offset = np.column_stack([local // (w[:, 1] * w[:, 2]), (local // w[:, 2]) % w[:, 1], local % w[:, 2]])
    coords = first_cell[box] + offset
    dims = last_cell.max(axis=0) + 1
    key = (coords[:, 0] * dims[1] + coords[:, 1]) * dims[2] + coords[:, 2]
    order = np.argsort(key, kind="stable")
    key, box, coords = key[order], box[order], coords[order]
    group_end = np.searchsorted(key, key, side="right")
    later = group_end - np.arange(len(key)) - 1  # entries after this one in its cell
    entry = np.repeat(np.arange(len(key)), later)
    other = entry + 1 + np.arange(int(later.sum())) - np.repeat(np.cumsum(later) - later, later)
    first, second = box[entry], box[other]
    # two boxes share every cell of their overlap; count the pair only in its lowest corner cell
    lowest = np.all(coords[entry] == np.maximum(first_cell[first], first_cell[second]), axis=1)
    first, second = first[lowest], second[lowest]
    keep = np.all((low[first] <= high[second]) & (low[second] <= high[first]), axis=1)
    first, second = first[keep], second[keep]
    return np.minimum(first, second), np.maximum(first, second)


def _segment_crosses_triangle(p: np.ndarray, q: np.ndarray, triangle: np.ndarray, scale: float) -> np.ndarray:
    """Moller-Trumbore for segments p->q (N, 3) against triangles (N, 3, 3), strictly inside both
    (a relative margin keeps touching contacts out)."""
    a, b, c = triangle[:, 0], triangle[:, 1], triangle[:, 2]
    e1, e2, d = b - a, c - a, q - p
    h = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, h)
    usable = np.abs(det) > 1e-12 * scale**3
    inv = np.where(usable, 1.0 / np.where(usable, det, 1.0), 0.0)
    s = p - a
    u = inv * np.einsum("ij,ij->i", s, h)
    qv = np.cross(s, e1)
    v = inv * np.einsum("ij,ij->i", d, qv)
    t = inv * np.einsum("ij,ij->i", e2, qv)
    margin = 1e-7
    return usable & (u > margin) & (v > margin) & (u + v < 1 - margin) & (t > margin) & (t < 1 - margin)


def winding_numbers(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray, chunk: int = 2**22) -> np.ndarray:
    """Generalized winding number of a triangle soup at points (1 inside a closed outward
    surface, 0 outside, in between near holes): the sum of the faces' signed solid angles / 4 pi
    (Van Oosterom & Strackee).

    Args:
        vertices: (V, 3) float64. faces: (F, 3) int. points: (N, 3) float64.

    Returns:
        (N,) float64.
    """
    triangles = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)]
    points = np.asarray(points, dtype=np.float64)
    result = np.zeros(len(points))
    step = max(1, chunk // max(len(triangles), 1))
    for begin in range(0, len(points), step):
        rel = triangles[None] - points[begin : begin + step, None, None]  # (n, F, 3, 3)
        lengths = np.linalg.norm(rel, axis=3)
        a, b, c = rel[:, :, 0], rel[:, :, 1], rel[:, :, 2]
        numerator = np.einsum("nfi,nfi->nf", a, np.cross(b, c))
        la, lb, lc = lengths[:, :, 0], lengths[:, :, 1], lengths[:, :, 2]
        denominator = (
            la * lb * lc
            + np.einsum("nfi,nfi->nf", a, b) * lc
            + np.einsum("nfi,nfi->nf", b, c) * la
            + np.einsum("nfi,nfi->nf", c, a) * lb
        )
        result[begin : begin + step] = np.arctan2(numerator, denominator).sum(axis=1) / (2 * np.pi)
    return result


def clustered_winding_numbers(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray, cell: float) -> np.ndarray:
    """``winding_numbers`` with the far field approximated (Barill et al. 2018, first order):
    faces are grouped into cubes of side ``cell``; a group seen from farther than twice its
    radius counts as one dipole (its summed area vector at its centre), nearer points get the
    exact sum. Within about 1e-2 of the exact value away from the surface, exact near it.

    Args:
        vertices: (V, 3) float64. faces: (F, 3) int. points: (N, 3) float64. cell: metres.

    Returns:
        (N,) float64.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces)
    points = np.asarray(points, dtype=np.float64)
    triangles = vertices[faces]
    centres = triangles.mean(axis=1)
    area_vectors = 0.5 * np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    areas = np.linalg.norm(area_vectors, axis=1) + 1e-300
    keys = np.floor((centres - centres.min(axis=0)) / cell).astype(np.int64)
    _, cluster = np.unique(keys, axis=0, return_inverse=True)
    cluster = cluster.reshape(-1)
    order = np.argsort(cluster, kind="stable")
    starts = np.searchsorted(cluster[order], np.arange(cluster.max() + 2))
    result = np.zeros(len(points))
    for k in range(len(starts) - 1):
        members = order[starts[k] : starts[k + 1]]
        centre = (centres[members] * areas[members, None]).sum(axis=0) / areas[members].sum()
        radius = float(np.linalg.norm(triangles[members] - centre, axis=2).max())
        offset = centre - points
        distance = np.linalg.norm(offset, axis=1)
        near = distance < 2 * radius
        far = ~near
        dipole = area_vectors[members].sum(axis=0)
        result[far] += offset[far] @ dipole / (4 * np.pi * distance[far] ** 3)
        if near.any():
            result[near] += winding_numbers(vertices, faces[members], points[near])
    return result


def winding_remesh(vertices: np.ndarray, faces: np.ndarray, resolution: int = WINDING_RESOLUTION):
    """The solid where the generalized winding number of the soup exceeds 1/2, as a
    ``manifold3d.Manifold`` (marching tetrahedra on a grid of ``resolution`` cells along the
    longest side). The winding number is evaluated exactly on grid nodes next to the surface;
    every region of the grid the surface does not cross takes it from a few of its nodes (all
    of them where those disagree, as in a region that leaks through a hole).
    """
    import manifold3d
    from scipy import ndimage

    vertices = np.asarray(vertices, dtype=np.float64)
    low, high = vertices.min(axis=0), vertices.max(axis=0)
    pitch = float((high - low).max()) / resolution
    origin = low - 2 * pitch
    shape = np.ceil((high - low) / pitch).astype(int) + 5
    soup = trimesh.Trimesh(vertices, faces, process=False)
    count = int(np.ceil(soup.area / (pitch / 2) ** 2))
    samples, _ = trimesh.sample.sample_surface(soup, max(count, 1), seed=0)
    cell = np.floor((np.concatenate([samples, vertices]) - origin) / pitch).astype(int)
    band = np.zeros(shape, dtype=bool)
    for corner in np.ndindex(2, 2, 2):
        index = np.clip(cell + corner, 0, shape - 1)
        band[index[:, 0], index[:, 1], index[:, 2]] = True
    values = np.zeros(shape)
    nodes = np.argwhere(band)
    values[band] = clustered_winding_numbers(vertices, faces, origin + nodes * pitch, 8 * pitch)
    regions, region_count = ndimage.label(~band)
    # the nodes of each region the surface does not cross, grouped by one sort
    order = np.argsort(regions, axis=None, kind="stable")
    starts = np.searchsorted(regions.ravel()[order], np.arange(region_count + 2))
    rng = np.random.default_rng(0)
    flat = values.reshape(-1)
    for region in range(1, region_count + 1):
        members = order[starts[region] : starts[region + 1]]
        probe = members[rng.choice(len(members), size=min(16, len(members)), replace=False)]
        probed = clustered_winding_numbers(vertices, faces, origin + np.column_stack(np.unravel_index(probe, shape)) * pitch, 8 * pitch)
        if np.all(probed > 0.5) or np.all(probed <= 0.5):
            flat[members] = float(np.median(probed))
        else:
            flat[members] = clustered_winding_numbers(vertices, faces, origin + np.column_stack(np.unravel_index(members, shape)) * pitch, 8 * pitch)
    grid = (values - 0.5).tolist()
    top = shape - 1

    def level(x: float, y: float, z: float) -> float:
        # trilinear interpolation of the winding number on the grid (positive inside)
        fx, fy, fz = (x - origin[0]) / pitch, (y - origin[1]) / pitch, (z - origin[2]) / pitch
        i, j, k = min(max(int(fx), 0), top[0] - 1), min(max(int(fy), 0), top[1] - 1), min(max(int(fz), 0), top[2] - 1)
        u, v, w = min(max(fx - i, 0.0), 1.0), min(max(fy - j, 0.0), 1.0), min(max(fz - k, 0.0), 1.0)
        g0, g1 = grid[i], grid[i + 1]
        c00 = g0[j][k] * (1 - w) + g0[j][k + 1] * w
        c01 = g0[j + 1][k] * (1 - w) + g0[j + 1][k + 1] * w
        c10 = g1[j][k] * (1 - w) + g1[j][k + 1] * w
        c11 = g1[j + 1][k] * (1 - w) + g1[j + 1][k + 1] * w
        return (c00 * (1 - v) + c01 * v) * (1 - u) + (c10 * (1 - v) + c11 * v) * u

    bounds = [*(origin + pitch), *(origin + (shape - 2) * pitch)]
    solid = manifold3d.Manifold.level_set(level, bounds, pitch)
    return solid


@dataclass(frozen=True)
class SurfaceDistances:
    """``to_input``: m, the farthest sample of the result's surface from the input's surface;
    ``from_input``: m, the farthest sample of the input's surface from the result's, among those
    not buried inside the result; ``buried_area``: m^2 of input surface inside the result."""

    to_input: float
    from_input: float
    buried_area: float


def surface_distances(source: trimesh.Trimesh, result: trimesh.Trimesh, samples: int = 20000) -> SurfaceDistances:
    """Directed Hausdorff distances between two surfaces by point sampling (their vertices plus
    ``samples`` area-uniform points each), with nearest points from the compiled core."""
    from pykin_grasp import geometry

    def points_of(mesh):
        sampled, _ = trimesh.sample.sample_surface(mesh, samples, seed=0)
        return np.concatenate([np.asarray(mesh.vertices, dtype=np.float64), sampled])

    source_core = geometry.Mesh(np.asarray(source.vertices, dtype=np.float64), np.asarray(source.faces, dtype=np.int64))
    result_core = geometry.Mesh(np.asarray(result.vertices, dtype=np.float64), np.asarray(result.faces, dtype=np.int64))
    to_input = float(source_core.closest_points(points_of(result)).distances.max())
    from_points = points_of(source)
    signed = result_core.signed_distance(from_points)
    # input surface deeper inside the result than the result strays from the input is buried
    # (inner walls of a union), not a deviation
    depth = max(to_input, 1e-6 * float(np.linalg.norm(result.extents)))
    exposed = signed >= -depth
    from_input = float(np.abs(signed[exposed]).max()) if exposed.any() else 0.0
    sampled_only = signed[len(source.vertices):]
    buried_area = float(source.area * np.mean(sampled_only < -depth))
    return SurfaceDistances(to_input=to_input, from_input=from_input, buried_area=buried_area)
