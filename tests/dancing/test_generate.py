"""The one way a trained model dances (dancejax.dancing.generate): a batch is each song alone,
chunks are one scan, one compiled shape serves every length, the seed picks the seed pose,
and bad input is refused."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dancejax.motion import quat
from dancejax.audio import stft
from dancejax.nn import cell, stats
from dancejax.dancing import generate as generation
from dancejax.dancing.generate import generate

from conftest import AGREEMENT, in_test_precision, precision_under_test
from shared import A, B, J, genre_model, loop_poses, random_features, unit  # noqa: F401


def test_batching_equals_each_song_alone(loaded, loaded_genre):
    rng = np.random.default_rng(0)
    feats = [random_features(rng, n) for n in (23, 40, 7)]
    tol = 2 * AGREEMENT[precision_under_test()]
    for model, genres in ((loaded, [0, 0, 0]), (loaded_genre, [1, 0, 1])):
        g16 = in_test_precision(model.graphdef, model.params)
        together = generation.generate_poses(model, feats, genre_ids=genres, chunk_size=16,
                                             graphdef=g16)
        for f, g, q in zip(feats, genres, together):
            alone = generation.generate_poses(model, [f], genre_ids=[g], chunk_size=16,
                                              graphdef=g16)[0]
            assert q.shape == (len(f), 4, 4)
            np.testing.assert_allclose(q, alone, atol=tol)
            np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-5)
    # the genre embedding changes the dance
    a, b = (generation.generate_poses(loaded_genre, feats[:1], genre_ids=[g])[0]
            for g in (0, 1))
    assert not np.allclose(a, b, atol=1e-3)


@pytest.mark.parametrize("which", ["plain", "genre"])
def test_chunked_generation_equals_one_scan(which, loaded, loaded_genre):
    model = loaded if which == "plain" else loaded_genre
    rng = np.random.default_rng(1)
    feats = random_features(rng, 150)
    genre = 1
    g16 = in_test_precision(model.graphdef, model.params)
    reference = generate(g16, model.params,
                         [stats.normalize_audio(feats, model.stats.audio_mean,
                                                model.stats.audio_std)],
                         jnp.asarray(model.stats.seed_poses[genre][None]),
                         genre=jnp.asarray([genre], jnp.int32))[0].poses
    tol = 2 * AGREEMENT[precision_under_test()]
    for chunk in ((1, 7, 1024) if which == "plain" else (7,)):
        got = generation.generate_poses(model, [feats], genre_ids=[genre], chunk_size=chunk,
                                        graphdef=g16)[0]
        np.testing.assert_allclose(got, np.asarray(reference), atol=tol, err_msg=str(chunk))


def test_one_compiled_chunk_shape_for_every_length(loaded):
    rng = np.random.default_rng(2)
    generation.generate_poses(loaded, [random_features(rng, 5)], chunk_size=32)
    before = generation.unroll_chunk_jit._cache_size()
    for n in (1, 31, 33, 100):
        out = generation.generate_poses(loaded, [random_features(rng, n)], chunk_size=32)
        assert out[0].shape == (n, 4, 4)
    assert generation.unroll_chunk_jit._cache_size() == before


def test_seed_picks_the_seed_pose(loaded):
    stored = loaded.stats.seed_poses[1]
    np.testing.assert_array_equal(generation.seed_pose(loaded, 1, 0), stored)
    jittered = generation.seed_pose(loaded, 1, 7)
    np.testing.assert_array_equal(jittered, generation.seed_pose(loaded, 1, 7))
    angle = np.degrees(np.asarray(quat.geodesic_angle(jittered, stored)))
    assert np.all(angle > 0.01) and np.all(angle < 20)
    feats = [random_features(np.random.default_rng(3), 20)]
    a, b = (generation.generate_poses(loaded, feats, seed=s)[0] for s in (0, 7))
    assert not np.allclose(a, b)
    np.testing.assert_array_equal(a, generation.generate_poses(loaded, feats, seed=0)[0])


def test_generate_poses_bad_input(loaded):
    with pytest.raises(ValueError, match="expected"):
        generation.generate_poses(loaded, [np.zeros((4, 10))])
    with pytest.raises(ValueError, match="genre_ids"):
        generation.generate_poses(loaded, [np.zeros((4, stft.FEATURE_DIM))], genre_ids=[2])
    with pytest.raises(ValueError, match="chunk_size"):
        generation.generate_poses(loaded, [np.zeros((4, stft.FEATURE_DIM))], chunk_size=0)


def test_generate_songs_of_different_lengths(genre_model):
    audio = np.asarray(jax.random.normal(jax.random.key(5), (B, 9, A)))
    seed = unit(jnp.ones((B, J, 4)))
    genre = jnp.array([0, 1], jnp.int32)
    whole = loop_poses(genre_model, audio, seed, genre=genre)
    short = generate(*cell.split(genre_model), [audio[0], audio[1, :4]], seed,
                               genre=genre, chunk_size=3)
    assert [x.poses.shape for x in short] == [(9, J, 4), (4, J, 4)]
    assert all(x.root is None for x in short)  # a model that does not travel
    np.testing.assert_allclose(short[0].poses, whole[0], atol=1e-5)
    np.testing.assert_allclose(short[1].poses, whole[1, :4], atol=1e-5)
    with pytest.raises(ValueError, match="chunk_size"):
        generate(*cell.split(genre_model), audio, seed, genre=genre,
                           chunk_size=0)


@pytest.mark.parametrize("chunk", [1, 3, 4])
def test_generate_chunked_equals_unchunked(genre_model, chunk):
    steps = 11
    audio = np.asarray(jax.random.normal(jax.random.key(9), (B, steps, A)))  # host array
    seed = unit(jnp.ones((B, J, 4)))
    genre = jnp.array([0, 1], jnp.int32)
    whole = loop_poses(genre_model, audio, seed, genre=genre)
    assert whole.shape == (B, steps, J, 4)
    chunked = loop_poses(genre_model, audio, seed, genre=genre, chunk_size=chunk)
    assert chunked.shape == (B, steps, J, 4)
    np.testing.assert_allclose(chunked, whole, atol=1e-5)
