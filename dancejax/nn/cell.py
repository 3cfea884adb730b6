"""The one-step cell of the thesis network, in Flax NNX: audio MLP -> LSTM stack A ->
LSTM stack B -> quaternions (:mod:`dancejax.nn.unroll` scans it over a window or a song).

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
             frame, dancejax.nn.mixture, and pose_t is a draw from it, keyed per frame)

The audio MLP does not depend on the recurrence, so :meth:`DanceModel.encode` runs it
over all frames at once, outside the scan; :meth:`DanceModel.step` is one step of the
recurrence. Building, splitting and merging a model (:func:`init`, :func:`abstract`,
:func:`split`, :func:`merge`) and the per-example PRNG keys the cell and its unroll draw
from (:func:`per_example`, :func:`split_keys`, :func:`fold_in`, :func:`bernoulli`) are here
too.

Shapes: B batch, A = audio_dim, E = encoder_sizes[-1], J = num_joints.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from flax import nnx

from dancejax.core.config import Config
from dancejax.motion import quat
from dancejax.nn import mixture
from dancejax.nn.recurrence import Carry

Array = jax.Array

ROOT_OUT = 5  # per frame: root features (side, forward velocity, height; normalised) + 2
#               contact logits (left, right), for a model with config.predict_root


def per_example(key: Array | None) -> bool:
    """Whether ``key`` is a batch of typed keys ``(B,)``, one per example."""
    return key is not None and jnp.ndim(key) == 1


def split_keys(key: Array, num: int = 2) -> tuple[Array, ...]:
    """``num`` keys from one, or ``num`` ``(B,)`` batches from a batch (each example's own
    split)."""
    if per_example(key):
        parts = jax.vmap(lambda k: jax.random.split(k, num))(key)
        return tuple(parts[:, i] for i in range(num))
    return tuple(jax.random.split(key, num))


def fold_in(key: Array, t: Array) -> Array:
    """``fold_in(key, t)`` of one key, or of each key of a ``(B,)`` batch."""
    return (jax.vmap(jax.random.fold_in, in_axes=(0, None))(key, t) if per_example(key)
            else jax.random.fold_in(key, t))


def bernoulli(key: Array, p, shape: tuple[int, ...]) -> Array:
    """``(B, ...)`` draws: from one key, or row b from key b of a ``(B,)`` batch, exactly as
    that example would draw its ``(1, ...)`` alone."""
    if per_example(key):
        return jax.vmap(lambda k: jax.random.bernoulli(k, p, (1, *shape[1:]))[0])(key)
    return jax.random.bernoulli(key, p, shape)


class DanceModel(nnx.Module):
    """The music-to-dance network as a one-step cell (:meth:`step`); every size comes
    from the :class:`Config`. :mod:`dancejax.nn.unroll` scans it."""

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
            keep = bernoulli(dropout_key, 1.0 - rate, x.shape)
            x = jnp.where(keep, x / (1.0 - rate), 0.0)
        x, new_b = self._stack(self.lstm_b, carry.b, x, genre_emb, "film_b", first=False)
        if mode == "every_layer":
            x = jnp.concatenate([x, genre_emb], axis=-1)
        return Carry(a=tuple(new_a), b=tuple(new_b)), x

    def draw(self, out: Array, key: Array | None, temperature: float | Array = 1.0,
             fed_pose: Array | None = None
             ) -> tuple[Array, Array | None, tuple[Array, Array, Array]]:
        """A mixture head's output ``(B, raw)`` -> ``(pose (B, J, 4), root (B, 5) or None,
        (logits, loc, scale))``: one draw (:func:`dancejax.nn.mixture.sample`) from ``key``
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
        if per_example(key):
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
        :func:`dancejax.nn.mixture.align_sign`), with its root features ``(B, 3)`` for a model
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


def count_params(model: DanceModel) -> int:
    """Number of trainable scalars (works on an ``nnx.eval_shape`` model too)."""
    leaves = jax.tree.leaves(nnx.state(model, nnx.Param))
    return sum(math.prod(x.shape) for x in leaves)
