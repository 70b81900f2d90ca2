"""The in-betweening network: naive in-between, shapes, masking, any T, the losses of eqs. 1-7
against hand-computed values, generation as Motions, checkpoints and their refusals."""

import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from pykin_grasp import rotations
from pykin_grasp.model.config import ModelConfig
from pykin_grasp.model.losses import LossCounts, fingers_in_wrist_frame, loss_counts, loss_terms
from pykin_grasp.model.network import InBetweenTransformer, naive_inbetween

TINY = ModelConfig.named("tiny")


@pytest.fixture(scope="module")
def kinematics(anny_body):
    from pykin_grasp.model.inbetweener import BodyKinematics

    return BodyKinematics(anny_body)


@pytest.fixture(scope="module")
def dataset_dir(anny_body, tmp_path_factory):
    from model_cases import write_small_dataset

    return write_small_dataset(tmp_path_factory.mktemp("model_data") / "ds", anny_body)


@pytest.fixture(scope="module")
def batch(dataset_dir):
    from pykin_grasp import data

    train = data.GraspMotionDataset(dataset_dir, "train")
    return data.collate_sequences([train[i] for i in range(4)])


def random_network(kinematics, config=TINY, seed=0):
    """A tiny network with a non-zero head (the zero-initialised head would give dX = 0)."""
    sig = kinematics.signature
    torch.manual_seed(seed)
    network = InBetweenTransformer(config, sig.pose_dim, sig.num_joints, sig.num_bones, sig.body_counts)
    with torch.no_grad():
        network.head.weight.normal_(0, 0.05)
        network.head.bias.normal_(0, 0.05)
    return network.eval()


def ends(batch):
    rows = torch.arange(batch["X"].shape[0])
    last = batch["length"] - 1
    return batch["X"][:, 0], batch["X"][rows, last], batch["joints"][:, 0], batch["joints"][rows, last]


# ---- the naive in-between -----------------------------------------------------------------------


def test_naive_inbetween_lerps_translation_and_joints_and_slerps_rotations(batch, kinematics):
    X0, XT, J0, JT = ends(batch)
    naive = naive_inbetween(X0, XT, J0, JT, batch["length"], kinematics.body_counts)
    B, T = batch["X"].shape[:2]
    assert naive.X.shape == (B, T, 225) and naive.joints.shape == (B, T, 42, 3)
    assert torch.equal(naive.mask, batch["mask"])
    for b in range(B):
        L = int(batch["length"][b])
        assert torch.equal(naive.X[b, 0], X0[b]) and torch.equal(naive.X[b, L - 1], XT[b])
        assert naive.given[b].nonzero().flatten().tolist() == [0, L - 1]
        i = L // 3
        w = i / (L - 1)
        assert torch.allclose(naive.X[b, i, :3], X0[b, :3] + w * (XT[b, :3] - X0[b, :3]), atol=1e-6)
        assert torch.allclose(naive.joints[b, i], J0[b] + w * (JT[b] - J0[b]), atol=1e-6)
        start = rotations.rotation_6d_to_matrix(X0[b, 3:].reshape(-1, 6))
        end = rotations.rotation_6d_to_matrix(XT[b, 3:].reshape(-1, 6))
        expected = rotations.matrix_to_rotation_6d(rotations.slerp(start, end, torch.tensor([w]))[0]).flatten()
        assert torch.allclose(naive.X[b, i, 3:], expected, atol=1e-5)
        assert torch.equal(naive.X[b, L:], XT[b].expand(T - L, -1))  # padding repeats the target


def test_smoothstep_timing_eases_the_same_lerp(batch, kinematics):
    X0, XT, J0, JT = ends(batch)
    linear = naive_inbetween(X0, XT, J0, JT, batch["length"], kinematics.body_counts)
    eased = naive_inbetween(X0, XT, J0, JT, batch["length"], kinematics.body_counts, "smoothstep")
    for b in range(len(X0)):
        L = int(batch["length"][b])
        i = L // 3
        u = i / (L - 1)
        s = 3 * u * u - 2 * u**3
        assert torch.allclose(eased.joints[b, i], J0[b] + s * (JT[b] - J0[b]), atol=1e-6)
        assert torch.allclose(eased.X[b, i, :3], X0[b, :3] + s * (XT[b, :3] - X0[b, :3]), atol=1e-6)
        assert torch.equal(eased.X[b, [0, L - 1]], linear.X[b, [0, L - 1]])
        # at rest at both ends: its first and last steps are shorter than the linear ones
        first, last = (eased.joints[b, 1] - J0[b]).norm(), (JT[b] - eased.joints[b, L - 2]).norm()
        assert first < 0.5 * (linear.joints[b, 1] - J0[b]).norm() and last < 0.5 * (JT[b] - linear.joints[b, L - 2]).norm()
    with pytest.raises(ValueError, match="naive_timing"):
        ModelConfig(naive_timing="cubic")


def test_ramps_timing_rests_at_both_ends_and_walks_at_constant_speed_between():
    from pykin_grasp.model.network import frame_weights

    lengths = torch.tensor([2, 3, 30, 48, 100, 142])
    weights = frame_weights(lengths, 142, torch.float64, "ramps", 20)
    for row, length in enumerate(lengths.tolist()):
        w = weights[row, :length]
        assert float(w[0]) == 0.0 and float(w[-1]) == 1.0 and bool((weights[row, length:] == 1).all())
        speed = torch.diff(w) * (length - 1)  # 1 = the linear timing's speed
        assert bool((speed >= 0).all()) and float(speed.max()) <= 1.5 + 1e-9
        if length >= 48:  # at rest at both ends; for long motions, constant between the ramps
            assert float(speed[0]) < 0.02 and float(speed[-1]) < 0.02
        if length >= 100:
            middle = speed[22 : length - 23]
            assert float(middle.max() - middle.min()) < 1e-9
            torch.testing.assert_close(middle, torch.full_like(middle, (length - 1) / (length - 21)))
    # the ramp's first frames: position r S(i / r), S(t) = t³ - t⁴ / 2, over the total L - 1 - r
    i = torch.arange(1, 20, dtype=torch.float64)
    torch.testing.assert_close(weights[4, 1:20], 20 * ((i / 20) ** 3 - 0.5 * (i / 20) ** 4) / 79)


def test_the_change_is_faded_next_to_the_given_frames(batch, kinematics):
    X0, XT, J0, JT = ends(batch)
    naive = naive_inbetween(X0, XT, J0, JT, batch["length"], kinematics.body_counts)
    plain = random_network(kinematics, TINY)
    faded = random_network(kinematics, replace(TINY, fade_frames=6))
    with torch.no_grad():
        a, b = plain(naive, batch["bone_lengths"]).delta, faded(naive, batch["bone_lengths"]).delta
    for row in range(len(X0)):
        L = int(batch["length"][row])
        for i in range(1, L - 1):
            u = min(i, L - 1 - i, 6) / 6
            torch.testing.assert_close(b[row, i], a[row, i] * (3 * u * u - 2 * u**3), atol=1e-6, rtol=1e-5)
    with pytest.raises(ValueError, match="fade_frames"):
        ModelConfig(fade_frames=-1)


def test_naive_inbetween_refuses_bad_lengths(batch, kinematics):
    X0, XT, J0, JT = ends(batch)
    with pytest.raises(ValueError, match=">= 2"):
        naive_inbetween(X0, XT, J0, JT, torch.tensor([1, 5, 5, 5]), kinematics.body_counts)
    with pytest.raises(ValueError, match="D = 9"):
        naive_inbetween(X0[:, :100], XT[:, :100], J0, JT, batch["length"], kinematics.body_counts)


# ---- the network ---------------------------------------------------------------------------------


@pytest.mark.parametrize("skeleton", ["add", "token"])
def test_network_keeps_the_given_frames_and_ignores_padding(batch, kinematics, skeleton):
    network = random_network(kinematics, replace(TINY, skeleton=skeleton))
    X0, XT, J0, JT = ends(batch)
    naive = naive_inbetween(X0, XT, J0, JT, batch["length"], kinematics.body_counts)
    with torch.no_grad():
        out = network(naive, batch["bone_lengths"])
        B, T, D = naive.X.shape
        assert out.X.shape == (B, T, D) and out.contact_logits.shape == (B, T, 2)
        assert ((out.contacts >= 0) & (out.contacts <= 1)).all()
        inside = naive.mask & ~naive.given
        assert (out.delta[inside].abs().sum(-1) > 0).all()  # the network does move the in-between frames
        assert torch.equal(out.X[naive.given], naive.X[naive.given])  # and never the given ones
        assert (out.delta[~naive.mask] == 0).all()
        # One sequence alone (no padding) gives what it gives inside the padded batch.
        b = int(torch.argmin(batch["length"]))
        L = int(batch["length"][b])
        alone = naive_inbetween(X0[b : b + 1], XT[b : b + 1], J0[b : b + 1], JT[b : b + 1], batch["length"][b : b + 1], kinematics.body_counts)
        single = network(alone, batch["bone_lengths"][b : b + 1])
        assert torch.allclose(single.X[0], out.X[b, :L], atol=1e-5)
        assert torch.allclose(single.contact_logits[0], out.contact_logits[b, :L], atol=1e-5)
        # The skeleton code conditions the frames.
        other = network(naive, batch["bone_lengths"] * 1.1)
        assert not torch.allclose(other.X[inside], out.X[inside])


def test_network_handles_every_length_up_to_its_maximum(batch, kinematics):
    config = replace(TINY, max_length=180)
    network = random_network(kinematics, config)
    X0, XT, J0, JT = ends(batch)
    for length in (2, 3, 17, 111, 180):  # the data's are 20-40
        lengths = torch.full((1,), length)
        naive = naive_inbetween(X0[:1], XT[:1], J0[:1], JT[:1], lengths, kinematics.body_counts)
        with torch.no_grad():
            out = network(naive, batch["bone_lengths"][:1])
        assert out.X.shape == (1, length, 225) and torch.isfinite(out.X).all()
        assert torch.equal(out.X[0, -1], XT[0]) and torch.equal(out.X[0, 0], X0[0])
    lengths = torch.full((1,), 181)
    naive = naive_inbetween(X0[:1], XT[:1], J0[:1], JT[:1], lengths, kinematics.body_counts)
    with pytest.raises(ValueError, match="up to 180 frames"):
        network(naive, batch["bone_lengths"][:1])


def test_paper_config_is_the_papers_size():
    paper = ModelConfig.named("paper")
    assert (paper.layers, paper.width, paper.heads) == (8, 512, 4)
    default = ModelConfig.named("default")
    assert (default.w_smooth, default.w_joints, default.w_fingers, default.lr) == (1.0, 5.0, 20.0, 1e-4)
    assert default.max_length >= 180
    with pytest.raises(ValueError, match="divisible"):
        ModelConfig(width=30, heads=4)
    with pytest.raises(ValueError, match="unknown model config"):
        ModelConfig.named("huge")
    with pytest.raises(ValueError, match="unknown model config keys"):
        ModelConfig.from_json({"layerz": 3})


def test_config_file_overrides_its_base(tmp_path):
    path = tmp_path / "c.json"
    path.write_text('{"base": "paper", "layers": 2}')
    config = ModelConfig.resolve(path)
    assert config.layers == 2 and config.width == 512


# ---- the losses, by hand -----------------------------------------------------------------------------

# A tiny layout: Jb = 1, Jh = 1, so D = 9 + 6 + 6 = 21; B = 1, T = 4 with the last frame padding.
BODY_COUNT = 1


def tiny_inputs():
    T, D = 4, 21
    true_X = torch.zeros(1, T, D)
    pred_X = torch.zeros(1, T, D)
    pred_X[0, 1, 0:3] = torch.tensor([1.0, -2.0, 0.0])  # translation error 3 on frame 1
    pred_X[0, 1, 3:9] = 0.5  # root error 6 * 0.5 = 3 on frame 1
    pred_X[0, 2, 9:15] = torch.tensor([1.0, 0, 0, 0, 0, 0])  # body error 1 on frame 2
    pred_X[0, 2, 15:21] = -0.25  # hand error 1.5 on frame 2
    pred_X[0, 3] = 100.0  # padding: must not count
    true_c = torch.tensor([[[1.0, 0.0], [1.0, 1.0], [0.0, 0.0], [1.0, 1.0]]])
    pred_c = torch.tensor([[[0.5, 0.5], [1.0, 1.0], [0.0, 0.6], [0.0, 0.0]]])
    mask = torch.tensor([[True, True, True, False]])
    return pred_X, pred_c, true_X, true_c, mask


def test_l1_and_l2_match_hand_computed_values():
    pred_X, pred_c, true_X, true_c, mask = tiny_inputs()
    config = replace(TINY, w_joints=0.0, w_fingers=0.0)
    terms = loss_terms(pred_X, pred_c, true_X, true_c, mask, config, BODY_COUNT)
    # Three valid frames.
    assert terms.translation.item() == pytest.approx(3.0 / 3)
    assert terms.root.item() == pytest.approx(3.0 / 3)
    assert terms.body.item() == pytest.approx(1.0 / 3)
    assert terms.hand.item() == pytest.approx(1.5 / 3)
    assert terms.contact.item() == pytest.approx((np.sqrt(0.5) + 0.0 + 0.6) / 3)
    assert terms.l1.item() == pytest.approx(1 + 1 + 1 / 3 + 0.5 + (np.sqrt(0.5) + 0.6) / 3)
    # L2 over the two valid pairs (0,1), (1,2): the root error steps 0 -> 3 -> 0 (3 + 3),
    # the body 0 -> 0 -> 1 (1), the hand 0 -> 0 -> 1.5 (1.5).
    assert terms.l2.item() == pytest.approx((3 + 3) / 2 + 1 / 2 + 1.5 / 2)
    assert terms.l3.item() == 0 and terms.l4.item() == 0
    assert terms.total.item() == pytest.approx(terms.l1.item() + 1.0 * terms.l2.item())


def test_l3_and_l4_match_hand_computed_values():
    pred_X, pred_c, true_X, true_c, mask = tiny_inputs()
    true_joints = torch.zeros(1, 4, 2, 3)
    pred_joints = torch.zeros(1, 4, 2, 3)
    pred_joints[0, 1, 0] = torch.tensor([0.1, 0.0, -0.2])  # error 0.3 on frame 1
    pred_joints[0, 2, 1, 2] = 0.4  # error 0.4 on frame 2
    pred_joints[0, 3] = 50.0  # padding
    # velocity errors: pair (0,1): 0.3, pair (1,2): 0.3 + 0.4; acceleration error of triple (0,1,2):
    # e2 - 2 e1 + e0 = |(−0.2, 0, 0.4)| + |(0, 0, 0)| ... per coordinate: joint 0: 0 - 2 (0.1, 0, -0.2) = (-0.2, 0, 0.4)
    # -> 0.6; joint 1: (0, 0, 0.4) -> 0.4.
    expected_l3 = (0.3 + 0.4) / 3 + (0.3 + 0.7) / 2 + (0.6 + 0.4) / 1
    pred_fingers = torch.zeros(1, 4, 3, 3)
    pred_fingers[0, 0, 2] = torch.tensor([0.01, 0.02, 0.03])
    true_fingers = torch.zeros(1, 4, 3, 3)
    true_fingers[0, 3] = 9.0  # padding
    config = replace(TINY, w_smooth=0.0)
    terms = loss_terms(pred_X, pred_c, true_X, true_c, mask, config, BODY_COUNT, pred_joints, true_joints, pred_fingers, true_fingers)
    assert terms.l3.item() == pytest.approx(expected_l3, rel=1e-5)
    assert terms.l4.item() == pytest.approx(0.06 / 3, rel=1e-5)
    assert terms.total.item() == pytest.approx(terms.l1.item() + 5 * expected_l3 + 20 * 0.06 / 3, rel=1e-5)
    # Global counts (DDP) replace the local denominators.
    doubled = LossCounts(frames=torch.tensor(6.0), pairs=torch.tensor(4.0), triples=torch.tensor(2.0))
    halved = loss_terms(pred_X, pred_c, true_X, true_c, mask, config, BODY_COUNT, pred_joints, true_joints, pred_fingers, true_fingers, counts=doubled)
    assert halved.total.item() == pytest.approx(terms.total.item() / 2, rel=1e-5)
    counts = loss_counts(mask)
    assert (counts.frames.item(), counts.pairs.item(), counts.triples.item()) == (3, 2, 1)


def test_losses_refuse_missing_joints():
    pred_X, pred_c, true_X, true_c, mask = tiny_inputs()
    with pytest.raises(ValueError, match="L3"):
        loss_terms(pred_X, pred_c, true_X, true_c, mask, TINY, BODY_COUNT)


def test_fingers_in_the_wrist_frame_do_not_move_with_the_body(anny_body, kinematics):
    """L4's frame: rotating and moving the whole body leaves the wrist-frame fingers unchanged,
    and they equal R_w^T (J_f - J_w) with the wrist rotation of the body model's forward."""
    from pykin_grasp.body import Pose

    pose = anny_body.standing_pose()
    spin = rotations.axis_angle_to_matrix(torch.tensor([0.3, -0.5, 1.0]))
    moved = Pose(pose.transl + torch.tensor([0.5, -1.0, 0.1]), rotations.matrix_to_rotation_6d(spin @ rotations.rotation_6d_to_matrix(pose.root_orient)), pose.body_pose, pose.hand_pose)
    shaped = anny_body.with_shape(anny_body.default_shape())
    _, a = kinematics.joints_and_fingers(shaped, pose.to_vector())
    joints, b = kinematics.joints_and_fingers(shaped, moved.to_vector())
    assert torch.allclose(a, b, atol=1e-5)
    out = anny_body.forward(moved)
    assert torch.allclose(joints, out.joints, atol=1e-6)
    wrist = anny_body.arm_chain[2]
    R = out.joint_rotations[wrist]
    expected = (out.joints[kinematics.fingers] - out.joints[wrist]) @ R
    assert torch.allclose(b, expected, atol=1e-6)
    assert len(kinematics.fingers) == 20 and wrist not in kinematics.fingers


def test_training_loss_poses_the_prediction_with_each_sequences_shape(batch, kinematics, anny_body):
    from pykin_grasp.body import Pose
    from pykin_grasp.model.training import training_loss

    network = random_network(kinematics).train()
    terms = training_loss(network, kinematics, batch, TINY)
    assert torch.isfinite(terms.total) and terms.l3 > 0 and terms.l4 > 0
    terms.total.backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in network.parameters())
    assert network.frame_in.weight.grad.abs().sum() > 0
    # The ground-truth joints of the data are the body model's forward of X with that shape.
    b = 1
    L = int(batch["length"][b])
    with torch.no_grad():
        joints = anny_body.forward(Pose.from_vector(batch["X"][b, :L], anny_body), batch["shape"][b]).joints
    assert torch.allclose(joints, batch["joints"][b, :L], atol=1e-5)


# ---- generation -----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def inbetweener(anny_body, kinematics, dataset_dir):
    from pykin_grasp import data
    from pykin_grasp.model.inbetweener import InBetweener
    from pykin_grasp.model.training import compute_statistics

    network = random_network(kinematics, replace(TINY, max_length=200))
    compute_statistics(network, kinematics, data.GraspMotionDataset(dataset_dir, "train"))
    return InBetweener(network, anny_body)


def test_generate_makes_motions_that_end_on_the_target(inbetweener, batch, anny_body):
    from pykin_grasp.body import Pose
    from pykin_grasp.motion import Motion

    X0, XT, _, _ = ends(batch)
    shape = batch["shape"][0]
    k = batch["bone_lengths"][0]
    motion = inbetweener.generate(X0[0], XT[0], k, 150, shape=shape)  # far past the data's 20-40 frames
    assert isinstance(motion, Motion)
    assert motion.X.shape == (150, 225) and motion.joints.shape == (150, 42, 3) and motion.contacts.shape == (150, 2)
    assert torch.equal(motion.X[0], X0[0]) and torch.equal(motion.X[-1], XT[0])
    with torch.no_grad():
        expected = anny_body.forward(Pose.from_vector(motion.X, anny_body), shape).joints
    assert torch.allclose(motion.joints, expected, atol=1e-5)
    assert torch.allclose(motion.joints[-1], expected[-1])  # END-MJD 0 by construction
    # In-between 6D rotations are proper (orthonormal rows).
    R = rotations.rotation_6d_to_matrix(motion.X[:, 3:].reshape(150, -1, 6))
    assert torch.allclose(rotations.matrix_to_rotation_6d(R).flatten(-2), motion.X[:, 3:], atol=1e-5)
    assert motion.timings["model"] > 0 and np.array_equal(motion.body.shape, shape.numpy())


def test_generate_batched_equals_one_at_a_time(inbetweener, batch):
    X0, XT, _, _ = ends(batch)
    lengths = [25, 60, 33, 2]
    motions = inbetweener.generate(X0, XT, batch["bone_lengths"], lengths, shape=batch["shape"])
    assert [m.X.shape[0] for m in motions] == lengths
    for b, length in enumerate(lengths):
        alone = inbetweener.generate(X0[b], XT[b], batch["bone_lengths"][b], length, shape=batch["shape"][b])
        assert torch.allclose(alone.X, motions[b].X, atol=1e-5)
        assert torch.allclose(alone.contacts, motions[b].contacts, atol=1e-5)


def test_generate_refuses_bad_input(inbetweener, batch):
    X0, XT, _, _ = ends(batch)
    k = batch["bone_lengths"][0]
    with pytest.raises(ValueError, match=r"initial_X must have shape \(225,\)"):
        inbetweener.generate(X0[0, :10], XT[0], k, 30)
    with pytest.raises(ValueError, match="k must have shape"):
        inbetweener.generate(X0[0], XT[0], k[:5], 30)
    with pytest.raises(ValueError, match=r"\[2, 200\]"):
        inbetweener.generate(X0[0], XT[0], k, 201)
    with pytest.raises(ValueError, match="NaN"):
        inbetweener.generate(torch.full((225,), float("nan")), XT[0], k, 30)


def test_generate_with_a_method_context(inbetweener, batch, anny_body):
    from pykin_grasp.motion import BodyRef, MethodContext

    X0, XT, _, _ = ends(batch)
    body = BodyRef("anny", batch["shape"][2].numpy())
    context = MethodContext.of(anny_body, body)
    motion = inbetweener.generate(X0[2], XT[2], None, 41, context=context)
    assert motion.body == body and motion.X.shape == (41, 225)
    explicit = inbetweener.generate(X0[2], XT[2], batch["bone_lengths"][2], 41, shape=batch["shape"][2])
    assert torch.allclose(motion.X, explicit.X, atol=1e-5)


# ---- checkpoints -----------------------------------------------------------------------------------


def test_checkpoint_round_trip(inbetweener, batch, tmp_path, anny_body):
    from pykin_grasp.model.inbetweener import InBetweener

    path = tmp_path / "m.safetensors"
    inbetweener.save(path, {"command": "pykin-grasp train --data d --out r", "seed": 0})
    assert path.read_bytes()[8:9] == b"{"  # a safetensors header (u64 length, then JSON), no pickle
    loaded = InBetweener.from_checkpoint(path, anny_body)
    for name, tensor in inbetweener.network.state_dict().items():
        assert torch.equal(tensor, loaded.network.state_dict()[name])
    assert loaded.config == inbetweener.config
    assert loaded.metadata["training"]["command"].startswith("pykin-grasp train")
    assert loaded.metadata["body"]["joint_names"] == list(anny_body.joint_names)
    X0, XT, _, _ = ends(batch)
    a = inbetweener.generate(X0[0], XT[0], batch["bone_lengths"][0], 30, shape=batch["shape"][0])
    b = loaded.generate(X0[0], XT[0], batch["bone_lengths"][0], 30, shape=batch["shape"][0])
    assert torch.equal(a.X, b.X)


def _rewrite(path, out, edit_metadata=None, edit_tensors=None, new_digest=True):
    """A copy of a checkpoint with its metadata or tensors edited; ``new_digest``: the tensors'
    digest recorded anew (a consistent forgery), else the old one kept (a corrupted file)."""
    import json

    from safetensors import safe_open
    from safetensors.torch import save_file

    from pykin_grasp.model.checkpoint import tensors_digest

    with safe_open(str(path), "pt") as handle:
        metadata = json.loads(handle.metadata()["pykin_grasp"])
        tensors = {name: handle.get_tensor(name) for name in handle.keys()}
    if edit_metadata:
        edit_metadata(metadata)
    if edit_tensors:
        edit_tensors(tensors)
        if new_digest:
            metadata["tensors_sha256"] = tensors_digest(tensors)
    save_file(tensors, str(out), metadata={"pykin_grasp": json.dumps(metadata)})
    return out


def test_checkpoint_refusals(inbetweener, tmp_path, anny_body):
    from safetensors.torch import save_file

    from pykin_grasp.model.checkpoint import CheckpointError
    from pykin_grasp.model.inbetweener import InBetweener

    good = tmp_path / "good.safetensors"
    inbetweener.save(good)

    def refused(path, pattern):
        with pytest.raises(CheckpointError, match=pattern):
            InBetweener.from_checkpoint(path, anny_body)

    refused(tmp_path / "absent.safetensors", "no checkpoint at")
    truncated = tmp_path / "truncated.safetensors"
    truncated.write_bytes(good.read_bytes()[:-100])
    refused(truncated, "corrupt or truncated")
    garbage = tmp_path / "garbage.safetensors"
    garbage.write_bytes(b"\x00" * 64)
    refused(garbage, "not a readable safetensors")
    pickled = tmp_path / "pickled.pt"
    torch.save(inbetweener.network.state_dict(), pickled)
    refused(pickled, "not a readable safetensors")
    foreign = tmp_path / "foreign.safetensors"
    save_file({"w": torch.zeros(2)}, str(foreign))
    refused(foreign, "not written by pykin-grasp")
    refused(_rewrite(good, tmp_path / "magic.safetensors", lambda m: m.update(magic="pykin-grasp training state")), "is not a 'pykin-grasp in-betweener' file")
    refused(_rewrite(good, tmp_path / "version.safetensors", lambda m: m.update(format_version=99)), "format version 99")
    refused(_rewrite(good, tmp_path / "backend.safetensors", lambda m: m["body"].update(backend="smplx")), "trained for the 'smplx' body model")
    refused(_rewrite(good, tmp_path / "dims.safetensors", lambda m: m["body"].update(pose_dim=231)), "pose_dim is 231")
    refused(_rewrite(good, tmp_path / "names.safetensors", lambda m: m["body"]["joint_names"].__setitem__(3, "spine99")), "joint 3 is 'spine99'")
    refused(_rewrite(good, tmp_path / "width.safetensors", lambda m: m["config"].update(width=64, ffn=128)), "tensor .* the config needs")
    refused(_rewrite(good, tmp_path / "config.safetensors", lambda m: m["config"].update(layerz=1)), "config is invalid")
    refused(_rewrite(good, tmp_path / "nan.safetensors", edit_tensors=lambda t: t["head.bias"].fill_(float("nan"))), "NaN")
    changed = _rewrite(good, tmp_path / "changed.safetensors", edit_tensors=lambda t: t["head.bias"].add_(1e-3), new_digest=False)
    refused(changed, "do not match the digest")
    refused(_rewrite(good, tmp_path / "missing.safetensors", edit_tensors=lambda t: t.pop("head.bias")), "missing")
    # The body check also runs against another skeleton's signature.
    from pykin_grasp.model.checkpoint import BodySignature, load_checkpoint

    signature = BodySignature.of(anny_body)
    other = BodySignature(signature.backend, signature.joint_names, signature.pose_dim, signature.num_joints, signature.num_bones, 10, signature.body_counts)
    with pytest.raises(CheckpointError, match="shape_dim is 6"):
        load_checkpoint(good, other)


# ---- the scene the network sees -----------------------------------------------------------------

SCENE_TINY = replace(TINY, scene_inputs=("solids", "object"))


def test_scene_inputs_pad_the_furniture_solids_and_mask_the_rest():
    from pykin_grasp.model.scene import MAX_SOLIDS, SceneInputs
    from pykin_grasp.motion import table_to_array
    from pykin_grasp.objects import Table

    pose = np.eye(4)
    pose[:3, 3] = (0.2, -1.4, 0.8)
    for kind, count in (("table", 5), ("counter", 1), ("shelf", 1)):
        table = Table.draw(kind, 0.8, (0.3, -1.5), 0.4, seed=3)
        scene = SceneInputs.of(table, pose)
        assert scene.solids.shape == (MAX_SOLIDS, 7) and scene.solid_mask.tolist() == [True] * count + [False] * (MAX_SOLIDS - count)
        assert np.allclose(scene.solids[:count], table.solid_array(), atol=1e-6) and not scene.solids[count:].any()
        assert np.allclose(scene.object, (0.2, -1.4, 0.8)) and bool(scene.object_mask)
        # the (10,) array the data stores gives the same inputs as the Table
        assert np.allclose(SceneInputs.of(table_to_array(table), pose).solids, scene.solids, atol=1e-6)
    empty = SceneInputs.of(np.full(10, np.nan), None)
    assert not empty.solid_mask.any() and not bool(empty.object_mask)
    with pytest.raises(ValueError, match=r"\(4, 4\)"):
        SceneInputs.of(None, np.eye(3))


def test_scene_in_the_start_frame_is_the_pipelines_start_frame():
    """``scene_in_frame`` moves the world scene into the frame ``pipeline._StartFrame`` defines:
    mapping the moved solids and object back with ``_StartFrame.to_world_points`` gives the world ones."""
    from pykin_grasp.model.scene import scene_in_frame
    from pykin_grasp.objects import Table
    from pykin_grasp.pipeline.generate import _StartFrame

    frame = _StartFrame(torch.tensor([1.2, -0.7, 0.0], dtype=torch.float64), 2.1, torch.zeros(3, dtype=torch.float64))
    table = Table.draw("table", 0.75, (2.0, 0.5), 0.3, seed=1)
    pose = np.eye(4)
    pose[:3, :3] = rotations.yaw_matrix(torch.tensor(0.9, dtype=torch.float64)).numpy()
    pose[:3, 3] = (1.9, 0.4, 0.76)
    moved_table, moved_pose = scene_in_frame(table, pose, frame.origin.numpy(), frame.heading)
    world, local = table.solid_array(), moved_table.solid_array()
    assert np.allclose(frame.to_world_points(torch.as_tensor(local[:, :3])).numpy(), world[:, :3], atol=1e-9)
    assert np.allclose(local[:, 3:6], world[:, 3:6]) and np.allclose(local[:, 6] + frame.heading, world[:, 6])
    assert np.allclose(frame.to_world_points(torch.as_tensor(moved_pose[:3, 3])).numpy(), pose[:3, 3], atol=1e-9)
    assert np.allclose(moved_pose[:3, :3], rotations.yaw_matrix(torch.tensor(0.9 - 2.1, dtype=torch.float64)).numpy(), atol=1e-9)


def scene_batch(B, kinds=("table", "counter", "shelf", None), shift=0.0):
    from pykin_grasp.model.scene import SceneInputs
    from pykin_grasp.objects import Table

    scenes = []
    for b in range(B):
        kind = kinds[b % len(kinds)]
        table = None if kind is None else Table.draw(kind, 0.8 + shift, (0.1 * b + shift, -1.5 - shift), 0.2 * b, seed=b)
        pose = np.eye(4)
        pose[:3, 3] = (0.1 * b + shift, -1.5, 0.8 + shift)
        scenes.append(SceneInputs.of(table, pose))
    return SceneInputs.stack(scenes)


def test_network_with_scene_inputs_shapes_masking_and_the_scene_changes_the_output(batch, kinematics):
    X0, XT, J0, JT = ends(batch)
    naive = naive_inbetween(X0, XT, J0, JT, batch["length"], kinematics.body_counts)
    B, T = naive.mask.shape
    network = random_network(kinematics, SCENE_TINY)
    scene = scene_batch(B)
    with torch.no_grad():
        out = network(naive, batch["bone_lengths"], scene)
        assert out.X.shape == (B, T, 225) and out.contact_logits.shape == (B, T, 2)
        assert torch.equal(out.X[:, 0], X0)  # the given frames are kept
        # without scene inputs (an empty room) it runs too, and differs
        empty = network(naive, batch["bone_lengths"], None)
        assert empty.X.shape == (B, T, 225) and not torch.allclose(empty.X, out.X)
        # another table and object change the prediction
        other = network(naive, batch["bone_lengths"], scene_batch(B, shift=0.3))
        inside = naive.mask & ~naive.given
        assert (other.X - out.X)[inside].abs().max() > 1e-4 and (other.contact_logits - out.contact_logits)[naive.mask].abs().max() > 1e-4
        # the masked rows (a counter's or shelf's unused slots, no table) do not count
        garbage = scene_batch(B)
        garbage.solids[~garbage.solid_mask] = 7.0
        assert torch.allclose(network(naive, batch["bone_lengths"], garbage).X, out.X, atol=1e-6)
        # a scene-free network ignores a scene
        plain = random_network(kinematics, TINY)
        assert torch.equal(plain(naive, batch["bone_lengths"], scene).X, plain(naive, batch["bone_lengths"]).X)
        with pytest.raises(ValueError, match="scene solids must be"):
            network(naive, batch["bone_lengths"], scene_batch(B - 1))


@pytest.mark.parametrize("skeleton", ["add", "token"])
def test_scene_tokens_train_and_leave_the_scene_free_tensors_as_they_were(batch, kinematics, skeleton):
    from pykin_grasp.model.training import training_loss

    plain = random_network(kinematics, replace(TINY, skeleton=skeleton))
    network = random_network(kinematics, replace(SCENE_TINY, skeleton=skeleton)).train()
    scene_names = {"solid_mean", "solid_std", "solid_in.weight", "solid_in.bias", "solid_slot", "object_mean", "object_std", "object_in.weight", "object_in.bias"}
    assert set(network.state_dict()) == set(plain.state_dict()) | scene_names
    scene = scene_batch(batch["X"].shape[0])
    scene_entries = {"scene_solids": scene.solids, "scene_solid_mask": scene.solid_mask, "scene_object": scene.object, "scene_object_mask": scene.object_mask}
    terms = training_loss(network, kinematics, {**batch, **scene_entries}, network.config)
    terms.total.backward()
    assert network.solid_in.weight.grad.abs().sum() > 0 and network.object_in.weight.grad.abs().sum() > 0


def test_scene_inputs_config_is_checked_and_recorded():
    config = ModelConfig.from_json({**TINY.to_json(), "scene_inputs": ["object", "solids"]})
    assert config.scene_inputs == ("solids", "object") and config.to_json()["scene_inputs"] == ["solids", "object"]
    assert ModelConfig.from_json(config.to_json()) == config
    old = {key: value for key, value in TINY.to_json().items() if key not in ("scene_inputs", "w_feet", "w_foot_contact")}
    assert ModelConfig.from_json(old).scene_inputs == () and ModelConfig.from_json(old).w_feet == 0.0
    default = ModelConfig.named("default")
    assert default.scene_inputs == ("solids", "object") and default.w_feet > 0
    assert ModelConfig.named("plain") == replace(default, scene_inputs=(), w_feet=0.0)
    with pytest.raises(ValueError, match="scene_inputs"):
        ModelConfig(scene_inputs=("solids", "walls"))
    with pytest.raises(ValueError, match="at most once"):
        ModelConfig(scene_inputs=("object", "object"))
    with pytest.raises(TypeError, match="tuple of names"):
        ModelConfig(scene_inputs="solids")


def test_generate_passes_the_scene_and_takes_it_from_the_context(kinematics, batch, anny_body, dataset_dir):
    from pykin_grasp import data
    from pykin_grasp.model.inbetweener import InBetweener
    from pykin_grasp.model.scene import SceneInputs
    from pykin_grasp.model.training import compute_statistics
    from pykin_grasp.motion import BodyRef, MethodContext, ObjectRef
    from pykin_grasp.objects import Table

    network = random_network(kinematics, SCENE_TINY)
    compute_statistics(network, kinematics, data.GraspMotionDataset(dataset_dir, "train"))
    inbetweener = InBetweener(network, anny_body)
    X0, XT, _, _ = ends(batch)
    table = Table.draw("table", 0.8, (0.0, -1.2), 0.3, seed=0)
    pose = np.eye(4)
    pose[:3, 3] = (0.0, -1.2, 0.8)
    k, shape = batch["bone_lengths"][0], batch["shape"][0]
    seen = inbetweener.generate(X0[0], XT[0], k, 30, shape=shape, scene=SceneInputs.of(table, pose))
    empty = inbetweener.generate(X0[0], XT[0], k, 30, shape=shape)
    assert not torch.allclose(seen.X, empty.X)
    context = MethodContext.of(anny_body, BodyRef("anny", shape.numpy()))
    context = replace(context, table=table, object=ObjectRef("box", pose=pose))
    assert torch.allclose(inbetweener.generate(X0[0], XT[0], k, 30, context=context).X, seen.X, atol=1e-5)
    batched = inbetweener.generate(X0[:2], XT[:2], batch["bone_lengths"][:2], 30, shape=batch["shape"][:2], scene=[SceneInputs.of(table, pose), SceneInputs.of(None, pose)])
    assert torch.allclose(batched[0].X, seen.X, atol=1e-5)
    with pytest.raises(ValueError, match="sequence of 2"):
        inbetweener.generate(X0[:2], XT[:2], batch["bone_lengths"][:2], 30, shape=batch["shape"][:2], scene=[SceneInputs.of(table, pose)])


def test_a_checkpoint_written_before_scene_inputs_existed_loads_scene_free(inbetweener, batch, tmp_path, anny_body):
    """Its config lacks scene_inputs and the foot weights: it reads as () and 0 and gives the
    saved network's output."""
    from pykin_grasp.model.inbetweener import InBetweener

    good = tmp_path / "now.safetensors"
    inbetweener.save(good)

    def strip(metadata):
        for key in ("scene_inputs", "w_feet", "w_foot_contact"):
            metadata["config"].pop(key)

    old = _rewrite(good, tmp_path / "old.safetensors", strip)
    loaded = InBetweener.from_checkpoint(old, anny_body)
    assert loaded.config == inbetweener.config and loaded.config.scene_inputs == ()
    X0, XT, _, _ = ends(batch)
    a = inbetweener.generate(X0[1], XT[1], batch["bone_lengths"][1], 33, shape=batch["shape"][1])
    b = loaded.generate(X0[1], XT[1], batch["bone_lengths"][1], 33, shape=batch["shape"][1], scene=scene_batch(1))
    assert torch.equal(a.X, b.X)


def test_scene_entries_of_dataset_items_and_batches(anny_body, tmp_path):
    from model_cases import write_small_dataset
    from pykin_grasp import data
    from pykin_grasp.motion import table_from_array

    path = write_small_dataset(tmp_path / "tables", anny_body, count=6, tables=True)
    items = [data.GraspMotionDataset(path, "all")[i] for i in range(3)]
    for item in items:
        table = table_from_array(item["table"])
        count = len(table.solids())
        assert item["scene_solid_mask"].tolist() == [True] * count + [False] * (5 - count)
        assert torch.allclose(item["scene_solids"][:count], torch.as_tensor(table.solid_array(), dtype=torch.float32), atol=1e-6)
        assert torch.equal(item["scene_object"], item["object_pose"][:3, 3]) and bool(item["scene_object_mask"])
    collated = data.collate_sequences(items)
    assert collated["scene_solids"].shape == (3, 5, 7) and collated["scene_solid_mask"].shape == (3, 5)
    assert collated["scene_object"].shape == (3, 3) and collated["scene_object_mask"].shape == (3,)


# ---- the foot terms -------------------------------------------------------------------------------


def test_foot_terms_match_a_brute_force_sum():
    """feet: sum over valid pairs (t, t+1) and both feet of c_true(t) |P(t+1) - P(t)|, over the
    pair count; foot_contact: the same with the predicted contacts."""
    generator = torch.Generator().manual_seed(4)
    B, T, J = 3, 7, 6
    feet = [4, 1]
    pred_joints = torch.randn(B, T, J, 3, generator=generator, dtype=torch.float64)
    true_c = (torch.rand(B, T, 2, generator=generator) > 0.4).double()
    pred_c = torch.rand(B, T, 2, generator=generator, dtype=torch.float64)
    lengths = [7, 4, 2]
    mask = torch.arange(T)[None] < torch.tensor(lengths)[:, None]
    D = 9 + 6 * 2
    X = torch.zeros(B, T, D, dtype=torch.float64)
    config = replace(TINY, w_joints=0.0, w_fingers=0.0, w_smooth=0.0, w_feet=2.0, w_foot_contact=0.5)
    terms = loss_terms(X, pred_c, X, true_c, mask, config, 1, pred_joints=pred_joints, feet=feet)
    expected_feet = expected_contact = 0.0
    pairs = 0
    for b in range(B):
        for t in range(lengths[b] - 1):
            pairs += 1
            for side, joint in enumerate(feet):
                speed = math.sqrt(sum((float(pred_joints[b, t + 1, joint, i]) - float(pred_joints[b, t, joint, i])) ** 2 for i in range(3)))
                expected_feet += float(true_c[b, t, side]) * speed
                expected_contact += float(pred_c[b, t, side]) * speed
    assert terms.feet.item() == pytest.approx(expected_feet / pairs, rel=1e-12)
    assert terms.foot_contact.item() == pytest.approx(expected_contact / pairs, rel=1e-12)
    assert terms.total.item() == pytest.approx(terms.l1.item() + 2.0 * expected_feet / pairs + 0.5 * expected_contact / pairs, rel=1e-12)
    # a foot held still where the data has it planted costs nothing
    still = pred_joints.clone()
    still[..., feet, :] = still[:, :1, feet, :]
    assert loss_terms(X, pred_c, X, true_c, mask, config, 1, pred_joints=still, feet=feet).feet.item() == 0.0
    with pytest.raises(ValueError, match="foot terms"):
        loss_terms(X, pred_c, X, true_c, mask, config, 1, pred_joints=pred_joints)


def test_training_loss_has_the_foot_term_of_the_bodys_feet(batch, kinematics, anny_body):
    from pykin_grasp.model.training import training_loss

    network = random_network(kinematics)
    config = replace(TINY, w_feet=3.0)
    with torch.no_grad():
        terms = training_loss(network, kinematics, batch, config)
        base = training_loss(network, kinematics, batch, TINY)
        pred_X = network(naive_inbetween(*ends(batch), batch["length"], kinematics.body_counts), batch["bone_lengths"]).X
        joints = kinematics.forward(anny_body.with_shape(batch["shape"]), pred_X).joints
    assert kinematics.feet == list(anny_body.feet)
    feet_only = replace(config, w_joints=0.0, w_fingers=0.0)
    manual = loss_terms(pred_X, torch.zeros_like(batch["contacts"]), batch["X"], batch["contacts"], batch["mask"], feet_only, kinematics.body_counts[0], pred_joints=joints, feet=kinematics.feet)
    assert terms.feet > 0 and torch.allclose(terms.feet, manual.feet, rtol=1e-5)
    assert torch.allclose(terms.total, base.total + 3.0 * terms.feet, rtol=1e-5)
