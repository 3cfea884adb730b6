"""Tests for dancejax.motion.skeleton: Skeleton, channels <-> poses, FK, resampling."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation, Slerp

from dancejax.motion import bvh, quat
from dancejax.motion import skeleton as sk

DATA = Path(__file__).resolve().parents[1] / "data"
SHARED = Path(__file__).resolve().parents[2] / "data"  # the bundled corpus
CMU_FRAME_TIME = 0.00833333  # as written in the CMU files: 120.0000048 fps


@pytest.fixture(scope="module")
def real_motion() -> bvh.Motion:
    clips = sorted(SHARED.glob("*/motion/*.bvh.gz"))
    if not clips:
        pytest.skip(f"no CMU clips under {SHARED} (the bundled corpus is missing)")
    return bvh.read(clips[0])


@pytest.fixture(scope="module")
def mixamo() -> bvh.Motion:
    return bvh.read(DATA / "mixamo_crlf.bvh")


def chain() -> sk.Skeleton:
    """root -> a -> b, each child 1 unit along +X from its parent."""
    return sk.Skeleton(names=("root", "a", "b"), parents=(-1, 0, 1),
                       offsets=((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (1.0, 0.0, 0.0)),
                       channels=(("Xposition", "Yposition", "Zposition",
                                  "Zrotation", "Xrotation", "Yrotation"),
                                 ("Zrotation", "Xrotation", "Yrotation"), ()),
                       end_sites=((2, (0.0, 0.5, 0.0)),))


def to_xyzw(q):
    return np.asarray(q)[..., [1, 2, 3, 0]]


def reference_fk(parents, offsets, root_pos, quats) -> np.ndarray:
    """Forward kinematics with scipy rotation matrices, joint by joint, in float64."""
    quats = np.asarray(quats, np.float64)
    mats = Rotation.from_quat(to_xyzw(quats).reshape(-1, 4)).as_matrix()
    mats = mats.reshape(*quats.shape[:-1], 3, 3)
    glob, pos = [], []
    for j, p in enumerate(parents):
        if p < 0:
            glob.append(mats[..., j, :, :])
            pos.append(np.asarray(offsets[j]) + (root_pos if j == 0 else 0.0))
        else:
            glob.append(glob[p] @ mats[..., j, :, :])
            pos.append(pos[p] + glob[p] @ np.asarray(offsets[j]))
    return np.stack(np.broadcast_arrays(*pos), axis=-2)


def same_rotation(qa, qb, atol=1e-5):
    qa, qb = np.asarray(qa, np.float64), np.asarray(qb, np.float64)
    dot = np.abs(np.sum(qa * qb, axis=-1))
    np.testing.assert_allclose(dot, 1.0, atol=atol)


# --------------------------------------------------------------------------------------
# Skeleton
# --------------------------------------------------------------------------------------


def test_from_motion_and_orders(mixamo):
    s = sk.Skeleton.from_motion(mixamo)
    assert s.num_joints == 5 and s.names[3] == "mixamorig:Left Arm"
    assert s.parents == (-1, 0, 1, 1, 0)
    assert s.rotation_orders == ("ZXY", "XYZ", "YXZ", "ZXY", "ZXY")
    assert s.root_channels == mixamo.channels[0]
    assert s.offsets[0] == (0.0, 98.5, 0.0)
    assert s.end_sites == mixamo.end_sites
    two = sk.Skeleton.from_motion(bvh.read(DATA / "two_roots.bvh"))
    assert two.rotation_orders == ("ZYX", "ZXY", "", "")
    assert hash(s) == hash(sk.Skeleton.from_motion(mixamo))  # usable as a static jit arg


def test_real_skeleton(real_motion):
    s = sk.Skeleton.from_motion(real_motion)
    assert s.num_joints == 43 and len(s.end_sites) == 14
    assert s.rotation_orders[0] == "ZYX"
    assert set(s.rotation_orders[1:]) == {"ZXY"}
    assert s.root_channels[:3] == ("Xposition", "Yposition", "Zposition")


def test_dict_round_trip(mixamo):
    s = sk.Skeleton.from_motion(mixamo)
    d = s.to_dict()
    text = json.dumps(d)  # plain JSON types only
    back = sk.Skeleton.from_dict(json.loads(text))
    assert back == s
    assert sk.Skeleton.from_dict(chain().to_dict()) == chain()


def _bad(**change):
    d = chain().to_dict()
    d.update(change)
    return d


@pytest.mark.parametrize("data", [
    [],
    "skeleton",
    {k: v for k, v in chain().to_dict().items() if k != "offsets"},
    {**chain().to_dict(), "extra": 1},
    _bad(names=["root", "a", "a"]),
    _bad(names=["root", "a", ""]),
    _bad(names="rab"),
    _bad(names=["root", "a", 3]),
    _bad(parents=[-1, 0]),
    _bad(parents=[-1, 0, 5]),
    _bad(parents=[-1, 2, 0]),
    _bad(parents=[-1, True, 1]),
    _bad(parents=[-1, 0.0, 1]),
    _bad(offsets=[[0, 0, 0], [1, 0], [1, 0, 0]]),
    _bad(offsets=[[0, 0, 0], [1, 0, float("nan")], [1, 0, 0]]),
    _bad(offsets=[[0, 0, 0], ["1", 0, 0], [1, 0, 0]]),
    _bad(offsets=[[0, 0, 0], [True, 0, 0], [1, 0, 0]]),
    _bad(channels=[["Xposition"], ["Wrotation"], []]),
    _bad(channels=[["Xposition", "Xposition"], [], []]),
    _bad(channels=["Xposition", [], []]),
    _bad(end_sites=[[3, [0, 0, 0]]]),
    _bad(end_sites=[[0, [0, 0]]]),
    _bad(end_sites=[[0]]),
    _bad(end_sites="none"),
])
def test_from_dict_rejects_bad_input(data):
    with pytest.raises(ValueError):
        sk.Skeleton.from_dict(data)


# --------------------------------------------------------------------------------------
# channels <-> poses
# --------------------------------------------------------------------------------------


def test_motion_to_pose_matches_scipy(mixamo):
    root, quats = sk.motion_to_pose(mixamo)
    assert root.dtype == np.float32 and quats.dtype == np.float32
    assert root.shape == (4, 3) and quats.shape == (4, 5, 4)
    np.testing.assert_allclose(root, mixamo.values[:, :3], rtol=1e-6)
    s = sk.Skeleton.from_motion(mixamo)
    for j, (order, sl) in enumerate(zip(s.rotation_orders, s.channel_slices)):
        chans = mixamo.channels[j]
        cols = [sl.start + i for i, c in enumerate(chans) if c.endswith("rotation")]
        ref = Rotation.from_euler(order, mixamo.values[:, cols], degrees=True).as_quat()
        same_rotation(to_xyzw(quats[:, j]), ref)
    # hemisphere-continuous in time
    assert (np.sum(quats[1:] * quats[:-1], axis=-1) >= 0).all()


def test_pose_round_trip_fixture(mixamo):
    s = sk.Skeleton.from_motion(mixamo)
    root, quats = sk.motion_to_pose(mixamo)
    m2 = sk.pose_to_motion(s, root, quats, mixamo.frame_time)
    assert m2.names == mixamo.names and m2.channels == mixamo.channels
    assert m2.frame_time == mixamo.frame_time and m2.end_sites == mixamo.end_sites
    # every angle of this fixture is in to_euler's principal range: equal modulo 360
    diff = np.remainder(m2.values - mixamo.values + 180.0, 360.0) - 180.0
    np.testing.assert_allclose(diff, 0.0, atol=2e-3)
    # the head's third angle goes 170, 179.5, -179.5 in the file; written back unwrapped
    head = m2.values[:, s.channel_slices[2]][:, 2]
    np.testing.assert_allclose(head, [0, 170, 179.5, 180.5], atol=2e-3)
    # non-root position channels are the joint's offset
    np.testing.assert_array_equal(m2.values[:, s.channel_slices[3]][:, 3:], [[15, 20, 0]] * 4)
    same_rotation(sk.motion_to_pose(m2)[1], quats)
    # and it survives BVH text
    assert bvh.parse(bvh.format(m2)).allclose(m2, rtol=0, atol=0)


def test_pose_round_trip_real_clip(real_motion):
    m = real_motion
    s = sk.Skeleton.from_motion(m)
    root, quats = sk.motion_to_pose(m)
    assert root.shape == (m.num_frames, 3) and quats.shape == (m.num_frames, 43, 4)
    np.testing.assert_allclose(np.linalg.norm(quats, axis=-1), 1.0, atol=1e-5)
    m2 = sk.pose_to_motion(s, root, quats, m.frame_time)
    np.testing.assert_allclose(m2.values[:, :3], m.values[:, :3], rtol=1e-6, atol=1e-4)
    # same rotations (Euler angle sets may differ: the root's middle angle leaves ±90°)
    for j, (order, sl) in enumerate(zip(s.rotation_orders, s.channel_slices)):
        cols = [sl.start + i for i, c in enumerate(m.channels[j]) if c.endswith("rotation")]
        a = Rotation.from_euler(order, m.values[:, cols], degrees=True)
        b = Rotation.from_euler(order, m2.values[:, cols], degrees=True)
        assert (a.inv() * b).magnitude().max() < 1e-4, s.names[j]
    # unwrapped: no channel jumps by more than 180 degrees between frames
    rot_cols = [i for i, c in enumerate(c for ch in m.channels for c in ch)
                if c.endswith("rotation")]
    assert np.abs(np.diff(m2.values[:, rot_cols], axis=0)).max() < 180.0
    same_rotation(sk.motion_to_pose(m2)[1], quats, atol=1e-4)


def test_missing_channels_two_roots():
    m = bvh.read(DATA / "two_roots.bvh")
    s = sk.Skeleton.from_motion(m)
    root, quats = sk.motion_to_pose(m)
    np.testing.assert_array_equal(root, 0.0)  # the root has no position channels
    np.testing.assert_array_equal(quats[:, 2], [[1, 0, 0, 0]] * 2)  # no rotation channels
    np.testing.assert_array_equal(quats[:, 3], [[1, 0, 0, 0]] * 2)
    m2 = sk.pose_to_motion(s, root, quats, m.frame_time)
    np.testing.assert_allclose(m2.values[:, :6], m.values[:, :6], atol=1e-4)
    # the second root's position channels are not part of a pose: written as its offset
    np.testing.assert_array_equal(m2.values[:, 6:], [[2, 0, 0]] * 2)


def test_partial_rotation_channels():
    s = sk.Skeleton(names=("r", "hinge"), parents=(-1, 0), offsets=((0, 0, 0), (1, 0, 0)),
                    channels=(("Yposition",), ("Xrotation",)))
    assert s.rotation_orders == ("", "X")
    m = bvh.Motion(s.names, np.array(s.parents), np.array(s.offsets), s.channels, (), 0.1,
                   np.array([[1.0, 30.0], [2.0, 60.0]]))
    root, quats = sk.motion_to_pose(m)
    np.testing.assert_allclose(root, [[0, 1, 0], [0, 2, 0]])
    same_rotation(to_xyzw(quats[:, 1]),
                  Rotation.from_euler("X", [[30], [60]], degrees=True).as_quat())
    back = sk.pose_to_motion(s, root, quats, 0.1)
    np.testing.assert_allclose(back.values, m.values, atol=1e-4)


def test_pose_to_motion_unwraps_a_spin():
    s = chain()
    angles = np.linspace(0, 720, 49)  # two full turns about Z, 15 degrees a frame
    quats = np.tile(np.asarray(quat.identity((49, 3))), 1)
    quats[:, 0] = np.asarray(quat.from_euler(np.stack([angles, 0 * angles, 0 * angles], -1),
                                             "ZXY"))
    m = sk.pose_to_motion(s, np.zeros((49, 3)), quats, 1 / 30)
    np.testing.assert_allclose(m.values[:, 3], angles, atol=1e-3)  # not wrapped to ±180


def test_pose_to_motion_shape_errors():
    s = chain()
    with pytest.raises(ValueError):
        sk.pose_to_motion(s, np.zeros((2, 3)), np.zeros((2, 2, 4)), 0.1)
    with pytest.raises(ValueError):
        sk.pose_to_motion(s, np.zeros((3, 3)), np.asarray(quat.identity((2, 3))), 0.1)


# --------------------------------------------------------------------------------------
# forward kinematics
# --------------------------------------------------------------------------------------


def test_fk_by_hand():
    s = chain()
    q = np.array(quat.identity(3))
    np.testing.assert_allclose(sk.forward_kinematics(s, np.zeros(3), q),
                               [[0, 0, 0], [1, 0, 0], [2, 0, 0]], atol=1e-6)
    z90 = np.asarray(quat.from_euler(np.array([90.0, 0, 0]), "ZXY"))
    q[0] = z90  # root turns 90° about Z: the chain now points along +Y
    np.testing.assert_allclose(sk.forward_kinematics(s, np.zeros(3), q),
                               [[0, 0, 0], [0, 1, 0], [0, 2, 0]], atol=1e-6)
    q[1] = z90  # and the elbow another 90°: the hand points along -X
    np.testing.assert_allclose(sk.forward_kinematics(s, np.array([5.0, 0, 0]), q),
                               [[5, 0, 0], [5, 1, 0], [4, 1, 0]], atol=1e-6)
    # the End Site's (0, 0.5, 0) in the hand's frame, turned 180° in all: (0, -0.5, 0)
    np.testing.assert_allclose(sk.end_site_positions(s, np.array([5.0, 0, 0]), q),
                               [[4, 0.5, 0]], atol=1e-6)
    # the root's own offset adds to root_pos, as in BVH
    moved = dataclasses.replace(s, offsets=((0.0, 2.0, 0.0),) + s.offsets[1:])
    np.testing.assert_allclose(sk.forward_kinematics(moved, np.zeros(3), q)[0], [0, 2, 0],
                               atol=1e-6)


def test_fk_matches_reference_batched(mixamo):
    s = sk.Skeleton.from_motion(mixamo)
    rng = np.random.default_rng(0)
    quats = Rotation.random(2 * 3 * 5, random_state=1).as_quat()[:, [3, 0, 1, 2]]
    quats = quats.reshape(2, 3, 5, 4).astype(np.float32)
    root = rng.normal(size=(3, 3)).astype(np.float32)  # broadcasts against (2, 3)
    out = np.asarray(sk.forward_kinematics(s, root, quats))
    assert out.shape == (2, 3, 5, 3) and out.dtype == np.float32
    np.testing.assert_allclose(out, reference_fk(s.parents, s.offsets, root, quats),
                               atol=1e-3)
    pair = sk.forward_kinematics((np.array(s.parents), np.array(s.offsets)), root, quats)
    np.testing.assert_allclose(pair, out, atol=1e-6)


@settings(max_examples=8, deadline=None)
@given(batch=st.lists(st.integers(1, 3), min_size=0, max_size=2),
       seed=st.integers(0, 2**16))
def test_fk_batch_shapes(batch, seed):
    s = chain()
    n = int(np.prod(batch, dtype=int))
    quats = Rotation.random(n * 3, random_state=seed).as_quat()[:, [3, 0, 1, 2]]
    quats = quats.reshape(*batch, 3, 4).astype(np.float32)
    root = np.random.default_rng(seed).normal(size=(*batch, 3)).astype(np.float32)
    out = np.asarray(sk.forward_kinematics(s, root, quats))
    assert out.shape == (*batch, 3, 3)
    np.testing.assert_allclose(out, reference_fk(s.parents, s.offsets, root, quats), atol=1e-5)


def test_fk_shape_errors():
    s = chain()
    with pytest.raises(ValueError):
        sk.forward_kinematics(s, np.zeros(3), np.zeros((4, 4)))
    with pytest.raises(ValueError):
        sk.forward_kinematics(s, np.zeros(2), np.asarray(quat.identity(3)))
    with pytest.raises(ValueError):
        sk.forward_kinematics(([-1, 0], np.zeros((3, 3))), np.zeros(3),
                              np.asarray(quat.identity(2)))
    with pytest.raises(ValueError):
        sk.forward_kinematics(([-1, 1, 0], np.zeros((3, 3))), np.zeros(3),
                              np.asarray(quat.identity(3)))


def test_fk_jit_and_grad_finite(mixamo):
    s = sk.Skeleton.from_motion(mixamo)
    fk = jax.jit(sk.forward_kinematics, static_argnums=0)
    quats = jnp.asarray(sk.motion_to_pose(mixamo)[1])
    root = jnp.zeros((4, 3))
    np.testing.assert_allclose(fk(s, root, quats), sk.forward_kinematics(s, root, quats),
                               atol=1e-4)

    def loss(q, r, offsets):
        p = sk.forward_kinematics((s.parents, offsets), r, quat.normalize(q))
        return jnp.sum(p**2)

    grad = jax.jit(jax.grad(loss, argnums=(0, 1, 2)))
    for q in (quats, quat.identity((4, 5))):  # through real poses and the identity
        g = grad(q, root, jnp.asarray(s.offsets))
        assert all(bool(jnp.isfinite(x).all()) for x in g)
        assert float(jnp.abs(g[0]).sum()) > 0


def test_real_clip_reference_pose(real_motion):
    """Identity rotations put every joint at its cumulative offset; CMU frame 1 is close.

    CMU's frame 1 zeroes the root rotation but not all the others (fingers up to ~10°,
    legs up to ~6°), so frame 1's FK is only near the cumulative offsets.
    """
    m = real_motion
    s = sk.Skeleton.from_motion(m)
    cumulative = np.zeros((43, 3))
    for j, p in enumerate(s.parents):
        cumulative[j] = np.asarray(s.offsets[j]) + (cumulative[p] if p >= 0 else 0.0)
    rest = sk.forward_kinematics(s, np.zeros(3), quat.identity(43))
    np.testing.assert_allclose(rest, cumulative, atol=1e-4)
    sites = sk.end_site_positions(s, np.zeros(3), quat.identity(43))
    np.testing.assert_allclose(sites, [cumulative[j] + o for j, o in s.end_sites], atol=1e-4)

    root, quats = sk.motion_to_pose(m)
    np.testing.assert_array_equal(m.values[0, 3:6], 0.0)
    frame0 = np.asarray(sk.forward_kinematics(s, root[0], quats[0]))
    np.testing.assert_allclose(frame0[0], root[0], atol=1e-5)
    dist = np.linalg.norm(frame0 - root[0] - cumulative, axis=-1)
    assert dist.max() < 6.0  # max ~4.6 (rFoot); the skeleton is ~170 units tall
    positions = sk.motion_positions(m)
    assert positions.shape == (m.num_frames, 43, 3) and positions.dtype == np.float32
    np.testing.assert_allclose(positions[0], frame0, atol=1e-3)
    np.testing.assert_allclose(positions[::500], reference_fk(s.parents, s.offsets,
                                                              root[::500], quats[::500]),
                               atol=2e-2)


# --------------------------------------------------------------------------------------
# resampling
# --------------------------------------------------------------------------------------


def random_pose(frames: int, joints: int, seed: int = 0):
    """A smooth random walk of rotations, hemisphere-continuous."""
    rng = np.random.default_rng(seed)
    steps = Rotation.from_rotvec(rng.normal(scale=0.05, size=(frames, joints, 3)).reshape(-1, 3))
    rots = [Rotation.identity(joints)]
    for f in range(1, frames):
        rots.append(steps[f * joints:(f + 1) * joints] * rots[-1])
    quats = np.stack([r.as_quat()[:, [3, 0, 1, 2]] for r in rots]).astype(np.float32)
    quats = np.asarray(quat.make_continuous(quats, axis=0))
    root = np.cumsum(rng.normal(size=(frames, 3)), axis=0).astype(np.float32)
    return root, quats


def test_resample_integer_ratio_takes_every_kth():
    root, quats = random_pose(241, 4)
    r, q = sk.resample(root, quats, 1 / CMU_FRAME_TIME, 30)
    np.testing.assert_array_equal(r, root[::4])
    np.testing.assert_array_equal(q, quats[::4])
    assert len(r) == 61
    r1, q1 = sk.resample(root, quats, 30, 30)
    np.testing.assert_array_equal(q1, quats)


def test_resample_slerp_120_to_50():
    root, quats = random_pose(240, 4)
    r, q = sk.resample(root, quats, 120.0, 50.0)
    assert len(r) == len(q) == int(np.floor(239 * 50 / 120)) + 1 == 100
    # shared times: output frame 5m is source frame 12m
    np.testing.assert_allclose(q[::5], quats[::12][: len(q[::5])], atol=1e-6)
    np.testing.assert_allclose(r[::5], root[::12][: len(r[::5])], atol=1e-5)
    # in between: root linear, rotations slerped (scipy as the reference)
    t = np.arange(len(r)) * 120.0 / 50.0
    np.testing.assert_allclose(r, np.stack([np.interp(t, np.arange(240), root[:, a])
                                            for a in range(3)], -1), atol=1e-4)
    for j in range(4):
        ref = Slerp(np.arange(240), Rotation.from_quat(to_xyzw(quats[:, j])))(t).as_quat()
        same_rotation(to_xyzw(q[:, j]), ref, atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-5)


def test_resample_up_and_edge_cases():
    root, quats = random_pose(11, 2)
    r, q = sk.resample(root, quats, 30, 120)  # ratio 1/4: interpolate, ends included
    assert len(r) == 41
    np.testing.assert_allclose(q[::4], quats, atol=1e-6)
    r, q = sk.resample(root[:1], quats[:1], 120, 50)
    assert len(r) == 1
    for bad in (0, -30, float("nan"), "30"):
        with pytest.raises(ValueError):
            sk.resample(root, quats, 120, bad)
    with pytest.raises(ValueError):
        sk.resample(root[:5], quats, 120, 30)


def test_resample_real_clip(real_motion):
    root, quats = sk.motion_to_pose(real_motion)
    r, q = sk.resample(root, quats, real_motion.fps, 30.0)
    np.testing.assert_array_equal(q, quats[::4])
    assert len(r) == (real_motion.num_frames - 1) // 4 + 1
