"""The causal beat tracker (dancejax.audio.beat_tracker) and the live compact features it gives
(dancejax.audio.music_features.CompactStream, CausalBeats): it locks onto a click track, it never
looks ahead, a stream in any blocks equals the whole song's offline form."""

from __future__ import annotations

import numpy as np
import pytest

from dancejax.audio import decode, stft, beat_tracker, music_features

SR = decode.SAMPLE_RATE
FPS = 30.0
BEAT = slice(77, 80)


def clicks(seconds: float, bpm: float, first: float = 0.25, seed: int = 0):
    """Clicks (12.5 ms Hann bursts) every beat from ``first`` seconds over a tone and a
    little noise -> ``(y (N,) float32, beat times (n,) s)``."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * SR)) / SR
    y = 0.2 * np.sin(2 * np.pi * 440.0 * t) + 0.01 * rng.standard_normal(len(t))
    times = np.arange(first, seconds - 0.05, 60.0 / bpm)
    for b in times:
        s = int(round(b * SR))
        y[s:s + 200] += 0.8 * np.hanning(200)
    return y.astype(np.float32), times


def phase_of(cols: np.ndarray) -> np.ndarray:
    """The beat columns ``(T, 3)`` -> the phase ``(T,)`` in [0, 1)."""
    return np.mod(np.arctan2(cols[:, 0] - 1.0, cols[:, 1] - 1.0) / (2 * np.pi), 1.0)


def circular(e: np.ndarray) -> np.ndarray:
    """Phase differences in cycles -> [-0.5, 0.5)."""
    return np.mod(e + 0.5, 1.0) - 0.5


def stream(y: np.ndarray, sizes) -> np.ndarray:
    """:class:`CompactStream` fed ``y`` in blocks of the given sizes (cycled), finished."""
    s = music_features.CompactStream(FPS)
    rows, i, k = [], 0, 0
    while i < len(y):
        n = int(sizes[k % len(sizes)])
        rows.append(s.push(y[i:i + n]))
        i, k = i + n, k + 1
    rows.append(s.finish())
    return np.concatenate(rows)


@pytest.fixture(scope="module")
def click120():
    y, times = clicks(12.0, 120.0)
    return y, times, np.asarray(music_features.CompactFeatures(y, FPS, beats="causal"))


@pytest.mark.parametrize("bpm", [120.0, 97.0])
def test_it_locks_onto_a_click_track_within_four_seconds(click120, bpm):
    if bpm == 120.0:
        y, times, x = click120
    else:
        y, times = clicks(12.0, bpm)
        x = np.asarray(music_features.CompactFeatures(y, FPS, beats="causal"))
    start = stft.frame_bounds(len(x), FPS)[:-1] / SR  # each frame's first sample
    true = np.mod((start - times[0]) * bpm / 60.0, 1.0)
    err = np.abs(circular(phase_of(x[:, BEAT]) - true))
    late = slice(int(4 * FPS), None)  # 8 beats at 120 bpm, 6 at 97 (locked by 2 and 3 s)
    # Within 0.1 of a beat from then on (about 30 ms late: each rise is stamped with the
    # leading edge of its STFT window, and a click rises over a few of them; librosa's
    # whole-song beats on these clicks are ~20 ms late too).
    assert err[late].max() < 0.1, err[late].max()
    assert err[late].mean() < 0.07
    np.testing.assert_allclose(x[late, 79], bpm / 60.0, rtol=0.01)
    np.testing.assert_allclose((x[:, 77] - 1) ** 2 + (x[:, 78] - 1) ** 2, 1.0, atol=1e-5)


def test_no_look_ahead_frame_t_hears_nothing_after_its_stft_window(click120):
    """Frame t's whole row (beats included) depends only on the samples before
    ``StreamFeatures.needs(t)``: its chunk and the STFT window's 61 ms past it."""
    y, _, x = click120
    t = 200
    cut = stft.StreamFeatures(FPS).needs(t)
    other = y.copy()
    rng = np.random.default_rng(1)
    other[cut:] = rng.standard_normal(len(y) - cut).astype(np.float32)  # noise after
    z = np.asarray(music_features.CompactFeatures(other, FPS, beats="causal"))
    np.testing.assert_array_equal(z[:t + 1], x[:t + 1])
    assert np.abs(z[t + 1, BEAT] - x[t + 1, BEAT]).max() > 0 or np.abs(
        z[t + 1] - x[t + 1]).max() > 0  # the next frame hears it
    assert np.abs(z[t + 30:, BEAT] - x[t + 30:, BEAT]).max() > 0.01  # and the beats move
    # Streamed, the frames come out before the samples after `cut` arrive.
    s = music_features.CompactStream(FPS)
    early = s.push(y[:cut])
    assert len(early) == t + 1
    np.testing.assert_array_equal(early[:, BEAT], x[:t + 1, BEAT])


@pytest.mark.parametrize("sizes", [[533], [4096], [1, 7, 160], "random"])
def test_streaming_equals_the_offline_form(click120, sizes):
    """Every column bit for bit, whatever the block sizes (so a live dance does not
    depend on them)."""
    y, _, x = click120
    if sizes == "random":
        sizes = list(np.random.default_rng(7).integers(1, 6000, 200))
    elif sizes == [1, 7, 160]:
        y = y[:SR * 2]  # tiny blocks: 2 s of it
        x = np.asarray(music_features.CompactFeatures(y, FPS, beats="causal"))
    got = stream(y, sizes)
    assert got.shape == x.shape
    np.testing.assert_array_equal(got, x)


def test_the_causal_columns_keep_the_songs_spectral_columns(click120):
    y, _, x = click120
    song = music_features.CompactFeatures(y, FPS)  # librosa's beats: training's form
    np.testing.assert_array_equal(np.asarray(song)[:, :77], x[:, :77])
    for a, b in [(0, 5), (300, 333), (511, 600)]:  # any slice is the whole array's rows
        np.testing.assert_array_equal(
            music_features.CompactFeatures(y, FPS, beats="causal")[a:b], x[a:b])


def test_silence_has_no_beat_and_music_after_it_is_followed():
    y, times = clicks(14.0, 120.0, first=6.0)
    y[:6 * SR] = 0.0
    x = np.asarray(music_features.CompactFeatures(y, FPS, beats="causal"))
    quiet = x[:int(5.9 * FPS), BEAT]
    np.testing.assert_array_equal(quiet, np.tile([1.0, 2.0, 0.0], (len(quiet), 1)))
    late = slice(int(10 * FPS), None)
    np.testing.assert_allclose(x[late, 79], 2.0, rtol=0.01)


def test_a_tempo_change_is_followed():
    a, _ = clicks(15.0, 120.0)
    b, _ = clicks(25.0, 90.0, first=0.1, seed=1)
    x = np.asarray(music_features.CompactFeatures(np.concatenate([a, b]), FPS,
                                                  beats="causal"))
    tempo = x[:, 79]
    np.testing.assert_allclose(tempo[int(10 * FPS):int(15 * FPS)], 2.0, rtol=0.01)
    np.testing.assert_allclose(tempo[int(32 * FPS):], 1.5, rtol=0.01)


def test_the_tracker_reset_and_bad_settings():
    tr = beat_tracker.BeatTracker(180.0)
    rng = np.random.default_rng(0)
    x, t = rng.random((50, 6)), np.arange(300).reshape(50, 6) / 180.0
    first = [tr.step(x[i], t[i], t[i, 0]) for i in range(50)]
    tr.reset()
    again = [tr.step(x[i], t[i], t[i, 0]) for i in range(50)]
    assert first == again and tr.tempo > 0
    with pytest.raises(ValueError, match="rate"):
        beat_tracker.BeatTracker(0.0)
    with pytest.raises(ValueError, match="min_bpm"):
        beat_tracker.BeatTracker(180.0, min_bpm=200.0, max_bpm=100.0)
    with pytest.raises(ValueError, match="too short"):
        beat_tracker.BeatTracker(180.0, window_s=0.5)
    with pytest.raises(ValueError, match="beats must be"):
        music_features.CompactFeatures(np.zeros(SR, np.float32), FPS, beats="future")
