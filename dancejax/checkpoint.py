"""Checkpoints: Orbax arrays plus a JSON ``meta`` that alone rebuilds the model.

Layout of a workdir (one step directory per saved epoch; all are kept)::

    <workdir>/checkpoints/<epoch>/state/...           training state, Orbax PyTree (OCDBT)
    <workdir>/checkpoints/<epoch>/meta/meta.json      config, skeleton, stats, genres, info
    <workdir>/checkpoints/<epoch>/commit_success.txt  written by Orbax at commit

An exported inference checkpoint is one folder of the same shape with ``params/`` in
place of ``state/``::

    <path>/params/...   <path>/meta/meta.json   <path>/commit_success.txt

``meta`` is plain JSON (see :func:`make_meta`); the normalisation statistics are nested
lists of float32 values, which round-trip exactly through JSON. No pickle anywhere.

Incomplete checkpoints. Orbax 0.12 writes a step into ``<epoch>.orbax-checkpoint-tmp``,
writes ``commit_success.txt`` into it and then renames it to ``<epoch>`` (an atomic rename
on a local file system). A save killed part-way leaves the ``*.orbax-checkpoint-tmp``
folder behind. Here a checkpoint counts as complete only if its folder name is a plain
integer (no tmp suffix) *and* it holds ``commit_success.txt``; anything else is never
listed, restored or loaded.

Every failure a user can cause (missing path, not a checkpoint, corrupt or invalid meta,
missing epoch, existing export folder) raises :class:`CheckpointError` with a one-line
message that names the path.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import threading
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

import jax
import numpy as np
import orbax.checkpoint as ocp

from dancejax import config as config_lib
from dancejax.config import Config

CHECKPOINTS_DIR = "checkpoints"
STATE_ITEM = "state"  # full training state, in <workdir>/checkpoints/<epoch>/
PARAMS_ITEM = "params"  # params only, in an exported folder
META_ITEM = "meta"
META_FILE = "meta.json"
META_FORMAT = "dancejax-checkpoint/1"
# Orbax 0.12 names (orbax/checkpoint/_src/path/atomicity_types.py): the suffix of a step
# folder that is still being written, and the marker written just before the rename.
TMP_SUFFIX = ocp.step.TMP_DIR_SUFFIX  # ".orbax-checkpoint-tmp"
COMMIT_FILE = "commit_success.txt"

STATS_KEYS = ("audio_mean", "audio_std", "root_mean", "root_std", "seed_poses")
_META_KEYS = ("format", "config", "skeleton", "stats", "genres", "info")
_EPOCH_NAME = re.compile(r"(0|[1-9][0-9]*)")


class CheckpointError(ValueError):
    """A checkpoint that cannot be written, found or read; the message names the path."""


def _one_line(e: BaseException) -> str:
    text = " ".join(str(e).split()) or type(e).__name__
    return text if len(text) <= 300 else text[:297] + "..."


def _abspath(path: str | os.PathLike) -> Path:
    # Orbax needs absolute paths; a relative one fails late, in a background thread.
    return Path(os.path.abspath(os.path.expanduser(os.fspath(path))))


def _check_epoch(epoch: Any) -> int:
    if isinstance(epoch, bool) or not isinstance(epoch, (int, np.integer)) or epoch < 0:
        raise CheckpointError(f"epoch must be a non-negative int, got {epoch!r}")
    return int(epoch)


def _is_complete(step_dir: Path) -> bool:
    """True for a committed checkpoint folder (see the module docstring)."""
    return (TMP_SUFFIX not in step_dir.name and step_dir.is_dir()
            and (step_dir / COMMIT_FILE).is_file())


def _complete_epochs(root: Path) -> list[int]:
    if not root.is_dir():
        return []
    return sorted(int(p.name) for p in root.iterdir()
                  if _EPOCH_NAME.fullmatch(p.name) and _is_complete(p))


# --- meta -------------------------------------------------------------------------------


def _json_ready(value: Any, what: str) -> Any:
    """``value`` as pure JSON types (tuples become lists); rejects NaN and non-JSON types."""
    try:
        return json.loads(json.dumps(value, allow_nan=False))
    except (TypeError, ValueError) as e:
        where = f"meta {what}" if what else "meta"
        raise CheckpointError(f"{where} is not JSON-ready: {_one_line(e)}") from None


def make_meta(config: Config, skeleton_dict: Mapping[str, Any],
              stats: Mapping[str, np.ndarray], genres: Sequence[str],
              info: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The JSON-ready ``meta`` saved with every checkpoint; validated by :func:`parse_meta`.

    Args:
      config: the run's Config.
      skeleton_dict: ``Skeleton.to_dict()``, any JSON object.
      stats: float arrays ``audio_mean (A,)``, ``audio_std (A,)``, ``root_mean (3,)``,
        ``root_std (3,)``, ``seed_poses (G, J, 4)``; stored as nested lists of float32.
      genres: the G genre names, genre id = index.
      info: free-form JSON object (epoch, data digest, ...).
    """
    if not isinstance(config, Config):
        raise CheckpointError(f"meta config must be a Config, got {type(config).__name__}")
    if not isinstance(stats, Mapping):
        raise CheckpointError(f"meta stats must be a dict, got {type(stats).__name__}")
    lists = {}
    for name, value in stats.items():
        arr = np.asarray(value)
        if not np.issubdtype(arr.dtype, np.floating):
            raise CheckpointError(f"meta stats {name!r}: expected float32, got {arr.dtype}")
        lists[name] = arr.astype(np.float32).tolist()
    meta = {
        "format": META_FORMAT,
        "config": json.loads(config_lib.dumps(config)),
        "skeleton": _json_ready(dict(skeleton_dict) if isinstance(skeleton_dict, Mapping)
                                else skeleton_dict, "skeleton"),
        "stats": _json_ready(lists, "stats"),
        "genres": _json_ready(list(genres) if not isinstance(genres, str) else genres,
                              "genres"),
        "info": _json_ready({} if info is None else info, "info"),
    }
    parse_meta(meta)
    return meta


def parse_meta(meta: Any) -> tuple[Config, dict[str, Any], dict[str, np.ndarray],
                                   list[str], dict[str, Any]]:
    """Validate ``meta`` -> ``(config, skeleton_dict, stats, genres, info)``.

    ``stats`` values come back as float32 NumPy arrays. Raises CheckpointError on missing
    or unknown keys, wrong types, non-finite stats or shapes that disagree with each other
    or with the config (A == audio_dim, G == num_genres == len(genres), J == num_joints).
    """
    if not isinstance(meta, dict):
        raise CheckpointError(f"meta must be a JSON object, got {type(meta).__name__}")
    missing = [k for k in _META_KEYS if k not in meta]
    unknown = sorted(set(meta) - set(_META_KEYS))
    if missing or unknown:
        raise CheckpointError("meta: " + "; ".join(
            ([f"missing key(s) {', '.join(missing)}"] if missing else [])
            + ([f"unknown key(s) {', '.join(unknown)}"] if unknown else [])))
    if meta["format"] != META_FORMAT:
        raise CheckpointError(f"meta format {meta['format']!r} is not {META_FORMAT!r}")
    try:
        config = config_lib.loads(json.dumps(meta["config"]), "meta config")
    except (config_lib.ConfigError, TypeError, ValueError) as e:
        raise CheckpointError(_one_line(e)) from None
    skeleton = meta["skeleton"]
    if not isinstance(skeleton, dict):
        raise CheckpointError(f"meta skeleton must be a JSON object, got "
                              f"{type(skeleton).__name__}")
    genres = meta["genres"]
    if (not isinstance(genres, list) or not genres
            or not all(isinstance(g, str) and g for g in genres)
            or len(set(genres)) != len(genres)):
        raise CheckpointError(f"meta genres must be a non-empty list of distinct names, "
                              f"got {genres!r}"[:300])
    info = meta["info"]
    if not isinstance(info, dict):
        raise CheckpointError(f"meta info must be a JSON object, got {type(info).__name__}")
    stats = _parse_stats(meta["stats"])
    a, g, j = config.audio_dim, len(genres), config.num_joints
    expected = {"audio_mean": (a,), "audio_std": (a,), "root_mean": (3,), "root_std": (3,),
                "seed_poses": (g, j, 4)}
    for name, shape in expected.items():
        if stats[name].shape != shape:
            raise CheckpointError(f"meta stats {name!r}: shape {stats[name].shape}, expected "
                                  f"{shape} (audio_dim={a}, genres={g}, num_joints={j})")
    if config.num_genres != g:
        raise CheckpointError(f"meta: config num_genres={config.num_genres} but "
                              f"{g} genre name(s)")
    return config, skeleton, stats, list(genres), info


def _parse_stats(raw: Any) -> dict[str, np.ndarray]:
    if not isinstance(raw, dict):
        raise CheckpointError(f"meta stats must be a JSON object, got {type(raw).__name__}")
    missing = [k for k in STATS_KEYS if k not in raw]
    unknown = sorted(set(raw) - set(STATS_KEYS))
    if missing or unknown:
        raise CheckpointError("meta stats: " + "; ".join(
            ([f"missing key(s) {', '.join(missing)}"] if missing else [])
            + ([f"unknown key(s) {', '.join(unknown)}"] if unknown else [])))
    stats = {}
    for name in STATS_KEYS:
        try:
            arr = np.asarray(raw[name], dtype=np.float64)  # ragged or non-numeric -> error
        except (TypeError, ValueError) as e:
            raise CheckpointError(f"meta stats {name!r}: not a numeric array "
                                  f"({_one_line(e)})") from None
        if not np.all(np.isfinite(arr)):
            raise CheckpointError(f"meta stats {name!r}: has non-finite values")
        # float32 -> Python float -> JSON -> float64 -> float32 is exact.
        stats[name] = arr.astype(np.float32)
    return stats


def _read_meta(ckpt_dir: Path) -> dict[str, Any]:
    """The validated meta JSON of one checkpoint folder (a step folder or an export)."""
    path = ckpt_dir / META_ITEM / META_FILE
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise CheckpointError(f"{path}: missing; {ckpt_dir} is not a dancejax "
                              f"checkpoint") from None
    except (OSError, UnicodeDecodeError) as e:
        raise CheckpointError(f"{path}: unreadable ({_one_line(e)})") from None
    try:
        meta = json.loads(text)
    except json.JSONDecodeError as e:
        raise CheckpointError(f"{path}: corrupt meta, not valid JSON ({e})") from None
    try:
        parse_meta(meta)
    except CheckpointError as e:
        raise CheckpointError(f"{path}: {e}") from None
    return meta


def _checked_meta(meta: Any) -> dict[str, Any]:
    meta = _json_ready(meta, "")
    parse_meta(meta)
    return meta


# --- training checkpoints ---------------------------------------------------------------


class Checkpointer:
    """All epochs of one run, under ``<workdir>/checkpoints/<epoch>/``.

    Saves are synchronous from the caller's view: :meth:`save` returns once the epoch is
    committed on disk. Use as a context manager, or call :meth:`close`.
    """

    def __init__(self, workdir: str | os.PathLike):
        self.workdir = _abspath(workdir)
        self.directory = self.workdir / CHECKPOINTS_DIR
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise CheckpointError(f"{self.directory}: cannot create ({_one_line(e)})") from None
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
        return self.directory / str(_check_epoch(epoch))

    def epochs(self) -> list[int]:
        """Complete checkpoints only, ascending (re-read from disk on every call)."""
        return _complete_epochs(self.directory)

    def latest(self) -> int | None:
        """The highest complete epoch, or None."""
        epochs = self.epochs()
        return epochs[-1] if epochs else None

    def save(self, epoch: int, state: Any, meta: dict[str, Any]) -> Path:
        """Save ``state`` (a pytree of arrays) and ``meta`` (see :func:`make_meta`) as
        ``epoch``; returns the step folder once it is committed.

        Raises CheckpointError if the epoch exists already, the meta is invalid or the save
        fails (a full disk, say). A failed save leaves nothing behind: its writer threads are
        waited for and its partial folder is removed; earlier epochs are never touched.
        """
        epoch = _check_epoch(epoch)
        step_dir = self.step_dir(epoch)
        meta = _checked_meta(meta)
        if step_dir.exists():
            state_word = "exists already" if _is_complete(step_dir) else (
                "exists but is incomplete; remove it to save again")
            raise CheckpointError(f"{step_dir}: epoch {epoch} {state_word}")
        args = ocp.args.Composite(**{STATE_ITEM: ocp.args.StandardSave(state),
                                     META_ITEM: ocp.args.JsonSave(meta)})
        threads_before = set(threading.enumerate())
        try:
            # force: save even when a higher epoch exists (Orbax would skip it silently).
            saved = self._manager.save(epoch, args=args, force=True)
            self._manager.wait_until_finished()
        except Exception as e:  # Orbax raises many types, some from its commit thread
            self._discard_failed_save(epoch, threads_before)
            raise CheckpointError(f"{step_dir}: save failed ({_one_line(e)})") from e
        if not saved or not _is_complete(step_dir):
            self._discard_failed_save(epoch, threads_before)
            raise CheckpointError(f"{step_dir}: save of epoch {epoch} did not complete")
        return step_dir

    def _discard_failed_save(self, epoch: int, threads_before: set[threading.Thread],
                             timeout_s: float = 60.0) -> None:
        """After a failed save of ``epoch``: wait for the save's writer threads, then remove
        what it wrote. When one item fails, Orbax raises at once while the threads writing
        the other items go on (measured with orbax-checkpoint 0.12: ~0.1 s for a small
        state); removing the folder under them would race. The folders are this save's
        own: ``save`` refused to start when the epoch's folder existed."""
        deadline = time.monotonic() + timeout_s
        for thread in set(threading.enumerate()) - threads_before:
            thread.join(max(deadline - time.monotonic(), 0.0))
        for leftover in (self.directory / f"{epoch}{TMP_SUFFIX}", self.step_dir(epoch)):
            if leftover.is_dir() and not _is_complete(leftover):
                shutil.rmtree(leftover, ignore_errors=True)

    def meta(self, epoch: int) -> dict[str, Any]:
        """The validated meta of a complete ``epoch`` (no arrays are read)."""
        epoch = _check_epoch(epoch)
        if epoch not in self.epochs():
            raise CheckpointError(f"{self.step_dir(epoch)}: no complete checkpoint for "
                                  f"epoch {epoch}")
        return _read_meta(self.step_dir(epoch))

    def restore(self, epoch: int, target: Any = None) -> tuple[Any, dict[str, Any]]:
        """``(state, meta)`` of ``epoch``, bit for bit.

        ``target``: a pytree like the saved state, of concrete arrays or
        ``jax.ShapeDtypeStruct``; structure, dtypes (and shardings, if given) come back as
        in it. Without a target, nested dicts of arrays as Orbax's metadata describes them.
        """
        epoch = _check_epoch(epoch)
        epochs = self.epochs()
        step_dir = self.step_dir(epoch)
        if epoch not in epochs:
            available = ", ".join(map(str, epochs)) or "none"
            raise CheckpointError(f"{step_dir}: no complete checkpoint for epoch {epoch}; "
                                  f"available epochs: {available}")
        meta = _read_meta(step_dir)
        if target is None:
            item = ocp.args.StandardRestore()
        else:
            item = ocp.args.StandardRestore(jax.tree.map(ocp.utils.to_shape_dtype_struct,
                                                         target))
        try:
            restored = self._manager.restore(epoch,
                                             args=ocp.args.Composite(**{STATE_ITEM: item}))
        except Exception as e:  # structure mismatch, corrupt array files, ...
            raise CheckpointError(f"{step_dir}: restore failed ({_one_line(e)})") from e
        return restored[STATE_ITEM], meta


# --- inference export and loading --------------------------------------------------------


def _is_dancejax_checkpoint(path: Path) -> bool:
    return (path / META_ITEM / META_FILE).is_file() and any(
        (path / item).is_dir() for item in (STATE_ITEM, PARAMS_ITEM))


def export(path: str | os.PathLike, params: Any, meta: dict[str, Any], *,
           overwrite: bool = False) -> Path:
    """Write a params-only inference checkpoint folder at ``path``; returns its path.

    It is written to a temporary sibling folder, then renamed into place. An existing
    non-empty ``path`` is refused unless ``overwrite=True``, and even then only if it is a
    dancejax checkpoint (so a typo cannot delete an unrelated folder).
    """
    path = _abspath(path)
    meta = _checked_meta(meta)
    if path.exists() or path.is_symlink():
        if not path.is_dir():
            raise CheckpointError(f"{path}: exists and is not a folder")
        nonempty = any(path.iterdir())
        if nonempty and not overwrite:
            raise CheckpointError(f"{path}: exists and is not empty; pass overwrite=True")
        if nonempty and not _is_dancejax_checkpoint(path):
            raise CheckpointError(f"{path}: exists and is not a dancejax checkpoint; "
                                  f"refusing to overwrite it")
    tmp = path.parent / f".{path.name}.export-tmp-{os.getpid()}"
    old = path.parent / f".{path.name}.export-old-{os.getpid()}"
    for leftover in (tmp, old):
        if leftover.exists():
            shutil.rmtree(leftover)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        handler = ocp.CompositeCheckpointHandler(**{
            PARAMS_ITEM: ocp.StandardCheckpointHandler(),
            META_ITEM: ocp.JsonCheckpointHandler(META_FILE)})
        with ocp.Checkpointer(handler) as checkpointer:  # synchronous
            checkpointer.save(tmp, args=ocp.args.Composite(**{
                PARAMS_ITEM: ocp.args.StandardSave(params),
                META_ITEM: ocp.args.JsonSave(meta)}))
        if path.exists():
            path.rename(old)
        tmp.rename(path)
    except Exception as e:
        raise CheckpointError(f"{path}: export failed ({_one_line(e)})") from e
    finally:
        for leftover in (tmp, old):
            if leftover.exists():
                shutil.rmtree(leftover, ignore_errors=True)
    return path


def _resolve(path: Path) -> Path:
    """The checkpoint folder that ``path`` (export, step, checkpoints folder, workdir) means."""
    if not path.exists():
        raise CheckpointError(f"{path}: no such file or folder")
    if not path.is_dir():
        raise CheckpointError(f"{path}: not a checkpoint (not a folder)")
    if TMP_SUFFIX in path.name:
        raise CheckpointError(f"{path}: incomplete checkpoint (its save never committed)")
    if (path / META_ITEM).is_dir() or any((path / i).is_dir() for i in (STATE_ITEM,
                                                                          PARAMS_ITEM)):
        if not (path / COMMIT_FILE).is_file():
            raise CheckpointError(f"{path}: incomplete checkpoint (no {COMMIT_FILE})")
        return path
    root = path / CHECKPOINTS_DIR if (path / CHECKPOINTS_DIR).is_dir() else path
    names = [p.name for p in root.iterdir()]
    looks_like_root = root.name == CHECKPOINTS_DIR or any(
        _EPOCH_NAME.fullmatch(n) or TMP_SUFFIX in n for n in names)
    if not looks_like_root:
        what = "empty folder" if not names else "no meta, no epoch folders"
        raise CheckpointError(f"{path}: not a checkpoint, checkpoints folder or workdir "
                              f"({what})")
    epochs = _complete_epochs(root)
    if not epochs:
        raise CheckpointError(f"{root}: no complete checkpoint in this checkpoints folder")
    return root / str(epochs[-1])


def load(path: str | os.PathLike) -> tuple[Any, dict[str, Any]]:
    """``(tree, meta)`` from a checkpoint, without knowing its structure (for inference).

    ``path`` is an exported folder (tree = params), one epoch's step folder, a
    ``checkpoints`` folder or a workdir (tree = the full training state of the latest
    complete epoch, params under ``"params"``). Leaves come back as NumPy arrays in nested
    dicts/lists. Raises only CheckpointError.
    """
    ckpt = _resolve(_abspath(path))
    meta = _read_meta(ckpt)
    items = [i for i in (PARAMS_ITEM, STATE_ITEM) if (ckpt / i).is_dir()]
    if len(items) != 1:
        raise CheckpointError(f"{ckpt}: expected exactly one of {PARAMS_ITEM}/ or "
                              f"{STATE_ITEM}/, found {len(items)}")
    item_dir = ckpt / items[0]
    handler = ocp.PyTreeCheckpointHandler()
    try:
        tree_meta = handler.metadata(item_dir)
        tree_meta = getattr(tree_meta, "tree", tree_meta)
        # NumPy restore: no device or sharding from the saving machine is needed.
        restore_args = jax.tree.map(lambda _: ocp.RestoreArgs(restore_type=np.ndarray),
                                    tree_meta)
        tree = handler.restore(item_dir, args=ocp.args.PyTreeRestore(
            restore_args=restore_args))
    except Exception as e:  # Orbax raises many types for a damaged folder
        raise CheckpointError(f"{item_dir}: cannot read arrays ({_one_line(e)})") from e
    finally:
        handler.close()
    return jax.tree.map(np.asarray, tree), meta


# --- digests ------------------------------------------------------------------------------


def params_digest(tree: Any) -> str:
    """sha256 hex of a pytree's arrays: leaves in sorted key-path order, each hashed as its
    key path, dtype name, shape and contiguous little-endian bytes.

    Independent of dict insertion order and of device; changes with any bit of any leaf.
    Key paths count, so compare like with like: plain nested dicts (e.g. from
    ``nnx.State.to_pure_dict()`` or :func:`load`), not an ``nnx.State`` against a dict.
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


__all__ = ["CheckpointError", "Checkpointer", "export", "load", "make_meta", "parse_meta",
           "params_digest", "CHECKPOINTS_DIR", "META_FILE", "STATS_KEYS"]
