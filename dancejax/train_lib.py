"""Training: state, one jitted pure step, evaluation, and the epoch loop.

The training state is a plain pytree ``{"params", "opt_state", "step"}`` (params as a pure
nested dict); the model's structure (its NNX graph definition) is rebuilt from the config,
never pickled.

Randomness: ``PRNGKey(config.seed)`` is split once into named keys ``init`` and ``train``;
the key of step ``s`` is ``fold_in(train, s)``; the batches of epoch ``e`` come from a NumPy
generator seeded with ``(seed, e)``. So a run resumed from any saved epoch replays exactly
the batches and keys of an uninterrupted run, and its parameters match bit for bit
(``params_digest`` in ``history.jsonl``).

Workdir layout::

    workdir/config.json        the run's config (a workdir belongs to one run)
    workdir/pairing.json       which song was paired with which clip, at what offset
    workdir/history.jsonl      one line per epoch: losses, lr, seconds, params_digest
    workdir/checkpoints/N/     Orbax checkpoint of epoch N (+ config, skeleton, stats)
    workdir/samples/           validation predictions as BVH, every export_every epochs
    workdir/tb/                TensorBoard event files
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import nnx
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from dancejax import bvh, checkpoint, data, losses, skeleton
from dancejax import config as config_lib
from dancejax.config import Config
from dancejax.model import DanceModel

State = dict[str, Any]


class TrainError(RuntimeError):
    """Training cannot go on; the message says why and what is safe on disk."""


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


def init_model(config: Config, key: jax.Array) -> tuple[nnx.GraphDef, dict]:
    """(graphdef, params as a pure nested dict) of a freshly initialised model."""
    model = DanceModel(config, rngs=nnx.Rngs(params=key))
    graphdef, params = nnx.split(model, nnx.Param)
    return graphdef, nnx.to_pure_dict(params)


def create_state(config: Config, key: jax.Array) -> tuple[nnx.GraphDef, State]:
    """Build the model from ``config`` (key: the ``init`` key) and a fresh optimizer state.

    Returns (graphdef, state) with state = {"params", "opt_state", "step"}.
    """
    graphdef, params = init_model(config, key)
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


def merge(graphdef: nnx.GraphDef, params: dict) -> DanceModel:
    """The model with these parameters (works on traced values inside jit)."""
    return nnx.merge(graphdef, nnx.State(params))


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
    batch)``, so results do not depend on the number of devices.
    """
    tx = make_optimizer(config)
    fk_skel = skel if config.fk_weight > 0 else None
    mesh = mesh or make_mesh(1)

    def window_loss(params, window, weights, key, deterministic):
        """Loss of one window (no batch axis); batched with vmap."""
        window = jax.tree.map(lambda x: x[None], window)
        audio, seed, target, root, genre = _split_window(window)
        if config.audio_dropout > 0.0 and not deterministic:
            # Hide the whole window's music (zeros: the training mean after normalising),
            # so that the pose and the genre input must carry the dance there.
            key, audio_key = jax.random.split(key)
            hide = jax.random.bernoulli(audio_key, config.audio_dropout)
            audio = jnp.where(hide, jnp.zeros_like(audio), audio)
        model = merge(graphdef, params)
        pred, _ = model(audio, seed, None if deterministic else target, key=key, genre=genre,
                        deterministic=deterministic)
        total, terms = losses.total_loss(pred, target, weights, config.fps, skel=fk_skel,
                                         root_pos=root, fk_weight=config.fk_weight)
        return total, dict(terms, loss=total)

    def batch_loss(params, windows, weights, keys):
        totals, terms = jax.vmap(window_loss, in_axes=(None, 0, None, 0, None))(
            params, windows, weights, keys, False)
        return totals.mean(), jax.tree.map(jnp.mean, terms)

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
        pred, _ = merge(graphdef, params)(audio, seed, None, genre=genre, deterministic=True)
        total, terms = losses.total_loss(pred, target, batch["loss_weights"], config.fps,
                                         skel=fk_skel, root_pos=root,
                                         fk_weight=config.fk_weight)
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


def data_digest(root: str | os.PathLike) -> str:
    """sha256 over the corpus files' relative paths and bytes (what the model was fed)."""
    corpus = data.discover(root)
    h = hashlib.sha256()
    for genre in corpus.genres:
        for p in corpus.motion[genre] + corpus.music[genre]:
            h.update(str(p.relative_to(corpus.root)).encode())
            h.update(hashlib.sha256(p.read_bytes()).digest())
    return h.hexdigest()


def _write_text_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _read_history(path: Path) -> list[dict]:
    """The records of ``history.jsonl``. A last line cut short (the process was killed while
    writing it) is dropped; any other unreadable line is an error."""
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


def check_workdir(workdir: Path) -> None:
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


def check_resume_corpus(workdir: Path, epoch: int, dataset: data.Dataset,
                        data_root: str | os.PathLike) -> None:
    """A resumed run must be fed the corpus it was trained on: the same skeleton (joint
    names and hierarchy) and the same genres as its checkpoint of ``epoch``."""
    with checkpoint.Checkpointer(workdir) as ckpt:
        _, skel_dict, _, genres, _ = checkpoint.parse_meta(ckpt.meta(epoch))
    names, parents = list(skel_dict.get("names", [])), list(skel_dict.get("parents", []))
    corpus_names = list(dataset.skeleton.names)
    where = f"{data_root}: does not match the run in {workdir}"
    fix = "resume with the run's corpus, or start a new run in another --workdir"
    if len(corpus_names) != len(names):
        raise TrainError(f"{where}: its skeleton has {len(corpus_names)} joints, the run's "
                         f"has {len(names)}; {fix}")
    for j, (a, b) in enumerate(zip(corpus_names, names)):
        if a != b:
            raise TrainError(f"{where}: joint {j} is {a!r} in the corpus but {b!r} in the "
                             f"run's skeleton; {fix}")
    if list(dataset.skeleton.parents) != parents:
        raise TrainError(f"{where}: the joint hierarchy (parents) differs; {fix}")
    if list(dataset.genres) != genres:
        raise TrainError(f"{where}: its genres ({', '.join(dataset.genres)}) differ from the "
                         f"run's ({', '.join(genres)}); {fix}")


def resume_config(workdir: Path, *, resume_from: int | None, epochs: int | None,
                  lr: float | None) -> tuple[Config, int]:
    """The stored config of the run in ``workdir`` (with ``epochs``/``lr`` replaced if given)
    and the epoch to restart from: ``resume_from``, else the latest complete checkpoint."""
    cfg_path = workdir / "config.json"
    if not cfg_path.exists():
        raise TrainError(f"{workdir}: nothing to resume (no config.json)")
    run_config = config_lib.read(cfg_path)
    saved = checkpoint.Checkpointer(workdir).epochs()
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


def set_aside_later_epochs(workdir: Path, ckpt: checkpoint.Checkpointer, epoch: int,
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
    if (workdir / "history.jsonl").exists():
        (dest / "history.jsonl").write_text((workdir / "history.jsonl").read_text())
    ckpt.reload()
    log(f"restarting from epoch {epoch}: later checkpoints ({', '.join(map(str, later))}) "
        f"moved to {dest}")


def check_fresh_workdir(workdir: Path, config: Config, *, force: bool) -> None:
    """A workdir holds one run: another run's config or checkpoints there is an error unless
    ``force``, which clears the old checkpoints, samples and history first."""
    cfg_path = workdir / "config.json"
    has_ckpt = (workdir / "checkpoints").exists() and bool(checkpoint.Checkpointer(workdir).epochs())
    if not force:
        if has_ckpt or (cfg_path.exists() and cfg_path.read_text() != config_lib.dumps(config)):
            raise TrainError(f"{workdir}: holds another run (config.json or checkpoints); use "
                             f"--resume to continue it, --force to start over, or another "
                             f"--workdir")
        return
    import shutil
    for name in ("checkpoints", "samples", "tb"):
        shutil.rmtree(workdir / name, ignore_errors=True)
    (workdir / "history.jsonl").unlink(missing_ok=True)


def train(config: Config | None, workdir: str | os.PathLike, data_root: str | os.PathLike = "data",
          *, resume: bool = False, resume_from: int | None = None, epochs: int | None = None,
          lr: float | None = None, force: bool = False,
          cache_dir: str | os.PathLike | None = None, progress: bool = True,
          devices: int | None = None, log: Callable[[str], None] = print) -> list[dict]:
    """Train a new run in ``workdir`` on the corpus at ``data_root``, or resume one.

    Resuming (``resume`` or ``resume_from``) takes the run's stored config (``config`` is
    ignored) with ``epochs`` and ``lr`` replaced if given. ``devices``: how many devices
    share each batch (default: all; see :func:`make_steps`); in a multi-host run (after
    ``jax.distributed.initialize``) only process 0 writes logs and samples. Returns the
    history (one dict per epoch of the whole run).
    """
    from tensorboardX import SummaryWriter
    from tqdm.auto import tqdm

    workdir = Path(workdir).absolute()
    cache = Path(cache_dir) if cache_dir else data.default_cache_dir()
    check_workdir(workdir)
    mesh = make_mesh(devices)
    lead = jax.process_index() == 0  # only the lead process writes logs and samples
    if config is not None and config.batch_size % mesh.size:
        raise TrainError(f"batch size {config.batch_size} does not split over "
                         f"{mesh.size} devices")
    start_epoch = None
    if resume or resume_from is not None:
        config, start_epoch = resume_config(workdir, resume_from=resume_from, epochs=epochs,
                                            lr=lr)
    elif config is None:
        raise TrainError("a config is needed to start a new run")
    elif epochs is not None:
        config = config.replace(epochs=epochs)
    dataset = data.load_dataset(data_root, config, cache_dir=cache, progress=progress)
    if start_epoch is not None:  # before anything in the workdir is rewritten
        check_resume_corpus(workdir, start_epoch, dataset, data_root)
    config = config.replace(num_joints=dataset.skeleton.num_joints,
                            num_genres=len(dataset.genres),
                            audio_dim=int(dataset.train[0].audio.shape[1]))
    if config.batch_size % mesh.size:
        raise TrainError(f"batch size {config.batch_size} does not split over "
                         f"{mesh.size} devices")
    try:
        workdir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise TrainError(f"{workdir}: cannot create the workdir ({e.strerror or e})") from None
    if start_epoch is None and lead:
        check_fresh_workdir(workdir, config, force=force)
    if lead:
        _write_text_atomic(workdir / "config.json", config_lib.dumps(config))
        _write_text_atomic(workdir / "pairing.json",
                           json.dumps(data.pairing_table(dataset), indent=1) + "\n")

    keys = root_keys(config.seed)
    ckpt = checkpoint.Checkpointer(workdir)
    meta = checkpoint.make_meta(config, dataset.skeleton.to_dict(),
                                {k: v for k, v in vars(dataset.stats).items()},
                                list(dataset.genres),
                                info={"data_digest": data_digest(data_root)})
    replicated = NamedSharding(mesh, P())
    if start_epoch is None:
        graphdef, state = create_state(config, keys["init"])
        history: list[dict] = []
    else:
        if lead:
            set_aside_later_epochs(workdir, ckpt, start_epoch, log)
        graphdef, target = abstract_state(config)
        target = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype,
                                                             sharding=replicated), target)
        state, _ = ckpt.restore(start_epoch, target)
        history = [h for h in _read_history(workdir / "history.jsonl")
                   if h["epoch"] <= start_epoch]
        log(f"resuming from epoch {start_epoch} (step {int(state['step'])})"
            + (f" with lr {config.lr:g}" if lr is not None else ""))
    state = jax.device_put(state, replicated)
    if lead:
        _write_text_atomic(workdir / "history.jsonl",
                           "".join(json.dumps(h) + "\n" for h in history))

    train_step, eval_step = make_steps(config, graphdef, dataset.skeleton, mesh)
    schedule = make_schedule(config, config.epochs * config.steps_per_epoch)
    val_examples = dataset.val or dataset.train[:1]
    val_batches = [data.windows(ex, dataset.stats, config.seq_len + 1) for ex in val_examples]
    writer = SummaryWriter(str(workdir / "tb")) if lead else None
    first = (start_epoch or 0) + 1
    try:
        for epoch in range(first, config.epochs + 1):
            t0 = time.time()
            weights = weights_for(config, epoch)
            sums: dict[str, float] = {}
            bar = tqdm(data.batches(dataset.train, dataset.stats, batch_size=config.batch_size,
                                    seq_len=config.seq_len + 1, seed=config.seed, epoch=epoch,
                                    steps=config.steps_per_epoch,
                                    genre_balance=config.genre_balance,
                                    augment_turn=config.augment_turn),
                       total=config.steps_per_epoch, desc=f"epoch {epoch}/{config.epochs}",
                       disable=not (progress and lead), leave=False)
            for batch in bar:
                step = int(state["step"])
                batch = shard_batch(dict(batch, loss_weights=weights), mesh)
                state, metrics = train_step(state, batch, step_key(keys["train"], step))
                metrics = jax.device_get(metrics)
                if not all(math.isfinite(float(v)) for v in metrics.values()):
                    saved = ckpt.epochs()
                    raise TrainError(
                        f"non-finite loss at epoch {epoch}, step {step} "
                        f"({', '.join(f'{k}={float(v):.4g}' for k, v in metrics.items())}); "
                        f"stopped; last good checkpoint: "
                        f"{'epoch ' + str(saved[-1]) if saved else 'none'}")
                for k, v in metrics.items():
                    sums[k] = sums.get(k, 0.0) + float(v)
                bar.set_postfix(loss=f"{float(metrics['loss']):.4f}")
            record: dict[str, Any] = {"epoch": epoch, "step": int(state["step"])}
            record.update({f"train_{k}": v / config.steps_per_epoch for k, v in sums.items()})
            record.update({f"val_{k}": v for k, v in evaluate(eval_step, state["params"],
                                                              val_batches, weights).items()})
            record["lr"] = float(schedule(int(state["step"]) - 1))
            record["seconds"] = round(time.time() - t0, 3)
            record["params_digest"] = params_digest(state["params"])
            history.append(record)
            if lead:
                with open(workdir / "history.jsonl", "a") as f:
                    f.write(json.dumps(record) + "\n")
                for k, v in record.items():
                    if k not in ("epoch", "step", "params_digest"):
                        writer.add_scalar(k.replace("_", "/", 1), v, epoch)
                writer.flush()
            if epoch % config.save_every == 0 or epoch == config.epochs:
                ckpt.save(epoch, state, dict(meta, info=dict(meta["info"], epoch=epoch)))
            if lead and (epoch % config.export_every == 0 or epoch == config.epochs):
                export_sample(workdir / "samples" / f"epoch_{epoch:04d}.bvh", config, graphdef,
                              state["params"], dataset, val_examples[0])
            (log if lead else (lambda _: None))(f"epoch {epoch}: train loss {record.get('train_loss', float('nan')):.4f}, "
                f"val loss {record.get('val_loss', float('nan')):.4f} ({record['seconds']:.1f}s)")
    except (OSError, checkpoint.CheckpointError) as e:  # a full disk, a vanished folder, ...
        saved = ckpt.epochs()
        what = str(e) if isinstance(e, checkpoint.CheckpointError) or e.filename else (
            f"{workdir}: {e}")
        raise TrainError(f"{' '.join(what.split())}; training stopped; the checkpoints "
                         f"already saved are intact (last: "
                         f"{'epoch ' + str(saved[-1]) if saved else 'none'})") from e
    finally:
        if writer is not None:
            writer.close()
        ckpt.close()
    return history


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
    """Write the model's prediction for (the start of) a validation clip as BVH, generated
    from the clip's first real pose with its paired music."""
    from dancejax.model import generate

    n = min(example.num_frames, max_frames)
    audio = data.normalize_audio(example.audio[:n], dataset.stats)[None]
    seed = example.quats[:1]
    genre = jnp.asarray([example.genre_id], jnp.int32)
    poses = generate(merge(graphdef, params), jnp.asarray(audio[:, 1:]), jnp.asarray(seed),
                     genre=genre)
    quats = np.concatenate([seed, np.asarray(poses[0])], axis=0)
    root = np.repeat(dataset.stats.root_mean[None], n, axis=0)
    motion = skeleton.pose_to_motion(dataset.skeleton, root, quats, 1.0 / config.fps)
    path.parent.mkdir(parents=True, exist_ok=True)
    bvh.write(motion, path, overwrite=True)
