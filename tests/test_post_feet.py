"""p1 (mean filter) and p2 (foot skating by leg IK) on procedural walks whose feet were made to
slide; positions are checked through the body model's own forward of the returned X."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from post_motions import forward_joints, walk_motion, with_sliding_feet

from pykin_grasp import post, rotations
from pykin_grasp.data import procedural

FPS = 30


@pytest.fixture(scope="module")
def character(anny_body):
    return procedural.character_of(anny_body, anny_body.random_shapes(1, seed=7)[0])


@pytest.fixture(scope="module")
def walks(anny_body, character):
    """(clean, sliding) pairs of walks of three lengths and turns."""
    pairs = []
    for distance, turn, seed in ((0.6, 1.2, 1), (1.4, 0.3, 3), (2.2, -0.8, 5)):
        clean = walk_motion(anny_body, character, distance, turn, seed)
        pairs.append((clean, with_sliding_feet(anny_body, clean, seed=seed)))
    return pairs


FEET = [10, 11]  # body.model ROLES: left_foot, right_foot


def contact_speeds(motion, joints):
    """cm/s of each foot joint over the steps where it is in contact at both ends."""
    speeds = []
    for side, foot in enumerate(FEET):
        planted = (motion.contacts[1:, side] > 0.5) & (motion.contacts[:-1, side] > 0.5)
        step = np.linalg.norm(np.diff(joints[:, foot], axis=0), axis=-1) * FPS * 100
        speeds.append(step[planted.numpy()])
    return np.concatenate(speeds)


def bone_lengths(joints, parents):
    return np.linalg.norm(joints[:, 1:] - joints[:, parents[1:]], axis=-1)


def test_mean_filter_keeps_the_ends_and_smooths(anny_body, walks):
    _, sliding = walks[1]
    noisy_X = sliding.X.clone()
    noisy_X[1:-1, :3] += 0.01 * torch.randn(len(noisy_X) - 2, 3, generator=torch.Generator().manual_seed(0))
    noisy = sliding.replace(X=noisy_X, joints=forward_joints(anny_body, sliding, noisy_X).astype(np.float32))
    filtered, report = post.mean_filter_with_report(noisy, body=anny_body)
    assert torch.equal(filtered.X[0], noisy.X[0]) and torch.equal(filtered.X[-1], noisy.X[-1])
    assert torch.equal(filtered.joints[0], noisy.joints[0]) and torch.equal(filtered.joints[-1], noisy.joints[-1])
    # an interior frame is the mean of its window: translation exactly, rotations after projection
    t = 17
    np.testing.assert_allclose(filtered.X[t, :3], noisy.X[t - 1 : t + 2, :3].mean(0), atol=1e-6)
    six_d = noisy.X[t - 1 : t + 2, 3:].double().reshape(3, -1, 6)
    mean_rotation = rotations.rotation_6d_to_matrix(six_d).mean(0)
    expected = rotations.matrix_to_rotation_6d(rotations.orthonormalize(mean_rotation)).reshape(-1)
    np.testing.assert_allclose(filtered.X[t, 3:], expected.float(), atol=1e-6)
    # rows of every rotation orthonormal, joints the body model's forward
    matrices = rotations.rotation_6d_to_matrix(filtered.X[:, 3:].double().reshape(len(filtered), -1, 6))
    np.testing.assert_allclose(matrices @ matrices.transpose(-1, -2), np.broadcast_to(np.eye(3), matrices.shape), atol=1e-6)
    np.testing.assert_allclose(filtered.joints, forward_joints(anny_body, filtered), atol=2e-5)
    jitter = lambda X: np.abs(np.diff(X[:, :3].numpy(), 2, axis=0)).mean()  # noqa: E731
    assert jitter(filtered.X) < 0.5 * jitter(noisy.X)
    assert report.size == 3 and report.frames_changed == len(noisy) - 2 and "p1" in filtered.timings
    assert post.mean_filter(noisy, size=1, body=anny_body).X.equal(noisy.X)
    with pytest.raises(ValueError, match="odd"):
        post.mean_filter(noisy, size=4, body=anny_body)


@pytest.mark.parametrize("index", [0, 1, 2])
def test_foot_skating_is_removed_by_the_legs_alone(anny_body, walks, index):
    clean, sliding = walks[index]
    assert contact_speeds(sliding, sliding.joints.double().numpy()).mean() > 3.0  # it does slide
    fixed, report = post.fix_foot_skating_with_report(sliding)
    joints = forward_joints(anny_body, fixed)
    # stage joints are the body model's forward of its X
    np.testing.assert_allclose(fixed.joints, joints, atol=2e-5)
    speeds = contact_speeds(fixed, joints)
    assert speeds.mean() <= 0.5
    assert np.percentile(speeds, 95) <= 0.5
    # only the legs' hip and knee entries of X changed
    changed = (fixed.X != sliding.X).any(0).nonzero().flatten().tolist()
    allowed = {3 + 6 * joint + k for chain in anny_body.leg_chains for joint in chain[:2] for k in range(6)}
    assert changed and set(changed) <= allowed
    # bone lengths unchanged
    np.testing.assert_allclose(bone_lengths(joints, anny_body.parents), bone_lengths(sliding.joints.double().numpy(), anny_body.parents), atol=2e-5)
    # knees bend forward as before (no flip): the knee stays on the same side of hip-ankle
    for hip, knee, ankle, _ in anny_body.leg_chains:
        def bend(j):
            line = j[:, ankle] - j[:, hip]
            off = j[:, knee] - j[:, hip]
            off -= (off * line).sum(-1, keepdims=True) / (line * line).sum(-1, keepdims=True) * line
            return off
        forward_dir = bend(sliding.joints.double().numpy())
        assert ((bend(joints) * forward_dir).sum(-1) >= -1e-6).all()
    # no jump at the blend boundaries: leg accelerations stay of the order of the input's
    legs = [j for chain in anny_body.leg_chains for j in chain[1:]]
    acceleration = lambda j: np.linalg.norm(np.diff(j[:, legs], 2, axis=0), axis=-1) * FPS**2  # noqa: E731
    assert acceleration(joints).max() <= 1.5 * acceleration(sliding.joints.double().numpy()).max() + 1.0
    # the ends of the motion stay where they were (up to the pin of the runs holding them)
    np.testing.assert_allclose(joints[[0, -1]][:, FEET], sliding.joints[[0, -1]][:, FEET].double().numpy(), atol=2e-5)
    assert "p2" in fixed.timings


def test_the_labeller_finds_the_data_plants(anny_body, walks):
    clean, _ = walks[1]
    labels = post.label_foot_contacts(clean)
    truth = clean.contacts > 0.5
    agreement = (labels.bool() == truth).float().mean()
    assert agreement > 0.85
    assert labels[0].all() and labels[-1].all()


def test_feet_match_the_body_model(anny_body):
    assert list(anny_body.feet) == FEET


def test_bad_input_gets_a_clear_error(anny_body, walks):
    clean, _ = walks[0]
    with pytest.raises(ValueError, match="needs the motion's foot contacts"):
        post.fix_foot_skating(clean.replace(contacts=None))
    with pytest.raises(ValueError, match="threshold"):
        post.fix_foot_skating(clean, threshold=1.5)
    with pytest.raises(TypeError, match="Motion"):
        post.fix_foot_skating(clean.X)
    bad = clean.X.clone()
    bad[3, 4] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        clean.replace(X=bad)


def test_the_hinge_side_picks_the_mirror_solution_in_the_plane():
    """solve_limb's hinge_side: of the two in-plane solutions, the one on the side point's side;
    both reach the target, keep the bone lengths and turn the middle joint about the axis."""
    from pykin_grasp.body.limb import solve_limb

    parents = [-1, 0, 1, 2]
    joints = np.array([[[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, -0.05, 0.55], [0.0, 0.1, 0.1]]])  # hip (twice), knee, foot
    local = np.broadcast_to(np.eye(3), (1, 4, 3, 3)).copy()
    axis = np.array([[1.0, 0.0, 0.0]])
    target = np.array([[0.0, 0.15, 0.2]])
    knees = []
    for side in (-1.0, 1.0):
        solution = solve_limb(
            local, (1, 2, 3), target, world=local, joints=joints, parents=parents, hinge_axis=axis,
            hinge_side=np.array([[0.0, 0.0, 0.55]]) + side * np.array([[0.0, 0.5, 0.0]]),
        )
        assert solution.reached.all()
        np.testing.assert_allclose(solution.end, target, atol=1e-9)
        np.testing.assert_allclose(np.linalg.norm(solution.mid - joints[:, 1], axis=-1), np.linalg.norm(joints[0, 2] - joints[0, 1]), atol=1e-9)
        np.testing.assert_allclose(np.linalg.norm(solution.end - solution.mid, axis=-1), np.linalg.norm(joints[0, 3] - joints[0, 2]), atol=1e-9)
        np.testing.assert_allclose(solution.mid[:, 0], 0.0, atol=1e-12)  # stays in the hinge plane x = 0
        # the middle joint on the side point's side of the hip-target line
        line = target[0] - joints[0, 1]
        across = np.cross(axis[0], line)
        assert np.sign((solution.mid[0] - joints[0, 1]) @ across) == side * np.sign(np.array([0.0, 0.5, 0.0]) @ across)
        knees.append(solution.mid[0])
    assert np.linalg.norm(knees[0] - knees[1]) > 0.05
    with pytest.raises(ValueError, match="needs hinge_axis"):
        solve_limb(local, (1, 2, 3), target, world=local, joints=joints, parents=parents, hinge_side=target)


def test_the_slower_foot_rule_finds_plants_of_sliding_feet(anny_body, walks):
    """On feet that slide faster than the speed rule allows (the network's motions), the
    slower-foot rule still finds a plant in most frames; on the clean walk it agrees with the
    data as well as the speed rule does."""
    clean, sliding = walks[1]
    fast = sliding.replace(joints=sliding.joints.clone())
    # every frame's feet pushed along +x at 30 cm/s: no foot is ever slower than 0.2 m/s
    drift = torch.arange(len(fast), dtype=torch.float32)[:, None] * 0.3 / FPS
    joints = fast.joints.clone()
    joints[:, :, 0] += drift
    fast = fast.replace(joints=joints)
    assert post.label_foot_contacts(fast).sum() == 0
    labels = post.label_foot_contacts(fast, slower_foot=True)
    assert (labels.max(1).values > 0).float().mean() > 0.6
    truth = clean.contacts > 0.5
    assert (post.label_foot_contacts(clean, slower_foot=True).bool() == truth).float().mean() > 0.85


@pytest.mark.parametrize("pair", [0, 1, 2])
def test_slower_foot_labels_leave_no_step_with_both_feet_moving(anny_body, walks, pair):
    """interp between a walk's two ends glides both feet the whole way (as the network's feet
    slide); with the slower-foot labels every frame step has a foot planted at both of its
    frames, and p2 then leaves the slower foot still: SKATING (per step the smaller of the two
    foot speeds, mean) under 1 cm/s through the body model's own forward, from interp's ~10+."""
    from pykin_grasp.motion import MethodContext, get_method

    clean, _ = walks[pair]
    context = MethodContext.of(anny_body, clean)
    glide = get_method("interp")(clean.X[0], clean.X[-1], context, clean.length)
    glide = post.mean_filter(glide, body=anny_body)

    def skating(joints):
        steps = np.linalg.norm(np.diff(joints[:, FEET], axis=0), axis=-1) * FPS * 100
        return steps.min(axis=1).mean()

    assert skating(forward_joints(anny_body, glide)) > 5.0
    labels = post.label_foot_contacts(glide, slower_foot=True).numpy() > 0.5
    assert (labels[1:] & labels[:-1]).any(axis=1).all()
    fixed = post.fix_foot_skating(glide.replace(contacts=torch.from_numpy(labels.astype(np.float32))))
    joints = forward_joints(anny_body, fixed)
    np.testing.assert_allclose(joints, fixed.joints.double().numpy(), atol=1e-4)
    assert skating(joints) < 1.0
    # each plant's pin serves a foot that glided at most travel_m (0.15 m) in the input
    for group in post.foot_contact_groups(labels, glide.joints[:, FEET].numpy()):
        path = glide.joints[group.start : group.stop, FEET[group.foot], :2].numpy()
        assert np.linalg.norm(path - path[0], axis=-1).max() <= 0.15 + 1e-6 or group.stop - group.start <= 4
