"""dancejax.corpus.clips: a clip's reference frame dropped and its motion resampled, and the
cache: a hit is the computed result bit for bit, a damaged entry is recomputed."""

from __future__ import annotations

import numpy as np

from dancejax.motion import bvh
from dancejax.audio import stft
from dancejax.corpus import clips

from shared import cfg  # noqa: F401 (a fixture)


def test_reference_frame_dropped_and_resampled(tiny_corpus, cfg):
    path = tiny_corpus / "salsa" / "motion" / "take0_01.bvh"
    motion = bvh.read(path)
    assert clips.has_reference_frame(motion)
    skel, root, quats = clips.load_motion(path, cfg.fps)
    # 400 frames at 120 fps, minus the reference frame -> 399 -> every 4th -> 100
    assert quats.shape == (100, skel.num_joints, 4) and root.shape == (100, 3)
    assert quats.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(quats, axis=-1), 1.0, atol=1e-5)
    # the first kept frame is source frame 1, not the zero pose
    assert not np.allclose(quats[0, 1:], [1, 0, 0, 0], atol=1e-3)


def test_cache_hit_is_identical_and_skips_work(tiny_corpus, cfg, cache_dir, monkeypatch):
    song = tiny_corpus / "salsa" / "music" / "song0.wav"
    first = clips.song_features(song, cfg.fps, cache_dir)
    assert len(list(cache_dir.glob("features-*.npz"))) == 1

    def boom(*a, **k):
        raise AssertionError("recomputed despite the cache")

    monkeypatch.setattr(stft, "features", boom)
    second = clips.song_features(song, cfg.fps, cache_dir)
    np.testing.assert_array_equal(first, second)
    assert second.dtype == np.float16


def test_damaged_cache_entry_is_recomputed(tiny_corpus, cfg, cache_dir):
    song = tiny_corpus / "salsa" / "music" / "song0.wav"
    first = clips.song_features(song, cfg.fps, cache_dir)
    (entry,) = cache_dir.glob("features-*.npz")
    entry.write_bytes(b"not an npz")
    np.testing.assert_array_equal(clips.song_features(song, cfg.fps, cache_dir), first)


def test_motion_cache_is_the_conversion_bit_for_bit(tiny_corpus, cfg, cache_dir, monkeypatch):
    """A clip's converted motion (skeleton, root, quaternions at the model's fps) and its
    labels (root features, contacts, kinematic beats) are cached by content; a hit gives
    the computed arrays exactly and converts nothing; a damaged entry is recomputed."""
    clip = tiny_corpus / "salsa" / "motion" / "take0_01.bvh"
    fresh = clips.load_motion(clip, cfg.fps)
    first = clips.load_motion(clip, cfg.fps, cache_dir)
    labels = clips.clip_labels(clip, *first, cfg.fps, cache_dir)
    assert len(list(cache_dir.glob("motion-*.npz"))) == 1
    assert len(list(cache_dir.glob("labels-*.npz"))) == 1

    def boom(*a, **k):
        raise AssertionError("recomputed despite the cache")

    monkeypatch.setattr(clips, "_convert_motion", boom)
    monkeypatch.setattr(clips, "floor_labels", boom)
    skel, root, quats = clips.load_motion(clip, cfg.fps, cache_dir)
    assert skel == fresh[0] and root.dtype == quats.dtype == np.float32
    np.testing.assert_array_equal(root, fresh[1])
    np.testing.assert_array_equal(quats, fresh[2])
    again = clips.clip_labels(clip, skel, root, quats, cfg.fps, cache_dir)
    assert set(again) == {"root_feat", "contacts", "beats"}
    for k in again:
        np.testing.assert_array_equal(again[k], labels[k])
    monkeypatch.undo()
    (entry,) = cache_dir.glob("motion-*.npz")
    entry.write_bytes(b"not an npz")
    np.testing.assert_array_equal(clips.load_motion(clip, cfg.fps, cache_dir)[2], fresh[2])
