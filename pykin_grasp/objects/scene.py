"""Scenes: an object placed in the world (z up, ground at z = 0), optionally resting on a table.

The character's initial root stands above the world origin at heading 0: facing −Y, the body
models' rest facing (``DESIGN.md``), so its left hand is on the +X side and its right on −X.
Directions around it are headings (``pykin_grasp.rotations``): angles about +Z from the
character's facing −Y, counter-clockwise seen from above, with unit vector
``rotations.heading_vector(d) = (sin d, −cos d)``: 0 is straight ahead (−Y), +π/2 is to the
character's left (+X), −π/2 to its right (−X), π behind it (+Y).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
import trimesh

from pykin_grasp.objects.loading import GraspObject
from pykin_grasp.rotations import heading_vector, yaw_matrix

__all__ = ["Scene", "Table", "heading_vector", "place_on_table", "yaw_transform"]


def yaw_transform(yaw: float, translation) -> np.ndarray:
    """(4, 4) rigid transform: rotation by ``yaw`` (radians) about z, then ``translation`` (3,) m."""
    transform = np.eye(4)
    transform[:3, :3] = yaw_matrix(np.asarray(yaw, dtype=np.float64))
    transform[:3, 3] = translation
    return transform


@dataclass(frozen=True)
class Table:
    """A table modelled as a solid box from the ground up to its top (legroom is not modelled, so
    a body kept out of the box is certainly clear of the real table).

    Attributes:
        height: height of the top above the ground, m.
        size: (width, depth) of the top, m; width runs along the table's local x, depth along y.
        center: (x, y) of the top's centre in the world, m.
        yaw: rotation of the table about z, radians (0: width along world x).
    """

    height: float
    size: tuple[float, float] = (1.0, 0.6)
    center: tuple[float, float] = (0.0, 0.0)
    yaw: float = 0.0

    def __post_init__(self):
        if not (np.isfinite(self.height) and self.height > 0):
            raise ValueError(f"table height must be a positive number of metres, got {self.height}")
        if len(self.size) != 2 or not all(np.isfinite(s) and s > 0 for s in self.size):
            raise ValueError(f"table size must be (width, depth) > 0 in metres, got {self.size}")
        if len(self.center) != 2 or not all(np.isfinite(c) for c in self.center):
            raise ValueError(f"table center must be a finite (x, y), got {self.center}")

    def transform(self, ground_z: float = 0.0) -> np.ndarray:
        """(4, 4) world transform of the box's centre."""
        return yaw_transform(self.yaw, (self.center[0], self.center[1], ground_z + self.height / 2))

    def half_extents(self) -> np.ndarray:
        """(3,) half sizes of the box, m."""
        return np.array([self.size[0] / 2, self.size[1] / 2, self.height / 2])

    def box(self, ground_z: float = 0.0) -> trimesh.Trimesh:
        """The table's box as a watertight mesh in the world."""
        return trimesh.creation.box(extents=2 * self.half_extents(), transform=self.transform(ground_z))

    def signed_distance(self, points: torch.Tensor, ground_z: float = 0.0) -> torch.Tensor:
        """Exact signed distance of ``points`` (..., 3) to the table box, m (negative inside).

        Differentiable in ``points``; the gradient outside is the unit direction away from the box.
        """
        transform = torch.as_tensor(self.transform(ground_z), dtype=points.dtype, device=points.device)
        local = (points - transform[:3, 3]) @ transform[:3, :3]
        half = torch.as_tensor(self.half_extents(), dtype=points.dtype, device=points.device)
        excess = local.abs() - half
        # clamp before the norm: the norm of an all-zero vector has a NaN gradient
        outside = excess.clamp(min=0.0)
        outside_distance = torch.sqrt((outside * outside).sum(-1) + 1e-12) - 1e-6
        inside_distance = excess.max(dim=-1).values.clamp(max=0.0)
        return torch.where(excess.max(dim=-1).values > 0, outside_distance, inside_distance)


@dataclass
class Scene:
    """One object placed in the world.

    Attributes:
        obj: the object, in its own frame (z up, bottom at z = 0).
        object_pose: (4, 4) rigid transform from the object frame to the world.
        table: the table it rests on, or None (object placed freely, e.g. on the ground).
        ground_z: height of the ground, m (the project's world has it at 0).
    """

    obj: GraspObject
    object_pose: np.ndarray = field(default_factory=lambda: np.eye(4))
    table: Table | None = None
    ground_z: float = 0.0

    def __post_init__(self):
        if not isinstance(self.obj, GraspObject):
            raise TypeError(f"obj must be a GraspObject (from objects.load), got {type(self.obj).__name__}")
        pose = np.asarray(self.object_pose, dtype=np.float64)
        if pose.shape != (4, 4):
            raise ValueError(f"object_pose must be a (4, 4) rigid transform, got shape {pose.shape}")
        if not np.all(np.isfinite(pose)):
            raise ValueError("object_pose has NaN or infinite entries")
        rotation = pose[:3, :3]
        if not np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-5) or np.linalg.det(rotation) < 0:
            raise ValueError("object_pose[:3, :3] must be a rotation (orthonormal, det +1)")
        if not np.allclose(pose[3], [0, 0, 0, 1]):
            raise ValueError("object_pose's last row must be [0, 0, 0, 1]")
        self.object_pose = pose
        if self.table is not None and not isinstance(self.table, Table):
            raise TypeError(f"table must be an objects.Table or None, got {type(self.table).__name__}")

    def object_mesh(self) -> trimesh.Trimesh:
        """The object's mesh in world coordinates."""
        return self.obj.mesh.copy().apply_transform(self.object_pose)

    def object_points(self) -> tuple[np.ndarray, np.ndarray]:
        """Surface samples in the world: points (4096, 3) float32, outward normals (4096, 3) float32."""
        rotation, translation = self.object_pose[:3, :3], self.object_pose[:3, 3]
        points = self.obj.points.astype(np.float64) @ rotation.T + translation
        normals = self.obj.normals.astype(np.float64) @ rotation.T
        return points.astype(np.float32), normals.astype(np.float32)

    def to_object_frame(self, points: np.ndarray) -> np.ndarray:
        """World points (N, 3) -> the object's frame (N, 3)."""
        rotation, translation = self.object_pose[:3, :3], self.object_pose[:3, 3]
        return (np.asarray(points, dtype=np.float64) - translation) @ rotation

    def object_center(self) -> np.ndarray:
        """(3,) world position of the object's bounding-box centre, m."""
        low, high = self.obj.mesh.bounds
        return self.object_pose[:3, :3] @ ((low + high) / 2) + self.object_pose[:3, 3]

    def support_height(self) -> float:
        """Height of the surface the object stands on: the table top, else the ground."""
        return self.ground_z + (self.table.height if self.table is not None else 0.0)


def place_on_table(
    obj: GraspObject,
    distance: float | None = None,
    direction: float | None = None,
    height: float | None = None,
    yaw: float | None = None,
    seed: int = 0,
    table_size: tuple[float, float] = (1.0, 0.6),
) -> Scene:
    """Put ``obj`` on a table top in front of (or beside) the character's initial root, which
    stands above the origin at heading 0 (facing −Y).

    The table's near edge faces the origin; the object's centre sits ``distance`` from the origin
    along ``direction``, and the table is pushed back so its near edge is just in front of the object.

    Args:
        obj: the object (object frame: bottom at z = 0).
        distance: horizontal distance (m) from the origin to the object's centre; None draws one
            in [0.9, 1.6] m from ``seed``.
        direction: radians about +Z from the character's facing (−Y), counter-clockwise seen
            from above: 0 ahead, +π/2 the character's left (+X), −π/2 its right (−X); the object
            is along ``rotations.heading_vector(direction)``. None draws one in [-pi, pi).
        height: table-top height (m); None draws one in [0.5, 1.1].
        yaw: the object's rotation about z (radians) on the table; None draws one in [-pi, pi).
        seed: seeds the values left as None.
        table_size: (width, depth) of the table top, m.

    Returns:
        Scene with the object resting on the table top.
    """
    if not isinstance(obj, GraspObject):
        raise TypeError(f"obj must be a GraspObject (from objects.load), got {type(obj).__name__}")
    rng = np.random.default_rng(seed)
    drawn = {
        "distance": rng.uniform(0.9, 1.6),
        "direction": rng.uniform(-np.pi, np.pi),
        "height": rng.uniform(0.5, 1.1),
        "yaw": rng.uniform(-np.pi, np.pi),
    }
    distance = drawn["distance"] if distance is None else float(distance)
    direction = drawn["direction"] if direction is None else float(direction)
    height = drawn["height"] if height is None else float(height)
    yaw = drawn["yaw"] if yaw is None else float(yaw)
    for label, value in (("distance", distance), ("direction", direction), ("height", height), ("yaw", yaw)):
        if not np.isfinite(value):
            raise ValueError(f"{label} must be finite, got {value}")
    if height <= 0:
        raise ValueError(f"table height must be positive (m), got {height}")
    footprint_radius = 0.5 * float(np.hypot(*obj.extents[:2]))
    if footprint_radius * 2 > min(table_size):
        raise ValueError(f"object footprint ({2 * footprint_radius:.2f} m) does not fit on a {table_size} table")
    if distance <= footprint_radius + 0.05:
        raise ValueError(
            f"distance {distance:.2f} m leaves no room for a table between the character and the "
            f"object (needs > {footprint_radius + 0.05:.2f} m)"
        )
    heading = heading_vector(np.asarray(direction, dtype=np.float64))
    object_xy = distance * heading
    # Keep the object a footprint radius plus 2 cm behind the near edge so it never overhangs.
    near_edge = distance - footprint_radius - 0.02
    table_center = (near_edge + table_size[1] / 2) * heading
    table = Table(height=height, size=table_size, center=(float(table_center[0]), float(table_center[1])), yaw=direction)
    low, high = obj.mesh.bounds
    centre_offset = np.array([(low[0] + high[0]) / 2, (low[1] + high[1]) / 2])
    rotated_offset = yaw_transform(yaw, (0, 0, 0))[:2, :2] @ centre_offset
    pose = yaw_transform(yaw, (object_xy[0] - rotated_offset[0], object_xy[1] - rotated_offset[1], height))
    return Scene(obj=obj, object_pose=pose, table=table)
