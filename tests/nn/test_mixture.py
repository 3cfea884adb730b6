"""Tests of the sampled dancer: dancejax.nn.mixture and a model with head "mixture"
(likelihood against a direct computation, seeds, temperature, chunking, compilation,
training)."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import AGREEMENT, in_test_precision, precision_under_test
from flax import nnx

from dancejax.core import config as config_lib
from dancejax.nn import mixture
from dancejax.nn import cell, unroll
from dancejax.dancing import generate
from dancejax.core.config import ConfigError, get_config
from dancejax.nn.cell import DanceModel

J, A, B, T = 5, 24, 3, 10


def mix_config(**overrides):
    return get_config("tiny", num_joints=J, audio_dim=A, head="mixture", loss="nll",
                      mixture_components=3, genre_embedding=4, **overrides)


def unit(x):
    return x / jnp.linalg.norm(x, axis=-1, keepdims=True)


@pytest.fixture(scope="module")
def data():
    ka, ks, kt = jax.random.split(jax.random.key(7), 3)
    return (jax.random.normal(ka, (B, T, A)), unit(jax.random.normal(ks, (B, J, 4))),
            unit(jax.random.normal(kt, (B, T, J, 4))))


@pytest.fixture(scope="module")
def net():
    return DanceModel(mix_config(dropout=0.0), rngs=nnx.Rngs(3))


def dances(m, audio, seed, **kwargs) -> np.ndarray:
    """The dances of ``m``, in the precision the agreement tests use (conftest)."""
    graphdef, params = cell.split(m)
    out = generate.generate(in_test_precision(graphdef, params), params, np.asarray(audio),
                            seed, genre=jnp.arange(len(seed)) % 2, **kwargs)
    return np.stack([d.poses for d in out])


def direct_log_prob(logits, loc, scale, x):
    """log sum_k w_k prod_d N(x_d; loc_kd, scale_kd), in NumPy float64."""
    logits, loc, scale, x = (np.asarray(v, np.float64) for v in (logits, loc, scale, x))
    logw = logits - np.log(np.sum(np.exp(logits)))
    comp = np.sum(-0.5 * ((x - loc) / scale) ** 2 - np.log(scale) - 0.5 * np.log(2 * np.pi),
                  axis=-1)
    m = np.max(logw + comp)
    return m + np.log(np.sum(np.exp(logw + comp - m)))


def test_unpack_shapes_and_the_scale_floor():
    raw = jnp.concatenate([jnp.zeros(2), jnp.ones(2 * 3), jnp.full(2 * 3, -100.0)])
    logits, loc, scale = mixture.unpack(raw[None], 2, 3)
    assert logits.shape == (1, 2) and loc.shape == scale.shape == (1, 2, 3)
    assert mixture.raw_size(2, 3) == 14
    np.testing.assert_allclose(scale, mixture.MIN_SCALE)
    with pytest.raises(ValueError, match="last axis 14"):
        mixture.unpack(jnp.zeros((1, 13)), 2, 3)


def test_log_prob_matches_a_direct_computation():
    rng = np.random.default_rng(0)
    logits = rng.normal(size=(4, 3))
    loc = rng.normal(size=(4, 3, 5))
    scale = rng.uniform(0.1, 2.0, size=(4, 3, 5))
    x = rng.normal(size=(4, 5))
    got = mixture.log_prob(jnp.asarray(logits, jnp.float32), jnp.asarray(loc, jnp.float32),
                           jnp.asarray(scale, jnp.float32), jnp.asarray(x, jnp.float32))
    want = [direct_log_prob(logits[i], loc[i], scale[i], x[i]) for i in range(4)]
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-4)


def test_temperature_zero_is_the_most_likely_components_centre_whatever_the_key():
    logits = jnp.array([[0.0, 2.0, 1.0]])
    loc = jnp.arange(9.0).reshape(1, 3, 3)
    scale = jnp.ones((1, 3, 3))
    for k in range(3):
        x = mixture.sample(jax.random.key(k), logits, loc, scale, 0.0)
        np.testing.assert_array_equal(x, loc[:, 1])


def test_draws_follow_the_mixture():
    """Component shares and per-component spread of 20,000 draws at temperature 1, and a
    lower temperature shrinking the spread and sharpening the choice."""
    logits = jnp.log(jnp.array([0.2, 0.8]))
    loc = jnp.array([[-30.0], [30.0]])
    scale = jnp.array([[1.0], [3.0]])
    keys = jax.random.split(jax.random.key(1), 20000)
    draw = jax.vmap(lambda k, t: mixture.sample(k, logits, loc, scale, t), in_axes=(0, None))
    x = np.asarray(draw(keys, 1.0))[:, 0]
    right = x > 0
    assert abs(right.mean() - 0.8) < 0.015
    assert abs(x[right].std() - 3.0) < 0.1 and abs(x[~right].std() - 1.0) < 0.05
    cool = np.asarray(draw(keys, 0.5))[:, 0]
    assert (cool > 0).mean() > 0.9  # softmax(logits / 0.5): 0.94
    assert abs(cool[cool > 0].std() - 1.5) < 0.06


def test_draws_are_reparametrised():
    """Gradients reach the chosen component's centre and spread, not the others'."""
    logits = jnp.array([0.0, 50.0])
    scale = jnp.ones((2, 1))

    def f(loc, sc):
        return jnp.sum(mixture.sample(jax.random.key(0), logits, loc, sc, 1.0))

    gl, gs = jax.grad(f, argnums=(0, 1))(jnp.zeros((2, 1)), scale)
    assert float(gl[1, 0]) == 1.0 and float(gl[0, 0]) == 0.0
    assert float(gs[1, 0]) != 0.0 and float(gs[0, 0]) == 0.0


def test_align_sign_turns_each_quaternion_towards_the_reference():
    q = unit(jax.random.normal(jax.random.key(2), (50, 4)))
    ref = unit(jax.random.normal(jax.random.key(3), (50, 4)))
    out = mixture.align_sign(q, ref)
    assert bool(jnp.all(jnp.sum(out * ref, -1) >= 0))
    np.testing.assert_array_equal(jnp.abs(out), jnp.abs(q))


@pytest.mark.parametrize("residual", [True, False])
def test_a_steps_nll_matches_a_direct_computation(residual, data):
    """frame_nll of one model step: -log p(true frame) / D, with the true pose turned to
    the fed pose's signs, recomputed from the head's raw output by hand (the centres
    offset by the fed pose where the mixture is residual)."""
    audio, seed, target = data
    net = DanceModel(mix_config(dropout=0.0, mixture_residual=residual), rngs=nnx.Rngs(3))
    carry = net.init_carry(B)
    genre_emb = net.embed_genre(jnp.arange(B) % 2, B)
    _, h = net.hidden(carry, net.encode(audio[:, 0]), seed, genre_emb)
    raw = np.asarray(net.head(h), np.float64)
    params = net.draw(net.head(h), jax.random.key(0), 1.0, seed)[2]
    truth = -target[:, 0]  # the other sign: align_sign must turn it back where needed
    got = net.frame_nll(params, seed, truth)
    k, d = 3, J * 4
    for b in range(B):
        x = np.asarray(truth[b], np.float64)
        flip = np.sum(x * np.asarray(seed[b]), -1) < 0
        x = np.where(flip[:, None], -x, x).reshape(-1)
        logits = raw[b, :k]
        loc = raw[b, k:k + k * d].reshape(k, d) + (np.asarray(seed[b]).reshape(-1)
                                                   if residual else 0.0)
        scale = mixture.MIN_SCALE + np.log1p(np.exp(raw[b, k + k * d:].reshape(k, d)))
        want = -direct_log_prob(logits, loc, scale, x) / d
        np.testing.assert_allclose(float(got[b]), want, rtol=1e-4)


def test_same_seed_same_dance_other_seed_other_dance(net, data):
    audio, seed, _ = data
    a = dances(net, audio, seed, key=jax.random.key(0))
    np.testing.assert_array_equal(a, dances(net, audio, seed, key=jax.random.key(0)))
    b = dances(net, audio, seed, key=jax.random.key(1))
    assert np.abs(a - b).max() > 0.05
    assert np.allclose(np.linalg.norm(a, axis=-1), 1.0, atol=1e-5)


def test_temperature_zero_is_deterministic_and_lower_temperatures_calmer(net, data):
    audio, seed, _ = data
    m0 = dances(net, audio, seed, key=jax.random.key(0), temperature=0.0)
    np.testing.assert_array_equal(m0, dances(net, audio, seed, key=jax.random.key(5),
                                             temperature=0.0))
    spread = [np.abs(dances(net, audio, seed, key=jax.random.key(0), temperature=t) - m0).mean()
              for t in (0.3, 1.0)]
    assert 0 < spread[0] < spread[1]
    with pytest.raises(ValueError, match="temperature"):
        dances(net, audio, seed, temperature=-1.0)


def test_chunks_and_batches_draw_what_one_piece_draws(net, data):
    """Frame t draws from fold_in(key, t): chunking changes nothing, and a song alone is
    the same song in a batch."""
    audio, seed, _ = data
    tol = AGREEMENT[precision_under_test()]
    whole = dances(net, audio, seed, key=jax.random.key(4))
    np.testing.assert_allclose(dances(net, audio, seed, key=jax.random.key(4), chunk_size=3),
                               whole, atol=tol)
    graphdef, params = cell.split(net)
    (alone,) = generate.generate(in_test_precision(graphdef, params), params,
                                 np.asarray(audio[1:2]), seed[1:2], genre=jnp.array([1]),
                                 key=jax.random.key(4))
    np.testing.assert_allclose(alone.poses, whole[1], atol=tol)


def test_sampling_compiles_once_per_chunk_size(net, data):
    audio, seed, _ = data
    dances(net, audio, seed, key=jax.random.key(0), chunk_size=4)
    before = generate.unroll_chunk_jit._cache_size()
    for k, t in ((1, 1.0), (2, 0.5), (3, 0.0)):
        dances(net, audio, seed, key=jax.random.key(k), temperature=t, chunk_size=4)
    assert generate.unroll_chunk_jit._cache_size() == before


def test_per_example_keys_draw_what_each_example_draws_alone(data):
    """Training's unroll with (B,) keys: teacher forcing, dropout and the draws of each
    example as it draws them alone; and its NLL with them."""
    audio, seed, target = data
    m = DanceModel(mix_config(dropout=0.5, teacher_forcing=0.5), rngs=nnx.Rngs(5))
    keys = jax.vmap(jax.random.fold_in, in_axes=(None, 0))(jax.random.key(9), jnp.arange(B))
    genre = jnp.arange(B) % 2
    poses, _, nll = unroll.unroll_likelihood(m, audio, seed, target, key=keys, genre=genre)
    assert nll.shape == (B, T) and bool(jnp.all(jnp.isfinite(nll)))
    for b in range(B):
        p1, _, n1 = unroll.unroll_likelihood(m, audio[b:b + 1], seed[b:b + 1], target[b:b + 1],
                                        key=keys[b:b + 1], genre=genre[b:b + 1])
        np.testing.assert_allclose(p1[0], poses[b], atol=1e-5)
        np.testing.assert_allclose(n1[0], nll[b], rtol=1e-5, atol=1e-5)


def test_config_pairs_the_head_with_its_loss():
    with pytest.raises(ConfigError, match="does not fit head"):
        get_config("tiny", head="mixture")  # tiny's loss is MSE-based
    with pytest.raises(ConfigError, match="does not fit head"):
        get_config("tiny", loss="nll")
    with pytest.raises(ConfigError, match="autodiff"):
        get_config("tiny", head="mixture", loss="nll", backward="custom")
    with pytest.raises(ConfigError, match="'head'"):
        get_config("tiny", head="flow")
    old = config_lib.to_dict(get_config("tiny"))
    del old["head"], old["mixture_components"]  # a run saved before the sampled dancer
    assert config_lib.from_dict(old).head == "pose"


def test_a_tiny_sampled_dancer_trains_and_samples(tmp_path, tiny_corpus):
    """train.py with a mixture head learns (the NLL falls), and sample.py's --seed and
    --temperature change the dance as documented and are kept in the glb."""
    from dancejax.formats import gltf
    from dancejax.training import loop
    import sample

    # The Laban term on untrained draws is about 1,500: weighted small, so that 24 steps
    # with gradient clipping move the likelihood (0.71 -> 0.44 here).
    cfg = get_config("tiny", head="mixture", loss="nll+laban", laban_weight=1e-5, lr=1e-2,
                     epochs=6, steps_per_epoch=4, save_every=6, export_every=6)
    history = loop.train(cfg, tmp_path / "run", tiny_corpus, cache_dir=tmp_path / "c",
                              progress=False, log=lambda s: None)
    assert history[-1]["train_nll"] < 0.9 * history[0]["train_nll"]
    for h in history:  # the schedule weighs both terms
        assert h["train_loss"] == pytest.approx(h["train_nll"] + 1e-5 * h["train_laban"],
                                                rel=1e-4)
    song = next((tiny_corpus / "salsa" / "music").iterdir())
    outs = {}
    for name, extra in (("a", []), ("b", []), ("c", ["--seed", "1"]),
                        ("m", ["--temperature", "0"])):
        out = tmp_path / f"{name}.glb"
        assert sample.main(["--audio", str(song), "--out", str(out), "--checkpoint",
                            str(tmp_path / "run"), *extra]) == 0
        outs[name] = gltf.read_motion(out)
    rot = {k: np.asarray(m.values) for k, m in outs.items()}
    np.testing.assert_array_equal(rot["a"], rot["b"])
    assert np.abs(rot["a"] - rot["c"]).max() > 1.0
    assert np.abs(rot["a"] - rot["m"]).max() > 1.0
    import pygltflib

    meta = pygltflib.GLTF2().load(str(tmp_path / "m.glb")).asset.extras["dancejax"]
    assert meta["temperature"] == 0.0 and meta["seed"] == 0 and meta["genre"] == "salsa"
    assert json.dumps(meta)
    assert sample.main(["--audio", str(song), "--out", str(tmp_path / "x.bvh"),
                        "--checkpoint", str(tmp_path / "run"), "--temperature", "-1"]) == 2
    assert not (tmp_path / "x.bvh").exists()


def test_pose_dropout_hides_the_fed_pose_from_the_network(data):
    """With pose_dropout 1 the network never sees the pose fed in: a direct (not residual)
    mixture then draws the same frames whatever the poses fed; at 0.5 some steps see it;
    and the draws stay each example's own (batch = alone)."""
    audio, seed, target = data
    keys = jax.vmap(jax.random.fold_in, in_axes=(None, 0))(jax.random.key(2), jnp.arange(B))
    genre = jnp.arange(B) % 2
    other = unit(target[:, ::-1] + 0.3)

    def draws(rate, truth):
        m = DanceModel(mix_config(dropout=0.0, teacher_forcing=1.0, pose_dropout=rate,
                                  mixture_residual=False), rngs=nnx.Rngs(4))
        return unroll.unroll_likelihood(m, audio, seed, truth, key=keys, genre=genre)[0]

    np.testing.assert_allclose(draws(1.0, target), draws(1.0, other), atol=1e-6)
    assert float(jnp.abs(draws(0.5, target) - draws(0.5, other)).max()) > 1e-3
    m = DanceModel(mix_config(pose_dropout=0.5), rngs=nnx.Rngs(4))
    both = unroll.unroll_likelihood(m, audio, seed, target, key=keys, genre=genre)[0]
    alone = unroll.unroll_likelihood(m, audio[:1], seed[:1], target[:1], key=keys[:1],
                                genre=genre[:1])[0]
    np.testing.assert_allclose(alone[0], both[0], atol=1e-5)
    with pytest.raises(ConfigError, match="pose_dropout"):
        get_config("tiny", pose_dropout=0.5)


def test_likelihood_schedules_weigh_the_nll():
    from dancejax.nn import losses

    assert losses.loss_weights("nll", 1) == {"mse": 0.0, "laban": 0.0, "nll": 1.0}
    assert losses.loss_weights("nll+laban", 3, 0.5) == {"mse": 0.0, "laban": 0.5, "nll": 1.0}
