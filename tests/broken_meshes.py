"""Broken meshes of each kind users have, built from clean parts, with the volume of the solid
each one is meant to be (from manifold3d or a formula, independently of the repair)."""

from dataclasses import dataclass

import manifold3d
import numpy as np
import trimesh


@dataclass(frozen=True)
class BrokenMesh:
    """``mesh``: the broken input; ``intended``: the clean solid it stands for (trimesh);
    ``intended_volume``: m^3."""

    name: str
    mesh: trimesh.Trimesh
    intended: trimesh.Trimesh
    intended_volume: float


def to_trimesh(solid: manifold3d.Manifold) -> trimesh.Trimesh:
    data = solid.to_mesh()
    return trimesh.Trimesh(np.asarray(data.vert_properties, dtype=np.float64)[:, :3], np.asarray(data.tri_verts), process=True)


def to_manifold(mesh: trimesh.Trimesh) -> manifold3d.Manifold:
    return manifold3d.Manifold(manifold3d.Mesh(
        vert_properties=np.ascontiguousarray(mesh.vertices, dtype=np.float32),
        tri_verts=np.ascontiguousarray(mesh.faces, dtype=np.uint32)))


def soup(*meshes: trimesh.Trimesh) -> trimesh.Trimesh:
    """The meshes' faces in one mesh, nothing merged or cut (as a file with several objects reads)."""
    vertices, faces, base = [], [], 0
    for mesh in meshes:
        vertices.append(np.asarray(mesh.vertices))
        faces.append(np.asarray(mesh.faces) + base)
        base += len(mesh.vertices)
    return trimesh.Trimesh(np.concatenate(vertices), np.concatenate(faces), process=False)


def holed_box() -> BrokenMesh:
    """A 10 cm box with one triangle and one whole side (two triangles) missing."""
    box = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
    side = np.flatnonzero(box.face_normals[:, 0] > 0.5)
    other = np.flatnonzero(box.face_normals[:, 0] < -0.5)[:1]  # the opposite side: two holes
    keep = np.setdiff1d(np.arange(len(box.faces)), np.concatenate([side, other]))
    return BrokenMesh("holed box", trimesh.Trimesh(box.vertices, box.faces[keep], process=False), box, 1e-3)


def seamed_cylinder(jitter: float = 1e-8) -> BrokenMesh:
    """A cylinder (r 4 cm, h 12 cm) whose every face has its own copies of its corners, off by
    up to ``jitter`` m (float32 round-off of an exporter): all seams open."""
    cylinder = trimesh.creation.cylinder(radius=0.04, height=0.12, sections=48)
    corners = cylinder.vertices[cylinder.faces].reshape(-1, 3)
    corners = corners + np.random.default_rng(0).uniform(-jitter, jitter, corners.shape)
    faces = np.arange(len(corners)).reshape(-1, 3)
    return BrokenMesh("seamed cylinder", trimesh.Trimesh(corners, faces, process=False), cylinder, float(cylinder.volume))


def _cup_and_handle():
    outer = manifold3d.Manifold.cylinder(0.1, 0.04, 0.04, 48)
    inner = manifold3d.Manifold.cylinder(0.1, 0.036, 0.036, 48).translate((0.0, 0.0, 0.006))
    cup = to_trimesh(outer - inner)
    handle = trimesh.creation.torus(major_radius=0.028, minor_radius=0.007, major_sections=32, minor_sections=12)
    handle.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, (1, 0, 0)))
    handle.apply_translation((0.052, 0.0, 0.05))
    return outer, cup, handle


def mug_with_handle() -> BrokenMesh:
    """The user's mug: a hollow cup and a closed torus handle as a second part overlapping the wall."""
    _, cup, handle = _cup_and_handle()
    intended = to_manifold(cup) + to_manifold(handle)
    return BrokenMesh("mug: cup + overlapping handle", soup(cup, handle), to_trimesh(intended), intended.volume())


def mug_with_open_handle() -> BrokenMesh:
    """The user's mug with open edges: the handle's faces inside the cup's outer wall are cut
    away, so it is an open tube whose two rims touch the wall (24 open edges, as the file that
    was refused)."""
    outer, cup, handle = _cup_and_handle()
    radius = np.hypot(*handle.triangles_center[:, :2].T)
    tube = trimesh.Trimesh(handle.vertices, handle.faces[radius > 0.04], process=False)
    tube.remove_unreferenced_vertices()
    intended = to_manifold(cup) + (to_manifold(handle) - outer)
    return BrokenMesh("mug: cup + open handle", soup(cup, tube), to_trimesh(intended), intended.volume())


def overlapping_boxes() -> BrokenMesh:
    """Two 10 cm boxes overlapping by a 5 cm cube, their faces in one soup (crossing each other)."""
    first = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
    second = first.copy()
    second.apply_translation((0.05, 0.05, 0.05))
    intended = to_manifold(first) + to_manifold(second)
    return BrokenMesh("two overlapping boxes", soup(first, second), to_trimesh(intended), 2e-3 - 0.05**3)


def welded_crossing_boxes() -> BrokenMesh:
    """Two 10 cm boxes sharing one vertical edge, the second turned 45 degrees about it: one
    connected part with an edge of four faces and faces crossing each other."""
    first = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
    first.apply_translation((0.05, 0.05, 0.05))
    second = first.copy()
    second.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 4, (0, 0, 1)))
    welded = soup(first, second)
    welded.merge_vertices()
    intended = to_manifold(first) + to_manifold(second)
    return BrokenMesh("two boxes welded at an edge, crossing", welded, to_trimesh(intended), intended.volume())


def flipped_sphere() -> BrokenMesh:
    """An icosphere (r 5 cm) with every face wound inwards."""
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    flipped = sphere.copy()
    flipped.invert()
    return BrokenMesh("inward sphere", trimesh.Trimesh(flipped.vertices, flipped.faces, process=False), sphere, float(sphere.volume))


def half_flipped_sphere() -> BrokenMesh:
    """An icosphere (r 5 cm) whose upper half is wound inwards."""
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    faces = sphere.faces.copy()
    upper = sphere.triangles_center[:, 2] > 0
    faces[upper] = faces[upper][:, ::-1]
    return BrokenMesh("half-inward sphere", trimesh.Trimesh(sphere.vertices, faces, process=False), sphere, float(sphere.volume))


def sheets() -> dict[str, trimesh.Trimesh]:
    """Surfaces with no inside: a plane, an open disc, a hemispherical shell."""
    plane = trimesh.Trimesh([[0, 0, 0], [0.1, 0, 0], [0.1, 0.1, 0], [0, 0.1, 0]], [[0, 1, 2], [0, 2, 3]], process=False)
    disc = trimesh.creation.cylinder(radius=0.05, height=0.01, sections=32)
    disc = trimesh.Trimesh(disc.vertices, disc.faces[disc.face_normals[:, 2] > 0.9], process=False)
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    bowl = trimesh.Trimesh(sphere.vertices, sphere.faces[sphere.triangles_center[:, 2] < 0], process=False)
    return {"plane": plane, "disc": disc, "bowl shell": bowl}




def star_prism() -> BrokenMesh:
    """A prism over a pentagram drawn in one stroke (R 6 cm, h 5 cm): one closed part whose
    walls cross each other and whose cap fans cover the central pentagon twice. The intended
    solid is the star's outline extruded (manifold3d)."""
    radius, height = 0.06, 0.05
    angles = np.pi / 2 + 4 * np.pi * np.arange(5) / 5
    ring = radius * np.column_stack([np.cos(angles), np.sin(angles)])
    bottom = np.column_stack([ring, np.zeros(5)])
    top = np.column_stack([ring, np.full(5, height)])
    vertices = np.concatenate([bottom, top, [[0, 0, 0], [0, 0, height]]])
    faces = []
    for i in range(5):
        j = (i + 1) % 5
        faces += [[i, j, 5 + j], [i, 5 + j, 5 + i], [11, 5 + i, 5 + j], [10, j, i]]
    outline_angles = np.pi / 2 + np.pi * np.arange(10) / 5
    inner = radius * np.cos(2 * np.pi / 5) / np.cos(np.pi / 5)
    radii = np.where(np.arange(10) % 2 == 0, radius, inner)
    outline = manifold3d.CrossSection([np.column_stack([radii * np.cos(outline_angles), radii * np.sin(outline_angles)])])
    intended = manifold3d.Manifold.extrude(outline, height)
    return BrokenMesh("pentagram prism (crossing itself)", trimesh.Trimesh(vertices, np.array(faces), process=False),
                      to_trimesh(intended), intended.volume())


KINDS = [holed_box, seamed_cylinder, mug_with_handle, mug_with_open_handle, overlapping_boxes,
         welded_crossing_boxes, flipped_sphere, half_flipped_sphere, star_prism]
