"""Type stub of the compiled core ``pykin_grasp._core`` (private; use ``pykin_grasp.geometry``)."""

__version__: str

# Geometry core (wrapped by pykin_grasp.geometry): coordinates are (N, 3) C-contiguous float32 or
# float64 arrays within ±1e18, faces (F, 3) C-contiguous int64; results come back in the query's
# dtype. Inputs are read in place with the GIL released: they must not change during a call.
import numpy as _np

class Mesh:
    def __init__(self, vertices: _np.ndarray, faces: _np.ndarray) -> None: ...
    @property
    def is_watertight(self) -> bool: ...
    @property
    def watertight_problem(self) -> str | None: ...
    @property
    def solid_problem(self) -> str | None: ...
    @property
    def num_vertices(self) -> int: ...
    @property
    def num_faces(self) -> int: ...
    def vertices(self) -> _np.ndarray: ...
    def faces(self) -> _np.ndarray: ...
    def prepare(self) -> None: ...
    def closest_points(self, points: _np.ndarray) -> tuple[_np.ndarray, _np.ndarray, _np.ndarray]:
        """-> (closest (N, 3), distances (N,), faces (N,) int64)"""
    def signed_distance(
        self, points: _np.ndarray, with_gradient: bool = False
    ) -> _np.ndarray | tuple[_np.ndarray, _np.ndarray]:
        """-> signed (N,), negative inside [, gradient (N, 3) outward unit direction]"""
    def contains(self, points: _np.ndarray) -> _np.ndarray: ...
    def voxel_volume(self, pitch: float) -> float: ...
    # p3's stepped signed distances (grasp.losses.HandObjectQueries, rust/src/hand.rs): box
    # distance beyond `near`, the bound known - |p - known_at| where it is >= band (not `always`),
    # measured elsewhere (known, known_at written in place); all float32, world points
    def bounded_signed_distances(
        self,
        points: _np.ndarray,
        rotation: _np.ndarray,
        translation: _np.ndarray,
        low: _np.ndarray,
        high: _np.ndarray,
        near: float,
        band: float,
        always: _np.ndarray | None,
        known: _np.ndarray,
        known_at: _np.ndarray,
    ) -> tuple[_np.ndarray, _np.ndarray, int]:
        """-> (values (N,), directions (N, 3) world, how many were measured)"""

def intersection_volume(solid: Mesh, object: Mesh, pitch: float) -> float: ...
def intersection_volumes(
    frames_vertices: _np.ndarray, faces: _np.ndarray, object: Mesh, pitch: float
) -> _np.ndarray: ...
def nearest_neighbors(query: _np.ndarray, reference: _np.ndarray) -> tuple[_np.ndarray, _np.ndarray]:
    """-> (distances (N,), indices (N,) int64); query and reference share one dtype"""

def chamfer(a: _np.ndarray, b: _np.ndarray) -> tuple[_np.ndarray, _np.ndarray, _np.ndarray, _np.ndarray]:
    """-> (a_distances (N,), a_indices (N,) int64, b_distances (M,), b_indices (M,) int64)"""

# p3's object points inside the hand (grasp.losses.HandObjectQueries, rust/src/hand.rs), for B
# motions' hands laid one motion after another: per frame t of a motion, of its candidate object
# points points[point_start[t]:point_start[t + 1]], those in the hand's box grown by `tolerance`,
# within `thickness` of their nearest vertex among
# references[reference_start[t]:reference_start[t + 1]], behind its outward normal, and within
# `thickness` of a vertex marked at_surface.
def object_points_in_hand(
    vertices: _np.ndarray,
    at_surface: _np.ndarray,
    faces: _np.ndarray,
    motions: list[tuple[_np.ndarray, _np.ndarray, _np.ndarray, _np.ndarray, _np.ndarray]],
    tolerance: float,
    thickness: float,
) -> tuple[_np.ndarray, _np.ndarray, _np.ndarray]:
    """vertices (B T, V, 3) float32, at_surface (B T, V) bool, per motion (point_start (T + 1,),
    points, reference_start (T + 1,), references, object_points (P, 3) float32)
    -> (frame, point, vertex) (K,) int64"""

# The candidates of object_points_in_hand for the frames `frames` (grasp.losses._Candidates):
# valid while no vertex moves farther than `margin`; at_surface here marks the vertices whose
# signed distance may be below the band + margin, near_box those within thickness + margin of
# the object's box.
def hand_candidates(
    vertices: _np.ndarray,
    at_surface: _np.ndarray,
    near_box: _np.ndarray,
    frames: _np.ndarray,
    object_points: _np.ndarray,
    tolerance: float,
    thickness: float,
    margin: float,
) -> tuple[_np.ndarray, _np.ndarray, _np.ndarray, _np.ndarray]:
    """-> (point_start (k + 1,), points, reference_start (k + 1,), references), int64"""

# The body-table collision metric's compiled part (pykin_grasp.metrics.scene): per frame, linear
# blend skinning of the vertices within reach of a box (vertex v when joint_distance[c,
# nearest_joint[v]] < vertex_reach[v]) in the patches whose bound lets them come within their
# triangles' size (edge_length) of it, their deepest signed distance to it (exact where negative:
# inside; else >= 0, +inf where none is posed), and in frames with none inside, the triangles near
# the box that meet it (separating axes), as world corners, for fcl. Weights as compressed rows
# (vertex v: weight_bone/weight[weight_start[v]:weight_start[v + 1]]), the faces around a vertex
# likewise (vertex_faces[face_start[v]:face_start[v + 1]]), patch p: vertices
# patch_vertex[patch_start[p]:patch_start[p + 1]] within the rest ball patch_sphere[p] (x, y, z,
# r), carried only by patch_bone[patch_bone_start[p]:patch_bone_start[p + 1]] with convex weights;
# transforms (C, N, 3, 4) float64 from ShapedBody.bone_transforms, box_to_local (3, 4) world -> box
# frame.
def skinned_box_contacts(
    rest: _np.ndarray,
    weight_start: _np.ndarray,
    weight_bone: _np.ndarray,
    weight: _np.ndarray,
    transforms: _np.ndarray,
    joint_distance: _np.ndarray,
    nearest_joint: _np.ndarray,
    vertex_reach: _np.ndarray,
    patch_start: _np.ndarray,
    patch_vertex: _np.ndarray,
    patch_sphere: _np.ndarray,
    patch_bone_start: _np.ndarray,
    patch_bone: _np.ndarray,
    faces: _np.ndarray,
    face_start: _np.ndarray,
    vertex_faces: _np.ndarray,
    edge_length: _np.ndarray,
    box_to_local: _np.ndarray,
    half: _np.ndarray,
) -> tuple[_np.ndarray, _np.ndarray, _np.ndarray]:
    """-> (deepest (C,) float64, triangle_frame (K,) int64 ascending, triangles (K, 3, 3) float64)"""

# One frame posed outside the core (models with pose correctives), as one frame of
# skinned_box_contacts: vertex_ids (M,) int64 and their world vertices (M, 3) float64.
def posed_box_contacts(
    vertex_ids: _np.ndarray,
    vertices: _np.ndarray,
    faces: _np.ndarray,
    face_start: _np.ndarray,
    vertex_faces: _np.ndarray,
    edge_length: _np.ndarray,
    box_to_local: _np.ndarray,
    half: _np.ndarray,
) -> tuple[float, _np.ndarray]:
    """-> (deepest, triangles (K, 3, 3) float64)"""

# Raises RuntimeError after a deliberate Rust panic (detach: inside the GIL-free part), for the
# tests of the one panic guard every binding runs through.
def _panic_through_guard(detach: bool) -> None: ...

# Two-bone IK (wrapped by pykin_grasp.geometry.two_bone_ik): all (N, 3) C-contiguous, one float
# dtype; returns (mid (N, 3), end (N, 3), root_rotation (N, 3, 3), mid_rotation (N, 3, 3), reached (N,) bool),
# written into ``out`` (the same five arrays, C-contiguous, writeable) when it is given.
def two_bone_ik(
    root: _np.ndarray,
    mid: _np.ndarray,
    end: _np.ndarray,
    target: _np.ndarray,
    pole: _np.ndarray | None = None,
    out: tuple[_np.ndarray, _np.ndarray, _np.ndarray, _np.ndarray, _np.ndarray] | None = None,
) -> tuple[_np.ndarray, _np.ndarray, _np.ndarray, _np.ndarray, _np.ndarray]: ...

# Forward kinematics for the collision metric: every bone's skinning transform [R | t] per frame,
# as ShapedBody.bone_transforms (world rotations down the tree in `order`, each bone after its
# parent; slot_of_bone = S turns a bone by the identity; R = G S_c, t = p - R h_c), in float64.
def bone_transforms(
    rotations: _np.ndarray,
    slot_of_bone: _np.ndarray,
    order: _np.ndarray,
    parent: _np.ndarray,
    offsets: _np.ndarray,
    heads: _np.ndarray,
    rotation_offsets: _np.ndarray,
    root: _np.ndarray,
) -> _np.ndarray:
    """rotations (C, S, 3, 3), root (C, 3) -> (C, N, 3, 4) float64"""
