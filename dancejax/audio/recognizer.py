"""Hear the genre of a song: a small music-genre recognizer, trained on a corpus's music.

``sample.py`` without ``--genre`` asks it which genre to dance. It is separate from the
dance model on purpose: the dance model's audio features (STFT magnitudes, one chunk per
frame) are made for timing, and the corpus pairs motion with music only by genre, so the
dance model learns the training songs rather than "Indian music". The recognizer looks at
what tells genres apart over seconds instead:

* per 10-s window (5 s apart; a shorter song is one window), from librosa at 16 kHz: the
  mean and spread of 20 MFCCs (timbre: instruments, voice) and of 7 spectral-contrast
  bands; how peaked the mean chroma is (a drone holds one tone; the chroma bins
  themselves say which key, which is no genre: with them the accuracy below fell from
  0.90 to 0.89 for Indian songs); the onset strength's mean and spread; the tempogram
  averaged over the window and pooled into 8 tempo bands (40-300 BPM: how fast and how
  regular the pulse is): 65 values;
* a multinomial logistic regression on them (:mod:`dancejax.core.classify`, classes weighted
  by their number of windows, L2 0.1);
* music augmentation, because a corpus has few songs (22 here): each training song is
  also heard ``augment`` more times, pitch-shifted (±2 semitones), time-stretched
  (0.9-1.1), louder or softer (±6 dB) and with noise (20-35 dB SNR), each drawn from a
  generator seeded by the song's bytes, so the result does not depend on file order.

It is saved inside the model's checkpoint meta as JSON (:meth:`Recognizer.to_dict`): no
pickle. Window features are cached like the dance features (content-hashed ``.npz``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from dancejax.core import classify, io
from dancejax.audio import decode, numba_cache

__all__ = ["FEATURE_DIM", "Heard", "Recognizer", "augmented", "fit", "frame_features",
           "leave_one_song_out", "song_windows", "window_features"]

WINDOW_S = 10.0
HOP_S = 5.0
HOP = 512  # samples between analysis frames at 16 kHz (32 ms)
TEMPO_BANDS = (40, 60, 80, 100, 120, 150, 180, 220, 300)  # BPM edges of the 8 tempo bands
FEATURE_DIM = 20 * 2 + 7 * 2 + 1 + 2 + 8
FEATURE_VERSION = 2  # bump when the features change: old cache entries are not reused
L2 = 0.1
CONFIDENT = 0.6  # below this probability a song is not placed (sample.py warns)
WHOLE_S = 420.0  # a song up to this long (every corpus song) is analysed whole
SEGMENT_S = 60.0  # a longer one this many seconds of windows at a time (~150 MB a piece)
MARGIN_S = 20.0  # of music either side of a piece (more than the tempogram's 8-s reach)


# ----------------------------------------------------------------------------------------
# Features


def frame_features(y: np.ndarray, sr: int) -> dict[str, np.ndarray]:
    """The analysis-frame series of a whole song: each ``(rows, F)``.

    One STFT (librosa's defaults: 2048-sample Hann frames, centred, zero-padded) feeds
    every feature, exactly as each would compute it from ``y`` itself."""
    librosa = numba_cache.librosa()

    y = np.asarray(y, np.float32)
    mag = np.abs(librosa.stft(y, n_fft=2048, hop_length=HOP))
    power = mag ** 2
    log_mel = librosa.power_to_db(librosa.feature.melspectrogram(S=power, sr=sr))
    mfcc = librosa.feature.mfcc(S=log_mel, sr=sr, n_mfcc=20)
    chroma = librosa.feature.chroma_stft(S=power, sr=sr, hop_length=HOP)
    del power
    contrast = librosa.feature.spectral_contrast(S=mag, sr=sr, hop_length=HOP)
    del mag
    onset = librosa.onset.onset_strength(S=log_mel, sr=sr, hop_length=HOP)[None]
    tgram = librosa.feature.tempogram(onset_envelope=onset[0], sr=sr, hop_length=HOP,
                                      win_length=256)
    bpm = librosa.tempo_frequencies(tgram.shape[0], hop_length=HOP, sr=sr)
    bands = np.stack([tgram[(bpm >= lo) & (bpm < hi)].mean(axis=0)
                      for lo, hi in zip(TEMPO_BANDS[:-1], TEMPO_BANDS[1:])])
    n = min(x.shape[1] for x in (mfcc, chroma, contrast, onset, bands))
    return {"mfcc": mfcc[:, :n], "chroma": chroma[:, :n], "contrast": contrast[:, :n],
            "onset": onset[:, :n], "tempo": bands[:, :n]}


def window_features(y: np.ndarray, sr: int = decode.SAMPLE_RATE, *,
                    whole_s: float = WHOLE_S, segment_s: float = SEGMENT_S) -> np.ndarray:
    """Mono audio ``(N,)`` at ``sr`` -> ``(n, FEATURE_DIM)`` float64, one row per 10-s
    window, 5 s apart (the whole song is one window when it is shorter than 10 s).

    A song longer than ``whole_s`` is heard ``segment_s`` of windows at a time, each
    piece analysed with ``MARGIN_S`` of music either side, so the memory held is that of
    a minute and a half whatever the length (librosa's chroma needs ~1 MB per second it
    analyses). The windows are the whole song's (same count, same starts) and the frame
    analysis is local (the STFT, the tempogram's 8-s reach, inside the margins); what
    librosa scales over its whole input (the 80-dB floor of the decibel scales, the
    chroma's tuning estimate) is scaled over the piece, as it was over each 2-7 minute
    song the recognizer was fitted on.
    """
    size = max(int(round(WINDOW_S * sr / HOP)), 1)
    hop = max(int(round(HOP_S * sr / HOP)), 1)
    if len(y) <= max(whole_s, segment_s + 2 * MARGIN_S) * sr:
        f = frame_features(y, sr)
        frames = f["mfcc"].shape[1]
        return _window_rows(f, range(0, max(frames - size, 0) + 1, hop), 0, size)
    frames = 1 + len(y) // HOP  # librosa's centred frames, as the whole song would have
    starts = list(range(0, max(frames - size, 0) + 1, hop))
    per = max(int(segment_s * sr / HOP) // hop, 1) * hop  # frames of window starts a piece
    margin = int(math.ceil(MARGIN_S * sr / HOP))
    rows = []
    for k in range(0, frames, per):
        group = [s for s in starts if k <= s < k + per]
        if not group:
            continue
        lo = max(group[0] - margin, 0)
        hi = min(group[-1] + size + margin, frames)
        f = frame_features(y[lo * HOP:min(hi * HOP, len(y))], sr)
        rows.append(_window_rows(f, [s - lo for s in group], 0, size))
    return np.concatenate(rows, axis=0)


def _window_rows(f: dict[str, np.ndarray], starts, offset: int, size: int) -> np.ndarray:
    """The rows of the windows that start at frames ``starts`` (+ ``offset``) of ``f``."""
    rows = []
    for s in starts:
        w = {k: v[:, offset + s:offset + s + size] for k, v in f.items()}
        chroma = w["chroma"].mean(axis=1)
        peak = chroma.max() / max(chroma.mean(), 1e-8)
        rows.append(np.concatenate([
            w["mfcc"].mean(1), w["mfcc"].std(1),
            w["contrast"].mean(1), w["contrast"].std(1), [np.log(peak)],
            [np.log1p(w["onset"].mean()), np.log1p(w["onset"].std())],
            w["tempo"].mean(1)]))
    return np.asarray(rows, np.float64)


def augmented(y: np.ndarray, sr: int, rng: np.random.Generator) -> np.ndarray:
    """One augmented copy: pitch shift, time stretch, gain and noise, drawn from ``rng``."""
    librosa = numba_cache.librosa()

    steps, rate = rng.uniform(-2.0, 2.0), rng.uniform(0.9, 1.1)
    gain, snr_db = 10.0 ** (rng.uniform(-6.0, 6.0) / 20.0), rng.uniform(20.0, 35.0)
    out = librosa.effects.time_stretch(librosa.effects.pitch_shift(y, sr=sr, n_steps=steps),
                                       rate=rate) * gain
    power = float(np.mean(out ** 2)) if out.size else 0.0
    noise = rng.standard_normal(out.shape) * np.sqrt(power / 10.0 ** (snr_db / 10.0))
    return np.clip(out + noise, -1.0, 1.0).astype(np.float32)


def song_windows(path: str | os.PathLike, copies: int = 0, *,
                 cache_dir: str | os.PathLike | None = None) -> list[np.ndarray]:
    """The window features of a song as heard ``1 + copies`` times: the song itself, then
    ``copies`` augmented versions (each ``(n_k, FEATURE_DIM)``). Cached by content."""
    path = Path(path)
    digest = io.file_digest(path)
    heard = {}

    def compute(k: int):
        def windows():
            if "y" not in heard:
                heard["y"] = decode.load(path)
            y = heard["y"] if k == 0 else augmented(
                heard["y"], decode.SAMPLE_RATE, np.random.default_rng([int(digest[:12], 16), k]))
            return window_features(y)
        return windows

    out = []
    for k in range(copies + 1):
        entry = None
        if cache_dir is not None:
            key = hashlib.sha256(f"{digest}:{k}:{FEATURE_VERSION}:{decode.SAMPLE_RATE}".encode())
            entry = Path(cache_dir) / f"genre-{key.hexdigest()[:24]}.npz"
        out.append(io.cached_array(entry, compute(k), name="windows",
                                   what="feature cache"))
    return out


# ----------------------------------------------------------------------------------------
# The recognizer


class Heard(NamedTuple):
    """What a song sounds like: the likeliest genre, its probability, all of them."""

    genre: str
    probability: float
    probabilities: dict[str, float]

    @property
    def confident(self) -> bool:
        return self.probability >= CONFIDENT


@dataclasses.dataclass(frozen=True, eq=False)
class Recognizer:
    """A fitted music-genre recognizer: ``genres`` (class order) and its classifier;
    ``info``: JSON about how it was made (songs, windows, augmentation, accuracy)."""

    genres: tuple[str, ...]
    classifier: classify.Classifier
    info: dict[str, Any] = dataclasses.field(default_factory=dict)

    def window_probabilities(self, y: np.ndarray) -> np.ndarray:
        """Mono 16-kHz audio ``(N,)`` -> ``(n, G)`` genre probabilities per 10-s window."""
        return classify.predict_proba(self.classifier, window_features(y))

    def hear(self, path: str | os.PathLike) -> Heard:
        """The genre of the song at ``path``: its windows' probabilities averaged."""
        p = self.window_probabilities(decode.load(path)).mean(axis=0)
        best = int(np.argmax(p))
        return Heard(self.genres[best], float(p[best]),
                     {g: float(x) for g, x in zip(self.genres, p)})

    def to_dict(self) -> dict[str, Any]:
        return {"genres": list(self.genres), "feature_version": FEATURE_VERSION,
                "classifier": self.classifier.to_dict(), "info": dict(self.info)}

    @classmethod
    def from_dict(cls, raw: Any) -> "Recognizer":
        """Inverse of :meth:`to_dict`; ValueError naming what is wrong."""
        keys = ("genres", "feature_version", "classifier", "info")
        if not isinstance(raw, Mapping) or sorted(raw) != sorted(keys):
            raise ValueError(f"a recognizer needs exactly the keys {', '.join(keys)}")
        if raw["feature_version"] != FEATURE_VERSION:
            raise ValueError(f"recognizer features of version {raw['feature_version']!r}; "
                             f"this dancejax makes version {FEATURE_VERSION}")
        genres = raw["genres"]
        if not isinstance(genres, list) or not all(isinstance(g, str) for g in genres):
            raise ValueError("a recognizer's genres must be a list of names")
        clf = classify.Classifier.from_dict(raw["classifier"])
        if clf.weights.shape != (FEATURE_DIM, len(genres)):
            raise ValueError(f"a recognizer's weights must be ({FEATURE_DIM}, {len(genres)}), "
                             f"got {clf.weights.shape}")
        if not isinstance(raw["info"], Mapping):
            raise ValueError("a recognizer's info must be a JSON object")
        return cls(tuple(genres), clf, dict(raw["info"]))


def _rows(songs: Mapping[str, Sequence[Path]], genres: Sequence[str], copies: int,
          cache_dir) -> tuple[list[list[np.ndarray]], list[int]]:
    """Per song (genre order, then file order) its heard copies' windows; its genre id."""
    feats, labels = [], []
    for gi, g in enumerate(genres):
        for path in songs.get(g, ()):
            feats.append(song_windows(path, copies, cache_dir=cache_dir))
            labels.append(gi)
    return feats, labels


def _fit_rows(feats: list[list[np.ndarray]], labels: list[int], num: int,
              ) -> classify.Classifier:
    x = np.concatenate([w for copies in feats for w in copies])
    y = np.concatenate([np.full(len(w), lab) for copies, lab in zip(feats, labels)
                        for w in copies])
    return classify.fit_classifier(x, y, num, l2=L2, steps=1000)


def fit(songs: Mapping[str, Sequence[str | os.PathLike]], genres: Sequence[str], *,
        augment: int = 3, cache_dir: str | os.PathLike | None = None,
        info: Mapping[str, Any] | None = None) -> Recognizer:
    """A recognizer of ``genres`` fitted on ``songs`` (genre -> song files), each song
    heard itself and ``augment`` augmented times."""
    songs = {g: [Path(p) for p in v] for g, v in songs.items()}
    feats, labels = _rows(songs, genres, augment, cache_dir)
    if len(set(labels)) < 1:
        raise ValueError("the recognizer needs songs")
    clf = _fit_rows(feats, labels, len(genres))
    return Recognizer(tuple(genres), clf, {
        "songs": len(labels), "windows": int(sum(len(c[0]) for c in feats)),
        "augment": augment, **(info or {})})


def leave_one_song_out(songs: Mapping[str, Sequence[str | os.PathLike]],
                       genres: Sequence[str], *, augment: int = 3,
                       cache_dir: str | os.PathLike | None = None) -> dict[str, Any]:
    """Per genre, the share of its songs' 10-s windows that a recognizer fitted on every
    other song (with their augmented copies) gives the right genre; the song itself is
    heard as it is. ``{"per_genre": {genre: share}, "windows": {genre: n}, "songs": n}``."""
    songs = {g: [Path(p) for p in v] for g, v in songs.items()}
    feats, labels = _rows(songs, genres, augment, cache_dir)
    right = np.zeros(len(genres))
    total = np.zeros(len(genres))
    for i, (copies, lab) in enumerate(zip(feats, labels)):
        rest = [f for j, f in enumerate(feats) if j != i]
        rest_labels = [lb for j, lb in enumerate(labels) if j != i]
        clf = _fit_rows(rest, rest_labels, len(genres))
        pred = classify.predict(clf, copies[0])
        right[lab] += int(np.sum(pred == lab))
        total[lab] += len(pred)
    return {"per_genre": {g: float(right[i] / total[i]) if total[i] else None
                          for i, g in enumerate(genres)},
            "windows": {g: int(total[i]) for i, g in enumerate(genres)},
            "songs": len(labels)}
