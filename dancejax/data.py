"""The dance corpus: discovery, loading, pairing motion with music, splits, statistics, cache,
and a seeded iterator of training windows.

Corpus layout (the bundled ``data/`` and a user's own corpus alike)::

    <root>/<genre>/motion/*.bvh | *.bvh.gz     dance motion capture, any frame rate
    <root>/<genre>/music/*.wav|flac|ogg|mp3    music of that genre (m4a, aac with ffmpeg)

Motion capture has no recorded music (CMU captured none), so, as in the thesis, each clip is
paired with a song of its own genre: the song's features are cut, or looped, to the clip's
length, starting at a seeded offset. The pairing is deterministic given the seed and is
written down (:func:`pairing_table`, saved by training as ``workdir/pairing.json``).

Splits are by whole takes and whole songs, never by window: per genre,
``val_clips_per_genre`` takes and ``val_songs_per_genre`` songs are held out (seeded), and
validation clips are paired only with validation songs. Clips whose file names end in the
same ``_NN`` (``cmu60_01`` and ``cmu61_01``: the two partners of one salsa take) are one take.

A first frame that is a reference pose rather than dance (every CMU file has one: root
rotation exactly zero, see :func:`has_reference_frame`) is dropped before anything else
sees the clip.

Normalisation statistics come from the training split only. Song features are cached as
content-hashed ``.npz`` files (float16) under a cache folder, so a second run does not
recompute them.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import math
import os
import re
import sys
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np

from dancejax import audio, beats, bvh, errors, floor, io, music_features, quat, skeleton
from dancejax.model import Stats  # what compute_stats makes; the model runs with it
from dancejax.config import Config
from dancejax.errors import DancejaxError

MOTION_SUFFIXES = (".bvh", ".bvh.gz")
# m4a and aac decode only where ffmpeg is installed; without it they fail with a message
# saying so (dancejax.audio), rather than being skipped without a word.
MUSIC_SUFFIXES = (".wav", ".flac", ".ogg", ".mp3", ".m4a", ".aac")
# Bump when the feature computation changes, so that old cache entries are not reused.
FEATURE_VERSION = 1
MOTION_VERSION = 1  # the same for the motion conversion (BVH -> root, quaternions at fps)


class DataError(DancejaxError, ValueError):
    """A corpus that cannot be used; the message names the path and the cause."""


default_cache_dir = io.default_cache_dir  # where it always was, for callers of data


# ----------------------------------------------------------------------------------------
# Discovery


@dataclasses.dataclass(frozen=True)
class Corpus:
    """The files of a corpus, per genre, sorted by name."""

    root: Path
    genres: tuple[str, ...]
    motion: dict[str, tuple[Path, ...]]
    music: dict[str, tuple[Path, ...]]


def _stem(path: Path) -> str:
    name = path.name
    for suffix in MOTION_SUFFIXES + MUSIC_SUFFIXES:
        if name.lower().endswith(suffix):
            return name[: -len(suffix)]
    return path.stem


def _files(folder: Path, wanted, what: str) -> tuple[Path, ...]:
    """The entries of ``folder`` whose lower-case names ``wanted`` accepts, sorted; a folder
    among them is an error (it was given where a file belongs)."""
    out = []
    for p in folder.iterdir():
        if not wanted(p.name.lower()):
            continue
        if p.is_dir():
            raise DataError(f"{p}: is a folder, not {what}")
        if p.is_file():
            out.append(p)
    return tuple(sorted(out))


def discover(root: str | os.PathLike) -> Corpus:
    """Find genres and their motion and music files under ``root``.

    A genre is a sub-folder with a ``motion/`` folder holding at least one BVH file.
    Raises DataError when ``root`` is missing, not a folder, or holds no genre, and for a
    folder named like a motion or music file (``motion/x.bvh/``): a file was meant.
    """
    root = Path(root)
    if not root.exists():
        raise DataError(f"{root}: corpus folder does not exist")
    if not root.is_dir():
        raise DataError(f"{root}: is not a folder (expected <genre>/motion and <genre>/music)")
    motion, music = {}, {}
    for genre_dir in sorted(p for p in root.iterdir() if p.is_dir()):
        mdir = genre_dir / "motion"
        if not mdir.is_dir():
            continue
        clips = _files(mdir, lambda name: name.endswith(MOTION_SUFFIXES), "a BVH file")
        if not clips:
            continue
        sdir = genre_dir / "music"
        songs = ()
        if sdir.is_dir():
            songs = _files(sdir, lambda name: name.endswith(MUSIC_SUFFIXES), "a music file")
        motion[genre_dir.name] = clips
        music[genre_dir.name] = songs
    if not motion:
        raise DataError(f"{root}: no genre found (expected <genre>/motion/*.bvh[.gz])")
    return Corpus(root=root, genres=tuple(motion), motion=motion, music=music)


def take_of(path: Path) -> str:
    """The take a clip belongs to: the ``_NN`` suffix of its name, else the whole name."""
    stem = _stem(path)
    m = re.search(r"_(\d+)$", stem)
    return m.group(1) if m else stem


# ----------------------------------------------------------------------------------------
# Loading motion and music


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
    (:mod:`dancejax.music_features`: the STFT magnitudes, 6150, or the compact 80), through
    the cache (:func:`dancejax.io.cached_array`; first run and cached run give identical
    arrays; a cache that cannot be written is one warning, :class:`dancejax.io.CacheWarning`,
    and the features are computed without it)."""
    path = Path(path)
    extra = () if kind == "stft" else (kind, music_features.FEATURE_VERSION)
    entry = _cache_entry(cache_dir, "features", path, fps, audio.SAMPLE_RATE, audio.N_FFT,
                         audio.STFT_PER_FRAME, *extra)
    return io.cached_array(entry, lambda: music_features.features(
        path, fps=fps, kind=kind).astype(np.float16), name="features", what="feature cache")


def song_beats(path: str | os.PathLike, fps: float, cache_dir: Path | None) -> np.ndarray:
    """A song's beats in frames at ``fps`` (float64, :func:`dancejax.audio.beat_times`),
    through the cache like :func:`song_features`."""
    path = Path(path)
    entry = _cache_entry(cache_dir, "beats", path, audio.SAMPLE_RATE)
    return io.cached_array(entry, lambda: audio.beat_times(audio.load(path)),
                           name="beats", what="feature cache") * fps


def data_digest(root: str | os.PathLike) -> str:
    """sha256 over the corpus files' relative paths and bytes (what a model was fed)."""
    corpus = discover(root)
    h = hashlib.sha256()
    for genre in corpus.genres:
        for p in corpus.motion[genre] + corpus.music[genre]:
            h.update(str(p.relative_to(corpus.root)).encode())
            h.update(hashlib.sha256(p.read_bytes()).digest())
    return h.hexdigest()


# ----------------------------------------------------------------------------------------
# The dataset


@dataclasses.dataclass(frozen=True)
class Example:
    """One motion clip paired with music of its genre, at the model's fps.

    audio is the raw feature (F, A) float16 (normalise with :func:`normalize_audio`);
    root (F, 3) and quats (F, J, 4) are float32; root_feat and contacts are what a model
    that travels learns (:func:`floor_labels`).
    """

    clip: str
    genre: str
    genre_id: int
    song: str
    offset: int  # first song frame used; the song is looped when the clip is longer
    root: np.ndarray
    quats: np.ndarray
    audio: np.ndarray
    root_feat: np.ndarray | None = None  # (F, 3) floor.root_features: heading-frame v, height
    contacts: np.ndarray | None = None  # (F, 2) float32 1 = left/right foot planted
    beats: np.ndarray | None = None  # (K,) its kinematic beats, frames (beats.motion_beats)

    @property
    def num_frames(self) -> int:
        return int(self.quats.shape[0])


def normalize_audio(features: np.ndarray, stats: Stats) -> np.ndarray:
    """(..., A) raw magnitudes -> (..., A) float32 z-scores of log1p(magnitude)."""
    x = np.log1p(np.asarray(features, np.float32))
    return (x - stats.audio_mean) / stats.audio_std


@dataclasses.dataclass(frozen=True)
class Dataset:
    skeleton: skeleton.Skeleton
    genres: tuple[str, ...]
    train: tuple[Example, ...]
    val: tuple[Example, ...]
    stats: Stats
    val_songs: dict[str, tuple[Path, ...]]  # whole held-out songs per genre (for evaluation)
    train_songs: dict[str, tuple[Path, ...]]
    songs: dict[str, tuple["Song", ...]] = dataclasses.field(default_factory=dict)  # beat_pairing


@dataclasses.dataclass(frozen=True)
class Song:
    """A training song whole, for beat-aware pairing: its raw features ``(N, A)`` float16
    and its beats in frames ``(K,)``."""

    name: str
    features: np.ndarray
    beats: np.ndarray


def split(corpus: Corpus, config: Config) -> dict[str, dict[str, tuple[Path, ...]]]:
    """Seeded split by whole takes and songs.

    Returns {genre: {"train_clips", "val_clips", "train_songs", "val_songs"}}. A genre with a
    single take or a single song keeps it in training (its validation side is then empty).
    """
    rng = np.random.default_rng([config.seed, 7919])
    out = {}
    for genre in corpus.genres:
        clips = corpus.motion[genre]
        takes = sorted({take_of(p) for p in clips})
        n_val = min(config.val_clips_per_genre, len(takes) - 1)
        val_takes = set(rng.permutation(takes)[:max(n_val, 0)].tolist())
        songs = list(corpus.music[genre])
        n_vs = min(config.val_songs_per_genre, len(songs) - 1)
        val_song_idx = set(rng.permutation(len(songs))[:max(n_vs, 0)].tolist())
        out[genre] = {
            "train_clips": tuple(p for p in clips if take_of(p) not in val_takes),
            "val_clips": tuple(p for p in clips if take_of(p) in val_takes),
            "train_songs": tuple(s for i, s in enumerate(songs) if i not in val_song_idx),
            "val_songs": tuple(s for i, s in enumerate(songs) if i in val_song_idx),
        }
    return out


def _pair(clip_frames: int, song_feats: np.ndarray, offset: int) -> np.ndarray:
    """Cut or loop a song's features to ``clip_frames`` frames from ``offset``."""
    idx = (offset + np.arange(clip_frames)) % song_feats.shape[0]
    return song_feats[idx]


def load_dataset(root: str | os.PathLike, config: Config, *,
                 cache_dir: Path | None = None, progress: bool = True) -> Dataset:
    """Load, split, pair and compute statistics for a corpus. See the module docstring."""
    from tqdm.auto import tqdm  # progress bar on the first pass

    corpus = discover(root)
    genres = select_genres(corpus, config.genres)
    for genre in corpus.genres:
        if not corpus.music[genre]:
            raise DataError(f"{corpus.root / genre / 'music'}: genre {genre!r} has no music "
                            f"(.wav, .flac, .ogg or .mp3)")
    parts = split(corpus, config)
    rng = np.random.default_rng([config.seed, 104729])

    all_songs = [s for g in corpus.genres for s in corpus.music[g]]
    all_clips = [c for g in corpus.genres for c in corpus.motion[g]]
    # disable=None: tqdm shows no bar when stderr is not a terminal (logs, pipes, tests).
    bar = tqdm(total=len(all_songs) + len(all_clips), desc="loading corpus", unit="file",
               disable=None if progress else True, leave=False)
    feats: dict[Path, np.ndarray] = {}
    for s in all_songs:
        feats[s] = song_features(s, config.fps, cache_dir, config.audio_features)
        bar.update()
    skel0: skeleton.Skeleton | None = None
    motions: dict[Path, tuple[np.ndarray, np.ndarray]] = {}
    for c in all_clips:
        skel, r, q = load_motion(c, config.fps, cache_dir)
        if skel0 is None:
            skel0 = skel
        elif skel.names != skel0.names or skel.parents != skel0.parents:
            raise DataError(f"{c}: skeleton differs from {all_clips[0].name} (joint names or "
                            f"hierarchy); a corpus needs one skeleton")
        if q.shape[0] < 2:
            raise DataError(f"{c}: too short ({q.shape[0]} frame at {config.fps:g} fps)")
        motions[c] = (r, q)
        bar.update()
    bar.close()
    assert skel0 is not None

    def make(genre: str, clips: Sequence[Path], songs: Sequence[Path]) -> list[Example]:
        out = []
        gid = corpus.genres.index(genre)
        for c in clips:
            r, q = motions[c]
            song = songs[int(rng.integers(len(songs)))]
            offset = int(rng.integers(feats[song].shape[0]))
            lab = clip_labels(c, skel0, r, q, config.fps, cache_dir)
            out.append(Example(clip=_stem(c), genre=genre, genre_id=gid, song=song.name,
                               offset=offset, root=r, quats=q,
                               audio=_pair(q.shape[0], feats[song], offset),
                               root_feat=lab["root_feat"], contacts=lab["contacts"],
                               beats=lab["beats"]))
        return out

    train, val = [], []
    for genre in corpus.genres:
        p = parts[genre]
        train += make(genre, p["train_clips"], p["train_songs"])
        val_songs = p["val_songs"] or p["train_songs"]
        val += make(genre, p["val_clips"], val_songs)

    if genres != corpus.genres:  # split and paired as with every genre, then the rest dropped
        train, val = (
            [dataclasses.replace(e, genre_id=genres.index(e.genre)) for e in part
             if e.genre in genres] for part in (train, val))
    stats = compute_stats(train, len(genres))
    songs = {}
    if config.beat_pairing:  # every training song whole, with its beats
        songs = {g: tuple(Song(p.name, feats[p], song_beats(p, config.fps, cache_dir))
                          for p in parts[g]["train_songs"]) for g in genres}
    return Dataset(skeleton=skel0, genres=genres, train=tuple(train), val=tuple(val),
                   stats=stats,
                   val_songs={g: parts[g]["val_songs"] for g in genres},
                   train_songs={g: parts[g]["train_songs"] for g in genres},
                   songs=songs)


def select_genres(corpus: Corpus, wanted: Sequence[str]) -> tuple[str, ...]:
    """The genres a run trains on: ``wanted`` in corpus order (empty: every genre).

    The split and the music pairing are drawn over the whole corpus first, so a one-genre
    run holds out and pairs exactly what a run on every genre does (its validation clips
    and songs are the same). Raises DataError for a genre the corpus does not have.
    """
    if not wanted:
        return corpus.genres
    unknown = [g for g in wanted if g not in corpus.genres]
    if unknown:
        raise DataError(f"{corpus.root}: no genre {', '.join(map(repr, unknown))} (it has "
                        f"{', '.join(corpus.genres)})")
    return tuple(g for g in corpus.genres if g in wanted)


def clip_labels(path: Path, skel: skeleton.Skeleton, root: np.ndarray, quats: np.ndarray,
                fps: float, cache_dir: Path | None = None) -> dict[str, np.ndarray]:
    """What training reads of a clip besides its pose, through the cache like
    :func:`load_motion` (``labels-*.npz``): ``root_feat (F, 3)`` and ``contacts (F, 2)``
    (:func:`floor_labels`) and ``beats`` (its kinematic beats in frames,
    :func:`dancejax.beats.motion_beats` of the figure pinned at the origin)."""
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
    float32, the root's heading-frame velocity and height (:func:`floor.root_features`)
    and the planted frames of the left and right foot (:func:`floor.foot_contacts`, on
    the clip's own floor); all contacts 0 for a skeleton without named feet."""
    root_feat = floor.root_features(root, quats[:, 0], fps).astype(np.float32)
    feet = floor.find_feet(skel.names)
    if feet is None:
        return root_feat, np.zeros((len(root), 2), np.float32)
    pts = skeleton.foot_points(skel, root, quats, feet)  # (F, 2, P, 3)
    ground = floor.floor_height(pts[..., floor.UP].reshape(len(pts), -1))
    return root_feat, floor.foot_contacts(pts, fps, ground).astype(np.float32)


def compute_stats(train: Sequence[Example], num_genres: int) -> Stats:
    """Statistics of the training examples only (see :class:`Stats`)."""
    if not train:
        raise DataError("no training clips")
    dim = train[0].audio.shape[1]
    total, s1, s2 = 0, np.zeros(dim), np.zeros(dim)
    for ex in train:
        x = np.log1p(ex.audio.astype(np.float64))
        total += x.shape[0]
        s1 += x.sum(0)
        s2 += (x * x).sum(0)
    mean = s1 / total
    std = np.sqrt(np.maximum(s2 / total - mean * mean, 0.0))
    roots = np.concatenate([ex.root for ex in train])
    seeds = []
    for g in range(num_genres):
        first = next((ex for ex in train if ex.genre_id == g), train[0])
        seeds.append(first.quats[0])
    return Stats(audio_mean=mean.astype(np.float32),
                 audio_std=np.maximum(std, 1e-3).astype(np.float32),
                 root_mean=roots.mean(0).astype(np.float32),
                 root_std=np.maximum(roots.std(0), 1e-3).astype(np.float32),
                 seed_poses=np.stack(seeds).astype(np.float32))


def pairing_table(dataset: Dataset) -> list[dict]:
    """The written-down pairing: one row per clip with its split, song and offset."""
    rows = []
    for part, examples in (("train", dataset.train), ("val", dataset.val)):
        for ex in examples:
            rows.append(dict(split=part, genre=ex.genre, clip=ex.clip, song=ex.song,
                             offset_frames=ex.offset, frames=ex.num_frames))
    return rows


# ----------------------------------------------------------------------------------------
# Batches


def turn_about_vertical(quats: np.ndarray, root: np.ndarray,
                        angle: float) -> tuple[np.ndarray, np.ndarray]:
    """Turn a window of motion about the vertical (Y) axis through the origin.

    quats ``(T, J, 4)`` wxyz: only the root (joint 0) changes, ``q0 <- q_turn * q0`` with
    ``q_turn = (cos a/2, 0, sin a/2, 0)``; root ``(T, 3)`` positions are rotated by the same
    turn. Returns new arrays of the same shapes and dtypes.
    """
    turn = np.array([math.cos(angle / 2.0), 0.0, math.sin(angle / 2.0), 0.0], np.float32)
    quats = quats.copy()
    quats[:, 0] = np.asarray(quat.mul(turn, quats[:, 0]))
    root = np.asarray(quat.rotate(turn, root), root.dtype)
    return quats, root


def batches(examples: Sequence[Example], stats: Stats, *, batch_size: int, seq_len: int,
            seed: int, epoch: int, steps: int, genre_balance: bool = False,
            augment_turn: bool = False, cross_genre: float = 0.0,
            genre_dropout: float = 0.0, num_genres: int | None = None,
            songs: dict[int, Sequence[Song]] | None = None
            ) -> Iterator[dict[str, np.ndarray]]:
    """A seeded iterator of ``steps`` batches of random windows.

    Windows are drawn with clips weighted by length (``genre_balance``: by length within
    their genre, each genre equally often), uniformly in start time; the same (seed, epoch)
    gives the same batches, so a resumed run sees exactly the batches an uninterrupted one
    would. Clips shorter than ``seq_len`` are padded by repeating their last frame.

    Each of these has its own seeded stream, so the windows drawn are the same with and
    without it: ``augment_turn`` turns each window about the vertical axis by a uniform
    random angle (:func:`turn_about_vertical`); ``genre_dropout`` gives a window the
    "unknown genre" id ``num_genres`` (keeping its own music) with that probability;
    otherwise ``cross_genre`` pairs it, with that probability, with the music of a window
    of another genre's clip (:func:`other_music`), its genre id staying its motion's.
    ``songs`` (genre id -> its training songs, :class:`Song`) makes the pairing
    beat-aware instead: each window gets a song of its music's genre (own, or another's
    by ``cross_genre``), played from where and at the rate (within ±10%) that put the
    song's beats on the window's kinematic beats (:func:`dancejax.beats.align`).

    Yields dicts of NumPy arrays: audio (B, T, A) float32 normalised, poses (B, T, J, 4),
    root (B, T, 3), genre (B,) int32 (the genre input), music_genre (B,) int32 (the genre
    of the music in the window), root_feat (B, T, 3) the root's heading-frame velocity and
    height (:func:`normalize_root`), contacts (B, T, 2) float32 the planted feet.
    """
    if not examples:
        raise DataError("no examples to draw batches from")
    rng = np.random.default_rng([seed, epoch, 31337])
    turn_rng = np.random.default_rng([seed, epoch, 4242])
    genre_rng = np.random.default_rng([seed, epoch, 2718])
    lengths = np.array([ex.num_frames for ex in examples], np.float64)
    gids = np.array([ex.genre_id for ex in examples])
    if genre_balance:
        per_genre = {g: lengths[gids == g].sum() for g in np.unique(gids)}
        weights = np.array([n / per_genre[g] for n, g in zip(lengths, gids)]) / len(per_genre)
    else:
        weights = lengths / lengths.sum()
    unknown = int(gids.max()) + 1 if num_genres is None else num_genres
    for _ in range(steps):
        which = rng.choice(len(examples), size=batch_size, p=weights)
        rows = {"audio": [], "poses": [], "root": [], "genre": [], "music_genre": [],
                "root_feat": [], "contacts": []}
        for i in which:
            ex = examples[int(i)]
            start = int(rng.integers(max(ex.num_frames - seq_len, 0) + 1))
            idx = np.minimum(start + np.arange(seq_len), ex.num_frames - 1)
            quats, root = ex.quats[idx], ex.root[idx]
            if augment_turn:
                quats, root = turn_about_vertical(quats, root,
                                                  float(turn_rng.uniform(0.0, 2.0 * math.pi)))
            genre, music, music_genre = _window_music(
                examples, gids, weights, ex, idx, start, seq_len, genre_rng, unknown,
                genre_dropout=genre_dropout, cross_genre=cross_genre, songs=songs)
            rows["audio"].append(music)
            rows["poses"].append(quats)
            rows["root"].append(root)
            rows["genre"].append(genre)
            rows["music_genre"].append(music_genre)
            rows["root_feat"].append(_root_feat(ex, idx))
            rows["contacts"].append(_contacts(ex, idx))
        yield {
            "audio": normalize_audio(np.stack(rows["audio"]), stats),
            "poses": np.stack(rows["poses"]),
            "root": np.stack(rows["root"]),
            "genre": np.asarray(rows["genre"], np.int32),
            "music_genre": np.asarray(rows["music_genre"], np.int32),
            "root_feat": normalize_root(np.stack(rows["root_feat"]), stats),
            "contacts": np.stack(rows["contacts"]),
        }


def _root_feat(ex: Example, idx: np.ndarray) -> np.ndarray:
    if ex.root_feat is None:
        return np.zeros((len(idx), 3), np.float32)
    return ex.root_feat[idx]


def _contacts(ex: Example, idx: np.ndarray) -> np.ndarray:
    if ex.contacts is None:
        return np.zeros((len(idx), 2), np.float32)
    return ex.contacts[idx]


def root_scale(stats: Stats) -> np.ndarray:
    """``(3,)``: what :func:`normalize_root` divides the root features by: the horizontal
    spread of the training clips' root positions for both velocities (units/s come out
    near 1), the height's own spread for the height."""
    horizontal = float(np.hypot(stats.root_std[0], stats.root_std[2]))
    return np.asarray([horizontal, horizontal, stats.root_std[1]], np.float32)


def normalize_root(root_feat: np.ndarray, stats: Stats) -> np.ndarray:
    """``(..., 3)`` root features (:func:`floor.root_features`) -> z-scale, float32: the
    velocities divided by :func:`root_scale`, the height centred on the mean root height."""
    centre = np.asarray([0.0, 0.0, stats.root_mean[1]], np.float32)
    return ((np.asarray(root_feat, np.float32) - centre) / root_scale(stats)).astype(np.float32)


def denormalize_root(z: np.ndarray, stats: Stats) -> np.ndarray:
    """Inverse of :func:`normalize_root`."""
    centre = np.asarray([0.0, 0.0, stats.root_mean[1]], np.float32)
    return np.asarray(z, np.float32) * root_scale(stats) + centre


def _window_music(examples: Sequence[Example], gids: np.ndarray, weights: np.ndarray,
                  ex: Example, idx: np.ndarray, start: int, seq_len: int,
                  genre_rng: np.random.Generator, unknown: int, *, genre_dropout: float,
                  cross_genre: float, songs: dict[int, Sequence[Song]] | None
                  ) -> tuple[int, np.ndarray, int]:
    """``(genre input, music (seq_len, A), the music's genre)`` of one training window (see
    :func:`batches`); every draw comes from ``genre_rng``, the same number per window."""
    genre, music, music_genre = ex.genre_id, ex.audio[idx], ex.genre_id
    drop, cross, pick = genre_rng.random(), genre_rng.random(), genre_rng.random(3)
    if songs:
        if drop >= genre_dropout and cross < cross_genre:
            others = sorted(set(songs) - {ex.genre_id})
            music_genre = others[min(int(pick[0] * len(others)), len(others) - 1)]
        music = beat_paired_music(songs[music_genre], ex, start, seq_len, genre_rng.random(3))
        return (unknown if drop < genre_dropout else genre), music, music_genre
    if drop < genre_dropout:
        return unknown, music, music_genre
    if cross < cross_genre:
        music, music_genre = other_music(examples, gids, weights, ex.genre_id, seq_len, pick,
                                         music)
    return genre, music, music_genre


def beat_paired_music(songs: Sequence[Song], ex: Example, start: int, seq_len: int,
                      pick: np.ndarray) -> np.ndarray:
    """``(seq_len, A)`` raw features: one of ``songs`` (by ``pick[0]``) played under the
    window of ``ex`` from frame ``start`` so that its beats fall on the window's kinematic
    beats (:func:`dancejax.beats.align`, anchored by ``pick[1:]``; nearest music frame)."""
    song = songs[min(int(pick[0] * len(songs)), len(songs) - 1)]
    mine = ex.beats if ex.beats is not None else np.zeros(0)
    mine = mine[(mine >= start) & (mine < start + seq_len)] - start
    n = len(song.features)
    offset, rate = beats.align(mine, song.beats, seq_len, n, pick[1:])
    idx = np.floor(offset + rate * np.arange(seq_len) + 0.5).astype(np.int64) % n
    return song.features[idx]


def other_music(examples: Sequence[Example], gids: np.ndarray, weights: np.ndarray,
                genre: int, seq_len: int, pick: np.ndarray, own: np.ndarray
                ) -> tuple[np.ndarray, int]:
    """``(audio (seq_len, A), its genre id)``: the music of a window of a clip of another
    genre than ``genre`` (the genre uniformly, the clip by ``weights`` within it, the start
    uniformly), chosen by the three uniform numbers ``pick``; ``own`` and ``genre`` back
    when no other genre has clips."""
    others = sorted(set(gids.tolist()) - {genre})
    if not others:
        return own, genre
    g = others[min(int(pick[0] * len(others)), len(others) - 1)]
    members = np.flatnonzero(gids == g)
    cdf = np.cumsum(weights[members]) / weights[members].sum()
    ex = examples[int(members[min(np.searchsorted(cdf, pick[1], side="right"),
                                  len(members) - 1)])]
    start = min(int(pick[2] * (max(ex.num_frames - seq_len, 0) + 1)),
                max(ex.num_frames - seq_len, 0))
    idx = np.minimum(start + np.arange(seq_len), ex.num_frames - 1)
    return ex.audio[idx], int(g)


def windows(example: Example, stats: Stats, seq_len: int) -> dict[str, np.ndarray]:
    """Every whole window of one clip, in order (for validation): shapes as :func:`batches`."""
    n = max(example.num_frames // seq_len, 1)
    idx = np.minimum(np.arange(n * seq_len), example.num_frames - 1).reshape(n, seq_len)
    return {
        "audio": normalize_audio(example.audio[idx], stats),
        "poses": example.quats[idx],
        "root": example.root[idx],
        "genre": np.full((n,), example.genre_id, np.int32),
        "music_genre": np.full((n,), example.genre_id, np.int32),
        "root_feat": normalize_root(_root_feat(example, idx.reshape(-1)).reshape(n, -1, 3),
                                    stats),
        "contacts": _contacts(example, idx.reshape(-1)).reshape(n, -1, 2),
    }


# ----------------------------------------------------------------------------------------
# Summary (python -m dancejax.data --summary)


def summary(root: str | os.PathLike, config: Config | None = None) -> list[dict]:
    """Per genre: clips, frames and minutes of motion (at the files' own rate, reference
    frames excluded) and songs and minutes of music. Reads every file fully, so a bad file
    is reported here too."""
    config = config or Config()
    corpus = discover(root)
    parts = split(corpus, config)
    rows = []
    for genre in corpus.genres:
        frames, seconds = 0, 0.0
        for c in corpus.motion[genre]:
            m = bvh.read(c)
            n = m.num_frames - (1 if has_reference_frame(m) else 0)
            frames += n
            seconds += n * m.frame_time
        music_s = 0.0
        for s in corpus.music[genre]:
            song_s = audio.duration(s)
            if song_s * config.fps < 1:
                raise DataError(f"{s}: audio is too short ({1000 * song_s:.1f} ms is less than "
                                f"one motion frame at {config.fps:g} fps)")
            music_s += song_s
        rows.append(dict(genre=genre, clips=len(corpus.motion[genre]), takes=len(
            {take_of(p) for p in corpus.motion[genre]}), motion_frames=frames,
            motion_fps=round(1.0 / m.frame_time, 3), motion_minutes=seconds / 60.0,
            model_frames=int(seconds * config.fps), songs=len(corpus.music[genre]),
            music_minutes=music_s / 60.0,
            val_clips=[_stem(p) for p in parts[genre]["val_clips"]],
            val_songs=[p.name for p in parts[genre]["val_songs"]]))
    return rows


def format_summary(rows: list[dict]) -> str:
    head = (f"{'genre':<10} {'clips':>5} {'takes':>5} {'frames':>8} {'fps':>6} {'motion min':>10}"
            f" {'songs':>5} {'music min':>9}")
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(f"{r['genre']:<10} {r['clips']:>5} {r['takes']:>5} {r['motion_frames']:>8}"
                     f" {r['motion_fps']:>6g} {r['motion_minutes']:>10.2f} {r['songs']:>5}"
                     f" {r['music_minutes']:>9.2f}")
    tot = lambda k: sum(r[k] for r in rows)  # noqa: E731
    lines.append("-" * len(head))
    lines.append(f"{'total':<10} {tot('clips'):>5} {tot('takes'):>5} {tot('motion_frames'):>8}"
                 f" {'':>6} {tot('motion_minutes'):>10.2f} {tot('songs'):>5}"
                 f" {tot('music_minutes'):>9.2f}")
    for r in rows:
        lines.append(f"validation {r['genre']}: clips {', '.join(r['val_clips']) or '-'}; "
                     f"songs {', '.join(r['val_songs']) or '-'}")
    return "\n".join(lines)


def command(args: argparse.Namespace) -> int:
    """``dancejax data`` with its parsed flags (:func:`add_arguments`)."""
    if not (args.summary or args.prepare or args.json):
        args.summary = True
    if args.summary or args.json:
        rows = summary(args.data)
        print(json.dumps(rows, indent=2) if args.json else format_summary(rows))
    if args.prepare:
        import warnings

        cache = Path(args.cache) if args.cache else default_cache_dir()
        # Here the cache is what was asked for: a cache that cannot be written is an error.
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("error", io.CacheWarning)
                ds = load_dataset(args.data, Config(), cache_dir=cache)
        except io.CacheWarning as w:
            raise DataError(f"{w.folder}: cannot write the {w.what}: {w.cause}") from None
        print(f"prepared {len(ds.train)} training and {len(ds.val)} validation "
              f"clips; features cached in {cache}")
    return 0


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The flags of ``dancejax data`` and ``python -m dancejax.data`` (run: :func:`command`)."""
    p.add_argument("--data", default="data", help="corpus folder (default: data)")
    p.add_argument("--summary", action="store_true",
                   help="print clips, frames and minutes of motion and music per genre")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--prepare", action="store_true",
                   help="compute and cache the music features of every song")
    p.add_argument("--cache", default=None, help="feature cache folder")
    p.add_argument("--debug", action="store_true", help="show tracebacks")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m dancejax.data",
                                description="Inspect or prepare a dance corpus.")
    add_arguments(p)
    # Like every entry point: bad input is one line and exit code 2 (dancejax.errors.run).
    return errors.run(command, p.parse_args(argv))


if __name__ == "__main__":
    from dancejax import entry

    sys.exit(entry.program(main))
