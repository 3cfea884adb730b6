"""The custom VJP of the training unroll (dancejax.nn.recurrence): the same values and, to
float rounding, the same gradients as JAX's autodiff of the scan, on every preset's
structure (and the conditioning variants), with and without teacher forcing and dropout;
and against finite differences (``jax.test_util.check_grads``) in float64."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from dancejax.motion import quat
from dancejax.nn import cell, unroll
from dancejax.core.config import PRESETS, get_config

J, A, B, T = 3, 8, 2, 6
SMALL = dict(encoder_sizes=(12, 10), lstm_a_size=9, lstm_b_size=7)  # sizes only


def _config(preset: str, **over):
    c = get_config(preset, num_joints=J, audio_dim=A, num_genres=2)
    return c.replace(**{**SMALL, **over})


def _inputs(c, dtype=jnp.float32):
    ks = jax.random.split(jax.random.key(7), 5)
    audio = jax.random.normal(ks[0], (B, T, A), dtype)
    seed = quat.normalize(jax.random.normal(ks[1], (B, J, 4), dtype))
    target = quat.normalize(jax.random.normal(ks[2], (B, T, J, 4), dtype))
    root = jax.random.normal(ks[3], (B, T, 3), dtype) if c.predict_root else None
    genre = jnp.array([0, 1]) if c.genre_embedding else None
    return audio, seed, target, root, genre


def _loss(graphdef, c, backward, inputs, key):
    audio, seed, target, root, genre = inputs

    def loss(params, audio):
        net = cell.merge(graphdef, params)
        poses, roots, final = unroll.unroll(net, audio, seed, target, key=key, genre=genre,
                                         target_root=root, backward=backward)
        w = jnp.arange(1, T + 1, dtype=poses.dtype)[None, :, None, None]
        out = jnp.sum((poses - target) ** 2 * w) + jnp.sum(final.carry.b[-1][0] ** 2)
        out = out + jnp.sum(final.pose[..., 0])
        if roots is not None:
            out = out + jnp.sum(jnp.tanh(roots) * jnp.arange(5.0, dtype=poses.dtype))
        return out
    return loss


CASES = [(p, {}) for p in PRESETS] + [
    ("default", dict(teacher_forcing=0.0, dropout=0.0)),
    ("default", dict(teacher_forcing=1.0, dropout=0.4)),
    ("thesis", dict(condition_length=2, dropout=0.3)),
    ("default", dict(genre_conditioning="every_layer", predict_root=True)),
    ("default", dict(genre_conditioning="film", dropout=0.2, teacher_forcing=0.5)),
    ("default", dict(genre_dropout=0.3, predict_root=True, lstm_a_layers=3)),
]


@pytest.mark.parametrize("preset, over", CASES, ids=[f"{p}-{o}" for p, o in CASES])
def test_custom_vjp_equals_autodiff(preset, over):
    c = _config(preset, **over)
    graphdef, params = cell.init(c, jax.random.key(0))
    if c.genre_conditioning == "film":  # FiLM starts at identity (zero kernels): move it
        params = jax.tree_util.tree_map_with_path(
            lambda p, x: x + 0.1 * jax.random.normal(jax.random.key(len(str(p))), x.shape)
            if "film" in str(p) else x, params)
    inputs = _inputs(c)
    key = jax.random.key(3)
    got_v, got_g = jax.value_and_grad(_loss(graphdef, c, "custom", inputs, key),
                                      argnums=(0, 1))(params, inputs[0])
    want_v, want_g = jax.value_and_grad(_loss(graphdef, c, "autodiff", inputs, key),
                                        argnums=(0, 1))(params, inputs[0])
    np.testing.assert_allclose(got_v, want_v, rtol=1e-6)
    flat_got, flat_want = jax.tree.leaves(got_g), jax.tree.leaves(want_g)
    assert len(flat_got) == len(flat_want) and len(flat_got) > 6
    for a, b in zip(flat_got, flat_want):
        scale = float(np.max(np.abs(b))) or 1.0
        np.testing.assert_allclose(a, b, rtol=0, atol=2e-5 * scale)


def test_same_forward_values_in_training():
    c = _config("default", dropout=0.3)
    graphdef, params = cell.init(c, jax.random.key(0))
    audio, seed, target, root, genre = _inputs(c)
    net = cell.merge(graphdef, params)
    outs = [unroll.unroll(net, audio, seed, target, key=jax.random.key(1), genre=genre, backward=b)
            for b in ("custom", "autodiff")]
    np.testing.assert_array_equal(outs[0][0], outs[1][0])
    with pytest.raises(ValueError, match="backward"):
        unroll.unroll(net, audio, seed, target, key=jax.random.key(1), genre=genre, backward="x")


@pytest.mark.parametrize("over", [dict(dropout=0.0, teacher_forcing=0.5),
                                  dict(genre_conditioning="film", predict_root=True,
                                       dropout=0.3)])
def test_custom_vjp_against_finite_differences(over):
    with jax.enable_x64(True):
        c = _config("default", **over)
        graphdef, params = cell.init(c, jax.random.key(0))
        params = jax.tree.map(lambda x: jnp.asarray(x, jnp.float64), params)
        inputs = _inputs(c, jnp.float64)
        loss = _loss(graphdef, c, "custom", inputs, jax.random.key(5))
        check_grads(lambda p: loss(p, inputs[0]), (params,), order=1, modes=["rev"],
                    atol=1e-3, rtol=1e-3, eps=1e-6)  # central differences: ~1e-4 here
