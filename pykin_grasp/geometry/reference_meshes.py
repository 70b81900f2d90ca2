"""The meshes the geometry tests and benchmarks measure on, built from manifold3d booleans so
that they are exactly watertight: a mug (about 14.7k triangles) and a closed hand-sized mesh
(palm, four fingers and a thumb as capsules, 775 vertices — the size of a MANO hand).

Each builder returns the ``manifold3d.Manifold`` (for exact reference volumes) and can be
turned into arrays with :func:`to_arrays`; :func:`sliver_box` (a box tiled with sliver
triangles, the kind scans and CAD exports are full of) returns arrays directly. Units are
metres.
"""

from __future__ import annotations

import numpy as np


def to_arrays(solid) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3) float64, faces (F, 3) int64) of a ``manifold3d.Manifold``."""
    mesh = solid.to_mesh()
    return (
        np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3].copy(),
        np.asarray(mesh.tri_verts, dtype=np.int64).copy(),
    )


def mug(circular_segments: int = 110, refinement: int = 2):
    """A mug 9.5 cm tall, 8 cm across, 4 mm walls, with a ring handle on +x.

    The body is a cylinder minus a cylinder, the handle a torus; ``refine`` splits every edge
    ``refinement`` times (about 14.7k triangles with the defaults).
    """
    from manifold3d import CrossSection, Manifold

    outer = Manifold.cylinder(0.095, 0.04, circular_segments=circular_segments)
    inner = Manifold.cylinder(0.095, 0.036, circular_segments=circular_segments).translate(
        [0.0, 0.0, 0.006]
    )
    ring = Manifold.revolve(
        CrossSection.circle(0.006, circular_segments=24).translate([0.028, 0.0]),
        circular_segments=circular_segments // 2,
    )
    handle = ring.rotate([90.0, 0.0, 0.0]).translate([0.045, 0.0, 0.05])
    return ((outer - inner) + handle).refine(refinement)


def _capsule(start, end, radius: float, circular_segments: int):
    from manifold3d import Manifold

    ball = Manifold.sphere(radius, circular_segments=circular_segments)
    return Manifold.batch_hull([ball.translate(list(start)), ball.translate(list(end))])


def hand_proxy(circular_segments: int = 24):
    """A closed, hand-sized solid: a flattened palm capsule, four finger capsules along +x and a
    thumb, unioned (775 vertices, 1546 triangles with the defaults). About 14 cm long."""
    from manifold3d import Manifold, OpType

    palm = _capsule((0.0, -0.03, 0.0), (0.0, 0.03, 0.0), 0.02, circular_segments).scale(
        [1.0, 1.0, 0.6]
    )
    parts = [palm]
    for y in (-0.03, -0.01, 0.01, 0.03):
        parts.append(_capsule((0.0, y, 0.0), (0.09, y, 0.0), 0.009, circular_segments))
    parts.append(_capsule((0.0, -0.04, 0.0), (0.05, -0.07, 0.0), 0.01, circular_segments))
    return Manifold.batch_boolean(parts, OpType.Add)


def sliver_box(
    size=(0.1, 0.08, 0.06), chain: int = 40, inset: float = 1e-7, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """A watertight, outward-wound box centred on the origin whose every face is a fan of
    sliver triangles: a chain of ``chain`` points ``inset`` metres inside the face along one
    edge, fanned from the opposite corner, and the thin strip between chain and edge fanned
    from the edge's first corner (492 faces with the defaults). Its surface is exactly the
    box's, so the box's analytic distance is an exact reference.

    Returns:
        (vertices (V, 3) float64, faces (F, 3) int64).
    """
    size = np.asarray(size, dtype=np.float64)
    rng = np.random.default_rng(seed)
    corners = np.array([[x, y, z] for z in (0, 1) for y in (0, 1) for x in (0, 1)], float)
    corners = (corners - 0.5) * size
    # Each face as P0, P1, P2, P3, counter-clockwise seen from outside.
    quads = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)]
    vertices, faces = list(corners), []
    for i0, i1, i2, i3 in quads:
        p0, p1, p3 = corners[i0], corners[i1], corners[i3]
        inward = (p3 - p0) / np.linalg.norm(p3 - p0)
        chain_ids = []
        for t in np.sort(rng.uniform(0.02, 0.98, chain)):
            chain_ids.append(len(vertices))
            vertices.append(p0 + (p1 - p0) * t + inward * inset)
        ring = [i0, *chain_ids, i1]
        faces += [(a, b, i3) for a, b in zip(ring[:-1], ring[1:])]
        faces.append((i1, i2, i3))
        faces.append((i0, i1, chain_ids[-1]))
        backwards = chain_ids[::-1]
        faces += [(i0, a, b) for a, b in zip(backwards[:-1], backwards[1:])]
    return np.array(vertices), np.array(faces, dtype=np.int64)
