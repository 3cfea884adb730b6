"""A training run's folder: what may be written there, when, and how a run resumes.

Layout::

    workdir/config.json        the run's config (a workdir belongs to one run)
    workdir/pairing.json       which song was paired with which clip, at what offset
    workdir/history.jsonl      one line per epoch: losses, lr, seconds, params_digest
    workdir/checkpoints/N/     Orbax checkpoint of epoch N (+ config, skeleton, stats)
    workdir/samples/           validation predictions as BVH, every export_every epochs
    workdir/tb/                TensorBoard event files
    workdir/library.log        what Orbax and the libraries under it printed while a
                               checkpoint was saved (a failed save's tracebacks)
    workdir/discarded/<time>/  later epochs set aside when a run restarts from an earlier one

The rules: nothing is created before the corpus has loaded; another run's workdir is
refused unless ``force``; a restart from epoch N moves (never deletes) the later epochs;
a resumed run must be fed the corpus it was trained on; a run stopped by a full disk
(:class:`dancejax.core.io.DiskFullError`, naming the file) keeps every checkpoint it saved, and
``--resume`` continues it once there is room.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Callable
from pathlib import Path

from dancejax.core import config as config_lib, io
from dancejax.core.config import Config
from dancejax.core.errors import DancejaxError
from dancejax.nn import checkpoint
from dancejax.corpus import dataset as dataset_lib
from dancejax.training import checkpointer

__all__ = ["TrainError", "append_history", "check_fresh", "check_resume_corpus", "check_writable",
           "read_history", "resume_config", "set_aside_later_epochs", "write_run_files"]

HISTORY = "history.jsonl"


class TrainError(DancejaxError, RuntimeError):
    """Training cannot go on; the message says why and what is safe on disk. ``resumable``:
    a stop (a full disk, a vanished folder) that ``--resume`` continues once its cause is
    mended, from a checkpoint that is there."""

    def __init__(self, message: str, *, resumable: bool = False):
        super().__init__(message)
        self.resumable = resumable


def check_writable(workdir: Path) -> None:
    """Fail early (before the slow corpus loading) when ``workdir`` cannot be a folder to
    write in: it is a file, a file is where a parent folder should be, or it is not
    writable. Creates nothing."""
    if workdir.exists() and not workdir.is_dir():
        raise TrainError(f"{workdir}: the workdir exists and is not a folder")
    existing = workdir
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise TrainError(f"{workdir}: cannot create the workdir: {existing} is a file")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise TrainError(f"{workdir}: cannot write the workdir: {existing} is not writable")


def read_history(workdir: Path) -> list[dict]:
    """The records of ``history.jsonl``. A last line cut short (the process was killed while
    writing it) is dropped; any other unreadable line is an error."""
    path = workdir / HISTORY
    if not path.exists():
        return []
    lines = [x for x in path.read_text(encoding="utf-8", errors="replace").splitlines()
             if x.strip()]
    records = []
    for i, line in enumerate(lines):
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            record = None
        if not (isinstance(record, dict) and isinstance(record.get("epoch"), int)):
            if i == len(lines) - 1:
                break
            raise TrainError(f"{path}: line {i + 1} is not an epoch record; the history is "
                             f"damaged (move it away to resume without it)")
        records.append(record)
    return records


def append_history(workdir: Path, record: dict) -> None:
    """One line more in ``history.jsonl`` (a line cut by a full disk or a kill is dropped
    when it is read: :func:`read_history`); a full disk is
    :class:`dancejax.core.io.DiskFullError` naming the file."""
    path = workdir / HISTORY
    with io.disk_full(path), open(path, "a") as f:
        f.write(json.dumps(record) + "\n")


def check_resume_corpus(workdir: Path, epoch: int, dataset: dataset_lib.Dataset,
                        data_root: str | os.PathLike) -> None:
    """A resumed run must be fed the corpus it was trained on: the same skeleton (joint
    names and hierarchy) and the same genres as its checkpoint of ``epoch``."""
    with checkpointer.Checkpointer(workdir) as ckpt:
        run = checkpoint.Bundle.from_meta(ckpt.meta(epoch))
    names, corpus_names = list(run.skeleton.names), list(dataset.skeleton.names)
    where = f"{data_root}: does not match the run in {workdir}"
    fix = "resume with the run's corpus, or start a new run in another --workdir"
    if len(corpus_names) != len(names):
        raise TrainError(f"{where}: its skeleton has {len(corpus_names)} joints, the run's "
                         f"has {len(names)}; {fix}")
    for j, (a, b) in enumerate(zip(corpus_names, names)):
        if a != b:
            raise TrainError(f"{where}: joint {j} is {a!r} in the corpus but {b!r} in the "
                             f"run's skeleton; {fix}")
    if dataset.skeleton.parents != run.skeleton.parents:
        raise TrainError(f"{where}: the joint hierarchy (parents) differs; {fix}")
    if tuple(dataset.genres) != run.genres:
        raise TrainError(f"{where}: its genres ({', '.join(dataset.genres)}) differ from the "
                         f"run's ({', '.join(run.genres)}); {fix}")


def resume_config(workdir: Path, *, resume_from: int | None = None, epochs: int | None = None,
                  lr: float | None = None) -> tuple[Config, int]:
    """The stored config of the run in ``workdir`` (with ``epochs``/``lr`` replaced if given)
    and the epoch to restart from: ``resume_from``, else the latest complete checkpoint."""
    cfg_path = workdir / "config.json"
    if not cfg_path.exists():
        raise TrainError(f"{workdir}: nothing to resume (no config.json)")
    run_config = config_lib.read(cfg_path)
    saved = checkpointer.Checkpointer(workdir).epochs()
    if not saved:
        raise TrainError(f"{workdir}: nothing to resume (no complete checkpoint)")
    start = saved[-1] if resume_from is None else resume_from
    if start not in saved:
        raise TrainError(f"{workdir}: no checkpoint of epoch {start}; saved epochs: "
                         f"{', '.join(map(str, saved))}")
    if epochs is not None:
        run_config = run_config.replace(epochs=epochs)
    if lr is not None:
        run_config = run_config.replace(lr=lr)
    return run_config, start


def set_aside_later_epochs(workdir: Path, ckpt: checkpointer.Checkpointer, epoch: int,
                           log: Callable[[str], None]) -> None:
    """Restarting from ``epoch`` makes later checkpoints another timeline: move them (and the
    history) to ``workdir/discarded/<time>/`` rather than delete or overwrite them."""
    later = [e for e in ckpt.epochs() if e > epoch]
    if not later:
        return
    dest = workdir / "discarded" / time.strftime("%Y%m%d-%H%M%S")
    (dest / "checkpoints").mkdir(parents=True, exist_ok=True)
    for e in later:
        os.replace(ckpt.step_dir(e), dest / "checkpoints" / str(e))
    if (workdir / HISTORY).exists():
        io.write_text(dest / HISTORY, (workdir / HISTORY).read_text(), overwrite=True)
    ckpt.reload()
    log(f"restarting from epoch {epoch}: later checkpoints ({', '.join(map(str, later))}) "
        f"moved to {dest}")


def check_fresh(workdir: Path, config: Config, *, force: bool) -> None:
    """A workdir holds one run: another run's config or checkpoints there is an error unless
    ``force``, which clears the old checkpoints, samples and history first."""
    cfg_path = workdir / "config.json"
    has_ckpt = (workdir / "checkpoints").exists() and bool(
        checkpointer.Checkpointer(workdir).epochs())
    if not force:
        if has_ckpt or (cfg_path.exists() and cfg_path.read_text() != config_lib.dumps(config)):
            raise TrainError(f"{workdir}: holds another run (config.json or checkpoints); use "
                             f"--resume to continue it, --force to start over, or another "
                             f"--workdir")
        return
    for name in ("checkpoints", "samples", "tb"):
        shutil.rmtree(workdir / name, ignore_errors=True)
    (workdir / HISTORY).unlink(missing_ok=True)


def write_run_files(workdir: Path, config: Config, dataset: dataset_lib.Dataset,
                    history: list[dict]) -> None:
    """``config.json``, ``pairing.json`` and the history kept so far, each written whole."""
    io.write_text(workdir / "config.json", config_lib.dumps(config), overwrite=True)
    io.write_text(workdir / "pairing.json",
                  json.dumps(dataset_lib.pairing_table(dataset), indent=1) + "\n", overwrite=True)
    io.write_text(workdir / HISTORY, "".join(json.dumps(h) + "\n" for h in history),
                  overwrite=True)
