"""dancejax.motion.ground: the root's path from heading-frame velocities, the floor's pull, foot
contacts, and planted feet held by two-bone IK."""

from __future__ import annotations

import numpy as np
import pytest

from dancejax.motion import ground as ground_lib, quat, skeleton

FPS = 30.0


def yaw(angles) -> np.ndarray:
    """Root rotations about Y by ``angles (T,)`` radians: ``(T, 4)`` wxyz."""
    a = np.asarray(angles, np.float64)
    return np.stack([np.cos(a / 2), 0 * a, np.sin(a / 2), 0 * a], axis=-1)


def test_constant_velocity_is_a_straight_line_and_a_turn_rotates_it():
    t = 90
    feat = np.tile([0.0, 100.0, 80.0], (t, 1))  # 100 units/s straight ahead, 80 high
    path = ground_lib.integrate_root(feat, yaw(np.zeros(t)), FPS, [5.0, 0.0, -2.0], pull=0.0)
    np.testing.assert_allclose(path[:, 1], 80.0)
    np.testing.assert_allclose(path[:, 0], 5.0)  # facing +Z: x stays
    np.testing.assert_allclose(np.diff(path[:, 2]), 100.0 / FPS)
    turned = ground_lib.integrate_root(feat, yaw(np.full(t, np.pi / 2)), FPS, [5.0, 0.0, -2.0],
                                  pull=0.0)
    np.testing.assert_allclose(np.diff(turned[:, 0]), 100.0 / FPS, atol=1e-9)  # now +X
    np.testing.assert_allclose(turned[:, 2], -2.0, atol=1e-9)
    # a steady turn while walking: a circle of radius v / omega
    omega = 1.0
    circle = ground_lib.integrate_root(feat, yaw(omega * np.arange(t) / FPS), FPS, [0, 0, 0],
                                  pull=0.0)
    centre = np.array([100.0 / omega, 0.0])
    r = np.linalg.norm(circle[:, [0, 2]] - centre, axis=1)
    assert np.ptp(r) < 2.0 and abs(r.mean() - 100.0) < 2.0


def test_root_features_invert_integration():
    rng = np.random.default_rng(0)
    t = 200
    heading = np.cumsum(rng.normal(0, 0.05, t))
    path = np.cumsum(rng.normal(0, 2.0, (t, 3)), axis=0) + [10.0, 70.0, 0.0]
    feat = ground_lib.root_features(path, yaw(heading), FPS)
    again = ground_lib.integrate_root(feat, yaw(heading), FPS, path[0], pull=0.0)
    np.testing.assert_allclose(again, path, atol=1e-9)
    # turning the whole clip about Y leaves the features as they were
    turn = 1.3
    c, s = np.cos(turn), np.sin(turn)
    turned = path.copy()
    turned[:, 0], turned[:, 2] = c * path[:, 0] + s * path[:, 2], -s * path[:, 0] + c * path[:, 2]
    np.testing.assert_allclose(ground_lib.root_features(turned, yaw(heading + turn), FPS), feat,
                               atol=1e-9)


def test_the_pull_keeps_a_long_walk_on_the_floor():
    t = int(11 * 60 * FPS)  # 11 minutes walking straight at 100 units/s
    feat = np.tile([20.0, 100.0, 80.0], (t, 1))
    free = ground_lib.integrate_root(feat, yaw(np.zeros(t)), FPS, [0, 0, 0], pull=0.0)
    kept = ground_lib.integrate_root(feat, yaw(np.zeros(t)), FPS, [0, 0, 0])
    assert np.linalg.norm(free[-1, [0, 2]]) > 60000
    dist = np.linalg.norm(kept[:, [0, 2]], axis=1)
    assert dist.max() < ground_lib.PULL_RADIUS + 150.0  # the spring holds it near the radius
    np.testing.assert_allclose(kept[:40], free[:40])  # inside the radius (1.3 s): free


def test_foot_contacts_on_a_synthetic_step():
    """A foot that stands for 30 frames, lifts and swings for 30, stands again."""
    t = np.arange(90)
    x = np.where(t < 30, 0.0, np.where(t < 60, (t - 30) * 2.0, 60.0))
    y = np.where((t >= 30) & (t < 60), 2.0 + 10.0 * np.sin(np.pi * (t - 30) / 30), 2.0)
    ankle = np.stack([x, y, 0 * x], axis=-1)
    toe = ankle + [0.0, -1.5, 10.0]
    pts = np.stack([ankle, toe], axis=1)[:, None]  # (T, 1 foot, 2 points, 3)
    ground = ground_lib.floor_height(pts[..., 1].reshape(90, -1))
    assert ground == pytest.approx(0.5)
    planted = ground_lib.foot_contacts(pts, FPS, ground)[:, 0]
    assert planted[:29].all() and planted[62:].all()
    assert not planted[33:58].any()  # up and moving (60 units/s)


def leg_skeleton() -> skeleton.Skeleton:
    rot = ("Zrotation", "Xrotation", "Yrotation")
    return skeleton.Skeleton(
        names=("hip", "lThigh", "lShin", "lFoot", "rThigh", "rShin", "rFoot"),
        parents=(-1, 0, 1, 2, 0, 4, 5),
        offsets=((0, 0, 0), (8, -5, 0), (0, -40, 0), (0, -40, 0), (-8, -5, 0), (0, -40, 0),
                 (0, -40, 0)),
        channels=(("Xposition", "Yposition", "Zposition") + rot,) + (rot,) * 6,
        end_sites=((3, (0.0, -3.0, 10.0)), (6, (0.0, -3.0, 10.0))))


def test_two_bone_ik_reaches_and_keeps_the_legs():
    skel = leg_skeleton()
    rng = np.random.default_rng(1)
    t = 60
    q = np.tile([1.0, 0, 0, 0], (t, 7, 1))
    q[:, 2] = quat.from_axis_angle(np.tile([1.0, 0, 0], (t, 1)), rng.uniform(0.2, 1.0, t))
    root = np.zeros((t, 3))
    root[:, 1] = 80.0
    pos = skeleton.positions(skel, root, q)
    target = pos[:, 3] + rng.normal(0, 5, (t, 3))
    reach = np.linalg.norm(target - pos[:, 1], axis=1) < 79.0
    chain = ground_lib.leg_chain(skel.parents, 3)
    assert chain == (1, 2, 3)
    moved = ground_lib.two_bone_ik(skel.parents, q, pos, chain, target)
    new = skeleton.positions(skel, root, moved)
    np.testing.assert_allclose(new[reach, 3], target[reach], atol=1e-3)
    for a, b in ((1, 2), (2, 3)):  # leg lengths kept
        np.testing.assert_allclose(np.linalg.norm(new[:, a] - new[:, b], axis=1), 40.0,
                                   atol=1e-3)
    np.testing.assert_allclose(new[:, 4:], pos[:, 4:], atol=1e-4)  # the other leg untouched


def test_two_bone_ik_through_split_thighs_and_shins():
    """A thigh and a shin each split in two halves (a bone between the hip and the knee,
    one between the knee and the ankle) with their own local turns: they keep them, and
    still the ankle reaches the target, the halves stay straight and the foot keeps its
    world turn."""
    rot = ("Zrotation", "Xrotation", "Yrotation")
    skel = skeleton.Skeleton(
        names=("hip", "thigh", "thigh.001", "shin", "shin.001", "foot"),
        parents=(-1, 0, 1, 2, 3, 4),
        offsets=((0, 0, 0), (8, -5, 0), (0, -20, 0), (0, -20, 0), (0, -20, 0), (0, -20, 0)),
        channels=(("Xposition", "Yposition", "Zposition") + rot,) + (rot,) * 5,
        end_sites=((5, (0.0, -3.0, 10.0)),))
    rng = np.random.default_rng(2)
    t = 40
    q = np.tile([1.0, 0, 0, 0], (t, 6, 1))
    # The halves are turned about their own bone (a twist), the knee bent, the foot turned.
    q[:, 2] = quat.from_axis_angle(np.tile([0.0, 1, 0], (t, 1)), np.full(t, 0.7))
    q[:, 4] = quat.from_axis_angle(np.tile([0.0, 1, 0], (t, 1)), np.full(t, -0.4))
    q[:, 3] = quat.from_axis_angle(np.tile([1.0, 0, 0], (t, 1)), rng.uniform(0.2, 1.0, t))
    q[:, 5] = quat.from_axis_angle(np.tile([1.0, 0, 0], (t, 1)), np.full(t, -0.3))
    root = np.tile([0.0, 80.0, 0.0], (t, 1))
    pos = skeleton.positions(skel, root, q)
    target = pos[:, 5] + rng.normal(0, 5, (t, 3))
    reach = np.linalg.norm(target - pos[:, 1], axis=1) < 79.0
    moved = ground_lib.two_bone_ik(skel.parents, q, pos, (1, 3, 5), target)
    new = skeleton.positions(skel, root, moved)
    np.testing.assert_allclose(new[reach, 5], target[reach], atol=1e-3)
    for a, b, c in ((1, 2, 3), (3, 4, 5)):  # each split bone stays one straight bone
        u, v = new[:, b] - new[:, a], new[:, c] - new[:, b]
        cos = np.sum(u * v, -1) / np.linalg.norm(u, axis=-1) / np.linalg.norm(v, axis=-1)
        np.testing.assert_allclose(cos, 1.0, atol=1e-5)
    np.testing.assert_allclose(moved[:, [2, 4]], q[:, [2, 4]], atol=1e-6)  # halves kept
    world = lambda r: quat.mul(quat.mul(quat.mul(r[:, 1], r[:, 2]),  # noqa: E731
                                        quat.mul(r[:, 3], r[:, 4])), r[:, 5])
    angle = np.asarray(quat.geodesic_angle(world(q), world(moved)))
    assert angle.max() < 1e-3  # the foot's world turn kept


def test_a_planted_foot_stays_while_the_hip_moves():
    skel = leg_skeleton()
    t = 60
    q = np.tile([1.0, 0, 0, 0], (t, 7, 1))
    q[:, 2] = quat.from_axis_angle(np.tile([1.0, 0, 0], (t, 1)), np.full(t, 0.6))
    q[:, 1] = quat.from_axis_angle(np.tile([1.0, 0, 0], (t, 1)), np.full(t, -0.3))
    root = np.zeros((t, 3))
    root[:, 1] = 76.0 + 2.0 * np.sin(np.arange(t) / 5.0)  # the hip bobs and sways
    root[:, 0] = 6.0 * np.sin(np.arange(t) / 7.0)
    pos = skeleton.positions(skel, root, q)
    contacts = np.zeros((t, 2), bool)
    contacts[10:50, 0] = True  # the left foot is planted from frame 10 to 49
    chains = [ground_lib.leg_chain(skel.parents, 3), ground_lib.leg_chain(skel.parents, 6)]
    locked = ground_lib.lock_feet(skel.parents, q, pos, chains, contacts)
    new = skeleton.positions(skel, root, locked)
    drift = np.linalg.norm(new[10:50, 3] - new[10, 3], axis=1)
    assert drift.max() < 1.0  # within 1 unit while planted
    assert np.linalg.norm(pos[10:50, 3] - pos[10, 3], axis=1).max() > 5.0  # it slid before
    np.testing.assert_allclose(new[:5], pos[:5], atol=1e-4)  # far from the run: unchanged
    np.testing.assert_allclose(new[:, 4:], pos[:, 4:], atol=1e-4)  # the right leg is free
    for a, b in ((1, 2), (2, 3)):
        np.testing.assert_allclose(np.linalg.norm(new[:, a] - new[:, b], axis=1), 40.0,
                                   atol=1e-3)
    step = np.linalg.norm(np.diff(new[:, 3], axis=0), axis=1)
    assert step.max() < 3.0  # blended in and out: no jump


def test_find_feet():
    assert ground_lib.find_feet(("hip", "lFoot", "rFoot")) == (1, 2)
    assert ground_lib.find_feet(("mixamorig:Hips", "mixamorig:RightFoot",
                            "mixamorig:LeftFoot")) == (2, 1)
    assert ground_lib.find_feet(("Hips", "Spine", "Head", "LeftLeg")) is None


def test_sampling_holds_the_planted_feet_of_a_travelling_dance():
    """sample_lib.to_motion end to end on a legged skeleton: the root travels by the
    predicted velocity, and the foot the model says is planted stays put (after the
    low-pass filter, which comes first)."""
    import jax

    from dancejax.nn import cell
    from dancejax.nn import stats as stats_lib
    from dancejax.dancing import post
    from dancejax.nn.checkpoint import Bundle
    from dancejax.core.config import get_config

    skel = leg_skeleton()
    t = 90
    config = get_config("tiny", num_joints=7, num_genres=1, audio_dim=8, predict_root=True)
    stats = stats_lib.Stats(audio_mean=np.zeros(8, np.float32), audio_std=np.ones(8, np.float32),
                       root_mean=np.array([0.0, 78.0, 0.0], np.float32),
                       root_std=np.array([40.0, 4.0, 30.0], np.float32),
                       seed_poses=np.tile([1.0, 0, 0, 0], (1, 7, 1)).astype(np.float32))
    bundle = Bundle(config, skel, stats, ("salsa",),
                    params=cell.init(config, jax.random.key(0))[1])
    q = np.tile([1.0, 0, 0, 0], (t, 7, 1))
    bend = 0.5 + 0.2 * np.sin(np.arange(t) / 6.0)
    for knee, hip in ((2, 1), (5, 4)):
        q[:, knee] = quat.from_axis_angle(np.tile([1.0, 0, 0], (t, 1)), bend)
        q[:, hip] = quat.from_axis_angle(np.tile([1.0, 0, 0], (t, 1)), -bend / 2)
    root = np.zeros((t, cell.ROOT_OUT), np.float32)
    root[:, 1] = 20.0 / float(stats_lib.root_scale(stats)[1])  # 20 units/s forward
    root[:, 2] = (74.0 - 78.0) / 4.0  # 74 units high
    root[:, 3:] = -5.0  # no foot planted ...
    root[20:45, 3] = 5.0  # ... but the left one from 20 to 44 (a step: 17 units of travel)
    motion = post.to_motion(bundle.skeleton, bundle.stats, bundle.fps, q, root=root)
    r, q_out = skeleton.motion_to_pose(motion)
    assert r[-1, 2] - r[0, 2] == pytest.approx(20.0 * (t - 1) / 30.0, rel=0.05)
    pos = skeleton.positions(skel, r, q_out)
    ankle = pos[22:43, 3]
    assert np.linalg.norm(ankle - ankle[0], axis=1).max() < 1.0
    assert np.ptp(pos[22:43, 6, 2]) > 10.0  # the free right foot is carried along
    for a, b in ((1, 2), (2, 3)):
        np.testing.assert_allclose(np.linalg.norm(pos[:, a] - pos[:, b], axis=1), 40.0,
                                   atol=1e-2)
    still = post.to_motion(bundle.skeleton, bundle.stats, bundle.fps, q, root=root, in_place=True)
    np.testing.assert_allclose(skeleton.motion_to_pose(still)[0], np.tile(stats.root_mean,
                                                                          (t, 1)), atol=1e-4)
