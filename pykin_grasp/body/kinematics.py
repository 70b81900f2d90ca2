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

Everything here is a function over tensors, differentiable and device-agnostic. Posing works
bone-major, (N, ..., 3, 3): bones first, then any batch dims, because on the CPU gathering
and scattering whole rows is many times faster than strided (..., N, 3, 3) slices; the backend
classes only prepare the constant tensors and transpose at the public boundary.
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


# below this many 3x3 products, one batched matmul is faster than the outer products' dozen
# small ops (forward and backward: an optimiser re-posing a few bones of a few frames)
_FEW_MATRICES = 4096


def _matmul3(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """a @ b for stacks of 3x3 matrices as three outer products (column k of a times row k
    of b): on the CPU, torch's batched matmul of millions of tiny matrices is several times
    slower, and this form stores no (..., 3, 3, 3) temporary. A few matrices: one matmul."""
    if max(a.numel(), b.numel()) < 9 * _FEW_MATRICES:
        return torch.matmul(a, b)
    return a[..., :, 0:1] * b[..., 0:1, :] + a[..., :, 1:2] * b[..., 1:2, :] + a[..., :, 2:3] * b[..., 2:3, :]


def _apply3(a: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """a @ v for stacks of 3x3 matrices and 3-vectors, column by column (a few: one matmul)."""
    if max(a.numel(), 3 * v.numel()) < 9 * _FEW_MATRICES:
        return torch.matmul(a, v[..., None])[..., 0]
    return a[..., :, 0] * v[..., 0:1] + a[..., :, 1] * v[..., 1:2] + a[..., :, 2] * v[..., 2:3]


def apply_rotations(rotations: torch.Tensor, vectors: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotations applied to (..., 3) vectors (broadcasting), without batched matmul."""
    return _apply3(rotations, vectors)


def forward_kinematics(
    levels: DepthLevels,
    local_rotations: torch.Tensor,
    rest_offsets: torch.Tensor,
    root_position: torch.Tensor,
    outputs: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """World rotations and head positions of the bones.

    Bones come first in every tensor (bone-major layout): a level is then a contiguous block,
    and gathering parents (and its backward, a scatter-add) moves whole rows.

    Args:
        levels: the tree, from `depth_levels`.
        local_rotations: (N, ..., 3, 3) D_c, world-aligned local rotations; the root's is its
            world rotation.
        rest_offsets: (N, ..., 3) o_c, the head of each bone in its parent's world-aligned frame
            at the identity pose, metres (the root's entry is ignored); broadcasts over (...).
        root_position: (..., 3) the root's head in the world, metres.
        outputs: (N',) int64 bones to return, default all N in order.
    Returns:
        world_rotations: (N', ..., 3, 3) G_c.
        heads: (N', ..., 3) p_c, metres.
    """
    device = local_rotations.device
    sizes = [last - first for first, last in levels.slices]
    # torch.split, not slicing: its backward is one concatenation, where each slice's would
    # fill a zero gradient the size of the whole input.
    rotations = local_rotations.index_select(0, levels.order.to(device)).split(sizes, dim=0)
    offsets = rest_offsets.index_select(0, levels.order.to(device)).split(sizes, dim=0)
    batch = torch.broadcast_shapes(local_rotations.shape[1:-2], rest_offsets.shape[1:-1], root_position.shape[:-1])
    level_rotations = [rotations[0].expand(1, *batch, 3, 3)]
    level_heads = [root_position[None].expand(1, *batch, 3)]
    for level, parent_positions in enumerate(levels.parent_positions, start=1):
        parent_positions = parent_positions.to(device)
        parent_rotations = level_rotations[-1].index_select(0, parent_positions)
        parent_heads = level_heads[-1].index_select(0, parent_positions)
        level_rotations.append(_matmul3(parent_rotations, rotations[level]))
        level_heads.append(parent_heads + _apply3(parent_rotations, offsets[level]))
    positions = levels.inverse.to(device)
    if outputs is not None:
        positions = positions[outputs.to(device)]
    world_rotations = torch.cat(level_rotations, dim=0).index_select(0, positions)
    heads = torch.cat(level_heads, dim=0).index_select(0, positions)
    return world_rotations, heads


def skinning_transforms(
    world_rotations: torch.Tensor,
    heads: torch.Tensor,
    rest_heads: torch.Tensor,
    rest_rotation_offsets: torch.Tensor | None = None,
) -> torch.Tensor:
    """Rigid transforms from the rest mesh to the posed mesh, one per bone (bone-major).

    Args:
        world_rotations: (N, ..., 3, 3) G_c from `forward_kinematics`.
        heads: (N, ..., 3) p_c from `forward_kinematics`, metres.
        rest_heads: (N, ..., 3) h_c, the bone heads of the rest mesh, metres.
        rest_rotation_offsets: (N, ..., 3, 3) S_c, or None for identities.
    Returns:
        (N, ..., 3, 4) [R | t] with v_posed = R v_rest + t.
    """
    rotations = world_rotations if rest_rotation_offsets is None else _matmul3(world_rotations, rest_rotation_offsets)
    translations = heads - _apply3(rotations, rest_heads)
    return torch.cat([rotations, translations[..., None]], dim=-1)


def linear_blend_skinning(
    rest_vertices: torch.Tensor, bone_weights: torch.Tensor, transforms: torch.Tensor
) -> torch.Tensor:
    """Linear blend skinning with dense weights (vertex-major in, vertex-major out).

    The transforms are blended first, for every vertex and pose at once, by one matrix
    product (V, N) @ (N, ... * 12); the blend is then applied element-wise.

    Args:
        rest_vertices: (V, ..., 3) rest (or pose-corrected) vertices, metres; broadcasts.
        bone_weights: (V, N) skinning weights, rows summing to 1.
        transforms: (N, ..., 3, 4) from `skinning_transforms`.
    Returns:
        (V, ..., 3) posed vertices, metres.
    """
    batch = transforms.shape[1:-2]
    blended = (bone_weights @ transforms.reshape(transforms.shape[0], -1)).reshape(-1, *batch, 3, 4)
    return _apply3(blended[..., :3], rest_vertices) + blended[..., 3]


@dataclass(frozen=True)
class SkinningGroup:
    """Consecutive vertices [first, last) and the only bones that carry any of them.

    Attributes:
        first, last: the block of vertices.
        bones: (Ng,) int64 bone rows of the transforms.
        weights: (last - first, Ng) their skinning weights on those bones.
    """

    first: int
    last: int
    bones: torch.Tensor
    weights: torch.Tensor


def skinning_groups(bone_weights: torch.Tensor) -> tuple[SkinningGroup, ...]:
    """Cut (V, N) skinning weights into blocks of consecutive vertices sharing a main bone.

    Each vertex has few bones of nonzero weight, so skinning a block against the union of
    its bones does a fraction of the dense (V, N) work. Order vertices by main bone first
    (as `BodyModel` does) for few, tight blocks.
    """
    main_bone = bone_weights.argmax(1)
    breaks = (torch.nonzero(main_bone[1:] != main_bone[:-1]).flatten() + 1).tolist()
    groups = []
    for first, last in zip([0] + breaks, breaks + [len(main_bone)]):
        bones = torch.nonzero((bone_weights[first:last] != 0).any(0)).flatten()
        groups.append(SkinningGroup(first, last, bones, bone_weights[first:last, bones].clone()))
    return tuple(groups)


def shared_skinning_features(rest_vertices: torch.Tensor, groups: tuple[SkinningGroup, ...]) -> tuple[torch.Tensor, ...]:
    """Phi of `skin_shared_rest_vertices`, one (Bs, Vg, 4 Ng) block per group: it depends on the
    rest vertices (Bs, V, 3) and the weights only, so a fixed shape computes it once."""
    shape_count = rest_vertices.shape[0]
    homogeneous = torch.cat([rest_vertices, torch.ones_like(rest_vertices[..., :1])], dim=-1)
    features = []
    for group in groups:
        weights = group.weights.to(device=rest_vertices.device, dtype=rest_vertices.dtype)
        block = weights[None, :, :, None] * homogeneous[:, group.first : group.last, None, :]
        features.append(block.reshape(shape_count, group.last - group.first, 4 * len(group.bones)))
    return tuple(features)


def skin_shared_rest_vertices(
    rest_vertices: torch.Tensor,
    groups: tuple[SkinningGroup, ...],
    transforms: torch.Tensor,
    features: tuple[torch.Tensor, ...] | None = None,
) -> torch.Tensor:
    """Linear blend skinning of many poses of the same rest vertices, as matrix products.

    v[b, v] = sum_k w[v, k] T[k, b] [r_v; 1] is linear in the transforms, so with
    Phi[v, (k, j)] = w[v, k] [r_v; 1]_j it is Phi (V, 4N) @ T (4N, 3 M) for the M poses of a
    shape: no (poses, V, 12) blend is ever stored, and the backward is one more product. The
    products run per `SkinningGroup`, over its own few bones. Use `linear_blend_skinning`
    when the rest vertices change with the pose.

    Args:
        rest_vertices: (Bs, V, 3) rest vertices of Bs shapes, metres.
        groups: from `skinning_groups` of the (V, N) weights; they must cover the V vertices.
        transforms: (N, Bs, M, 3, 4) bone-major transforms, M poses per shape.
        features: `shared_skinning_features(rest_vertices, groups)` if already computed.
    Returns:
        (Bs, M, V, 3) posed vertices, metres.
    """
    shape_count, vertex_count = rest_vertices.shape[:2]
    pose_count = transforms.shape[2]
    if features is None:
        features = shared_skinning_features(rest_vertices, groups)
    device = transforms.device
    # One gather for every group's bones (one scatter-add in the backward), then split.
    group_bones = torch.cat([group.bones for group in groups]).to(device)
    group_transforms = transforms.index_select(0, group_bones).split([len(g.bones) for g in groups], dim=0)
    posed = []
    for group, block, bone_transforms in zip(groups, features, group_transforms):
        # (Ng, Bs, M, 3, 4) -> (Bs, Ng, 4, M, 3) -> (Bs, 4 Ng, 3 M)
        stacked = bone_transforms.permute(1, 0, 4, 2, 3).reshape(shape_count, 4 * len(group.bones), 3 * pose_count)
        posed.append(torch.bmm(block, stacked))
    if groups[-1].last != vertex_count:
        raise ValueError(f"the skinning groups cover {groups[-1].last} vertices, not {vertex_count}")
    return torch.cat(posed, dim=1).reshape(shape_count, vertex_count, pose_count, 3).transpose(1, 2)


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
