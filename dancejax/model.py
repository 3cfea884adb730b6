"""The thesis network in Flax NNX: audio MLP -> LSTM stack A -> LSTM stack B -> quaternions.

Per frame ``t`` (thesis sizes in brackets)::

    e_t   = MLP(audio_t)                          audio_dim [6150] -> ... -> E [172], ReLU
    x_t   = e_t ++ flatten(prev_pose_t) [++ g]    E + J*4 [+ genre_embedding]
    h^A_t = LSTM_A(x_t)                           lstm_a_layers x lstm_a_size [2 x 500]
            (genre_conditioning "every_layer": g beside every layer's input and the head's;
             "film": no g in x_t, each layer's output scaled and shifted per genre instead)
    h^A_t = dropout(h^A_t)                        training only, rate config.dropout
    h^B_t = LSTM_B(h^A_t)                         lstm_b_layers x lstm_b_size [2 x 500]
    pose_t = normalize(reshape(Dense(h^B_t)))     (J, 4) unit wxyz quaternions
            (head "mixture": Dense(h^B_t) parametrises a mixture of Gaussians over the
             frame, dancejax.mixture, and pose_t is a draw from it, keyed per frame)

The audio MLP does not depend on the recurrence, so :meth:`DanceModel.encode` runs it
over all frames at once, outside the scan. :meth:`DanceModel.step` is one step of the
recurrence and :meth:`DanceModel.__call__` unrolls it with ``jax.lax.scan``, carrying the
LSTM states and the last prediction (acLSTM: the model is fed its own previous pose).

Which pose is fed into step ``t`` (see :func:`feed_mask`): ``t = 0`` gets the seed pose;
``t > 0`` gets either the ground truth ``target_poses[:, t-1]`` or the model's own
``pred[:, t-1]``, chosen per step and per batch element by PRNG keys (teacher forcing
with probability ``teacher_forcing``) or by the deterministic acLSTM schedule of
``condition_length`` ground-truth frames alternating with as many own-output frames.

Shapes: B batch, T frames, A = audio_dim, E = encoder_sizes[-1], J = num_joints.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from dancejax import mixture, quat, recurrence
from dancejax.recurrence import Carry  # model.Carry, as always
from dancejax.config import Config

Array = jax.Array


@dataclasses.dataclass(frozen=True)
class Stats:
    """What a model runs with besides its parameters: statistics of its training split
    (computed by :func:`dancejax.data.compute_stats`, saved with every checkpoint).

    audio_mean, audio_std: (A,) of log1p(features); root_mean, root_std: (3,);
    seed_poses: (G, J, 4) a real starting pose per genre (first frame of its first training
    clip) used to start generation.
    """

    audio_mean: np.ndarray
    audio_std: np.ndarray
    root_mean: np.ndarray
    root_std: np.ndarray
    seed_poses: np.ndarray


class FinalState(NamedTuple):
    """What an unroll ends with; feed it to the next chunk to continue seamlessly."""

    carry: Carry  # LSTM states after the last frame
    pose: Array  # (B, J, 4) the last predicted pose: the next chunk's seed_pose
    root: Array | None = None  # (B, 3) the last root features, for a model that travels


ROOT_OUT = 5  # per frame: root features (side, forward velocity, height; normalised) + 2
#               contact logits (left, right), for a model with config.predict_root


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


def _per_example(key: Array | None) -> bool:
    """Whether ``key`` is a batch of typed keys ``(B,)``, one per example."""
    return key is not None and jnp.ndim(key) == 1


def _split(key: Array, num: int = 2) -> tuple[Array, ...]:
    """``num`` keys from one, or ``num`` ``(B,)`` batches from a batch (each example's own
    split)."""
    if _per_example(key):
        parts = jax.vmap(lambda k: jax.random.split(k, num))(key)
        return tuple(parts[:, i] for i in range(num))
    return tuple(jax.random.split(key, num))


def _fold_in(key: Array, t: Array) -> Array:
    return (jax.vmap(jax.random.fold_in, in_axes=(0, None))(key, t) if _per_example(key)
            else jax.random.fold_in(key, t))


def _bernoulli(key: Array, p, shape: tuple[int, ...]) -> Array:
    """``(B, ...)`` draws: from one key, or row b from key b of a ``(B,)`` batch, exactly as
    that example would draw its ``(1, ...)`` alone."""
    if _per_example(key):
        return jax.vmap(lambda k: jax.random.bernoulli(k, p, (1, *shape[1:]))[0])(key)
    return jax.random.bernoulli(key, p, shape)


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


class DanceModel(nnx.Module):
    """Music-to-dance network; every size comes from the :class:`Config`."""

    def __init__(self, config: Config, *, rngs: nnx.Rngs):
        self.config = config
        self.num_joints = config.num_joints
        pose_dim = config.num_joints * 4
        sizes = (config.audio_dim, *config.encoder_sizes)
        self.encoder = nnx.List(
            [nnx.Linear(i, o, rngs=rngs) for i, o in zip(sizes[:-1], sizes[1:])])
        g = config.genre_embedding
        mode = config.genre_conditioning if g else "none"
        self.conditioning = mode
        if g:  # one more row for the "unknown genre" of genre dropout
            rows = config.num_genres + (1 if config.genre_dropout > 0 else 0)
            self.genre_embed = nnx.Embed(rows, g, rngs=rngs)
        else:
            self.genre_embed = None
        every = g if mode == "every_layer" else 0  # the genre beside every layer's input
        self.root_out = ROOT_OUT if config.predict_root else 0
        a_in = (config.encoder_sizes[-1] + pose_dim + (3 if config.predict_root else 0)
                + (g if mode in ("input", "every_layer") else 0))
        a_sizes = (a_in,) + (config.lstm_a_size,) * config.lstm_a_layers
        self.lstm_a = nnx.List([nnx.OptimizedLSTMCell(i + every * (k > 0), o, rngs=rngs)
                                for k, (i, o) in enumerate(zip(a_sizes[:-1], a_sizes[1:]))])
        b_sizes = (config.lstm_a_size,) + (config.lstm_b_size,) * config.lstm_b_layers
        self.lstm_b = nnx.List([nnx.OptimizedLSTMCell(i + every, o, rngs=rngs)
                                for i, o in zip(b_sizes[:-1], b_sizes[1:])])
        self.mixture = config.head == "mixture"
        self.frame_dim = pose_dim + (3 if config.predict_root else 0)  # what a mixture spans
        out = (mixture.raw_size(config.mixture_components, self.frame_dim)
               + (self.root_out - 3 if self.root_out else 0) if self.mixture
               else pose_dim + self.root_out)
        self.head = nnx.Linear(config.lstm_b_size + every, out, rngs=rngs)
        if mode == "film":  # per layer: genre -> (scale, shift), zero at first: identity
            def film(size):
                return nnx.Linear(g, 2 * size, kernel_init=nnx.initializers.zeros, rngs=rngs)
            self.film_a = nnx.List([film(config.lstm_a_size)
                                    for _ in range(config.lstm_a_layers)])
            self.film_b = nnx.List([film(config.lstm_b_size)
                                    for _ in range(config.lstm_b_layers)])

    # --- pieces -----------------------------------------------------------------------

    def encode(self, audio: Array) -> Array:
        """Audio features ``(..., A)`` -> embeddings ``(..., E)``: Dense + ReLU per layer.

        One row (a live frame: batch 1, one frame a call) is computed as two, itself and a
        row of zeros, so that the first layer's product (the large one) gets the kernel a
        chunk's gets: XLA:CPU computes a one-row product as a matrix-vector product whose
        sums run in another order (1e-4 apart on the bundled model's first layer), while
        the rows of a product of two or more rows come out the same bits whatever their
        number (its default YNNPACK kernels, f32 and bf16, measured; its Eigen kernels
        from 8 rows on). The smaller layers after it still differ in the last bits."""
        single = math.prod(audio.shape[:-1]) == 1
        x = audio.reshape(1, -1) if single else audio
        if single:
            x = jnp.concatenate([x, jnp.zeros_like(x)])
        for layer in self.encoder:
            x = jax.nn.relu(layer(x))
        return x[:1].reshape(*audio.shape[:-1], -1) if single else x

    def embed_genre(self, genre: Array | None, batch_size: int) -> Array | None:
        """``genre (B,) int`` -> ``(B, genre_embedding)``; None when the model has none.
        With genre dropout, id ``num_genres`` is the learned "unknown genre". A float
        ``genre (B, rows)`` is per song a blend of the rows (weights summing to 1: a
        one-hot row gives that genre exactly; the live dancer's gradual change)."""
        if self.genre_embed is None:
            return None
        if genre is None:
            raise ValueError("this model has a genre embedding: pass genre (B,) int")
        genre = jnp.asarray(genre)
        rows = self.genre_embed.num_embeddings
        if jnp.issubdtype(genre.dtype, jnp.floating):
            if genre.shape != (batch_size, rows):
                raise ValueError(f"genre weights must have shape ({batch_size}, {rows}), "
                                 f"got {genre.shape}")
            return genre @ self.genre_embed.embedding[...]
        if genre.shape != (batch_size,):
            raise ValueError(f"genre must have shape ({batch_size},), got {genre.shape}")
        return self.genre_embed(genre)

    def init_carry(self, batch_size: int) -> Carry:
        """Zero LSTM states for both stacks."""
        c = self.config
        zeros = lambda h: (jnp.zeros((batch_size, h)), jnp.zeros((batch_size, h)))  # noqa: E731
        return Carry(a=tuple(zeros(c.lstm_a_size) for _ in range(c.lstm_a_layers)),
                     b=tuple(zeros(c.lstm_b_size) for _ in range(c.lstm_b_layers)))

    def step(self, carry: Carry, emb_t: Array, prev_pose: Array, genre_emb: Array | None,
             *, dropout_key: Array | None = None, prev_root: Array | None = None,
             sample_key: Array | None = None, temperature: float | Array = 1.0
             ) -> tuple[Carry, Array, Array | None]:
        """One frame of the recurrence.

        Args:
          carry: LSTM states (see :meth:`init_carry`).
          emb_t: ``(B, E)`` audio embedding of this frame (from :meth:`encode`).
          prev_pose: ``(B, J, 4)`` the pose fed in (seed, ground truth or own output).
          genre_emb: ``(B, G)`` or None.
          dropout_key: enables dropout on stack A's output (rate ``config.dropout``);
            None = no dropout.
          prev_root: ``(B, 3)`` the root features fed in, for a model that travels
            (``config.predict_root``).
          sample_key, temperature: a mixture head's draw (:meth:`draw`); the key one or
            ``(B,)``, needed unless temperature is 0.

        Returns:
          ``(new_carry, pose, root)``: ``pose (B, J, 4)`` unit quaternions; ``root (B, 5)``
          (:data:`ROOT_OUT`: root features and contact logits) or None.
        """
        carry, x = self.hidden(carry, emb_t, prev_pose, genre_emb, dropout_key=dropout_key,
                               prev_root=prev_root)
        out = self.head(x)
        if self.mixture:
            pose, root, _ = self.draw(out, sample_key, temperature, prev_pose)
            return carry, pose, root
        b = prev_pose.shape[0]
        pose_dim = self.num_joints * 4
        pose = quat.normalize(out[:, :pose_dim].reshape(b, self.num_joints, 4))
        root = out[:, pose_dim:] if self.root_out else None
        return carry, pose, root

    def hidden(self, carry: Carry, emb_t: Array, prev_pose: Array, genre_emb: Array | None,
               *, dropout_key: Array | None = None, prev_root: Array | None = None
               ) -> tuple[Carry, Array]:
        """:meth:`step` up to the head: ``(new_carry, the head's input (B, H'))``."""
        b = prev_pose.shape[0]
        mode = self.conditioning
        parts = [emb_t, prev_pose.reshape(b, -1)]
        if self.root_out:
            parts.append(prev_root)
        if mode in ("input", "every_layer"):
            parts.append(genre_emb)
        x = jnp.concatenate(parts, axis=-1)
        x, new_a = self._stack(self.lstm_a, carry.a, x, genre_emb, "film_a", first=True)
        rate = self.config.dropout
        if dropout_key is not None and rate > 0.0:
            keep = _bernoulli(dropout_key, 1.0 - rate, x.shape)
            x = jnp.where(keep, x / (1.0 - rate), 0.0)
        x, new_b = self._stack(self.lstm_b, carry.b, x, genre_emb, "film_b", first=False)
        if mode == "every_layer":
            x = jnp.concatenate([x, genre_emb], axis=-1)
        return Carry(a=tuple(new_a), b=tuple(new_b)), x

    def draw(self, out: Array, key: Array | None, temperature: float | Array = 1.0,
             fed_pose: Array | None = None
             ) -> tuple[Array, Array | None, tuple[Array, Array, Array]]:
        """A mixture head's output ``(B, raw)`` -> ``(pose (B, J, 4), root (B, 5) or None,
        (logits, loc, scale))``: one draw (:func:`dancejax.mixture.sample`) from ``key``
        (or row b from key b of ``(B,)`` keys: what that example draws alone), the
        quaternions normalised; for a model that travels, the drawn root features and the
        contact logits. With ``config.mixture_residual`` the pose centres are
        ``fed_pose (B, J, 4)`` (the pose fed into the step) plus the output."""
        k, d = self.config.mixture_components, self.frame_dim
        raw = mixture.raw_size(k, d)
        logits, loc, scale = mixture.unpack(out[:, :raw], k, d)
        if self.config.mixture_residual:
            b, pose_dim = out.shape[0], self.num_joints * 4
            fed = jnp.pad(fed_pose.reshape(b, 1, pose_dim), ((0, 0), (0, 0), (0, d - pose_dim)))
            loc = loc + fed.astype(loc.dtype)
        if key is None:  # only the mode needs no randomness
            key = jax.random.key(0)
        if _per_example(key):
            x = jax.vmap(lambda kk, lg, lc, sc: mixture.sample(kk, lg, lc, sc, temperature))(
                key, logits, loc, scale)
        else:
            x = mixture.sample(key, logits, loc, scale, temperature)
        b, pose_dim = out.shape[0], self.num_joints * 4
        pose = quat.normalize(x[:, :pose_dim].reshape(b, self.num_joints, 4))
        root = jnp.concatenate([x[:, pose_dim:], out[:, raw:]], -1) if self.root_out else None
        return pose, root, (logits, loc, scale)

    def frame_nll(self, params: tuple[Array, Array, Array], fed_pose: Array,
                  target_pose: Array, target_root: Array | None = None) -> Array:
        """Negative log-likelihood per frame value of the true frame, ``(B,)``: the pose
        ``(B, J, 4)`` turned to the signs nearest the pose fed in (``fed_pose``,
        :func:`dancejax.mixture.align_sign`), with its root features ``(B, 3)`` for a model
        that travels; divided by the frame's size D, so that it reads per value."""
        b = target_pose.shape[0]
        x = mixture.align_sign(target_pose, fed_pose).reshape(b, -1)
        if self.root_out:
            x = jnp.concatenate([x, target_root], axis=-1)
        return -mixture.log_prob(*params, x) / self.frame_dim

    def _stack(self, cells, states, x: Array, genre_emb: Array | None, film: str,
               first: bool) -> tuple[Array, list]:
        """One LSTM stack over ``x (B, D)``: ``(its output (B, H), new states)``, with the
        genre conditioning of ``config.genre_conditioning`` (stack A's first input already
        holds the genre where it is an input)."""
        new = []
        for k, (cell, state) in enumerate(zip(cells, states)):
            if self.conditioning == "every_layer" and (k > 0 or not first):
                x = jnp.concatenate([x, genre_emb], axis=-1)
            state, x = cell(state, x)
            if self.conditioning == "film":
                scale, shift = jnp.split(getattr(self, film)[k](genre_emb), 2, axis=-1)
                x = x * (1.0 + scale) + shift
            new.append(state)
        return x, new

    # --- the unroll -------------------------------------------------------------------

    def __call__(self, audio: Array, seed_pose: Array, target_poses: Array | None = None, *,
                 key: Array | None = None, genre: Array | None = None,
                 teacher_forcing: float | Array | None = None,
                 condition_length: int | None = None, deterministic: bool = False,
                 carry: Carry | None = None) -> tuple[Array, FinalState]:
        """``(poses (B, T, J, 4), FinalState)``: :meth:`unroll` without the root output."""
        poses, _, final = self.unroll(audio, seed_pose, target_poses, key=key, genre=genre,
                                      teacher_forcing=teacher_forcing,
                                      condition_length=condition_length,
                                      deterministic=deterministic, carry=carry)
        return poses, final

    def unroll(self, audio: Array, seed_pose: Array, target_poses: Array | None = None, *,
               key: Array | None = None, genre: Array | None = None,
               teacher_forcing: float | Array | None = None,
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
            is split (training's semantics, :func:`dancejax.train_lib.make_steps`).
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
            own reverse of the scan) or "custom" (:mod:`dancejax.recurrence`: the weight
            gradients as one product each after the backward scan). Same values and,
            within float rounding, the same gradients; only the speed differs
            (BENCHMARKS.md).
          temperature: a mixture head's sampling temperature (:func:`dancejax.mixture.sample`;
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
        poses, roots, _, final = self._unroll(
            audio, seed_pose, target_poses, key=key, genre=genre, teacher_forcing=teacher_forcing,
            condition_length=condition_length, deterministic=deterministic, carry=carry,
            seed_root=seed_root, target_root=target_root, backward=backward,
            temperature=temperature, start=start, want_nll=False)
        return poses, roots, final

    def unroll_likelihood(self, audio: Array, seed_pose: Array, target_poses: Array, *,
                          key: Array, genre: Array | None = None,
                          seed_root: Array | None = None, target_root: Array | None = None
                          ) -> tuple[Array, Array | None, Array]:
        """A mixture head in training: :meth:`unroll` fed as in training (teacher forcing,
        dropout, its own draws fed back) that also scores every true frame:
        ``(poses (B, T, J, 4) drawn, root (B, T, 5) or None, nll (B, T))``, ``nll`` from
        :meth:`frame_nll` under the mixture of the step that predicts the frame."""
        if not self.mixture:
            raise ValueError("unroll_likelihood needs a model with head 'mixture'")
        poses, roots, nll, _ = self._unroll(
            audio, seed_pose, target_poses, key=key, genre=genre, teacher_forcing=None,
            condition_length=None, deterministic=False, carry=None, seed_root=seed_root,
            target_root=target_root, backward="autodiff", temperature=1.0, start=0,
            want_nll=True)
        return poses, roots, nll

    def _unroll(self, audio, seed_pose, target_poses, *, key, genre, teacher_forcing,
                condition_length, deterministic, carry, seed_root, target_root, backward,
                temperature, start, want_nll):
        """:meth:`unroll`, and the per-frame NLL ``(B, T)`` where ``want_nll`` (else None)."""
        bsz, num_steps = self._check_shapes(audio, seed_pose, target_poses)
        training = (not deterministic) and target_poses is not None
        use_dropout = training and self.config.dropout > 0.0
        tf_key, dropout_key, sample_key, hide_key = self._split_key(
            key, training, use_dropout, teacher_forcing, condition_length)
        emb = self.encode(audio)  # (B, T, E), all frames at once, outside the scan
        genre_emb = self.embed_genre(genre, bsz)
        if carry is None:
            carry = self.init_carry(bsz)
        travels = bool(self.root_out)
        if travels and seed_root is None:
            seed_root = jnp.zeros((bsz, 3), self.head.kernel.dtype)
        xs: dict[str, Any] = {"t": jnp.arange(num_steps) + start,
                              "emb": jnp.swapaxes(emb, 0, 1)}
        if training:
            xs["gt"], xs["mask"] = self._teacher_feed(tf_key, seed_pose, target_poses,
                                                      teacher_forcing, condition_length)
            if travels:
                if target_root is None:
                    raise ValueError("a model that travels needs target_root in training")
                prev = jnp.concatenate([seed_root[:, None], target_root[:, :-1]], axis=1)
                xs["gt_root"] = jnp.swapaxes(prev, 0, 1)  # (T, B, 3)
        if hide_key is not None:  # pose dropout: which steps do not see the fed pose
            xs["hide"] = (jax.vmap(lambda k: feed_mask(k, num_steps, 1,
                                                       self.config.pose_dropout, 0)[:, 0],
                                   out_axes=1)(hide_key) if _per_example(hide_key)
                          else feed_mask(hide_key, num_steps, bsz, self.config.pose_dropout, 0))
        if want_nll:  # the true frame each step predicts, to score it
            xs["target"] = jnp.swapaxes(target_poses, 0, 1)
            if travels:
                xs["target_root"] = jnp.swapaxes(target_root, 0, 1)

        if backward not in ("custom", "autodiff"):
            raise ValueError(f"backward must be 'custom' or 'autodiff', got {backward!r}")
        if self.mixture:
            return self._unroll_mixture(xs, carry, seed_pose, seed_root, genre_emb,
                                        dropout_key if use_dropout else None, training,
                                        sample_key, temperature)
        keep_key = dropout_key if use_dropout else None
        if training and backward == "custom":
            poses, roots, final = self._unroll_custom(xs, carry, seed_pose, seed_root,
                                                      genre_emb, keep_key, bsz)
        else:
            poses, roots, final = self._unroll_autodiff(xs, carry, seed_pose, seed_root,
                                                        genre_emb, keep_key, training)
        return poses, roots, None, final

    def _unroll_mixture(self, xs, carry, seed_pose, seed_root, genre_emb, dropout_key,
                        training, sample_key, temperature):
        """:meth:`unroll` of a mixture head: each step's draw is its output and what the
        next step is fed (without a gradient through the feedback); with ``xs["target"]``
        each true frame is scored too."""
        travels = bool(self.root_out)

        def body(state, x):
            lstm, prev_pred, prev_root = state
            fed, fed_root = _fed(prev_pred, prev_root, x, training, travels)
            dk = _fold_in(dropout_key, x["t"]) if dropout_key is not None else None
            seen = jnp.where(x["hide"][:, None, None], 0.0, fed) if "hide" in x else fed
            lstm, h = self.hidden(lstm, x["emb"], seen, genre_emb, dropout_key=dk,
                                  prev_root=fed_root)
            sk = _fold_in(sample_key, x["t"]) if sample_key is not None else None
            pose, root, params = self.draw(self.head(h), sk, temperature, fed)
            nll = (self.frame_nll(params, fed, x["target"], x.get("target_root"))
                   if "target" in x else ())
            fed_next = jax.lax.stop_gradient(pose)
            fed_root_next = jax.lax.stop_gradient(root[:, :3]) if travels else prev_root
            return (lstm, fed_next, fed_root_next), (pose, root if travels else (), nll)

        dtype = self.head.kernel.dtype
        init = (carry, seed_pose.astype(dtype), seed_root if travels else ())
        (carry, last, last_root), (poses, roots, nll) = jax.lax.scan(body, init, xs)
        final = FinalState(carry=carry, pose=last, root=last_root if travels else None)
        roots = jnp.swapaxes(roots, 0, 1) if travels else None
        nll = jnp.swapaxes(nll, 0, 1) if "target" in xs else None
        return jnp.swapaxes(poses, 0, 1), roots, nll, final

    def _unroll_autodiff(self, xs, carry, seed_pose, seed_root, genre_emb, dropout_key,
                         training):
        """:meth:`unroll` with ``jax.lax.scan`` over :meth:`step` (JAX differentiates it)."""
        travels = bool(self.root_out)

        # The body closes over `self` and only reads its parameters: no NNX state changes
        # inside the scan, so it works under nnx.jit / nnx.grad and jax.jit of nnx.merge.
        def body(state, x):
            lstm, prev_pred, prev_root = state
            fed, fed_root = _fed(prev_pred, prev_root, x, training, travels)
            dk = _fold_in(dropout_key, x["t"]) if dropout_key is not None else None
            lstm, pose, root = self.step(lstm, x["emb"], fed, genre_emb, dropout_key=dk,
                                         prev_root=fed_root)
            if not travels:
                return (lstm, pose, prev_root), (pose, ())
            return (lstm, pose, root[:, :3]), (pose, root)

        dtype = self.head.kernel.dtype  # float32, or float64 in a gradient check
        init = (carry, seed_pose.astype(dtype), seed_root if travels else ())
        (carry, last, last_root), (poses, roots) = jax.lax.scan(body, init, xs)
        final = FinalState(carry=carry, pose=last, root=last_root if travels else None)
        roots = jnp.swapaxes(roots, 0, 1) if travels else None
        return jnp.swapaxes(poses, 0, 1), roots, final

    def _unroll_custom(self, xs, carry, seed_pose, seed_root, genre_emb, dropout_key, bsz):
        """:meth:`unroll` in training through :func:`dancejax.recurrence.unroll`."""
        travels = bool(self.root_out)
        static = recurrence.Static(conditioning=self.conditioning, num_joints=self.num_joints,
                                   travels=travels, dropout=float(self.config.dropout),
                                   training=True)
        params = nnx.to_pure_dict(nnx.state(self, nnx.Param))
        w = {k: params[k] for k in ("lstm_a", "lstm_b", "head", "film_a", "film_b")
             if k in params}
        steps = {k: v for k, v in xs.items() if k != "t"}
        if dropout_key is not None:  # the masks DanceModel.step draws, step by step
            shape = (bsz, self.config.lstm_a_size)
            rate = self.config.dropout
            steps["keep"] = jax.vmap(lambda t: _bernoulli(
                _fold_in(dropout_key, t), 1.0 - rate, shape))(xs["t"])
        init = (carry, seed_pose.astype(self.head.kernel.dtype), seed_root if travels else ())
        (carry, last, last_root), (poses, roots) = recurrence.unroll(
            static, w, genre_emb, init, steps)
        final = FinalState(carry=carry, pose=last, root=last_root if travels else None)
        roots = jnp.swapaxes(roots, 0, 1) if travels else None
        return jnp.swapaxes(poses, 0, 1), roots, final

    def _schedule(self, teacher_forcing, condition_length) -> tuple[Any, int, bool]:
        """``(tf, n, tf_is_const)``: the feeding settings, defaulting to the config's; a
        keyed draw is only needed for a probability strictly between 0 and 1."""
        tf = self.config.teacher_forcing if teacher_forcing is None else teacher_forcing
        n = self.config.condition_length if condition_length is None else condition_length
        return tf, n, isinstance(tf, (int, float)) and tf in (0.0, 1.0)

    def _split_key(self, key, training, use_dropout, teacher_forcing, condition_length):
        """``(tf_key, dropout_key, sample_key, hide_key)`` from ``key``; None where not
        needed. A pose head splits it in two (no sample key); a mixture head in three in
        training (four with ``config.pose_dropout``: the pose-dropout draws), and samples
        from ``key`` itself in generation."""
        _, n, tf_is_const = self._schedule(teacher_forcing, condition_length)
        need_tf_key = training and n == 0 and not tf_is_const
        if (use_dropout or need_tf_key or (training and self.mixture)) and key is None:
            raise ValueError("training (target_poses given, deterministic=False) needs a key "
                             "for dropout / teacher-forcing / sampling draws")
        if self.mixture and not training:
            return None, None, key, None
        if key is None:
            return None, None, None, None
        if self.mixture and self.config.pose_dropout > 0:
            return _split(key, 4)
        if self.mixture:
            return (*_split(key, 3), None)
        return (*_split(key), None, None)

    def _teacher_feed(self, tf_key, seed_pose, target_poses, teacher_forcing,
                      condition_length) -> tuple[Array, Array]:
        """``(gt (T, B, J, 4), mask (T, B))``: the ground-truth previous pose of each step
        (frame t-1; step 0 sees the seed anyway) and whether it is fed (:func:`feed_mask`)."""
        bsz, num_steps = target_poses.shape[:2]
        tf, n, tf_is_const = self._schedule(teacher_forcing, condition_length)
        if n == 0 and tf_is_const:
            mask = jnp.full((num_steps, bsz), bool(tf))
        else:
            mask = (jax.vmap(lambda k: feed_mask(k, num_steps, 1, tf, n)[:, 0], out_axes=1)(
                tf_key) if _per_example(tf_key) else feed_mask(tf_key, num_steps, bsz, tf, n))
        prev_gt = jnp.concatenate([seed_pose[:, None], target_poses[:, :-1]], axis=1)
        return jnp.swapaxes(prev_gt, 0, 1), mask

    def _check_shapes(self, audio, seed_pose, target_poses) -> tuple[int, int]:
        cfg = self.config
        j = self.num_joints
        if audio.ndim != 3 or audio.shape[-1] != cfg.audio_dim:
            raise ValueError(f"audio must be (B, T, {cfg.audio_dim}), got {audio.shape}")
        bsz, num_steps = audio.shape[:2]
        if seed_pose.shape != (bsz, j, 4):
            raise ValueError(f"seed_pose must be ({bsz}, {j}, 4), got {seed_pose.shape}")
        if target_poses is not None and target_poses.shape != (bsz, num_steps, j, 4):
            raise ValueError(f"target_poses must be ({bsz}, {num_steps}, {j}, 4), "
                             f"got {target_poses.shape}")
        return bsz, num_steps


# --- building, splitting, generating --------------------------------------------------


def init(config: Config, key: Array) -> tuple[nnx.GraphDef, dict]:
    """``(graphdef, params)`` of a freshly initialised model; params a pure nested dict."""
    return split(DanceModel(config, rngs=nnx.Rngs(params=key)))


def abstract(config: Config) -> tuple[nnx.GraphDef, dict]:
    """Like :func:`init`, with ``jax.ShapeDtypeStruct`` leaves and no computation
    (``nnx.eval_shape``): the target to restore saved parameters into."""
    return split(nnx.eval_shape(lambda: DanceModel(config, rngs=nnx.Rngs(params=0))))


def split(model: DanceModel) -> tuple[nnx.GraphDef, dict]:
    """``(graphdef, params as a pure nested dict)``; :func:`merge` is its inverse."""
    graphdef, params = nnx.split(model, nnx.Param)
    return graphdef, nnx.to_pure_dict(params)


def merge(graphdef: nnx.GraphDef, params: dict) -> DanceModel:
    """The model with these parameters (works on traced values inside jit)."""
    return nnx.merge(graphdef, nnx.State(params))


class Dance(NamedTuple):
    """A generated dance: ``poses (T, J, 4)`` and, for a model that travels, ``root
    (T, 5)``: per frame its root features (normalised, ``dancejax.data.normalize_root``)
    and the left and right foot's contact logits; None otherwise."""

    poses: np.ndarray
    root: np.ndarray | None = None


def unroll_chunk(graphdef, params, audio, audio_stats, pose, carry, genre, root=None,
                  draw=None):
    """One chunk ``(B, C, A)`` -> the poses and the final state (and, for a model that
    travels, its root output; ``root`` continues the previous chunk's). With
    ``audio_stats = (mean, std)`` the chunk is raw STFT magnitudes, normalised here as
    ``dancejax.data.normalize_audio`` does (in the compiled program: one fused pass on
    every core instead of three single-threaded NumPy ones). ``draw = (keys (B,), start,
    temperature)`` for a mixture head: each song's key, the chunk's first frame."""
    if audio_stats is not None:
        mean, std = audio_stats
        audio = (jnp.log1p(audio.astype(jnp.float32)) - mean) / std
    net = merge(graphdef, params)
    keys, start, temperature = (None, 0, 1.0) if draw is None else draw
    if not net.root_out:
        return net.unroll(audio, pose, genre=genre, deterministic=True, carry=carry, key=keys,
                          start=start, temperature=temperature)[::2]
    poses, roots, final = net.unroll(audio, pose, genre=genre, deterministic=True,
                                     carry=carry, seed_root=root, key=keys, start=start,
                                     temperature=temperature)
    return (poses, roots), final


unroll_chunk_jit = jax.jit(unroll_chunk, static_argnums=0)


def generate(graphdef: nnx.GraphDef, params: dict, audio, seed_pose, *,
             genre: Array | None = None, chunk_size: int | None = None,
             audio_stats: tuple[Any, Any] | None = None, key: Array | None = None,
             temperature: float = 1.0) -> list:
    """Dance for B songs at once: always the model's own previous output, no dropout.

    Args:
      graphdef, params: from :func:`init`, :func:`split` or a loaded checkpoint.
      audio: B arrays ``(T_i, A)`` (a ``(B, T, A)`` array is B of them), NumPy or jax;
        normalised features, or raw magnitudes with ``audio_stats``.
      seed_pose: ``(B, J, 4)`` the pose fed into the first step.
      genre: ``(B,)`` int, for a model with a genre embedding.
      chunk_size: frames per compiled scan (None: the longest song in one). Every chunk
        is zero-padded to this size (the model is causal, so padding cannot change the
        frames kept), so one shape serves every length, and the LSTM states and last pose
        carry from chunk to chunk: the result equals one unrolled scan (up to float
        rounding), and only one chunk of features is on the device at a time.
      audio_stats: ``(mean (A,), std (A,))`` to normalise raw features chunk by chunk.
      key, temperature: a mixture head's sampling (:func:`dancejax.mixture.sample`): every
        song draws from ``key`` (default ``jax.random.key(0)``), frame ``t`` from
        ``fold_in(key, t)``, so the chunking and the batch change nothing; temperature 0
        is the mode (no randomness). A pose head ignores both.

    Returns:
      per song a :class:`Dance`: ``(T_i, J, 4)`` float32 NumPy unit quaternions and, for a
      model that travels, its root output ``(T_i, 5)``; song ``i`` alone gives the same
      frames as song ``i`` in a batch (up to float rounding).
    """
    feats = list(audio)
    if not feats:
        raise ValueError("audio holds no song")
    lengths = [int(np.shape(f)[0]) for f in feats]
    total = max(lengths)
    chunk = total if chunk_size is None else chunk_size
    if isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1:
        raise ValueError(f"chunk_size must be a positive int, got {chunk_size!r}")
    bsz = len(feats)
    num_joints = seed_pose.shape[-2]
    net = merge(graphdef, params)
    carry, travels = net.init_carry(bsz), bool(net.root_out)
    pose = jnp.asarray(seed_pose)
    root = jnp.zeros((bsz, 3), jnp.float32) if travels else None
    # Raw features travel as they are (float16 from data.song_features: half the bytes).
    dtype = np.float16 if all(np.asarray(f[:1]).dtype == np.float16 for f in feats) else (
        np.float32)
    buf = np.zeros((bsz, chunk, np.shape(feats[0])[1]), dtype)
    out = np.empty((bsz, total, num_joints, 4), np.float32)
    out_root = np.empty((bsz, total, ROOT_OUT), np.float32) if travels else None
    draws = None
    if net.mixture:
        if not (isinstance(temperature, (int, float)) and math.isfinite(temperature)
                and temperature >= 0):
            raise ValueError(f"temperature must be a number >= 0, got {temperature!r}")
        keys = jnp.broadcast_to(jax.random.key(0) if key is None else key, (bsz,))
        temp = jnp.asarray(temperature, jnp.float32)
    for start in range(0, total, chunk):
        if net.mixture:
            draws = (keys, jnp.asarray(start, jnp.int32), temp)
        buf[:] = 0.0  # past a song's end: padding, never kept (the model is causal)
        for b, f in enumerate(feats):
            piece = np.asarray(f[start:start + chunk])
            buf[b, :len(piece)] = piece
        kept = min(chunk, total - start)
        if travels:
            (poses, roots), (carry, pose, root) = unroll_chunk_jit(
                graphdef, params, buf, audio_stats, pose, carry, genre, root, draws)
            out_root[:, start:start + kept] = np.asarray(roots[:, :kept])
        else:
            poses, (carry, pose, _) = unroll_chunk_jit(graphdef, params, buf, audio_stats,
                                                        pose, carry, genre, None, draws)
        out[:, start:start + kept] = np.asarray(poses[:, :kept])
    if bsz == 1:  # the one song is the whole buffer: no copy (a 1-hour dance is 74 MB)
        return [Dance(out[0], None if out_root is None else out_root[0])]
    return [Dance(out[b, :n].copy(), None if out_root is None else out_root[b, :n].copy())
            for b, n in enumerate(lengths)]


def count_params(model: DanceModel) -> int:
    """Number of trainable scalars (works on an ``nnx.eval_shape`` model too)."""
    leaves = jax.tree.leaves(nnx.state(model, nnx.Param))
    return sum(math.prod(x.shape) for x in leaves)
