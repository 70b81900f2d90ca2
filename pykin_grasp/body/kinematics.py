"""Pure-function kinematics core shared by every body backend.

A skeleton is a tree of bones given in depth order (see `depth_levels`). Each bone has a
*rest offset*: where its head sits in its parent's world-aligned frame when every local
rotation is the identity. Posing composes, from the root outward,

    G_c = G_p D_c            p_c = p_p + G_p o_c

where D_c is the bone's local rotation, expressed in world-aligned axes of the rest pose
(the SMPL-X convention), G its world rotation and p its head. Skinning then needs, per bone,
the rigid transform from the rest mesh to the posed one, T_c = [G_c S_c | p_c - G_c S_c h_c],
where h_c is the rest head and S_c a constant per-bone rotation (identity for SMPL-X; Anny's
reference-from-rest orientation, see `anny_model.py`).

Everything here is a function over tensors with any leading batch dims (`...`), differentiable,
and device-agnostic; the backend classes only prepare the constant tensors.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class DepthLevels:
    """A bone tree cut into depth levels, so posing costs one batched product per level.

    Attributes:
        order: (N,) int64, bone indices sorted by depth (root first); each level is a slice of it.
        inverse: (N,) int64, the position of each bone in `order`.
        slices: (first, last) positions in `order` of each level.
        parent_positions: per level after the root, (n_level,) int64 positions of the parents
            within the previous level's slice.
    """

    order: torch.Tensor
    inverse: torch.Tensor
    slices: tuple[tuple[int, int], ...]
    parent_positions: tuple[torch.Tensor, ...]


def depth_levels(parents: list[int]) -> DepthLevels:
    """Cut a bone tree into depth levels.

    Args:
        parents: N parent indices; the root (index 0) has -1 and every other bone a parent < N.
    Returns:
        the `DepthLevels` of the tree.
    """
    if not parents or parents[0] >= 0 or any(p < 0 for p in parents[1:]):
        raise ValueError("parents must have the single root at index 0 (parent -1)")
    children: list[list[int]] = [[] for _ in parents]
    for bone, parent in enumerate(parents[1:], start=1):
        if parent >= len(parents):
            raise ValueError(f"bone {bone} has parent {parent}, outside the {len(parents)} bones")
        children[parent].append(bone)
    order = [0]
    slices = [(0, 1)]
    parent_positions: list[torch.Tensor] = []
    first = 0
    while True:
        last = len(order)
        positions = []
        for position in range(first, last):
            for child in children[order[position]]:
                order.append(child)
                positions.append(position - first)
        if len(order) == last:
            break
        slices.append((last, len(order)))
        parent_positions.append(torch.tensor(positions, dtype=torch.int64))
        first = last
    if len(order) != len(parents):
        raise ValueError("every bone must descend from the root (the tree has a cycle)")
    order_tensor = torch.tensor(order, dtype=torch.int64)
    return DepthLevels(
        order=order_tensor,
        inverse=torch.argsort(order_tensor),
        slices=tuple(slices),
        parent_positions=tuple(parent_positions),
    )


def forward_kinematics(
    levels: DepthLevels,
    local_rotations: torch.Tensor,
    rest_offsets: torch.Tensor,
    root_position: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """World rotations and head positions of every bone.

    Args:
        levels: the tree, from `depth_levels`.
        local_rotations: (..., N, 3, 3) D_c, world-aligned local rotations; the root's is its
            world rotation.
        rest_offsets: (..., N, 3) o_c, the head of each bone in its parent's world-aligned frame
            at the identity pose, metres (the root's entry is ignored).
        root_position: (..., 3) the root's head in the world, metres.
    Returns:
        world_rotations: (..., N, 3, 3) G_c.
        heads: (..., N, 3) p_c, metres.
    """
    order = levels.order.to(local_rotations.device)
    rotations = local_rotations.index_select(-3, order)
    offsets = rest_offsets.index_select(-2, order)
    batch = torch.broadcast_shapes(rotations.shape[:-3], offsets.shape[:-2], root_position.shape[:-1])
    level_rotations = [rotations[..., 0:1, :, :].expand(*batch, 1, 3, 3)]
    level_heads = [root_position[..., None, :].expand(*batch, 1, 3)]
    for (first, last), parent_positions in zip(levels.slices[1:], levels.parent_positions):
        parent_positions = parent_positions.to(local_rotations.device)
        parent_rotations = level_rotations[-1].index_select(-3, parent_positions)
        parent_heads = level_heads[-1].index_select(-2, parent_positions)
        level_rotations.append(parent_rotations @ rotations[..., first:last, :, :])
        level_heads.append(
            parent_heads + (parent_rotations @ offsets[..., first:last, :, None])[..., 0]
        )
    inverse = levels.inverse.to(local_rotations.device)
    world_rotations = torch.cat(level_rotations, dim=-3).index_select(-3, inverse)
    heads = torch.cat(level_heads, dim=-2).index_select(-2, inverse)
    return world_rotations, heads


def skinning_transforms(
    world_rotations: torch.Tensor,
    heads: torch.Tensor,
    rest_heads: torch.Tensor,
    rest_rotation_offsets: torch.Tensor | None = None,
) -> torch.Tensor:
    """Rigid transforms from the rest mesh to the posed mesh, one per bone.

    Args:
        world_rotations: (..., N, 3, 3) G_c from `forward_kinematics`.
        heads: (..., N, 3) p_c from `forward_kinematics`, metres.
        rest_heads: (..., N, 3) h_c, the bone heads of the rest mesh, metres.
        rest_rotation_offsets: (..., N, 3, 3) S_c, or None for identities.
    Returns:
        (..., N, 3, 4) [R | t] with v_posed = R v_rest + t.
    """
    rotations = world_rotations if rest_rotation_offsets is None else world_rotations @ rest_rotation_offsets
    translations = heads - (rotations @ rest_heads[..., None])[..., 0]
    return torch.cat([rotations, translations[..., None]], dim=-1)


def linear_blend_skinning(
    rest_vertices: torch.Tensor, bone_weights: torch.Tensor, transforms: torch.Tensor
) -> torch.Tensor:
    """Linear blend skinning with dense weights.

    Blending the transforms first (one matrix product over the bones) and applying the blend
    to each vertex keeps memory at (..., V, 12) instead of (..., V, N, 12).

    Args:
        rest_vertices: (..., V, 3) rest (or pose-corrected) vertices, metres.
        bone_weights: (V, N) skinning weights, rows summing to 1.
        transforms: (..., N, 3, 4) from `skinning_transforms`.
    Returns:
        (..., V, 3) posed vertices, metres.
    """
    flat = transforms.reshape(*transforms.shape[:-2], 12)
    blended = (bone_weights @ flat).reshape(*flat.shape[:-2], bone_weights.shape[0], 3, 4)
    return (blended[..., :3] @ rest_vertices[..., None])[..., 0] + blended[..., 3]


def seal_boundary_with_fan(faces) -> "list[list[int]]":
    """Close every boundary loop of a triangle mesh with a fan of triangles, adding no vertex.

    The fan of a loop l_0..l_{n-1} is (l_0, l_{i+1}, l_i), i = 1..n-2: each of its triangles
    runs the loop's boundary edges backwards, so the winding stays consistent with the mesh.

    Args:
        faces: (F, 3) int triangles, each edge used once (boundary) or twice.
    Returns:
        the (F', 3) sealing triangles as a list (empty if the mesh is already closed).
    Raises:
        ValueError: when the boundary is not made of simple loops (a non-manifold cut).
    """
    import numpy as np

    faces_array = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    half_edges = np.concatenate([faces_array[:, [0, 1]], faces_array[:, [1, 2]], faces_array[:, [2, 0]]])
    present = {(int(a), int(b)) for a, b in half_edges}
    next_on_boundary: dict[int, int] = {}
    for a, b in present:
        if (b, a) not in present:
            if a in next_on_boundary:
                raise ValueError(f"vertex {a} starts two boundary edges: the cut is not a simple loop")
            next_on_boundary[a] = b
    caps: list[list[int]] = []
    while next_on_boundary:
        start = next(iter(next_on_boundary))
        loop = [start]
        vertex = next_on_boundary.pop(start)
        while vertex != start:
            if vertex not in next_on_boundary:
                raise ValueError("the boundary does not close into loops")
            loop.append(vertex)
            vertex = next_on_boundary.pop(vertex)
        if len(loop) < 3:
            raise ValueError("a boundary loop has fewer than 3 vertices")
        caps.extend([loop[0], loop[i + 1], loop[i]] for i in range(1, len(loop) - 1))
    return caps


def cut_and_seal_patch(faces: torch.Tensor, is_patch_vertex: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """A closed patch (the right hand) cut out of a body mesh and sealed where it was cut.

    Args:
        faces: (F, 3) int64 triangles of the full mesh.
        is_patch_vertex: (V,) bool, the vertices that may belong to the patch.
    Returns:
        vertex_ids: (Vh,) int64 vertices of the largest connected patch of hand triangles.
        hand_faces: (Fh, 3) int64 triangles over `vertex_ids` (local indices): the patch plus
            a fan over each boundary loop, so the mesh is closed with no vertex added.
    """
    import numpy as np
    import scipy.sparse
    import scipy.sparse.csgraph

    faces_np = faces.cpu().numpy()
    inside = faces_np[is_patch_vertex.cpu().numpy()[faces_np].all(1)]
    if len(inside) == 0:
        raise ValueError("no triangle has all its vertices in the patch")
    # Connected patches of triangles through shared vertices: keep the largest (the hand).
    vertex_count = int(faces_np.max()) + 1
    rows = np.repeat(np.arange(len(inside)), 3)
    incidence = scipy.sparse.csr_matrix((np.ones(len(rows)), (rows, inside.reshape(-1))), shape=(len(inside), vertex_count))
    _, labels = scipy.sparse.csgraph.connected_components(incidence @ incidence.T, directed=False)
    patch = inside[labels == np.bincount(labels).argmax()]
    vertex_ids = np.unique(patch)
    local = np.searchsorted(vertex_ids, patch)
    caps = np.asarray(seal_boundary_with_fan(local), dtype=np.int64).reshape(-1, 3)
    hand_faces = np.concatenate([local, caps])
    return torch.from_numpy(vertex_ids), torch.from_numpy(hand_faces)
