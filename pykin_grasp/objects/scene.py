"""Scenes: an object placed in the world (z up, ground at z = 0), optionally resting on furniture.

The furniture (``Table``: a table on legs, a counter, a shelf) is a handful of solid boxes
(``Table.solids``); that one geometry serves the target pose, the data generator, the
clearance stage, the metrics, the viewer and the exports.

The character's initial root stands above the world origin at heading 0: facing −Y, the body
models' rest facing (``docs/DESIGN.md``), so its left hand is on the +X side and its right on −X.
Directions around it are headings (``pykin_grasp.rotations``): angles about +Z from the
character's facing −Y, counter-clockwise seen from above, with unit vector
``rotations.heading_vector(d) = (sin d, −cos d)``: 0 is straight ahead (−Y), +π/2 is to the
character's left (+X), −π/2 to its right (−X), π behind it (+Y).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
import torch
import trimesh

from pykin_grasp.objects.loading import GraspObject
from pykin_grasp.rotations import heading_vector, yaw_matrix

__all__ = [
    "FURNITURE_KINDS",
    "FURNITURE_SIZES",
    "Box",
    "Scene",
    "Table",
    "boxes_signed_distance",
    "heading_vector",
    "place_on_table",
    "yaw_transform",
]


def yaw_transform(yaw: float, translation) -> np.ndarray:
    """(4, 4) rigid transform: rotation by ``yaw`` (radians) about z, then ``translation`` (3,) m."""
    transform = np.eye(4)
    transform[:3, :3] = yaw_matrix(np.asarray(yaw, dtype=np.float64))
    transform[:3, 3] = translation
    return transform


FURNITURE_KINDS = ("table", "counter", "shelf")
# Real size ranges (m) the seed draws from, per kind: (width, depth, top thickness, leg width,
# leg inset from the top's edge). Dining and side tables, kitchen counters, wall shelves.
FURNITURE_SIZES = {
    "table": {"width": (0.8, 1.6), "depth": (0.6, 0.9), "top": (0.025, 0.05), "leg": (0.04, 0.07), "inset": (0.02, 0.10)},
    "counter": {"width": (0.8, 1.8), "depth": (0.5, 0.65), "top": (0.03, 0.04), "leg": (0.0, 0.0), "inset": (0.0, 0.0)},
    "shelf": {"width": (0.6, 1.2), "depth": (0.25, 0.4), "top": (0.018, 0.03), "leg": (0.0, 0.0), "inset": (0.0, 0.0)},
}
_KIND_CODES = {kind: code for code, kind in enumerate(FURNITURE_KINDS)}


@dataclass(frozen=True)
class Box:
    """One solid part of the furniture: a box turned by ``yaw`` about z.

    Attributes:
        center: (x, y, z) of the box's centre in the world, m.
        half: (hx, hy, hz) half sizes along the box's local axes, m.
        yaw: rotation about z, radians.
    """

    center: tuple[float, float, float]
    half: tuple[float, float, float]
    yaw: float = 0.0

    def transform(self) -> np.ndarray:
        """(4, 4) world transform of the box's centre."""
        return yaw_transform(self.yaw, self.center)

    def mesh(self) -> trimesh.Trimesh:
        """The box as a watertight mesh in the world."""
        return trimesh.creation.box(extents=2 * np.asarray(self.half), transform=self.transform())


def boxes_signed_distance(points, boxes: np.ndarray):
    """Exact signed distance (m, negative inside) of ``points`` (..., 3) to the union of ``boxes``.

    Args:
        points: (..., 3) torch tensor (differentiable; outside, the gradient is the unit direction
            away from the nearest box) or numpy array.
        boxes: (S, 7) float (centre (3), half sizes (3), yaw) as ``Table.solid_array`` gives; S >= 1.

    Returns:
        (...,) the smallest signed distance to any box (inside a box: minus the depth to its
        nearest face), of the points' type.
    """
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    if not len(boxes):
        raise ValueError("boxes_signed_distance needs at least one box, got (0, 7)")
    cos, sin = np.cos(boxes[:, 6]), np.sin(boxes[:, 6])
    # rotation[s] maps box-local to world: columns are the box's x and y axes.
    rotation = np.zeros((len(boxes), 3, 3))
    rotation[:, 0, 0], rotation[:, 0, 1], rotation[:, 1, 0], rotation[:, 1, 1], rotation[:, 2, 2] = cos, -sin, sin, cos, 1.0
    if isinstance(points, torch.Tensor):
        centre = torch.as_tensor(boxes[:, :3], dtype=points.dtype, device=points.device)
        half = torch.as_tensor(boxes[:, 3:6], dtype=points.dtype, device=points.device)
        turn = torch.as_tensor(rotation, dtype=points.dtype, device=points.device)
        local = torch.einsum("...sj,sji->...si", points[..., None, :] - centre, turn)
        excess = local.abs() - half
        # clamp before the norm: the norm of an all-zero vector has a NaN gradient
        outside = excess.clamp(min=0.0)
        outside_distance = torch.sqrt((outside * outside).sum(-1) + 1e-12) - 1e-6
        largest = excess.max(dim=-1).values
        distance = torch.where(largest > 0, outside_distance, largest.clamp(max=0.0))
        return distance.min(dim=-1).values
    points = np.asarray(points, dtype=np.float64)
    local = np.einsum("...sj,sji->...si", points[..., None, :] - boxes[:, :3], rotation)
    excess = np.abs(local) - boxes[:, 3:6]
    distance = np.linalg.norm(np.maximum(excess, 0.0), axis=-1) + np.minimum(excess.max(axis=-1), 0.0)
    return distance.min(axis=-1)


@dataclass(frozen=True)
class Table:
    """The furniture an object rests on, as solid boxes (``solids``).

    Kinds (``FURNITURE_KINDS``):
        "table": a top slab ``top_thickness`` thick on four square legs ``leg_width`` wide, set
            ``leg_inset`` in from the top's edges: legroom under the top.
        "counter": a closed block from the ground to the top (a kitchen counter, a cabinet).
        "shelf": a board ``top_thickness`` thick at its height, open under and above (a wall shelf).

    Attributes:
        height: height of the top surface above the ground, m (every kind).
        size: (width, depth) of the top, m; width runs along the table's local x, depth along y.
        center: (x, y) of the top's centre in the world, m.
        yaw: rotation of the table about z, radians (0: width along world x).
        kind: one of ``FURNITURE_KINDS``.
        top_thickness: the top slab's (or shelf board's) thickness, m (a counter's block is solid).
        leg_width: side of a table's square legs, m. leg_inset: from the top's edge to a leg, m.
    """

    height: float
    size: tuple[float, float] = (1.0, 0.6)
    center: tuple[float, float] = (0.0, 0.0)
    yaw: float = 0.0
    kind: str = "table"
    top_thickness: float = 0.04
    leg_width: float = 0.05
    leg_inset: float = 0.05

    def __post_init__(self):
        if self.kind not in FURNITURE_KINDS:
            raise ValueError(f"table kind must be one of {FURNITURE_KINDS}, got {self.kind!r}")
        if not (np.isfinite(self.height) and self.height > 0):
            raise ValueError(f"table height must be a positive number of metres, got {self.height}")
        if len(self.size) != 2 or not all(np.isfinite(s) and s > 0 for s in self.size):
            raise ValueError(f"table size must be (width, depth) > 0 in metres, got {self.size}")
        if len(self.center) != 2 or not all(np.isfinite(c) for c in self.center):
            raise ValueError(f"table center must be a finite (x, y), got {self.center}")
        if not np.isfinite(self.yaw):
            raise ValueError(f"table yaw must be finite (radians), got {self.yaw}")
        if self.kind != "counter" and not (np.isfinite(self.top_thickness) and 0 < self.top_thickness < self.height):
            raise ValueError(f"a {self.kind}'s top_thickness must be in (0, height = {self.height}) m, got {self.top_thickness}")
        if self.kind == "table":
            if not (np.isfinite(self.leg_width) and self.leg_width > 0 and np.isfinite(self.leg_inset) and self.leg_inset >= 0):
                raise ValueError(f"a table's leg_width must be > 0 and leg_inset >= 0 m, got {self.leg_width}, {self.leg_inset}")
            if 2 * (self.leg_inset + self.leg_width) > min(self.size):
                raise ValueError(
                    f"a table's legs (width {self.leg_width} m, inset {self.leg_inset} m) do not fit under a {self.size} m top"
                )

    @classmethod
    def draw(cls, kind: str, height: float, center=(0.0, 0.0), yaw: float = 0.0, seed: int | np.random.Generator = 0) -> "Table":
        """A ``kind`` of furniture with its sizes drawn from ``FURNITURE_SIZES`` by ``seed``."""
        if kind not in FURNITURE_KINDS:
            raise ValueError(f"table kind must be one of {FURNITURE_KINDS}, got {kind!r}")
        rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        sizes = {name: float(rng.uniform(*bounds)) for name, bounds in FURNITURE_SIZES[kind].items()}
        return cls(
            height=float(height), size=(sizes["width"], sizes["depth"]), center=(float(center[0]), float(center[1])),
            yaw=float(yaw), kind=kind, top_thickness=sizes["top"] if kind != "counter" else 0.04,
            leg_width=sizes["leg"] if kind == "table" else 0.05, leg_inset=sizes["inset"] if kind == "table" else 0.05,
        )  # fmt: skip

    def moved(self, center, yaw: float) -> "Table":
        """The same furniture with its top's centre at ``center`` (x, y) and turned to ``yaw``."""
        return dataclasses.replace(self, center=(float(center[0]), float(center[1])), yaw=float(yaw))

    def solids(self, ground_z: float = 0.0) -> tuple[Box, ...]:
        """The solid parts in the world: the top (or the whole block, or the board), then the legs."""
        width, depth = self.size
        turn = yaw_matrix(np.asarray(self.yaw, dtype=np.float64))[:2, :2]
        cx, cy = self.center
        top = ground_z + self.height
        if self.kind == "counter":
            return (Box((cx, cy, ground_z + self.height / 2), (width / 2, depth / 2, self.height / 2), self.yaw),)
        slab = Box((cx, cy, top - self.top_thickness / 2), (width / 2, depth / 2, self.top_thickness / 2), self.yaw)
        if self.kind == "shelf":
            return (slab,)
        leg_half = self.leg_width / 2
        leg_height = self.height - self.top_thickness
        offset = np.array([width / 2 - self.leg_inset - leg_half, depth / 2 - self.leg_inset - leg_half])
        legs = []
        for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
            x, y = turn @ (offset * (sx, sy)) + (cx, cy)
            legs.append(Box((float(x), float(y), ground_z + leg_height / 2), (leg_half, leg_half, leg_height / 2), self.yaw))
        return (slab, *legs)

    def solid_array(self, ground_z: float = 0.0) -> np.ndarray:
        """(S, 7) float64 the solids as (centre (3), half sizes (3), yaw) rows, m and radians."""
        return np.array([[*box.center, *box.half, box.yaw] for box in self.solids(ground_z)], dtype=np.float64)

    def mesh(self, ground_z: float = 0.0) -> trimesh.Trimesh:
        """The solids as one mesh in the world (each box watertight; boxes may touch)."""
        return trimesh.util.concatenate([box.mesh() for box in self.solids(ground_z)])

    def signed_distance(self, points, ground_z: float = 0.0):
        """Exact signed distance of ``points`` (..., 3) (torch or numpy) to the furniture's solids,
        m (negative inside). Differentiable in torch ``points``; see ``boxes_signed_distance``."""
        return boxes_signed_distance(points, self.solid_array(ground_z))

    @property
    def kind_code(self) -> int:
        """The kind as its index in ``FURNITURE_KINDS`` (what files store)."""
        return _KIND_CODES[self.kind]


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
    table_size: tuple[float, float] | None = None,
    kind: str = "table",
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
        seed: seeds the values left as None, and the furniture's sizes.
        table_size: (width, depth) of the top, m; None draws them from the kind's real range
            (``FURNITURE_SIZES``), widened where the object's footprint needs it.
        kind: the furniture, one of ``FURNITURE_KINDS`` ("table" with legs, "counter", "shelf").

    Returns:
        Scene with the object resting on the table top.
    """
    if not isinstance(obj, GraspObject):
        raise TypeError(f"obj must be a GraspObject (from objects.load), got {type(obj).__name__}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be an int >= 0, got {seed!r}")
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
    if kind not in FURNITURE_KINDS:
        raise ValueError(f"kind must be one of {FURNITURE_KINDS}, got {kind!r}")
    # (drawn after the placement, so a seed gives the same placement whatever the furniture)
    furniture = Table.draw(kind, height, seed=rng)
    footprint_radius = 0.5 * float(np.hypot(*obj.extents[:2]))
    if table_size is None:
        table_size = (max(furniture.size[0], 2 * footprint_radius + 0.04), max(furniture.size[1], 2 * footprint_radius + 0.04))
    table_size = (float(table_size[0]), float(table_size[1]))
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
    table = dataclasses.replace(furniture, size=table_size, center=(float(table_center[0]), float(table_center[1])), yaw=direction)
    low, high = obj.mesh.bounds
    centre_offset = np.array([(low[0] + high[0]) / 2, (low[1] + high[1]) / 2])
    rotated_offset = yaw_transform(yaw, (0, 0, 0))[:2, :2] @ centre_offset
    pose = yaw_transform(yaw, (object_xy[0] - rotated_offset[0], object_xy[1] - rotated_offset[1], height))
    return Scene(obj=obj, object_pose=pose, table=table)
