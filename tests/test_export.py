"""Exports (npz, glb, bvh) read back by independent readers and compared with the body models.

The references: `smplx.create(...)` fed the file's AMASS keys (SMPL-X npz), Anny's own model fed
the file's native pose parameters and a numpy FK of the file's bone data (Anny npz), a small
numpy glTF evaluator (node TRS -> global matrices -> x inverse binds -> LBS with the file's
weights) against the body model's own full-mesh forward (glb), and a small BVH parser with its
own forward kinematics against the motion's joints (bvh).
"""

import os

import numpy as np
import pytest
import torch

from pykin_grasp import body, export, rotations
from pykin_grasp.body import Pose
from pykin_grasp.motion import BodyRef, MethodContext, ObjectRef, get_method
from pykin_grasp.objects import Table
from pykin_grasp.rotations import axis_angle_to_matrix

# glTF and BVH are Y-up: (x, y, z) Z-up -> (x, z, -y); its transpose turns them back.
Z_UP_TO_Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
MM = 1e-3


def interp_motion(body_model, length=12, seed=0, angle=0.35):
    """`interp` from the standing pose to that pose with every rotation turned by a random
    ~`angle` rad, moved and raised a little; a mug on a table in front. The shape is a random
    one: at Anny's default phenotype its rest and reference bone orientations coincide
    (S_c = I), which would hide a wrong bind frame."""
    shape = body_model.random_shapes(1, seed=seed + 7)
    ref = BodyRef(body_model.backend, shape[0].cpu().numpy())
    context = MethodContext.of(body_model, ref)
    start = body_model.standing_pose(shape)
    generator = torch.Generator().manual_seed(seed)
    turns = axis_angle_to_matrix(angle * torch.randn(body_model.slot_count, 3, generator=generator, dtype=torch.float64))
    target = Pose.from_matrices(
        start.transl + torch.tensor([0.4, -0.6, 0.05], dtype=body_model.dtype),
        start.rotation_matrices() @ turns.to(body_model.dtype),
        len(body_model.body_joints) - 1,
    )
    motion = get_method("interp")(start.to_vector(), target.to_vector(), context, length)
    placement = np.eye(4)
    placement[:3, :3] = axis_angle_to_matrix(np.array([0.0, 0.0, 0.7]))
    placement[:3, 3] = (0.3, -0.9, 0.8)
    return motion.replace(object=ObjectRef("mug", pose=placement), table=Table(height=0.8, center=(0.3, -0.9)))


@pytest.fixture(scope="module")
def anny_motion(anny_body):
    return interp_motion(anny_body)


@pytest.fixture(scope="module")
def smplx_body(synthetic_smplx_dir):
    return body.load("smplx", model_path=synthetic_smplx_dir)


@pytest.fixture(scope="module")
def smplx_motion(smplx_body, synthetic_smplx_dir):
    motion = interp_motion(smplx_body, length=8, seed=1)
    return motion.replace(body=BodyRef("smplx", motion.body.shape, model_path=str(synthetic_smplx_dir)))


def reference_vertices(body_model, motion, frames):
    """(len(frames), V, 3) float64 vertices of the body model's own full-mesh forward."""
    with torch.no_grad():
        pose = Pose.from_vector(motion.X[frames].to(body_model.dtype), body_model)
        shaped = body_model.with_shape(motion.body.shape_tensor(body_model.dtype))
        return shaped.forward(pose, vertices=True).vertices.double().numpy()


# ---- a small glTF evaluator -------------------------------------------------------------------


class GltfFile:
    """The data of a .glb as plain arrays, read with pygltflib."""

    def __init__(self, path):
        import pygltflib

        self.gltf = pygltflib.GLTF2().load(str(path))
        self.blob = self.gltf.binary_blob()

    def array(self, index):
        accessor = self.gltf.accessors[index]
        view = self.gltf.bufferViews[accessor.bufferView]
        dtype = {5126: np.float32, 5121: np.uint8, 5123: np.uint16, 5125: np.uint32}[accessor.componentType]
        width = {"SCALAR": 1, "VEC3": 3, "VEC4": 4, "MAT4": 16}[accessor.type]
        start = view.byteOffset + (accessor.byteOffset or 0)
        data = np.frombuffer(self.blob, dtype=dtype, count=accessor.count * width, offset=start)
        return data.reshape(accessor.count, width) if width > 1 else data

    def local_matrices(self, frame_time):
        """(nodes, 4, 4) float64 local transforms, animated nodes sampled at `frame_time` (LINEAR)."""
        nodes = self.gltf.nodes
        rotation = {i: np.array(n.rotation if n.rotation else [0, 0, 0, 1], dtype=np.float64) for i, n in enumerate(nodes)}
        translation = {
            i: np.array(n.translation if n.translation else [0, 0, 0], dtype=np.float64) for i, n in enumerate(nodes)
        }
        animation = self.gltf.animations[0]
        for channel in animation.channels:
            sampler = animation.samplers[channel.sampler]
            times, values = self.array(sampler.input).astype(np.float64), self.array(sampler.output).astype(np.float64)
            key = int(np.clip(np.searchsorted(times, frame_time) - 1, 0, len(times) - 2))
            fraction = np.clip((frame_time - times[key]) / (times[key + 1] - times[key]), 0.0, 1.0)
            value = (1 - fraction) * values[key] + fraction * values[key + 1]
            if channel.target.path == "rotation":
                rotation[channel.target.node] = value / np.linalg.norm(value)
            else:
                translation[channel.target.node] = value
        matrices = np.tile(np.eye(4), (len(nodes), 1, 1))
        for i, node in enumerate(nodes):
            if node.matrix:
                matrices[i] = np.array(node.matrix, dtype=np.float64).reshape(4, 4).T  # column-major
                continue
            x, y, z, w = rotation[i]
            matrices[i, :3, :3] = [
                [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
            ]
            matrices[i, :3, 3] = translation[i]
        return matrices

    def global_matrices(self, frame_time):
        local = self.local_matrices(frame_time)
        result = np.zeros_like(local)

        def visit(node, parent):
            result[node] = parent @ local[node]
            for child in self.gltf.nodes[node].children or []:
                visit(child, result[node])

        for root in self.gltf.scenes[self.gltf.scene].nodes:
            visit(root, np.eye(4))
        return result

    def skinned_vertices(self, frame_time):
        """(V, 3) the skinned body mesh in the file's (Y-up) world."""
        node = next(n for n in self.gltf.nodes if n.skin is not None)
        skin = self.gltf.skins[node.skin]
        primitive = self.gltf.meshes[node.mesh].primitives[0]
        positions = self.array(primitive.attributes.POSITION).astype(np.float64)
        inverse_binds = self.array(skin.inverseBindMatrices).astype(np.float64).reshape(-1, 4, 4).transpose(0, 2, 1)
        joint_matrices = self.global_matrices(frame_time)[skin.joints] @ inverse_binds
        homogeneous = np.concatenate([positions, np.ones((len(positions), 1))], axis=1)
        posed = np.zeros_like(positions)
        for index in range(4):
            joints = getattr(primitive.attributes, f"JOINTS_{index}", None)
            if joints is None:
                break
            joints = self.array(joints).astype(np.int64)
            weights = self.array(getattr(primitive.attributes, f"WEIGHTS_{index}")).astype(np.float64)
            for k in range(4):
                moved = np.einsum("vij,vj->vi", joint_matrices[joints[:, k]], homogeneous)[:, :3]
                posed += weights[:, k : k + 1] * moved
        return posed


# ---- a small BVH reader ----------------------------------------------------------------------


def read_bvh(path):
    """Joints of a BVH file: names, parents, offsets, channels, End Sites, and the frames' values."""
    tokens = open(path).read().split()
    names, parents, offsets, channels, sites = [], [], [], [], {}
    stack, position = [], 0
    assert tokens[position] == "HIERARCHY"
    position += 1
    while tokens[position] != "MOTION":
        token = tokens[position]
        if token in ("ROOT", "JOINT"):
            names.append(tokens[position + 1])
            parents.append(stack[-1] if stack else -1)
            position += 2
        elif token == "End":  # "End Site { OFFSET x y z }"
            assert tokens[position + 2] == "{" and tokens[position + 3] == "OFFSET"
            sites[stack[-1]] = np.array(tokens[position + 4 : position + 7], dtype=np.float64)
            position += 8
        elif token == "{":
            stack.append(len(names) - 1)
            position += 1
        elif token == "}":
            stack.pop()
            position += 1
        elif token == "OFFSET":
            offsets.append(np.array(tokens[position + 1 : position + 4], dtype=np.float64))
            position += 4
        elif token == "CHANNELS":
            count = int(tokens[position + 1])
            channels.append(tokens[position + 2 : position + 2 + count])
            position += 2 + count
        else:
            raise AssertionError(f"unexpected BVH token {token!r}")
    assert tokens[position + 1] == "Frames:" and tokens[position + 3 : position + 5] == ["Frame", "Time:"]
    frames, frame_time = int(tokens[position + 2]), float(tokens[position + 5])
    values = np.array(tokens[position + 6 :], dtype=np.float64).reshape(frames, -1)
    return names, parents, offsets, channels, sites, frame_time, values


def bvh_positions(names, parents, offsets, channels, sites, values):
    """(T, joints, 3) joint positions and {joint: (T, 3)} End Site positions by the BVH's own FK."""
    frames = len(values)
    world_rotation = np.zeros((frames, len(names), 3, 3))
    world_position = np.zeros((frames, len(names), 3))
    site_positions, column = {}, 0
    for joint, joint_channels in enumerate(channels):
        local, translation = np.tile(np.eye(3), (frames, 1, 1)), np.tile(offsets[joint], (frames, 1))
        for name in joint_channels:
            value = values[:, column]
            column += 1
            if name.endswith("position"):
                translation[:, "XYZ".index(name[0])] += value
                continue
            angle = np.radians(value)
            c, s = np.cos(angle), np.sin(angle)
            axis = np.tile(np.eye(3), (frames, 1, 1))
            i, j = {"X": (1, 2), "Y": (2, 0), "Z": (0, 1)}[name[0]]
            axis[:, i, i], axis[:, i, j], axis[:, j, i], axis[:, j, j] = c, -s, s, c
            local = local @ axis  # channels apply in the order listed
        parent = parents[joint]
        if parent < 0:
            world_rotation[:, joint], world_position[:, joint] = local, translation
        else:
            world_rotation[:, joint] = world_rotation[:, parent] @ local
            moved = np.einsum("tij,tj->ti", world_rotation[:, parent], translation)
            world_position[:, joint] = world_position[:, parent] + moved
    for joint, offset in sites.items():
        site_positions[joint] = world_position[:, joint] + world_rotation[:, joint] @ offset
    return world_position, site_positions


# ---- npz --------------------------------------------------------------------------------------


def test_smplx_npz_feeds_smplx_directly(tmp_path, smplx_body, smplx_motion, synthetic_smplx_dir):
    smplx = pytest.importorskip("smplx")
    path = export.write_npz(smplx_motion, tmp_path / "walk", smplx_body)
    assert path.name == "walk.npz"
    data = dict(np.load(path, allow_pickle=False))
    T = smplx_motion.length
    assert data["poses"].shape == (T, 165) and data["pose_body"].shape == (T, 63) and data["pose_hand"].shape == (T, 90)
    assert data["trans"].shape == (T, 3) and data["betas"].shape == (10,)
    assert str(data["surface_model_type"]) == "smplx" and str(data["gender"]) == "neutral"
    assert float(data["mocap_frame_rate"]) == float(data["mocap_framerate"]) == 30.0
    assert np.isclose(float(data["mocap_time_length"]), T / 30.0)
    np.testing.assert_array_equal(data["pose_hand"][:, :45], 0.0)  # the left hand stays at rest
    parts = [data[key] for key in ("root_orient", "pose_body", "pose_jaw", "pose_eye", "pose_hand")]
    np.testing.assert_array_equal(np.concatenate(parts, 1), data["poses"])

    model = smplx.create(
        str(synthetic_smplx_dir / "SMPLX_NEUTRAL.npz"), model_type="smplx", gender=str(data["gender"]), use_pca=False,
        flat_hand_mean=True, num_betas=10, ext="npz", batch_size=T,
    ).double()  # fmt: skip
    as_tensor = lambda a: torch.as_tensor(np.asarray(a, dtype=np.float64))  # noqa: E731
    output = model(
        betas=as_tensor(data["betas"])[None].expand(T, -1),
        global_orient=as_tensor(data["root_orient"]),
        body_pose=as_tensor(data["pose_body"]),
        left_hand_pose=as_tensor(data["pose_hand"][:, :45]),
        right_hand_pose=as_tensor(data["pose_hand"][:, 45:]),
        jaw_pose=as_tensor(data["pose_jaw"]),
        leye_pose=as_tensor(data["pose_eye"][:, :3]),
        reye_pose=as_tensor(data["pose_eye"][:, 3:]),
        transl=as_tensor(data["trans"]),
    )
    kinematic = list(range(22)) + list(range(40, 55))
    # AMASS's world is Z-up: smplx answers there directly, no turn to undo.
    joints = output.joints[:, kinematic].detach().numpy()
    error = np.linalg.norm(joints - smplx_motion.joints[:, :37].double().numpy(), axis=-1)
    assert error.max() < 1 * MM, f"max joint error {error.max() / MM:.3f} mm"
    # And a mistake in trans (the project's transl instead) would show: the offset is not small.
    assert np.linalg.norm(data["trans"] - smplx_motion.X[:, :3].double().numpy(), axis=1).max() > 1 * MM


def test_anny_npz_reposes(tmp_path, anny_body, anny_motion):
    path = export.write_npz(anny_motion, tmp_path / "walk.npz", anny_body)
    data = dict(np.load(path, allow_pickle=False))
    assert str(data["body_backend"]) == "anny" and float(data["fps"]) == 30.0
    T, N = anny_motion.length, len(anny_body.bone_labels)
    assert data["bone_local_rotations"].shape == (T, N, 3, 3) and data["anny_pose_parameters"].shape == (T, N, 4, 4)
    assert list(data["joint_names"]) == anny_body.joint_names and list(data["bone_names"]) == anny_body.bone_labels
    np.testing.assert_allclose(data["object_pose"], anny_motion.object.pose)
    assert str(data["object_name"]) == "mug" and np.isclose(data["table"][0], 0.8)
    joint_bones = [list(data["bone_names"]).index(name) for name in data["joint_names"][:37]]

    # A numpy FK of the file's own bone data: G_c = G_p D_c, p_c = p_p + G_p o_c.
    parents, offsets = data["bone_parents"], data["bone_rest_offsets"]
    local = data["bone_local_rotations"].astype(np.float64)
    world, heads = np.zeros((T, N, 3, 3)), np.zeros((T, N, 3))
    for bone in range(N):
        if parents[bone] < 0:
            world[:, bone], heads[:, bone] = local[:, bone], data["root_position"]
        else:
            p = parents[bone]
            assert p < bone  # bones come parents first
            world[:, bone] = world[:, p] @ local[:, bone]
            heads[:, bone] = heads[:, p] + world[:, p] @ offsets[bone]
    error = np.linalg.norm(heads[:, joint_bones] - anny_motion.joints[:, :37].double().numpy(), axis=-1)
    assert error.max() < 1 * MM, f"max joint error {error.max() / MM:.3f} mm"

    # Anny's own model, fed the file's native parameters and shape.
    frames = [0, T // 2, T - 1]
    native = anny_body.anny_model(
        pose_parameters=torch.as_tensor(data["anny_pose_parameters"][frames], dtype=torch.float64),
        phenotype_kwargs=torch.as_tensor(data["shape"], dtype=torch.float64)[None],
    )
    own_heads = native["bone_poses"][..., :3, 3].numpy()
    error = np.linalg.norm(own_heads[:, joint_bones] - anny_motion.joints[frames, :37].double().numpy(), axis=-1)
    assert error.max() < 1 * MM, f"max joint error (Anny's forward) {error.max() / MM:.3f} mm"
    # The body model re-poses the file's X and shape to the same joints.
    with torch.no_grad():
        pose = Pose.from_vector(torch.as_tensor(data["X"]), anny_body)
        joints = anny_body.forward(pose, torch.as_tensor(data["shape"])).joints
    np.testing.assert_allclose(joints.numpy(), anny_motion.joints.numpy(), atol=1 * MM, rtol=0)


# ---- glb --------------------------------------------------------------------------------------


def test_anny_glb_skins_to_the_body_models_vertices(tmp_path, anny_body, anny_motion):
    import trimesh

    path = export.write_glb(anny_motion, tmp_path / "walk.glb", anny_body)
    scene = trimesh.load(path)
    assert isinstance(scene, trimesh.Scene) and len(scene.geometry) == 2 + len(anny_motion.table.solids())  # body, object, the solids
    assert sum(len(g.vertices) for g in scene.geometry.values()) > len(anny_body.vertex_bone_weights)

    file = GltfFile(path)
    gltf = file.gltf
    skin = gltf.skins[0]
    assert len(skin.joints) == len(anny_body.bone_labels) == 104
    assert [gltf.nodes[j].name for j in skin.joints] == anny_body.bone_labels
    times_accessor = gltf.accessors[gltf.animations[0].samplers[0].input]
    T = anny_motion.length
    assert times_accessor.count == T and np.isclose(times_accessor.max[0], (T - 1) / 30.0) and times_accessor.min[0] == 0.0
    assert all(s.interpolation == "LINEAR" for s in gltf.animations[0].samplers)
    primitive = gltf.meshes[next(n for n in gltf.nodes if n.skin is not None).mesh].primitives[0]
    weights = file.array(primitive.attributes.WEIGHTS_0).astype(np.float64) + file.array(primitive.attributes.WEIGHTS_1)
    np.testing.assert_allclose(weights.sum(1), 1.0, atol=1e-6)
    # Rules of the glTF spec that its validator checks and readers rely on.
    attributes = primitive.attributes
    influences = np.concatenate([file.array(attributes.JOINTS_0), file.array(attributes.JOINTS_1)], 1)
    set_weights = np.concatenate([file.array(attributes.WEIGHTS_0), file.array(attributes.WEIGHTS_1)], 1)
    assert influences.max() < len(skin.joints) and set_weights.min() >= 0.0
    for row, row_weights in zip(influences[:2000], set_weights[:2000]):
        used = row[row_weights > 0]
        assert len(set(used.tolist())) == len(used)  # no joint twice with a nonzero weight
    position = gltf.accessors[primitive.attributes.POSITION]
    positions = file.array(primitive.attributes.POSITION)
    assert position.min == positions.min(0).tolist() and position.max == positions.max(0).tolist()
    np.testing.assert_allclose(np.linalg.norm(file.array(primitive.attributes.NORMAL), axis=1), 1.0, atol=1e-5)
    for sampler in gltf.animations[0].samplers:
        output = file.array(sampler.output)
        if output.shape[1] == 4:
            np.testing.assert_allclose(np.linalg.norm(output, axis=1), 1.0, atol=1e-5)
    assert len({n.name for n in gltf.nodes}) == len(gltf.nodes)
    assert len(file.array(primitive.indices)) == 3 * len(anny_body.faces)

    frames = [0, T // 3, T - 1]
    expected = reference_vertices(anny_body, anny_motion, frames)
    for frame, reference in zip(frames, expected):
        vertices = file.skinned_vertices(frame / anny_motion.fps) @ Z_UP_TO_Y_UP  # back to Z-up
        error = np.linalg.norm(vertices - reference, axis=1)
        assert error.max() < 1 * MM, f"frame {frame}: max vertex error {error.max() / MM:.3f} mm"
    # Between two keys the file interpolates; at the midpoint the normalised lerp of the
    # quaternions is their slerp, so it must be the pose halfway along every bone's slerp.
    # (A quaternion left on the far hemisphere would turn its bone the long way round.)
    key = T // 3
    with torch.no_grad():
        keys = Pose.from_vector(anny_motion.X[[key, key + 1]], anny_body)
        turns = keys.rotation_matrices()
        middle = rotations.slerp(turns[0], turns[1], torch.tensor([0.5]))[0]
        middle_pose = Pose.from_matrices(keys.transl.mean(0), middle, len(anny_body.body_joints) - 1)
        shaped = anny_body.with_shape(anny_motion.body.shape_tensor())
        between = shaped.forward(middle_pose, vertices=True).vertices.double().numpy()
    halfway = file.skinned_vertices((key + 0.5) / anny_motion.fps) @ Z_UP_TO_Y_UP
    assert np.linalg.norm(halfway - between, axis=1).max() < 1 * MM

    # The object sits where the motion placed it.
    grasp_object = anny_motion.object.load()
    node = next(i for i, n in enumerate(gltf.nodes) if n.name == "object_mug")
    corners = np.c_[grasp_object.mesh.vertices, np.ones(len(grasp_object.mesh.vertices))]
    placed = (file.global_matrices(0.0)[node] @ corners.T).T[:, :3]
    expected_object = grasp_object.mesh.vertices @ anny_motion.object.pose[:3, :3].T + anny_motion.object.pose[:3, 3]
    np.testing.assert_allclose(placed @ Z_UP_TO_Y_UP, expected_object, atol=1e-5)


@pytest.mark.parametrize(
    "furniture",
    [
        Table(height=0.8, size=(1.1, 0.7), center=(0.3, -0.9), yaw=0.4, kind="table", leg_width=0.05, leg_inset=0.06),
        Table(height=0.9, size=(1.2, 0.6), center=(0.3, -0.9), yaw=-0.2, kind="counter"),
        Table(height=1.1, size=(0.9, 0.3), center=(0.3, -0.9), yaw=0.1, kind="shelf", top_thickness=0.025),
    ],
    ids=lambda table: table.kind,
)
def test_the_glb_holds_the_furnitures_solids_as_static_meshes(tmp_path, anny_body, anny_motion, furniture):
    """Read back with pygltflib (every node placed by its parents' matrices) and with trimesh: one
    unskinned, unanimated box per solid of ``Table.solids`` (5 for a table: its top and 4 legs), each
    the solid's corners in the project's Z-up world."""
    import trimesh

    path = export.write_glb(anny_motion.replace(table=furniture), tmp_path / "furniture.glb", anny_body)
    file = GltfFile(path)
    gltf = file.gltf
    solids = furniture.solids()
    prefix = "table_" if furniture.kind == "table" else furniture.kind
    nodes = [i for i, node in enumerate(gltf.nodes) if node.name.startswith(prefix)]
    assert len(nodes) == len(solids) == {"table": 5, "counter": 1, "shelf": 1}[furniture.kind]
    animated = {channel.target.node for channel in gltf.animations[0].channels}
    placed = file.global_matrices(0.0)
    for node, solid in zip(nodes, solids):
        assert gltf.nodes[node].skin is None and node not in animated
        primitive = gltf.meshes[gltf.nodes[node].mesh].primitives[0]
        corners = file.array(primitive.attributes.POSITION).astype(np.float64)
        world = (placed[node] @ np.c_[corners, np.ones(len(corners))].T).T[:, :3] @ Z_UP_TO_Y_UP  # back to Z-up
        expected = solid.mesh().vertices
        # the same 8 corners (each face carries its own copies, for flat shading)
        distance = np.linalg.norm(world[:, None] - expected[None], axis=-1)
        assert distance.min(axis=1).max() < 1e-5 and distance.min(axis=0).max() < 1e-5
        assert len(file.array(primitive.indices)) == 3 * 12
    assert [gltf.nodes[i].name for i in nodes][:2] == (["table_top", "table_leg_1"] if furniture.kind == "table" else [gltf.nodes[nodes[0]].name])
    # trimesh's reading of the scene: the body, the object and the solids, the solids' boxes where
    # the furniture stands (trimesh reads the file's Y-up world)
    scene = trimesh.load(path)
    parts = [scene.graph[name] for name in scene.graph.nodes_geometry if name.startswith(prefix)]
    assert len(scene.geometry) == 2 + len(solids) and len(parts) == len(solids)
    corners = np.concatenate([trimesh.transform_points(scene.geometry[geometry].vertices, transform) for transform, geometry in parts])
    corners = corners @ Z_UP_TO_Y_UP
    np.testing.assert_allclose(corners.min(axis=0), furniture.mesh().bounds[0], atol=1e-5)
    np.testing.assert_allclose(corners.max(axis=0), furniture.mesh().bounds[1], atol=1e-5)


def test_smplx_glb_is_its_linear_blend_skinning(tmp_path, smplx_body, smplx_motion):
    path = export.write_glb(smplx_motion, tmp_path / "walk.glb", smplx_body)
    file = GltfFile(path)
    assert len(file.gltf.skins[0].joints) == 55
    # glTF has no pose correctives: the reference is the model's forward without them.
    smplx_body.has_pose_correctives = False
    try:
        expected = reference_vertices(smplx_body, smplx_motion, [0, smplx_motion.length - 1])
    finally:
        del smplx_body.has_pose_correctives
    for frame, reference in zip([0, smplx_motion.length - 1], expected):
        vertices = file.skinned_vertices(frame / smplx_motion.fps) @ Z_UP_TO_Y_UP
        assert np.linalg.norm(vertices - reference, axis=1).max() < 1 * MM


# ---- bvh --------------------------------------------------------------------------------------


@pytest.mark.parametrize("backend", ["anny", "smplx"])
def test_bvh_forward_kinematics_gives_the_joints(tmp_path, backend, request):
    body_model = request.getfixturevalue("anny_body" if backend == "anny" else "smplx_body")
    motion = request.getfixturevalue(f"{backend}_motion")
    path = export.write_bvh(motion, tmp_path / "walk.bvh", body_model)
    names, parents, offsets, channels, sites, frame_time, values = read_bvh(path)
    assert len(values) == motion.length and np.isclose(frame_time, 1 / 30.0)
    # Depth-first order; each joint under its parent of the body model's joint tree.
    assert sorted(names) == sorted(body_model.joint_names[:37])
    joint_of = [body_model.joint_names.index(name) for name in names]
    assert [body_model.parents[j] for j in joint_of] == [-1 if p < 0 else joint_of[p] for p in parents]
    positions, site_positions = bvh_positions(names, parents, offsets, channels, sites, values)
    joints = motion.joints.double().numpy()
    error = np.linalg.norm(positions @ Z_UP_TO_Y_UP - joints[:, joint_of], axis=-1)
    assert error.max() < 1 * MM, f"max joint error {error.max() / MM:.3f} mm"
    for finger in body_model.fingers:
        tip = site_positions[names.index(body_model.joint_names[finger.joints[2]])] @ Z_UP_TO_Y_UP
        assert np.linalg.norm(tip - joints[:, finger.tip], axis=-1).max() < 1 * MM


def test_a_motion_without_object_or_table(tmp_path, anny_body, anny_motion):
    import trimesh

    alone = anny_motion.replace(object=None, table=None)
    paths = export.export(alone, tmp_path, body_model=anny_body)
    scene = trimesh.load(paths["glb"])
    assert list(scene.geometry) == ["body"]
    data = np.load(paths["npz"], allow_pickle=False)
    assert "object_pose" not in data.files and np.isnan(data["table"]).all()


# ---- export() and bad input ---------------------------------------------------------------------


def test_export_writes_every_format_into_the_folder(tmp_path, anny_body, anny_motion):
    paths = export.export(anny_motion, tmp_path / "out", body_model=anny_body)
    assert list(paths) == ["npz", "glb", "bvh"]
    assert all(paths[name] == tmp_path / "out" / f"motion.{name}" and paths[name].stat().st_size > 0 for name in paths)
    assert sorted(os.listdir(tmp_path / "out")) == ["motion.bvh", "motion.glb", "motion.npz"]  # no temporary left
    only = export.export(anny_motion, tmp_path / "one", formats="bvh", body_model=anny_body)
    assert list(only) == ["bvh"]
    with pytest.raises(ValueError, match=r"unknown export format.*'fbx'.*npz.*glb.*bvh"):
        export.export(anny_motion, tmp_path / "none", formats=("npz", "fbx"), body_model=anny_body)
    with pytest.raises(ValueError, match="no export format given"):
        export.export(anny_motion, tmp_path / "none", formats="", body_model=anny_body)
    assert not (tmp_path / "none").exists()


def test_bad_input_gets_clear_errors(tmp_path, anny_body, anny_motion, smplx_body):
    broken = anny_motion.replace(X=anny_motion.X.clone())
    broken.X[3, 10] = float("nan")  # tensors stay mutable inside the frozen Motion
    for write in (export.write_npz, export.write_glb, export.write_bvh):
        with pytest.raises(ValueError, match="NaN"):
            write(broken, tmp_path / "broken", anny_body)
    with pytest.raises(ValueError, match="NaN"):
        export.export(broken, tmp_path / "broken_folder", body_model=anny_body)
    assert not list(tmp_path.iterdir())

    with pytest.raises(ValueError, match="'anny' body but body_model is 'smplx'"):
        export.write_bvh(anny_motion, tmp_path / "wrong.bvh", smplx_body)
    odd_shape = anny_motion.replace(body=BodyRef("anny", np.zeros(3)))
    with pytest.raises(ValueError, match="3 parameters, this anny model takes 6"):
        export.write_npz(odd_shape, tmp_path / "wrong.npz", anny_body)
    with pytest.raises(TypeError, match="BodyModel"):
        export.write_npz(anny_motion, tmp_path / "wrong.npz", "anny")
    with pytest.raises(TypeError, match="Motion"):
        export.write_npz(anny_motion.X, tmp_path / "wrong.npz", anny_body)

    (tmp_path / "a_file").write_text("")
    with pytest.raises(ValueError, match="is a file, not a folder"):
        export.write_npz(anny_motion, tmp_path / "a_file" / "walk.npz", anny_body)
    (tmp_path / "a_folder.bvh").mkdir()
    with pytest.raises(ValueError, match="is a folder"):
        export.write_bvh(anny_motion, tmp_path / "a_folder.bvh", anny_body)
    with pytest.raises(ValueError, match="is a file, expected a folder"):
        export.export(anny_motion, tmp_path / "a_file", body_model=anny_body)
    if os.geteuid() != 0:  # root writes anywhere
        locked = tmp_path / "locked"
        locked.mkdir(mode=0o500)
        with pytest.raises(PermissionError, match="not writable"):
            export.write_npz(anny_motion, locked / "walk.npz", anny_body)


def test_bvhio_reads_the_same_joints(tmp_path, anny_body, anny_motion):
    bvhio = pytest.importorskip("bvhio")
    path = export.write_bvh(anny_motion, tmp_path / "walk.bvh", anny_body)
    root = bvhio.readAsHierarchy(str(path))
    joints = anny_motion.joints.double().numpy()
    for frame in (0, anny_motion.length - 1):
        root.loadPose(frame)
        for joint, _, _ in root.layout():
            position = np.array(list(joint.PositionWorld), dtype=np.float64) @ Z_UP_TO_Y_UP
            expected = joints[frame, anny_body.joint_names.index(joint.Name)]
            assert np.linalg.norm(position - expected) < 1 * MM, joint.Name


BLENDER_SCRIPT = r'''
import builtins, json, sys
numpy_parent, glb, bvh, out = sys.argv[sys.argv.index("--") + 1 :]
sys.path.append(numpy_parent)  # this test's numpy, if Blender's Python has none (its glTF importer needs it)
# Debian's Blender 3.4 runs on Python 3.11, where its BVH importer's open(path, "rU") fails.
_open = builtins.open
builtins.open = lambda file, mode="r", *a, **k: _open(file, mode.replace("U", ""), *a, **k)
import bpy

frames = [0, 5, 11]
result = {}
bpy.ops.wm.read_factory_settings(use_empty=True)
scene = bpy.context.scene
scene.render.fps = 30
bpy.ops.import_scene.gltf(filepath=glb)
body = bpy.data.objects["body"]
armature = next(o for o in bpy.data.objects if o.type == "ARMATURE")
result["bones"] = len(armature.data.bones)
result["frame_range"] = list(armature.animation_data.action.frame_range)
result["glb"] = []
for frame in frames:  # the importer puts time 0 at frame 0
    scene.frame_set(frame)
    evaluated = body.evaluated_get(bpy.context.evaluated_depsgraph_get())
    mesh = evaluated.to_mesh()
    result["glb"].append([list(evaluated.matrix_world @ v.co) for v in mesh.vertices])
    evaluated.to_mesh_clear()
bpy.ops.wm.read_factory_settings(use_empty=True)
scene = bpy.context.scene
bpy.ops.import_anim.bvh(filepath=bvh, global_scale=1.0, frame_start=1, use_fps_scale=False, axis_forward="-Z", axis_up="Y")
armature = next(o for o in bpy.data.objects if o.type == "ARMATURE")
result["bvh_names"] = [b.name for b in armature.pose.bones]
result["bvh"] = []
for frame in frames:
    scene.frame_set(frame + 1)
    result["bvh"].append([list(armature.matrix_world @ b.head) for b in armature.pose.bones])
with open(out, "w") as stream:
    json.dump(result, stream)
'''


def test_blender_imports_the_glb_and_the_bvh(tmp_path, anny_body, anny_motion):
    """The real importer of the tool most users animate in: skips where Blender is not installed."""
    import json
    import shutil
    import subprocess

    blender = shutil.which("blender")
    if blender is None:
        pytest.skip("Blender is not installed")
    glb = export.write_glb(anny_motion, tmp_path / "walk.glb", anny_body)
    bvh = export.write_bvh(anny_motion, tmp_path / "walk.bvh", anny_body)
    script, out = tmp_path / "check.py", tmp_path / "blender.json"
    script.write_text(BLENDER_SCRIPT)
    numpy_parent = os.path.dirname(os.path.dirname(np.__file__))
    completed = subprocess.run(
        [blender, "-b", "--factory-startup", "--python", str(script), "--", numpy_parent, str(glb), str(bvh), str(out)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert completed.returncode == 0 and out.exists(), completed.stdout[-3000:] + completed.stderr[-3000:]
    result = json.loads(out.read_text())
    assert result["bones"] == 104 and result["frame_range"] == [0.0, anny_motion.length - 1.0]
    frames = [0, 5, 11]
    # Blender turns glTF's Y-up into its Z-up: the project's world, no turn to undo.
    expected = reference_vertices(anny_body, anny_motion, frames)
    error = np.linalg.norm(np.array(result["glb"]) - expected, axis=-1)
    assert error.max() < 1 * MM, f"Blender's skinning differs by {error.max() / MM:.3f} mm"
    order = [anny_body.joint_names.index(name) for name in result["bvh_names"]]
    joints = anny_motion.joints.double().numpy()[frames][:, order]
    assert len(result["bvh_names"]) == 37
    error = np.linalg.norm(np.array(result["bvh"]) - joints, axis=-1)
    assert error.max() < 1 * MM, f"Blender's BVH joints differ by {error.max() / MM:.3f} mm"
