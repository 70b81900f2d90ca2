"""Motion as a binary glTF (.glb): the body as a skinned, animated mesh; the object and the furniture's
solids (a table's top and legs, a counter, a shelf's board) static meshes beside it.

The rig. Every bone of the backend (Anny's 104, SMPL-X's 55) is a node. The project skins a
vertex with T_c = [G_c S_c | p_c - G_c S_c h_c] (see `body.kinematics`): G_c the bone's world
rotation, p_c its head, h_c its rest head, S_c a constant rotation (Anny's reference-from-rest,
identity for SMPL-X). glTF skins with (joint's global matrix) x (inverse bind matrix), so with
the bind frame B_c = S_c^T U_c at h_c (U_c: the bone's frame at the identity pose, Anny's
reference orientation, identity for SMPL-X) the joint's global matrix is [G_c U_c | p_c] and
T_c = [G_c U_c | p_c] [B_c | h_c]^-1 exactly. Each joint's local transform is then rotation
U_p^T D_c U_c and translation U_p^T o_c (D_c the pose's world-aligned local rotation, o_c the
rest offset), the root's rotation G_0 U_0 and translation its head.

The world. glTF is Y-up: one top node turns the project's Z-up world to it, (x, y, z) ->
(x, z, -y); the skeleton, the object and the furniture hang under it, so a viewer shows the
scene upright and a reader that undoes that node gets the project's coordinates back.

Weights. Anny skins some vertices with up to 9 bones; keeping the 4 largest (renormalised)
moves vertices by up to a few cm in strong poses, so the file carries the 8 largest in two
sets (JOINTS_0/WEIGHTS_0 the 4 largest, JOINTS_1/WEIGHTS_1 the next 4), summing to 1 together.
Readers that take one set (three.js) renormalise it and get the top-4 skinning. glTF has no
pose-dependent shape: SMPL-X's pose correctives are not in the file (its mesh is plain LBS).
"""

from __future__ import annotations

import math

import numpy as np

from pykin_grasp.export._common import Z_UP_TO_Y_UP, PosedRig, continuous_quaternions, quaternions_xyzw

# The largest number of bone influences per vertex the file keeps (two sets of 4).
MAX_INFLUENCES = 8
_FLOAT, _UNSIGNED_BYTE, _UNSIGNED_SHORT, _UNSIGNED_INT = 5126, 5121, 5123, 5125
_DTYPES = {_FLOAT: np.float32, _UNSIGNED_BYTE: np.uint8, _UNSIGNED_SHORT: np.uint16, _UNSIGNED_INT: np.uint32}
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963
_COLOURS = {"body": (0.82, 0.64, 0.54, 1.0), "object": (0.25, 0.5, 0.85, 1.0), "table": (0.55, 0.42, 0.3, 1.0)}


class _Buffer:
    """One binary buffer, its views and accessors, filled as the file is built."""

    def __init__(self, gltf):
        self.gltf = gltf
        self.chunks: list[bytes] = []
        self.length = 0

    def accessor(self, array: np.ndarray, component: int, kind: str, target: int | None = None, bounds: bool = False) -> int:
        import pygltflib

        data = np.ascontiguousarray(array, dtype=_DTYPES[component])
        raw = data.tobytes()
        self.gltf.bufferViews.append(
            pygltflib.BufferView(buffer=0, byteOffset=self.length, byteLength=len(raw), target=target)
        )
        padding = (-len(raw)) % 4  # every view starts 4-byte aligned, as vertex attributes must
        self.chunks.append(raw + b"\0" * padding)
        self.length += len(raw) + padding
        width = {"SCALAR": 1, "VEC3": 3, "VEC4": 4, "MAT4": 16}[kind]
        rows = data.reshape(-1, width)
        accessor = pygltflib.Accessor(
            bufferView=len(self.gltf.bufferViews) - 1, componentType=component, count=len(rows), type=kind
        )
        if bounds:
            accessor.min = [float(v) for v in rows.min(0)]
            accessor.max = [float(v) for v in rows.max(0)]
        self.gltf.accessors.append(accessor)
        return len(self.gltf.accessors) - 1

    def blob(self) -> bytes:
        return b"".join(self.chunks)


def top_weights(weights: np.ndarray, count: int) -> tuple[np.ndarray, np.ndarray]:
    """The `count` largest skinning weights of each vertex, renormalised to sum 1.

    Args:
        weights: (V, N) dense weights, rows summing to 1.
    Returns:
        joints (V, count) int64 bone indices (largest first) and weights (V, count) float64.
    """
    order = np.argsort(-weights, axis=1, kind="stable")[:, :count]
    kept = np.take_along_axis(weights, order, axis=1)
    kept = kept / kept.sum(1, keepdims=True)
    order = np.where(kept > 0, order, 0)  # padding influences point at bone 0 with weight 0
    return order, kept


def bind_matrices(rig: PosedRig) -> np.ndarray:
    """(N, 4, 4) inverse bind matrices [B_c | h_c]^-1 with B_c = S_c^T U_c (row-major here)."""
    bind = rig.rotation_offsets.transpose(0, 2, 1) @ rig.reference_orientations
    inverse = np.zeros((len(bind), 4, 4))
    inverse[:, :3, :3] = bind.transpose(0, 2, 1)
    inverse[:, :3, 3] = -np.einsum("nji,nj->ni", bind, rig.rest_heads)
    inverse[:, 3, 3] = 1.0
    return inverse


def joint_locals(rig: PosedRig, local_rotations: np.ndarray, root_positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Local glTF rotations and translations of every joint node.

    Args:
        local_rotations: (T, N, 3, 3) D_c; root_positions: (T, 3).
    Returns:
        rotations (T, N, 3, 3) and translations (T, N, 3).
    """
    U = rig.reference_orientations
    parents = np.array(rig.bone_parents)
    parents[0] = 0
    rotations = U[parents].transpose(0, 2, 1)[None] @ local_rotations @ U[None]
    rotations[:, 0] = local_rotations[:, 0] @ U[0]
    constant = np.einsum("nji,nj->ni", U[parents], rig.rest_offsets)
    translations = np.broadcast_to(constant, (len(local_rotations), len(U), 3)).copy()
    translations[:, 0] = root_positions
    return rotations, translations


def _mesh(gltf, buffer: _Buffer, name: str, vertices, faces, normals, material: int, extra_attributes=None) -> int:
    import pygltflib

    attributes = pygltflib.Attributes(
        POSITION=buffer.accessor(vertices, _FLOAT, "VEC3", _ARRAY_BUFFER, bounds=True),
        NORMAL=buffer.accessor(normals, _FLOAT, "VEC3", _ARRAY_BUFFER),
    )
    for key, value in (extra_attributes or {}).items():
        setattr(attributes, key, value)
    indices = buffer.accessor(np.asarray(faces).reshape(-1), _UNSIGNED_INT, "SCALAR", _ELEMENT_ARRAY_BUFFER, bounds=True)
    gltf.meshes.append(
        pygltflib.Mesh(
            name=name, primitives=[pygltflib.Primitive(attributes=attributes, indices=indices, material=material)]
        )
    )
    return len(gltf.meshes) - 1


def _unit_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V, 3) area-weighted vertex normals; vertices no face uses get +Z (glTF wants unit normals)."""
    face_normals = np.cross(vertices[faces[:, 1]] - vertices[faces[:, 0]], vertices[faces[:, 2]] - vertices[faces[:, 0]])
    normals = np.zeros_like(vertices)
    for corner in range(3):
        np.add.at(normals, faces[:, corner], face_normals)
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    return np.where(length > 1e-12, normals / np.maximum(length, 1e-12), np.array([0.0, 0.0, 1.0]))


def _solid_name(kind: str, index: int) -> str:
    """The node name of the furniture's solid ``index`` (``Table.solids`` order: the top, then the legs)."""
    if kind == "table":
        return "table_top" if index == 0 else f"table_leg_{index}"
    return {"counter": "counter", "shelf": "shelf_board"}.get(kind, kind) if index == 0 else f"{kind}_{index}"


def build_gltf(motion, rig: PosedRig, grasp_object=None):
    """The `pygltflib.GLTF2` of a motion (its binary blob set), ready for `save_binary`."""
    import pygltflib
    import torch
    import trimesh

    model = rig.body_model
    gltf = pygltflib.GLTF2(asset=pygltflib.Asset(generator="pykin-grasp", version="2.0"))
    gltf.scene = 0
    buffer = _Buffer(gltf)
    for name, colour in _COLOURS.items():
        gltf.materials.append(
            pygltflib.Material(
                name=name,
                pbrMetallicRoughness=pygltflib.PbrMetallicRoughness(
                    baseColorFactor=list(colour), metallicFactor=0.0, roughnessFactor=0.8
                ),
                doubleSided=False,
            )
        )
    material = {name: i for i, name in enumerate(_COLOURS)}

    # Node 0 turns Z-up into glTF's Y-up; nodes 1..N are the bones.
    turn = quaternions_xyzw(Z_UP_TO_Y_UP)
    gltf.nodes.append(pygltflib.Node(name="z_up_world", rotation=[float(v) for v in turn], children=[]))
    bone_count = len(rig.bone_names)
    identity = np.broadcast_to(np.eye(3), (1, bone_count, 3, 3))
    rest_rotations, rest_translations = joint_locals(rig, identity, rig.rest_heads[None, 0])
    rest_quaternions = quaternions_xyzw(rest_rotations[0])
    for bone in range(bone_count):
        gltf.nodes.append(
            pygltflib.Node(
                name=rig.bone_names[bone],
                rotation=[float(v) for v in rest_quaternions[bone]],
                translation=[float(v) for v in rest_translations[0, bone]],
                children=[],
            )
        )
    for bone, parent in enumerate(rig.bone_parents):
        holder = gltf.nodes[0] if parent < 0 else gltf.nodes[1 + parent]
        holder.children.append(1 + bone)

    # The body: the shape's rest mesh, skinned by every bone.
    with torch.no_grad():
        rest_vertices = model.with_shape(motion.body.shape_tensor(model.dtype).to(model.device)).rest_vertices()[0]
    vertices = rest_vertices.cpu().numpy().astype(np.float64)
    faces = model.faces.cpu().numpy()
    weights = model.vertex_bone_weights.cpu().numpy().astype(np.float64)
    influences = min(MAX_INFLUENCES, int((weights > 0).sum(1).max()))
    set_count = math.ceil(influences / 4)
    joints, kept = top_weights(weights, 4 * set_count)
    joint_component = _UNSIGNED_BYTE if bone_count <= 256 else _UNSIGNED_SHORT
    skin_attributes = {}
    for index in range(set_count):
        columns = slice(4 * index, 4 * index + 4)
        skin_attributes[f"JOINTS_{index}"] = buffer.accessor(joints[:, columns], joint_component, "VEC4", _ARRAY_BUFFER)
        skin_attributes[f"WEIGHTS_{index}"] = buffer.accessor(kept[:, columns], _FLOAT, "VEC4", _ARRAY_BUFFER)
    normals = _unit_normals(vertices, faces)
    body_mesh = _mesh(gltf, buffer, "body", vertices, faces, normals, material["body"], skin_attributes)
    # Column-major: the transpose's rows are the matrix's columns.
    inverse_binds = bind_matrices(rig).transpose(0, 2, 1)
    gltf.skins.append(
        pygltflib.Skin(
            name=f"{model.backend}_skeleton",
            joints=list(range(1, 1 + bone_count)),
            skeleton=1,
            inverseBindMatrices=buffer.accessor(inverse_binds.reshape(-1, 16), _FLOAT, "MAT4"),
        )
    )
    # A skinned mesh's own node transform is ignored by readers: keep it at the top, unmoved.
    gltf.nodes.append(pygltflib.Node(name="body", mesh=body_mesh, skin=0))
    top_nodes = [0, len(gltf.nodes) - 1]

    # The object (its frame placed by the motion's object pose) and the furniture, static.
    if grasp_object is not None:
        mesh = grasp_object.mesh
        object_vertices, object_faces = np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)
        index = _mesh(gltf, buffer, grasp_object.name, object_vertices, object_faces,
                      _unit_normals(object_vertices, object_faces), material["object"])  # fmt: skip
        pose = np.eye(4) if motion.object is None else motion.object.pose
        matrix = [float(v) for v in pose.T.reshape(-1)]  # column-major
        gltf.nodes.append(pygltflib.Node(name=f"object_{grasp_object.name}", mesh=index, matrix=matrix))
        gltf.nodes[0].children.append(len(gltf.nodes) - 1)
    if motion.table is not None:
        # The furniture: a node per solid (a table's top and each leg, a counter's block, a shelf's
        # board), each a box of its own size about its centre, the node placing it (Blender lists
        # and selects the parts by name).
        for index, solid in enumerate(motion.table.solids()):
            box = trimesh.creation.box(extents=2 * np.asarray(solid.half, dtype=np.float64))
            box_vertices, box_faces = np.asarray(box.vertices, dtype=np.float64), np.asarray(box.faces, dtype=np.int64)
            # Flat-shaded box: each face its own corners, so normals do not blend across the edges.
            corners = box_vertices[box_faces].reshape(-1, 3)
            flat_faces = np.arange(len(corners)).reshape(-1, 3)
            normals = np.repeat(np.asarray(box.face_normals, dtype=np.float64), 3, axis=0)
            name = _solid_name(motion.table.kind, index)
            mesh_index = _mesh(gltf, buffer, name, corners, flat_faces, normals, material["table"])
            matrix = [float(v) for v in solid.transform().T.reshape(-1)]  # column-major
            gltf.nodes.append(pygltflib.Node(name=name, mesh=mesh_index, matrix=matrix))
            gltf.nodes[0].children.append(len(gltf.nodes) - 1)
    gltf.scenes.append(pygltflib.Scene(name="motion", nodes=top_nodes))

    # The animation: every driven bone's rotation, the root's translation, one key per frame.
    rotations, translations = joint_locals(rig, rig.local_rotations, rig.root_positions)
    quaternions = continuous_quaternions(quaternions_xyzw(rotations))
    times = np.arange(rig.frame_count, dtype=np.float64) / motion.fps
    time_accessor = buffer.accessor(times, _FLOAT, "SCALAR", bounds=True)
    samplers, channels = [], []

    def animate(node: int, path: str, values: np.ndarray, kind: str) -> None:
        output = buffer.accessor(values, _FLOAT, kind)
        samplers.append(pygltflib.AnimationSampler(input=time_accessor, output=output, interpolation="LINEAR"))
        target = pygltflib.AnimationChannelTarget(node=node, path=path)
        channels.append(pygltflib.AnimationChannel(sampler=len(samplers) - 1, target=target))

    for bone in np.flatnonzero(rig.driven):
        animate(1 + int(bone), "rotation", quaternions[:, bone], "VEC4")
    animate(1, "translation", translations[:, 0], "VEC3")
    name = str(motion.info.get("method", "motion"))
    gltf.animations.append(pygltflib.Animation(name=name, samplers=samplers, channels=channels))

    blob = buffer.blob()
    gltf.buffers.append(pygltflib.Buffer(byteLength=len(blob)))
    gltf.set_binary_blob(blob)
    return gltf
