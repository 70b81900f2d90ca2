"""Procedural everyday objects, built as exact solids with manifold3d booleans.

Every builder takes a ``numpy.random.Generator`` and returns a watertight ``manifold3d.Manifold``
in metres, in the object frame: z up, resting on z = 0 (lowest point at z = 0), centred on the
z axis by its bounding box. The generator varies sizes and proportions within the range a real
object of that kind has; ``ObjectSpec.extent_range`` states that range so tests can hold the
builders to it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import manifold3d
import numpy as np

Manifold = manifold3d.Manifold

# Enough segments that sampled surface points lie close to the ideal round surface (chord error
# under 0.3 mm at a 4 cm radius) while keeping meshes at a few thousand triangles, so geometry
# queries in the grasp optimisation stay cheap.
ROUND_SEGMENTS = 48


@dataclass(frozen=True)
class ObjectSpec:
    """One kind of object in the library.

    Attributes:
        name: the name ``objects.load`` accepts.
        build: ``rng -> Manifold`` in the object frame, metres.
        extent_range: ``((min_x, min_y, min_z), (max_x, max_y, max_z))`` bounding-box extents (m)
            that every seed must stay within.
        description: what it models, with its nominal size.
    """

    name: str
    build: Callable[[np.random.Generator], Manifold]
    extent_range: tuple[tuple[float, float, float], tuple[float, float, float]]
    description: str


def _vary(rng: np.random.Generator, nominal: float, spread: float = 0.12) -> float:
    """A size around ``nominal`` (m), uniform within +-``spread`` (relative)."""
    return float(nominal * rng.uniform(1.0 - spread, 1.0 + spread))


def _revolve(profile_rz: list[tuple[float, float]]) -> Manifold:
    """Solid of revolution about z of a closed (r, z) polygon (counter-clockwise, r >= 0)."""
    section = manifold3d.CrossSection([np.asarray(profile_rz, dtype=np.float64)])
    return section.revolve(circular_segments=ROUND_SEGMENTS)


def _torus(major_radius: float, minor_radius: float) -> Manifold:
    """Torus about z, centred at the origin."""
    angles = np.linspace(0.0, 2.0 * np.pi, 24, endpoint=False)
    circle = np.stack(
        [major_radius + minor_radius * np.cos(angles), minor_radius * np.sin(angles)], axis=1
    )
    return manifold3d.CrossSection([circle]).revolve(circular_segments=ROUND_SEGMENTS)


def _rest_on_ground(solid: Manifold) -> Manifold:
    """``solid`` moved along z so that its lowest point is at z = 0 (the object frame's floor)."""
    lowest = solid.bounding_box()[2]
    return solid.translate((0.0, 0.0, -lowest))


def _cylinder_along(axis: str, length: float, radius: float) -> Manifold:
    """Cylinder of ``length`` along ``axis`` ('x' or 'y'), centred at the origin."""
    cylinder = Manifold.cylinder(length, radius, circular_segments=ROUND_SEGMENTS, center=True)
    if axis == "x":
        return cylinder.rotate((0.0, 90.0, 0.0))
    if axis == "y":
        return cylinder.rotate((90.0, 0.0, 0.0))
    return cylinder


def mug(rng: np.random.Generator) -> Manifold:
    """A coffee mug, about 9.5 cm tall and 8 cm across, with a ring handle on +x."""
    radius = _vary(rng, 0.040, 0.10)
    height = _vary(rng, 0.095, 0.12)
    wall = 0.004
    body = Manifold.cylinder(height, radius, circular_segments=ROUND_SEGMENTS)
    cavity = Manifold.cylinder(height, radius - wall, circular_segments=ROUND_SEGMENTS).translate(
        (0.0, 0.0, 0.006)
    )
    handle_radius = _vary(rng, 0.026, 0.12) * height / 0.095
    handle_thickness = 0.0055
    # The ring stands in the xz plane; its inner half is buried in the wall so the union is clean.
    handle = _torus(handle_radius, handle_thickness).rotate((90.0, 0.0, 0.0))
    handle = handle.translate((radius - 0.004, 0.0, height * 0.52))
    return (body + handle) - cavity


def bottle(rng: np.random.Generator) -> Manifold:
    """A drink bottle, about 24 cm tall: body, rounded shoulder, neck and cap."""
    radius = _vary(rng, 0.035, 0.12)
    body_height = _vary(rng, 0.15, 0.12)
    shoulder = _vary(rng, 0.045, 0.15)
    neck_radius = _vary(rng, 0.013, 0.10)
    neck_height = _vary(rng, 0.035, 0.15)
    cap_radius = neck_radius + 0.002
    cap_height = 0.018
    shoulder_arc = [
        (neck_radius + (radius - neck_radius) * np.cos(t), body_height + shoulder * np.sin(t))
        for t in np.linspace(0.0, np.pi / 2, 10)
    ]
    top = body_height + shoulder + neck_height
    profile = [(0.0, 0.0), (radius - 0.004, 0.0), (radius, 0.004)]
    profile += shoulder_arc
    profile += [(neck_radius, top), (cap_radius, top), (cap_radius, top + cap_height)]
    profile += [(0.0, top + cap_height)]
    return _revolve(profile)


def wine_glass(rng: np.random.Generator) -> Manifold:
    """A wine glass, about 19 cm tall: foot, stem and an open bowl."""
    foot_radius = _vary(rng, 0.036, 0.10)
    stem_radius = _vary(rng, 0.0045, 0.10)
    stem_height = _vary(rng, 0.075, 0.15)
    bowl_radius = _vary(rng, 0.042, 0.10)
    bowl_height = _vary(rng, 0.105, 0.10)
    wall = 0.003
    base = stem_height + 0.004
    outer = [
        (bowl_radius * np.sin(t) ** 0.8, base + bowl_height * (1.0 - np.cos(t)) / (1.0 - np.cos(1.9)))
        for t in np.linspace(0.05, 1.9, 14)
    ]
    rim_z = outer[-1][1]
    outer = [(r, min(z, rim_z)) for r, z in outer]
    inner = [(max(r - wall, 0.0), z + wall) for r, z in outer[::-1] if z + wall < rim_z]
    profile = [(0.0, 0.0), (foot_radius, 0.0), (foot_radius, 0.003), (stem_radius, 0.006)]
    profile += [(stem_radius, stem_height)]
    profile += outer + [(outer[-1][0] - wall, rim_z)] + inner + [(0.0, inner[-1][1])]
    return _revolve(profile)


def bowl(rng: np.random.Generator) -> Manifold:
    """A cereal bowl, about 15 cm across and 6.5 cm deep, on a foot ring."""
    radius = _vary(rng, 0.075, 0.12)
    depth = _vary(rng, 0.062, 0.12)
    wall = 0.004
    foot = 0.006
    outer = [
        (radius * np.sin(t), foot + depth * (1.0 - np.cos(t)))
        for t in np.linspace(0.35, np.pi / 2, 12)
    ]
    inner = [(max(r - wall, 0.0), z + wall) for r, z in outer[::-1]]
    rim = outer[-1][1]
    profile = [(0.0, 0.0), (outer[0][0], 0.0)] + outer
    profile += [(outer[-1][0] - wall, rim)] + inner[1:] + [(0.0, foot + wall + 0.002)]
    return _revolve(profile)


def box(rng: np.random.Generator) -> Manifold:
    """A small carton (tea box), about 12 x 7 x 16 cm."""
    size = (_vary(rng, 0.12, 0.15), _vary(rng, 0.07, 0.15), _vary(rng, 0.16, 0.15))
    return Manifold.cube(size, center=True).translate((0.0, 0.0, size[2] / 2))


def can(rng: np.random.Generator) -> Manifold:
    """A drink can, about 6.6 cm across and 12 cm tall, with a recessed lid."""
    radius = _vary(rng, 0.033, 0.08)
    height = _vary(rng, 0.122, 0.10)
    body = _revolve(
        [(0.0, 0.0), (radius - 0.006, 0.0), (radius, 0.008), (radius, height - 0.01),
         (radius - 0.004, height), (0.0, height)]
    )
    recess = Manifold.cylinder(0.004, radius - 0.007, circular_segments=ROUND_SEGMENTS)
    return body - recess.translate((0.0, 0.0, height - 0.003))


def apple(rng: np.random.Generator) -> Manifold:
    """An apple, about 8 cm across: a slightly flattened sphere with a stem."""
    radius = _vary(rng, 0.040, 0.12)
    flatten = rng.uniform(0.85, 0.95)
    sphere = Manifold.sphere(radius, circular_segments=ROUND_SEGMENTS).scale((1.0, 1.0, flatten))
    stem = Manifold.cylinder(0.018, 0.0025, circular_segments=12).translate(
        (0.0, 0.0, radius * flatten - 0.006)
    )
    return (sphere + stem).translate((0.0, 0.0, radius * flatten))


def donut(rng: np.random.Generator) -> Manifold:
    """A ring doughnut, about 10 cm across and 3.5 cm thick."""
    tube = _vary(rng, 0.0175, 0.12)
    major = _vary(rng, 0.033, 0.12)
    return _torus(major, tube).translate((0.0, 0.0, tube))


def hammer(rng: np.random.Generator) -> Manifold:
    """A claw hammer lying on its side: a 30 cm handle along x, the head across it along y."""
    length = _vary(rng, 0.30, 0.10)
    handle_radius = _vary(rng, 0.014, 0.10)
    head_length = _vary(rng, 0.11, 0.10)
    head_size = _vary(rng, 0.028, 0.10)
    handle = _cylinder_along("x", length, handle_radius)
    head = Manifold.cube((head_size, head_length, head_size), center=True).translate(
        (length / 2 - head_size / 2, 0.0, 0.0)
    )
    face = _cylinder_along("y", 0.02, head_size * 0.55).translate(
        (length / 2 - head_size / 2, head_length / 2, 0.0)
    )
    solid = handle + head + face
    return _rest_on_ground(solid)


def camera(rng: np.random.Generator) -> Manifold:
    """A compact system camera, about 12 x 7 x 8 cm with a lens sticking out towards -y."""
    width = _vary(rng, 0.12, 0.10)
    depth = _vary(rng, 0.045, 0.12)
    height = _vary(rng, 0.078, 0.10)
    lens_radius = _vary(rng, 0.030, 0.10)
    lens_length = _vary(rng, 0.045, 0.20)
    body = Manifold.cube((width, depth, height), center=True).translate((0.0, 0.0, height / 2))
    lens = _cylinder_along("y", lens_length, lens_radius).translate(
        (0.0, -depth / 2 - lens_length / 2 + 0.002, height * 0.5)
    )
    grip = Manifold.cube((0.025, 0.018, height * 0.85), center=True).translate(
        (width / 2 - 0.0125, -depth / 2 - 0.007, height * 0.425)
    )
    return body + lens + grip


def toothpaste(rng: np.random.Generator) -> Manifold:
    """A toothpaste tube lying down: 18 cm long along x, round cap end, flat crimped end."""
    length = _vary(rng, 0.17, 0.10)
    radius = _vary(rng, 0.018, 0.12)
    crimp_width = radius * np.pi * 0.95
    round_end = _cylinder_along("x", 0.002, radius).translate((-length / 2 + 0.001, 0.0, 0.0))
    flat_end = Manifold.cube((0.012, crimp_width, 0.003), center=True).translate(
        (length / 2 - 0.006, 0.0, 0.0)
    )
    tube = Manifold.batch_hull([round_end, flat_end])
    cap = _cylinder_along("x", 0.022, radius * 0.7).translate((-length / 2 - 0.011 + 0.001, 0.0, 0.0))
    solid = tube + cap
    return _rest_on_ground(solid)


def binoculars(rng: np.random.Generator) -> Manifold:
    """Binoculars lying flat: two 13 cm barrels along y joined by a hinge bridge."""
    barrel_radius = _vary(rng, 0.028, 0.10)
    barrel_length = _vary(rng, 0.13, 0.10)
    spacing = _vary(rng, 0.068, 0.08)
    eyepiece_radius = barrel_radius * 0.65
    barrels = Manifold()
    for side in (-1.0, 1.0):
        barrel = _cylinder_along("y", barrel_length, barrel_radius).translate((side * spacing / 2, 0.0, 0.0))
        eyepiece = _cylinder_along("y", 0.025, eyepiece_radius).translate(
            (side * spacing / 2, -barrel_length / 2 - 0.0115, 0.0)
        )
        barrels = barrels + barrel + eyepiece
    bridge = Manifold.cube((spacing, barrel_length * 0.55, barrel_radius * 0.9), center=True)
    solid = barrels + bridge
    return _rest_on_ground(solid)


LIBRARY: dict[str, ObjectSpec] = {
    spec.name: spec
    for spec in [
        ObjectSpec("mug", mug, ((0.08, 0.065, 0.08), (0.135, 0.095, 0.11)), mug.__doc__ or ""),
        ObjectSpec("bottle", bottle, ((0.06, 0.06, 0.19), (0.08, 0.08, 0.30)), bottle.__doc__ or ""),
        ObjectSpec("wine_glass", wine_glass, ((0.06, 0.06, 0.14), (0.10, 0.10, 0.22)), wine_glass.__doc__ or ""),
        ObjectSpec("bowl", bowl, ((0.12, 0.12, 0.055), (0.175, 0.175, 0.085)), bowl.__doc__ or ""),
        ObjectSpec("box", box, ((0.10, 0.059, 0.136), (0.138, 0.081, 0.184)), box.__doc__ or ""),
        ObjectSpec("can", can, ((0.06, 0.06, 0.109), (0.072, 0.072, 0.135)), can.__doc__ or ""),
        ObjectSpec("apple", apple, ((0.07, 0.07, 0.065), (0.09, 0.09, 0.10)), apple.__doc__ or ""),
        ObjectSpec("donut", donut, ((0.08, 0.08, 0.03), (0.115, 0.115, 0.04)), donut.__doc__ or ""),
        ObjectSpec("hammer", hammer, ((0.27, 0.098, 0.025), (0.33, 0.135, 0.035)), hammer.__doc__ or ""),
        ObjectSpec("camera", camera, ((0.108, 0.07, 0.07), (0.132, 0.14, 0.086)), camera.__doc__ or ""),
        ObjectSpec("toothpaste", toothpaste, ((0.165, 0.045, 0.03), (0.215, 0.065, 0.042)), toothpaste.__doc__ or ""),
        ObjectSpec("binoculars", binoculars, ((0.11, 0.13, 0.05), (0.14, 0.19, 0.062)), binoculars.__doc__ or ""),
    ]
}
