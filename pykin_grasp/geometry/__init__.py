"""The compiled geometry core, as a Python API.

``Mesh`` answers nearest-point, signed-distance (negative inside) and inside queries;
``intersection_volume(s)`` measures interpenetration by voxels; ``nearest_neighbors`` pairs
point sets, ``chamfer`` both ways at once; ``signed_distance_torch`` makes the signed distance differentiable
for gradient descent on vertices.
"""

from pykin_grasp.geometry.ik import TwoBoneIK, two_bone_ik
from pykin_grasp.geometry.mesh import ClosestPoints, Mesh
from pykin_grasp.geometry.neighbors import Chamfer, NearestNeighbors, chamfer, nearest_neighbors
from pykin_grasp.geometry.torch_sdf import signed_distance_torch
from pykin_grasp.geometry.volume import intersection_volume, intersection_volumes

__all__ = [
    "Chamfer",
    "ClosestPoints",
    "Mesh",
    "TwoBoneIK",
    "two_bone_ik",
    "NearestNeighbors",
    "chamfer",
    "intersection_volume",
    "intersection_volumes",
    "nearest_neighbors",
    "signed_distance_torch",
]
