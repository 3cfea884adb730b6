"""A run's checkpoints: the whole training state (parameters, optimizer state, step) as
Orbax arrays beside the model's meta, one folder per saved epoch
(``<workdir>/checkpoints/<epoch>/``, the layout of :mod:`dancejax.nn.checkpoint`), and
:func:`params_digest`, the fingerprint of a run's parameters in ``history.jsonl``.

A save is synchronous from the caller's view and leaves nothing behind when it fails
(a full disk, say): its writer threads are waited for and its partial folder removed; what
Orbax and the libraries under it print meanwhile goes to ``<workdir>/library.log``
(:data:`LIBRARY_LOG`), not to the terminal.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import threading
from pathlib import Path
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp

from dancejax.core import errors, io
from dancejax.core.library_output import join_new_threads, library_output
from dancejax.nn.checkpoint import (CHECKPOINTS_DIR, CheckpointError, META_FILE, META_ITEM,
                                    STATE_ITEM, TMP_SUFFIX, absolute, check_epoch, checked_meta,
                                    complete_epochs, is_complete, read_meta)

__all__ = ["Checkpointer", "LIBRARY_LOG", "params_digest"]

LIBRARY_LOG = "library.log"  # in a workdir: what Orbax printed while saving


class Checkpointer:
    """All epochs of one run, under ``<workdir>/checkpoints/<epoch>/``.

    Saves are synchronous from the caller's view: :meth:`save` returns once the epoch is
    committed on disk. Use as a context manager, or call :meth:`close`.
    """

    def __init__(self, workdir: str | os.PathLike):
        self.workdir = absolute(workdir)
        self.directory = self.workdir / CHECKPOINTS_DIR
        try:
            with io.disk_full(self.directory):
                self.directory.mkdir(parents=True, exist_ok=True)
        except io.DiskFullError:
            raise
        except OSError as e:
            raise CheckpointError(f"{self.directory}: cannot create "
                                  f"({errors.one_line(e, 300)})") from None
        # cleanup_tmp_directories stays False: another process (a sampler, a second
        # Checkpointer) must never delete a save that is in progress. Orbax removes a stale
        # tmp folder of the same epoch itself before it saves that epoch again.
        options = ocp.CheckpointManagerOptions(max_to_keep=None, create=True,
                                               cleanup_tmp_directories=False)
        self._manager = ocp.CheckpointManager(
            self.directory, options=options,
            item_handlers={STATE_ITEM: ocp.StandardCheckpointHandler(),
                           META_ITEM: ocp.JsonCheckpointHandler(META_FILE)})

    def __enter__(self) -> "Checkpointer":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def close(self) -> None:
        """Waits for any save in flight and releases Orbax's threads."""
        self._manager.close()

    def reload(self) -> None:
        """Re-read the checkpoint folder (after checkpoints were moved away by hand)."""
        self._manager.reload()

    def step_dir(self, epoch: int) -> Path:
        """The folder of ``epoch`` (complete or not)."""
        return self.directory / str(check_epoch(epoch))

    def epochs(self) -> list[int]:
        """Complete checkpoints only, ascending (re-read from disk on every call)."""
        return complete_epochs(self.directory)

    def latest(self) -> int | None:
        """The highest complete epoch, or None."""
        epochs = self.epochs()
        return epochs[-1] if epochs else None

    def save(self, epoch: int, state: Any, meta: dict[str, Any]) -> Path:
        """Save ``state`` (a pytree of arrays) and ``meta`` (:meth:`Bundle.meta`) as
        ``epoch``; returns the step folder once it is committed.

        Raises CheckpointError if the epoch exists already, the meta is invalid or the save
        fails; :class:`dancejax.core.io.DiskFullError` (an OSError naming the step folder and
        the space left) if it failed for a full disk. A failed save leaves nothing behind: its
        writer threads are waited for and its partial folder is removed; earlier epochs are
        never touched. What Orbax prints meanwhile goes to ``<workdir>/library.log``, not
        to the terminal (:func:`dancejax.core.library_output.library_output`).
        """
        epoch = check_epoch(epoch)
        step_dir = self.step_dir(epoch)
        meta = checked_meta(meta)
        if step_dir.exists():
            state_word = "exists already" if is_complete(step_dir) else (
                "exists but is incomplete; remove it to save again")
            raise CheckpointError(f"{step_dir}: epoch {epoch} {state_word}")
        args = ocp.args.Composite(**{STATE_ITEM: ocp.args.StandardSave(state),
                                     META_ITEM: ocp.args.JsonSave(meta)})
        threads_before = set(threading.enumerate())
        failure: Exception | None = None
        with library_output(self.workdir / LIBRARY_LOG) as failed:
            try:
                # force: save even when a higher epoch exists (Orbax would skip it silently).
                saved = self._manager.save(epoch, args=args, force=True)
                self._manager.wait_until_finished()
            except Exception as e:  # Orbax raises many types, some from its commit thread
                failure = e
            if failure is not None or not saved or not is_complete(step_dir):
                failed()
                self._discard_failed_save(epoch, threads_before)
        if failure is not None:
            full = io.full_disk_errno(failure)
            if full is not None:
                raise io.DiskFullError(step_dir, full) from failure
            raise CheckpointError(f"{step_dir}: save failed "
                                  f"({errors.one_line(failure, 300)})") from failure
        if not saved or not is_complete(step_dir):
            raise CheckpointError(f"{step_dir}: save of epoch {epoch} did not complete")
        return step_dir

    def _discard_failed_save(self, epoch: int, threads_before: set[threading.Thread],
                             timeout_s: float = 60.0) -> None:
        """After a failed save of ``epoch``: wait for the save's writer threads, then remove
        what it wrote. When one item fails, Orbax raises at once while the threads writing
        the other items go on (measured with orbax-checkpoint 0.12: ~0.1 s for a small
        state); removing the folder under them would race. The folders are this save's
        own: ``save`` refused to start when the epoch's folder existed."""
        join_new_threads(threads_before, timeout_s)
        for leftover in (self.directory / f"{epoch}{TMP_SUFFIX}", self.step_dir(epoch)):
            if leftover.is_dir() and not is_complete(leftover):
                shutil.rmtree(leftover, ignore_errors=True)

    def meta(self, epoch: int) -> dict[str, Any]:
        """The validated meta of a complete ``epoch`` (no arrays are read)."""
        epoch = check_epoch(epoch)
        if epoch not in self.epochs():
            raise CheckpointError(f"{self.step_dir(epoch)}: no complete checkpoint for "
                                  f"epoch {epoch}")
        return read_meta(self.step_dir(epoch))

    def restore(self, epoch: int, target: Any = None) -> tuple[Any, dict[str, Any]]:
        """``(state, meta)`` of ``epoch``, bit for bit.

        ``target``: a pytree like the saved state, of concrete arrays or
        ``jax.ShapeDtypeStruct``; structure, dtypes (and shardings, if given) come back as
        in it. Without a target, nested dicts of arrays as Orbax's metadata describes them.
        """
        epoch = check_epoch(epoch)
        epochs = self.epochs()
        step_dir = self.step_dir(epoch)
        if epoch not in epochs:
            available = ", ".join(map(str, epochs)) or "none"
            raise CheckpointError(f"{step_dir}: no complete checkpoint for epoch {epoch}; "
                                  f"available epochs: {available}")
        meta = read_meta(step_dir)
        if target is None:
            item = ocp.args.StandardRestore()
        else:
            item = ocp.args.StandardRestore(jax.tree.map(ocp.utils.to_shape_dtype_struct,
                                                         target))
        try:
            restored = self._manager.restore(epoch,
                                             args=ocp.args.Composite(**{STATE_ITEM: item}))
        except Exception as e:  # structure mismatch, corrupt array files, ...
            raise CheckpointError(f"{step_dir}: restore failed ({errors.one_line(e, 300)})") from e
        return restored[STATE_ITEM], meta


def params_digest(tree: Any) -> str:
    """sha256 hex of a pytree's arrays: leaves in sorted key-path order, each hashed as its
    key path, dtype name, shape and contiguous little-endian bytes.

    Independent of dict insertion order and of device; changes with any bit of any leaf.
    Key paths count, so compare like with like: plain nested dicts (e.g. from
    ``nnx.State.to_pure_dict()`` or :meth:`dancejax.nn.checkpoint.Bundle.load`), not an
    ``nnx.State`` against a dict.
    """
    leaves = jax.tree_util.tree_flatten_with_path(tree)[0]
    h = hashlib.sha256()
    for key, leaf in sorted(((jax.tree_util.keystr(p), x) for p, x in leaves),
                            key=lambda kv: kv[0]):
        arr = np.ascontiguousarray(np.asarray(leaf))
        if arr.dtype.byteorder == ">":
            arr = arr.astype(arr.dtype.newbyteorder("<"))
        header = json.dumps([key, arr.dtype.name, list(arr.shape)])
        h.update(len(header).to_bytes(8, "little") + header.encode())
        h.update(arr.tobytes())
    return h.hexdigest()
