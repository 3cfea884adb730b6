"""A mixture of diagonal Gaussians over the next frame: the sampled dancer's output.

A model with ``config.head == "mixture"`` (:class:`dancejax.nn.cell.DanceModel`) ends each
step in one dense layer whose ``raw`` output :func:`unpack` reads as the parameters of a
K-component mixture over a frame vector of D values (the J x 4 quaternion components of
the pose, and the 3 root features of a model that travels)::

    raw (..., K + 2 K D)  ->  logits (..., K), loc (..., K, D), scale (..., K, D)
    scale = MIN_SCALE + softplus(.)

Training maximises :func:`log_prob` of the true frame (the density is distrax's
``MixtureSameFamily`` of ``MultivariateNormalDiag``); generation feeds back a draw of
:func:`sample`, whose ``temperature`` scales the noise: 1 draws from the mixture as
trained, 0 gives its mode's mean (the most likely component's centre, no randomness),
values between sharpen the choice of component and shrink its spread.

Quaternions ``q`` and ``-q`` are one rotation; a Gaussian over components is not
sign-invariant, so the true pose is first turned to the sign nearest the pose fed into the
step (:func:`align_sign`), the one the model sees.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

Array = jax.Array

MIN_SCALE = 2e-3  # floor of every component's standard deviation (quaternion units)


@functools.cache
def _distrax():
    import distrax  # deferred: about 2 s of imports that only a sampling model needs

    return distrax


def raw_size(components: int, dim: int) -> int:
    """Outputs of the dense layer that parametrises a K-component mixture over D values."""
    return components + 2 * components * dim


def unpack(raw: Array, components: int, dim: int) -> tuple[Array, Array, Array]:
    """``raw (..., K + 2KD)`` -> ``(logits (..., K), loc (..., K, D), scale (..., K, D))``
    with every scale at least :data:`MIN_SCALE`."""
    k, d = components, dim
    if raw.shape[-1] != raw_size(k, d):
        raise ValueError(f"raw: expected last axis {raw_size(k, d)} (K={k}, D={d}), got "
                         f"{raw.shape}")
    lead = raw.shape[:-1]
    logits = raw[..., :k]
    loc = raw[..., k:k + k * d].reshape(*lead, k, d)
    scale = MIN_SCALE + jax.nn.softplus(raw[..., k + k * d:].reshape(*lead, k, d))
    return logits, loc, scale


def distribution(logits: Array, loc: Array, scale: Array):
    """The distrax mixture with these parameters (batch shape ``...``, event ``(D,)``)."""
    dx = _distrax()
    return dx.MixtureSameFamily(dx.Categorical(logits=logits),
                                dx.MultivariateNormalDiag(loc, scale))


def log_prob(logits: Array, loc: Array, scale: Array, x: Array) -> Array:
    """Log density of ``x (..., D)`` under the mixture: ``(...)``."""
    return distribution(logits, loc, scale).log_prob(x)


def sample(key: Array, logits: Array, loc: Array, scale: Array,
           temperature: float | Array = 1.0) -> Array:
    """One draw ``(..., D)`` from one key (``...`` all drawn from it together).

    A component ``k ~ Categorical(logits / T)`` (at ``T = 0`` the most likely one), then
    ``loc_k + T * scale_k * eps`` with ``eps ~ N(0, I)``: reparametrised, so gradients
    reach ``loc`` and ``scale`` of the chosen component. ``temperature`` may be traced.
    """
    t = jnp.asarray(temperature, loc.dtype)
    pick_key, noise_key = jax.random.split(key)
    hot = jnp.where(t > 0, logits / jnp.where(t > 0, t, 1.0), logits)
    drawn = jax.random.categorical(pick_key, hot, axis=-1)
    k = jnp.where(t > 0, drawn, jnp.argmax(logits, axis=-1))
    k = jax.lax.stop_gradient(k)
    centre = jnp.take_along_axis(loc, k[..., None, None], axis=-2)[..., 0, :]
    spread = jnp.take_along_axis(scale, k[..., None, None], axis=-2)[..., 0, :]
    eps = jax.random.normal(noise_key, centre.shape, centre.dtype)
    return centre + t * spread * eps


def align_sign(q: Array, reference: Array) -> Array:
    """``q (..., J, 4)`` with each quaternion's sign flipped where it points away from
    ``reference (..., J, 4)`` (negative dot product): the same rotations."""
    dot = jnp.sum(q * reference, axis=-1, keepdims=True)
    return jnp.where(dot < 0, -q, q)
