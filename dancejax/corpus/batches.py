"""Training windows: a seeded iterator of batches, and a clip's windows for validation."""

from __future__ import annotations

import math
from typing import Iterator, Sequence

import numpy as np

from dancejax.motion import beats, quat
from dancejax.nn.stats import Stats, normalize_audio, normalize_root
from dancejax.corpus.dataset import Example, Song
from dancejax.corpus.files import DataError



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
    song's beats on the window's kinematic beats (:func:`dancejax.motion.beats.align`).

    Yields dicts of NumPy arrays: audio (B, T, A) float32 normalised, poses (B, T, J, 4),
    root (B, T, 3), genre (B,) int32 (the genre input), music_genre (B,) int32 (the genre
    of the music in the window), root_feat (B, T, 3) the root's heading-frame velocity and
    height (:func:`dancejax.nn.stats.normalize_root`), contacts (B, T, 2) float32 the planted feet.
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
            "audio": normalize_audio(np.stack(rows["audio"]), stats.audio_mean, stats.audio_std),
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
    beats (:func:`dancejax.motion.beats.align`, anchored by ``pick[1:]``; nearest music frame)."""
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
        "audio": normalize_audio(example.audio[idx], stats.audio_mean, stats.audio_std),
        "poses": example.quats[idx],
        "root": example.root[idx],
        "genre": np.full((n,), example.genre_id, np.int32),
        "music_genre": np.full((n,), example.genre_id, np.int32),
        "root_feat": normalize_root(_root_feat(example, idx.reshape(-1)).reshape(n, -1, 3),
                                    stats),
        "contacts": _contacts(example, idx.reshape(-1)).reshape(n, -1, 2),
    }
