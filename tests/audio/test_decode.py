"""Memory flat in a song's length: decoding in blocks, features computed a chunk at a time,
the recognizer heard piece by piece and the BVH written as it is formatted; each gives
what the whole-at-once computation gave."""

from __future__ import annotations

import gzip

import jax
import numpy as np
import pytest
import soundfile as sf
from conftest import in_test_precision, make_bvh_text, make_song
from shared import export_random_model, tiny_skeleton

from dancejax.motion import bvh
from dancejax.audio import decode, stft, numba_cache, recognizer
from dancejax.nn import checkpoint
from dancejax.dancing import generate


def _stereo_song(path, seconds=4.0, sr=44100, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * sr)) / sr
    y = np.stack([0.3 * np.sin(2 * np.pi * 220 * t), 0.2 * np.sin(2 * np.pi * 331 * t)], 1)
    y += 0.05 * rng.standard_normal(y.shape)
    sf.write(path, y.astype(np.float32), sr,
             subtype="PCM_16" if str(path).endswith(".wav") else None)
    return path


@pytest.mark.parametrize("block", [1000, 4096, 1 << 18])
def test_block_decoding_equals_decoding_whole(tmp_path, monkeypatch, block):
    """soundfile's blocks, downmixed and resampled as a stream, are the samples of the
    one-shot decode + resample, whatever the block size (44.1 kHz stereo wav and ogg)."""
    monkeypatch.setattr(decode, "_DECODE_BLOCK", block)
    for name in ("s.wav", "s.ogg"):
        path = _stereo_song(tmp_path / name)
        y, sr = decode._decode(str(path))
        whole = decode.resample(y, sr, decode.SAMPLE_RATE)
        np.testing.assert_array_equal(decode.load(path), whole)


def test_block_decoding_at_the_native_rate(tmp_path, monkeypatch):
    monkeypatch.setattr(decode, "_DECODE_BLOCK", 777)
    path = tmp_path / "16k.wav"
    make_song(path, 2.0, seed=1, sr=decode.SAMPLE_RATE)
    y, _ = decode._decode(str(path))
    np.testing.assert_array_equal(decode.load(path), y)


def test_feature_slices_equal_the_whole_array(tmp_path):
    path = _stereo_song(tmp_path / "f.wav", seconds=3.0)
    whole = stft.features(path)
    x = stft.feature_stream(path)
    assert x.shape == whole.shape and x.ndim == 2 and len(x) == len(whole)
    for lo, hi in [(0, 7), (7, 60), (60, len(whole)), (len(whole) - 1, len(whole) + 5)]:
        np.testing.assert_array_equal(x[lo:hi], whole[lo:hi])
    np.testing.assert_array_equal(np.asarray(x), whole)
    half = stft.feature_stream(path, dtype=np.float16)
    np.testing.assert_array_equal(half[10:40], whole[10:40].astype(np.float16))
    with pytest.raises(TypeError, match="slice"):
        x[3]
    with pytest.raises(ValueError, match="contiguous"):
        x[::2]


def test_generation_from_streamed_features_equals_from_the_array(tmp_path):
    skel, root_pos, pose = tiny_skeleton()
    loaded = checkpoint.Bundle.load(export_random_model(tmp_path / "m", skel, pose, root_pos))
    path = _stereo_song(tmp_path / "g.wav", seconds=3.0)
    stream = stft.feature_stream(path, loaded.fps, np.float16)
    g = in_test_precision(loaded.graphdef, loaded.params)
    got = generate.generate_dances(loaded, [stream], chunk_size=32, graphdef=g)[0]
    want = generate.generate_dances(loaded, [np.asarray(stream)], chunk_size=32,
                                    graphdef=g)[0]
    np.testing.assert_array_equal(got.poses, want.poses)


def test_one_stft_feeds_every_recognizer_feature():
    """The recognizer's single STFT gives librosa's own per-feature results exactly."""
    librosa = numba_cache.librosa()

    rng = np.random.default_rng(0)
    sr = decode.SAMPLE_RATE
    t = np.arange(12 * sr) / sr
    y = (0.3 * np.sin(2 * np.pi * 440 * t) + 0.05 * rng.standard_normal(len(t))
         ).astype(np.float32)
    f = recognizer.frame_features(y, sr)
    hop = recognizer.HOP
    n = f["mfcc"].shape[1]
    np.testing.assert_array_equal(f["mfcc"], librosa.feature.mfcc(
        y=y, sr=sr, n_mfcc=20, hop_length=hop)[:, :n])
    np.testing.assert_array_equal(f["chroma"], librosa.feature.chroma_stft(
        y=y, sr=sr, hop_length=hop)[:, :n])
    np.testing.assert_array_equal(f["contrast"], librosa.feature.spectral_contrast(
        y=y, sr=sr, hop_length=hop)[:, :n])
    np.testing.assert_array_equal(f["onset"], librosa.onset.onset_strength(
        y=y, sr=sr, hop_length=hop)[None, :n])


def test_a_long_song_is_heard_piece_by_piece_with_the_whole_songs_windows():
    """Pieces give the same windows (count and place) as the whole song; on music whose
    level does not change (nothing for a piece's own scaling to differ on) the same rows
    to float rounding; a song up to ``whole_s`` is analysed whole."""
    rng = np.random.default_rng(1)
    sr = decode.SAMPLE_RATE
    t = np.arange(100 * sr) / sr
    y = 0.2 * np.sin(2 * np.pi * 440 * t) + 0.05 * rng.standard_normal(len(t))
    for start in range(0, len(y), sr // 2):
        y[start:start + 400] += 0.5 * np.hanning(400)
    y = y.astype(np.float32)
    whole = recognizer.window_features(y)
    pieces = recognizer.window_features(y, whole_s=0.0, segment_s=20.0)
    assert pieces.shape == whole.shape == (19, recognizer.FEATURE_DIM)
    np.testing.assert_allclose(pieces, whole, rtol=2e-3, atol=2e-3)
    np.testing.assert_array_equal(recognizer.window_features(y, whole_s=100.0), whole)


@pytest.mark.parametrize("rows_per_block", [1, 3, 2048])
def test_bvh_written_in_blocks_is_the_formatted_text(tmp_path, monkeypatch, rows_per_block):
    monkeypatch.setattr(bvh, "_ROWS_PER_BLOCK", rows_per_block)
    motion = bvh.parse(make_bvh_text(11, seed=4))
    text = bvh.format(motion)
    monkeypatch.setattr(bvh, "_ROWS_PER_BLOCK", 2048)
    assert text == bvh.format(motion)  # the block size never shows in the text
    monkeypatch.setattr(bvh, "_ROWS_PER_BLOCK", rows_per_block)
    plain = bvh.write(motion, tmp_path / "a.bvh")
    packed = bvh.write(motion, tmp_path / "a.bvh.gz")
    assert plain.read_text() == text
    assert gzip.decompress(packed.read_bytes()).decode() == text
    np.testing.assert_array_equal(bvh.read(packed).values, motion.values)


def test_a_failing_block_writer_leaves_no_file(tmp_path, monkeypatch):
    motion = bvh.parse(make_bvh_text(9, seed=5))

    def broken(values, precision):
        yield "0 0\n"
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(bvh, "_frame_lines", broken)
    with pytest.raises(RuntimeError, match="disk on fire"):
        bvh.write(motion, tmp_path / "x.bvh")
    assert list(tmp_path.iterdir()) == []


def test_jax_is_not_needed_for_the_stream():
    """A SongFeatures is plain NumPy (decoding and the STFT happen outside JAX)."""
    x = stft.SongFeatures(np.zeros(decode.SAMPLE_RATE, np.float32), 30.0)
    assert isinstance(x[0:2], np.ndarray) and not isinstance(x[0:2], jax.Array)
