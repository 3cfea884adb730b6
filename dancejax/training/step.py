"""One pure jitted training step, ``step(state, batch, key) -> (state, metrics)``, and
what it is built from: the state, the optimizer and its schedule, the keys, the device
mesh.

The training state is a plain pytree ``{"params", "opt_state", "step"}`` (params as a pure
nested dict); the model's structure (its NNX graph definition) is rebuilt from the config,
never pickled. Randomness: ``PRNGKey(config.seed)`` is split once into named keys ``init``
and ``train`` (:func:`root_keys`); the key of step ``s`` is ``fold_in(train, s)``
(:func:`step_key`), and each example draws from its index in the global batch, so results
do not depend on the device count. :mod:`dancejax.training.loop` runs the epochs.
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import nnx
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from dancejax.core.config import Config
from dancejax.motion import skeleton
from dancejax.nn import cell, losses, unroll
from dancejax.training.workdir import TrainError

State = dict[str, Any]

__all__ = ["State", "abstract_state", "create_state", "make_mesh", "make_optimizer",
           "make_schedule", "make_steps", "root_keys", "shard_batch", "split_window",
           "step_key", "weights_for"]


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
    graphdef, params = cell.init(config, key)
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


def split_window(batch: dict) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array, jax.Array]:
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
        pred, root_out, nll = unroll.unroll_likelihood(net, 
            audio, seed, target, key=key, genre=genre,
            seed_root=None if feat is None else feat[:, 0],
            target_root=None if feat is None else feat[:, 1:])
        travel = (None if feat is None
                  else (root_out, feat[:, 1:], window["contacts"][:, 1:]))
        return pred, travel, nll
    temperature = {"temperature": 0.0} if config.head == "mixture" else {}
    if not config.predict_root:
        pred, _, _ = unroll.unroll(net, audio, seed, None if deterministic else target, key=key,
                                genre=genre, deterministic=deterministic,
                                backward=config.backward, **temperature)
        return pred, None, None
    feat = window["root_feat"]
    pred, root_out, _ = unroll.unroll(net, audio, seed, None if deterministic else target, key=key,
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
    the whole (per-device) batch, the keys passed as a batch
    (:func:`dancejax.nn.unroll.unroll`), not under a per-example ``vmap``.
    """
    tx = make_optimizer(config)
    fk_skel = skel if config.fk_weight > 0 else None
    mesh = mesh or make_mesh(1)

    def batch_loss(params, windows, weights, keys):
        """Mean loss of a batch of windows, one model call; ``keys (B,)``: each window's
        draws (music hidden, teacher forcing, dropout) from its own key, as it would draw
        them alone (:func:`dancejax.nn.unroll.unroll`)."""
        audio, seed, target, root, genre = split_window(windows)
        if config.audio_dropout > 0.0:
            # Hide a whole window's music (zeros: the training mean after normalising), so
            # that the pose and the genre input must carry the dance there.
            split = jax.vmap(jax.random.split)(keys)
            keys, audio_keys = split[:, 0], split[:, 1]
            hide = jax.vmap(lambda k: jax.random.bernoulli(k, config.audio_dropout))(
                audio_keys)
            audio = jnp.where(hide[:, None, None], jnp.zeros_like(audio), audio)
        pred, travel, nll = _unroll(config, cell.merge(graphdef, params), windows, audio,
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
        audio, seed, target, root, genre = split_window(batch)
        pred, travel, _ = _unroll(config, cell.merge(graphdef, params), batch, audio, seed,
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
