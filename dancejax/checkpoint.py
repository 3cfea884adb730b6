"""Checkpoints: Orbax arrays plus a JSON ``meta`` that alone rebuilds the model.

Layout of a workdir (one step directory per saved epoch; all are kept)::

    <workdir>/checkpoints/<epoch>/state/...           training state, Orbax PyTree (OCDBT)
    <workdir>/checkpoints/<epoch>/meta/meta.json      config, skeleton, stats, genres, info
    <workdir>/checkpoints/<epoch>/commit_success.txt  written by Orbax at commit

An exported inference checkpoint is one folder of the same shape with ``params/`` in
place of ``state/``::

    <path>/params/...   <path>/meta/meta.json   <path>/commit_success.txt

``meta`` is plain JSON (:meth:`Bundle.meta`); the normalisation statistics are nested
lists of float32 values, which round-trip exactly through JSON. No pickle anywhere.
An exported folder may store its parameters as bfloat16 (``save(..., dtype="bfloat16")``,
half the size); loading casts them back to the float32 the model computes in.

A trained model is one value, a :class:`Bundle`: config, skeleton, statistics, genres,
info and parameters. ``Bundle.load(path)`` reads any of the folders above (restoring the
arrays into the structure the config describes), ``save``/``export`` write the
params-only folder; training saves its full state per epoch with :class:`Checkpointer`.

Incomplete checkpoints. Orbax 0.12 writes a step into ``<epoch>.orbax-checkpoint-tmp``,
writes ``commit_success.txt`` into it and then renames it to ``<epoch>`` (an atomic rename
on a local file system). A save killed part-way leaves the ``*.orbax-checkpoint-tmp``
folder behind. Here a checkpoint counts as complete only if its folder name is a plain
integer (no tmp suffix) *and* it holds ``commit_success.txt``; anything else is never
listed, restored or loaded.

The bundled model (``dancejax/models/default``, package data: inside an installed wheel
as in a checkout) is :func:`bundled_model`; ``Bundle.load()`` with no path loads it.

Every failure a user can cause (missing path, not a checkpoint, corrupt or invalid meta,
missing epoch, existing export folder) raises :class:`CheckpointError` with a one-line
message that names the path.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import gc
import hashlib
import io as _text_io
import json
import os
import re
import shutil
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp
from flax import nnx

from dancejax import config as config_lib
from dancejax import io, model, recognizer
from dancejax.config import Config
from dancejax.model import Stats
from dancejax.errors import DancejaxError
from dancejax.skeleton import Skeleton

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

STATS_KEYS = tuple(f.name for f in dataclasses.fields(Stats))
_META_KEYS = ("format", "config", "skeleton", "stats", "genres", "info")
_OPTIONAL_META_KEYS = ("recognizer",)  # added later: older checkpoints have none
_EPOCH_NAME = re.compile(r"(0|[1-9][0-9]*)")
# The dtypes an exported folder may store its floating parameters in (name -> dtype).
STORAGE_DTYPES = {"float32": np.dtype(np.float32), "bfloat16": np.dtype(jnp.bfloat16)}


class CheckpointError(DancejaxError, ValueError):
    """A checkpoint that cannot be written, found or read; the message names the path."""


def bundled_model() -> Path:
    """The folder of the model that ships inside the package (``dancejax/models/default``),
    found through :mod:`importlib.resources`: the installed copy wherever dancejax is
    installed, whatever the working directory. What every command and ``Bundle.load()`` /
    ``Dancer.load()`` use when given no model."""
    from importlib import resources

    folder = resources.files("dancejax") / "models" / "default"
    if not isinstance(folder, Path):  # a zip import: Orbax reads folders on a disk only
        raise CheckpointError(f"{folder}: the bundled model is inside an archive; install "
                              f"dancejax as a folder (pip install)")
    return folder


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


@dataclasses.dataclass(frozen=True, eq=False)
class Bundle:
    """A trained model as one value: everything that rebuilds it, and its parameters.

    config: the run's Config (it alone builds the network); skeleton: the training
    skeleton; stats: the training split's normalisation statistics and seed poses
    (:class:`dancejax.model.Stats`); genres: the G genre names (genre id = index); info:
    free-form JSON (epoch, data digest, ...); params: a pure nested dict of arrays with
    the structure of :func:`dancejax.model.init`'s, or None for the meta alone; path:
    where it was loaded from (for messages), or None; recognizer: the music-genre
    recognizer fitted on the run's training songs (:mod:`dancejax.recognizer`), or None
    (models saved before it existed).
    """

    config: Config
    skeleton: Skeleton
    stats: Stats
    genres: tuple[str, ...]
    info: dict[str, Any] = dataclasses.field(default_factory=dict)
    params: dict | None = None
    path: Path | None = None
    recognizer: recognizer.Recognizer | None = None

    # --- what it is ---------------------------------------------------------------------

    @property
    def fps(self) -> float:
        return self.config.fps

    @property
    def has_genre_embedding(self) -> bool:
        return self.config.genre_embedding > 0

    @functools.cached_property
    def graphdef(self) -> nnx.GraphDef:
        """The model's structure (rebuilt from the config, never stored)."""
        return model.abstract(self.config)[0]

    def model(self) -> model.DanceModel:
        """The network with these parameters."""
        if self.params is None:
            raise CheckpointError(f"{self.path or 'bundle'}: has no parameters")
        return model.merge(self.graphdef, self.params)

    def replace(self, **changes: Any) -> "Bundle":
        return dataclasses.replace(self, **changes)

    # --- meta ---------------------------------------------------------------------------

    def meta(self) -> dict[str, Any]:
        """The JSON-ready ``meta`` saved beside the arrays (validated as it is made)."""
        if not isinstance(self.config, Config):
            raise CheckpointError(f"meta config must be a Config, got "
                                  f"{type(self.config).__name__}")
        if not isinstance(self.stats, Stats):
            raise CheckpointError(f"meta stats must be a Stats, got {type(self.stats).__name__}")
        lists = {}
        for name in STATS_KEYS:
            arr = np.asarray(getattr(self.stats, name))
            if not np.issubdtype(arr.dtype, np.floating):
                raise CheckpointError(f"meta stats {name!r}: expected float32, got {arr.dtype}")
            lists[name] = arr.astype(np.float32).tolist()
        meta = {
            "format": META_FORMAT,
            "config": json.loads(config_lib.dumps(self.config)),
            "skeleton": self.skeleton.to_dict(),
            "stats": _json_ready(lists, "stats"),
            "genres": _json_ready(list(self.genres), "genres"),
            "info": _json_ready(dict(self.info), "info"),
        }
        if self.recognizer is not None:
            meta["recognizer"] = _json_ready(self.recognizer.to_dict(), "recognizer")
        Bundle.from_meta(meta)
        return meta

    @classmethod
    def from_meta(cls, meta: Any, params: dict | None = None,
                  path: Path | None = None) -> "Bundle":
        """Validate ``meta`` -> a Bundle (``params`` as given).

        Raises CheckpointError on missing or unknown keys, wrong types, non-finite stats, a
        bad skeleton, or shapes that disagree with each other or with the config
        (A == audio_dim, G == num_genres == len(genres), J == num_joints).
        """
        if not isinstance(meta, dict):
            raise CheckpointError(f"meta must be a JSON object, got {type(meta).__name__}")
        _check_keys("meta", meta, _META_KEYS, _OPTIONAL_META_KEYS)
        if meta["format"] != META_FORMAT:
            raise CheckpointError(f"meta format {meta['format']!r} is not {META_FORMAT!r}")
        try:
            config = config_lib.loads(json.dumps(meta["config"]), "meta config")
        except (config_lib.ConfigError, TypeError, ValueError) as e:
            raise CheckpointError(_one_line(e)) from None
        skel = _parse_skeleton(meta["skeleton"], config)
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
                raise CheckpointError(f"meta stats {name!r}: shape {stats[name].shape}, "
                                      f"expected {shape} (audio_dim={a}, genres={g}, "
                                      f"num_joints={j})")
        if config.num_genres != g:
            raise CheckpointError(f"meta: config num_genres={config.num_genres} but "
                                  f"{g} genre name(s)")
        recog = None
        if meta.get("recognizer") is not None:
            try:
                recog = recognizer.Recognizer.from_dict(meta["recognizer"])
            except ValueError as e:
                raise CheckpointError(f"meta recognizer: {_one_line(e)}") from None
            if recog.genres != tuple(genres):
                raise CheckpointError(f"meta recognizer: its genres {list(recog.genres)} are "
                                      f"not the model's {genres}")
        return cls(config=config, skeleton=skel, stats=Stats(**stats), genres=tuple(genres),
                   info=dict(info), params=params, path=path, recognizer=recog)

    # --- files --------------------------------------------------------------------------

    @classmethod
    def load(cls, path: str | os.PathLike | None = None) -> "Bundle":
        """The model of a checkpoint: an exported folder, one epoch's step folder, a
        ``checkpoints`` folder or a training workdir (its latest complete epoch); None
        (the default): the bundled model (:func:`bundled_model`).

        The arrays are restored into the structure (names, shapes, dtypes) that the
        config describes (:func:`dancejax.model.abstract`); from a training state only the
        parameters are read. Raises only CheckpointError, naming ``path``: a missing or
        damaged checkpoint, a bad meta, arrays that belong to another model or skeleton.
        """
        if path is None:
            path = bundled_model()
        where = os.fspath(path)
        ckpt = _resolve(_abspath(path))
        try:
            bundle = cls.from_meta(_read_meta(ckpt), path=Path(where))
        except CheckpointError as e:
            raise CheckpointError(f"{where}: {e}") from None
        items = [i for i in (PARAMS_ITEM, STATE_ITEM) if (ckpt / i).is_dir()]
        if len(items) != 1:
            raise CheckpointError(f"{ckpt}: expected exactly one of {PARAMS_ITEM}/ or "
                                  f"{STATE_ITEM}/, found {len(items)}")
        _, target = model.abstract(bundle.config)
        params = _restore_params(ckpt / items[0], target, items[0] == STATE_ITEM, where)
        return bundle.replace(params=params)

    def save(self, path: str | os.PathLike, *, overwrite: bool = False,
             dtype: str | None = None) -> Path:
        """Write this bundle as a params-only inference folder at ``path``; returns it.

        Written whole into a temporary sibling, then moved into place. An existing
        non-empty ``path`` is refused unless ``overwrite=True``, and even then only if it
        is a dancejax checkpoint (so a typo cannot delete an unrelated folder).
        ``dtype`` (a :data:`STORAGE_DTYPES` name) stores the floating parameters in that
        dtype, rounded to nearest ("bfloat16": half the bytes of float32; recorded as
        ``info.params_dtype``); None stores them as they are.
        """
        if self.params is None:
            raise CheckpointError(f"{path}: nothing to save (the bundle has no parameters)")
        if dtype is not None:
            return self.stored_as(dtype).save(path, overwrite=overwrite)
        path = _abspath(path)
        meta = self.meta()
        _check_export_target(path, overwrite)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            # A full disk: atomic_path removes the partial folder, then raises
            # io.DiskFullError naming path; what Orbax prints meanwhile is dropped.
            with io.atomic_path(path, overwrite=True) as tmp, _library_output(None) as failed:
                handler = ocp.CompositeCheckpointHandler(**{
                    PARAMS_ITEM: ocp.StandardCheckpointHandler(),
                    META_ITEM: ocp.JsonCheckpointHandler(META_FILE)})
                threads_before = set(threading.enumerate())
                try:
                    with ocp.Checkpointer(handler) as checkpointer:  # synchronous
                        checkpointer.save(tmp, args=ocp.args.Composite(**{
                            PARAMS_ITEM: ocp.args.StandardSave(self.params),
                            META_ITEM: ocp.args.JsonSave(meta)}))
                except BaseException:
                    failed()
                    _join_new_threads(threads_before)  # before the folders are removed
                    # Orbax writes into <tmp>.orbax-checkpoint-tmp, then renames it to tmp
                    shutil.rmtree(tmp.with_name(tmp.name + TMP_SUFFIX), ignore_errors=True)
                    raise
        except io.DiskFullError:
            raise
        except Exception as e:
            raise CheckpointError(f"{path}: export failed ({_one_line(e)})") from e
        return path

    def export(self, path: str | os.PathLike, *, overwrite: bool = False,
               dtype: str | None = None) -> Path:
        """:meth:`save`, recording where the model came from (``info.exported_from``: the
        folder's name as loaded, not an absolute path of this machine)."""
        info = dict(self.info)
        if self.path is not None:
            info["exported_from"] = os.fspath(self.path)
        return self.replace(info=info).save(path, overwrite=overwrite, dtype=dtype)

    def stored_as(self, dtype: str) -> "Bundle":
        """This bundle with its floating parameters rounded to ``dtype`` (a
        :data:`STORAGE_DTYPES` name) and ``info.params_dtype`` saying so."""
        if dtype not in STORAGE_DTYPES:
            raise CheckpointError(f"storage dtype {dtype!r} is not one of "
                                  f"{', '.join(STORAGE_DTYPES)}")
        want = STORAGE_DTYPES[dtype]

        def cast(x):
            x = np.asarray(x)
            return x.astype(want) if jnp.issubdtype(x.dtype, jnp.floating) else x

        return self.replace(params=jax.tree.map(cast, self.params),
                            info={**self.info, "params_dtype": dtype})


def _check_keys(what: str, raw: dict, keys: tuple[str, ...],
                optional: tuple[str, ...] = ()) -> None:
    missing = [k for k in keys if k not in raw]
    unknown = sorted(set(raw) - set(keys) - set(optional))
    if missing or unknown:
        raise CheckpointError(f"{what}: " + "; ".join(
            ([f"missing key(s) {', '.join(missing)}"] if missing else [])
            + ([f"unknown key(s) {', '.join(unknown)}"] if unknown else [])))


def _parse_skeleton(raw: Any, config: Config) -> Skeleton:
    if not isinstance(raw, dict):
        raise CheckpointError(f"meta skeleton must be a JSON object, got {type(raw).__name__}")
    try:
        skel = Skeleton.from_dict(raw)
    except ValueError as e:
        raise CheckpointError(f"bad skeleton in meta ({_one_line(e)})") from None
    if skel.num_joints != config.num_joints:
        raise CheckpointError(f"its skeleton has {skel.num_joints} joints but its model was "
                              f"built for {config.num_joints}")
    return skel


def _parse_stats(raw: Any) -> dict[str, np.ndarray]:
    if not isinstance(raw, dict):
        raise CheckpointError(f"meta stats must be a JSON object, got {type(raw).__name__}")
    _check_keys("meta stats", raw, STATS_KEYS)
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
        Bundle.from_meta(meta)
    except CheckpointError as e:
        raise CheckpointError(f"{path}: {e}") from None
    return meta


def _checked_meta(meta: Any) -> dict[str, Any]:
    meta = _json_ready(meta, "")
    Bundle.from_meta(meta)
    return meta


# --- what Orbax prints -------------------------------------------------------------------

LIBRARY_LOG = "library.log"  # in a workdir: what Orbax printed while saving


@contextlib.contextmanager
def _library_output(log: Path | None) -> Iterator[Callable[[], None]]:
    """What the libraries print while Orbax saves (any thread, through ``sys.stderr`` or a
    handler holding the standard error stream) goes to ``log`` (appended; dropped where it
    cannot be written, or ``log`` is None), not to the terminal. Yields ``failed()``, to
    call when the save failed: the objects of the failed save are then collected before
    the terminal is given back.

    Why: a save that fails (a full disk) fails in Orbax's threads, and absl, asyncio and
    tensorstore's callbacks into Orbax's closed event loops print hundreds of lines of
    tracebacks (337 to 548 measured on a full 2 MB disk), the answer buried under them;
    asyncio's "exception was never retrieved" comes when the failed save's futures are
    collected. absl's handler holds the stream it found when it was made, so both
    ``sys.stderr`` and file descriptor 2 are redirected.
    """
    captured = _text_io.StringIO()
    spool = _redirect_fd(2)
    terminal, sys.stderr = sys.stderr, captured
    failures = []
    try:
        yield lambda: failures.append(True)
    finally:
        try:
            if failures:
                gc.collect()
                _late_callbacks_to(log)
        finally:
            sys.stderr = terminal
            text = captured.getvalue() + (spool() if spool is not None else "")
        _append(log, text)


def _append(log: Path | None, text: str) -> None:
    if text and log is not None:
        with contextlib.suppress(OSError), open(log, "a", encoding="utf-8") as f:
            f.write(f"--- {time.strftime('%Y-%m-%d %H:%M:%S')}\n{text}")


def _late_callbacks_to(log: Path | None) -> None:
    """After a failed save, tensorstore may still call back into Orbax's event loops, closed
    by then; each call is an unraisable ``RuntimeError: Event loop is closed``, which
    Python prints as a bare traceback. From now on, those go to ``log`` (or nowhere), every
    other unraisable error to the hook there was."""
    previous = sys.unraisablehook
    if getattr(previous, "_dancejax_late_callbacks", False):
        return

    def hook(unraisable) -> None:
        e = unraisable.exc_value
        if isinstance(e, RuntimeError) and str(e) == "Event loop is closed":
            import traceback

            _append(log, "".join(traceback.format_exception(e)))
            return
        previous(unraisable)

    hook._dancejax_late_callbacks = True
    sys.unraisablehook = hook


def _redirect_fd(fd: int) -> Callable[[], str] | None:
    """Point ``fd`` at an anonymous file in memory; returns the function that points it back
    and returns what was written meanwhile (None where ``fd`` cannot be redirected)."""
    try:
        saved = os.dup(fd)
    except OSError:
        return None
    try:
        spool = os.memfd_create("dancejax-library-output") if hasattr(
            os, "memfd_create") else os.open(os.devnull, os.O_RDWR)
    except OSError:
        os.close(saved)
        return None
    for stream in (sys.__stderr__, sys.__stdout__):  # what they hold goes where it was going
        with contextlib.suppress(Exception):
            stream.flush()
    os.dup2(spool, fd)

    def restore() -> str:
        with contextlib.suppress(Exception):
            sys.__stderr__.flush()  # a handler's line still in the buffer goes to the spool
        os.dup2(saved, fd)
        os.close(saved)
        try:
            os.lseek(spool, 0, os.SEEK_SET)
            chunks = iter(lambda: os.read(spool, 1 << 16), b"")
            return b"".join(chunks).decode("utf-8", "replace")
        except OSError:
            return ""
        finally:
            os.close(spool)

    return restore


def _join_new_threads(threads_before: set[threading.Thread], timeout_s: float = 60.0) -> None:
    """Wait (up to ``timeout_s`` in all) for the threads started since ``threads_before``:
    the writers of a save that failed, which go on after Orbax raised."""
    deadline = time.monotonic() + timeout_s
    for thread in set(threading.enumerate()) - threads_before:
        while True:
            try:
                thread.join(max(deadline - time.monotonic(), 0.0))
                break
            except RuntimeError as e:
                # started but not yet running: join() refuses it; try again
                if "before it is started" not in str(e) or time.monotonic() >= deadline:
                    break
                time.sleep(0.01)
            except Exception:  # noqa: BLE001 - Orbax's threads' join() raises what failed
                break          # in them: it is over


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
            with io.disk_full(self.directory):
                self.directory.mkdir(parents=True, exist_ok=True)
        except io.DiskFullError:
            raise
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
        """Save ``state`` (a pytree of arrays) and ``meta`` (:meth:`Bundle.meta`) as
        ``epoch``; returns the step folder once it is committed.

        Raises CheckpointError if the epoch exists already, the meta is invalid or the save
        fails; :class:`dancejax.io.DiskFullError` (an OSError naming the step folder and the
        space left) if it failed for a full disk. A failed save leaves nothing behind: its
        writer threads are waited for and its partial folder is removed; earlier epochs are
        never touched. What Orbax prints meanwhile goes to ``<workdir>/library.log``, not
        to the terminal (:func:`_library_output`).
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
        failure: Exception | None = None
        with _library_output(self.workdir / LIBRARY_LOG) as failed:
            try:
                # force: save even when a higher epoch exists (Orbax would skip it silently).
                saved = self._manager.save(epoch, args=args, force=True)
                self._manager.wait_until_finished()
            except Exception as e:  # Orbax raises many types, some from its commit thread
                failure = e
            if failure is not None or not saved or not _is_complete(step_dir):
                failed()
                self._discard_failed_save(epoch, threads_before)
        if failure is not None:
            full = io.full_disk_errno(failure)
            if full is not None:
                raise io.DiskFullError(step_dir, full) from failure
            raise CheckpointError(f"{step_dir}: save failed ({_one_line(failure)})") from failure
        if not saved or not _is_complete(step_dir):
            raise CheckpointError(f"{step_dir}: save of epoch {epoch} did not complete")
        return step_dir

    def _discard_failed_save(self, epoch: int, threads_before: set[threading.Thread],
                             timeout_s: float = 60.0) -> None:
        """After a failed save of ``epoch``: wait for the save's writer threads, then remove
        what it wrote. When one item fails, Orbax raises at once while the threads writing
        the other items go on (measured with orbax-checkpoint 0.12: ~0.1 s for a small
        state); removing the folder under them would race. The folders are this save's
        own: ``save`` refused to start when the epoch's folder existed."""
        _join_new_threads(threads_before, timeout_s)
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


def _check_export_target(path: Path, overwrite: bool) -> None:
    if path.exists() or path.is_symlink():
        if not path.is_dir():
            raise CheckpointError(f"{path}: exists and is not a folder")
        nonempty = any(path.iterdir())
        if nonempty and not overwrite:
            raise CheckpointError(f"{path}: exists and is not empty; pass overwrite=True")
        if nonempty and not _is_dancejax_checkpoint(path):
            raise CheckpointError(f"{path}: exists and is not a dancejax checkpoint; "
                                  f"refusing to overwrite it")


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


def _restore_params(item_dir: Path, target: dict, from_state: bool, where: str) -> dict:
    """The parameters saved in ``item_dir`` (an export's ``params/`` or a training
    ``state/``, whose ``params`` subtree alone is read), restored into ``target``'s
    structure; checked first against Orbax's record of the saved arrays, so that arrays
    of another model are named rather than failing deep inside Orbax."""
    prefix = ("params",) if from_state else ()
    handler = ocp.PyTreeCheckpointHandler()
    try:
        saved = handler.metadata(item_dir)
        saved = getattr(saved, "tree", saved)
        saved = [leaf for leaf in jax.tree.leaves(saved) if hasattr(leaf, "name")]
        shapes = {leaf.name: tuple(leaf.shape) for leaf in saved}
        _check_saved_shapes(shapes, target, prefix, where)
        dtypes = {leaf.name: np.dtype(leaf.dtype) for leaf in saved}
        item = {"params": target} if from_state else target
        # Read each array in the dtype it was stored in (an export may hold bfloat16),
        # then cast to the model's.
        item = jax.tree_util.tree_map_with_path(
            lambda p, x: np.zeros(x.shape, _stored_dtype(dtypes.get(_name(p)), x.dtype)),
            item)
        restored = handler.restore(item_dir, args=ocp.args.PyTreeRestore(
            item=item, restore_args=jax.tree.map(
                lambda _: ocp.RestoreArgs(restore_type=np.ndarray), item),
            partial_restore=from_state))
    except CheckpointError:
        raise
    except Exception as e:  # Orbax raises many types for a damaged folder
        raise CheckpointError(f"{item_dir}: cannot read arrays ({_one_line(e)})") from e
    finally:
        handler.close()
    params = restored["params"] if from_state else restored
    params = jax.tree.map(lambda got, want: np.asarray(got).astype(want.dtype), params, target)
    for path, leaf in jax.tree_util.tree_flatten_with_path(params)[0]:
        if not np.all(np.isfinite(leaf)):
            raise CheckpointError(f"{where}: parameter {_name(path)} has non-finite values")
    return jax.tree.map(jnp.asarray, params)


def _stored_dtype(saved: np.dtype | None, wanted: np.dtype) -> np.dtype:
    """The dtype to read a saved array in: the saved one where it is a storage dtype that
    casts to the model's float (bfloat16 for float32), else the model's own."""
    if saved in STORAGE_DTYPES.values() and jnp.issubdtype(wanted, jnp.floating):
        return saved
    return wanted


def _name(path) -> str:
    """Orbax's name of a leaf: its keys joined by dots (``encoder.0.kernel``)."""
    return ".".join(str(getattr(k, "key", getattr(k, "idx", k))) for k in path)


def _check_saved_shapes(saved: dict[str, tuple[int, ...]], target: dict,
                        prefix: tuple[str, ...], where: str) -> None:
    wanted = {_name(prefix) + "." * bool(prefix) + _name(p): tuple(x.shape)
              for p, x in jax.tree_util.tree_flatten_with_path(target)[0]}
    for name, shape in wanted.items():
        if name not in saved:
            raise CheckpointError(f"{where}: parameter {name} is missing: the arrays do not "
                                  f"match the checkpoint's config")
        if saved[name] != shape:
            raise CheckpointError(
                f"{where}: parameter {name} has shape {saved[name]} but the checkpoint's "
                f"config needs {shape}: the arrays belong to another model or skeleton")
    head = _name(prefix)
    extra = sorted(n for n in saved if n not in wanted and (not head or n.startswith(head)))
    if extra:
        raise CheckpointError(f"{where}: unexpected parameter(s) {', '.join(extra[:3])}: the "
                              f"arrays do not match the checkpoint's config")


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


__all__ = ["Bundle", "CheckpointError", "Checkpointer", "bundled_model", "params_digest",
           "CHECKPOINTS_DIR", "META_FILE", "STATS_KEYS", "STORAGE_DTYPES"]
