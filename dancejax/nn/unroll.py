"""The unroll: :class:`dancejax.nn.cell.DanceModel`'s one-step cell scanned over a window
or a chunk of a song with ``jax.lax.scan``, carrying the LSTM states and the last
prediction (acLSTM: the model is fed its own previous pose).

Which pose is fed into step ``t`` (see :func:`feed_mask`): ``t = 0`` gets the seed pose;
``t > 0`` gets either the ground truth ``target_poses[:, t-1]`` or the model's own
``pred[:, t-1]``, chosen per step and per batch element by PRNG keys (teacher forcing
with probability ``teacher_forcing``) or by the deterministic acLSTM schedule of
``condition_length`` ground-truth frames alternating with as many own-output frames.

Three scans share that feeding: a pose head's (:func:`unroll`, which JAX differentiates,
or :mod:`dancejax.nn.recurrence`'s own backward pass with ``backward="custom"``) and a
mixture head's, whose draws are fed back (:func:`unroll_likelihood` also scores the true
frames).

Shapes: B batch, T frames, A = audio_dim, J = num_joints.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from flax import nnx

from dancejax.nn import recurrence
from dancejax.nn.cell import DanceModel, bernoulli, fold_in, per_example, split_keys
from dancejax.nn.recurrence import Carry

Array = jax.Array


class FinalState(NamedTuple):
    """What an unroll ends with; feed it to the next chunk to continue seamlessly."""

    carry: Carry  # LSTM states after the last frame
    pose: Array  # (B, J, 4) the last predicted pose: the next chunk's seed_pose
    root: Array | None = None  # (B, 3) the last root features, for a model that travels


def feed_mask(key: Array | None, num_steps: int, batch_size: int,
              teacher_forcing: float | Array, condition_length: int) -> Array:
    """Which steps are fed the ground-truth previous pose rather than the model's own.

    Args:
      key: PRNG key; step ``t`` draws from ``fold_in(key, t)``. Unused (may be None)
        when ``condition_length > 0``.
      num_steps: T. batch_size: B.
      teacher_forcing: probability of ground truth per (step, batch element), used when
        ``condition_length == 0``. May be traced.
      condition_length: N > 0 selects the acLSTM schedule: ground truth when
        ``(t // N) % 2 == 0``, i.e. N ground-truth frames, N own-output frames, ...
        Must be a Python int.

    Returns:
      ``(T, B)`` bool, True = feed ground truth. Row 0 is irrelevant to the model (step 0
      is always fed the seed pose).
    """
    if condition_length < 0:
        raise ValueError(f"condition_length must not be negative, got {condition_length}")
    if condition_length > 0:
        t = jnp.arange(num_steps)
        row = (t // condition_length) % 2 == 0
        return jnp.broadcast_to(row[:, None], (num_steps, batch_size))
    if key is None:
        raise ValueError("feed_mask needs a key when condition_length == 0")
    keys = jax.vmap(lambda t: jax.random.fold_in(key, t))(jnp.arange(num_steps))
    return jax.vmap(lambda k: jax.random.bernoulli(k, teacher_forcing, (batch_size,)))(keys)


def _fed(prev_pred: Array, prev_root, x: dict, training: bool, travels: bool):
    """What one step of an unroll is fed: ``(pose (B, J, 4), root features (B, 3) or
    ())``, the ground truth where the step's teacher-forcing mask says so (training), else
    the model's own previous output."""
    if not training:
        return prev_pred, prev_root
    fed = jnp.where(x["mask"][:, None, None], x["gt"], prev_pred)
    if travels:
        prev_root = jnp.where(x["mask"][:, None], x["gt_root"], prev_root)
    return fed, prev_root


def unroll_poses(net: DanceModel, audio: Array, seed_pose: Array,
                 target_poses: Array | None = None, *, key: Array | None = None,
                 genre: Array | None = None, teacher_forcing: float | Array | None = None,
                 condition_length: int | None = None, deterministic: bool = False,
                 carry: Carry | None = None) -> tuple[Array, FinalState]:
    """``(poses (B, T, J, 4), FinalState)``: :func:`unroll` without the root output."""
    poses, _, final = unroll(net, audio, seed_pose, target_poses, key=key, genre=genre,
                             teacher_forcing=teacher_forcing,
                             condition_length=condition_length,
                             deterministic=deterministic, carry=carry)
    return poses, final


def unroll(net: DanceModel, audio: Array, seed_pose: Array,
           target_poses: Array | None = None, *, key: Array | None = None,
           genre: Array | None = None, teacher_forcing: float | Array | None = None,
           condition_length: int | None = None, deterministic: bool = False,
           carry: Carry | None = None, seed_root: Array | None = None,
           target_root: Array | None = None, backward: str = "autodiff",
           temperature: float | Array = 1.0, start: int | Array = 0
           ) -> tuple[Array, Array | None, FinalState]:
    """Unroll over T frames with ``jax.lax.scan``; step t predicts frame t.

    Args:
      audio: ``(B, T, A)`` audio features.
      seed_pose: ``(B, J, 4)`` the pose fed into step 0 (the frame before the window).
      target_poses: ``(B, T, J, 4)`` ground truth, or None for generation.
      key: PRNG key, split once into ``tf_key`` (teacher-forcing draws, see
        :func:`feed_mask`) and ``dropout_key`` (``fold_in(dropout_key, t)`` per step).
        Needed in training unless neither randomness is used. Or ``(B,)`` keys, one
        per example: each example then draws exactly what it would draw unrolled
        alone (batch 1) with its key, so a batch's result does not depend on how it
        is split (training's semantics, :func:`dancejax.training.step.make_steps`).
      genre: ``(B,) int32`` when ``config.genre_embedding > 0``; else ignored.
      teacher_forcing / condition_length: default to the config's values.
        ``condition_length`` must be a Python int.
      deterministic: True, or ``target_poses`` None, means generation: no dropout and
        always the model's own previous output.
      carry: LSTM states to start from (default zeros), e.g. ``FinalState.carry`` of
        the previous chunk.
      seed_root, target_root: for a model that travels (``config.predict_root``), the
        root features ``(B, 3)`` fed into step 0 (default zeros: still, at the mean
        height) and ``(B, T, 3)`` the true ones (fed where the true pose is).
      backward: how training differentiates the recurrence: "autodiff" (default: JAX's
        own reverse of the scan) or "custom" (:mod:`dancejax.nn.recurrence`: the weight
        gradients as one product each after the backward scan). Same values and,
        within float rounding, the same gradients; only the speed differs
        (BENCHMARKS.md).
      temperature: a mixture head's sampling temperature (:func:`dancejax.nn.mixture.sample`;
        training draws at 1). start: the index of the first frame (a chunk's offset in
        its song): frame ``t`` draws from ``fold_in(sample_key, t)``, so a song danced
        in chunks draws the noise it draws in one piece. A mixture head's key is split
        into three (teacher forcing, dropout, sampling) in training and is the sampling
        key in generation (default ``jax.random.key(0)``).

    Teacher forcing: the thesis says the ground truth "replaces the hidden state" of
    the second LSTM, which cannot be meant literally (that state has 500 units, a pose
    172 numbers). We feed the ground-truth previous pose in place of the predicted one
    as the input of stack A, as acLSTM does.

    Returns:
      ``(poses (B, T, J, 4), root (B, T, 5) or None, FinalState)``; unrolling T frames
      at once equals unrolling them in chunks that each start from the previous
      FinalState.
    """
    poses, roots, _, final = _unroll(
        net, audio, seed_pose, target_poses, key=key, genre=genre,
        teacher_forcing=teacher_forcing, condition_length=condition_length,
        deterministic=deterministic, carry=carry, seed_root=seed_root, target_root=target_root,
        backward=backward, temperature=temperature, start=start, want_nll=False)
    return poses, roots, final


def unroll_likelihood(net: DanceModel, audio: Array, seed_pose: Array, target_poses: Array, *,
                      key: Array, genre: Array | None = None,
                      seed_root: Array | None = None, target_root: Array | None = None
                      ) -> tuple[Array, Array | None, Array]:
    """A mixture head in training: :func:`unroll` fed as in training (teacher forcing,
    dropout, its own draws fed back) that also scores every true frame:
    ``(poses (B, T, J, 4) drawn, root (B, T, 5) or None, nll (B, T))``, ``nll`` from
    :meth:`DanceModel.frame_nll` under the mixture of the step that predicts the frame."""
    if not net.mixture:
        raise ValueError("unroll_likelihood needs a model with head 'mixture'")
    poses, roots, nll, _ = _unroll(
        net, audio, seed_pose, target_poses, key=key, genre=genre, teacher_forcing=None,
        condition_length=None, deterministic=False, carry=None, seed_root=seed_root,
        target_root=target_root, backward="autodiff", temperature=1.0, start=0,
        want_nll=True)
    return poses, roots, nll


def _unroll(net: DanceModel, audio, seed_pose, target_poses, *, key, genre, teacher_forcing,
            condition_length, deterministic, carry, seed_root, target_root, backward,
            temperature, start, want_nll):
    """:func:`unroll`, and the per-frame NLL ``(B, T)`` where ``want_nll`` (else None)."""
    bsz, num_steps = _check_shapes(net, audio, seed_pose, target_poses)
    training = (not deterministic) and target_poses is not None
    use_dropout = training and net.config.dropout > 0.0
    tf_key, dropout_key, sample_key, hide_key = _split_key(
        net, key, training, use_dropout, teacher_forcing, condition_length)
    emb = net.encode(audio)  # (B, T, E), all frames at once, outside the scan
    genre_emb = net.embed_genre(genre, bsz)
    if carry is None:
        carry = net.init_carry(bsz)
    travels = bool(net.root_out)
    if travels and seed_root is None:
        seed_root = jnp.zeros((bsz, 3), net.head.kernel.dtype)
    xs: dict[str, Any] = {"t": jnp.arange(num_steps) + start,
                          "emb": jnp.swapaxes(emb, 0, 1)}
    if training:
        xs["gt"], xs["mask"] = _teacher_feed(net, tf_key, seed_pose, target_poses,
                                             teacher_forcing, condition_length)
        if travels:
            if target_root is None:
                raise ValueError("a model that travels needs target_root in training")
            prev = jnp.concatenate([seed_root[:, None], target_root[:, :-1]], axis=1)
            xs["gt_root"] = jnp.swapaxes(prev, 0, 1)  # (T, B, 3)
    if hide_key is not None:  # pose dropout: which steps do not see the fed pose
        xs["hide"] = (jax.vmap(lambda k: feed_mask(k, num_steps, 1,
                                                   net.config.pose_dropout, 0)[:, 0],
                               out_axes=1)(hide_key) if per_example(hide_key)
                      else feed_mask(hide_key, num_steps, bsz, net.config.pose_dropout, 0))
    if want_nll:  # the true frame each step predicts, to score it
        xs["target"] = jnp.swapaxes(target_poses, 0, 1)
        if travels:
            xs["target_root"] = jnp.swapaxes(target_root, 0, 1)

    if backward not in ("custom", "autodiff"):
        raise ValueError(f"backward must be 'custom' or 'autodiff', got {backward!r}")
    if net.mixture:
        return _mixture_scan(net, xs, carry, seed_pose, seed_root, genre_emb,
                             dropout_key if use_dropout else None, training, sample_key,
                             temperature)
    keep_key = dropout_key if use_dropout else None
    if training and backward == "custom":
        poses, roots, final = _custom_scan(net, xs, carry, seed_pose, seed_root,
                                           genre_emb, keep_key, bsz)
    else:
        poses, roots, final = _autodiff_scan(net, xs, carry, seed_pose, seed_root,
                                             genre_emb, keep_key, training)
    return poses, roots, None, final


def _mixture_scan(net: DanceModel, xs, carry, seed_pose, seed_root, genre_emb, dropout_key,
                  training, sample_key, temperature):
    """:func:`unroll` of a mixture head: each step's draw is its output and what the
    next step is fed (without a gradient through the feedback); with ``xs["target"]``
    each true frame is scored too."""
    travels = bool(net.root_out)

    def body(state, x):
        lstm, prev_pred, prev_root = state
        fed, fed_root = _fed(prev_pred, prev_root, x, training, travels)
        dk = fold_in(dropout_key, x["t"]) if dropout_key is not None else None
        seen = jnp.where(x["hide"][:, None, None], 0.0, fed) if "hide" in x else fed
        lstm, h = net.hidden(lstm, x["emb"], seen, genre_emb, dropout_key=dk,
                             prev_root=fed_root)
        sk = fold_in(sample_key, x["t"]) if sample_key is not None else None
        pose, root, params = net.draw(net.head(h), sk, temperature, fed)
        nll = (net.frame_nll(params, fed, x["target"], x.get("target_root"))
               if "target" in x else ())
        fed_next = jax.lax.stop_gradient(pose)
        fed_root_next = jax.lax.stop_gradient(root[:, :3]) if travels else prev_root
        return (lstm, fed_next, fed_root_next), (pose, root if travels else (), nll)

    dtype = net.head.kernel.dtype
    init = (carry, seed_pose.astype(dtype), seed_root if travels else ())
    (carry, last, last_root), (poses, roots, nll) = jax.lax.scan(body, init, xs)
    final = FinalState(carry=carry, pose=last, root=last_root if travels else None)
    roots = jnp.swapaxes(roots, 0, 1) if travels else None
    nll = jnp.swapaxes(nll, 0, 1) if "target" in xs else None
    return jnp.swapaxes(poses, 0, 1), roots, nll, final


def _autodiff_scan(net: DanceModel, xs, carry, seed_pose, seed_root, genre_emb, dropout_key,
                   training):
    """:func:`unroll` with ``jax.lax.scan`` over :meth:`DanceModel.step` (JAX
    differentiates it)."""
    travels = bool(net.root_out)

    # The body closes over `net` and only reads its parameters: no NNX state changes
    # inside the scan, so it works under nnx.jit / nnx.grad and jax.jit of nnx.merge.
    def body(state, x):
        lstm, prev_pred, prev_root = state
        fed, fed_root = _fed(prev_pred, prev_root, x, training, travels)
        dk = fold_in(dropout_key, x["t"]) if dropout_key is not None else None
        lstm, pose, root = net.step(lstm, x["emb"], fed, genre_emb, dropout_key=dk,
                                    prev_root=fed_root)
        if not travels:
            return (lstm, pose, prev_root), (pose, ())
        return (lstm, pose, root[:, :3]), (pose, root)

    dtype = net.head.kernel.dtype  # float32, or float64 in a gradient check
    init = (carry, seed_pose.astype(dtype), seed_root if travels else ())
    (carry, last, last_root), (poses, roots) = jax.lax.scan(body, init, xs)
    final = FinalState(carry=carry, pose=last, root=last_root if travels else None)
    roots = jnp.swapaxes(roots, 0, 1) if travels else None
    return jnp.swapaxes(poses, 0, 1), roots, final


def _custom_scan(net: DanceModel, xs, carry, seed_pose, seed_root, genre_emb, dropout_key,
                 bsz):
    """:func:`unroll` in training through :func:`dancejax.nn.recurrence.unroll`."""
    travels = bool(net.root_out)
    static = recurrence.Static(conditioning=net.conditioning, num_joints=net.num_joints,
                               travels=travels, dropout=float(net.config.dropout),
                               training=True)
    params = nnx.to_pure_dict(nnx.state(net, nnx.Param))
    w = {k: params[k] for k in ("lstm_a", "lstm_b", "head", "film_a", "film_b")
         if k in params}
    steps = {k: v for k, v in xs.items() if k != "t"}
    if dropout_key is not None:  # the masks DanceModel.step draws, step by step
        shape = (bsz, net.config.lstm_a_size)
        rate = net.config.dropout
        steps["keep"] = jax.vmap(lambda t: bernoulli(
            fold_in(dropout_key, t), 1.0 - rate, shape))(xs["t"])
    init = (carry, seed_pose.astype(net.head.kernel.dtype), seed_root if travels else ())
    (carry, last, last_root), (poses, roots) = recurrence.unroll(
        static, w, genre_emb, init, steps)
    final = FinalState(carry=carry, pose=last, root=last_root if travels else None)
    roots = jnp.swapaxes(roots, 0, 1) if travels else None
    return jnp.swapaxes(poses, 0, 1), roots, final


def _schedule(net: DanceModel, teacher_forcing, condition_length) -> tuple[Any, int, bool]:
    """``(tf, n, tf_is_const)``: the feeding settings, defaulting to the config's; a
    keyed draw is only needed for a probability strictly between 0 and 1."""
    tf = net.config.teacher_forcing if teacher_forcing is None else teacher_forcing
    n = net.config.condition_length if condition_length is None else condition_length
    return tf, n, isinstance(tf, (int, float)) and tf in (0.0, 1.0)


def _split_key(net: DanceModel, key, training, use_dropout, teacher_forcing, condition_length):
    """``(tf_key, dropout_key, sample_key, hide_key)`` from ``key``; None where not
    needed. A pose head splits it in two (no sample key); a mixture head in three in
    training (four with ``config.pose_dropout``: the pose-dropout draws), and samples
    from ``key`` itself in generation."""
    _, n, tf_is_const = _schedule(net, teacher_forcing, condition_length)
    need_tf_key = training and n == 0 and not tf_is_const
    if (use_dropout or need_tf_key or (training and net.mixture)) and key is None:
        raise ValueError("training (target_poses given, deterministic=False) needs a key "
                         "for dropout / teacher-forcing / sampling draws")
    if net.mixture and not training:
        return None, None, key, None
    if key is None:
        return None, None, None, None
    if net.mixture and net.config.pose_dropout > 0:
        return split_keys(key, 4)
    if net.mixture:
        return (*split_keys(key, 3), None)
    return (*split_keys(key), None, None)


def _teacher_feed(net: DanceModel, tf_key, seed_pose, target_poses, teacher_forcing,
                  condition_length) -> tuple[Array, Array]:
    """``(gt (T, B, J, 4), mask (T, B))``: the ground-truth previous pose of each step
    (frame t-1; step 0 sees the seed anyway) and whether it is fed (:func:`feed_mask`)."""
    bsz, num_steps = target_poses.shape[:2]
    tf, n, tf_is_const = _schedule(net, teacher_forcing, condition_length)
    if n == 0 and tf_is_const:
        mask = jnp.full((num_steps, bsz), bool(tf))
    else:
        mask = (jax.vmap(lambda k: feed_mask(k, num_steps, 1, tf, n)[:, 0], out_axes=1)(
            tf_key) if per_example(tf_key) else feed_mask(tf_key, num_steps, bsz, tf, n))
    prev_gt = jnp.concatenate([seed_pose[:, None], target_poses[:, :-1]], axis=1)
    return jnp.swapaxes(prev_gt, 0, 1), mask


def _check_shapes(net: DanceModel, audio, seed_pose, target_poses) -> tuple[int, int]:
    cfg = net.config
    j = net.num_joints
    if audio.ndim != 3 or audio.shape[-1] != cfg.audio_dim:
        raise ValueError(f"audio must be (B, T, {cfg.audio_dim}), got {audio.shape}")
    bsz, num_steps = audio.shape[:2]
    if seed_pose.shape != (bsz, j, 4):
        raise ValueError(f"seed_pose must be ({bsz}, {j}, 4), got {seed_pose.shape}")
    if target_poses is not None and target_poses.shape != (bsz, num_steps, j, 4):
        raise ValueError(f"target_poses must be ({bsz}, {num_steps}, {j}, 4), "
                         f"got {target_poses.shape}")
    return bsz, num_steps
