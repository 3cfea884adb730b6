"""Bad input: the files under tests/data/bad/ (made by make_bad.py there), a path that does
not exist and a folder where a file belongs.

Every entry point answers each with one line naming the file and the cause, exit code 2,
no traceback (``--debug`` shows it), and leaves no partial output. Most cases run the
entry points' ``main`` in this process (capturing file descriptors 1 and 2, so that what C
libraries print counts too); a few run them as real processes.
"""

from __future__ import annotations

import importlib.util
import re
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from conftest import build_corpus, use_two_joint_skeleton
from dancejax.core import io
from dancejax.motion import bvh
from dancejax.audio import decode, stft
from dancejax.corpus import batches, clips, dataset, summary
from dancejax.core.config import get_config

REPO = Path(__file__).resolve().parents[1]
BAD = Path(__file__).resolve().parent / "data" / "bad"

# bad file -> what its one-line error must say (a regular expression)
BAD_BVH = {
    "truncated.bvh": r"truncated",
    "short_line.bvh": r":20: expected 9 values, got 8",
    "nan_value.bvh": r":20: value 4: 'nan' is not finite",
    "inf_value.bvh": r":21: value 7: 'inf' is not finite",
    "junk_number.bvh": r":19: value 4: '1.0abc' is not a number",
    "zero_frames.bvh": r"no frames",
    "no_hierarchy.bvh": r":1: expected 'HIERARCHY'",
    "no_motion.bvh": r"missing MOTION",
    "unbalanced_braces.bvh": r"missing '}'",
    "frames_overcount.bvh": r"Frames: 1000000 but 3 frame lines follow",
    "empty.bvh": r"empty file",
    "random_bytes.bvh": r"not UTF-8",
}
BAD_AUDIO = {
    "empty.wav": r"file is empty",
    "zero_samples.wav": r"audio is empty",
    "text.mp3": r"is a text file, not audio",
    "ten_samples.wav": r"too short",
    "truncated.wav": r"cannot decode",
    # With ffmpeg (CI may install it) a fake m4a/aac fails to decode; without, it says so.
    "fake.m4a": r"needs ffmpeg|cannot decode",
    "fake.aac": r"needs ffmpeg|cannot decode|audio is empty",
}
GOOD_EXTRAS = {"silent.wav", "other_skeleton.bvh", "make_bad.py"}


def load_script(name: str):
    """``train.py`` / ``sample.py`` as a module, to call its ``main(argv)`` in-process."""
    spec = importlib.util.spec_from_file_location(f"_script_{name}", REPO / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def assert_one_line_error(rc: int, err: str, name: str, cause: str) -> None:
    assert rc == 2, err
    assert "Traceback" not in err, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("error: ") and name in lines[0], lines[0]
    assert re.search(cause, lines[0]), (cause, lines[0])


@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("bad-cache")


def corpus_with(tmp_path: Path, name: str) -> Path:
    """conftest's tiny corpus with the bad file ``name`` among the salsa clips or songs."""
    root = build_corpus(tmp_path / "corpus")
    kind = "motion" if name.endswith(".bvh") else "music"
    shutil.copy(BAD / name, root / "salsa" / kind / name)
    return root


def assert_cache_clean(cache: Path) -> None:
    """Only whole entries: no temporary file, and every entry loads."""
    kinds = {"features": {"features"}, "motion": {"skeleton", "root", "quats"},
             "labels": {"root_feat", "contacts", "beats"}}
    for p in cache.iterdir() if cache.exists() else ():
        kind = p.name.split("-", 1)[0]
        assert kind in kinds and p.name.endswith(".npz"), p.name
        assert ".tmp" not in p.name, p.name
        with np.load(p, allow_pickle=False) as z:
            assert set(z.files) == kinds[kind], (p.name, z.files)
            if kind == "features":
                assert z["features"].shape[1] == stft.FEATURE_DIM


# --------------------------------------------------------------------------------------
# The corpus of bad files
# --------------------------------------------------------------------------------------


def test_bad_corpus_is_what_make_bad_writes(tmp_path):
    spec = importlib.util.spec_from_file_location("make_bad", BAD / "make_bad.py")
    make_bad = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(make_bad)
    make_bad.main(tmp_path)
    made = {p.name for p in tmp_path.iterdir()}
    assert made == set(BAD_BVH) | set(BAD_AUDIO) | GOOD_EXTRAS - {"make_bad.py"}
    assert {p.name for p in BAD.iterdir() if p.name != "__pycache__"} == made | {"make_bad.py"}
    for name in made:
        assert (tmp_path / name).read_bytes() == (BAD / name).read_bytes(), name


# --------------------------------------------------------------------------------------
# The readers
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(BAD_BVH))
def test_bvh_reader_names_file_and_cause(name):
    with pytest.raises(bvh.BvhError) as info:
        bvh.read(BAD / name)
    msg = str(info.value)
    assert "\n" not in msg and name in msg and re.search(BAD_BVH[name], msg), msg


@pytest.mark.parametrize("name", sorted(BAD_AUDIO))
def test_audio_loader_names_file_and_cause(name, capfd):
    for fn in (decode.load, stft.features, decode.duration):
        if name == "ten_samples.wav" and fn is not stft.features:
            continue  # 10 samples are audio; they are only too short to make a frame of
        with pytest.raises(decode.AudioError) as info:
            fn(BAD / name)
        msg = str(info.value)
        assert "\n" not in msg and name in msg and re.search(BAD_AUDIO[name], msg), msg
    assert capfd.readouterr().err == ""  # no decoder chatter on stderr


@pytest.mark.parametrize("name", ["fake.m4a", "fake.aac"])
def test_m4a_aac_without_ffmpeg_say_so(name, monkeypatch):
    monkeypatch.setattr(decode.shutil, "which", lambda _: None)
    with pytest.raises(decode.AudioError, match=rf"{name}: .* needs ffmpeg.*convert it"):
        stft.features(BAD / name)


def test_missing_path_and_folder_as_file(tmp_path):
    missing, folder = tmp_path / "missing.bvh", tmp_path / "folder.bvh"
    folder.mkdir()
    for path, cause in ((missing, "No such file"), (folder, "Is a directory")):
        with pytest.raises(bvh.BvhError, match=rf"{path.name}: cannot read: {cause}"):
            bvh.read(path)
    for path, cause in ((tmp_path / "missing.wav", "no such file"),
                        (tmp_path, "is a directory")):
        with pytest.raises(decode.AudioError, match=cause):
            stft.features(path)


def test_silent_song_warns_and_gives_finite_features():
    with pytest.warns(decode.SilentAudioWarning, match=r"silent\.wav: audio is silent"):
        x = stft.features(BAD / "silent.wav")
    assert x.shape == (30, stft.FEATURE_DIM) and np.isfinite(x).all()


# --------------------------------------------------------------------------------------
# The entry points, in this process: python -m dancejax data (summary, --prepare), train.py
# --------------------------------------------------------------------------------------

ENTRY_POINTS = ("summary", "prepare", "train")


def run_entry(entry: str, corpus: Path, tmp_path: Path, cache: Path) -> int:
    if entry == "summary":
        return summary.main(["--data", str(corpus)])
    if entry == "prepare":
        return summary.main(["--data", str(corpus), "--prepare", "--cache", str(cache)])
    return load_script("train").main(["--data", str(corpus), "--workdir", str(tmp_path / "w"),
                                      "--config", "tiny", "--cache", str(cache)])


@pytest.mark.parametrize("entry,name", [
    (entry, name) for name in sorted(BAD_BVH) + sorted(BAD_AUDIO) for entry in ENTRY_POINTS
    if entry != "prepare" or name in BAD_AUDIO])  # --prepare loads BVH as train.py does
def test_entry_points_answer_bad_file_in_one_line(entry, name, tmp_path, cache, capfd):
    corpus = corpus_with(tmp_path, name)
    rc = run_entry(entry, corpus, tmp_path, cache)
    cause = {**BAD_BVH, **BAD_AUDIO}[name]
    assert_one_line_error(rc, capfd.readouterr().err, name, cause)
    assert not (tmp_path / "w").exists()  # train.py: nothing before the data loads
    assert_cache_clean(cache)


@pytest.mark.parametrize("entry", ENTRY_POINTS)
@pytest.mark.parametrize("case", ["missing", "file", "folder.bvh", "folder.wav"])
def test_entry_points_answer_bad_paths_in_one_line(entry, case, tmp_path, cache, capfd):
    if case == "missing":
        corpus, name, cause = tmp_path / "nowhere", "nowhere", "corpus folder does not exist"
    elif case == "file":
        corpus, name, cause = BAD / "silent.wav", "silent.wav", "is not a folder"
    else:  # a folder where a clip or a song belongs
        corpus = build_corpus(tmp_path / "corpus")
        kind = "motion" if case.endswith(".bvh") else "music"
        (corpus / "indian" / kind / case).mkdir()
        name, cause = case, "is a folder, not a"
    rc = run_entry(entry, corpus, tmp_path, cache)
    assert_one_line_error(rc, capfd.readouterr().err, name, cause)
    assert not (tmp_path / "w").exists()


def test_silent_song_in_a_corpus_is_usable_with_one_warning(tmp_path, capfd):
    corpus = corpus_with(tmp_path, "silent.wav")
    for song in ("song0.wav", "song1.wav"):  # the silent song is salsa's only one
        (corpus / "salsa" / "music" / song).unlink()
    cache = tmp_path / "cache"  # fresh: the warning comes when the features are computed
    assert summary.main(["--data", str(corpus), "--prepare", "--cache", str(cache)]) == 0
    err = capfd.readouterr().err.strip().splitlines()
    assert len(err) == 1 and re.fullmatch(r"warning: .*silent\.wav: audio is silent.*", err[0])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ds = dataset.load_dataset(corpus, get_config("tiny"), cache_dir=None, progress=False)
    silent = [ex for ex in ds.train + ds.val if ex.genre == "salsa"]
    assert silent and all(ex.song == "silent.wav" and not np.any(ex.audio) for ex in silent)
    batch = next(batches.batches(ds.train, ds.stats, batch_size=4, seq_len=13, seed=0, epoch=1,
                              steps=1))
    assert all(np.isfinite(v).all() for v in batch.values())


def test_a_cache_write_that_fails_leaves_no_partial_entry_and_goes_on(tmp_path, monkeypatch):
    cache = tmp_path / "cache"

    def savez_then_fail(path, **arrays):
        Path(path).write_bytes(b"PK\x03\x04 half an npz")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(dataset.np, "savez", savez_then_fail)
    song = build_corpus(tmp_path / "c") / "salsa" / "music" / "song0.wav"
    with pytest.warns(io.CacheWarning, match=rf"{re.escape(str(cache))}: cannot write the "
                                             r"feature cache: no space left on device \("):
        got = clips.song_features(song, 30.0, cache)
    np.testing.assert_array_equal(got, clips.song_features(song, 30.0, None))
    assert list(cache.iterdir()) == []


def test_cache_under_a_file_is_one_line(tmp_path, capfd):
    corpus = build_corpus(tmp_path / "corpus")
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    rc = summary.main(["--data", str(corpus), "--prepare", "--cache", str(blocker / "cache")])
    assert_one_line_error(rc, capfd.readouterr().err, "a_file", "cannot write the feature cache")


# --------------------------------------------------------------------------------------
# As a real process (train.py's is in test_train.py), and --debug
# --------------------------------------------------------------------------------------


def run_process(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *args], capture_output=True, text=True,
                          timeout=300, cwd=cwd)


def test_data_cli_process_bad_bvh(tmp_path):
    corpus = corpus_with(tmp_path, "short_line.bvh")
    r = run_process(["-m", "dancejax", "data", "--data", str(corpus)], REPO)
    assert_one_line_error(r.returncode, r.stderr, "short_line.bvh", BAD_BVH["short_line.bvh"])
    assert r.stdout == ""


def test_debug_shows_the_traceback(tmp_path, cache):
    """--debug lets the error through: Python prints its traceback and exits with 1."""
    corpus = corpus_with(tmp_path, "text.mp3")
    with pytest.raises(decode.AudioError, match="text.mp3"):
        load_script("train").main(["--data", str(corpus), "--workdir", str(tmp_path / "w"),
                                   "--config", "tiny", "--cache", str(cache), "--debug"])
    with pytest.raises(decode.AudioError, match="text.mp3"):
        summary.main(["--data", str(corpus), "--debug"])
    assert not (tmp_path / "w").exists()


# --------------------------------------------------------------------------------------
# sample.py and python -m dancejax evaluate (in this process)
# --------------------------------------------------------------------------------------

needs_sample = pytest.mark.skipif(not (REPO / "sample.py").exists(),
                                  reason="sample.py is not here")
needs_evaluate = pytest.mark.skipif(importlib.util.find_spec("dancejax.evaluate") is None,
                                    reason="dancejax.evaluate is not here")


@pytest.fixture(scope="module")
def model(tmp_path_factory) -> Path:
    """An exported tiny model of conftest's corpus skeleton and genres. Its parameters are
    random numbers of the right shapes (cheaper than the model's own initialisation)."""
    import jax

    from conftest import make_bvh_text
    from dancejax.motion import skeleton
    from dancejax.nn import checkpoint, cell
    from dancejax.nn import stats as stats_lib

    motion = bvh.parse(make_bvh_text(8, seed=3))
    skel = skeleton.Skeleton.from_motion(motion)
    _, quats = skeleton.motion_to_pose(motion)
    config = get_config("tiny", num_joints=skel.num_joints, num_genres=2,
                        audio_dim=stft.FEATURE_DIM)
    _, abstract = cell.abstract(config)
    rng = np.random.default_rng(0)
    params = jax.tree.map(lambda x: (0.1 * rng.standard_normal(x.shape)).astype(x.dtype),
                          abstract)
    a = stft.FEATURE_DIM
    stats = stats_lib.Stats(audio_mean=np.zeros(a, np.float32), audio_std=np.ones(a, np.float32),
                       root_mean=np.zeros(3, np.float32), root_std=np.ones(3, np.float32),
                       seed_poses=np.stack([quats[1], quats[1]]).astype(np.float32))
    bundle = checkpoint.Bundle(config=config, skeleton=skel, stats=stats,
                               genres=("indian", "salsa"), params=params)
    return bundle.save(tmp_path_factory.mktemp("model") / "tiny")


@needs_sample
@pytest.mark.parametrize("name", sorted(BAD_AUDIO) + ["missing.wav", "folder.wav"])
def test_sample_answers_bad_song_in_one_line(name, model, tmp_path, capfd):
    song, cause = BAD / name, BAD_AUDIO.get(name)
    if name == "missing.wav":
        song, cause = tmp_path / name, "no such file"
    elif name == "folder.wav":
        song, cause = tmp_path / name, "is a directory"
        song.mkdir()
    out = tmp_path / "out" / "dance.bvh"
    rc = load_script("sample").main(["--checkpoint", str(model), "--audio", str(song),
                                     "--out", str(out)])
    assert_one_line_error(rc, capfd.readouterr().err, name, cause)
    assert not out.parent.exists() or not list(out.parent.iterdir())


@needs_sample
def test_sample_silent_song_gives_a_still_dance_and_a_warning(model, tmp_path, capfd):
    out = tmp_path / "dance.bvh"
    rc = load_script("sample").main(["--checkpoint", str(model), "--audio",
                                     str(BAD / "silent.wav"), "--out", str(out)])
    captured = capfd.readouterr()
    assert rc == 0 and "Traceback" not in captured.err, captured.err
    assert re.search(r"^warning: .*silent\.wav: audio is silent", captured.err, re.M)
    motion = bvh.read(out)
    assert motion.num_frames == 30 and np.isfinite(motion.values).all()


def _two_joint_corpus(root: Path) -> Path:
    """conftest's corpus, every clip replaced by one of a 2-joint skeleton."""
    return use_two_joint_skeleton(root)


@needs_evaluate
@pytest.mark.parametrize("case", ["short_line.bvh", "text.mp3", "folder.bvh", "missing",
                                  "other_skeleton", "--songs text.mp3"])
def test_evaluate_answers_bad_input_in_one_line(case, model, tmp_path, cache, capfd):
    from dancejax.evaluate.__main__ import main as evaluate_main

    out = tmp_path / "results.json"
    extra = []
    if case == "missing":
        corpus, name, cause = tmp_path / "nowhere", "nowhere", "does not exist"
    elif case == "folder.bvh":
        corpus, name, cause = build_corpus(tmp_path / "corpus"), case, "is a folder, not a"
        (corpus / "salsa" / "motion" / case).mkdir()
    elif case == "other_skeleton":
        corpus = _two_joint_corpus(build_corpus(tmp_path / "corpus"))
        name, cause = model.name, "skeleton"
    elif case.startswith("--songs"):
        corpus, name = build_corpus(tmp_path / "corpus"), "text.mp3"
        cause, extra = BAD_AUDIO[name], ["--songs", str(BAD / name)]
    else:
        corpus, name, cause = corpus_with(tmp_path, case), case, {**BAD_BVH, **BAD_AUDIO}[case]
    rc = evaluate_main(["--checkpoint", str(model), "--data", str(corpus), "--out", str(out),
                        "--cache", str(cache), "--quiet", *extra])
    assert_one_line_error(rc, capfd.readouterr().err, name, cause)
    assert not out.exists() and not list(tmp_path.glob("results.json*"))
