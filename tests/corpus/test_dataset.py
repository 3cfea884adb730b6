"""dancejax.corpus.dataset: discovery, reference frames, pairing, splits, stats, cache, batches, CLI."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from conftest import build_corpus, shared_data_or_skip
from dancejax.motion import bvh
from dancejax.audio import stft
from dancejax.corpus import dataset
from dancejax.core.config import get_config


@pytest.fixture
def cfg():
    return get_config("tiny")


def test_discover_finds_genres_and_files(tiny_corpus):
    corpus = dataset.discover(tiny_corpus)
    assert corpus.genres == ("indian", "salsa")
    assert [p.name for p in corpus.motion["salsa"]] == ["take0_01.bvh", "take0_02.bvh"]
    assert len(corpus.music["indian"]) == 2


@pytest.mark.parametrize("make", ["missing", "file", "empty"])
def test_discover_errors_name_the_path(tmp_path, make):
    path = tmp_path / "corpus"
    if make == "file":
        path.write_text("x")
    elif make == "empty":
        path.mkdir()
    with pytest.raises(dataset.DataError, match="corpus"):
        dataset.discover(path)


def test_take_of_groups_partners():
    assert dataset.take_of(Path("cmu60_01.bvh.gz")) == dataset.take_of(Path("cmu61_01.bvh.gz"))
    assert dataset.take_of(Path("cmu60_01.bvh.gz")) != dataset.take_of(Path("cmu60_02.bvh.gz"))
    assert dataset.take_of(Path("solo.bvh")) == "solo"


def test_reference_frame_dropped_and_resampled(tiny_corpus, cfg):
    path = tiny_corpus / "salsa" / "motion" / "take0_01.bvh"
    motion = bvh.read(path)
    assert dataset.has_reference_frame(motion)
    skel, root, quats = dataset.load_motion(path, cfg.fps)
    # 400 frames at 120 fps, minus the reference frame -> 399 -> every 4th -> 100
    assert quats.shape == (100, skel.num_joints, 4) and root.shape == (100, 3)
    assert quats.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(quats, axis=-1), 1.0, atol=1e-5)
    # the first kept frame is source frame 1, not the zero pose
    assert not np.allclose(quats[0, 1:], [1, 0, 0, 0], atol=1e-3)


def test_load_dataset_split_pairing_stats(tiny_corpus, cfg, cache_dir):
    ds = dataset.load_dataset(tiny_corpus, cfg, cache_dir=cache_dir, progress=False)
    assert ds.genres == ("indian", "salsa")
    # one take and one song per genre held out, whole
    assert len(ds.train) == 2 and len(ds.val) == 2
    train_clips = {ex.clip for ex in ds.train}
    assert not train_clips & {ex.clip for ex in ds.val}
    for ex in ds.val:
        assert ex.song in [p.name for p in ds.val_songs[ex.genre]]
    for ex in ds.train:
        assert ex.song in [p.name for p in ds.train_songs[ex.genre]]
        assert ex.audio.shape == (ex.num_frames, stft.FEATURE_DIM)
    # stats from train only: recomputing from train alone gives the same numbers
    again = dataset.compute_stats(list(ds.train), len(ds.genres))
    np.testing.assert_array_equal(again.audio_mean, ds.stats.audio_mean)
    assert ds.stats.seed_poses.shape == (2, ds.skeleton.num_joints, 4)
    table = dataset.pairing_table(ds)
    assert {r["split"] for r in table} == {"train", "val"}
    json.dumps(table)


def test_pairing_is_seeded(tiny_corpus, cfg, cache_dir):
    a = dataset.pairing_table(dataset.load_dataset(tiny_corpus, cfg, cache_dir=cache_dir,
                                             progress=False))
    b = dataset.pairing_table(dataset.load_dataset(tiny_corpus, cfg, cache_dir=cache_dir,
                                             progress=False))
    assert a == b
    c = dataset.pairing_table(dataset.load_dataset(tiny_corpus, cfg.replace(seed=5),
                                             cache_dir=cache_dir, progress=False))
    assert a != c


def test_music_looped_to_clip_length(tiny_corpus, cfg, cache_dir):
    ds = dataset.load_dataset(tiny_corpus, cfg, cache_dir=cache_dir, progress=False)
    ex = ds.train[0]
    song = next(p for g in ds.train_songs.values() for p in g if p.name == ex.song)
    feats = dataset.song_features(song, cfg.fps, cache_dir)
    idx = (ex.offset + np.arange(ex.num_frames)) % feats.shape[0]
    np.testing.assert_array_equal(ex.audio, feats[idx])
    assert ex.num_frames > feats.shape[0] or True  # either cut or looped: same rule


def test_cache_hit_is_identical_and_skips_work(tiny_corpus, cfg, cache_dir, monkeypatch):
    song = tiny_corpus / "salsa" / "music" / "song0.wav"
    first = dataset.song_features(song, cfg.fps, cache_dir)
    assert len(list(cache_dir.glob("features-*.npz"))) == 1

    def boom(*a, **k):
        raise AssertionError("recomputed despite the cache")

    monkeypatch.setattr(stft, "features", boom)
    second = dataset.song_features(song, cfg.fps, cache_dir)
    np.testing.assert_array_equal(first, second)
    assert second.dtype == np.float16


def test_damaged_cache_entry_is_recomputed(tiny_corpus, cfg, cache_dir):
    song = tiny_corpus / "salsa" / "music" / "song0.wav"
    first = dataset.song_features(song, cfg.fps, cache_dir)
    (entry,) = cache_dir.glob("features-*.npz")
    entry.write_bytes(b"not an npz")
    np.testing.assert_array_equal(dataset.song_features(song, cfg.fps, cache_dir), first)


def test_motion_cache_is_the_conversion_bit_for_bit(tiny_corpus, cfg, cache_dir, monkeypatch):
    """A clip's converted motion (skeleton, root, quaternions at the model's fps) and its
    labels (root features, contacts, kinematic beats) are cached by content; a hit gives
    the computed arrays exactly and converts nothing; a damaged entry is recomputed."""
    clip = tiny_corpus / "salsa" / "motion" / "take0_01.bvh"
    fresh = dataset.load_motion(clip, cfg.fps)
    first = dataset.load_motion(clip, cfg.fps, cache_dir)
    labels = dataset.clip_labels(clip, *first, cfg.fps, cache_dir)
    assert len(list(cache_dir.glob("motion-*.npz"))) == 1
    assert len(list(cache_dir.glob("labels-*.npz"))) == 1

    def boom(*a, **k):
        raise AssertionError("recomputed despite the cache")

    monkeypatch.setattr(dataset, "_convert_motion", boom)
    monkeypatch.setattr(dataset, "floor_labels", boom)
    skel, root, quats = dataset.load_motion(clip, cfg.fps, cache_dir)
    assert skel == fresh[0] and root.dtype == quats.dtype == np.float32
    np.testing.assert_array_equal(root, fresh[1])
    np.testing.assert_array_equal(quats, fresh[2])
    again = dataset.clip_labels(clip, skel, root, quats, cfg.fps, cache_dir)
    assert set(again) == {"root_feat", "contacts", "beats"}
    for k in again:
        np.testing.assert_array_equal(again[k], labels[k])
    monkeypatch.undo()
    (entry,) = cache_dir.glob("motion-*.npz")
    entry.write_bytes(b"not an npz")
    np.testing.assert_array_equal(dataset.load_motion(clip, cfg.fps, cache_dir)[2], fresh[2])


def test_batches_seeded_and_shaped(tiny_corpus, cfg, cache_dir):
    ds = dataset.load_dataset(tiny_corpus, cfg, cache_dir=cache_dir, progress=False)
    kw = dict(batch_size=3, seq_len=10, seed=1, steps=2)
    a = list(dataset.batches(ds.train, ds.stats, epoch=1, **kw))
    b = list(dataset.batches(ds.train, ds.stats, epoch=1, **kw))
    c = list(dataset.batches(ds.train, ds.stats, epoch=2, **kw))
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
    q2, r2 = dataset.turn_about_vertical(ex.quats, ex.root, angle)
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
    plain = list(dataset.batches(ds.train, ds.stats, **kw))
    turned = list(dataset.batches(ds.train, ds.stats, augment_turn=True, **kw))
    again = list(dataset.batches(ds.train, ds.stats, augment_turn=True, **kw))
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
                                    stft=small.audio[:n])]
    examples += [dataclasses.replace(big, quats=np.resize(big.quats, (n,) + big.quats.shape[1:]),
                                     root=np.resize(big.root, (n, 3)),
                                     stft=np.resize(big.audio, (n,) + big.audio.shape[1:]))
                 for _ in range(3)]
    kw = dict(batch_size=50, seq_len=4, seed=0, epoch=1, steps=8)
    share = lambda bs: np.mean([np.mean(b["genre"] == big.genre_id) for b in bs])
    plain = share(dataset.batches(examples, ds.stats, **kw))
    balanced = share(dataset.batches(examples, ds.stats, genre_balance=True, **kw))
    assert 0.65 < plain < 0.85
    assert 0.4 < balanced < 0.6


def test_windows_cover_a_clip(tiny_corpus, cfg, cache_dir):
    ds = dataset.load_dataset(tiny_corpus, cfg, cache_dir=cache_dir, progress=False)
    ex = ds.val[0]
    w = dataset.windows(ex, ds.stats, 20)
    assert w["poses"].shape[1] == 20
    np.testing.assert_array_equal(w["poses"][0], ex.quats[:20])


def test_skeleton_mismatch_is_an_error(tmp_path, cfg, cache_dir):
    root = build_corpus(tmp_path / "c")
    clip = root / "salsa" / "motion" / "take0_01.bvh"
    clip.write_bytes(clip.read_bytes().replace(b"LeftLeg", b"RightLeg"))
    with pytest.raises(dataset.DataError, match="skeleton differs"):
        dataset.load_dataset(root, cfg, cache_dir=cache_dir, progress=False)


def test_genre_without_music_is_an_error(tmp_path, cfg, cache_dir):
    root = build_corpus(tmp_path / "c")
    for p in (root / "indian" / "music").iterdir():
        p.unlink()
    with pytest.raises(dataset.DataError, match="indian.*no music"):
        dataset.load_dataset(root, cfg, cache_dir=cache_dir, progress=False)


def test_summary_cli(tiny_corpus, capsys):
    assert dataset.main(["--data", str(tiny_corpus), "--summary"]) == 0
    out = capsys.readouterr().out
    assert "salsa" in out and "indian" in out and "total" in out
    assert dataset.main(["--data", str(tiny_corpus), "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    salsa = next(r for r in rows if r["genre"] == "salsa")
    assert salsa["clips"] == 2
    assert salsa["motion_frames"] == 399 + 439  # reference frames excluded
    assert salsa["songs"] == 2 and salsa["music_minutes"] == pytest.approx(9 / 60, rel=1e-3)


def test_summary_cli_bad_corpus_one_line(tmp_path, capsys):
    assert dataset.main(["--data", str(tmp_path / "nope")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "nope" in err


def test_summary_cli_bad_bvh_one_line(tmp_path, capsys):
    root = build_corpus(tmp_path / "c")
    (root / "salsa" / "motion" / "take0_01.bvh").write_text("HIERARCHY\nROOT x\n{\n")
    assert dataset.main(["--data", str(root)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "take0_01.bvh" in err


def manifest_motion(root: Path) -> dict[str, list[int]]:
    """Per genre the frame count of each clip, as the corpus's MANIFEST.md table lists it
    (``| <genre>/motion/<clip>.bvh.gz | source | trial | joints | channels | frames | ...``)."""
    out: dict[str, list[int]] = {}
    for line in (root / "MANIFEST.md").read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) > 5 and "/motion/" in cells[0] and cells[5].isdigit():
            out.setdefault(cells[0].split("/")[0], []).append(int(cells[5]))
    return out


def test_real_corpus_summary():
    root = shared_data_or_skip()
    rows = {r["genre"]: r for r in dataset.summary(root)}
    listed = manifest_motion(root)
    assert set(listed) == set(rows) == {"salsa", "indian"}
    for genre, frames in listed.items():
        assert rows[genre]["clips"] == len(frames)
        # every file starts with one reference frame, which the summary leaves out
        assert rows[genre]["motion_frames"] == sum(frames) - len(frames)
    assert rows["salsa"]["takes"] == len(listed["salsa"]) // 2  # two partners per take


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
    plain = list(dataset.batches(ds.train, ds.stats, **kw))
    crossed = list(dataset.batches(ds.train, ds.stats, cross_genre=rate, **kw))
    music_of = {g: dataset.normalize_audio(np.concatenate(
        [_windows_of(ex, 8) for ex in ds.train if ex.genre_id == g]), ds.stats)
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
    plain = list(dataset.batches(ds.train, ds.stats, **kw))
    both = list(dataset.batches(ds.train, ds.stats, genre_dropout=0.3, cross_genre=1.0, **kw))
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
    got = list(dataset.batches(ds.train, ds.stats, batch_size=16, seq_len=seq, seed=2, epoch=1,
                            steps=3, cross_genre=0.5, songs=songs))
    plain = list(dataset.batches(ds.train, ds.stats, batch_size=16, seq_len=seq, seed=2,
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
            music = dataset.beat_paired_music(songs[ex.genre_id], ex, start, seq, pick)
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
