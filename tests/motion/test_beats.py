"""dancejax.motion.beats: kinematic beats, the Beat Align score's inputs, and beat-aware pairing."""

from __future__ import annotations

import numpy as np
import pytest

from dancejax.motion import beats


@pytest.mark.parametrize("motion_period, music_period", [(15.0, 15.0), (15.0, 16.2),
                                                         (15.0, 14.0), (15.0, 29.0),
                                                         (30.0, 14.5)])
def test_aligned_beats_coincide_within_a_frame(motion_period, music_period):
    """The song's beats, played from the offset and at the rate chosen, land on the
    window's kinematic beats (half and double time allowed; at most 10% faster or
    slower)."""
    rng = np.random.default_rng(int(motion_period * music_period))
    length, n = 120, 3000
    mine = np.arange(4.3, length, motion_period)  # the window's kinematic beats
    song = np.arange(7.0, n, music_period) + rng.normal(0, 0.1, len(np.arange(7.0, n,
                                                                               music_period)))
    offset, rate = beats.align(mine, song, length, n, rng.random(2))
    assert 0.9 <= rate <= 1.1 and 0 <= offset < n
    heard = (song - offset) / rate  # where the song's beats fall in the window, frames
    heard = heard[(heard >= -1.0) & (heard < length + 1.0)]
    # every beat of the sparser of the two (half or double time) meets one of the other
    sparse, dense = (heard, mine) if len(heard) < len(mine) else (mine, heard)
    sparse = sparse[(sparse >= 0) & (sparse < length)]
    assert len(sparse) >= 2
    for m in sparse:
        assert np.abs(dense - m).min() <= 1.0, (m, dense)


def test_align_without_beats():
    offset, rate = beats.align([], [10.0, 20.0], 60, 500, [0.2, 0.5])
    assert rate == 1.0 and offset == 250.0
    offset, rate = beats.align([5.0], [10.0, 20.0, 30.0], 60, 500, [0.99, 0.0])
    assert rate == 1.0 and (offset + 5.0 * rate) % 500 in (10.0, 20.0, 30.0)


def test_irregular_beats_meet_as_many_as_a_stretch_can():
    """Kinematic beats are not a metronome: the best offset and rate put most of them on a
    music beat, more than anchoring the first beat alone would."""
    rng = np.random.default_rng(3)
    mine = np.cumsum(rng.uniform(10, 20, 8))
    mine = mine[mine < 120]
    song = np.arange(0.0, 2000, 15.0)
    offset, rate = beats.align(mine, song, 120, 2000, [0.3, 0.0])
    heard = (song - offset) / rate
    met = [np.abs(heard - x).min() <= 1.0 for x in mine]
    first_only = (song - (song[20] - mine[0])) - 0.0
    met_first = [np.abs(first_only - x).min() <= 1.0 for x in mine]
    assert sum(met) >= max(sum(met_first), 2)


def test_motion_beats_are_the_stops_of_the_motion():
    t = np.arange(300)
    x = np.sin(2 * np.pi * t / 30.0)  # stops every 15 frames (at the extremes)
    pos = np.stack([x, 0 * x, 0 * x], axis=-1)[:, None] * 10.0
    b = beats.motion_beats(pos, 30.0) * 30.0  # frames
    extremes = np.arange(7.5, 300, 15.0)
    inner = b[(b > 20) & (b < 280)]
    assert len(inner) >= 15 and np.all(np.abs(inner[:, None] - extremes).min(axis=1) < 1.0)


def test_subframe_beats_find_the_stop_between_samples():
    """Stops that fall anywhere between speed samples (every 13.37 frames): the plain beats
    sit on the half-frame grid, up to half a frame off; the subframe ones within a tenth."""
    t = np.arange(600)
    x = np.sin(2 * np.pi * (t - 0.3) / 26.74)
    pos = np.stack([x, 0 * x, 0 * x], axis=-1)[:, None] * 10.0
    stops = 0.3 + 26.74 / 4 + np.arange(0, 50) * 13.37  # frames
    plain, fine = (beats.motion_beats(pos, 30.0, subframe=s) * 30.0 for s in (False, True))
    assert len(plain) == len(fine)
    inner = (plain > 20) & (plain < 580)  # the smoothing's edges aside
    plain, fine = plain[inner], fine[inner]
    assert len(plain) >= 40
    err_plain, err_fine = (np.abs(b[:, None] - stops).min(axis=1) for b in (plain, fine))
    assert err_fine.max() < 0.1 < err_plain.max() <= 0.5 + 1e-9
    assert np.all(np.abs(fine - plain) <= 0.5 + 1e-12)
    assert beats.motion_beats(np.zeros((50, 2, 3)), 30.0, subframe=True).shape == (0,)
