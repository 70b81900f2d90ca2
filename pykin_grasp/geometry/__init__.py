"""The compiled geometry core, as a Python API.

``Mesh`` answers nearest-point, signed-distance (negative inside) and inside queries;
``intersection_volume(s)`` measures hand-object interpenetration by voxels;
``nearest_neighbors`` pairs point sets (chamfer terms); ``signed_distance_torch`` makes the
signed distance differentiable for gradient descent on vertices.
"""

from pykin_grasp.geometry.ik import TwoBoneIK, two_bone_ik
from pykin_grasp.geometry.mesh import ClosestPoints, Mesh

__all__ = [
    "ClosestPoints",
    "Mesh",
    "TwoBoneIK",
    "two_bone_ik",
]
