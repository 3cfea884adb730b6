"""dancejax.dancing.beat_sync.beat_sync: a dance re-timed so that its kinematic beats fall on the
music's beats (a synthetic dance whose stops are known, warped onto click tracks)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dancejax.motion import beats, quat, skeleton
from dancejax.nn import cell
from dancejax.dancing import generate, beat_sync, settings as settings_lib

FPS = 30.0

# Two joints: a hip turning about the vertical and an arm 10 units out, whose hand-like
# end moves at 10 x the turn's angular speed: the dance's speed is the turn's.
SKEL = skeleton.Skeleton(
    names=("Hips", "Arm"), parents=(-1, 0), offsets=((0.0, 0.0, 0.0), (10.0, 0.0, 0.0)),
    channels=(("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"),
              ("Zrotation", "Xrotation", "Yrotation")))


def stopping_dance(stops_s, frames: int, fps: float = FPS) -> np.ndarray:
    """``(frames, 2, 4)``: the hip turns one way with an angular speed that dips almost to
    zero at each of ``stops_s`` (seconds; its kinematic beats) and peaks between them."""
    t = np.arange(frames) / fps
    phase = np.interp(t, stops_s, np.arange(len(stops_s)))  # integer at every stop
    speed = 1.0 - 0.9 * np.cos(2 * np.pi * phase)  # rad/s, minima at the stops
    angle = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1])) / fps])
    q = np.zeros((frames, 2, 4), np.float32)
    q[:, 0, 0], q[:, 0, 2] = np.cos(angle / 2), np.sin(angle / 2)  # about y
    q[:, 1, 0] = 1.0
    return q


def dance_beats_s(q) -> np.ndarray:
    return beats.motion_beats(skeleton.positions(SKEL, np.zeros((len(q), 3)), q), FPS)


@pytest.mark.parametrize("dance_period, click_period", [(0.55, 0.5), (0.5, 0.56),
                                                        (0.27, 0.5), (1.0, 0.52)])
def test_beats_land_on_a_click_track_at_another_tempo(dance_period, click_period):
    """Every matched dance beat, after the warp, is a kinematic beat of the warped dance
    within one frame of its click; most clicks get one (none would by chance); half or
    double time included."""
    frames = 900  # 30 s
    stops = np.arange(0.2, frames / FPS + dance_period, dance_period)
    q = stopping_dance(stops, frames)
    found = dance_beats_s(q)
    assert np.abs(found[:, None] - stops[None]).min(axis=1).max() < 1.0 / FPS  # as built
    clicks = np.arange(0.35, frames / FPS, click_period)
    before = np.mean([np.abs(found - c).min() <= 1.0 / FPS for c in clicks])
    warped, sync = beat_sync.beat_sync(SKEL, generate.Dance(q), clicks, FPS)
    assert warped.poses.shape == q.shape and warped.root is None
    after = dance_beats_s(warped.poses)
    on_beat = [m for m in sync.pairs[:, 1] if np.abs(clicks - m).min() < 1e-9]
    assert len(on_beat) == sync.matched
    for m in on_beat:
        assert np.abs(after - m).min() <= 1.0 / FPS, (m, after)
    sparse = min(len(clicks), len(stops))  # half or double time: the sparser track
    assert sync.matched >= 0.6 * sparse > before * len(clicks) + 3
    assert 0.8 - 1e-6 <= sync.min_speedup <= sync.max_speedup <= 1.25 + 1e-6


def test_a_still_pose_comes_back_unchanged():
    q = np.tile(np.asarray(quat.from_axis_angle(np.array([1.0, 0, 0]), 0.3))[None, None],
                (300, 2, 1)).astype(np.float32)
    root = np.zeros((300, cell.ROOT_OUT), np.float32)
    dance = generate.Dance(q, root)
    out, sync = beat_sync.beat_sync(SKEL, dance, np.arange(0.0, 10.0, 0.5), FPS)
    np.testing.assert_array_equal(out.poses, q)
    np.testing.assert_array_equal(out.root, root)
    assert (sync.dance_beats, sync.matched, sync.max_speedup) == (0, 0, 1.0)
    np.testing.assert_array_equal(sync.time_map, np.arange(300))


def test_a_binding_clamp_keeps_the_local_speed_within_it():
    """Music far faster than the dance (its beats 0.3 s apart, the dance's 0.5 s): the
    clamp binds, beats are left unmatched, and the motion is nowhere played faster or
    slower than the clamp allows (its speed measured frame by frame against the
    original's at the same moment of the dance)."""
    frames = 600
    q = stopping_dance(np.arange(0.1, 21.0, 0.5), frames)
    clicks = np.arange(0.05, frames / FPS, 0.3)
    lo, hi = 0.9, 1.1
    out, sync = beat_sync.beat_sync(SKEL, generate.Dance(q), clicks, FPS, speed_range=(lo, hi))
    assert sync.matched < len(clicks) // 2  # most beats left off
    assert lo - 1e-6 <= sync.min_speedup and sync.max_speedup <= hi + 1e-6
    tau = sync.time_map
    assert np.all(np.diff(tau) > 0) and tau[0] == 0.0 and tau[-1] <= frames - 1
    angle = 2 * np.arctan2(q[:, 0, 2], q[:, 0, 0])  # the turn, rad (continuous here)
    warped = 2 * np.arctan2(out.poses[:, 0, 2], out.poses[:, 0, 0])
    speed = np.diff(warped)  # per output frame
    orig = np.interp(0.5 * (tau[1:] + tau[:-1]), np.arange(frames - 1) + 0.5, np.diff(angle))
    moving = orig > 0.2 * orig.max()
    ratio = speed[moving] / orig[moving]
    assert lo - 0.03 <= ratio.min() and ratio.max() <= hi + 0.03


@pytest.mark.parametrize("frames", [1, 2, 3, 17, 451])
def test_the_frame_count_is_the_songs(frames):
    q = stopping_dance(np.arange(0.1, 20.0, 0.4), frames)
    root = np.ones((frames, cell.ROOT_OUT), np.float32)
    out, sync = beat_sync.beat_sync(SKEL, generate.Dance(q, root), np.arange(0.0, 20, 0.45), FPS)
    assert out.poses.shape == q.shape and out.root.shape == root.shape
    assert sync.time_map.shape == (frames,)
    np.testing.assert_allclose(np.linalg.norm(out.poses, axis=-1), 1.0, atol=1e-5)


def test_the_root_is_retimed_its_velocities_scaled():
    """A travelling model's root output: interpolated at the played source frames, its
    velocities (the first two values, per second of the dance) times the local speed-up,
    so that the path is the same path, played at the new times."""
    frames = 600
    q = stopping_dance(np.arange(0.2, 21.0, 0.55), frames)
    root = np.zeros((frames, cell.ROOT_OUT), np.float32)
    root[:, 0] = 1.0  # constant forward velocity
    root[:, 2] = np.linspace(-1, 1, frames)  # height rising steadily
    out, sync = beat_sync.beat_sync(SKEL, generate.Dance(q, root), np.arange(0.35, 20, 0.5), FPS)
    assert sync.matched > 10
    speedup = np.gradient(sync.time_map)
    np.testing.assert_allclose(out.root[:, 0], speedup, atol=0.02)
    np.testing.assert_allclose(out.root[:, 2], np.interp(sync.time_map, np.arange(frames),
                                                         root[:, 2]), atol=1e-5)
    # the distance travelled (the velocity integrated over output frames) is the source's
    assert out.root[:, 0].sum() == pytest.approx(sync.time_map[-1] + 1, rel=0.01)


def test_a_batch_warps_each_dance_by_its_own_songs_beats():
    frames = 450
    a = stopping_dance(np.arange(0.2, 16.0, 0.55), frames)
    b = stopping_dance(np.arange(0.1, 16.0, 0.45), frames)
    beats_a, beats_b = np.arange(0.3, 15, 0.5), np.arange(0.0, 15, 0.48)
    both = beat_sync.beat_sync_each(SKEL, [generate.Dance(a), generate.Dance(b)], [beats_a,
                                                                                   beats_b],
                               FPS)
    alone = [beat_sync.beat_sync(SKEL, generate.Dance(a), beats_a, FPS),
             beat_sync.beat_sync(SKEL, generate.Dance(b), beats_b, FPS)]
    for (d, s), (d1, s1) in zip(both, alone):
        np.testing.assert_array_equal(d.poses, d1.poses)
        np.testing.assert_array_equal(s.time_map, s1.time_map)
    swapped = beat_sync.beat_sync(SKEL, generate.Dance(a), beats_b, FPS)[1]
    assert not np.array_equal(swapped.time_map, both[0][1].time_map)
    with pytest.raises(ValueError, match="2 dances but 1"):
        beat_sync.beat_sync_each(SKEL, [generate.Dance(a), generate.Dance(b)], [beats_a], FPS)


def test_matching_on_beat_is_the_identity():
    """Dance beats already on the music's beats: every one matched, nothing re-timed."""
    d = np.arange(10.0, 590.0, 15.0)
    src, out, on_beat = beat_sync.match_beats(d, d, 600)
    np.testing.assert_array_equal(src, d)
    np.testing.assert_array_equal(out, d)
    assert on_beat.all()


def test_a_song_without_beats_and_bad_settings():
    q = stopping_dance(np.arange(0.2, 11.0, 0.55), 300)
    out, sync = beat_sync.beat_sync(SKEL, generate.Dance(q), np.zeros(0), FPS)
    assert out.poses is q and sync.matched == 0 and sync.music_beats == 0
    for bad in [(1.1, 1.25), (0.8, 0.9), (0.0, 1.2), (float("nan"), 1.2), (1.0,)]:
        with pytest.raises(settings_lib.SampleError, match="speed range"):
            beat_sync.beat_sync(SKEL, generate.Dance(q), [1.0], FPS, speed_range=bad)
    with pytest.raises(settings_lib.SampleError, match="max_shift_s must be a number >= 0"):
        beat_sync.beat_sync(SKEL, generate.Dance(q), [1.0], FPS, max_shift_s=-1)
    with pytest.raises(ValueError, match="poses"):
        beat_sync.beat_sync(SKEL, generate.Dance(q[:, :1]), [1.0], FPS)


@settings(max_examples=12, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(0.85, 1.0), st.floats(1.0, 1.3))
def test_any_beats_give_a_monotone_map_within_the_clamp(seed, lo, hi):
    """Irregular dance stops, an irregular song: the time map starts and ends with the
    dance, rises, keeps its slope within the clamp and its drift within the shift; every
    pair is in order on both sides."""
    rng = np.random.default_rng(seed)
    frames = 450
    stops = np.cumsum(rng.uniform(0.2, 0.9, 40))
    clicks = np.cumsum(rng.uniform(0.3, 0.7, 40)) - rng.uniform(0, 0.3)
    out, sync = beat_sync.beat_sync(SKEL, generate.Dance(stopping_dance(stops, frames)), clicks,
                                    FPS,
                               speed_range=(lo, hi), max_shift_s=0.4)
    tau = sync.time_map
    assert out.poses.shape == (frames, 2, 4) and tau.shape == (frames,)
    assert tau[0] == 0.0 and tau[-1] == pytest.approx(frames - 1, abs=1e-6)
    slope = np.diff(tau)
    assert lo - 1e-6 <= slope.min() and slope.max() <= hi + 1e-6
    assert (sync.min_speedup, sync.max_speedup) == (slope.min(), slope.max())
    assert np.abs(tau - np.arange(frames)).max() <= 0.4 * FPS + 1.0  # a spline may swing
    src, music = sync.pairs.T
    assert np.all(np.diff(src) > 0) and np.all(np.diff(music) > 0)
    assert np.all(np.abs(src - music) <= 0.4 + 1e-9)
    assert len(src) == sync.matched + sync.matched_half
