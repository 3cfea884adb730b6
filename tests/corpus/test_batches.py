"""dancejax.corpus.batches: seeded training windows (turned, balanced, cross-genre, genre
dropout, beat-paired music) and a clip's validation windows."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dancejax.audio import stft
from dancejax.nn import stats
from dancejax.corpus import batches, dataset

from shared import cfg  # noqa: F401 (a fixture)


def test_batches_seeded_and_shaped(tiny_corpus, cfg, cache_dir):
    ds = dataset.load_dataset(tiny_corpus, cfg, cache_dir=cache_dir, progress=False)
    kw = dict(batch_size=3, seq_len=10, seed=1, steps=2)
    a = list(batches.batches(ds.train, ds.stats, epoch=1, **kw))
    b = list(batches.batches(ds.train, ds.stats, epoch=1, **kw))
    c = list(batches.batches(ds.train, ds.stats, epoch=2, **kw))
    assert len(a) == 2
    j = ds.skeleton.num_joints
    assert a[0]["audio"].shape == (3, 10, stft.FEATURE_DIM)
    assert a[0]["audio"].dtype == np.float32
    assert a[0]["poses"].shape == (3, 10, j, 4) and a[0]["root"].shape == (3, 10, 3)
    assert a[0]["genre"].shape == (3,)
    for x, y in zip(a, b):
        for k in x:
            np.testing.assert_array_equal(x[k], y[k])
    assert not np.array_equal(a[0]["poses"], c[0]["poses"])


def test_turn_about_vertical_is_a_world_yaw(tiny_corpus, cfg, cache_dir):
    """Turning the window = turning the whole posed body: FK of the turned motion equals the
    original FK positions rotated by the same yaw, and only the root joint's rotation moves."""
    import jax.numpy as jnp

    from dancejax.motion import quat, skeleton

    ds = dataset.load_dataset(tiny_corpus, cfg, cache_dir=cache_dir, progress=False)
    ex = ds.train[0]
    angle = 2.1
    q2, r2 = batches.turn_about_vertical(ex.quats, ex.root, angle)
    assert q2.shape == ex.quats.shape and r2.shape == ex.root.shape and r2.dtype == ex.root.dtype
    np.testing.assert_array_equal(q2[:, 1:], ex.quats[:, 1:])
    yaw = np.array([np.cos(angle / 2), 0.0, np.sin(angle / 2), 0.0], np.float32)
    np.testing.assert_allclose(q2[:, 0], np.asarray(quat.mul(yaw, ex.quats[:, 0])), atol=1e-6)
    np.testing.assert_allclose(r2, np.asarray(quat.rotate(yaw, ex.root)), atol=1e-4)
    before = np.asarray(skeleton.forward_kinematics(ds.skeleton, jnp.asarray(ex.root),
                                                    jnp.asarray(ex.quats)))
    after = np.asarray(skeleton.forward_kinematics(ds.skeleton, jnp.asarray(r2), jnp.asarray(q2)))
    np.testing.assert_allclose(after, np.asarray(quat.rotate(yaw, before)), atol=1e-3)
    assert not np.allclose(after, before, atol=1e-2)


def test_batches_augment_turn_keeps_the_windows(tiny_corpus, cfg, cache_dir):
    ds = dataset.load_dataset(tiny_corpus, cfg, cache_dir=cache_dir, progress=False)
    kw = dict(batch_size=4, seq_len=10, seed=3, epoch=1, steps=2)
    plain = list(batches.batches(ds.train, ds.stats, **kw))
    turned = list(batches.batches(ds.train, ds.stats, augment_turn=True, **kw))
    again = list(batches.batches(ds.train, ds.stats, augment_turn=True, **kw))
    for p, t, a in zip(plain, turned, again):
        np.testing.assert_array_equal(p["audio"], t["audio"])  # same windows drawn
        np.testing.assert_array_equal(p["poses"][:, :, 1:], t["poses"][:, :, 1:])
        np.testing.assert_array_equal(t["poses"], a["poses"])  # seeded
        assert not np.allclose(p["poses"][:, :, 0], t["poses"][:, :, 0], atol=1e-3)
        # a turn keeps each root quaternion unit and each root height
        np.testing.assert_allclose(np.linalg.norm(t["poses"][:, :, 0], axis=-1),
                                   np.linalg.norm(p["poses"][:, :, 0], axis=-1), atol=1e-5)
        np.testing.assert_allclose(t["root"][..., 1], p["root"][..., 1], atol=1e-5)


def test_batches_genre_balance(tiny_corpus, cfg, cache_dir):
    """Three quarters of the frames are one genre's: plain draws follow that, balanced draws
    give each genre about half of the windows."""
    ds = dataset.load_dataset(tiny_corpus, cfg, cache_dir=cache_dir, progress=False)
    big = ds.train[0]
    small = next(ex for ex in ds.train if ex.genre_id != big.genre_id)
    n = small.num_frames
    examples = [dataclasses.replace(small, quats=small.quats[:n], root=small.root[:n],
                                    audio=small.audio[:n])]
    examples += [dataclasses.replace(big, quats=np.resize(big.quats, (n,) + big.quats.shape[1:]),
                                     root=np.resize(big.root, (n, 3)),
                                     audio=np.resize(big.audio, (n,) + big.audio.shape[1:]))
                 for _ in range(3)]
    kw = dict(batch_size=50, seq_len=4, seed=0, epoch=1, steps=8)
    share = lambda bs: np.mean([np.mean(b["genre"] == big.genre_id) for b in bs])
    plain = share(batches.batches(examples, ds.stats, **kw))
    balanced = share(batches.batches(examples, ds.stats, genre_balance=True, **kw))
    assert 0.65 < plain < 0.85
    assert 0.4 < balanced < 0.6


def test_windows_cover_a_clip(tiny_corpus, cfg, cache_dir):
    ds = dataset.load_dataset(tiny_corpus, cfg, cache_dir=cache_dir, progress=False)
    ex = ds.val[0]
    w = batches.windows(ex, ds.stats, 20)
    assert w["poses"].shape[1] == 20
    np.testing.assert_array_equal(w["poses"][0], ex.quats[:20])


def _windows_of(example, seq_len: int) -> np.ndarray:
    """Every ``seq_len`` window of the example's music, normalised as batches does it."""
    idx = np.arange(example.num_frames - seq_len + 1)[:, None] + np.arange(seq_len)[None]
    return example.audio[idx]


@pytest.mark.parametrize("rate", [0.0, 0.5, 1.0])
def test_cross_genre_pairing(tiny_corpus, cfg, cache_dir, rate):
    """At the configured rate a window's music is a window of another genre's clip; its
    genre input stays its motion's genre, and the motion windows drawn are unchanged."""
    ds = dataset.load_dataset(tiny_corpus, cfg, cache_dir=cache_dir, progress=False)
    kw = dict(batch_size=40, seq_len=8, seed=5, epoch=1, steps=5)
    plain = list(batches.batches(ds.train, ds.stats, **kw))
    crossed = list(batches.batches(ds.train, ds.stats, cross_genre=rate, **kw))
    music_of = {g: stats.normalize_audio(np.concatenate(
        [_windows_of(ex, 8) for ex in ds.train if ex.genre_id == g]), ds.stats.audio_mean,
        ds.stats.audio_std)
        for g in range(len(ds.genres))}
    shares = []
    for p, c in zip(plain, crossed):
        np.testing.assert_array_equal(p["poses"], c["poses"])  # the same motion windows
        np.testing.assert_array_equal(p["genre"], c["genre"])  # genre input = motion's genre
        moved = c["music_genre"] != c["genre"]
        shares.append(moved.mean())
        for b in range(len(c["genre"])):
            if moved[b]:  # another genre's music: one of its clips' windows, not its own
                same = (music_of[int(c["music_genre"][b])] == c["audio"][b][None])
                assert same.all(axis=(1, 2)).any()
                assert not np.allclose(c["audio"][b], p["audio"][b])
            else:
                np.testing.assert_array_equal(c["audio"][b], p["audio"][b])
    assert abs(np.mean(shares) - rate) < 0.1


def test_genre_dropout_gives_the_unknown_genre_and_keeps_own_music(tiny_corpus, cfg,
                                                                   cache_dir):
    ds = dataset.load_dataset(tiny_corpus, cfg, cache_dir=cache_dir, progress=False)
    kw = dict(batch_size=40, seq_len=8, seed=5, epoch=1, steps=5, num_genres=2)
    plain = list(batches.batches(ds.train, ds.stats, **kw))
    both = list(batches.batches(ds.train, ds.stats, genre_dropout=0.3, cross_genre=1.0, **kw))
    dropped = []
    for p, b in zip(plain, both):
        unknown = b["genre"] == 2
        dropped.append(unknown.mean())
        np.testing.assert_array_equal(b["genre"][~unknown], p["genre"][~unknown])
        # an unknown-genre window keeps its own music (the music must tell the genre)
        np.testing.assert_array_equal(b["audio"][unknown], p["audio"][unknown])
        assert np.all(b["music_genre"][unknown] == p["genre"][unknown])
        assert np.all(b["music_genre"][~unknown] != b["genre"][~unknown])
    assert abs(np.mean(dropped) - 0.3) < 0.1


def test_beat_pairing_puts_the_songs_beats_on_the_windows_beats(tiny_corpus, cfg, cache_dir):
    """With beat-aware pairing each window's music is a training song played so that its
    beats coincide with the window's kinematic beats (within a frame)."""
    from dancejax.motion import beats

    config = cfg.replace(beat_pairing=True, genre_embedding=4, cross_genre=0.5)
    ds = dataset.load_dataset(tiny_corpus, config, cache_dir=cache_dir, progress=False)
    assert {g: len(v) for g, v in ds.songs.items()} == {"salsa": 1, "indian": 1}
    for ex in ds.train:
        assert ex.beats is not None and ex.root_feat.shape == (ex.num_frames, 3)
        assert ex.contacts.shape == (ex.num_frames, 2)  # (no named feet here: all 0)
    songs = {ds.genres.index(g): v for g, v in ds.songs.items()}
    seq = 60
    got = list(batches.batches(ds.train, ds.stats, batch_size=16, seq_len=seq, seed=2, epoch=1,
                            steps=3, cross_genre=0.5, songs=songs))
    plain = list(batches.batches(ds.train, ds.stats, batch_size=16, seq_len=seq, seed=2,
                              epoch=1, steps=3))
    checked = 0
    for g, p in zip(got, plain):
        np.testing.assert_array_equal(g["poses"], p["poses"])  # the same windows of motion
        assert set(g["music_genre"].tolist()) <= {0, 1}
    # the pairing itself, window by window, as batches does it: the music is the song played
    # from align's offset at its rate, and far more of the window's kinematic beats meet a
    # music beat (within a frame) than under the clip's fixed pairing
    rng = np.random.default_rng(0)
    met = {"paired": [], "fixed": []}
    for ex in ds.train:
        song = songs[ex.genre_id][0]
        n = len(song.features)
        fixed_song = next(x for x in songs[ex.genre_id] if x.name == ex.song)
        for start in range(0, ex.num_frames - seq, 20):
            mine = ex.beats[(ex.beats >= start) & (ex.beats < start + seq)] - start
            pick = rng.random(3)
            music = batches.beat_paired_music(songs[ex.genre_id], ex, start, seq, pick)
            offset, rate = beats.align(mine, song.beats, seq, n, pick[1:])
            idx = np.floor(offset + rate * np.arange(seq) + 0.5).astype(int) % n
            np.testing.assert_array_equal(music, song.features[idx])
            looped = np.concatenate([song.beats - n, song.beats, song.beats + n])
            heard = (looped - offset) / rate
            fixed = np.concatenate([fixed_song.beats + k * n for k in (-1, 0, 1)]) - (
                ex.offset + start)
            for key, where in (("paired", heard), ("fixed", fixed)):
                met[key] += [np.abs(where - x).min() <= 1.0 for x in mine]
    assert np.mean(met["paired"]) > np.mean(met["fixed"]) + 0.2, {
        k: np.mean(v) for k, v in met.items()}
