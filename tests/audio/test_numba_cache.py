"""Runs beside each other: librosa's numba cache has one writer (dancejax.audio.numba_cache).

numba writes its on-disk cache with no lock between processes; two first runs at once
left an index pointing at the wrong machine code, and every later run died by SIGSEGV.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import build_corpus, make_song

from dancejax.core import errors
from dancejax.audio import numba_cache

REPO = Path(__file__).resolve().parents[2]


def _env(cache: Path, jax_cache: Path) -> dict:
    """A fresh dancejax cache (features, numba) shared by every run; numba's folder from it."""
    env = dict(os.environ, DANCEJAX_CACHE=str(cache), JAX_COMPILATION_CACHE_DIR=str(jax_cache),
               JAX_PLATFORMS="cpu")
    env.pop("NUMBA_CACHE_DIR", None)
    return env


def _sample(song: Path, out: Path, env: dict) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, str(REPO / "sample.py"), "--audio", str(song),
                             "--out", str(out)], env=env, stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _train(corpus: Path, workdir: Path, env: dict) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, str(REPO / "train.py"), "--data", str(corpus),
                             "--workdir", str(workdir), "--config", "tiny", "--epochs", "1",
                             "--steps-per-epoch", "2", "--batch-size", "2", "--no-progress"],
                            env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


def _folder(cache: Path) -> Path:
    (folder,) = [p for p in (cache / "numba").iterdir() if p.is_dir()]
    return folder


@pytest.mark.slow
def test_concurrent_first_runs_on_an_empty_cache_all_succeed(tmp_path):
    """Four sample.py (no --genre: the recognizer, beats and onsets all run librosa) and two
    train.py started together on an empty cache all succeed, and so does a fifth run after
    them; three times, each on a new empty cache."""
    song = tmp_path / "song.wav"
    make_song(song, 6.0, seed=3)
    corpus = build_corpus(tmp_path / "corpus")
    jax_cache = tmp_path / "jax"  # compiled XLA programs may be shared: numba's is the test
    for rep in range(3):
        cache, out = tmp_path / f"cache{rep}", tmp_path / f"out{rep}"
        out.mkdir()
        env = _env(cache, jax_cache)
        procs = [_sample(song, out / f"dance{i}.bvh", env) for i in range(4)]
        procs += [_train(corpus, out / f"run{i}", env) for i in range(2)]
        logs = [p.communicate(timeout=900)[0] for p in procs]
        for p, log in zip(procs, logs):
            assert p.returncode == 0, f"rep {rep}, {p.args[1]}: rc {p.returncode}\n{log[-2000:]}"
        assert sum("compiling librosa's numba functions" in log for log in logs) == 1, logs
        fifth = _sample(song, out / "fifth.bvh", env)
        log = fifth.communicate(timeout=600)[0]
        assert fifth.returncode == 0, log[-2000:]
        assert "compiling" not in log and "waiting" not in log, log
        assert all((out / f"dance{i}.bvh").stat().st_size > 0 for i in range(4))
        assert numba_cache.is_ready(_folder(cache))  # nothing of ours wrote to it after
        shutil.rmtree(cache)


def _ready_copy(tmp_path: Path) -> Path:
    """A copy of this session's ready cache folder under a root of the test's own."""
    folder = numba_cache.ensure_ready(numba_cache.cache_folder())
    copy = tmp_path / "root" / folder.name
    shutil.copytree(folder, copy)
    return copy


def test_the_folder_is_ready_until_a_file_in_it_changes(tmp_path):
    copy = _ready_copy(tmp_path)
    assert numba_cache.is_ready(copy)
    index = next(copy.rglob("*.nbi"))
    os.utime(index, ns=(0, 0))
    assert not numba_cache.is_ready(copy)


# Stand-ins for the warm-up child (numba_cache._WARMUP), so that the tests of what happens
# around a child take seconds: each "compiles" by writing one file, as numba writes its.
_CRASHING_WARMUP = """
import ctypes, os, pathlib
folder = pathlib.Path(os.environ["DANCEJAX_NUMBA_WARMUP"])
if (folder / "damaged").exists():
    ctypes.string_at(0)  # what loading a damaged cache does: SIGSEGV
if not (folder / "compiled.nbi").exists():
    (folder / "compiled.nbi").write_text("x")
"""
_SLOW_WARMUP = """
import os, pathlib, time
folder = pathlib.Path(os.environ["DANCEJAX_NUMBA_WARMUP"])
if not (folder / "compiled.nbi").exists():
    time.sleep(8.0)  # compiling
    (folder / "compiled.nbi").write_text("x")
"""


def _stand_in(tmp_path: Path, monkeypatch, text: str) -> Path:
    script = tmp_path / "warmup.py"
    script.write_text(text)
    monkeypatch.setattr(numba_cache, "_WARMUP", (str(script),))
    return script


def test_a_damaged_cache_is_detected_and_compiled_afresh(tmp_path, capfd, monkeypatch):
    """A folder whose check dies by SIGSEGV (what a damaged cache does: swapping two
    signatures' machine code, as racing writers leave it, did so here) is reported in one
    line, emptied and compiled afresh; then it is ready."""
    folder = tmp_path / "root" / "f"
    folder.mkdir(parents=True)
    (folder / "damaged").write_text("")  # an older version's folder: no ready.json
    _stand_in(tmp_path, monkeypatch, _CRASHING_WARMUP)
    numba_cache.ensure_ready(folder)
    err = capfd.readouterr().err
    assert "librosa's numba cache is damaged (the check died by SIGSEGV" in err, err
    assert sum(line.startswith("warning:") for line in err.splitlines()) == 1
    assert numba_cache.is_ready(folder) and not (folder / "damaged").exists()
    assert (folder / "compiled.nbi").exists()


def test_a_run_killed_while_compiling_leaves_a_cache_the_next_run_completes(tmp_path,
                                                                            monkeypatch):
    """SIGKILL the process whose child is compiling: the child keeps the lock until it
    ends, so the next run waits for it (one line), then checks the folder: ready."""
    script = _stand_in(tmp_path, monkeypatch, _SLOW_WARMUP)
    folder = tmp_path / "root" / "f"
    code = ("import sys\nfrom dancejax.audio import numba_cache\n"
            "numba_cache._WARMUP = (sys.argv[2],)\nnumba_cache.ensure_ready(sys.argv[1])\n")
    first = subprocess.Popen([sys.executable, "-c", code, str(folder), str(script)],
                             stderr=subprocess.PIPE, text=True)
    assert "compiling librosa's numba functions" in first.stderr.readline()
    time.sleep(1.0)  # the child is "compiling"
    first.kill()
    assert first.wait(30) == -signal.SIGKILL
    assert not (folder / "compiled.nbi").exists()  # the orphaned child is still at it
    second = subprocess.run([sys.executable, "-c", code, str(folder), str(script)],
                            capture_output=True, text=True, timeout=300)
    assert second.returncode == 0, second.stderr
    assert "waiting for another dancejax process" in second.stderr, second.stderr
    assert (folder / "compiled.nbi").read_text() == "x" and numba_cache.is_ready(folder)


def test_a_check_that_always_crashes_is_one_error_naming_the_folder(tmp_path, monkeypatch):
    script = tmp_path / "crash.py"
    script.write_text("import ctypes\nctypes.string_at(0)\n")
    monkeypatch.setattr(numba_cache, "_WARMUP", (str(script),))
    folder = tmp_path / "root" / "f"
    with pytest.raises(numba_cache.NumbaCacheError, match="died by SIGSEGV") as e:
        numba_cache.ensure_ready(folder)
    assert str(folder) in str(e.value) and "\n" not in str(e.value)
    assert not numba_cache.is_ready(folder)


def test_cache_folder_names_versions_and_cpu_under_numba_cache_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    folder = numba_cache.cache_folder()
    assert folder.parent == tmp_path and folder.name.startswith("librosa-")
    assert "-numba-" in folder.name and f"-py{sys.version_info.major}" in folder.name
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(folder))  # a child of ours: used as it is
    assert numba_cache.cache_folder() == folder
    monkeypatch.delenv("NUMBA_CACHE_DIR")
    monkeypatch.setenv("DANCEJAX_CACHE", str(tmp_path / "c"))
    assert numba_cache.cache_folder().parent == tmp_path / "c" / "numba"


def test_signal_message_names_the_signal():
    assert errors.signal_message(-signal.SIGSEGV).startswith("SIGSEGV (segmentation")
    assert errors.signal_message(-signal.SIGKILL).startswith("SIGKILL")
    assert errors.signal_message(0) is None and errors.signal_message(2) is None


def test_a_crash_in_native_code_is_never_silent():
    """Every entry point runs through entry.program: a segmentation fault prints the Python
    frames it happened in (faulthandler), not just a dead process."""
    code = ("import ctypes\nfrom dancejax.core import entry\n"
            "def main():\n    ctypes.string_at(0)\n    return 0\nentry.program(main)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120, env=dict(os.environ, JAX_PLATFORMS="cpu"))
    assert r.returncode == -signal.SIGSEGV
    assert "Segmentation fault" in r.stderr and "in main" in r.stderr, r.stderr
