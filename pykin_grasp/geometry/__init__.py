"""The compiled geometry core, as a Python API.

``Mesh`` answers nearest-point, signed-distance (negative inside) and inside queries;
``intersection_volume(s)`` measures hand-object interpenetration by voxels;
``nearest_neighbors`` pairs point sets (chamfer terms); ``signed_distance_torch`` makes the
signed distance differentiable for gradient descent on vertices.
"""

from pykin_grasp.geometry.mesh import ClosestPoints, Mesh

__all__ = [
    "ClosestPoints",
    "Mesh",
]
