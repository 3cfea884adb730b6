"""One clip or one song of a corpus, read and converted, through the cache.

A first frame that is a reference pose rather than dance (every CMU file has one: root
rotation exactly zero, see :func:`has_reference_frame`) is dropped before anything else
sees the clip; motion is resampled to the model's frame rate. Song features, each clip's
converted motion and its labels are cached as content-hashed ``.npz`` files (features as
float16) under a cache folder, so that a second run does not recompute them.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np

from dancejax.core import io
from dancejax.motion import beats, bvh, ground, skeleton
from dancejax.audio import decode, music_features, rhythm, stft


# Bump when the feature computation changes, so that old cache entries are not reused.
FEATURE_VERSION = 1
MOTION_VERSION = 1  # the same for the motion conversion (BVH -> root, quaternions at fps)


def has_reference_frame(motion: bvh.Motion) -> bool:
    """Whether frame 0 is a reference pose rather than dance.

    CMU files start with one: the root's rotation channels are exactly 0 (the other joints
    are near, not exactly, zero) and the next frame turns the root away from it. The rule:
    every root rotation channel of frame 0 is exactly 0.0 and those of frame 1 are not.
    """
    if motion.num_frames < 2:
        return False
    sl = motion.channel_slices[0]
    cols = [sl.start + i for i, name in enumerate(motion.channels[0])
            if name.endswith("rotation")]
    if not cols:
        return False
    return bool(np.all(motion.values[0, cols] == 0.0) and np.any(motion.values[1, cols] != 0.0))


def load_motion(path: str | os.PathLike, fps: float, cache_dir: Path | None = None
                ) -> tuple[skeleton.Skeleton, np.ndarray, np.ndarray]:
    """Read one clip, drop a reference first frame, resample to ``fps``.

    Returns (skeleton, root (F, 3) float32, quats (F, J, 4) float32), quats
    hemisphere-continuous in time. Raises BvhError for a bad file. With ``cache_dir``,
    through the cache like :func:`song_features` (content-hashed ``motion-*.npz``: the
    skeleton as JSON, root and quats; the cached result is the computed one, bit for bit).
    """
    path = Path(path)
    entry = _cache_entry(cache_dir, "motion", path, fps, MOTION_VERSION)

    def compute() -> dict[str, np.ndarray]:
        skel, root, quats = _convert_motion(path, fps)
        return {"skeleton": np.array(json.dumps(skel.to_dict())), "root": root,
                "quats": quats}

    got = io.cached_arrays(entry, compute, what="feature cache")
    try:
        skel = skeleton.Skeleton.from_dict(json.loads(str(got["skeleton"])))
        return skel, got["root"], got["quats"]
    except (KeyError, ValueError, TypeError):  # an entry of another layout: compute it
        got = compute()
        return (skeleton.Skeleton.from_dict(json.loads(str(got["skeleton"]))), got["root"],
                got["quats"])


def _convert_motion(path: Path, fps: float) -> tuple[skeleton.Skeleton, np.ndarray,
                                                     np.ndarray]:
    """:func:`load_motion` without the cache."""
    motion = bvh.read(path)
    skel = skeleton.Skeleton.from_motion(motion)
    root, quats = skeleton.motion_to_pose(motion)
    if has_reference_frame(motion):
        root, quats = root[1:], quats[1:]
    root, quats = skeleton.resample(root, quats, motion.fps, fps)
    return skel, np.asarray(root, np.float32), np.asarray(quats, np.float32)


def _cache_entry(cache_dir: Path | None, kind: str, path: Path, *params) -> Path | None:
    """``<cache>/<kind>-<key>.npz``: the key hashes the file's bytes and ``params``, so a
    renamed file hits the cache and an edited one does not."""
    if cache_dir is None:
        return None
    spec = ":".join(str(p) for p in (io.file_digest(path), *params, FEATURE_VERSION))
    return Path(cache_dir) / f"{kind}-{hashlib.sha256(spec.encode()).hexdigest()[:24]}.npz"


def song_features(path: str | os.PathLike, fps: float, cache_dir: Path | None,
                  kind: str = "stft") -> np.ndarray:
    """Raw features ``(T, A)`` float16 of one song, of ``kind``
    (:mod:`dancejax.audio.music_features`: the STFT magnitudes, 6150, or the compact 80), through
    the cache (:func:`dancejax.core.io.cached_array`; first run and cached run give identical
    arrays; a cache that cannot be written is one warning,
    :class:`dancejax.core.io.CacheWarning`, and the features are computed without it)."""
    path = Path(path)
    extra = () if kind == "stft" else (kind, music_features.FEATURE_VERSION)
    entry = _cache_entry(cache_dir, "features", path, fps, decode.SAMPLE_RATE, stft.N_FFT,
                         stft.STFT_PER_FRAME, *extra)
    return io.cached_array(entry, lambda: music_features.features(
        path, fps=fps, kind=kind).astype(np.float16), name="features", what="feature cache")


def song_beats(path: str | os.PathLike, fps: float, cache_dir: Path | None) -> np.ndarray:
    """A song's beats in frames at ``fps`` (float64, :func:`dancejax.audio.rhythm.beat_times`),
    through the cache like :func:`song_features`."""
    path = Path(path)
    entry = _cache_entry(cache_dir, "beats", path, decode.SAMPLE_RATE)
    return io.cached_array(entry, lambda: rhythm.beat_times(decode.load(path)),
                           name="beats", what="feature cache") * fps


def clip_labels(path: Path, skel: skeleton.Skeleton, root: np.ndarray, quats: np.ndarray,
                fps: float, cache_dir: Path | None = None) -> dict[str, np.ndarray]:
    """What training reads of a clip besides its pose, through the cache like
    :func:`load_motion` (``labels-*.npz``): ``root_feat (F, 3)`` and ``contacts (F, 2)``
    (:func:`floor_labels`) and ``beats`` (its kinematic beats in frames,
    :func:`dancejax.motion.beats.motion_beats` of the figure pinned at the origin)."""
    entry = _cache_entry(cache_dir, "labels", Path(path), fps, MOTION_VERSION)

    def compute() -> dict[str, np.ndarray]:
        root_feat, contacts = floor_labels(skel, root, quats, fps)
        pinned = skeleton.positions(skel, np.zeros_like(root), quats)
        return {"root_feat": root_feat, "contacts": contacts,
                "beats": beats.motion_beats(pinned, fps) * fps}

    got = io.cached_arrays(entry, compute, what="feature cache")
    if set(got) != {"root_feat", "contacts", "beats"} or len(got["contacts"]) != len(root):
        got = compute()  # an entry of another layout, or of another skeleton's clip
    return got


def floor_labels(skel: skeleton.Skeleton, root: np.ndarray, quats: np.ndarray,
                 fps: float) -> tuple[np.ndarray, np.ndarray]:
    """What a model that travels learns of one clip: ``(root_feat (F, 3), contacts (F, 2))``
    float32, the root's heading-frame velocity and height
    (:func:`dancejax.motion.ground.root_features`) and the planted frames of the left and
    right foot (:func:`~dancejax.motion.ground.foot_contacts`, on
    the clip's own floor); all contacts 0 for a skeleton without named feet."""
    root_feat = ground.root_features(root, quats[:, 0], fps).astype(np.float32)
    feet = ground.find_feet(skel.names)
    if feet is None:
        return root_feat, np.zeros((len(root), 2), np.float32)
    pts = skeleton.foot_points(skel, root, quats, feet)  # (F, 2, P, 3)
    level = ground.floor_height(pts[..., ground.UP].reshape(len(pts), -1))
    return root_feat, ground.foot_contacts(pts, fps, level).astype(np.float32)
