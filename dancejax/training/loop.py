"""Training: the epoch loop around :mod:`dancejax.training.step`'s jitted step, with its
validation, checkpoints, samples and history.

Randomness: the key of step ``s`` is ``fold_in(train, s)``; the batches of epoch ``e`` come
from a NumPy
generator seeded with ``(seed, e)``. So a run resumed from any saved epoch replays exactly
the batches and keys of an uninterrupted one, and its parameters match bit for bit
(``params_digest`` in ``history.jsonl``). What the workdir holds, and the rules for
starting, resuming and restarting a run there: :mod:`dancejax.training.workdir`.
"""

from __future__ import annotations

import contextlib
import math
import os
import time
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import jax
import numpy as np
from flax import nnx
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from dancejax.core import io
from dancejax.core.config import Config
from dancejax.motion import bvh, skeleton
from dancejax.audio import recognizer
from dancejax.nn import checkpoint
from dancejax.corpus import batches, dataset as dataset_lib, files
from dancejax.dancing import generate
from dancejax.training import checkpointer, step as step_lib, workdir as wd
from dancejax.training.step import (State, abstract_state, create_state, make_mesh, make_schedule,
                                    root_keys, shard_batch, step_key, weights_for)
from dancejax.training.workdir import TrainError

__all__ = ["TrainError", "evaluate", "export_sample", "fit_recognizer", "params_digest",
           "resume", "train"]


def params_digest(params: Any) -> str:
    return checkpointer.params_digest(jax.device_get(params))


def _check_batch(config: Config, mesh: Mesh) -> None:
    if config.batch_size % mesh.size:
        raise TrainError(f"batch size {config.batch_size} does not split over "
                         f"{mesh.size} devices")


def resume(workdir: str | os.PathLike, data_root: str | os.PathLike = "data", *,
           epoch: int | None = None, epochs: int | None = None, lr: float | None = None,
           **kwargs: Any) -> list[dict]:
    """Continue the run in ``workdir`` from ``epoch`` (default: its latest complete
    checkpoint) with its stored config, ``epochs``/``lr`` replaced if given; keyword
    arguments (``stop_after`` too) as :func:`train`."""
    workdir = Path(workdir).absolute()
    wd.check_writable(workdir)
    config, start = wd.resume_config(workdir, resume_from=epoch, epochs=epochs, lr=lr)
    if lr is not None:
        kwargs.get("log", print)(f"restarting with lr {config.lr:g}")
    return train(config, workdir, data_root, start_epoch=start, **kwargs)


def train(config: Config, workdir: str | os.PathLike, data_root: str | os.PathLike = "data",
          *, start_epoch: int | None = None, force: bool = False,
          cache_dir: str | os.PathLike | None = None, progress: bool = True,
          devices: int | None = None, stop_after: int | None = None,
          log: Callable[[str], None] = print) -> list[dict]:
    """Train ``config`` in ``workdir`` on the corpus at ``data_root``; returns the history
    (one dict per epoch of the whole run).

    ``start_epoch``: continue the run already in ``workdir`` from that saved epoch (see
    :func:`resume`, which reads the run's config); else a new run (``force`` starts over in
    a workdir of another run). ``devices``: how many devices share each batch (default: all;
    see :func:`dancejax.training.step.make_steps`); in a multi-host run (after
    ``jax.distributed.initialize``) only process 0 writes logs and samples. ``stop_after``:
    end after that epoch (saved whatever ``save_every`` says), the learning-rate schedule
    still spanning ``config.epochs``, so that a long run is done in pieces with
    :func:`resume`.
    """
    workdir = Path(workdir).absolute()
    wd.check_writable(workdir)
    if stop_after is not None and stop_after <= (start_epoch or 0):
        raise TrainError(f"--stop-after {stop_after}: the run already has epoch "
                         f"{start_epoch or 0}; nothing to train")
    mesh = make_mesh(devices)
    lead = jax.process_index() == 0  # only the lead process writes logs and samples
    _check_batch(config, mesh)
    cache = Path(cache_dir) if cache_dir else io.default_cache_dir()
    dataset = dataset_lib.load_dataset(data_root, config, cache_dir=cache, progress=progress)
    if start_epoch is not None:  # before anything in the workdir is rewritten
        wd.check_resume_corpus(workdir, start_epoch, dataset, data_root)
    config = config.replace(num_joints=dataset.skeleton.num_joints,
                            num_genres=len(dataset.genres),
                            audio_dim=int(dataset.train[0].audio.shape[1]))
    _check_batch(config, mesh)
    try:
        workdir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise TrainError(f"{workdir}: cannot create the workdir ({e.strerror or e})") from None
    if start_epoch is None and lead:
        wd.check_fresh(workdir, config, force=force)
    bundle = checkpoint.Bundle(config=config, skeleton=dataset.skeleton, stats=dataset.stats,
                               genres=tuple(dataset.genres),
                               info={"data_digest": files.data_digest(data_root)},
                               recognizer=fit_recognizer(config, dataset.train_songs,
                                                          dataset.genres, cache, log))
    ckpt = checkpointer.Checkpointer(workdir)
    loop = None
    try:
        graphdef, state, history = _start(bundle, workdir, ckpt, start_epoch, mesh, lead, log)
        if lead:
            wd.write_run_files(workdir, config, dataset, history)
        loop = _Loop(bundle, dataset, graphdef, mesh, workdir, ckpt, lead, progress, log)
        last = min(config.epochs, stop_after or config.epochs)
        for epoch in range((start_epoch or 0) + 1, last + 1):
            state, record = loop.epoch(state, epoch, final=epoch == last)
            history.append(record)
    except (OSError, checkpoint.CheckpointError) as e:  # a full disk, a vanished folder, ...
        raise _stopped(e, workdir, ckpt.epochs()) from e
    finally:
        if loop is not None:
            loop.close()
        ckpt.close()
    return history


def _stopped(e: Exception, workdir: Path, saved: list[int]) -> TrainError:
    """The one line of a run stopped by ``e`` (an OSError or a failed checkpoint): what
    failed (a full disk: which file, the space left), what is intact, and what to do."""
    full = io.full_disk_errno(e)
    if full is not None and not isinstance(e, io.DiskFullError):
        e = io.DiskFullError(getattr(e, "filename", None) or workdir, full)
    what = str(e) if isinstance(e, checkpoint.CheckpointError) or e.filename else (
        f"{workdir}: {e}")
    last = f"epoch {saved[-1]}" if saved else "none"
    mend = "free some space" if full is not None else "once that is mended"
    then = (f"; {mend}, then resume" if saved else
            f"; {mend}, then start again (nothing to resume from)")
    return TrainError(f"{' '.join(what.split())}; training stopped; the checkpoints already "
                      f"saved are intact (last: {last}){then}", resumable=bool(saved))


def fit_recognizer(config: Config, train_songs: Mapping[str, Sequence[Path]],
                   genres: Sequence[str], cache_dir: Path | None,
                   log: Callable[[str], None] = print) -> recognizer.Recognizer:
    """The music-genre recognizer saved with the run: fitted on its training songs only
    (``train_songs``: per genre, the split's training songs; the validation songs stay
    unheard, as for the dance model), each heard ``config.recognizer_augment`` more times
    augmented. Deterministic, so a resumed run fits the same one (and its window features
    come from the cache); ``python -m dancejax export --recognizer-data`` fits it for a
    model saved without one."""
    t0 = time.time()
    recog = recognizer.fit(train_songs, genres, augment=config.recognizer_augment,
                           cache_dir=cache_dir, info={"fitted_on": "the run's training songs"})
    log(f"music-genre recognizer: {recog.info['songs']} songs, {recog.info['windows']} "
        f"10-s windows, {config.recognizer_augment} augmented copies each "
        f"({time.time() - t0:.0f} s)")
    return recog


def _start(bundle: checkpoint.Bundle, workdir: Path, ckpt: checkpointer.Checkpointer,
           start_epoch: int | None, mesh: Mesh, lead: bool, log: Callable[[str], None]
           ) -> tuple[nnx.GraphDef, State, list[dict]]:
    """``(graphdef, replicated state, history so far)``: fresh, or restored from
    ``start_epoch`` (later epochs set aside, the history cut after it)."""
    config = bundle.config
    replicated = NamedSharding(mesh, P())
    if start_epoch is None:
        graphdef, state = create_state(config, root_keys(config.seed)["init"])
        return graphdef, jax.device_put(state, replicated), []
    if lead:
        wd.set_aside_later_epochs(workdir, ckpt, start_epoch, log)
    graphdef, target = abstract_state(config)
    target = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype,
                                                         sharding=replicated), target)
    state, _ = ckpt.restore(start_epoch, target)
    history = [h for h in wd.read_history(workdir) if h["epoch"] <= start_epoch]
    log(f"resuming from epoch {start_epoch} (step {int(state['step'])})")
    return graphdef, jax.device_put(state, replicated), history


class _TensorBoard:
    """The run's curves, as a TensorBoard event file in ``folder``, written and flushed in
    the calling thread once per epoch (tensorboardX's ``EventsWriter``). Not its
    ``SummaryWriter``: that one writes in a thread of its own, which a full disk ends (a
    traceback on the terminal) and whose queue then blocks the next epoch forever
    (tensorboardX 2.6). A full disk is :class:`dancejax.core.io.DiskFullError` naming the
    file."""

    def __init__(self, folder: Path):
        from tensorboardX.event_file_writer import EventsWriter

        folder.mkdir(parents=True, exist_ok=True)
        with io.disk_full(folder):
            self._writer = EventsWriter(str(folder / "events"))
        self.path = Path(getattr(self._writer, "_file_name", folder))

    def add(self, scalars: Mapping[str, float], step: int) -> None:
        from tensorboardX.proto.event_pb2 import Event
        from tensorboardX.summary import scalar

        with io.disk_full(self.path):
            for tag, value in scalars.items():
                self._writer.write_event(Event(wall_time=time.time(), step=step,
                                               summary=scalar(tag, float(value))))
            self._writer.flush()

    def close(self) -> None:
        with contextlib.suppress(OSError):  # every epoch was flushed; this one has no news
            self._writer.close()


class _Loop:
    """One epoch at a time: the steps, the record, the logs, the checkpoint, the sample."""

    def __init__(self, bundle: checkpoint.Bundle, dataset: dataset_lib.Dataset, graphdef,
                 mesh: Mesh, workdir: Path, ckpt: checkpointer.Checkpointer, lead: bool,
                 progress: bool, log: Callable[[str], None]):
        config = bundle.config
        self.bundle, self.dataset, self.graphdef, self.mesh = bundle, dataset, graphdef, mesh
        self.workdir, self.ckpt, self.lead, self.progress = workdir, ckpt, lead, progress
        self.log = log if lead else (lambda _: None)
        self.keys = root_keys(config.seed)
        self.train_step, self.eval_step = step_lib.make_steps(config, graphdef,
                                                              dataset.skeleton, mesh)
        self.schedule = make_schedule(config, config.epochs * config.steps_per_epoch)
        self.val_examples = dataset.val or dataset.train[:1]
        self.val_batches = [batches.windows(ex, dataset.stats, config.seq_len + 1)
                            for ex in self.val_examples]
        self.writer = _TensorBoard(workdir / "tb") if lead else None

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()

    def epoch(self, state: State, epoch: int, final: bool = False) -> tuple[State, dict]:
        config = self.bundle.config
        t0 = time.time()
        weights = weights_for(config, epoch)
        state, sums = self._steps(state, epoch, weights)
        record: dict[str, Any] = {"epoch": epoch, "step": int(state["step"])}
        record.update({f"train_{k}": v / config.steps_per_epoch for k, v in sums.items()})
        record.update({f"val_{k}": v for k, v in evaluate(self.eval_step, state["params"],
                                                          self.val_batches, weights).items()})
        record["lr"] = float(self.schedule(int(state["step"]) - 1))
        record["seconds"] = round(time.time() - t0, 3)
        record["params_digest"] = params_digest(state["params"])
        if self.lead:
            wd.append_history(self.workdir, record)
            self.writer.add({k.replace("_", "/", 1): v for k, v in record.items()
                             if k not in ("epoch", "step", "params_digest")}, epoch)
        if epoch % config.save_every == 0 or epoch == config.epochs or final:
            meta = self.bundle.replace(info=dict(self.bundle.info, epoch=epoch)).meta()
            self.ckpt.save(epoch, state, meta)
        if self.lead and (epoch % config.export_every == 0 or epoch == config.epochs):
            # a validation clip's dance and, beside it, a training clip's (thesis 5.4)
            for suffix, example in (("", self.val_examples[0]), ("_train", self.dataset.train[0])):
                export_sample(self.workdir / "samples" / f"epoch_{epoch:04d}{suffix}.bvh",
                              config, self.graphdef, state["params"], self.dataset, example)
        self.log(f"epoch {epoch}: train loss {record.get('train_loss', float('nan')):.4f}, "
                 f"val loss {record.get('val_loss', float('nan')):.4f} "
                 f"({record['seconds']:.1f}s)")
        return state, record

    def _steps(self, state: State, epoch: int, weights) -> tuple[State, dict[str, float]]:
        from tqdm.auto import tqdm

        config = self.bundle.config
        sums: dict[str, float] = {}
        bar = tqdm(batches.batches(self.dataset.train, self.dataset.stats,
                                batch_size=config.batch_size, seq_len=config.seq_len + 1,
                                seed=config.seed, epoch=epoch, steps=config.steps_per_epoch,
                                genre_balance=config.genre_balance,
                                augment_turn=config.augment_turn,
                                cross_genre=config.cross_genre,
                                genre_dropout=config.genre_dropout,
                                num_genres=config.num_genres,
                                songs={self.dataset.genres.index(g): v
                                       for g, v in self.dataset.songs.items()}),
                   total=config.steps_per_epoch, desc=f"epoch {epoch}/{config.epochs}",
                   disable=not (self.progress and self.lead), leave=False)
        for batch in bar:
            step = int(state["step"])
            batch = shard_batch(dict(batch, loss_weights=weights), self.mesh)
            state, metrics = self.train_step(state, batch, step_key(self.keys["train"], step))
            metrics = jax.device_get(metrics)
            if not all(math.isfinite(float(v)) for v in metrics.values()):
                saved = self.ckpt.epochs()
                raise TrainError(
                    f"non-finite loss at epoch {epoch}, step {step} "
                    f"({', '.join(f'{k}={float(v):.4g}' for k, v in metrics.items())}); "
                    f"stopped; last good checkpoint: "
                    f"{'epoch ' + str(saved[-1]) if saved else 'none'}")
            for k, v in metrics.items():
                sums[k] = sums.get(k, 0.0) + float(v)
            bar.set_postfix(loss=f"{float(metrics['loss']):.4f}")
        return state, sums


def evaluate(eval_step: Callable, params: dict, val_batches: list[dict],
             weights: dict[str, jax.Array]) -> dict[str, float]:
    """Frame-weighted mean of each loss term over every validation window."""
    sums: dict[str, float] = {}
    count = 0
    for b in val_batches:
        n = int(b["poses"].shape[0])
        batch = dict(b, loss_weights=weights)
        for k, v in jax.device_get(eval_step(params, batch)).items():
            sums[k] = sums.get(k, 0.0) + float(v) * n
        count += n
    return {k: v / max(count, 1) for k, v in sums.items()}


def export_sample(path: Path, config: Config, graphdef: nnx.GraphDef, params: dict,
                  dataset: dataset_lib.Dataset, example: dataset_lib.Example,
                  max_frames: int = 600) -> None:
    """Write the model's prediction for (the start of) a clip (validation or training) as
    BVH (:func:`dancejax.dancing.generate.predict_clip`), on the spot."""

    quats = generate.predict_clip(graphdef, params, dataset.stats, example, max_frames).poses
    root = np.repeat(dataset.stats.root_mean[None], len(quats), axis=0)
    motion = skeleton.pose_to_motion(dataset.skeleton, root, quats, 1.0 / config.fps)
    path.parent.mkdir(parents=True, exist_ok=True)
    bvh.write(motion, path, overwrite=True)
