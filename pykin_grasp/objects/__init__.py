"""Objects and scenes: procedural everyday objects or user meshes, placed in the world on a table.

Public names:
    load(name_or_path, seed=0, scale=1.0, repair=True) -> GraspObject
    from_trimesh(mesh, name, seed, repair=True) -> GraspObject
    RepairReport, MeshRepairWarning: what a repair of a broken mesh changed (GraspObject.repair)
    names() -> list of library object names
    Scene(obj, object_pose, table=None, ground_z=0.0)
    Table(height, size, center, yaw, kind, ...): furniture ("table" on legs, "counter", "shelf")
        as solid boxes (Table.solids, Table.solid_array, Table.signed_distance, Table.mesh);
        Table.draw(kind, height, seed) draws real sizes; FURNITURE_KINDS, Box
    boxes_signed_distance(points, boxes) -> signed distance to a union of boxes (torch or numpy)
    place_on_table(obj, distance, direction, height, yaw, seed, kind="table") -> Scene
"""

from pykin_grasp.objects.library import LIBRARY, ObjectSpec
from pykin_grasp.objects.loading import SURFACE_SAMPLES, GraspObject, from_trimesh, load, names
from pykin_grasp.objects.repair import MeshRepairWarning, RepairReport
from pykin_grasp.objects.scene import (
    FURNITURE_KINDS,
    FURNITURE_SIZES,
    Box,
    Scene,
    Table,
    boxes_signed_distance,
    heading_vector,
    place_on_table,
    yaw_transform,
)

__all__ = [
    "FURNITURE_KINDS",
    "FURNITURE_SIZES",
    "Box",
    "LIBRARY",
    "SURFACE_SAMPLES",
    "GraspObject",
    "MeshRepairWarning",
    "ObjectSpec",
    "RepairReport",
    "Scene",
    "Table",
    "boxes_signed_distance",
    "from_trimesh",
    "heading_vector",
    "load",
    "names",
    "place_on_table",
    "yaw_transform",
]
