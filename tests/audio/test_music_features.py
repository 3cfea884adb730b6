"""The compact music features (dancejax.audio.music_features) and a model that hears them."""

from __future__ import annotations

import json

import numpy as np
import pytest
import soundfile as sf

from dancejax.core import config
from dancejax.motion import bvh
from dancejax.audio import stft as stft_lib, music_features
from dancejax.nn import checkpoint
from dancejax.dancing import sampling
from dancejax.corpus import clips
from dancejax.audio import decode

SR = decode.SAMPLE_RATE
MEL, ONSET, CHROMA, BEAT = (slice(0, 64), 64, slice(65, 77), slice(77, 80))


def _clicks_and_tone(seconds: float, freq: float = 440.0, bpm: float = 120.0):
    t = np.arange(int(seconds * SR)) / SR
    y = 0.2 * np.sin(2 * np.pi * freq * t)
    period = int(SR * 60 / bpm)
    for start in range(period // 2, len(y) - 200, period):
        y[start:start + 200] += 0.8 * np.hanning(200)
    return y.astype(np.float32), period


@pytest.fixture(scope="module")
def song():
    y, period = _clicks_and_tone(40.0)
    return y, period, music_features.CompactFeatures(y, 30.0)


def test_shape_finite_nonnegative_and_any_slice_is_the_whole_arrays_rows(song):
    y, _, x = song
    whole = np.asarray(x)
    assert whole.shape == (stft_lib.num_frames(len(y), SR, 30.0), music_features.COMPACT_DIM)
    assert np.isfinite(whole).all() and whole.min() >= 0.0
    for a, b in [(0, 1), (100, 700), (511, 513), (1023, 1200), (5, len(whole))]:
        np.testing.assert_array_equal(x[a:b], whole[a:b])
    assert x[3:3].shape == (0, music_features.COMPACT_DIM)


def test_each_group_hears_what_it_names(song):
    y, period, x = song
    f = np.asarray(x)
    mel_hz = audio_mel_centres()
    assert abs(mel_hz[int(np.argmax(f[:, MEL].mean(0)))] - 440.0) < 60.0  # the tone's band
    assert int(np.argmax(f[:, CHROMA].mean(0))) == 9  # pitch class A (C = 0)
    click_frames = (np.arange(period // 2, len(y) - 200, period) * 30.0 / SR).astype(int)
    onset = f[:, ONSET]
    assert np.median(onset[click_frames[1:-1]]) > 5 * np.median(onset)
    s, c, tempo = f[:, 77] - 1.0, f[:, 78] - 1.0, f[:, 79]
    np.testing.assert_allclose(s ** 2 + c ** 2, 1.0, atol=1e-5)
    assert tempo.min() == tempo.max() and abs(tempo[0] - 2.0) < 0.1  # 120 bpm


def audio_mel_centres() -> np.ndarray:
    librosa = music_features.numba_cache.librosa()
    return librosa.mel_frequencies(n_mels=music_features.N_MELS + 2, fmax=SR / 2)[1:-1]


def test_feature_dim_and_unknown_kind():
    assert music_features.feature_dim("stft") == 6150
    assert music_features.feature_dim("compact") == 80
    with pytest.raises(ValueError, match="unknown audio features 'mel'"):
        music_features.feature_dim("mel")
    with pytest.raises(config.ConfigError, match="audio_features"):
        config.get_config("tiny", audio_features="mel")
    old = config.to_dict(config.get_config("default"))
    del old["audio_features"]  # a config saved before the key: the STFT it was trained on
    assert config.from_dict(old).audio_features == "stft"


def test_silent_song_gives_finite_features_and_warns(tmp_path):
    path = tmp_path / "silence.wav"
    sf.write(path, np.zeros(3 * SR, np.float32), SR)
    with pytest.warns(decode.SilentAudioWarning):
        f = music_features.features(path, kind="compact")
    assert f.shape[1] == 80 and np.isfinite(f).all()
    assert np.all(f[:, 79] == 0.0)  # no beats, no tempo


def test_the_cache_keeps_each_kind_apart(tmp_path):
    path = tmp_path / "song.wav"
    y, _ = _clicks_and_tone(6.0)
    sf.write(path, y, SR)
    stft = clips.song_features(path, 30.0, tmp_path / "cache")
    compact = clips.song_features(path, 30.0, tmp_path / "cache", "compact")
    assert stft.shape[1] == 6150 and compact.shape[1] == 80
    assert len(list((tmp_path / "cache").glob("features-*.npz"))) == 2
    again = clips.song_features(path, 30.0, tmp_path / "cache", "compact")
    np.testing.assert_array_equal(again, compact)
    np.testing.assert_array_equal(
        compact, music_features.features(path, kind="compact").astype(np.float16))


def test_a_compact_model_trains_samples_and_records_its_features(tiny_compact_run, tmp_path):
    run, corpus = tiny_compact_run.workdir, tiny_compact_run.corpus  # tiny, 2 epochs
    saved = json.loads((run / "config.json").read_text())
    assert saved["audio_features"] == "compact" and saved["audio_dim"] == 80
    loaded = checkpoint.Bundle.load(run)
    assert loaded.stats.audio_mean.shape == (80,)
    song = corpus / "salsa" / "music" / "song0.wav"
    (out,) = sampling.sample(run, [song], [tmp_path / "d.bvh"], log=lambda s: None)
    motion = bvh.read(out)
    assert motion.values.shape[0] == int(sf.info(song).duration * 30)
    assert np.isfinite(motion.values).all()
