"""Tests of dancejax.nn.cell: the one-step cell's shapes and unit quaternions, its
parameter count, building and splitting it, and its genre conditioning."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from dancejax.core.config import get_config
from dancejax.nn import cell, unroll
from dancejax.nn.cell import DanceModel, count_params
from dancejax.nn.recurrence import Carry

from shared import A, B, J, T, assert_unit, data, model, tiny  # noqa: F401


def test_encode_shape(model, data):
    audio, _, _ = data
    assert model.encode(audio).shape == (B, T, 16)
    assert model.encode(audio[:, 0]).shape == (B, 16)


def test_step_shapes_and_unit(model, data):
    audio, seed, _ = data
    carry = model.init_carry(B)
    assert isinstance(carry, Carry)
    assert [c.shape for pair in carry.a + carry.b for c in pair] == [(B, 16)] * 4
    assert all(not jnp.any(c) for c in jax.tree.leaves(carry))
    new, pose, root = model.step(carry, model.encode(audio[:, 0]), seed, None)
    assert root is None  # a model that does not travel
    assert pose.shape == (B, J, 4)
    assert_unit(pose)
    assert jax.tree.structure(new) == jax.tree.structure(carry)
    assert [x.shape for x in jax.tree.leaves(new)] == [x.shape for x in jax.tree.leaves(carry)]


def test_thesis_param_count():
    cfg = get_config("thesis")
    j4 = cfg.num_joints * 4  # 43 joints -> 172
    lstm = lambda i, h: i * 4 * h + h * 4 * h + 4 * h  # noqa: E731  (Flax: one bias of 4H)
    expected = ((6150 * 1200 + 1200) + (1200 * 600 + 600) + (600 * 172 + 172)
                + lstm(172 + j4, 500) + lstm(500, 500)  # stack A
                + lstm(500, 500) + lstm(500, 500)  # stack B
                + (500 * j4 + j4))  # head
    abstract = nnx.eval_shape(lambda: DanceModel(cfg, rngs=nnx.Rngs(0)))
    assert count_params(abstract) == expected == 15_987_344


def test_count_params_tiny(model):
    lstm = lambda i, h: i * 4 * h + h * 4 * h + 4 * h  # noqa: E731
    expected = (A * 32 + 32) + (32 * 16 + 16) + lstm(16 + 4 * J, 16) + lstm(16,
                                                                            16) + 16 * 4 * J + 4 * J
    assert count_params(model) == expected


def test_init_split_merge_abstract():
    cfg = tiny(genre_embedding=3)
    graphdef, params = cell.init(cfg, jax.random.key(0))
    assert set(params) == {"encoder", "genre_embed", "lstm_a", "lstm_b", "head"}
    shapes, _ = jax.tree.flatten(jax.tree.map(lambda x: (x.shape, x.dtype), params))
    abs_graphdef, abstract = cell.abstract(cfg)
    assert all(isinstance(x, jax.ShapeDtypeStruct) for x in jax.tree.leaves(abstract))
    assert jax.tree.structure(abstract) == jax.tree.structure(params)
    assert jax.tree.flatten(jax.tree.map(lambda x: (x.shape, x.dtype), abstract))[0] == shapes
    assert abs_graphdef == graphdef
    again = cell.split(cell.merge(graphdef, params))[1]
    for a, b in zip(jax.tree.leaves(again), jax.tree.leaves(params)):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("mode", ["input", "every_layer", "film"])
def test_genre_conditioning_modes(mode, data):
    cfg = tiny(genre_embedding=3, num_genres=2, genre_conditioning=mode, lstm_a_layers=2,
               lstm_b_layers=2)
    graphdef, params = cell.init(cfg, jax.random.key(4))
    m = cell.merge(graphdef, params)
    g, ha, hb, e = 3, cfg.lstm_a_size, cfg.lstm_b_size, cfg.encoder_sizes[-1]
    a_in = [c["dense_i"]["kernel"].shape[0] for c in params["lstm_a"].values()]
    b_in = [c["dense_i"]["kernel"].shape[0] for c in params["lstm_b"].values()]
    head_in = params["head"]["kernel"].shape[0]
    if mode == "input":  # the genre beside the first layer's input only
        assert (a_in, b_in, head_in) == ([e + 4 * J + g, ha], [ha, hb], hb)
    elif mode == "every_layer":
        assert (a_in, b_in, head_in) == ([e + 4 * J + g, ha + g], [ha + g, hb + g], hb + g)
    else:  # FiLM: no genre in any input; a scale and shift per layer, zero at first
        assert (a_in, b_in, head_in) == ([e + 4 * J, ha], [ha, hb], hb)
        assert len(params["film_a"]) == 2 and len(params["film_b"]) == 2
        assert _genre_gap(m, data) == 0.0  # identity at initialisation
        params = jax.tree.map(lambda x: x, params)
        for stack in ("film_a", "film_b"):
            for layer in params[stack].values():
                layer["kernel"] = 0.5 * jax.random.normal(jax.random.key(1),
                                                          layer["kernel"].shape)
        m = cell.merge(graphdef, params)
    assert _genre_gap(m, data) > 1e-3  # the genre changes the dance
    grads = jax.grad(lambda p: jnp.sum(unroll.unroll_poses(cell.merge(graphdef, p), 
        data[0], data[1], genre=jnp.array([0, 1]), deterministic=True)[0] ** 2))(params)
    assert float(jnp.abs(grads["genre_embed"]["embedding"]).max()) > 0.0


def test_genre_dropout_adds_the_unknown_genre_row(data):
    cfg = tiny(genre_embedding=3, num_genres=2, genre_dropout=0.3)
    graphdef, params = cell.init(cfg, jax.random.key(4))
    assert params["genre_embed"]["embedding"].shape == (3, 3)  # 2 genres + unknown
    m = cell.merge(graphdef, params)
    assert _genre_gap(m, data, ((0, 1), (2, 2))) > 1e-3
    assert cell.init(tiny(genre_embedding=3, num_genres=2), jax.random.key(4))[1][
        "genre_embed"]["embedding"].shape == (2, 3)


def _genre_gap(m, data, genres=((0, 0), (1, 1))) -> float:
    audio, seed, _ = data
    a, _ = unroll.unroll_poses(m, audio, seed, genre=jnp.array(genres[0]), deterministic=True)
    b, _ = unroll.unroll_poses(m, audio, seed, genre=jnp.array(genres[1]), deterministic=True)
    return float(jnp.abs(a - b).max())
