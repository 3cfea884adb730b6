"""Tests for dancejax.audio: frame rule, feature layout, decoding, errors, extras."""

from __future__ import annotations

import math
import shutil
import time
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf
from hypothesis import given, settings
from hypothesis import strategies as st

from dancejax.audio import decode, rhythm, stft, numba_cache
from dancejax.audio.decode import AudioError

SR = decode.SAMPLE_RATE
DATA = Path(__file__).resolve().parents[2] / "data"  # the bundled corpus
FORMATS = {"wav": ("WAV", "PCM_16"), "flac": ("FLAC", "PCM_16"), "ogg": ("OGG", "VORBIS")}


def write(path: Path, data: np.ndarray, sr: int, fmt: str | None = None) -> Path:
    """Write ``(N,)`` or ``(N, C)`` in blocks (one long OGG write crashed libsndfile here)."""
    data = np.asarray(data, dtype=np.float32)
    data2 = data[:, None] if data.ndim == 1 else data
    fmt = fmt or path.suffix.lstrip(".")
    format_, subtype = FORMATS.get(fmt, ("MP3", "MPEG_LAYER_III"))
    with sf.SoundFile(path, "w", sr, data2.shape[1], subtype=subtype, format=format_) as f:
        for i in range(0, len(data2), 8192):
            f.write(data2[i : i + 8192])
    return path


def tone(freq: float, seconds: float, sr: int, amp: float = 0.5) -> np.ndarray:
    n = round(seconds * sr)
    return (amp * np.sin(2 * np.pi * freq * np.arange(n) / sr)).astype(np.float32)


def expected_frames(seconds: str, fps: float) -> int:
    return math.floor(Fraction(seconds) * Fraction(fps))


# --------------------------------------------------------------------------------------
# The frame rule
# --------------------------------------------------------------------------------------


def test_constants():
    assert (decode.SAMPLE_RATE, stft.N_FFT, stft.STFT_PER_FRAME) == (16000, 2048, 6)
    assert (stft.N_BINS, stft.FEATURE_DIM) == (1025, 6150)


@settings(deadline=None, max_examples=200)
@given(
    n=st.integers(0, 10**8),
    sr=st.sampled_from([8000, 16000, 22050, 44100, 48000]),
    fps=st.sampled_from([24.0, 25.0, 29.97, 30.0, 60.0, 120.0]),
)
def test_num_frames_is_exact_floor(n, sr, fps):
    assert stft.num_frames(n, sr, fps) == math.floor(Fraction(n) * Fraction(fps) / sr)


@settings(deadline=None, max_examples=100)
@given(n=st.integers(0, 20000), fps=st.sampled_from([24, 25, 30, 60]))
def test_frame_bounds_are_exact_rounded_positions(n, fps):
    s = stft.frame_bounds(n, fps)
    t = np.arange(n + 1, dtype=np.int64)
    assert s.shape == (n + 1,) and s.dtype == np.int64
    np.testing.assert_array_equal(s, (2 * t * SR + fps) // (2 * fps))  # round half up
    if n:
        assert set(np.diff(s)) <= {SR // fps, -(-SR // fps)}


def test_ten_minutes_do_not_drift():
    n = 600 * SR
    assert stft.num_frames(n, SR, 30.0) == 18000
    s = stft.frame_bounds(18000, 30.0)
    assert s[0] == 0 and s[-1] == n
    # Exact positions even for a non-integer fps, where an accumulated hop would drift.
    fps = 29.97
    frames = stft.num_frames(n, SR, fps)
    s = stft.frame_bounds(frames, fps)
    exact = np.array([Fraction(int(t) * SR) / Fraction(fps) for t in range(0, frames + 1, 997)])
    err = np.abs(s[::997] - exact.astype(np.float64))
    assert err.max() <= 0.5 and s[-1] <= n
    centres = stft.stft_centres(s)
    assert np.all(np.diff(centres.reshape(-1)) > 0)
    assert np.all(centres >= s[:-1, None]) and np.all(centres < s[1:, None])


# --------------------------------------------------------------------------------------
# Shape, frame count, layout
# --------------------------------------------------------------------------------------

CASES = [  # (format, sample rate, channels, seconds as an exact decimal)
    ("wav", 44100, 2, "1.34"),
    ("wav", 22050, 1, "0.98"),
    ("wav", 16000, 2, "2.02"),
    ("wav", 8000, 1, "0.5"),
    ("flac", 44100, 1, "1.1"),
    ("flac", 8000, 2, "1.58"),
    ("ogg", 44100, 2, "2.5"),
    ("ogg", 22050, 1, "1.02"),
    ("ogg", 16000, 1, "0.74"),
]


@pytest.mark.parametrize("fmt,sr,channels,seconds", CASES)
def test_shape_and_frame_count(tmp_path, fmt, sr, channels, seconds):
    n = int(Fraction(seconds) * sr)
    rng = np.random.default_rng(0)
    data = 0.1 * rng.standard_normal((n, channels)).astype(np.float32)
    path = write(tmp_path / f"x.{fmt}", data, sr)
    y = decode.load(path)
    assert y.shape == (int(Fraction(seconds) * SR),) and y.dtype == np.float32
    assert decode.duration(path) == pytest.approx(float(Fraction(seconds)), abs=1e-9)
    for fps in (30.0, 25.0, 24.0, 60.0):
        x = stft.features(path, fps=fps)
        assert x.shape == (expected_frames(seconds, fps), stft.FEATURE_DIM)
        assert x.dtype == np.float32 and np.isfinite(x).all() and x.max() > 0


def test_stereo_is_averaged(tmp_path):
    x = tone(1000, 1.0, 44100)
    left_only = stft.features(write(tmp_path / "l.wav", np.stack([x, 0 * x], 1), 44100))
    mono = stft.features(write(tmp_path / "m.wav", x, 44100))
    np.testing.assert_allclose(left_only, 0.5 * mono, atol=0.05)
    with pytest.warns(decode.SilentAudioWarning):  # the two channels cancel out
        cancel = stft.features(write(tmp_path / "c.flac", np.stack([x, -x], 1), 44100))
    assert np.abs(cancel).max() < 1e-3 * np.abs(mono).max()


@pytest.mark.parametrize("freq,bin_", [(1000, 128), (500, 64), (3000, 384), (7812.5, 1000)])
def test_pure_tone_lands_in_its_bin(freq, bin_):
    x = stft.features_from_samples(tone(freq, 1.0, SR, amp=0.5), SR, 30.0)
    spec = x.reshape(-1, stft.STFT_PER_FRAME, stft.N_BINS)[3:-3]  # away from the edges
    assert np.all(spec.argmax(axis=-1) == bin_)
    # Hann window sums to 1024: a centred sine of amplitude A peaks at 512 * A.
    np.testing.assert_allclose(spec[..., bin_], 256.0, rtol=1e-3)


def test_tone_file_resampled_from_44k(tmp_path):
    path = write(tmp_path / "t.ogg", tone(1000, 2.0, 44100), 44100)
    spec = stft.features(path).reshape(-1, stft.STFT_PER_FRAME, stft.N_BINS)[3:-3]
    assert np.all(spec.argmax(axis=-1) == 128)


def test_layout_matches_a_direct_stft():
    rng = np.random.default_rng(1)
    y = rng.standard_normal(int(2.3 * SR)).astype(np.float32)
    fps = 24.0
    x = stft.features_from_samples(y, SR, fps)
    window = 0.5 - 0.5 * np.cos(2 * np.pi * np.arange(2048) / 2048)
    padded = np.concatenate([np.zeros(5000), y, np.zeros(5000)])
    for t in (0, 1, 17, len(x) - 1):
        s0, s1 = Fraction(t * SR) / Fraction(fps), Fraction((t + 1) * SR) / Fraction(fps)
        s0, s1 = math.floor(s0 + Fraction(1, 2)), math.floor(s1 + Fraction(1, 2))
        for k in range(6):
            c = math.floor(s0 + Fraction(2 * k + 1, 12) * (s1 - s0) + Fraction(1, 2))
            frame = padded[5000 + c - 1024 : 5000 + c + 1024] * window
            want = np.abs(np.fft.rfft(frame))
            got = x[t].reshape(6, 1025)[k]  # frame-major layout
            np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-3)


def test_blocks_do_not_change_the_result(monkeypatch):
    y = np.random.default_rng(2).standard_normal(3 * SR).astype(np.float32)
    whole = stft.features_from_samples(y, SR, 30.0)
    monkeypatch.setattr(stft, "_BLOCK_FRAMES", 7)
    np.testing.assert_array_equal(stft.features_from_samples(y, SR, 30.0), whole)


@pytest.mark.parametrize(
    "seconds,fps,t,k",
    [(2.0, 30.0, 0, 0), (2.0, 30.0, 31, 2), (3.0, 24.0, 71, 5), (120.0, 29.97, 3590, 3)],
)
def test_click_lands_in_its_frame(seconds, fps, t, k):
    """A click at the centre of STFT frame (t, k) gives exactly the window's peak there."""
    s = stft.frame_bounds(t + 1, fps)
    p = math.floor(s[t] + Fraction(2 * k + 1, 12) * int(s[t + 1] - s[t]) + Fraction(1, 2))
    y = np.zeros(round(seconds * SR), np.float32)
    y[p] = 1.0
    x = stft.features_from_samples(y, SR, fps).reshape(-1, 6, 1025)
    assert len(x) == stft.num_frames(len(y), SR, fps)
    energy = x.sum(axis=-1)
    assert np.unravel_index(energy.argmax(), energy.shape) == (t, k)
    np.testing.assert_allclose(x[t, k], 1.0, atol=1e-6)  # an impulse has a flat spectrum


def test_click_at_a_known_time(tmp_path):
    y = np.zeros(3 * SR, np.float32)
    y[round(1.2345 * SR)] = 1.0
    x = stft.features(write(tmp_path / "click.wav", y, SR), fps=30.0)
    assert x.reshape(len(x), -1).sum(axis=1).argmax() == 37  # 1.2345 s * 30 = 37.035


def test_silence_gives_finite_zeros(tmp_path):
    path = write(tmp_path / "silence.ogg", np.zeros(2 * 44100), 44100)
    with pytest.warns(decode.SilentAudioWarning, match=r"silence\.ogg: audio is silent"):
        x = stft.features(path)
    assert x.shape == (60, 6150) and np.isfinite(x).all() and np.abs(x).max() < 1e-6
    y = decode.load(path)
    assert np.all(rhythm.onset_strength(y) == 0)
    np.testing.assert_array_equal(rhythm.beat_phase(y), np.zeros(60, np.float32))


# --------------------------------------------------------------------------------------
# Errors
# --------------------------------------------------------------------------------------


def _bad_files(tmp: Path) -> dict[str, Path]:
    (tmp / "adir.wav").mkdir()
    (tmp / "empty.wav").write_bytes(b"")
    (tmp / "notes.mp3").write_text("this is not an mp3\n" * 50)
    (tmp / "noise.ogg").write_bytes(np.random.default_rng(3).bytes(4096))
    (tmp / "noise.mp3").write_bytes(np.random.default_rng(4).bytes(4096))
    good = write(tmp / "good.wav", tone(440, 0.5, 16000), 16000).read_bytes()
    (tmp / "cut.wav").write_bytes(good[:30])  # inside the header
    (tmp / "fake.m4a").write_bytes(b"\x00\x00\x00\x18ftypM4A " + bytes(200))
    write(tmp / "zero.wav", np.zeros(0), 16000)
    return {p.name: p for p in tmp.iterdir() if p.name != "good.wav"} | {
        "missing.flac": tmp / "missing.flac"
    }


def test_every_bad_file_raises_audio_error_naming_it(tmp_path):
    for name, path in _bad_files(tmp_path).items():
        for fn in (decode.load, stft.features, decode.duration):
            with pytest.raises(AudioError) as info:
                fn(path)
            msg = str(info.value)
            assert name in msg and "\n" not in msg, (fn.__name__, msg)
    assert isinstance(AudioError("x"), ValueError)


def test_error_messages_say_why(tmp_path):
    bad = _bad_files(tmp_path)
    causes = {
        "missing.flac": "no such file",
        "adir.wav": "directory",
        "empty.wav": "empty",
        "notes.mp3": "is a text file, not audio",
        "noise.ogg": "cannot decode",
        "zero.wav": "audio is empty",
    }
    for name, cause in causes.items():
        with pytest.raises(AudioError, match=cause):
            stft.features(bad[name])
    if decode.shutil.which("ffmpeg") is None:
        with pytest.raises(AudioError, match="needs ffmpeg.*convert it to wav"):
            stft.features(bad["fake.m4a"])


def test_truncated_data_never_raises_another_type(tmp_path):
    good = write(tmp_path / "good.wav", tone(440, 1.0, 16000), 16000).read_bytes()
    for cut in (44, 45, 100, len(good) // 2):
        path = tmp_path / f"cut{cut}.wav"
        path.write_bytes(good[:cut])
        try:
            x = stft.features(path)
        except AudioError as exc:
            assert path.name in str(exc)
        else:
            assert x.shape[1] == stft.FEATURE_DIM and np.isfinite(x).all()


def test_shorter_than_one_frame(tmp_path):
    path = write(tmp_path / "ten.wav", np.full(10, 0.1), 16000)
    assert decode.load(path).shape == (10,)  # loading is fine; there is no frame to make
    with pytest.raises(AudioError, match=r"ten\.wav: audio is too short"):
        stft.features(path)
    with pytest.raises(AudioError, match="too short"):
        stft.features_from_samples(np.zeros(533), SR, 30.0)
    assert stft.features_from_samples(np.zeros(534), SR, 30.0).shape == (1, 6150)


def test_in_memory_errors():
    with pytest.raises(AudioError, match="empty"):
        stft.features_from_samples(np.zeros(0), SR)
    with pytest.raises(AudioError, match="NaN"):
        stft.features_from_samples(np.full(SR, np.nan), SR)
    with pytest.raises(ValueError, match="channels-last"):
        stft.features_from_samples(np.zeros((2, SR)), SR)
    with pytest.raises(ValueError, match="fps"):
        stft.features_from_samples(np.zeros(SR), SR, fps=0.0)
    with pytest.raises(ValueError, match="sr"):
        stft.features_from_samples(np.zeros(SR), -1)


# --------------------------------------------------------------------------------------
# mp3, extras, a real song
# --------------------------------------------------------------------------------------


@pytest.mark.skipif("MP3" not in sf.available_formats(), reason="libsndfile here cannot write mp3")
def test_mp3_round_trip(tmp_path):
    path = write(tmp_path / "t.mp3", tone(1000, 2.0, 44100), 44100, fmt="mp3")
    x = stft.features(path)
    assert abs(len(x) - 60) <= 2  # the encoder may add a few ms of padding
    spec = x.reshape(-1, 6, 1025)[5:-5]
    assert np.all(spec.argmax(axis=-1) == 128)


def test_onset_and_beat_extras():
    sr, seconds, fps = 22050, 8.0, 30.0
    y = np.zeros(int(seconds * sr), np.float32)
    clicks = np.arange(0.25, seconds, 0.5)  # 120 BPM
    for c in clicks:
        i = round(c * sr)
        y[i : i + 200] = np.hanning(200) * np.sin(np.arange(200) * 1.3)
    n_frames = stft.num_frames(-(-len(y) * SR // sr), SR, fps)  # samples once at 16 kHz
    onset = rhythm.onset_strength(y, fps, sr=sr)
    assert onset.shape == (n_frames,) == (240,) and onset.dtype == np.float32
    assert np.all(onset >= 0)
    at_click = np.floor(clicks * fps).astype(int)
    near = np.zeros(n_frames, bool)
    for d in (-1, 0, 1, 2):
        near[np.clip(at_click + d, 0, n_frames - 1)] = True
    assert onset[near].max() > 0 and onset[~near].max() < 0.2 * onset[near].max()
    beats = rhythm.beat_times(y, sr=sr)
    assert len(beats) >= 8
    np.testing.assert_allclose(np.median(np.diff(beats)), 0.5, atol=0.03)
    phase = rhythm.beat_phase(y, fps, sr=sr)
    assert phase.shape == (240,) and phase.dtype == np.float32
    assert np.all((phase >= 0) & (phase < 1))


def test_real_song():
    path = DATA / "salsa" / "music" / "kmacleod_Mariachi_Snooze.ogg"
    if not path.exists():
        pytest.skip(f"real music not found at {path}")
    seconds = decode.duration(path)
    assert 40.5 < seconds < 41.0
    start = time.perf_counter()
    x = stft.features(path)
    took = time.perf_counter() - start
    print(f"\nfeatures({path.name}, {seconds:.2f} s) took {took:.2f} s -> {x.shape}")
    assert x.shape == (math.floor(seconds * 30), 6150)
    assert np.isfinite(x).all() and x.max() > 0


@pytest.mark.skipif(shutil.which("ffmpeg") is None,
                    reason="ffmpeg is not installed: no m4a to decode")
def test_m4a_decodes_through_audioread_as_librosa_would(tmp_path):
    """A file libsndfile cannot read (m4a) goes through audioread directly, with
    librosa.load's own scaling: the same samples, and no librosa import needed."""
    import subprocess

    wav = write(tmp_path / "tone.wav", tone(440, 1.0, 22050), 22050)
    m4a = tmp_path / "tone.m4a"
    subprocess.run(["ffmpeg", "-loglevel", "error", "-i", str(wav), "-c:a", "aac", str(m4a)],
                   check=True)
    y, sr = decode._decode(str(m4a))
    want, want_sr = numba_cache.librosa().load(str(m4a), sr=None, mono=True)
    assert sr == want_sr and y.dtype == np.float32
    np.testing.assert_allclose(y, want, atol=1e-6)
