"""Post-processing (dancejax.dancing.post): the zero-phase Butterworth, Euler continuity,
the frames, root and fps of a dance's motion, and a dance that settles into a pose; from
the skeleton, statistics and frame rate alone."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal

from dancejax.motion import quat, skeleton
from dancejax.dancing import generate as generation, post as post_lib, settings

from shared import random_features


def test_frozen_after():
    t = np.arange(300) / 30
    moving = np.asarray(quat.from_euler(np.stack([40 * np.sin(2 * t), 0 * t, 0 * t], -1),
                                        "ZXY"))[:, None]
    assert post_lib.frozen_after(moving, 30) is None
    stops = moving.copy()
    stops[90:] = stops[90]  # still from 3 s on (the 1-s moving average blurs it a little)
    assert post_lib.frozen_after(stops, 30) == pytest.approx(3.0, abs=0.6)


def test_lowpass_step_response_is_zero_phase_butterworth():
    x = np.zeros((90, 1))
    x[45:] = 1.0
    y = post_lib.lowpass(x, 30.0, cutoff=6.0, order=2)[:, 0]
    # exactly scipy's zero-phase Butterworth of that order
    b, a = scipy.signal.butter(2, 6.0, fs=30.0)
    np.testing.assert_allclose(y, scipy.signal.filtfilt(b, a, x[:, 0], padlen=15), atol=1e-9)
    # zero phase: symmetric about the step, half way at the step
    np.testing.assert_allclose(y[45:] - 1.0, -y[:45][::-1], atol=1e-9)
    assert 0.0 < y[44] < 0.5 < y[45] < 1.0
    # smooth: no steps left, the overshoot of order 2 only, settled far from the step
    assert np.max(np.abs(np.diff(y))) < 0.45  # a 1.0 step spread over several frames
    overshoot = y.max() - 1.0
    assert 0.0 <= overshoot < 0.06
    np.testing.assert_allclose(y[:30], 0.0, atol=1e-3)
    np.testing.assert_allclose(y[-30:], 1.0, atol=1e-3)
    # a higher order cuts sharper and rings more; a lower cutoff smooths more
    y4 = post_lib.lowpass(x, 30.0, cutoff=6.0, order=4)[:, 0]
    assert y4.max() - 1.0 > overshoot
    assert np.max(np.diff(post_lib.lowpass(x, 30.0, cutoff=2.0)[:, 0])) < np.max(np.diff(y))


def test_lowpass_off_short_clips_and_bad_settings():
    x = np.random.default_rng(0).normal(size=(50, 3))
    np.testing.assert_array_equal(post_lib.lowpass(x, 30.0, cutoff=0.0), x)
    np.testing.assert_array_equal(post_lib.lowpass(x, 30.0, cutoff=6.0, order=0), x)
    for n in (1, 2, 3, 10):  # shorter than sosfiltfilt's default padding
        y = post_lib.lowpass(x[:n], 30.0)
        assert y.shape == (n, 3) and np.all(np.isfinite(y))
    np.testing.assert_allclose(post_lib.lowpass(np.full((5, 2), 7.0), 30.0), 7.0)
    with pytest.raises(settings.SampleError, match="below half the frame rate"):
        post_lib.lowpass(x, 30.0, cutoff=15.0)
    with pytest.raises(settings.SampleError, match="cutoff"):
        post_lib.check_filter(30.0, 2, -1.0)
    with pytest.raises(settings.SampleError, match="order"):
        post_lib.check_filter(30.0, -1, 6.0)


@pytest.mark.parametrize("case", ["through 180 deg", "through gimbal lock"])
def test_no_jumps_in_euler_after_filtering(loaded, case):
    n = 60
    ramp = np.linspace(0.0, 1.0, n)
    if case == "through 180 deg":  # Hips (ZYX): its Z angle from 150 to 210 degrees
        joint, order = 0, "ZYX"
        angles = np.stack([150 + 60 * ramp, 10 + 0 * ramp, -20 + 0 * ramp], -1)
    else:  # Spine (ZXY): its middle (X) angle from 60 to 120 degrees, through 90
        joint, order = 1, "ZXY"
        angles = np.stack([20 + 0 * ramp, 60 + 60 * ramp, 30 + 0 * ramp], -1)
    q = _joint_quats(loaded, joint, angles, order)
    motion = post_lib.to_motion(loaded.skeleton, loaded.stats, loaded.fps, q)  # 6 Hz, order 2
    cols = [loaded.skeleton.channel_slices[joint].start + i
            for i, c in enumerate(loaded.skeleton.channels[joint]) if c.endswith("rotation")]
    got = motion.values[:, cols]
    assert np.max(np.abs(np.diff(got, axis=0))) < 1.5  # 1 degree per frame, no jumps
    # a linear ramp passes a zero-phase low-pass unchanged: the very same rotations
    back = np.asarray(quat.from_euler(got.astype(np.float32), order))
    angle = np.degrees(np.asarray(quat.geodesic_angle(back, q[:, joint])))
    assert angle.max() < 0.05
    # and the values are the ramp itself (up to whole turns)
    np.testing.assert_allclose(post_lib._wrap(got - angles), 0.0, atol=0.05)


def test_to_motion_frames_root_and_fps(loaded):
    rng = np.random.default_rng(4)
    q = generation.generate_poses(loaded, [random_features(rng, 31)])[0]
    m30 = post_lib.to_motion(loaded.skeleton, loaded.stats, loaded.fps, q)
    assert m30.num_frames == 31 and m30.frame_time == pytest.approx(1 / 30)
    assert m30.names == loaded.skeleton.names and m30.channels == loaded.skeleton.channels
    root_cols = [m30.channels[0].index(c) for c in ("Xposition", "Yposition", "Zposition")]
    np.testing.assert_allclose(m30.values[:, root_cols],
                               np.repeat(loaded.stats.root_mean[None], 31, 0), atol=1e-6)
    m120 = post_lib.to_motion(loaded.skeleton, loaded.stats, loaded.fps, q, fps_out=120)
    assert m120.num_frames == 4 * 31 and m120.frame_time == pytest.approx(1 / 120)
    # every 4th frame of the 120 fps clip is (close to) the 30 fps clip
    _, q30 = skeleton.motion_to_pose(m30)
    _, q120 = skeleton.motion_to_pose(m120)
    angle = np.degrees(np.asarray(quat.geodesic_angle(q120[::4], q30)))
    assert np.median(angle) < 2.0
    raw = post_lib.to_motion(loaded.skeleton, loaded.stats, loaded.fps, q,
                             cutoff=0)  # unfiltered: the model's own rotations
    _, qr = skeleton.motion_to_pose(raw)
    assert np.degrees(np.asarray(quat.geodesic_angle(qr, q))).max() < 0.05
    assert post_lib.to_motion(loaded.skeleton, loaded.stats, loaded.fps, q[:1]).num_frames == 1


def _joint_quats(loaded, joint: int, angles: np.ndarray, order: str) -> np.ndarray:
    q = np.zeros((len(angles), loaded.skeleton.num_joints, 4), np.float32)
    q[..., 0] = 1.0
    q[:, joint] = np.asarray(quat.from_euler(angles.astype(np.float32), order))
    return q
