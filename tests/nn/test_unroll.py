"""Tests of dancejax.nn.unroll: shapes, the feeding schedule, keys, dropout, chunks that
continue, jit, gradients, travel."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from dancejax.nn import cell, unroll
from dancejax.nn.cell import DanceModel
from dancejax.nn.unroll import FinalState, feed_mask
from dancejax.dancing import generate as generate_lib

from shared import (A, B, J, T, assert_unit, data, dropout_model, genre_model,  # noqa: F401
                    loop_poses, manual_unroll, model, tiny, unit)


# --- shapes -----------------------------------------------------------------------------


@pytest.mark.parametrize("bsz,steps", [(1, 1), (3, 5)])
def test_call_shapes_unit(model, bsz, steps):
    audio = jax.random.normal(jax.random.key(bsz), (bsz, steps, A))
    seed = unit(jnp.ones((bsz, J, 4)))
    poses, final = unroll.unroll_poses(model, audio, seed)
    assert poses.shape == (bsz, steps, J, 4)
    assert_unit(poses)
    assert isinstance(final, FinalState)
    np.testing.assert_array_equal(final.pose, poses[:, -1])
    assert final.carry.a[0][1].shape == (bsz, 16)


def test_scan_matches_step_loop(model, data):
    audio, seed, _ = data
    poses, _ = unroll.unroll_poses(model, audio, seed)
    np.testing.assert_allclose(poses, manual_unroll(model, audio, seed), atol=1e-5)


def test_shape_errors(model, genre_model, data):
    audio, seed, target = data
    with pytest.raises(ValueError, match="audio"):
        unroll.unroll_poses(model, audio[..., :-1], seed)
    with pytest.raises(ValueError, match="seed_pose"):
        unroll.unroll_poses(model, audio, seed[:, :-1])
    with pytest.raises(ValueError, match="target_poses"):
        unroll.unroll_poses(model, audio, seed, target[:, :-1], teacher_forcing=1.0)
    with pytest.raises(ValueError, match="genre"):
        unroll.unroll_poses(genre_model, audio, seed)
    with pytest.raises(ValueError, match="genre"):
        unroll.unroll_poses(genre_model, audio, seed, genre=jnp.zeros((B + 1,), jnp.int32))


def test_training_without_key_raises(model, dropout_model, data):
    audio, seed, target = data
    with pytest.raises(ValueError, match="key"):
        unroll.unroll_poses(model, audio, seed, target, teacher_forcing=0.5)
    with pytest.raises(ValueError, match="key"):
        unroll.unroll_poses(dropout_model, audio, seed, target, teacher_forcing=1.0)
    unroll.unroll_poses(model, audio, seed, target,
                        teacher_forcing=1.0)  # no randomness needed: fine
    unroll.unroll_poses(model, audio, seed, target, condition_length=2)


# --- the thesis preset --------------------------------------------------------------------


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
    own, _ = unroll.unroll_poses(model, audio, seed)
    tf0, _ = unroll.unroll_poses(model, audio, seed, target, teacher_forcing=0.0)
    tf1, _ = unroll.unroll_poses(model, audio, seed, target, teacher_forcing=1.0)
    np.testing.assert_allclose(tf0, own, atol=1e-6)  # tf 0 = auto-conditioning
    np.testing.assert_allclose(tf1[:, 0], own[:, 0], atol=1e-6)  # step 0: seed either way
    assert jnp.all(jnp.abs(tf1[:, 1:] - own[:, 1:]).max(axis=(0, 2, 3)) > 1e-4)


def test_full_teacher_forcing_depends_on_targets_only(model, data):
    audio, seed, target = data
    own, _ = unroll.unroll_poses(model, audio, seed)
    # Feeding the model its own outputs as "ground truth" reproduces them...
    replay, _ = unroll.unroll_poses(model, audio, seed, own, teacher_forcing=1.0)
    np.testing.assert_allclose(replay, own, atol=1e-5)
    # ...and with tf = 1 frame t depends on target[:, :t] only.
    k = 3
    tf1, _ = unroll.unroll_poses(model, audio, seed, target, teacher_forcing=1.0)
    changed = target.at[:, k].set(unit(jnp.ones((B, J, 4))))
    tf1b, _ = unroll.unroll_poses(model, audio, seed, changed, teacher_forcing=1.0)
    np.testing.assert_array_equal(tf1b[:, :k + 1], tf1[:, :k + 1])
    assert jnp.all(jnp.abs(tf1b[:, k + 1] - tf1[:, k + 1]).max(axis=(-1, -2)) > 1e-4)
    np.testing.assert_allclose(tf1, manual_unroll(model, audio, seed, target,
                                                  jnp.ones((T, B), bool)), atol=1e-5)


def test_keys_decide_branches(model, data):
    audio, seed, target = data
    k1, k2 = jax.random.key(7), jax.random.key(8)
    p1, _ = unroll.unroll_poses(model, audio, seed, target, key=k1, teacher_forcing=0.5)
    np.testing.assert_array_equal(p1, unroll.unroll_poses(model, audio, seed, target, key=k1,
                                                          teacher_forcing=0.5)[0])
    p2, _ = unroll.unroll_poses(model, audio, seed, target, key=k2, teacher_forcing=0.5)
    assert float(jnp.abs(p1 - p2).max()) > 1e-4
    # The model follows feed_mask(tf_key) per step and per batch element.
    for k, p in ((k1, p1), (k2, p2)):
        tf_key, _ = jax.random.split(k)
        mask = feed_mask(tf_key, T, B, 0.5, 0)
        np.testing.assert_allclose(p, manual_unroll(model, audio, seed, target, mask), atol=1e-5)


def test_aclstm_schedule_in_model(model, data):
    audio, seed, target = data
    p1, _ = unroll.unroll_poses(model, audio, seed, target, key=jax.random.key(0),
                                condition_length=2)
    p2, _ = unroll.unroll_poses(model, audio, seed, target, key=jax.random.key(1),
                                condition_length=2)
    np.testing.assert_array_equal(p1, p2)  # the schedule ignores the key
    mask = feed_mask(None, T, B, 0.0, 2)
    np.testing.assert_allclose(p1, manual_unroll(model, audio, seed, target, mask), atol=1e-5)


def test_config_defaults_used(data):
    audio, seed, target = data
    m = DanceModel(tiny(dropout=0.0, teacher_forcing=1.0), rngs=nnx.Rngs(0))
    ref = DanceModel(tiny(dropout=0.0), rngs=nnx.Rngs(0))
    np.testing.assert_allclose(unroll.unroll_poses(m, audio, seed, target)[0],
                               unroll.unroll_poses(ref, audio, seed, target,
                                                   teacher_forcing=1.0)[0], atol=1e-6)


# --- dropout ------------------------------------------------------------------------------


def test_dropout_only_in_training(dropout_model, data):
    audio, seed, target = data
    m = dropout_model
    own, _ = unroll.unroll_poses(m, audio, seed)
    k1, k2 = jax.random.key(3), jax.random.key(4)
    det, _ = unroll.unroll_poses(m, audio, seed, target, key=k1, teacher_forcing=0.0,
                                 deterministic=True)
    np.testing.assert_array_equal(det, own)
    det1, _ = unroll.unroll_poses(m, audio, seed, target, key=k1, teacher_forcing=1.0,
                                  deterministic=True)
    np.testing.assert_array_equal(det1, own)  # deterministic: always own output
    np.testing.assert_array_equal(loop_poses(m, audio, seed), own)
    d1, _ = unroll.unroll_poses(m, audio, seed, target, key=k1, teacher_forcing=0.0)
    np.testing.assert_array_equal(d1, unroll.unroll_poses(m, audio, seed, target, key=k1,
                                                          teacher_forcing=0.0)[0])
    d2, _ = unroll.unroll_poses(m, audio, seed, target, key=k2, teacher_forcing=0.0)
    assert float(jnp.abs(d1 - own).max()) > 1e-4
    assert float(jnp.abs(d1 - d2).max()) > 1e-4
    assert_unit(d1)


# --- chunking -----------------------------------------------------------------------------


def test_call_chunks_continue_from_final_state(model, data):
    audio, seed, _ = data
    whole, final = unroll.unroll_poses(model, audio, seed)
    first, mid = unroll.unroll_poses(model, audio[:, :3], seed)
    second, end = unroll.unroll_poses(model, audio[:, 3:], mid.pose, carry=mid.carry)
    np.testing.assert_allclose(jnp.concatenate([first, second], 1), whole, atol=1e-5)
    for x, y in zip(jax.tree.leaves(end), jax.tree.leaves(final)):
        np.testing.assert_allclose(x, y, atol=1e-5)


# --- transforms -----------------------------------------------------------------------------


def test_jit_matches_eager(model, data):
    audio, seed, target = data
    key = jax.random.key(11)
    eager, _ = unroll.unroll_poses(model, audio, seed, target, key=key, teacher_forcing=0.5)

    @nnx.jit
    def nnx_fn(m, audio, seed, target, key):
        return unroll.unroll_poses(m, audio, seed, target, key=key, teacher_forcing=0.5)[0]

    graphdef, state = nnx.split(model)

    @jax.jit
    def pure_fn(state, audio, seed, target, key):
        return unroll.unroll_poses(nnx.merge(graphdef, state), audio, seed, target, key=key,
                                   teacher_forcing=0.5)[0]

    np.testing.assert_allclose(nnx_fn(model, audio, seed, target, key), eager, atol=1e-5)
    np.testing.assert_allclose(pure_fn(state, audio, seed, target, key), eager, atol=1e-5)

    @nnx.jit
    def traced_tf(m, audio, seed, target, key, tf):  # e.g. a teacher-forcing schedule
        return unroll.unroll_poses(m, audio, seed, target, key=key, teacher_forcing=tf)[0]

    np.testing.assert_allclose(traced_tf(model, audio, seed, target, key, jnp.float32(0.5)),
                               eager, atol=1e-5)


def test_grads_finite_and_nonzero(data):
    audio, seed, target = data
    m = DanceModel(tiny(dropout=0.25, genre_embedding=3), rngs=nnx.Rngs(5))
    genre = jnp.array([0, 1], jnp.int32)

    def loss_fn(m, key):
        poses, _ = unroll.unroll_poses(m, audio, seed, target, key=key, genre=genre,
                                       teacher_forcing=0.5)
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
    p0, _ = unroll.unroll_poses(genre_model, audio, seed, genre=jnp.array([0, 0]))
    p1, _ = unroll.unroll_poses(genre_model, audio, seed, genre=jnp.array([1, 1]))
    assert_unit(p0)
    assert float(jnp.abs(p0 - p1).max()) > 1e-4


# --- where the genre enters ----------------------------------------------------------------


# --- a model that travels ---------------------------------------------------------------


def test_a_travelling_model_predicts_and_feeds_back_its_root(data):
    cfg = tiny(predict_root=True)
    graphdef, params = cell.init(cfg, jax.random.key(5))
    m = cell.merge(graphdef, params)
    audio, seed, target = data
    poses, root, final = unroll.unroll(m, audio, seed, deterministic=True)
    assert poses.shape == (B, T, J, 4) and root.shape == (B, T, cell.ROOT_OUT)
    assert final.root.shape == (B, 3)
    np.testing.assert_array_equal(final.root, root[:, -1, :3])  # fed back: the features
    # chunks continue from the final state, root included
    first, r1, mid = unroll.unroll(m, audio[:, :3], seed, deterministic=True)
    second, r2, _ = unroll.unroll(m, audio[:, 3:], mid.pose, deterministic=True, carry=mid.carry,
                             seed_root=mid.root)
    np.testing.assert_allclose(jnp.concatenate([r1, r2], 1), root, atol=1e-5)
    whole = generate_lib.generate(graphdef, params, audio, seed)
    chunked = generate_lib.generate(graphdef, params, audio, seed, chunk_size=3)
    for a, b in zip(whole, chunked):
        np.testing.assert_allclose(a.root, b.root, atol=1e-5)
        np.testing.assert_allclose(a.poses, b.poses, atol=1e-5)
    # teacher forcing feeds the true root too: with it forced, the output depends on it
    truth = jax.random.normal(jax.random.key(1), (B, T, 3))
    key = jax.random.key(0)
    a = unroll.unroll(m, audio, seed, target, key=key, teacher_forcing=1.0, target_root=truth)[1]
    b = unroll.unroll(m, audio, seed, target, key=key, teacher_forcing=1.0,
                 target_root=truth + 1.0)[1]
    assert float(jnp.abs(a[:, 1:] - b[:, 1:]).max()) > 1e-4
    with pytest.raises(ValueError, match="target_root"):
        unroll.unroll(m, audio, seed, target, key=key, teacher_forcing=1.0)
    poses_only, _ = unroll.unroll_poses(m, audio, seed, deterministic=True)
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
        out, _, _ = unroll.unroll(cell.merge(graphdef, p), audio, seed, target, key=keys,
                                                        backward=backward)
        return out

    def alone(p):
        def one(a, s, t, k):
            out, _, _ = unroll.unroll(cell.merge(graphdef, p), a[None], s[None], t[None], key=k,
                                                            backward=backward)
            return out[0]
        return jax.vmap(one)(audio, seed, target, keys)

    np.testing.assert_allclose(batched(params), alone(params), atol=1e-6)
    assert float(jnp.abs(batched(params) - unroll.unroll_poses(m, audio, seed, target,
                                                               key=keys[0])[0]).max()) > 1e-4
    g1 = jax.grad(lambda p: jnp.sum(batched(p) ** 3))(params)
    g2 = jax.grad(lambda p: jnp.sum(alone(p) ** 3))(params)
    for a, b in zip(jax.tree.leaves(g1), jax.tree.leaves(g2)):
        np.testing.assert_allclose(a, b, atol=2e-5, rtol=1e-4)
