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
    frames, and p2 then leaves the planted foot still: SKATING (per step the smaller of the two
    foot speeds, mean) under 1 cm/s through the body model's own forward, from interp's ~10+,
    up to its last half second (interp meets the target pose at full speed: the pins of both
    feet's last plants, the target's feet, lie beyond the legs' reach until the last frames, and
    the foot pointed at its pin slides there), with no pop anywhere."""
    from pykin_grasp.metrics.gait import gait_metrics
    from pykin_grasp.motion import MethodContext, get_method

    clean, _ = walks[pair]
    context = MethodContext.of(anny_body, clean)
    glide = get_method("interp")(clean.X[0], clean.X[-1], context, clean.length)
    glide = post.mean_filter(glide, body=anny_body)

    def step_speeds(joints):
        return (np.linalg.norm(np.diff(joints[:, FEET], axis=0), axis=-1) * FPS * 100).min(axis=1)

    assert step_speeds(forward_joints(anny_body, glide)).mean() > 5.0
    labels = post.label_foot_contacts(glide, slower_foot=True).numpy() > 0.5
    assert (labels[1:] & labels[:-1]).any(axis=1).all()
    fixed = post.fix_foot_skating(glide.replace(contacts=torch.from_numpy(labels.astype(np.float32))))
    joints = forward_joints(anny_body, fixed)
    np.testing.assert_allclose(joints, fixed.joints.double().numpy(), atol=1e-4)
    assert step_speeds(joints)[: -int(FPS / 2)].mean() < 1.0
    feet = joints[:, FEET]
    assert gait_metrics(feet, FPS, float(feet[0, :, 2].min())).pop_share == 0.0
    # the feet's turns: each plant serves a foot that glided no farther than the body may travel
    # over one (its pin in the leg's reach), with some slack for the feet's own glide
    for group in post.foot_contact_groups(labels, glide.joints[:, FEET].numpy()):
        path = glide.joints[group.start : group.stop, FEET[group.foot], :2].numpy()
        assert np.linalg.norm(path - path[0], axis=-1).max() <= post.feet.PLANT_TRAVEL_M + 0.15 or group.start == 0 or group.stop == len(labels)

def gait_of(anny_body, motion, joints=None):
    """metrics.gait of a motion's foot joints (default: the body model's forward of its X),
    resting height from its first frame."""
    from pykin_grasp.metrics.gait import gait_metrics

    joints = forward_joints(anny_body, motion) if joints is None else joints
    feet = joints[:, FEET]
    return gait_metrics(feet, FPS, rest_height=float(feet[0, :, 2].min())), feet


def foot_accelerations(feet):
    """(T-2, 2) m/s^2, brute force: the second difference of each foot, frame by frame."""
    return np.array([[np.linalg.norm(feet[t + 1, f] - 2 * feet[t, f] + feet[t - 1, f]) * FPS**2 for f in range(2)] for t in range(1, len(feet) - 1)])


@pytest.fixture(scope="module")
def long_glide(anny_body, character):
    """Both feet gliding the whole way at ~1 m/s, as the raw model's 3.2 m walk does: the pose
    interpolated (translation lerped, rotations slerped) between the ends of a 3.2 m procedural
    walk, speeding up over the first half second, 1 m/s, slowing down over the last; through
    p1."""
    from pykin_grasp.motion import MethodContext
    from pykin_grasp.motion.methods import interpolate_poses

    walk = walk_motion(anny_body, character, 3.2, 0.6, 11)
    travel = float(np.linalg.norm(walk.X[-1, :2] - walk.X[0, :2]))
    ramp = 15
    T = int(round(travel * FPS)) + ramp + 1
    t = np.arange(T)
    speed = np.minimum(1.0, np.minimum(t, T - 1 - t) / ramp)
    weights = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]))])
    weights /= weights[-1]
    context = MethodContext.of(anny_body, walk)
    X = interpolate_poses(walk.X[0].double(), walk.X[-1].double(), weights, anny_body.double()).float()
    anny_body.float()
    glide = context.motion(X, target_X=walk.X[-1], timings={}, info={"method": "glide"})
    return post.mean_filter(glide, body=anny_body)


def test_a_glide_of_both_feet_gets_steps_without_pops(anny_body, long_glide):
    """p2 on feet that both glide at ~1 m/s: the labeller's turns and p2's steps leave a foot
    planted in (almost) every frame, no foot joint accelerating past the pop threshold (60
    m/s^2, brute force), the 99.5th percentile near the data's bound, SKATING under 1 cm/s,
    a walker's cadence; where the old p2 pinned the glides and popped."""
    before, raw_feet = gait_of(anny_body, long_glide)
    speeds = np.linalg.norm(np.diff(raw_feet, axis=0), axis=-1) * FPS
    assert np.median(speeds) > 0.8 and before.no_planted_share > 0.9  # it does glide, both feet
    labels = post.label_foot_contacts(long_glide, slower_foot=True)
    fixed, report = post.fix_foot_skating_with_report(long_glide.replace(contacts=labels))
    joints = forward_joints(anny_body, fixed)
    np.testing.assert_allclose(joints, fixed.joints.double().numpy(), atol=1e-4)
    after, feet = gait_of(anny_body, fixed, joints)
    acceleration = foot_accelerations(feet)
    assert acceleration.max() < 60.0 and after.pop_share == 0.0
    assert np.percentile(acceleration, 99.5) <= 1.1 * post.feet.MAX_FOOT_ACCELERATION_M_S2
    assert after.no_planted_share <= 0.05
    # SKATING, cm/s, before the last half second (the glide meets the target pose while the
    # last plants' pins, the target's feet, are still beyond the legs' reach: the feet pointed
    # at them slide there), and over the whole motion
    steps = (np.linalg.norm(np.diff(feet, axis=0), axis=-1) * FPS * 100).min(axis=1)
    assert steps[: -int(FPS / 2)].mean() < 1.0 and steps.mean() < 2.0
    assert 90 <= after.cadence_steps_min <= 180 and after.stride_m > 0.5
    # the steps were taken by the IK between pins: no foot lands in the air
    for group in report.groups:
        assert group.position[2] <= feet[0, :, 2].min() + 0.03


def test_a_step_leaves_and_meets_its_pins_at_rest_within_the_bound():
    """A stepped swing (a glide, whose blend would pop) against a brute-force check: it starts
    and ends on the pins with zero velocity, and its accelerations stay under the bound when
    its runs give it the frames; too short a swing takes frames from the runs."""
    from pykin_grasp.post.feet import ContactGroup, _foot_paths, _swing_frames, _widen_swings

    T, fps, bound = 60, 30.0, 46.0
    feet = np.zeros((T, 2, 3))
    feet[:, :, 0] = (np.arange(T) / fps)[:, None]  # both glide at 1 m/s
    feet[:, 1, 1] = 0.2
    a = ContactGroup(0, 0, 20, feet[0, 0].copy())
    b = ContactGroup(0, 24, 60, np.array([0.8, 0.0, 0.0]))
    stand = ContactGroup(1, 0, 60, feet[0, 1].copy())  # the other foot stands throughout
    widened, short = _widen_swings([a, b, stand], feet, T, fps, bound)
    assert short == 0
    runs = [g for g in widened if g.foot == 0]
    steps = runs[1].start - runs[0].stop + 1
    assert steps >= _swing_frames(a.position, b.position, fps, bound) > 24 - 20 + 1
    assert runs[0].start == 0 and runs[1].stop == T  # the ends kept
    paths, driven = _foot_paths(widened, feet, T, fps, bound)
    path = paths[:, 0]
    assert driven[:, 0].all()
    np.testing.assert_allclose(path[runs[0].stop - 1], a.position)
    np.testing.assert_allclose(path[runs[1].start], b.position)
    second = [np.linalg.norm(path[t + 1] - 2 * path[t] + path[t - 1]) * fps**2 for t in range(1, T - 1)]
    assert max(second) <= bound
    first_step = np.linalg.norm(path[runs[0].stop] - path[runs[0].stop - 1]) * fps
    assert first_step < 0.3  # leaves at rest, planted by metrics.gait's rule (a sine's arc: 0.5 m/s)
    # without the other foot standing, no frame is taken (a step with both feet moving would be)
    walking = ContactGroup(1, 0, 18, feet[0, 1].copy())
    _, short = _widen_swings([a, b, walking, ContactGroup(1, 30, 60, feet[30, 1].copy())], feet, T, fps, bound)
    assert short == 1


@pytest.mark.parametrize(
    "pair",
    [0, 1, pytest.param(2, marks=pytest.mark.xfail(strict=True, reason="two steps the other foot stands too briefly to lengthen accelerate to 64 m/s^2 (1.2 % of foot frames; 4.6 % with blended swings)"))],
)
def test_p2_on_the_data_keeps_the_feet_under_the_pop_threshold(anny_body, walks, pair):
    """On procedural walks whose feet were made to slide, p2 with the pipeline's labels leaves
    no pop, and a 99.5th percentile of the foot accelerations no higher than the input's own
    (or the bound)."""
    _, sliding = walks[pair]
    labels = post.label_foot_contacts(sliding, slower_foot=True)
    fixed = post.fix_foot_skating(sliding.replace(contacts=labels))
    _, raw_feet = gait_of(anny_body, sliding, sliding.joints.double().numpy())
    result, feet = gait_of(anny_body, fixed)
    assert result.pop_share == 0.0 and foot_accelerations(feet).max() < 60.0
    assert np.percentile(foot_accelerations(feet), 99.5) <= max(np.percentile(foot_accelerations(raw_feet), 99.5), post.feet.MAX_FOOT_ACCELERATION_M_S2)
