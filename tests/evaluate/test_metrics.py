"""Tests for dancejax.evaluate.metrics: each figure on synthetic motion with a known answer."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from conftest import make_bvh_text
from dancejax.core import classify
from dancejax.motion import bvh, beats as beats_lib, quat
from dancejax.motion import skeleton as sk
from dancejax.evaluate import metrics
from dancejax.motion import skeleton as sk

FPS = 30.0


@pytest.fixture(scope="module")
def skel() -> sk.Skeleton:
    return sk.Skeleton.from_motion(bvh.parse(make_bvh_text(4, seed=0)))


def dance(frames: int, *, seed: int = 0, speed: float = 1.0, joints: int = 5) -> np.ndarray:
    """Smooth random joint paths ``(T, J, 3)``: sums of sinusoids, ``speed`` scales time."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames)[:, None, None] / FPS
    freq = rng.uniform(0.5, 2.0, (1, joints, 3)) * speed
    phase = rng.uniform(0, 2 * np.pi, (1, joints, 3))
    amp = rng.uniform(5, 20, (1, joints, 3))
    return amp * np.sin(2 * np.pi * freq * t + phase)


def still(frames: int, joints: int = 5) -> np.ndarray:
    return np.broadcast_to(np.arange(joints * 3.0).reshape(1, joints, 3),
                           (frames, joints, 3)).copy()


# ----------------------------------------------------------------------------- positions


def test_positions_match_forward_kinematics_any_length(skel):
    rng = np.random.default_rng(0)
    for n in (1, 5, sk.FK_CHUNK + 3):
        q = Rotation.random(n * skel.num_joints, random_state=1).as_quat(scalar_first=True)
        q = q.reshape(n, skel.num_joints, 4).astype(np.float32)
        root = rng.normal(size=(n, 3)).astype(np.float32)
        pos = sk.positions(skel, root, q)
        assert pos.shape == (n, skel.num_joints, 3) and pos.dtype == np.float32
        ref = np.asarray(sk.forward_kinematics(skel, root, q))
        np.testing.assert_allclose(pos, ref, atol=1e-4)
    with pytest.raises(ValueError, match="quats"):
        sk.positions(skel, np.zeros((2, 3)), np.zeros((2, 3, 4)))


def test_windows_shape_and_content():
    x = np.arange(10)
    w = metrics.windows(x, 4, 3)
    assert w.tolist() == [[0, 1, 2, 3], [3, 4, 5, 6], [6, 7, 8, 9]]
    assert metrics.windows(x, 11, 1).shape == (0, 11)


# ----------------------------------------------------------------------------- speed etc.


def test_still_motion_has_zero_speed_jerk_kinetics_and_is_frozen():
    pos = still(90)
    assert np.all(beats_lib.joint_speed(pos, FPS) == 0)
    assert np.all(metrics.jerk(pos, FPS) == 0)
    assert np.all(metrics.kinetic_features(pos, FPS) == 0)
    assert metrics.kinetic_features(pos, FPS).shape == (5 * 3,)
    real_speed = beats_lib.joint_speed(dance(90), FPS).mean()
    ratio = beats_lib.joint_speed(pos, FPS).mean() / real_speed
    assert ratio == 0.0
    assert metrics.frozen_windows(pos, FPS, real_speed) == 2  # 89 speeds: 2 whole seconds
    assert metrics.frozen_windows(dance(90), FPS, real_speed) == 0


def test_frozen_mask_and_silent_windows_line_up():
    """A dance that stops for its second second, to music silent in its first second: the
    frozen mask marks window 1, the silence mask window 0, and they use the same windows."""
    pos = dance(91)
    pos[30:61] = pos[30]  # still from frame 30 to 60: speeds 30..59 are 0
    real_speed = beats_lib.joint_speed(dance(91), FPS).mean()
    frozen = metrics.frozen_mask(pos, FPS, real_speed)
    assert frozen.tolist() == [False, True, False]
    assert metrics.frozen_windows(pos, FPS, real_speed) == 1
    loud = np.full(91, 5.0)
    loud[:31] = 0.01
    silent = metrics.silent_windows(loud, FPS)
    assert silent.shape == frozen.shape and silent.tolist() == [True, False, False]
    assert int(np.sum(frozen & ~silent)) == 1
    loud[31:61] = 0.01  # now the stop is in silence too
    assert int(np.sum(frozen & ~metrics.silent_windows(loud, FPS))) == 0
    assert metrics.silent_windows(np.ones(10), FPS).shape == (0,)
    with pytest.raises(ValueError, match="loudness"):
        metrics.silent_windows(np.ones((3, 2)), FPS)


def test_speed_and_jerk_of_known_motion():
    t = np.arange(60) / FPS
    pos = np.zeros((60, 2, 3))
    pos[:, :, 0] = 12.0 * t[:, None]  # uniform motion: speed 12, jerk 0
    np.testing.assert_allclose(beats_lib.joint_speed(pos, FPS), 12.0)
    np.testing.assert_allclose(metrics.jerk(pos, FPS), 0.0, atol=1e-9)
    pos[:, :, 0] = t[:, None] ** 3  # x = t^3: jerk 6 everywhere
    np.testing.assert_allclose(metrics.jerk(pos, FPS), 6.0, rtol=1e-6)


def test_kinetic_features_split_horizontal_vertical():
    t = np.arange(40) / FPS
    pos = np.zeros((40, 2, 3))
    pos[:, 0, 0] = 3.0 * t  # joint 0 moves along X at 3 units/s
    pos[:, 1, 1] = 2.0 * t  # joint 1 moves up at 2 units/s
    k = metrics.kinetic_features(pos, FPS).reshape(2, 3)
    np.testing.assert_allclose(k[:, 0], [9.0, 0.0], atol=1e-9)  # |v_xz|^2
    np.testing.assert_allclose(k[:, 1], [0.0, 4.0], atol=1e-9)  # v_y^2
    np.testing.assert_allclose(k[:, 2], 0.0, atol=1e-6)  # no acceleration
    accel = np.zeros((40, 1, 3))
    accel[:, 0, 2] = 0.5 * 5.0 * t ** 2  # constant acceleration 5 along Z
    np.testing.assert_allclose(metrics.kinetic_features(accel, FPS)[2], 5.0, rtol=1e-6)


def test_hip_flips():
    ident = np.tile([1.0, 0, 0, 0], (10, 1))
    assert metrics.hip_flips(ident) == 0
    flipped = ident.copy()
    flipped[5:] = [0.0, 0.0, 1.0, 0.0]  # 180 degrees about Y from frame 5 on
    assert metrics.hip_flips(flipped) == 1
    sign = ident.copy()
    sign[5:] *= -1  # q and -q are the same rotation: no turn
    assert metrics.hip_flips(sign) == 0
    slow = np.asarray(quat.from_axis_angle(np.array([0.0, 1.0, 0.0]),
                                           np.radians(np.arange(10) * 80.0)))
    assert metrics.hip_flips(slow) == 0  # 80 degrees per frame: under 90
    assert metrics.hip_flips(slow, threshold_deg=45) == 9


# ----------------------------------------------------------------------------- FID, Div


def test_fid_self_zero_and_grows_with_shift():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(50, 6))
    assert metrics.fid(a, a) == pytest.approx(0.0, abs=1e-6)
    shifts = [metrics.fid(a, a + s) for s in (0.5, 1.0, 2.0)]
    assert shifts == sorted(shifts) and shifts[0] > 0
    assert metrics.fid(a, a + 2.0) == pytest.approx(6 * 4.0, rel=1e-4)


def test_fid_is_finite_for_tiny_sets():
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(3, 20)), rng.normal(size=(2, 20))
    assert np.isfinite(metrics.fid(a, b))
    assert np.isfinite(metrics.fid(a[:1], b[:1]))
    with pytest.raises(ValueError):
        metrics.fid(a, b[:, :3])


def test_zscore_and_diversity():
    rng = np.random.default_rng(2)
    real = rng.normal(3.0, 2.0, size=(400, 4))
    z = metrics.zscore(real, classify.zscore_stats(real))
    np.testing.assert_allclose(z.mean(0), 0, atol=1e-9)
    np.testing.assert_allclose(z.std(0), 1, atol=1e-9)
    pts = np.array([[0.0, 0.0], [3.0, 4.0], [0.0, 0.0]])
    assert metrics.diversity(pts) == pytest.approx((5 + 0 + 5) / 3)
    assert np.isnan(metrics.diversity(pts[:1]))
    const = metrics.zscore(np.ones((5, 3)), classify.zscore_stats(np.ones((5, 3))))
    assert np.all(np.isfinite(const)) and metrics.diversity(const) == 0


# ----------------------------------------------------------------------------- novelty


def _clip_windows(pos, root_q, length=30, stride=1):
    return metrics.canonical_windows(metrics.windows(pos, length, stride),
                                     metrics.windows(root_q, length, stride))


def test_canonical_windows_remove_translation_and_heading():
    pos = dance(30, seed=3)
    root_q = np.tile([1.0, 0, 0, 0], (30, 1))
    base = metrics.canonical_windows(pos[None], root_q[None])
    turn = Rotation.from_euler("Y", 70, degrees=True)
    moved = turn.apply(pos.reshape(-1, 3)).reshape(pos.shape) + np.array([5.0, 1.0, -7.0])
    q = np.tile(turn.as_quat(scalar_first=True), (30, 1))
    again = metrics.canonical_windows(moved[None], q[None])
    np.testing.assert_allclose(again, base, atol=1e-4)
    np.testing.assert_allclose(base[:, :, 0], 0.0, atol=1e-6)  # root at the origin


def test_novelty_copies_score_zero_new_motion_one():
    root_q = np.tile([1.0, 0, 0, 0], (200, 1))
    clips = [dance(200, seed=s) for s in range(4)]
    train = np.concatenate([_clip_windows(c, root_q) for c in clips])
    ids = np.repeat(np.arange(4), len(train) // 4)
    copies = metrics.novelty(train, train, ids)
    assert copies.score == 0.0 and copies.threshold > 0
    # a replay of training clip 1, cut at other places (non-overlapping windows)
    replay = _clip_windows(clips[1][7:], root_q[7:], stride=30)
    assert metrics.novelty(replay, train, ids).score == 0.0
    new = _clip_windows(dance(200, seed=99), root_q, stride=30)
    result = metrics.novelty(new, train, ids)
    assert result.score == 1.0
    assert result.nn_distance.shape == (len(new),)
    assert np.all(result.nn_distance >= result.threshold)
    with pytest.raises(ValueError, match="two clips"):
        metrics.novelty(new, train, np.zeros(len(train)))


# ----------------------------------------------------------------------------- beats


def test_beat_align_identical_is_one_and_drops_with_offset():
    beats = np.arange(1, 20) * 0.5
    assert beats_lib.beat_align_score(beats, beats) == pytest.approx(1.0)
    scores = [beats_lib.beat_align_score(beats, beats + dt) for dt in (0.0, 0.05, 0.1, 0.2)]
    assert scores == sorted(scores, reverse=True) and scores[-1] < 0.3
    # 3 frames of offset at 30 fps, sigma 3 frames: exp(-1/2)
    assert beats_lib.beat_align_score(beats, beats + 0.1) == pytest.approx(np.exp(-0.5))
    assert beats_lib.beat_align_score(beats, []) == 0.0
    assert np.isnan(beats_lib.beat_align_score([], beats))


def test_motion_beats_at_speed_minima():
    t = np.arange(300) / FPS
    pos = np.zeros((300, 1, 3))
    pos[:, 0, 0] = np.sin(2 * np.pi * 1.0 * t)  # speed minima at the turning points
    found = beats_lib.motion_beats(pos, FPS)
    expected = np.arange(0.25, 10.0, 0.5)
    matched = [np.min(np.abs(found - e)) for e in expected[1:-1]]
    assert max(matched) < 1.5 / FPS
    assert beats_lib.motion_beats(still(100), FPS).size == 0
    assert beats_lib.beat_align_score(expected, found) > 0.9


# ----------------------------------------------------------------------------- classifier


def _genre_windows(speed: float, clips: int, seed: int):
    feats, ids = [], []
    for c in range(clips):
        pos = dance(400, seed=seed + c, speed=speed)
        for w in metrics.windows(pos, 120, 60):
            feats.append(metrics.classifier_features(w, FPS))
            ids.append(seed + c)
    return np.stack(feats), np.array(ids)


def test_classifier_separates_fast_from_slow():
    fast, fast_ids = _genre_windows(2.0, 3, seed=0)
    slow, slow_ids = _genre_windows(0.7, 3, seed=100)
    x = np.concatenate([fast, slow])
    y = np.array([0] * len(fast) + [1] * len(slow))
    ids = np.concatenate([fast_ids, slow_ids])
    acc = metrics.leave_one_clip_out_accuracy(x, y, ids, 2)
    assert acc >= 0.9
    clf = classify.fit_classifier(x, y, 2)
    new_fast, _ = _genre_windows(2.0, 1, seed=50)
    assert np.mean(classify.predict(clf, new_fast) == 0) >= 0.9
    p = classify.predict_proba(clf, new_fast)
    np.testing.assert_allclose(p.sum(1), 1.0)
    with pytest.raises(ValueError, match="labels"):
        classify.fit_classifier(x, y + 5, 2)


def test_laban_efforts_on_motions_with_known_answers():
    """Weight scales with speed squared, Time with acceleration, Flow with jerk; Space is
    1 for straight-line paths and falls for circles."""
    slow = dance(300, seed=1)
    fast = dance(300, seed=1, speed=2.0)  # the same paths, twice as fast
    a, b = (metrics.laban_efforts(p, FPS, [0, 1]) for p in (slow, fast))
    assert b["weight"] == pytest.approx(4 * a["weight"], rel=0.05)
    assert b["time"] == pytest.approx(4 * a["time"], rel=0.08)
    assert b["flow"] == pytest.approx(8 * a["flow"], rel=0.15)
    t = np.arange(120)[:, None] / FPS
    line = np.concatenate([t * 50.0, np.zeros((120, 2))], axis=1)[:, None]  # 50 units/s
    circle = 20 * np.stack([np.cos(2 * np.pi * t[:, 0]), np.sin(2 * np.pi * t[:, 0]),
                            np.zeros(120)], -1)[:, None]
    assert metrics.laban_efforts(line, FPS, [0])["space"] == pytest.approx(1.0)
    assert metrics.laban_efforts(circle, FPS, [0])["space"] < 0.2  # one turn a second
    still = np.zeros((40, 2, 3))
    e = metrics.laban_efforts(still, FPS, [0, 1])
    assert e["weight"] == e["time"] == e["flow"] == 0.0 and np.isnan(e["space"])
    assert tuple(e) == metrics.EFFORTS


def test_end_effectors_and_weighted_efforts():
    assert metrics.end_effectors(["hip", "rHand", "lHand", "rFoot", "lFoot", "head"]) == \
        [1, 2, 3, 4]
    assert metrics.end_effectors(["hips", "l_wrist", "r_wrist", "l_ankle", "r_ankle"]) == \
        [1, 2, 3, 4]
    assert metrics.end_effectors(["a", "b"]) == [0, 1]
    eff = np.array([[1.0, 2.0, np.nan, 4.0], [3.0, 4.0, 0.5, 8.0]])
    np.testing.assert_allclose(metrics.weighted_efforts(eff, np.array([10, 30])),
                               [2.5, 3.5, 0.5, 7.0])
    rows, frames = metrics.dance_efforts([dance(50), dance(3)], FPS, [0])
    assert rows.shape == (2, 4) and list(frames) == [50, 0] and np.isnan(rows[1]).all()
