"""Faults during training and loading that runs no code.

- ``train.py`` killed with SIGKILL mid-run, then ``--resume``: it continues from the last
  complete checkpoint (a half-written one is never chosen) and ends bit for bit where an
  uninterrupted run ends.
- A full disk (a checkpoint, the history, the TensorBoard file) or an unwritable workdir:
  one line naming the file, the room left and the ``--resume`` command; the libraries'
  tracebacks go to the workdir's library.log; the checkpoints already there stay intact and
  loadable, and the resumed run ends where an uninterrupted one ends.
- A resumed run fed another corpus (other skeleton, other genres) stops before training.
- ``config.json`` is validated (invalid JSON, unknown keys, wrong types, missing fields).
- No pickle, no eval.

A NaN loss is tested in test_train.py (test_non_finite_loss_stops_and_keeps_last_good_
checkpoint); a real SIGKILL inside an Orbax save in test_checkpoint.py.
"""

from __future__ import annotations

import errno
import hashlib
import importlib.util
import json
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import orbax.checkpoint as ocp
import pytest

from dancejax.core.config import get_config
from dancejax.nn import checkpoint
from dancejax.corpus import clips
from dancejax.training import checkpointer, loop, step, workdir as workdir_lib

from conftest import build_corpus, small_disk, use_two_joint_skeleton

REPO = Path(__file__).resolve().parents[2]
BAD = Path(__file__).resolve().parents[1] / "data" / "bad"
RUN_FLAGS = ["--config", "tiny", "--epochs", "6", "--save-every", "1", "--export-every", "6"]


def train_main(argv: list[str]) -> int:
    """``train.py``'s main(argv), in this process."""
    spec = importlib.util.spec_from_file_location("_train_script", REPO / "train.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.main([str(a) for a in argv])


def complete_epochs(workdir: Path) -> list[int]:
    """The rule of dancejax/nn/checkpoint.py: an integer folder name and commit_success.txt."""
    root = workdir / "checkpoints"
    if not root.is_dir():
        return []
    return sorted(int(p.name) for p in root.iterdir()
                  if p.name.isdigit() and (p / "commit_success.txt").is_file())


def read_history(workdir: Path) -> list[dict]:
    return [json.loads(x) for x in (workdir / "history.jsonl").read_text().splitlines()]


def tree_digest(folder: Path) -> str:
    """sha256 over every file's relative path and bytes under ``folder``."""
    h = hashlib.sha256()
    for p in sorted(folder.rglob("*")):
        if p.is_file():
            h.update(str(p.relative_to(folder)).encode() + b"\0" + p.read_bytes())
    return h.hexdigest()


def one_line_error(rc: int, err: str) -> str:
    assert rc == 2 and "Traceback" not in err, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    return lines[0]


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    return build_corpus(tmp_path_factory.mktemp("corpus") / "c")


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("cache")


def _no_export(*args, **kwargs):
    """Stands in for loop.export_sample (its generate() compiles a second program)."""


_METRICS = {"loss": 0.5, "mse": 0.5, "laban": 0.0, "grad_norm": 1.0}


def _counting_steps(config, graphdef, *args, **kwargs):
    """Steps that only count, so that the loop's handling of files is tested in a second
    rather than after an XLA compile (the real steps are tested in test_train.py)."""
    def train_step(state, batch, key):
        return dict(state, step=state["step"] + 1), dict(_METRICS)

    def eval_step(params, batch):
        return dict(_METRICS)

    return train_step, eval_step


@pytest.fixture
def no_compile(monkeypatch):
    monkeypatch.setattr(step, "make_steps", _counting_steps)


@pytest.fixture(scope="module")
def small_run(corpus, cache, tmp_path_factory):
    """A workdir of 3 epochs with real checkpoints, config.json and history, made by the
    counting steps: what the tests of resuming need that fail before training."""
    workdir = tmp_path_factory.mktemp("runs") / "small"
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(step, "make_steps", _counting_steps)
        mp.setattr(loop, "export_sample", _no_export)
        loop.train(get_config("tiny", epochs=3, save_every=1), workdir, corpus,
                        cache_dir=cache, progress=False, log=lambda s: None)
    return workdir


# --------------------------------------------------------------------------------------
# SIGKILL, then --resume
# --------------------------------------------------------------------------------------


def train_process(args: list, log: Path, jax_cache: Path) -> subprocess.Popen:
    """``train.py`` as a process. The three processes of the test below compile the same
    programs: JAX's persistent compilation cache lets the later two load them instead."""
    env = {**os.environ, "JAX_COMPILATION_CACHE_DIR": str(jax_cache),
           "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0"}
    with open(log, "ab") as out:
        return subprocess.Popen([sys.executable, str(REPO / "train.py"), *map(str, args)],
                                stdout=out, stderr=subprocess.STDOUT, env=env)


def test_sigkill_mid_run_then_resume_ends_like_an_uninterrupted_run(corpus, cache, tmp_path):
    jax_cache, log = tmp_path / "jax-cache", tmp_path / "train.log"
    common = ["--data", corpus, "--cache", cache, "--no-progress"]
    reference = train_process(["--workdir", tmp_path / "reference", *common, *RUN_FLAGS],
                              log, jax_cache)
    assert reference.wait(600) == 0, log.read_text()[-3000:]

    workdir = tmp_path / "killed"
    proc = train_process(["--workdir", workdir, *common, *RUN_FLAGS], log, jax_cache)
    try:
        deadline = time.monotonic() + 300
        while not complete_epochs(workdir) or complete_epochs(workdir)[-1] < 2:
            assert proc.poll() is None, f"train.py ended first:\n{log.read_text()[-3000:]}"
            assert time.monotonic() < deadline, "no checkpoint of epoch 2 in time"
            time.sleep(0.02)
        proc.send_signal(signal.SIGKILL)
        assert proc.wait(60) == -signal.SIGKILL
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    latest = complete_epochs(workdir)[-1]
    assert 2 <= latest < 6, log.read_text()[-3000:]

    # Make it the worst crash there is: the next epoch's save cut after Orbax wrote its
    # commit marker but before the rename, and history.jsonl cut inside a line.
    root = workdir / "checkpoints"
    half = root / f"{latest + 1}{checkpoint.TMP_SUFFIX}"
    if not half.exists():
        shutil.copytree(root / str(latest), half)
        shutil.rmtree(half / "meta")
    with open(workdir / "history.jsonl", "a") as f:
        f.write('{"epoch": 99, "step": 1, "train_lo')
    assert checkpoint.Bundle.load(workdir).info["epoch"] == latest  # inference ignores it too

    resume_log = tmp_path / "resume.log"
    resumed = train_process(["--resume", "--workdir", workdir, *common], resume_log, jax_cache)
    assert resumed.wait(600) == 0, resume_log.read_text()[-3000:]
    assert f"resuming from epoch {latest} (step {2 * latest})" in resume_log.read_text()
    want, got = read_history(tmp_path / "reference"), read_history(workdir)
    assert [h["epoch"] for h in got] == [1, 2, 3, 4, 5, 6]
    assert [h["params_digest"] for h in got] == [h["params_digest"] for h in want]
    assert complete_epochs(workdir) == [1, 2, 3, 4, 5, 6]
    assert not [p.name for p in root.iterdir() if checkpoint.TMP_SUFFIX in p.name]


# --------------------------------------------------------------------------------------
# A full disk, an unwritable workdir
# --------------------------------------------------------------------------------------

def short_run(workdir: Path, corpus: Path, cache: Path) -> int:
    """Three epochs, a checkpoint after each; the sample is exported only after the last."""
    return train_main(["--data", corpus, "--workdir", workdir, "--cache", cache,
                       "--no-progress", "--config", "tiny", "--epochs", "3", "--save-every",
                       "1", "--export-every", "3"])


def resume_command(workdir: Path, corpus: Path, cache: Path) -> str:
    """The command the one line of a stopped :func:`short_run` names."""
    return shlex.join(["python", "train.py", "--resume", "--workdir", str(workdir), "--data",
                       str(corpus), "--cache", str(cache), "--no-progress"])


def assert_epoch_1_intact(workdir: Path) -> None:
    assert complete_epochs(workdir) == [1]
    assert sorted(p.name for p in (workdir / "checkpoints").iterdir()) == ["1"]
    with checkpointer.Checkpointer(workdir) as ckpt:
        tree, meta = ckpt.restore(1)
    assert meta["info"]["epoch"] == 1 and int(tree["step"]) == 2
    assert [h["epoch"] for h in read_history(workdir)][:1] == [1]


def test_disk_full_inside_a_checkpoint_save(no_compile, corpus, cache, tmp_path, monkeypatch,
                                            capfd):
    real = ocp.JsonCheckpointHandler._save_fn
    calls = []

    async def save_fn(self, item, directory):  # the meta of epoch 2 finds the disk full,
        calls.append(directory)                # while Orbax is writing epoch 2's arrays
        if len(calls) > 1:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return await real(self, item, directory)

    monkeypatch.setattr(ocp.JsonCheckpointHandler, "_save_fn", save_fn)
    workdir = tmp_path / "full"
    rc = short_run(workdir, corpus, cache)
    line = one_line_error(rc, capfd.readouterr().err)
    assert re.fullmatch(rf"error: {workdir}/checkpoints/2: no space left on device \(.* free "
                        rf"on that disk\); training stopped; the checkpoints already saved "
                        rf"are intact \(last: epoch 1\); free some space, then resume with: "
                        rf"{re.escape(resume_command(workdir, corpus, cache))}", line), line
    assert_epoch_1_intact(workdir)  # and epoch 2's partial folder is gone


# train.py with the counting steps, its disk full (a file-size limit) from epoch 2's save on.
_FILLS_AT_EPOCH_2 = """
import runpy, sys
sys.path[:0] = [{tests!r}, {here!r}, {repo!r}]
from conftest import small_disk
from test_faults import _counting_steps, _no_export
from dancejax.training import checkpointer, loop, step
step.make_steps, loop.export_sample = _counting_steps, _no_export
real = checkpointer.Checkpointer.save
def save(self, epoch, state, meta):
    if epoch < 2:
        return real(self, epoch, state, meta)
    with small_disk(64_000):  # a checkpoint of the tiny model: 1.1 MB
        return real(self, epoch, state, meta)
checkpointer.Checkpointer.save = save
sys.argv = [{train!r}, *sys.argv[1:]]
runpy.run_path({train!r}, run_name="__main__")
"""


def test_a_full_disk_in_a_real_save_is_one_line_on_the_terminal(no_compile, corpus, cache,
                                                                 tmp_path, monkeypatch):
    """As a user sees it, a process on a terminal: Orbax's and tensorstore's writes fail in
    their threads, and what absl, asyncio and tensorstore print about it (hundreds of lines,
    on a really full disk too) goes to the workdir's library.log; the terminal gets the one
    line. Then --resume finishes the run."""
    workdir = tmp_path / "full"
    code = _FILLS_AT_EPOCH_2.format(tests=str(REPO / "tests"), here=str(Path(__file__).parent),
                                    repo=str(REPO), train=str(REPO / "train.py"))
    proc = subprocess.run([sys.executable, "-c", code, "--data", str(corpus), "--workdir",
                           str(workdir), "--cache", str(cache), "--no-progress", "--config",
                           "tiny", "--epochs", "3", "--save-every", "1", "--export-every",
                           "3"], capture_output=True, text=True, timeout=300,
                          env={**os.environ, "JAX_PLATFORMS": "cpu"})
    line = one_line_error(proc.returncode, proc.stderr)
    assert re.fullmatch(rf"error: {workdir}/checkpoints/2: file too large for the file system "
                        rf"or for this process's file-size limit, ulimit -f \(.* free on that "
                        rf"disk\); training stopped; the checkpoints already saved are intact "
                        rf"\(last: epoch 1\); free some space, then resume with: python "
                        rf"{re.escape(str(REPO / 'train.py'))} --resume --workdir .*", line), line
    log = (workdir / "library.log").read_text()
    assert "ERROR:absl:" in log and "File too large" in log, log[-2000:]
    assert_epoch_1_intact(workdir)
    monkeypatch.setattr(loop, "export_sample", _no_export)
    assert train_main(["--resume", "--workdir", workdir, "--data", corpus, "--cache", cache,
                       "--no-progress"]) == 0
    assert complete_epochs(workdir) == [1, 2, 3]
    assert [h["epoch"] for h in read_history(workdir)] == [1, 2, 3]


def test_disk_full_when_appending_to_the_history(no_compile, corpus, cache, tmp_path,
                                                 monkeypatch, capfd):
    appends = []

    def full_disk_open(path, mode="r", *args, **kwargs):
        if Path(path).name == "history.jsonl" and "a" in mode:
            appends.append(path)
            if len(appends) > 1:
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return open(path, mode, *args, **kwargs)

    monkeypatch.setattr(workdir_lib, "open", full_disk_open, raising=False)
    workdir = tmp_path / "full"
    line = one_line_error(short_run(workdir, corpus, cache), capfd.readouterr().err)
    assert re.fullmatch(rf"error: {workdir}/history.jsonl: no space left on device \(.* free "
                        rf"on that disk\); training stopped; the checkpoints already saved "
                        rf"are intact \(last: epoch 1\); free some space, then resume with: "
                        rf"{re.escape(resume_command(workdir, corpus, cache))}", line), line
    assert_epoch_1_intact(workdir)


def test_disk_full_in_the_tensorboard_file_stops_with_one_line(no_compile, corpus, cache,
                                                               tmp_path, monkeypatch, capfd):
    """tensorboardX's own writer thread died on a full disk, and the next epoch then waited
    on its queue for ever: the curves are written in the loop's thread."""
    from tensorboardX import record_writer

    real = record_writer.RecordWriter.write
    workdir = tmp_path / "full"

    def write(self, data):  # the disk fills in epoch 2 (recorded in the history first)
        if len(read_history(workdir)) >= 2:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(self, data)

    monkeypatch.setattr(record_writer.RecordWriter, "write", write)
    line = one_line_error(short_run(workdir, corpus, cache), capfd.readouterr().err)
    assert re.fullmatch(rf"error: {workdir}/tb/events\.out\.tfevents\.\S+: no space left on "
                        rf"device \(.* free on that disk\); training stopped; the checkpoints "
                        rf"already saved are intact \(last: epoch 1\); free some space, then "
                        rf"resume with: .*", line), line
    assert_epoch_1_intact(workdir)


def test_a_full_disk_then_resume_ends_like_the_uninterrupted_run(tiny_run, tmp_path,
                                                                  monkeypatch, capfd):
    """conftest's 4-epoch tiny run (saved every 2 epochs), its disk full when epoch 4 is
    saved: Orbax's and tensorstore's real writes fail (past a file-size limit, EFBIG) in
    their threads. One line; then, the space freed, the --resume command it names
    continues and ends with the parameters of the run that was never stopped."""
    real_save = checkpointer.Checkpointer.save

    def save(self, epoch, state, meta):
        if epoch < 4:
            return real_save(self, epoch, state, meta)
        with small_disk(64_000):  # a checkpoint of the tiny model: 1.1 MB
            return real_save(self, epoch, state, meta)

    monkeypatch.setattr(checkpointer.Checkpointer, "save", save)
    workdir = tmp_path / "run"
    rc = train_main(["--data", tiny_run.corpus, "--workdir", workdir, "--cache", tiny_run.cache,
                     "--config", "tiny", "--no-progress"])
    line = one_line_error(rc, capfd.readouterr().err)
    m = re.fullmatch(rf"error: {workdir}/checkpoints/4: file too large for the file system or "
                     rf"for this process's file-size limit, ulimit -f \(.* free on that disk\); "
                     rf"training stopped; the checkpoints already saved are intact \(last: "
                     rf"epoch 2\); free some space, then resume with: (.*)", line)
    assert m, line
    assert sorted(p.name for p in (workdir / "checkpoints").iterdir()) == ["2"]
    monkeypatch.undo()  # the space freed
    command = shlex.split(m.group(1))
    assert command[:3] == ["python", "train.py", "--resume"]
    assert train_main(command[2:]) == 0
    want = [h["params_digest"] for h in tiny_run.history]
    assert [h["params_digest"] for h in read_history(workdir)] == want
    assert complete_epochs(workdir) == [2, 4]


@pytest.mark.parametrize("case", ["parent_is_a_file", "workdir_is_a_file", "not_writable"])
def test_unwritable_workdir_is_one_line_before_any_work(case, corpus, cache, tmp_path,
                                                        monkeypatch, capfd):
    blocker = tmp_path / "blocker"
    blocker.write_text("a file, not a folder")
    workdir, cause = {
        "parent_is_a_file": (blocker / "run", f"cannot create the workdir: {blocker} is a file"),
        "workdir_is_a_file": (blocker, "the workdir exists and is not a folder"),
        "not_writable": (tmp_path / "ro" / "run",
                         f"cannot write the workdir: {tmp_path} is not writable"),
    }[case]
    if case == "not_writable":  # root ignores permissions; the test stands in for them
        monkeypatch.setattr(loop.os, "access", lambda path, mode: False)
    monkeypatch.setattr(loop.dataset_lib, "load_dataset", lambda *a, **k: pytest.fail("loaded"))
    for resume in ([], ["--resume"]):
        line = one_line_error(short_run(workdir, corpus, cache) if not resume else train_main(
            ["--resume", "--workdir", workdir, "--data", corpus]), capfd.readouterr().err)
        assert line == f"error: {workdir}: {cause}"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["blocker"]


# --------------------------------------------------------------------------------------
# Resuming on another corpus
# --------------------------------------------------------------------------------------


def _renamed_joint(root: Path) -> None:
    for clip in root.glob("*/motion/*.bvh"):
        clip.write_bytes(clip.read_bytes().replace(b"LeftLeg", b"RightLeg"))


def _other_skeleton(root: Path) -> None:
    use_two_joint_skeleton(root)  # 2 joints


def _other_genre(root: Path) -> None:
    (root / "indian").rename(root / "tango")


@pytest.mark.parametrize("change,cause", [
    (_renamed_joint, r"joint 3 is 'RightLeg' in the corpus but 'LeftLeg' in the run's "
                     r"skeleton"),
    (_other_skeleton, r"its skeleton has 2 joints, the run's has 4"),
    (_other_genre, r"its genres \(salsa, tango\) differ from the run's \(indian, salsa\)"),
])
def test_resume_on_another_corpus_stops_before_training(change, cause, small_run, cache,
                                                        tmp_path, capfd):
    workdir = shutil.copytree(small_run, tmp_path / "run")
    before = tree_digest(workdir)
    other = build_corpus(tmp_path / "other")
    change(other)
    line = one_line_error(train_main(["--resume-from", "2", "--workdir", workdir, "--data",
                                      other, "--cache", cache]), capfd.readouterr().err)
    assert re.fullmatch(rf"error: {re.escape(str(other))}: does not match the run in "
                        rf"{re.escape(str(workdir))}: {cause}; resume with the run's corpus, "
                        rf"or start a new run in another --workdir", line), line
    assert tree_digest(workdir) == before  # nothing rewritten, nothing set aside


# --------------------------------------------------------------------------------------
# config.json is validated; nothing is unpickled or evaluated
# --------------------------------------------------------------------------------------


def _edit(**changes):
    return lambda d: json.dumps({**d, **changes}).encode()


CORRUPT_CONFIGS = {
    "invalid_json": (lambda d: b'{"lr": 0.001,', r"not valid JSON"),
    "not_an_object": (lambda d: b"[1, 2]", r"config must be a JSON object, got list"),
    "not_utf8": (lambda d: b"\xff\xfe{}", r"unreadable \('utf-8' codec can't decode"),
    "unknown_key": (_edit(learning_rate=0.1), r"unknown config key\(s\): learning_rate"),
    "wrong_type": (_edit(batch_size="two"), r"config key 'batch_size': expected int, got 'two'"),
    "wrong_list": (_edit(encoder_sizes=[32, 1.5]), r"'encoder_sizes': expected int, got 1\.5"),
    "nan": (_edit(lr=float("nan")), r"config key 'lr': expected a finite number, got nan"),
    "bad_value": (_edit(loss="l1"), r"config key 'loss': 'l1' is not one of"),
    "missing_field": (lambda d: json.dumps({k: v for k, v in d.items() if k != "lr"}).encode(),
                      r"missing config key\(s\): lr"),
}


@pytest.mark.parametrize("case", sorted(CORRUPT_CONFIGS))
def test_resume_with_a_corrupt_config_json_is_one_line(case, small_run, corpus, cache,
                                                       tmp_path, monkeypatch, capfd):
    workdir = shutil.copytree(small_run, tmp_path / "run")
    corrupt, cause = CORRUPT_CONFIGS[case]
    cfg = workdir / "config.json"
    cfg.write_bytes(corrupt(json.loads(cfg.read_text())))
    before = tree_digest(workdir)
    monkeypatch.setattr(loop.dataset_lib, "load_dataset", lambda *a, **k: pytest.fail("loaded"))
    line = one_line_error(train_main(["--resume", "--workdir", workdir, "--data", corpus,
                                      "--cache", cache]), capfd.readouterr().err)
    assert line.startswith(f"error: {cfg}: ") and re.search(cause, line), line
    assert tree_digest(workdir) == before


def test_config_json_that_is_a_folder(small_run, corpus, tmp_path, capfd):
    workdir = shutil.copytree(small_run, tmp_path / "run")
    (workdir / "config.json").unlink()
    (workdir / "config.json").mkdir()
    line = one_line_error(train_main(["--resume", "--workdir", workdir, "--data", corpus]),
                          capfd.readouterr().err)
    assert line == f"error: {workdir / 'config.json'}: unreadable (Is a directory)"


def test_no_pickle_and_no_eval_in_the_sources():
    sources = sorted((REPO / "dancejax").rglob("*.py")) + sorted(REPO.glob("*.py"))
    assert len(sources) > 10
    banned = re.compile(r"\bimport\s+(c?pickle|dill|cloudpickle|shelve|marshal)\b|"
                        r"\bfrom\s+(c?pickle|dill|cloudpickle|shelve|marshal)\s+import\b|"
                        r"allow_pickle\s*=\s*True|(?<![\w.])(eval|exec)\s*\(|"
                        r"\byaml\.(unsafe_)?load\s*\(|\btorch\.load\s*\(")
    for path in sources:
        for n, line in enumerate(path.read_text().splitlines(), 1):
            assert not banned.search(line), f"{path.name}:{n}: {line.strip()}"
            if "np.load(" in line:
                assert "allow_pickle=False" in line, f"{path.name}:{n}: say allow_pickle=False"


class _Trap:
    """Unpickling this object would create ``marker``: proof that code ran."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (self.marker,))


def test_a_cache_entry_holding_a_pickle_is_not_unpickled(tmp_path):
    song = build_corpus(tmp_path / "c") / "salsa" / "music" / "song0.wav"
    cache, marker = tmp_path / "cache", tmp_path / "code-ran"
    want = clips.song_features(song, 30.0, cache)
    (entry,) = cache.iterdir()
    np.savez(entry, features=np.array([_Trap(marker)], dtype=object))  # a pickle inside
    got = clips.song_features(song, 30.0, cache)  # refused, so recomputed
    assert not marker.exists()
    np.testing.assert_array_equal(got, want)
