"""Objects and scenes: procedural everyday objects or user meshes, placed in the world on a table.

Public names:
    load(name_or_path, seed=0, scale=1.0, repair=True) -> GraspObject
    from_trimesh(mesh, name, seed, repair=True) -> GraspObject
    RepairReport, MeshRepairWarning: what a repair of a broken mesh changed (GraspObject.repair)
    names() -> list of library object names
    Scene(obj, object_pose, table=None, ground_z=0.0), Table(height, size, center, yaw)
    place_on_table(obj, distance, direction, height, yaw, seed) -> Scene
"""

from pykin_grasp.objects.library import LIBRARY, ObjectSpec
from pykin_grasp.objects.loading import SURFACE_SAMPLES, GraspObject, from_trimesh, load, names
from pykin_grasp.objects.repair import MeshRepairWarning, RepairReport
from pykin_grasp.objects.scene import Scene, Table, heading_vector, place_on_table, yaw_transform

__all__ = [
    "LIBRARY",
    "SURFACE_SAMPLES",
    "GraspObject",
    "MeshRepairWarning",
    "ObjectSpec",
    "RepairReport",
    "Scene",
    "Table",
    "from_trimesh",
    "heading_vector",
    "load",
    "names",
    "place_on_table",
    "yaw_transform",
]
