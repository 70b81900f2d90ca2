"""The meshes the geometry tests and benchmarks measure on, built from manifold3d booleans so
that they are exactly watertight: a mug (about 14.7k triangles) and a closed hand-sized mesh
(palm, four fingers and a thumb as capsules, 775 vertices — the size of a MANO hand).

Each builder returns the ``manifold3d.Manifold`` (for exact reference volumes) and can be
turned into arrays with :func:`to_arrays`. Units are metres.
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
