"""The live Dancer (dancejax.dancing.dancer): streaming equals offline, the causal smoothing,
genre changes, compile-once, reset/flush, bad input and a 10-minute stream's memory."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import numpy as np
import pytest
import scipy.signal
import soundfile as sf
from conftest import AGREEMENT, in_test_precision, precision_under_test

from dancejax.motion import skeleton
from dancejax.audio import decode, stft, music_features
from dancejax.nn import checkpoint, cell
from dancejax.dancing import dancer, generate, post
from dancejax.core.config import get_config

REPO = Path(__file__).resolve().parents[2]
MODEL = REPO / "dancejax" / "models" / "default"
SONG = REPO / "examples" / "samba_isobel_30s.ogg"


@pytest.fixture(scope="module")
def bundle():
    return checkpoint.Bundle.load(MODEL)


@pytest.fixture(scope="module")
def clip(tmp_path_factory) -> Path:
    """3 s of the bundled song as a 22.05-kHz stereo wav (a resampled, downmixed input)."""
    y, sr = sf.read(SONG, dtype="float32", always_2d=True)
    path = tmp_path_factory.mktemp("clip") / "clip.wav"
    piece = y[sr * 5:sr * 8]
    out = scipy.signal.resample_poly(piece, 1, 2, axis=0).astype(np.float32)
    sf.write(path, out, sr // 2, subtype="FLOAT")
    return path


PRECISION = precision_under_test()  # both sides of every streaming = offline test
TOL = AGREEMENT[PRECISION]


def offline(bundle, path: Path, genre: str = "salsa", seed: int = 0, **kwargs) -> np.ndarray:
    """sample.py's poses of the whole file, hemisphere-continuous, in PRECISION."""
    kind = bundle.config.audio_features  # a compact model hears the causal beats live
    extra = {"beats": "causal"} if kind == "compact" else {}
    feats = music_features.feature_stream(path, bundle.fps, np.float16, kind, **extra)
    (dance,) = generate.generate_dances(bundle, [feats], seed=seed,
                                          genre_ids=[generate.genre_id(bundle, genre)],
                                          graphdef=in_test_precision(bundle.graphdef,
                                                                     bundle.params), **kwargs)
    return skeleton.make_continuous(dance.poses)


def stream(d: dancer.Dancer, y: np.ndarray, sr: int, sizes) -> dancer.Frames:
    """Feed ``y`` in blocks of the given sizes (cycled), then flush; all frames joined."""
    out, i, k = [], 0, 0
    while i < len(y):
        n = sizes[k % len(sizes)]
        out.append(d.feed(y[i:i + n], sr))
        i, k = i + n, k + 1
    out.append(d.flush())
    return dancer.Frames(*(np.concatenate([getattr(f, name) for f in out])
                           for name in dancer.Frames._fields))


@pytest.fixture(scope="module")
def live(bundle):
    return dancer.Dancer(bundle, genre="salsa", precision=PRECISION)


@pytest.mark.parametrize("sizes", [[1], [533], [4096], "random"])
def test_streaming_equals_offline(bundle, clip, live, sizes):
    y, sr = sf.read(clip, dtype="float32", always_2d=True)
    if sizes == "random":
        sizes = list(np.random.default_rng(7).integers(1, 6000, 200))
    frames = stream(live, y, sr, sizes)
    want = offline(bundle, clip)
    assert frames.raw.shape == want.shape == (90, 43, 4)
    assert np.abs(frames.raw - want).max() <= TOL
    np.testing.assert_allclose(np.linalg.norm(frames.raw, axis=-1), 1.0, atol=1e-6)
    np.testing.assert_array_equal(frames.index, np.arange(90))
    assert live.frames == 0  # flush reset it: the next song starts afresh


def test_a_16khz_mono_song_needs_no_resampler(bundle, tmp_path, live):
    y = decode.load(SONG)[16000 * 10:16000 * 12]
    path = tmp_path / "mono16k.wav"
    sf.write(path, y, 16000, subtype="FLOAT")
    frames = stream(live, y, 16000, [700])
    assert np.abs(frames.raw - offline(bundle, path)).max() <= TOL


def test_the_smoothing_is_the_causal_filter_and_the_values_are_its_euler_angles(
        bundle, clip, live):
    y, sr = sf.read(clip, dtype="float32", always_2d=True)
    frames = stream(live, y, sr, [4096])
    sos = scipy.signal.butter(post.DEFAULT_FILTER_ORDER, post.DEFAULT_CUTOFF_HZ,
                              fs=bundle.fps, output="sos")
    flat = frames.raw.reshape(len(frames.index), -1).astype(np.float64)
    zi = scipy.signal.sosfilt_zi(sos)[:, :, None] * flat[0][None, None, :]
    want = scipy.signal.sosfilt(sos, flat, axis=0, zi=zi)[0].reshape(frames.raw.shape)
    want /= np.linalg.norm(want, axis=-1, keepdims=True)
    assert np.abs(frames.quats - want).max() < 1e-5
    # The values are the channel rows of those rotations, continuous in time.
    root = np.repeat(np.asarray(bundle.stats.root_mean, np.float32)[None], len(frames.index),
                     0)
    motion = skeleton.pose_to_motion(bundle.skeleton, root, frames.quats, 1 / bundle.fps)
    rows = post.continuous_euler(bundle.skeleton, motion.values)
    assert np.abs(frames.values - rows).max() < 1e-3
    # And the filter is causal: the first frames do not depend on what comes later.
    early = stream(live, y[:len(y) // 2], sr, [4096])
    n = len(early.index) - 3  # the last frames of the cut song hear its zeros
    np.testing.assert_allclose(early.quats[:n], frames.quats[:n], atol=1e-6)


def test_a_constant_pose_passes_the_filter_unchanged(bundle):
    d = dancer.Dancer(bundle, genre="salsa")
    q = np.asarray(bundle.stats.seed_poses[0], np.float32)
    state = d._smoothing
    step = jax.jit(dancer.smooth_frame, static_argnums=0)
    for _ in range(5):
        smooth, _, state = step(d._layout, d._sos, d._zi, d._template, q, state)
    np.testing.assert_allclose(np.asarray(smooth), q / np.linalg.norm(q, axis=-1,
                                                                       keepdims=True),
                               atol=1e-5)


def test_a_genre_change_blends_over_the_ramp_and_compiles_nothing(bundle, clip):
    y, sr = sf.read(clip, dtype="float32", always_2d=True)
    d = dancer.Dancer(bundle, genre="salsa")
    half = len(y) // 2
    first = d.feed(y[:half], sr)
    assert d.genre == "salsa"
    d.genre = "indian"
    weights = []
    for i in range(half, len(y), 735):  # a frame's worth of samples per block
        d.feed(y[i:i + 735], sr)
        weights.append(d._current.copy())
    w = np.asarray(weights)  # (n, 2): indian, salsa
    assert np.all(np.diff(w[:, 0]) >= 0) and w[0, 0] < 0.1
    assert np.all(np.abs(w.sum(-1) - 1) < 1e-6)
    assert len(first.index) > 0 and d._run._cache_size() == 1  # one program for every block
    # genre_ramp=0 jumps; the dance after the change is another dance.
    jump = dancer.Dancer(bundle, genre="salsa", genre_ramp=0)
    jump.feed(y[:half], sr)
    jump.genre = "indian"
    jump.feed(y[half:half + 735], sr)
    assert jump._current[0] == 1.0
    with pytest.raises(dancer.DancerError, match="unknown genre 'tango'"):
        d.genre = "tango"


def test_reset_and_a_second_song_give_the_first_songs_dance(bundle, clip):
    y, sr = sf.read(clip, dtype="float32", always_2d=True)
    d = dancer.Dancer(bundle, genre="salsa", seed=3, precision=PRECISION)
    one = stream(d, y, sr, [2048])
    two = stream(d, y, sr, [999])
    np.testing.assert_allclose(one.quats, two.quats, atol=1e-6)
    d.feed(y[:30000], sr)
    d.reset()
    three = stream(d, y, sr, [4096])
    np.testing.assert_allclose(one.quats, three.quats, atol=1e-6)
    assert np.abs(one.raw - offline(bundle, clip, seed=3)).max() <= TOL  # sample.py --seed 3


def test_lookahead_is_the_features_wait(bundle, live):
    y = decode.load(SONG)[:16000 * 2]
    frames = stream(live, y, 16000, [160])  # 10-ms blocks at 16 kHz: no resampler
    ahead = frames.lookahead[:-5]
    # A frame needs its 33-ms chunk and ~61 ms past it: 94 ms, plus up to one block.
    assert 0.090 < ahead.min() and ahead.max() < 0.094 + 0.011


def test_bad_blocks_and_settings(bundle):
    d = dancer.Dancer(bundle, genre="salsa")
    d.feed(np.zeros(100, np.float32), 44100)
    with pytest.raises(dancer.DancerError, match="fed at 44100 Hz"):
        d.feed(np.zeros(100, np.float32), 48000)
    with pytest.raises(dancer.DancerError, match="NaN"):
        d.feed(np.full(10, np.nan, np.float32), 44100)
    with pytest.raises(dancer.DancerError, match="shape"):
        d.feed(np.zeros((2, 2, 2), np.float32), 44100)
    for kwargs, match in (({"seed": -1}, "seed"), ({"temperature": -1.0}, "temperature"),
                          ({"genre": "tango"}, "tango"), ({"cutoff": 20.0}, "cutoff"),
                          ({"genre_ramp": float("nan")}, "genre_ramp")):
        with pytest.raises(dancer.DancerError, match=match):
            dancer.Dancer(bundle, **kwargs)


def test_a_sampling_model_streams_the_draws_it_makes_offline(bundle, clip):
    # the bundled model's hearing (its stats and features), a sampling head of its own
    cfg = get_config("tiny", num_joints=43, audio_dim=bundle.config.audio_dim,
                     audio_features=bundle.config.audio_features, head="mixture",
                     loss="nll", genre_embedding=4, num_genres=2)
    _, params = cell.init(cfg, jax.random.key(1))
    mix = bundle.replace(config=cfg, params=params, recognizer=None)
    y, sr = sf.read(clip, dtype="float32", always_2d=True)
    for seed, temperature in ((5, 1.0), (5, 0.0)):
        d = dancer.Dancer(mix, genre="salsa", seed=seed, temperature=temperature,
                          precision=PRECISION)
        frames = stream(d, y, sr, [3000])
        want = offline(mix, clip, seed=seed, temperature=temperature)
        assert np.abs(frames.raw - want).max() <= TOL
    assert np.abs(frames.raw[1:] - frames.raw[:-1]).max() > 0  # it moves


@pytest.fixture(scope="module")
def compact(tiny_compact_run):
    return checkpoint.Bundle.load(tiny_compact_run.workdir)


@pytest.mark.parametrize("sizes", [[4096], "random"])
def test_a_compact_model_streams_its_causal_offline_form(compact, tiny_compact_run, sizes):
    """A model on compact features dances live on the causal beats: its poses equal
    ``generate_dances`` of the song's compact features with ``beats="causal"`` (in f32:
    this machine's native bf16 products depend on their shapes, issue 35)."""
    song = tiny_compact_run.corpus / "salsa" / "music" / "song1.wav"  # 5 s, 150 bpm
    y, sr = sf.read(song, dtype="float32")
    if sizes == "random":
        sizes = list(np.random.default_rng(3).integers(1, 6000, 200))
    d = dancer.Dancer(compact, genre="salsa", precision="f32")
    frames = stream(d, y, sr, sizes)
    feats = music_features.feature_stream(song, compact.fps, np.float16, "compact",
                                          beats="causal")
    (want,) = generate.generate_dances(compact, [feats], genre_ids=[
        generate.genre_id(compact, "salsa")])
    want = skeleton.make_continuous(want.poses)
    assert frames.raw.shape == want.shape == (150, compact.skeleton.num_joints, 4)
    assert np.abs(frames.raw - want).max() <= 1e-5
    # The beats it heard are not sample.py's (librosa's, the whole song's) ...
    heard = np.asarray(feats)
    song_beats = np.asarray(music_features.feature_stream(song, compact.fps, np.float16,
                                                          "compact"))
    np.testing.assert_array_equal(heard[:, :77], song_beats[:, :77])
    assert np.abs(heard[:, 77:] - song_beats[:, 77:]).max() > 0.1
    # ... and so its dance is not sample.py's either.
    (offline_song,) = generate.generate_dances(compact, [song_beats], genre_ids=[
        generate.genre_id(compact, "salsa")])
    assert np.abs(skeleton.make_continuous(offline_song.poses) - want).max() > 0


def test_a_model_whose_audio_size_does_not_fit_its_features_cannot_stream(bundle):
    other = "stft" if bundle.config.audio_features == "compact" else "compact"
    cfg = dataclasses.replace(bundle.config, audio_features=other)  # the wrong size
    with pytest.raises(dancer.DancerError, match=f"{bundle.config.audio_dim} audio values "
                                                 f"per frame of '{other}'"):
        dancer.Dancer(bundle.replace(config=cfg))


def test_live_auto_is_f32_unless_forced(bundle, monkeypatch):
    """auto on the live path: f32 on every device (bf16 one-frame products were slower on a
    CPU with native bf16, BENCHMARKS.md); DANCEJAX_PRECISION overrides it, a name does not."""
    monkeypatch.delenv("DANCEJAX_PRECISION", raising=False)
    d = dancer.Dancer(bundle, genre="salsa")
    assert (d.precision, d.precision_why) == (
        "f32", "auto, live: one frame per call, where bf16 is slower")
    monkeypatch.setenv("DANCEJAX_PRECISION", "bf16")
    d = dancer.Dancer(bundle, genre="salsa")
    assert (d.precision, d.precision_why) == ("bf16", "auto: DANCEJAX_PRECISION=bf16")
    assert dancer.Dancer(bundle, genre="salsa", precision="f32").precision == "f32"
    monkeypatch.setenv("DANCEJAX_PRECISION", "fp8")
    with pytest.raises(dancer.DancerError, match="DANCEJAX_PRECISION must be one of"):
        dancer.Dancer(bundle, genre="salsa")


def test_no_genre_is_an_even_blend_of_the_genres(bundle):
    d = dancer.Dancer(bundle)
    np.testing.assert_allclose(d._current, [0.5, 0.5])


def rss_mb() -> float:
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmRSS")) / 1024


def test_a_ten_minute_stream_keeps_its_memory_flat_and_drops_no_frame(tiny_run):
    d = dancer.Dancer.load(tiny_run.workdir / "checkpoints" / "4", genre=None,
                           precision="f32")
    y = np.random.default_rng(0).standard_normal(44100 * 10).astype(np.float32) * 0.1
    frames, mem = 0, []
    for minute in range(10):
        for _ in range(6):  # 10-s pieces of noise, fed as 4096-sample blocks
            for i in range(0, len(y), 4096):
                frames += len(d.feed(y[i:i + 4096], 44100).index)
        mem.append(rss_mb())
    frames += len(d.flush().index)
    assert frames == stft.num_frames(44100 * 600, 44100, 30.0) == 18000
    assert max(mem[1:]) - mem[0] < 20, mem
