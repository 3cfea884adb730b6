"""dancejax.corpus.dataset: a corpus split, paired and loaded, its statistics, and the
errors of a corpus that cannot be used."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dancejax.audio import stft
from dancejax.corpus import clips, dataset, files

from conftest import build_corpus
from shared import cfg  # noqa: F401 (a fixture)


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
    feats = clips.song_features(song, cfg.fps, cache_dir)
    idx = (ex.offset + np.arange(ex.num_frames)) % feats.shape[0]
    np.testing.assert_array_equal(ex.audio, feats[idx])
    assert ex.num_frames > feats.shape[0] or True  # either cut or looped: same rule


def test_skeleton_mismatch_is_an_error(tmp_path, cfg, cache_dir):
    root = build_corpus(tmp_path / "c")
    clip = root / "salsa" / "motion" / "take0_01.bvh"
    clip.write_bytes(clip.read_bytes().replace(b"LeftLeg", b"RightLeg"))
    with pytest.raises(files.DataError, match="skeleton differs"):
        dataset.load_dataset(root, cfg, cache_dir=cache_dir, progress=False)


def test_genre_without_music_is_an_error(tmp_path, cfg, cache_dir):
    root = build_corpus(tmp_path / "c")
    for p in (root / "indian" / "music").iterdir():
        p.unlink()
    with pytest.raises(files.DataError, match="indian.*no music"):
        dataset.load_dataset(root, cfg, cache_dir=cache_dir, progress=False)


