"""Tests of dancejax.nn.cell: shapes, feeding schedule, keys, dropout, chunking, jit, grads."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from dancejax.core.config import get_config
from dancejax.nn import cell
from dancejax.nn.cell import DanceModel, FinalState, count_params, feed_mask
from dancejax.nn.recurrence import Carry


def generate(m, audio, seed, **kwargs) -> np.ndarray:
    """:func:`dancejax.nn.cell.generate` of a model object, as one (B, T, J, 4) array."""
    return np.stack([d.poses for d in cell.generate(*cell.split(m), audio, seed,
                                                         **kwargs)])

J, A, B, T = 5, 24, 2, 8


def tiny(**overrides):
    return get_config("tiny", num_joints=J, audio_dim=A, **overrides)


def unit(x):
    return x / jnp.linalg.norm(x, axis=-1, keepdims=True)


@pytest.fixture(scope="module")
def data():
    ka, ks, kt = jax.random.split(jax.random.key(42), 3)
    audio = jax.random.normal(ka, (B, T, A))
    seed = unit(jax.random.normal(ks, (B, J, 4)))
    target = unit(jax.random.normal(kt, (B, T, J, 4)))
    return audio, seed, target


@pytest.fixture(scope="module")
def model():  # no dropout, so that feeding alone decides the outputs
    return DanceModel(tiny(dropout=0.0), rngs=nnx.Rngs(0))


@pytest.fixture(scope="module")
def dropout_model():
    return DanceModel(tiny(dropout=0.5), rngs=nnx.Rngs(1))


@pytest.fixture(scope="module")
def genre_model():
    return DanceModel(tiny(genre_embedding=3, num_genres=2), rngs=nnx.Rngs(2))


def manual_unroll(m, audio, seed, target=None, mask=None, genre_emb=None):
    """Python loop over DanceModel.step: the reference for the scan."""
    emb, carry, prev, out = m.encode(audio), m.init_carry(audio.shape[0]), seed, []
    for t in range(audio.shape[1]):
        fed = prev
        if mask is not None and t > 0:
            fed = jnp.where(mask[t][:, None, None], target[:, t - 1], prev)
        carry, prev, _ = m.step(carry, emb[:, t], fed, genre_emb)
        out.append(prev)
    return jnp.stack(out, axis=1)


def assert_unit(q):
    np.testing.assert_allclose(jnp.linalg.norm(q, axis=-1), 1.0, atol=1e-5)


# --- shapes -----------------------------------------------------------------------------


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


@pytest.mark.parametrize("bsz,steps", [(1, 1), (3, 5)])
def test_call_shapes_unit(model, bsz, steps):
    audio = jax.random.normal(jax.random.key(bsz), (bsz, steps, A))
    seed = unit(jnp.ones((bsz, J, 4)))
    poses, final = model(audio, seed)
    assert poses.shape == (bsz, steps, J, 4)
    assert_unit(poses)
    assert isinstance(final, FinalState)
    np.testing.assert_array_equal(final.pose, poses[:, -1])
    assert final.carry.a[0][1].shape == (bsz, 16)


def test_scan_matches_step_loop(model, data):
    audio, seed, _ = data
    poses, _ = model(audio, seed)
    np.testing.assert_allclose(poses, manual_unroll(model, audio, seed), atol=1e-5)


def test_shape_errors(model, genre_model, data):
    audio, seed, target = data
    with pytest.raises(ValueError, match="audio"):
        model(audio[..., :-1], seed)
    with pytest.raises(ValueError, match="seed_pose"):
        model(audio, seed[:, :-1])
    with pytest.raises(ValueError, match="target_poses"):
        model(audio, seed, target[:, :-1], teacher_forcing=1.0)
    with pytest.raises(ValueError, match="genre"):
        genre_model(audio, seed)
    with pytest.raises(ValueError, match="genre"):
        genre_model(audio, seed, genre=jnp.zeros((B + 1,), jnp.int32))


def test_training_without_key_raises(model, dropout_model, data):
    audio, seed, target = data
    with pytest.raises(ValueError, match="key"):
        model(audio, seed, target, teacher_forcing=0.5)
    with pytest.raises(ValueError, match="key"):
        dropout_model(audio, seed, target, teacher_forcing=1.0)
    model(audio, seed, target, teacher_forcing=1.0)  # no randomness needed: fine
    model(audio, seed, target, condition_length=2)


# --- the thesis preset --------------------------------------------------------------------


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
    expected = (A * 32 + 32) + (32 * 16 + 16) + lstm(16 + 4 * J, 16) + lstm(16, 16) + 16 * 4 * J + 4 * J
    assert count_params(model) == expected


# --- feeding the previous pose --------------------------------------------------------------


def test_feed_mask_bernoulli():
    k1, k2 = jax.random.key(0), jax.random.key(1)
    m1 = feed_mask(k1, 200, 50, 0.3, 0)
    assert m1.shape == (200, 50) and m1.dtype == jnp.bool_
    np.testing.assert_array_equal(m1, feed_mask(k1, 200, 50, 0.3, 0))
    assert jnp.any(m1 != feed_mask(k2, 200, 50, 0.3, 0))
    assert abs(float(m1.mean()) - 0.3) < 0.02
    assert jnp.any(m1[0] != m1[1])  # steps draw independently (fold_in per step)
    assert not jnp.any(feed_mask(k1, 20, 4, 0.0, 0))
    assert jnp.all(feed_mask(k1, 20, 4, 1.0, 0))
    # Step t's draw does not depend on how many steps there are (per-step fold_in).
    np.testing.assert_array_equal(feed_mask(k1, 50, 50, 0.3, 0), m1[:50])
    with pytest.raises(ValueError, match="key"):
        feed_mask(None, 4, 2, 0.3, 0)


def test_feed_mask_aclstm():
    m = feed_mask(None, 12, 3, 0.3, 3)
    row = np.array([1, 1, 1, 0, 0, 0, 1, 1, 1, 0, 0, 0], bool)
    np.testing.assert_array_equal(m, np.repeat(row[:, None], 3, axis=1))
    np.testing.assert_array_equal(m, feed_mask(jax.random.key(5), 12, 3, 0.9, 3))
    with pytest.raises(ValueError):
        feed_mask(None, 4, 2, 0.3, -1)


def test_teacher_forcing_one_vs_zero(model, data):
    audio, seed, target = data
    own, _ = model(audio, seed)
    tf0, _ = model(audio, seed, target, teacher_forcing=0.0)
    tf1, _ = model(audio, seed, target, teacher_forcing=1.0)
    np.testing.assert_allclose(tf0, own, atol=1e-6)  # tf 0 = auto-conditioning
    np.testing.assert_allclose(tf1[:, 0], own[:, 0], atol=1e-6)  # step 0: seed either way
    assert jnp.all(jnp.abs(tf1[:, 1:] - own[:, 1:]).max(axis=(0, 2, 3)) > 1e-4)


def test_full_teacher_forcing_depends_on_targets_only(model, data):
    audio, seed, target = data
    own, _ = model(audio, seed)
    # Feeding the model its own outputs as "ground truth" reproduces them...
    replay, _ = model(audio, seed, own, teacher_forcing=1.0)
    np.testing.assert_allclose(replay, own, atol=1e-5)
    # ...and with tf = 1 frame t depends on target[:, :t] only.
    k = 3
    tf1, _ = model(audio, seed, target, teacher_forcing=1.0)
    changed = target.at[:, k].set(unit(jnp.ones((B, J, 4))))
    tf1b, _ = model(audio, seed, changed, teacher_forcing=1.0)
    np.testing.assert_array_equal(tf1b[:, :k + 1], tf1[:, :k + 1])
    assert jnp.all(jnp.abs(tf1b[:, k + 1] - tf1[:, k + 1]).max(axis=(-1, -2)) > 1e-4)
    np.testing.assert_allclose(tf1, manual_unroll(model, audio, seed, target,
                                                  jnp.ones((T, B), bool)), atol=1e-5)


def test_keys_decide_branches(model, data):
    audio, seed, target = data
    k1, k2 = jax.random.key(7), jax.random.key(8)
    p1, _ = model(audio, seed, target, key=k1, teacher_forcing=0.5)
    np.testing.assert_array_equal(p1, model(audio, seed, target, key=k1, teacher_forcing=0.5)[0])
    p2, _ = model(audio, seed, target, key=k2, teacher_forcing=0.5)
    assert float(jnp.abs(p1 - p2).max()) > 1e-4
    # The model follows feed_mask(tf_key) per step and per batch element.
    for k, p in ((k1, p1), (k2, p2)):
        tf_key, _ = jax.random.split(k)
        mask = feed_mask(tf_key, T, B, 0.5, 0)
        np.testing.assert_allclose(p, manual_unroll(model, audio, seed, target, mask), atol=1e-5)


def test_aclstm_schedule_in_model(model, data):
    audio, seed, target = data
    p1, _ = model(audio, seed, target, key=jax.random.key(0), condition_length=2)
    p2, _ = model(audio, seed, target, key=jax.random.key(1), condition_length=2)
    np.testing.assert_array_equal(p1, p2)  # the schedule ignores the key
    mask = feed_mask(None, T, B, 0.0, 2)
    np.testing.assert_allclose(p1, manual_unroll(model, audio, seed, target, mask), atol=1e-5)


def test_config_defaults_used(data):
    audio, seed, target = data
    m = DanceModel(tiny(dropout=0.0, teacher_forcing=1.0), rngs=nnx.Rngs(0))
    ref = DanceModel(tiny(dropout=0.0), rngs=nnx.Rngs(0))
    np.testing.assert_allclose(m(audio, seed, target)[0],
                               ref(audio, seed, target, teacher_forcing=1.0)[0], atol=1e-6)


# --- dropout ------------------------------------------------------------------------------


def test_dropout_only_in_training(dropout_model, data):
    audio, seed, target = data
    m = dropout_model
    own, _ = m(audio, seed)
    k1, k2 = jax.random.key(3), jax.random.key(4)
    det, _ = m(audio, seed, target, key=k1, teacher_forcing=0.0, deterministic=True)
    np.testing.assert_array_equal(det, own)
    det1, _ = m(audio, seed, target, key=k1, teacher_forcing=1.0, deterministic=True)
    np.testing.assert_array_equal(det1, own)  # deterministic: always own output
    np.testing.assert_array_equal(generate(m, audio, seed), own)
    d1, _ = m(audio, seed, target, key=k1, teacher_forcing=0.0)
    np.testing.assert_array_equal(d1, m(audio, seed, target, key=k1, teacher_forcing=0.0)[0])
    d2, _ = m(audio, seed, target, key=k2, teacher_forcing=0.0)
    assert float(jnp.abs(d1 - own).max()) > 1e-4
    assert float(jnp.abs(d1 - d2).max()) > 1e-4
    assert_unit(d1)


# --- chunking -----------------------------------------------------------------------------


def test_call_chunks_continue_from_final_state(model, data):
    audio, seed, _ = data
    whole, final = model(audio, seed)
    first, mid = model(audio[:, :3], seed)
    second, end = model(audio[:, 3:], mid.pose, carry=mid.carry)
    np.testing.assert_allclose(jnp.concatenate([first, second], 1), whole, atol=1e-5)
    for x, y in zip(jax.tree.leaves(end), jax.tree.leaves(final)):
        np.testing.assert_allclose(x, y, atol=1e-5)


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


def test_generate_songs_of_different_lengths(genre_model):
    audio = np.asarray(jax.random.normal(jax.random.key(5), (B, 9, A)))
    seed = unit(jnp.ones((B, J, 4)))
    genre = jnp.array([0, 1], jnp.int32)
    whole = generate(genre_model, audio, seed, genre=genre)
    short = cell.generate(*cell.split(genre_model), [audio[0], audio[1, :4]], seed,
                               genre=genre, chunk_size=3)
    assert [x.poses.shape for x in short] == [(9, J, 4), (4, J, 4)]
    assert all(x.root is None for x in short)  # a model that does not travel
    np.testing.assert_allclose(short[0].poses, whole[0], atol=1e-5)
    np.testing.assert_allclose(short[1].poses, whole[1, :4], atol=1e-5)
    with pytest.raises(ValueError, match="chunk_size"):
        cell.generate(*cell.split(genre_model), audio, seed, genre=genre,
                           chunk_size=0)


@pytest.mark.parametrize("chunk", [1, 3, 4])
def test_generate_chunked_equals_unchunked(genre_model, chunk):
    steps = 11
    audio = np.asarray(jax.random.normal(jax.random.key(9), (B, steps, A)))  # host array
    seed = unit(jnp.ones((B, J, 4)))
    genre = jnp.array([0, 1], jnp.int32)
    whole = generate(genre_model, audio, seed, genre=genre)
    assert whole.shape == (B, steps, J, 4)
    chunked = generate(genre_model, audio, seed, genre=genre, chunk_size=chunk)
    assert chunked.shape == (B, steps, J, 4)
    np.testing.assert_allclose(chunked, whole, atol=1e-5)


# --- transforms -----------------------------------------------------------------------------


def test_jit_matches_eager(model, data):
    audio, seed, target = data
    key = jax.random.key(11)
    eager, _ = model(audio, seed, target, key=key, teacher_forcing=0.5)

    @nnx.jit
    def nnx_fn(m, audio, seed, target, key):
        return m(audio, seed, target, key=key, teacher_forcing=0.5)[0]

    graphdef, state = nnx.split(model)

    @jax.jit
    def pure_fn(state, audio, seed, target, key):
        return nnx.merge(graphdef, state)(audio, seed, target, key=key, teacher_forcing=0.5)[0]

    np.testing.assert_allclose(nnx_fn(model, audio, seed, target, key), eager, atol=1e-5)
    np.testing.assert_allclose(pure_fn(state, audio, seed, target, key), eager, atol=1e-5)

    @nnx.jit
    def traced_tf(m, audio, seed, target, key, tf):  # e.g. a teacher-forcing schedule
        return m(audio, seed, target, key=key, teacher_forcing=tf)[0]

    np.testing.assert_allclose(traced_tf(model, audio, seed, target, key, jnp.float32(0.5)),
                               eager, atol=1e-5)


def test_grads_finite_and_nonzero(data):
    audio, seed, target = data
    m = DanceModel(tiny(dropout=0.25, genre_embedding=3), rngs=nnx.Rngs(5))
    genre = jnp.array([0, 1], jnp.int32)

    def loss_fn(m, key):
        poses, _ = m(audio, seed, target, key=key, genre=genre, teacher_forcing=0.5)
        return jnp.mean((poses - target) ** 2)

    loss, grads = nnx.jit(nnx.value_and_grad(loss_fn))(m, jax.random.key(0))
    assert jnp.isfinite(loss)
    flat = nnx.to_flat_state(grads)
    assert len(flat) == len(nnx.to_flat_state(nnx.state(m, nnx.Param)))
    for path, g in flat:
        g = g[...]
        assert jnp.all(jnp.isfinite(g)), path
        assert float(jnp.abs(g).max()) > 0.0, path


def test_genre_changes_output(genre_model, data):
    audio, seed, _ = data
    p0, _ = genre_model(audio, seed, genre=jnp.array([0, 0]))
    p1, _ = genre_model(audio, seed, genre=jnp.array([1, 1]))
    assert_unit(p0)
    assert float(jnp.abs(p0 - p1).max()) > 1e-4


# --- where the genre enters ----------------------------------------------------------------


def _genre_gap(m, data, genres=((0, 0), (1, 1))) -> float:
    audio, seed, _ = data
    a, _ = m(audio, seed, genre=jnp.array(genres[0]), deterministic=True)
    b, _ = m(audio, seed, genre=jnp.array(genres[1]), deterministic=True)
    return float(jnp.abs(a - b).max())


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
    grads = jax.grad(lambda p: jnp.sum(cell.merge(graphdef, p)(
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


# --- a model that travels ---------------------------------------------------------------


def test_a_travelling_model_predicts_and_feeds_back_its_root(data):
    cfg = tiny(predict_root=True)
    graphdef, params = cell.init(cfg, jax.random.key(5))
    m = cell.merge(graphdef, params)
    audio, seed, target = data
    poses, root, final = m.unroll(audio, seed, deterministic=True)
    assert poses.shape == (B, T, J, 4) and root.shape == (B, T, cell.ROOT_OUT)
    assert final.root.shape == (B, 3)
    np.testing.assert_array_equal(final.root, root[:, -1, :3])  # fed back: the features
    # chunks continue from the final state, root included
    first, r1, mid = m.unroll(audio[:, :3], seed, deterministic=True)
    second, r2, _ = m.unroll(audio[:, 3:], mid.pose, deterministic=True, carry=mid.carry,
                             seed_root=mid.root)
    np.testing.assert_allclose(jnp.concatenate([r1, r2], 1), root, atol=1e-5)
    whole = cell.generate(graphdef, params, audio, seed)
    chunked = cell.generate(graphdef, params, audio, seed, chunk_size=3)
    for a, b in zip(whole, chunked):
        np.testing.assert_allclose(a.root, b.root, atol=1e-5)
        np.testing.assert_allclose(a.poses, b.poses, atol=1e-5)
    # teacher forcing feeds the true root too: with it forced, the output depends on it
    truth = jax.random.normal(jax.random.key(1), (B, T, 3))
    key = jax.random.key(0)
    a = m.unroll(audio, seed, target, key=key, teacher_forcing=1.0, target_root=truth)[1]
    b = m.unroll(audio, seed, target, key=key, teacher_forcing=1.0,
                 target_root=truth + 1.0)[1]
    assert float(jnp.abs(a[:, 1:] - b[:, 1:]).max()) > 1e-4
    with pytest.raises(ValueError, match="target_root"):
        m.unroll(audio, seed, target, key=key, teacher_forcing=1.0)
    poses_only, _ = m(audio, seed, deterministic=True)
    np.testing.assert_array_equal(poses_only, poses)


@pytest.mark.parametrize("backward", ["autodiff", "custom"])
def test_per_example_keys_draw_what_each_example_draws_alone(backward, data):
    """A batch unrolled once with (B,) keys equals each example unrolled alone (batch 1)
    with its own key: teacher forcing at 0.5 and dropout both drawn; gradients too."""
    audio, seed, target = data
    m = DanceModel(tiny(dropout=0.5, teacher_forcing=0.5), rngs=nnx.Rngs(5))
    graphdef, params = cell.split(m)
    keys = jax.vmap(jax.random.fold_in, in_axes=(None, 0))(jax.random.key(9), jnp.arange(B))

    def batched(p):
        out, _, _ = cell.merge(graphdef, p).unroll(audio, seed, target, key=keys,
                                                        backward=backward)
        return out

    def alone(p):
        def one(a, s, t, k):
            out, _, _ = cell.merge(graphdef, p).unroll(a[None], s[None], t[None], key=k,
                                                            backward=backward)
            return out[0]
        return jax.vmap(one)(audio, seed, target, keys)

    np.testing.assert_allclose(batched(params), alone(params), atol=1e-6)
    assert float(jnp.abs(batched(params) - m(audio, seed, target, key=keys[0])[0]).max()) > 1e-4
    g1 = jax.grad(lambda p: jnp.sum(batched(p) ** 3))(params)
    g2 = jax.grad(lambda p: jnp.sum(alone(p) ** 3))(params)
    for a, b in zip(jax.tree.leaves(g1), jax.tree.leaves(g2)):
        np.testing.assert_allclose(a, b, atol=2e-5, rtol=1e-4)
