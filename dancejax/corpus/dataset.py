"""The dataset: a corpus split, paired and loaded at the model's frame rate.

Motion capture has no recorded music (CMU captured none), so, as in the thesis, each clip is
paired with a song of its own genre: the song's features are cut, or looped, to the clip's
length, starting at a seeded offset. The pairing is deterministic given the seed and is
written down (:func:`pairing_table`, saved by training as ``workdir/pairing.json``).

Splits are by whole takes and whole songs, never by window: per genre,
``val_clips_per_genre`` takes (:func:`dancejax.corpus.files.take_of`) and
``val_songs_per_genre`` songs are held out (seeded), and validation clips are paired only
with validation songs.

The normalisation statistics (:class:`dancejax.nn.stats.Stats`, :func:`compute_stats`)
come from the training split only.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Sequence

import numpy as np

from dancejax.core.config import Config
from dancejax.motion import skeleton
from dancejax.nn.stats import Stats
from dancejax.corpus.clips import clip_labels, load_motion, song_beats, song_features
from dancejax.corpus.files import Corpus, DataError, clip_name, discover, take_of



@dataclasses.dataclass(frozen=True)
class Example:
    """One motion clip paired with music of its genre, at the model's fps.

    audio is the raw feature (F, A) float16 (normalise with
    :func:`dancejax.nn.stats.normalize_audio`); root (F, 3) and quats (F, J, 4) are
    float32; root_feat and contacts are what a model that travels learns
    (:func:`dancejax.corpus.clips.floor_labels`).
    """

    clip: str
    genre: str
    genre_id: int
    song: str
    offset: int  # first song frame used; the song is looped when the clip is longer
    root: np.ndarray
    quats: np.ndarray
    audio: np.ndarray
    root_feat: np.ndarray | None = None  # (F, 3) ground.root_features: heading-frame v, height
    contacts: np.ndarray | None = None  # (F, 2) float32 1 = left/right foot planted
    beats: np.ndarray | None = None  # (K,) its kinematic beats, frames (beats.motion_beats)

    @property
    def num_frames(self) -> int:
        return int(self.quats.shape[0])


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
            out.append(Example(clip=clip_name(c), genre=genre, genre_id=gid, song=song.name,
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


def compute_stats(train: Sequence[Example], num_genres: int) -> Stats:
    """The statistics of the training examples only (:class:`dancejax.nn.stats.Stats`)."""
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
