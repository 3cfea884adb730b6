"""Shared fixtures: a tiny corpus made on the fly (two genres, real file formats)."""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import NamedTuple

# librosa's numba cache (dancejax.audio.numba_cache): one folder for every test session on this
# machine, shared by each xdist worker and every subprocess a test starts, as a user's runs
# share theirs (safe: one writer at a time). The controller makes it ready before the
# workers start (pytest_configure), so that no test's output holds the compile message.
os.environ.setdefault("NUMBA_CACHE_DIR", os.path.join(tempfile.gettempdir(),
                                                      "dancejax-test-numba"))

import numpy as np
import pytest
import soundfile as sf


def pytest_configure(config):
    if not hasattr(config, "workerinput"):  # the controller (or a run without xdist)
        from dancejax.audio import numba_cache

        numba_cache.ensure_ready(numba_cache.cache_folder())


SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
REPO_DATA = Path(__file__).resolve().parents[1] / "data"

_HIERARCHY = """HIERARCHY\r
ROOT Hips\r
{\r
\tOFFSET 0 0 0\r
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation\r
\tJOINT Spine\r
\t{\r
\t\tOFFSET 0 10 0\r
\t\tCHANNELS 3 Zrotation Xrotation Yrotation\r
\t\tJOINT Head\r
\t\t{\r
\t\t\tOFFSET 0 8 0\r
\t\t\tCHANNELS 3 Zrotation Xrotation Yrotation\r
\t\t\tEnd Site\r
\t\t\t{\r
\t\t\t\tOFFSET 0 3 0\r
\t\t\t}\r
\t\t}\r
\t}\r
\tJOINT LeftLeg\r
\t{\r
\t\tOFFSET 3 -2 0\r
\t\tCHANNELS 3 Zrotation Xrotation Yrotation\r
\t\tEnd Site\r
\t\t{\r
\t\t\tOFFSET 0 -15 0\r
\t\t}\r
\t}\r
}\r
"""


def make_bvh_text(frames: int, *, seed: int, fps: float = 120.0, speed: float = 1.0,
                  reference_frame: bool = True) -> str:
    """A 4-joint dance-like clip: smooth sinusoidal rotations; frame 0 optionally all zero."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames) / fps
    cols = []
    root = np.stack([np.sin(t) * 5, 90 + np.sin(2 * t), np.cos(t) * 5], axis=1)
    for _ in range(4 * 3):
        f, ph, amp = rng.uniform(0.5, 2.0) * speed, rng.uniform(0, 6.28), rng.uniform(5, 40)
        cols.append(amp * np.sin(2 * np.pi * f * t + ph))
    values = np.concatenate([root, np.stack(cols, axis=1)], axis=1)
    if reference_frame:
        values[0] = 0.0
        values[0, 1] = 90.0
    lines = [_HIERARCHY, "MOTION\r\n", f"Frames: {frames}\r\n", f"Frame Time: {1 / fps:.8f}\r\n"]
    lines += [" ".join(f"{v:.5f}" for v in row) + "\n" for row in values]
    return "".join(lines)


def make_song(path: Path, seconds: float, *, seed: int, sr: int = 22050, bpm: float = 120.0):
    """Clicks on a beat plus a tone: enough structure for features and beat tracking."""
    rng = np.random.default_rng(seed)
    n = int(seconds * sr)
    t = np.arange(n) / sr
    y = 0.1 * np.sin(2 * np.pi * rng.uniform(200, 800) * t)
    period = int(sr * 60 / bpm)
    for start in range(0, n, period):
        y[start:start + 200] += rng.uniform(0.3, 0.6) * np.hanning(200)
    sf.write(path, y.astype(np.float32), sr)


def make_genre_song(path, seconds: float, *, fast: bool, seed: int):
    """A song of one of two synthetic "genres", as far apart as two genres can be: fast
    (clicks at 150-170 BPM over a high tone) or slow (70-85 BPM over a low tone)."""
    rng = np.random.default_rng(seed)
    n = int(seconds * 22050)
    t = np.arange(n) / 22050
    tone = rng.uniform(900, 1400) if fast else rng.uniform(110, 180)
    y = 0.15 * np.sin(2 * np.pi * tone * t) + 0.05 * np.sin(2 * np.pi * 2 * tone * t)
    bpm = rng.uniform(150, 170) if fast else rng.uniform(70, 85)
    period = int(22050 * 60 / bpm)
    click = np.hanning(300) * (rng.uniform(0.4, 0.7) if fast else 0.3)
    for start in range(0, n - 300, period):
        y[start:start + 300] += click * (np.sign(np.sin(np.arange(300) * 0.9)) if fast else 1)
    sf.write(path, y.astype(np.float32), 22050)
    return path


def build_corpus(root: Path, *, clips_per_genre: int = 2, frames: int = 400,
                 songs_per_genre: int = 2, song_seconds: float = 4.0) -> Path:
    """root/<genre>/{motion,music}: genres 'salsa' (fast) and 'indian' (slow)."""
    for g, (genre, speed) in enumerate((("salsa", 2.0), ("indian", 0.7))):
        (root / genre / "motion").mkdir(parents=True)
        (root / genre / "music").mkdir(parents=True)
        for c in range(clips_per_genre):
            text = make_bvh_text(frames + 40 * c, seed=10 * g + c, speed=speed)
            (root / genre / "motion" / f"take{g}_{c + 1:02d}.bvh").write_text(text, newline="")
        for s in range(songs_per_genre):
            make_song(root / genre / "music" / f"song{s}.wav", song_seconds + s,
                      seed=100 * g + s, bpm=150 if genre == "salsa" else 80)
    return root


def use_two_joint_skeleton(root: Path) -> Path:
    """Replace every clip of a corpus made by :func:`build_corpus` with one of the 2-joint
    skeleton in ``tests/data/bad/other_skeleton.bvh`` (a corpus whose skeleton differs)."""
    bad = Path(__file__).resolve().parent / "data" / "bad" / "other_skeleton.bvh"
    hierarchy = bad.read_text().split("MOTION")[0]
    t = np.arange(240) / 120
    rows = np.stack([np.sin(t), 90 + 0 * t, 0 * t, 10 * np.sin(3 * t), 0 * t, 0 * t,
                     5 * np.cos(2 * t), 0 * t, 0 * t], axis=1)
    text = hierarchy + f"MOTION\nFrames: {len(t)}\nFrame Time: {1 / 120:.8f}\n" + "".join(
        " ".join(f"{v:.4f}" for v in row) + "\n" for row in rows)
    for clip in root.glob("*/motion/*.bvh"):
        clip.write_text(text)
    return root


@pytest.fixture
def tiny_corpus(tmp_path) -> Path:
    return build_corpus(tmp_path / "corpus")


class TinyRun(NamedTuple):
    corpus: Path
    cache: Path
    workdir: Path
    history: list


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory) -> TinyRun:
    """The one tiny training that the modules needing a trained run share (one compile
    per test process): a corpus of 10-s clips, 3 per genre, and 7- and 8-s songs (a few
    4-s windows each, for the evaluation), 4 epochs of the ``tiny`` preset saved and
    exported every 2. Tests copy the workdir before they change it."""
    from dancejax.training import loop
    from dancejax.core.config import get_config

    root = tmp_path_factory.mktemp("tiny-run")
    # make_song fails on lengths that cut its last click short (e.g. 9 s at 80 bpm).
    corpus = build_corpus(root / "corpus", clips_per_genre=3, frames=1200, song_seconds=7.0)
    workdir = root / "run"
    history = loop.train(get_config("tiny"), workdir, corpus, cache_dir=root / "cache",
                              progress=False, log=lambda s: None)
    return TinyRun(corpus, root / "cache", workdir, history)


@pytest.fixture(scope="session")
def tiny_compact_run(tmp_path_factory) -> TinyRun:
    """A tiny model on compact features (``audio_features=compact``, the live dancer's
    causal beats among them): the small corpus of :func:`build_corpus`, 2 epochs."""
    from dancejax.training import loop
    from dancejax.core.config import get_config

    root = tmp_path_factory.mktemp("tiny-compact")
    corpus = build_corpus(root / "corpus")
    cfg = get_config("tiny", audio_features="compact", epochs=2, save_every=2,
                     export_every=2)
    history = loop.train(cfg, root / "run", corpus, cache_dir=root / "cache",
                              progress=False, log=lambda s: None)
    return TinyRun(corpus, root / "cache", root / "run", history)


@pytest.fixture
def cache_dir(tmp_path) -> Path:
    return tmp_path / "cache"


@pytest.fixture(autouse=True)
def _isolated_cache(tmp_path, monkeypatch):
    """Never touch the user's ~/.cache from tests."""
    monkeypatch.setenv("DANCEJAX_CACHE", str(tmp_path / "default-cache"))
    yield


# The dance tests' tiny models and songs (tests/dancing/, tests/nn/test_precision.py).


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    """An exported model, the same saved as a training workdir, and one with a genre
    embedding."""
    import jax

    from dancejax.audio import stft
    from dancejax.core.config import get_config
    from dancejax.training import checkpointer, step
    from shared import export_random_model, make_bundle, tiny_skeleton

    root = tmp_path_factory.mktemp("models")
    skel, root_pos, pose = tiny_skeleton()
    plain = export_random_model(root / "plain", skel, pose, root_pos)
    config = get_config("tiny", num_joints=skel.num_joints, num_genres=2,
                        audio_dim=stft.FEATURE_DIM)
    _, state = step.create_state(config, jax.random.key(0))
    with checkpointer.Checkpointer(root / "workdir") as ckpt:
        ckpt.save(3, state, make_bundle(skel, config, pose, root_pos).meta())
    genre = export_random_model(root / "genre", skel, pose, root_pos, init_seed=1,
                                genre_embedding=4)
    return {"plain": plain, "workdir": root / "workdir", "genre": genre}


@pytest.fixture(scope="module")
def loaded(models):
    """The exported model of ``models``, loaded."""
    from dancejax.nn.checkpoint import Bundle

    return Bundle.load(models["plain"])


@pytest.fixture(scope="module")
def loaded_genre(models):
    """The model of ``models`` with a genre embedding, loaded."""
    from dancejax.nn.checkpoint import Bundle

    return Bundle.load(models["genre"])


@pytest.fixture(scope="module")
def songs(tmp_path_factory):
    """wav songs of 1.0, 2.5 and 3.3 s (22.05 kHz, so resampled to 16 kHz)."""
    root = tmp_path_factory.mktemp("songs")
    out = {}
    for i, seconds in enumerate((1.0, 2.5, 3.3)):
        out[seconds] = root / f"song{i}.wav"
        make_song(out[seconds], seconds, seed=i)
    return out
@contextlib.contextmanager
def small_disk(limit: int):
    """A disk with ``limit`` bytes of room for each file, without root: no file of this
    process (or of a child it starts) grows past ``limit`` (``RLIMIT_FSIZE``; SIGXFSZ
    ignored, so a write past it fails with EFBIG in every thread, as on a full disk)."""
    import resource
    import signal

    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    handler = signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
        signal.signal(signal.SIGXFSZ, handler)


# --- precision ---------------------------------------------------------------------------
# The tests that make one dance two ways (streaming against offline, a song alone against
# in a batch, chunked against one scan, a sampling model's draws) make both in the
# precision ``auto`` resolves to for generation: bf16 on a CPU that multiplies it natively,
# f32 elsewhere, and whatever DANCEJAX_PRECISION says where it is set (.ci/run runs them
# again in the other precision, so every machine walks both paths).
# The tolerance of such an agreement, per precision, from the largest differences measured
# on a CPU with native bf16 (AVX512-BF16, Zen 4; BENCHMARKS.md "Precision per path"): on
# these tests' cases (the bundled model's 3-s clip in blocks of 1, 533, 4096 and at
# random, a 16-kHz clip, seed 3, a sampling model at T = 1 and 0, a song alone against
# batched) at most 1.8e-6 in f32 and 2.3e-6 in bf16; 2.9e-6 in emulated bf16
# (XLA_FLAGS=--xla_cpu_max_isa=AVX2 --xla_cpu_experimental_ynn_fusion_type=). A 10-minute
# stream stays within 1.4e-6 (f32) and 1.9e-5 (bf16) of sample.py's, not growing with the
# length. bf16 rounds only the audio encoder's first product's inputs, the same bits in
# every shape, so its agreement is of f32's order (dancejax/nn/precision.py); every product
# in bf16 gave 1.1e-3.
AGREEMENT = {"f32": 1e-5, "bf16": 1e-5}


def precision_under_test() -> str:
    """"f32" or "bf16": the precision the tests compare two ways of dancing in."""
    from dancejax.nn import precision

    return precision.resolve("auto")[0]


def in_test_precision(graphdef, params):
    """``graphdef`` to run ``params`` in at :func:`precision_under_test`."""
    from dancejax.nn import precision

    return precision.graphdef_for(graphdef, params, precision_under_test())


def pytest_report_header(config):
    from dancejax.nn import precision

    chosen, why = precision.resolve("auto")
    live, live_why = precision.resolve("auto", path="live")
    return (f"dancejax precision: generation {chosen} ({why}); live {live} ({live_why}); "
            f"the agreement tests run in {chosen}")


def shared_data_or_skip() -> Path:
    for root in (REPO_DATA, SHARED_DATA):
        if (root / "salsa" / "motion").is_dir():
            return root
    pytest.skip("the dance corpus (data/ or ../shared/data) is not here")


os.environ.setdefault("JAX_PLATFORMS", "cpu")
