"""A trained model as one value (:class:`Bundle`), and the folders it is saved in: Orbax
arrays plus a JSON ``meta`` that alone rebuilds the model.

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
params-only folder; training saves its full state per epoch with
:class:`dancejax.training.checkpointer.Checkpointer`, through this module's folder rules
(:func:`is_complete`, :func:`complete_epochs`, :func:`read_meta`).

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

One concept, a trained model's saved form (its meta checked, its arrays restored, its
folders resolved), so one module of about 550 lines.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import re
import shutil
import threading
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp
from flax import nnx

from dancejax.core import config as config_lib, errors, io
from dancejax.core.library_output import join_new_threads, library_output
from dancejax.core.config import Config
from dancejax.core.errors import DancejaxError
from dancejax.motion.skeleton import Skeleton
from dancejax.audio import recognizer
from dancejax.nn import cell
from dancejax.nn.stats import Stats

__all__ = ["Bundle", "CheckpointError", "CHECKPOINTS_DIR", "META_FILE", "STATS_KEYS",
           "STORAGE_DTYPES", "absolute", "bundled_model", "check_epoch", "checked_meta",
           "complete_epochs", "is_complete", "read_meta"]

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


def absolute(path: str | os.PathLike) -> Path:
    """``path`` made absolute (``~`` expanded): Orbax needs absolute paths, and a relative
    one fails late, in a background thread."""
    return Path(os.path.abspath(os.path.expanduser(os.fspath(path))))


def check_epoch(epoch: Any) -> int:
    """``epoch``, a non-negative int; CheckpointError otherwise."""
    if isinstance(epoch, bool) or not isinstance(epoch, (int, np.integer)) or epoch < 0:
        raise CheckpointError(f"epoch must be a non-negative int, got {epoch!r}")
    return int(epoch)


def is_complete(step_dir: Path) -> bool:
    """True for a committed checkpoint folder (see the module docstring)."""
    return (TMP_SUFFIX not in step_dir.name and step_dir.is_dir()
            and (step_dir / COMMIT_FILE).is_file())


def complete_epochs(root: Path) -> list[int]:
    """The complete epochs in a checkpoints folder ``root``, ascending."""
    if not root.is_dir():
        return []
    return sorted(int(p.name) for p in root.iterdir()
                  if _EPOCH_NAME.fullmatch(p.name) and is_complete(p))


# --- meta -------------------------------------------------------------------------------


def _json_ready(value: Any, what: str) -> Any:
    """``value`` as pure JSON types (tuples become lists); rejects NaN and non-JSON types."""
    try:
        return json.loads(json.dumps(value, allow_nan=False))
    except (TypeError, ValueError) as e:
        where = f"meta {what}" if what else "meta"
        raise CheckpointError(f"{where} is not JSON-ready: {errors.one_line(e, 300)}") from None


@dataclasses.dataclass(frozen=True, eq=False)
class Bundle:
    """A trained model as one value: everything that rebuilds it, and its parameters.

    config: the run's Config (it alone builds the network); skeleton: the training
    skeleton; stats: the training split's normalisation statistics and seed poses
    (:class:`dancejax.nn.stats.Stats`); genres: the G genre names (genre id = index); info:
    free-form JSON (epoch, data digest, ...); params: a pure nested dict of arrays with
    the structure of :func:`dancejax.nn.cell.init`'s, or None for the meta alone; path:
    where it was loaded from (for messages), or None; recognizer: the music-genre
    recognizer fitted on the run's training songs (:mod:`dancejax.audio.recognizer`), or None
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
        return cell.abstract(self.config)[0]

    def model(self) -> cell.DanceModel:
        """The network with these parameters."""
        if self.params is None:
            raise CheckpointError(f"{self.path or 'bundle'}: has no parameters")
        return cell.merge(self.graphdef, self.params)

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
            raise CheckpointError(errors.one_line(e, 300)) from None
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
                raise CheckpointError(f"meta recognizer: {errors.one_line(e, 300)}") from None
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
        config describes (:func:`dancejax.nn.cell.abstract`); from a training state only the
        parameters are read. Raises only CheckpointError, naming ``path``: a missing or
        damaged checkpoint, a bad meta, arrays that belong to another model or skeleton.
        """
        if path is None:
            path = bundled_model()
        where = os.fspath(path)
        ckpt = _resolve(absolute(path))
        try:
            bundle = cls.from_meta(read_meta(ckpt), path=Path(where))
        except CheckpointError as e:
            raise CheckpointError(f"{where}: {e}") from None
        items = [i for i in (PARAMS_ITEM, STATE_ITEM) if (ckpt / i).is_dir()]
        if len(items) != 1:
            raise CheckpointError(f"{ckpt}: expected exactly one of {PARAMS_ITEM}/ or "
                                  f"{STATE_ITEM}/, found {len(items)}")
        _, target = cell.abstract(bundle.config)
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
        path = absolute(path)
        meta = self.meta()
        _check_export_target(path, overwrite)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            # A full disk: atomic_path removes the partial folder, then raises
            # io.DiskFullError naming path; what Orbax prints meanwhile is dropped.
            with io.atomic_path(path, overwrite=True) as tmp, library_output(None) as failed:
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
                    join_new_threads(threads_before)  # before the folders are removed
                    # Orbax writes into <tmp>.orbax-checkpoint-tmp, then renames it to tmp
                    shutil.rmtree(tmp.with_name(tmp.name + TMP_SUFFIX), ignore_errors=True)
                    raise
        except io.DiskFullError:
            raise
        except Exception as e:
            raise CheckpointError(f"{path}: export failed ({errors.one_line(e, 300)})") from e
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
        raise CheckpointError(f"bad skeleton in meta ({errors.one_line(e, 300)})") from None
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
                                  f"({errors.one_line(e, 300)})") from None
        if not np.all(np.isfinite(arr)):
            raise CheckpointError(f"meta stats {name!r}: has non-finite values")
        # float32 -> Python float -> JSON -> float64 -> float32 is exact.
        stats[name] = arr.astype(np.float32)
    return stats


def read_meta(ckpt_dir: Path) -> dict[str, Any]:
    """The validated meta JSON of one checkpoint folder (a step folder or an export)."""
    path = ckpt_dir / META_ITEM / META_FILE
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise CheckpointError(f"{path}: missing; {ckpt_dir} is not a dancejax "
                              f"checkpoint") from None
    except (OSError, UnicodeDecodeError) as e:
        raise CheckpointError(f"{path}: unreadable ({errors.one_line(e, 300)})") from None
    try:
        meta = json.loads(text)
    except json.JSONDecodeError as e:
        raise CheckpointError(f"{path}: corrupt meta, not valid JSON ({e})") from None
    try:
        Bundle.from_meta(meta)
    except CheckpointError as e:
        raise CheckpointError(f"{path}: {e}") from None
    return meta


def checked_meta(meta: Any) -> dict[str, Any]:
    """``meta`` as pure JSON, checked to rebuild a :class:`Bundle`; CheckpointError if not."""
    meta = _json_ready(meta, "")
    Bundle.from_meta(meta)
    return meta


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
    epochs = complete_epochs(root)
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
        raise CheckpointError(f"{item_dir}: cannot read arrays ({errors.one_line(e, 300)})") from e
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
