"""Training: state, one jitted pure step, evaluation, and the epoch loop.

The training state is a plain pytree ``{"params", "opt_state", "step"}`` (params as a pure
nested dict); the model's structure (its NNX graph definition) is rebuilt from the config,
never pickled.

Randomness: ``PRNGKey(config.seed)`` is split once into named keys ``init`` and ``train``;
the key of step ``s`` is ``fold_in(train, s)``; the batches of epoch ``e`` come from a NumPy
generator seeded with ``(seed, e)``. So a run resumed from any saved epoch replays exactly
the batches and keys of an uninterrupted one, and its parameters match bit for bit
(``params_digest`` in ``history.jsonl``). What the workdir holds, and the rules for
starting, resuming and restarting a run there: :mod:`dancejax.workdir`.
"""

from __future__ import annotations

import contextlib
import math
import os
import time
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import nnx
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from dancejax import bvh, checkpoint, data, generate, io, losses, model, recognizer, skeleton
from dancejax import workdir as wd
from dancejax.config import Config
from dancejax.workdir import TrainError

State = dict[str, Any]

__all__ = ["TrainError", "abstract_state", "create_state", "make_mesh", "make_optimizer",
           "make_schedule", "make_steps", "resume", "root_keys", "shard_batch", "step_key",
           "train", "weights_for"]


# ----------------------------------------------------------------------------------------
# State


def make_schedule(config: Config, total_steps: int) -> optax.Schedule:
    """Learning rate per step: linear warm-up then cosine decay to 5%, or constant."""
    if config.lr_schedule == "constant":
        return optax.constant_schedule(config.lr)
    warmup = min(config.warmup_steps, max(total_steps - 1, 0))
    return optax.warmup_cosine_decay_schedule(
        init_value=0.0 if warmup else config.lr, peak_value=config.lr, warmup_steps=warmup,
        decay_steps=max(total_steps, warmup + 1), end_value=config.lr * 0.05)


def make_optimizer(config: Config) -> optax.GradientTransformation:
    """Adam with global-norm gradient clipping and the configured learning-rate schedule.

    The schedule's step count lives in the optimizer state, so a run restarted with a new
    learning rate keeps its place in the schedule (same state structure, new peak value).
    """
    schedule = make_schedule(config, config.epochs * config.steps_per_epoch)
    return optax.chain(optax.clip_by_global_norm(config.grad_clip), optax.scale_by_adam(),
                       optax.scale_by_learning_rate(schedule))


def create_state(config: Config, key: jax.Array) -> tuple[nnx.GraphDef, State]:
    """Build the model from ``config`` (key: the ``init`` key) and a fresh optimizer state.

    Returns (graphdef, state) with state = {"params", "opt_state", "step"}.
    """
    graphdef, params = model.init(config, key)
    state = {"params": params, "opt_state": make_optimizer(config).init(params),
             "step": jnp.zeros((), jnp.int32)}
    return graphdef, state


def abstract_state(config: Config) -> tuple[nnx.GraphDef, State]:
    """Like :func:`create_state` but with ShapeDtypeStructs (no computation): a restore target."""
    box = {}

    def build():
        graphdef, state = create_state(config, jax.random.key(0))
        box["graphdef"] = graphdef
        return state

    state = jax.eval_shape(build)
    return box["graphdef"], state


def root_keys(seed: int) -> dict[str, jax.Array]:
    """The run's named keys: ``init`` (parameters) and ``train`` (per-step randomness)."""
    init, train = jax.random.split(jax.random.key(seed))
    return {"init": init, "train": train}


# ----------------------------------------------------------------------------------------
# Steps


def _split_window(batch: dict) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array, jax.Array]:
    """Frame 0 of a window seeds the unroll; frames 1.. are predicted."""
    poses = batch["poses"]
    return batch["audio"][:, 1:], poses[:, 0], poses[:, 1:], batch["root"][:, 1:], batch["genre"]


def _unroll(config: Config, net, window: dict, audio, seed, target, genre, key,
            deterministic: bool) -> tuple[jax.Array, tuple | None, jax.Array | None]:
    """The model on one (batch of) window(s): ``(poses, root, nll)`` where ``root`` is what
    :func:`losses.total_loss` takes for a model that travels, else None, and ``nll (B, T)``
    a mixture head's score of each true frame in training (else None). In evaluation a
    mixture head dances its mode (temperature 0)."""
    if config.head == "mixture" and not deterministic:
        feat = window["root_feat"] if config.predict_root else None
        pred, root_out, nll = net.unroll_likelihood(
            audio, seed, target, key=key, genre=genre,
            seed_root=None if feat is None else feat[:, 0],
            target_root=None if feat is None else feat[:, 1:])
        travel = (None if feat is None
                  else (root_out, feat[:, 1:], window["contacts"][:, 1:]))
        return pred, travel, nll
    temperature = {"temperature": 0.0} if config.head == "mixture" else {}
    if not config.predict_root:
        pred, _, _ = net.unroll(audio, seed, None if deterministic else target, key=key,
                                genre=genre, deterministic=deterministic,
                                backward=config.backward, **temperature)
        return pred, None, None
    feat = window["root_feat"]
    pred, root_out, _ = net.unroll(audio, seed, None if deterministic else target, key=key,
                                   genre=genre, deterministic=deterministic,
                                   seed_root=feat[:, 0], target_root=feat[:, 1:],
                                   backward=config.backward, **temperature)
    return pred, (root_out, feat[:, 1:], window["contacts"][:, 1:]), None


def _loss(config: Config, pred, target, travel, nll, weights, fk_skel, root_pos):
    """:func:`losses.total_loss` of a window batch, with a mixture head's likelihood term
    (``weights["nll"]`` times the mean NLL per frame value, reported as ``"nll"``; its root
    features are inside the likelihood, so their squared error is reported, not weighted).
    """
    w = dict(weights)
    w_nll = w.pop("nll", 0.0)
    mixture = config.head == "mixture"
    total, terms = losses.total_loss(pred, target, w, config.fps, skel=fk_skel,
                                     root_pos=root_pos, fk_weight=config.fk_weight,
                                     root=travel, root_weight=0.0 if mixture else
                                     config.root_weight, contact_weight=config.contact_weight)
    if nll is not None:
        terms["nll"] = jnp.mean(nll)
        total = total + w_nll * terms["nll"]
    elif mixture:  # evaluation: the mode's free-running error, as a pose head's
        total = total + terms["mse"]
    return total, terms


def make_mesh(devices: int | None = None) -> Mesh:
    """A 1-D mesh with axis ``data`` over the first ``devices`` devices (default: all,
    across every process of a multi-host run)."""
    available = jax.devices()
    n = len(available) if devices is None else devices
    if not 1 <= n <= len(available):
        raise TrainError(f"--devices {n}: this run has {len(available)} device(s) "
                         f"({available[0].platform}); on a CPU, "
                         f"XLA_FLAGS=--xla_force_host_platform_device_count=N makes N")
    return Mesh(np.asarray(available[:n]), ("data",))


def make_steps(config: Config, graphdef: nnx.GraphDef, skel: skeleton.Skeleton | None = None,
               mesh: Mesh | None = None) -> tuple[Callable, Callable]:
    """Jitted pure ``train_step(state, batch, key) -> (state, metrics)`` and
    ``eval_step(params, batch) -> metrics``.

    ``batch``: audio (B, T, A), poses (B, T, J, 4), root (B, T, 3), genre (B,), and
    ``loss_weights`` {"mse", "laban"} scalars for this epoch (arrays, so a change of weights
    between epochs does not recompile). Evaluation feeds back the model's own output only
    (generation from the window's first real pose), no dropout.

    Data parallel: the batch is split along the mesh's ``data`` axis with ``shard_map``;
    each device computes the gradient of its examples and one ``pmean`` averages the
    gradients once per step (under plain jit the all-reduce landed inside the backward
    time scan, once per time step). Parameters and optimizer state are replicated. Every
    example draws its own randomness from ``fold_in(key, example index in the global
    batch)``, so results do not depend on the number of devices; the model runs once on
    the whole (per-device) batch, the keys passed as a batch (``DanceModel.unroll``), not
    under a per-example ``vmap``.
    """
    tx = make_optimizer(config)
    fk_skel = skel if config.fk_weight > 0 else None
    mesh = mesh or make_mesh(1)

    def batch_loss(params, windows, weights, keys):
        """Mean loss of a batch of windows, one model call; ``keys (B,)``: each window's
        draws (music hidden, teacher forcing, dropout) from its own key, as it would draw
        them alone (:meth:`dancejax.model.DanceModel.unroll`)."""
        audio, seed, target, root, genre = _split_window(windows)
        if config.audio_dropout > 0.0:
            # Hide a whole window's music (zeros: the training mean after normalising), so
            # that the pose and the genre input must carry the dance there.
            split = jax.vmap(jax.random.split)(keys)
            keys, audio_keys = split[:, 0], split[:, 1]
            hide = jax.vmap(lambda k: jax.random.bernoulli(k, config.audio_dropout))(
                audio_keys)
            audio = jnp.where(hide[:, None, None], jnp.zeros_like(audio), audio)
        pred, travel, nll = _unroll(config, model.merge(graphdef, params), windows, audio,
                                    seed, target, genre, keys, False)
        total, terms = _loss(config, pred, target, travel, nll, weights, fk_skel, root)
        return total, dict(terms, loss=total)

    def shard_grads(params, windows, weights, keys):
        grads, terms = jax.grad(batch_loss, has_aux=True)(params, windows, weights, keys)
        return jax.lax.pmean((grads, terms), "data")

    sharded = jax.shard_map(shard_grads, mesh=mesh,
                            in_specs=(P(), P("data"), P(), P("data")), out_specs=P(),
                            check_vma=False)  # zero LSTM carries are device-invariant

    @jax.jit
    def train_step(state: State, batch: dict, key: jax.Array) -> tuple[State, dict]:
        windows = {k: v for k, v in batch.items() if k != "loss_weights"}
        batch_size = windows["poses"].shape[0]
        keys = jax.vmap(jax.random.fold_in, in_axes=(None, 0))(key, jnp.arange(batch_size))
        grads, terms = sharded(state["params"], windows, batch["loss_weights"], keys)
        updates, opt_state = tx.update(grads, state["opt_state"], state["params"])
        params = optax.apply_updates(state["params"], updates)
        metrics = dict(terms, grad_norm=optax.tree.norm(grads))
        return {"params": params, "opt_state": opt_state, "step": state["step"] + 1}, metrics

    @jax.jit
    def eval_step(params: dict, batch: dict) -> dict:
        audio, seed, target, root, genre = _split_window(batch)
        pred, travel, _ = _unroll(config, model.merge(graphdef, params), batch, audio, seed,
                                  target, genre, None, True)
        total, terms = _loss(config, pred, target, travel, None, batch["loss_weights"],
                             fk_skel, root)
        return dict(terms, loss=total)

    return train_step, eval_step


def shard_batch(batch: dict, mesh: Mesh) -> dict:
    """Place a global batch (NumPy, identical on every process) on the mesh, split along
    ``data``; each process hands over only the rows its own devices hold."""
    data_sharding = NamedSharding(mesh, P("data"))
    out = {}
    for k, v in batch.items():
        if k == "loss_weights":
            out[k] = v
            continue
        if jax.process_count() == 1:
            out[k] = jax.device_put(v, data_sharding)
        else:
            n, pid = jax.process_count(), jax.process_index()
            rows = v.shape[0] // n
            out[k] = jax.make_array_from_process_local_data(
                data_sharding, v[pid * rows:(pid + 1) * rows], v.shape)
    return out


def step_key(train_key: jax.Array, step: int) -> jax.Array:
    return jax.random.fold_in(train_key, step)


def weights_for(config: Config, epoch: int) -> dict[str, jax.Array]:
    w = losses.loss_weights(config.loss, epoch, config.laban_weight)
    return {k: jnp.asarray(v, jnp.float32) for k, v in w.items()}


# ----------------------------------------------------------------------------------------
# The loop


def params_digest(params: Any) -> str:
    return checkpoint.params_digest(jax.device_get(params))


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
    a workdir of another run). ``devices``: how many devices share each batch (default:
    all; see :func:`make_steps`); in a multi-host run (after ``jax.distributed.initialize``)
    only process 0 writes logs and samples. ``stop_after``: end after that epoch (saved
    whatever ``save_every`` says), the learning-rate schedule still spanning
    ``config.epochs``, so that a long run is done in pieces with :func:`resume`.
    """
    workdir = Path(workdir).absolute()
    wd.check_writable(workdir)
    if stop_after is not None and stop_after <= (start_epoch or 0):
        raise TrainError(f"--stop-after {stop_after}: the run already has epoch "
                         f"{start_epoch or 0}; nothing to train")
    mesh = make_mesh(devices)
    lead = jax.process_index() == 0  # only the lead process writes logs and samples
    _check_batch(config, mesh)
    cache = Path(cache_dir) if cache_dir else data.default_cache_dir()
    dataset = data.load_dataset(data_root, config, cache_dir=cache, progress=progress)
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
                               info={"data_digest": data.data_digest(data_root)},
                               recognizer=fit_recognizer(config, dataset.train_songs,
                                                          dataset.genres, cache, log))
    ckpt = checkpoint.Checkpointer(workdir)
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
    come from the cache); ``python -m dancejax.export --recognizer-data`` fits it for a
    model saved without one."""
    t0 = time.time()
    recog = recognizer.fit(train_songs, genres, augment=config.recognizer_augment,
                           cache_dir=cache_dir, info={"fitted_on": "the run's training songs"})
    log(f"music-genre recognizer: {recog.info['songs']} songs, {recog.info['windows']} "
        f"10-s windows, {config.recognizer_augment} augmented copies each "
        f"({time.time() - t0:.0f} s)")
    return recog


def _start(bundle: checkpoint.Bundle, workdir: Path, ckpt: checkpoint.Checkpointer,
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
    (tensorboardX 2.6). A full disk is :class:`dancejax.io.DiskFullError` naming the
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

    def __init__(self, bundle: checkpoint.Bundle, dataset: data.Dataset, graphdef, mesh: Mesh,
                 workdir: Path, ckpt: checkpoint.Checkpointer, lead: bool, progress: bool,
                 log: Callable[[str], None]):
        config = bundle.config
        self.bundle, self.dataset, self.graphdef, self.mesh = bundle, dataset, graphdef, mesh
        self.workdir, self.ckpt, self.lead, self.progress = workdir, ckpt, lead, progress
        self.log = log if lead else (lambda _: None)
        self.keys = root_keys(config.seed)
        self.train_step, self.eval_step = make_steps(config, graphdef, dataset.skeleton, mesh)
        self.schedule = make_schedule(config, config.epochs * config.steps_per_epoch)
        self.val_examples = dataset.val or dataset.train[:1]
        self.val_batches = [data.windows(ex, dataset.stats, config.seq_len + 1)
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
        bar = tqdm(data.batches(self.dataset.train, self.dataset.stats,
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
                  dataset: data.Dataset, example: data.Example, max_frames: int = 600) -> None:
    """Write the model's prediction for (the start of) a clip (validation or training) as
    BVH (:func:`dancejax.generate.predict_clip`), on the spot."""

    quats = generate.predict_clip(graphdef, params, dataset.stats, example, max_frames).poses
    root = np.repeat(dataset.stats.root_mean[None], len(quats), axis=0)
    motion = skeleton.pose_to_motion(dataset.skeleton, root, quats, 1.0 / config.fps)
    path.parent.mkdir(parents=True, exist_ok=True)
    bvh.write(motion, path, overwrite=True)
