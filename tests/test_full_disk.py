"""A full disk: every write names its file in one line and leaves nothing half-written; a
cache that cannot be written is one warning, and the work goes on without it.

The disk fills without root in two ways: a file-size limit on this process
(``RLIMIT_FSIZE``, :func:`small_disk`; SIGXFSZ ignored, so a write past the limit fails
with EFBIG in every thread and in the children the process starts, as on a disk with that
much room left), or a writer patched to fail with ENOSPC. Training on a full disk is in
test_faults.py.
"""

from __future__ import annotations

import errno
import os
import re
import shutil
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import numpy as np
import pytest

from conftest import build_corpus, make_song, small_disk
from dancejax.core import io
from dancejax.motion import bvh, skeleton
from dancejax.formats import video, viz
from dancejax.nn import checkpoint
from dancejax.corpus import clips, summary
from dancejax.apps import live, live_sinks
from test_bad_input import load_script, model  # noqa: F401 (model: a fixture)

pytest.importorskip("resource")  # a POSIX file-size limit stands in for a full disk

REPO = Path(__file__).resolve().parents[1]
EFBIG = r"file too large for the file system or for this process's file-size limit"


def limited(limit: int, code: str) -> list[str]:
    """A Python command running ``code`` with its files (and its children's) stopped at
    ``limit`` bytes (SIGXFSZ ignored), set by the child itself before anything else."""
    return [sys.executable, "-c", textwrap.dedent(f"""
        import resource, signal
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, ({limit}, resource.RLIM_INFINITY))
    """) + textwrap.dedent(code)]


def one_error_line(rc: int, err: str) -> str:
    assert rc == 2 and "Traceback" not in err, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    return lines[0]


def listing(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


def _hierarchy() -> bvh.Motion:
    """A small real BVH (2 joints, 3 frames)."""
    return bvh.read(Path(__file__).parent / "data" / "bad" / "other_skeleton.bvh")


# --------------------------------------------------------------------------------------
# dancejax.core.io
# --------------------------------------------------------------------------------------


def test_disk_full_error_names_the_path_and_the_room_left(tmp_path):
    e = io.DiskFullError(tmp_path / "out" / "dance.glb", errno.ENOSPC)
    assert isinstance(e, OSError) and e.errno == errno.ENOSPC and e.free > 0
    assert re.fullmatch(rf"{re.escape(str(tmp_path / 'out' / 'dance.glb'))}: no space left on "
                        rf"device \(\d+(\.\d)? [kMG]B free on that disk\)", str(e)), str(e)
    assert str(io.DiskFullError(tmp_path, errno.EDQUOT)).startswith(
        f"{tmp_path}: disk quota exceeded (")
    # how libraries say it: tensorstore's (Orbax), the C library's in a child's stderr
    orbax = ValueError('RESOURCE_EXHAUSTED: Error writing "params.x/0" ...: Failed to write '
                       "4096 bytes to file 7: No space left on device [os_error_code='28']")
    assert io.full_disk_errno(orbax) == errno.ENOSPC
    assert io.full_disk_errno("OSError: [Errno 27] File too large: '/x'") == errno.EFBIG
    try:
        raise RuntimeError("a wrapper") from OSError(errno.EDQUOT, "Disk quota exceeded")
    except RuntimeError as wrapped:
        assert io.full_disk_errno(wrapped) == errno.EDQUOT
    assert io.full_disk_errno(OSError(errno.EACCES, "Permission denied")) is None


@pytest.mark.parametrize("name", ["a.txt", "a.bvh.gz"])
def test_a_write_past_the_room_left_names_the_file_and_leaves_nothing(name, tmp_path):
    path = tmp_path / name
    with small_disk(4096), pytest.raises(io.DiskFullError) as e:
        io.write_chunks(path, (os.urandom(1000) for _ in range(20)),
                        gzip_level=6 if name.endswith(".gz") else None)
    assert re.fullmatch(rf"{re.escape(str(path))}: {EFBIG}, ulimit -f \(.* free on that "
                        rf"disk\)", str(e.value)), str(e.value)
    assert listing(tmp_path) == []  # no file, no temporary


def test_an_append_names_its_file(tmp_path):
    path = tmp_path / "log.jsonl"
    with small_disk(100), pytest.raises(io.DiskFullError, match=re.escape(str(path))):
        with io.disk_full(path), open(path, "a") as f:
            f.write("x" * 1000)


# --------------------------------------------------------------------------------------
# sample.py: the dance file and its extras
# --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def song(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("song") / "song.wav"
    make_song(path, 1.0, seed=5)
    return path


# out name, extra flags, the file-size limit, the file that finds the disk full, the files
# written whole before it (sizes here: BVH 7 kB, glb 14 kB, PNG 56 kB, page 1 MB)
SAMPLE_CASES = {
    "bvh": ("dance.bvh", [], 4_000, "dance.bvh", []),
    "bvh.gz": ("dance.bvh.gz", [], 1_500, "dance.bvh.gz", []),
    "glb": ("dance.glb", [], 8_000, "dance.glb", []),
    "plot": ("dance.bvh", ["--plot"], 20_000, "dance.png", ["dance.bvh"]),
    "page": ("dance.bvh", ["--view"], 200_000, "dance.html", ["dance.bvh"]),
}


@pytest.mark.parametrize("case", sorted(SAMPLE_CASES))
def test_sample_on_a_full_disk_is_one_line_naming_the_file(case, model, song, tmp_path,
                                                          capfd):
    out, flags, limit, failing, whole = SAMPLE_CASES[case]
    folder = tmp_path / "out"
    folder.mkdir()
    sample = load_script("sample")
    with small_disk(limit):
        rc = sample.main(["--checkpoint", str(model), "--audio", str(song),
                          "--out", str(folder / out), *flags])
    line = one_error_line(rc, capfd.readouterr().err)
    assert re.fullmatch(rf"error: {re.escape(str(folder / failing))}: {EFBIG}, ulimit -f "
                        rf"\(.* free on that disk\)", line), line
    assert listing(folder) == whole  # the failed file is not there, no temporary is
    for name in whole:
        assert bvh.read(folder / name).num_frames == 30  # whole


def test_a_gif_on_a_full_disk_names_it(tmp_path):
    motion = _hierarchy()
    out = tmp_path / "dance.gif"
    with small_disk(1_000), pytest.raises(io.DiskFullError, match=re.escape(str(out))):
        viz.render_video(skeleton.Skeleton.from_motion(motion),
                         skeleton.motion_positions(motion), out, 10)
    assert listing(tmp_path) == []


def test_ffmpeg_finding_the_disk_full_is_one_line_naming_the_video(tmp_path, monkeypatch):
    """ffmpeg's own "No space left on device" (here a stand-in that says it, as ffmpeg does,
    and fails) names the video and leaves none."""
    fake = tmp_path / "bin" / "ffmpeg"
    fake.parent.mkdir()
    fake.write_text('#!/bin/sh\ncat > /dev/null\nfor last; do :; done\n'
                    'echo "[out#0/mp4] Error writing trailer of $last: No space left on '
                    'device" >&2\nexit 1\n')
    fake.chmod(0o755)
    monkeypatch.setattr(video.shutil, "which", lambda name: str(fake))
    motion = _hierarchy()
    out = tmp_path / "d.mp4"
    with pytest.raises(io.DiskFullError) as e:
        video.render_video(motion, out, width=32, height=32)
    assert re.fullmatch(rf"{re.escape(str(out))}: no space left on device \(.* free on that "
                        rf"disk\)", str(e.value)), str(e.value)
    assert listing(tmp_path) == ["bin", "bin/ffmpeg"]


@pytest.mark.skipif(shutil.which("ffmpeg") is None, reason="ffmpeg is not installed")
def test_a_real_ffmpeg_on_a_full_disk_names_the_video(tmp_path):
    out = tmp_path / "d.mp4"
    with small_disk(2_000), pytest.raises(io.DiskFullError) as e:
        video.render_video(_hierarchy(), out, width=64, height=64)
    assert str(e.value).startswith(f"{out}: file too large"), str(e.value)
    assert listing(tmp_path) == []


# --------------------------------------------------------------------------------------
# Exports, the evaluation's JSON
# --------------------------------------------------------------------------------------


def test_export_on_a_full_disk_is_one_line_and_leaves_no_folder(model, tmp_path, capfd):
    from dancejax.training import export

    out = tmp_path / "exported"
    with small_disk(20_000):
        rc = export.main(["--checkpoint", str(model), "--out", str(out)])
    captured = capfd.readouterr()
    line = one_error_line(rc, captured.err)
    assert re.fullmatch(rf"error: {re.escape(str(out))}: {EFBIG}, ulimit -f \(.* free on that "
                        rf"disk\)", line), line
    assert "exported" not in captured.out
    assert listing(tmp_path) == []
    assert checkpoint.Bundle.load(model).params is not None  # the source untouched


def test_the_evaluation_json_on_a_full_disk_is_one_line(tmp_path, monkeypatch, capfd):
    from dancejax.evaluate import __main__ as evaluate_cli

    results = {"notes": [], "rows": ["x" * 100] * 100}
    monkeypatch.setattr(evaluate_cli, "evaluate", lambda *a, **k: results)
    monkeypatch.setattr(evaluate_cli, "format_table", lambda r: "the table")
    out = tmp_path / "results.json"
    with small_disk(2_000):
        rc = evaluate_cli.main(["--checkpoint", "m", "--data", "d", "--out", str(out),
                                "--quiet"])
    captured = capfd.readouterr()
    assert captured.out == "the table\n"
    assert one_error_line(rc, captured.err).startswith(f"error: {out}: file too large")
    assert listing(tmp_path) == []


# --------------------------------------------------------------------------------------
# live's --bvh recording
# --------------------------------------------------------------------------------------


class _Frames:
    """What a Dancer hands its sinks: frame indices and their BVH channel rows."""

    def __init__(self, values: np.ndarray, start: int):
        self.values, self.index = values, np.arange(start, start + len(values))


@pytest.mark.parametrize("name", ["rec.bvh", "rec.bvh.gz"])
def test_a_recording_that_fills_the_disk_keeps_its_whole_frames(name, tmp_path):
    hierarchy = _hierarchy()
    rows = np.random.default_rng(0).uniform(-90, 90, (400, hierarchy.values.shape[1]))
    out = tmp_path / name
    rec = live_sinks.Recorder(out, hierarchy, overwrite=False)
    with small_disk(6_000):
        with pytest.raises(io.DiskFullError, match=re.escape(str(out))):
            for i in range(0, len(rows), 7):  # blocks of 7 frames, as they come
                rec.send(_Frames(rows[i:i + 7], i))
        rec.send(_Frames(rows[:3], 0))  # once full, later frames are not recorded
        kept = rec.close()
    assert 0 < rec.frames < len(rows)
    assert kept == out and listing(tmp_path) == [name]  # (compressed, it fits)
    motion = bvh.read(kept)
    assert motion.num_frames == rec.frames and motion.names == hierarchy.names
    np.testing.assert_allclose(motion.values, rows[:rec.frames], rtol=1e-6, atol=1e-4)
    if name == "rec.bvh":  # every row that fitted is kept: the next one would not have
        row = len(bvh.frame_lines(rows[rec.frames:rec.frames + 1], 7))
        assert kept.stat().st_size <= 6_000 < kept.stat().st_size + row


def test_a_recording_with_no_room_to_compress_stays_plain(tmp_path, monkeypatch):
    def full(path, *args, **kwargs):
        raise io.DiskFullError(path, errno.ENOSPC)

    monkeypatch.setattr(live.io, "write_chunks", full)
    rows = np.zeros((20, _hierarchy().values.shape[1]))
    rec = live_sinks.Recorder(tmp_path / "rec.bvh.gz", _hierarchy(), overwrite=False)
    rec.send(_Frames(rows, 0))
    assert rec.close() == tmp_path / "rec.bvh" and listing(tmp_path) == ["rec.bvh"]
    assert str(rec.full).startswith(f"{tmp_path / 'rec.bvh.gz'}: no space left on device")
    assert bvh.read(tmp_path / "rec.bvh").num_frames == 20


def test_a_recording_with_room_is_whole(tmp_path):
    hierarchy = _hierarchy()
    rows = np.random.default_rng(1).uniform(-90, 90, (50, hierarchy.values.shape[1]))
    for name in ("rec.bvh", "rec.bvh.gz"):
        rec = live_sinks.Recorder(tmp_path / name, hierarchy, overwrite=False)
        for i in range(0, 50, 7):
            rec.send(_Frames(rows[i:i + 7], i))
        assert rec.close() == tmp_path / name
        np.testing.assert_allclose(bvh.read(tmp_path / name).values, rows, atol=1e-4,
                                   rtol=1e-6)
    assert listing(tmp_path) == ["rec.bvh", "rec.bvh.gz"]


def test_live_on_a_full_disk_says_what_the_recording_kept(tmp_path, capfd):
    clip = tmp_path / "clip.wav"
    make_song(clip, 4.0, seed=2)
    out = tmp_path / "rec.bvh"
    with small_disk(60_000):
        rc = live.main(["--model", str(checkpoint.bundled_model()), "--audio", str(clip),
                        "--fast", "--quiet", "--genre", "salsa", "--bvh", str(out)])
    line = one_error_line(rc, capfd.readouterr().err)
    m = re.fullmatch(rf"error: {re.escape(str(out))}: {EFBIG}, ulimit -f \(.* free on that "
                     rf"disk\); the recording stopped there: {re.escape(str(out))} holds its "
                     rf"first (\d+) frames \(\d+\.\d s\)", line)
    assert m, line
    assert 0 < int(m.group(1)) < 120 and bvh.read(out).num_frames == int(m.group(1))
    assert listing(tmp_path) == ["clip.wav", "rec.bvh"]


# --------------------------------------------------------------------------------------
# Caches: features, numba's, JAX's compiled programs
# --------------------------------------------------------------------------------------


def test_a_feature_cache_that_cannot_be_written_is_one_warning(tmp_path):
    corpus = build_corpus(tmp_path / "corpus")
    songs = sorted(corpus.glob("*/music/*.wav"))
    cache = tmp_path / "cache"
    want = [clips.song_features(s, 30.0, None) for s in songs]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with small_disk(10_000):  # an entry of these songs: ~1 MB
            got = [clips.song_features(s, 30.0, cache) for s in songs]
    assert len(songs) > 1
    for a, b in zip(got, want):
        np.testing.assert_array_equal(a, b)
    assert [w.category for w in caught] == [io.CacheWarning], [str(w.message) for w in caught]
    assert re.fullmatch(rf"{re.escape(str(cache))}: cannot write the feature cache: {EFBIG}, "
                        rf"ulimit -f \(.* free on that disk\); going on without it",
                        str(caught[0].message)), str(caught[0].message)
    assert listing(cache) == []


def test_prepare_needs_its_cache(tmp_path, capfd):
    corpus = build_corpus(tmp_path / "corpus")
    cache = tmp_path / "cache"
    with small_disk(10_000):
        rc = summary.main(["--data", str(corpus), "--prepare", "--cache", str(cache)])
    line = one_error_line(rc, capfd.readouterr().err)
    assert line.startswith(f"error: {cache}: cannot write the feature cache: file too large")
    assert listing(cache) == []


# A stand-in for the warm-up child (numba_cache._WARMUP; the real one takes a minute): it
# saves what it "compiled" as numba's cache does (a temporary file, removed if the write
# fails, then renamed), a file larger than the room left.
_FILLING_WARMUP = """
import os, pathlib
folder = pathlib.Path(os.environ["DANCEJAX_NUMBA_WARMUP"])
tmp = folder / "functions.nbc.tmp.0123"
try:
    tmp.write_bytes(b"x" * 100_000)
except OSError:
    tmp.unlink()
    raise
os.replace(tmp, folder / "functions.nbc")
"""


def test_a_numba_cache_that_cannot_be_written_is_one_warning(tmp_path, monkeypatch, capfd):
    """The warm-up child finds the disk full: one warning, and librosa runs with no numba
    cache on disk (numba's cache then neither loads nor saves in this process)."""
    import numba
    from numba.core import caching

    from dancejax.audio import numba_cache

    script = tmp_path / "warmup.py"
    script.write_text(_FILLING_WARMUP)
    monkeypatch.setattr(numba_cache, "_WARMUP", (str(script),))
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "numba"))
    # what librosa() changes for the process, put back after the test
    monkeypatch.setattr(numba.config, "CACHE_DIR", numba.config.CACHE_DIR)
    for name in ("load_overload", "save_overload"):
        monkeypatch.setattr(caching.Cache, name, getattr(caching.Cache, name))
    folder = numba_cache.cache_folder()
    with small_disk(10_000):
        module = numba_cache.librosa.__wrapped__()  # librosa() without its memo
    assert module.__name__ == "librosa"
    lines = capfd.readouterr().err.strip().splitlines()
    assert lines[0].startswith(f"compiling librosa's numba functions into {folder}")
    assert len(lines) == 2 and re.fullmatch(
        rf"warning: {re.escape(str(folder))}: cannot write librosa's numba cache: {EFBIG}, "
        rf"ulimit -f \(.* free on that disk\); going on without it \(each run compiles "
        rf"librosa's functions again\)", lines[1]), lines
    assert caching.Cache.save_overload is caching.NullCache.save_overload
    assert caching.Cache.load_overload is caching.NullCache.load_overload
    assert not [p for p in folder.rglob("*") if p.is_file()]  # nothing half-written


def test_compilation_cache_that_cannot_be_written_is_one_warning(tmp_path):
    """JAX writes a cache entry in place: on a full disk it would leave a cut entry that
    every later run fails to read. One warning, no entry left, and no more tries."""
    code = f"""
        import jax, jax.numpy as jnp
        from dancejax.core import entry, errors
        entry.enable_compilation_cache({str(tmp_path / "jax")!r})
        def run(args):
            for n in range(1, 4):
                jax.jit(lambda x: jnp.sin(x) * n + jnp.cumsum(x))(jnp.ones(64 * n))
        errors.run(run, type("Args", (), {{"debug": False}})())
    """
    env = {**os.environ, "PYTHONPATH": str(REPO), "JAX_PLATFORMS": "cpu"}
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    proc = subprocess.run(limited(1_000, code), env=env, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert re.fullmatch(rf"warning: {re.escape(str(tmp_path / 'jax'))}: cannot write the "
                        rf"compilation cache: {EFBIG}, ulimit -f \(.* free on that disk\); "
                        rf"going on without it\n", proc.stderr), proc.stderr
    assert not [p for p in (tmp_path / "jax").rglob("*") if p.is_file() and p.stat().st_size]
