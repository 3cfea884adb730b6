"""Evaluate a model: ``python -m dancejax.evaluate --checkpoint CKPT --data data``.

The model dances to each validation song (whole songs the training run held out, per
genre; the split is recomputed from the checkpoint's config, so it is the training run's)
or to the songs given with ``--songs``; every figure is computed per genre against the real
motion of that genre, next to baselines and to what the real clips themselves score. One
aligned table is printed and the same figures are written as JSON.

What is measured, and on what:

* **Positions.** Every figure is computed on joint positions from forward kinematics with
  the root *pinned at the origin*: the model predicts joint rotations only (no root
  translation), so real clips are measured without their root translation too. The root's
  rotation (turning, spinning) is kept.
* **The dance** is what ``sample.py`` writes (:func:`dancejax.sample_lib.to_motion`: the
  low-pass filtered BVH), unless ``--raw``. Hip flips are always counted on the raw model
  output as well as on the dance (the filter smears a flip over a few frames, below the
  threshold, but it is still there).
* **Reference motion** of a genre: its training clips (every window). A real clip being
  measured never counts in its own reference: the "real clips" yardstick row measures each
  clip of the genre against the training clips of the genre without the clip's take.
* **Windows**: 4-s windows every 2 s for the classifier and the kinetic features; 1-s
  windows for freezing and novelty. FID_k of a long dance is the median over pieces as long
  as the genre's median training clip (so that it is estimated from as many windows as a
  real clip's: FID's small-sample bias then treats both alike).

See ``README.md``, "Evaluating", for the columns and the goals.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from dancejax import audio, cli, data, metrics, sample_lib, skeleton, train_lib

DEFAULT_CHECKPOINT = Path(__file__).resolve().parents[1] / "models" / "default"
LONG_FRAMES = 13000  # the thesis's long-sequence test: about 7 minutes at 30 fps
WINDOW_S = 4.0  # classifier and kinetic-feature windows
WINDOW_STRIDE_S = 2.0
SHORT_S = 1.0  # freezing and novelty windows
NOVELTY_FRAC = 0.3
FROZEN_FRAC = 0.1
SILENCE_FRAC = 0.1  # a 1-s window under this times the song's loud (90th pct) level is silent
FLIP_DEG = 90.0
TRAIN_NOVELTY_STRIDE = 1  # every training window, so that a replay lands on one exactly


class EvaluateError(ValueError):
    """The evaluation cannot run: a corpus that does not match the checkpoint, a bad song."""


# ----------------------------------------------------------------------------------------
# What is scored


@dataclasses.dataclass(frozen=True)
class Segment:
    """One stretch of dance with its music.

    quats (T, J, 4): the dance as measured; raw_root (T, 4): the root rotation before any
    filtering (for hip flips); music_beats: (K,) seconds from the segment's first frame;
    loudness: (T,) of its music per frame (:func:`loudness`), or None when not known.
    """

    quats: np.ndarray
    raw_root: np.ndarray
    music_beats: np.ndarray
    loudness: np.ndarray | None = None


def loudness(features: np.ndarray) -> np.ndarray:
    """``(T, A)`` raw audio features -> ``(T,)`` mean log1p magnitude per frame."""
    return np.log1p(np.asarray(features, np.float32)).mean(axis=1)


@dataclasses.dataclass
class GenreReference:
    """The real motion of one genre (its training clips) and what is derived from it.

    Per clip: pos (T, J, 3) root pinned, quats (T, J, 4), kin (n, 3J) kinetic features of
    its 4-s windows, and the sums and counts of its joint speeds and |jerk|s (so that a
    reference without one take is quick to form).
    """

    name: str
    index: int
    clips: list[str]
    takes: list[str]
    pos: list[np.ndarray]
    quats: list[np.ndarray]
    kin: list[np.ndarray]
    kin_stats: tuple[np.ndarray, np.ndarray]  # z-scoring by all the genre's windows
    speed_sums: np.ndarray  # (clips, 2): sum and count of joint speeds
    jerk_sums: np.ndarray  # (clips, 2)
    piece_frames: int  # median clip length: the FID_k piece of a long dance

    def has_other_than(self, take: str | None) -> bool:
        return any(t != take for t in self.takes)

    def kin_without(self, take: str | None) -> np.ndarray:
        """``(n, 3J)`` kinetic features of every window of clips not of ``take``
        (check :meth:`has_other_than` first)."""
        return np.concatenate([k for k, t in zip(self.kin, self.takes) if t != take])

    def speed_without(self, take: str | None) -> tuple[float, float]:
        """Mean joint speed and mean |jerk| of the clips not of ``take``."""
        keep = np.array([t != take for t in self.takes])
        s, j = self.speed_sums[keep].sum(0), self.jerk_sums[keep].sum(0)
        # NaN-safe: a clip of 3 frames or fewer has no jerk; its count is 0.
        return float(s[0] / max(s[1], 1.0)), float(j[0] / max(j[1], 1.0))


@dataclasses.dataclass
class References:
    """Everything the figures are measured against (see :func:`build_references`)."""

    fps: float
    skeleton: skeleton.Skeleton
    genres: list[GenreReference]
    classifier: metrics.Classifier
    classifier_windows: int
    loto: dict[str, float]  # per genre: leave-one-take-out accuracy on its real windows
    loto_all: float
    novelty_windows: np.ndarray  # (M, F, J, 3) canonical 1-s training windows, all genres
    novelty_ids: np.ndarray  # (M,) "genre/take" of each
    novelty_typical: float


def _frames(seconds: float, fps: float) -> int:
    return max(int(round(seconds * fps)), 1)


def pinned_positions(skel: skeleton.Skeleton, quats: np.ndarray) -> np.ndarray:
    """``(T, J, 4)`` -> ``(T, J, 3)`` joint positions with the root at the origin."""
    return metrics.positions(skel, np.zeros((len(quats), 3), np.float32), quats)


def _kin_windows(pos: np.ndarray, fps: float) -> np.ndarray:
    w = metrics.windows(pos, _frames(WINDOW_S, fps), _frames(WINDOW_STRIDE_S, fps))
    if len(w) == 0:  # shorter than one window: the whole clip is the one window
        w = pos[None]
    return np.stack([metrics.kinetic_features(x, fps) for x in w])


def _clf_windows(pos: np.ndarray, fps: float) -> np.ndarray:
    w = metrics.windows(pos, _frames(WINDOW_S, fps), _frames(WINDOW_STRIDE_S, fps))
    if len(w) == 0:
        w = pos[None]
    return np.stack([metrics.classifier_features(x, fps) for x in w])


def _novelty_windows(pos: np.ndarray, quats: np.ndarray, fps: float, stride: int) -> np.ndarray:
    size = _frames(SHORT_S, fps)
    return metrics.canonical_windows(metrics.windows(pos, size, stride),
                                     metrics.windows(quats[:, 0], size, stride))


def build_references(dataset: data.Dataset, fps: float,
                     log: Callable[[str], None] = lambda s: None) -> References:
    """Everything derived from the real training clips: per-genre references, the genre
    classifier (and its leave-one-take-out accuracy), the novelty windows."""
    skel = dataset.skeleton
    genres = []
    clf_x, clf_y, clf_ids = [], [], []
    nov_w, nov_ids, nov_query = [], [], []
    size = _frames(SHORT_S, fps)
    for gi, name in enumerate(dataset.genres):
        examples = [ex for ex in dataset.train if ex.genre_id == gi]
        if not examples:
            raise EvaluateError(f"genre {name!r} has no training clip to compare with")
        pos = [pinned_positions(skel, ex.quats) for ex in examples]
        takes = [data.take_of(Path(ex.clip)) for ex in examples]
        kin = [_kin_windows(p, fps) for p in pos]
        speeds = [metrics.joint_speed(p, fps) for p in pos]
        jerks = [metrics.jerk(p, fps) for p in pos]
        genres.append(GenreReference(
            name=name, index=gi, clips=[ex.clip for ex in examples], takes=takes, pos=pos,
            quats=[ex.quats for ex in examples], kin=kin,
            kin_stats=metrics.zscore_stats(np.concatenate(kin)),
            speed_sums=np.array([[v.sum(), len(v)] for v in speeds]),
            jerk_sums=np.array([[v.sum(), len(v)] for v in jerks]),
            piece_frames=int(np.median([len(p) for p in pos]))))
        for p, ex, take in zip(pos, examples, takes):
            f = _clf_windows(p, fps)
            clf_x.append(f)
            clf_y += [gi] * len(f)
            clf_ids += [f"{name}/{take}"] * len(f)
            w = _novelty_windows(p, ex.quats, fps, TRAIN_NOVELTY_STRIDE)
            start = sum(len(v) for v in nov_w)
            nov_query += list(start + np.arange(0, len(w), max(size // TRAIN_NOVELTY_STRIDE, 1)))
            nov_w.append(w)
            nov_ids += [f"{name}/{take}"] * len(w)
    x, y, ids = np.concatenate(clf_x), np.asarray(clf_y), np.asarray(clf_ids)
    num = len(dataset.genres)
    loto, loto_all = {}, float("nan")
    if len(np.unique(ids)) >= 2:
        preds = np.zeros(len(y), np.int64)
        for take in np.unique(ids):
            held = ids == take
            clf = metrics.fit_classifier(x[~held], y[~held], num)
            preds[held] = metrics.predict(clf, x[held])
        loto = {g.name: float(np.mean(preds[y == g.index] == g.index)) for g in genres}
        loto_all = float(np.mean(preds == y))
    classifier = metrics.fit_classifier(x, y, num)
    log(f"classifier: leave-one-take-out accuracy {loto_all:.3f} on {len(y)} real windows")
    windows = np.concatenate(nov_w)
    nov = np.asarray(nov_ids)
    # The typical distance between different real clips: one window per second of every
    # training clip against all training windows of other takes.
    typical = (metrics.typical_distance(windows, nov, nov_query) if len(np.unique(nov)) >= 2
               else float("nan"))
    log(f"novelty: {len(windows)} training windows, typical distance {typical:.3g}")
    return References(fps=fps, skeleton=skel, genres=genres, classifier=classifier,
                      classifier_windows=int(len(y)), loto=loto, loto_all=loto_all,
                      novelty_windows=windows, novelty_ids=nov, novelty_typical=typical)


# ----------------------------------------------------------------------------------------
# The figures of one dance


def _pieces(pos: np.ndarray, size: int) -> list[np.ndarray]:
    """Contiguous pieces of ``size`` frames (the whole if shorter than 1.5 pieces)."""
    n = len(pos) // size
    if n < 2 and len(pos) < 1.5 * size:
        return [pos]
    return [pos[i * size:(i + 1) * size] for i in range(n)]


def figures(segments: Sequence[Segment], genre: GenreReference, refs: References, *,
            long: Segment | None = None, take: str | None = None) -> dict[str, Any]:
    """Every figure of one dance (one or more segments, e.g. one per song) against the
    real motion of ``genre``; ``take`` excludes a real clip's own take from the reference;
    ``long``: a long generation for the frozen test (else the segments themselves)."""
    fps, skel = refs.fps, refs.skeleton
    pos = [pinned_positions(skel, s.quats) for s in segments]
    out: dict[str, Any] = {"frames": int(sum(len(p) for p in pos))}

    clf_feats = np.concatenate([_clf_windows(p, fps) for p in pos])
    pred = metrics.predict(refs.classifier, clf_feats)
    out["genre_accuracy"] = float(np.mean(pred == genre.index))
    out["windows"] = int(len(pred))

    stats = genre.kin_stats
    ref_kin = metrics.zscore(genre.kin_without(take), stats)
    kin_all = metrics.zscore(np.concatenate([_kin_windows(p, fps) for p in pos]), stats)
    pieces = [q for p in pos for q in _pieces(p, genre.piece_frames)]
    fids = [metrics.fid(metrics.zscore(_kin_windows(q, fps), stats), ref_kin) for q in pieces]
    out["fid_k"] = float(np.median(fids))
    out["fid_k_pieces"] = len(fids)
    out["div_k"] = metrics.diversity(kin_all)

    ref_speed, ref_jerk = genre.speed_without(take)
    speed = np.concatenate([metrics.joint_speed(p, fps) for p in pos]).mean()
    jerk = np.concatenate([metrics.jerk(p, fps) for p in pos if len(p) > 3] or [np.zeros(1)])
    out["speed_ratio"] = float(speed / ref_speed)
    out["jerk_ratio"] = float(jerk.mean() / ref_jerk)

    flips_raw = sum(metrics.hip_flips(s.raw_root, FLIP_DEG) for s in segments)
    flips = sum(metrics.hip_flips(s.quats[:, 0], FLIP_DEG) for s in segments)
    if long is not None:
        flips_raw += metrics.hip_flips(long.raw_root, FLIP_DEG)
        flips += metrics.hip_flips(long.quats[:, 0], FLIP_DEG)
    out["hip_flips"] = int(flips)
    out["hip_flips_raw"] = int(flips_raw)

    frozen_segs = [long] if long is not None else list(segments)
    frozen_pos = [pinned_positions(skel, long.quats)] if long is not None else pos
    size = _frames(SHORT_S, fps)
    masks = [metrics.frozen_mask(p, fps, ref_speed, FROZEN_FRAC, SHORT_S) for p in frozen_pos]
    out["frozen"] = int(sum(m.sum() for m in masks))
    # Of those, the ones while the music plays (a dancer may rest in a silent intro).
    if all(s.loudness is not None for s in frozen_segs):
        out["frozen_in_music"] = int(sum(
            np.sum(m & ~metrics.silent_windows(s.loudness, fps, SHORT_S, SILENCE_FRAC))
            for m, s in zip(masks, frozen_segs)))
    else:
        out["frozen_in_music"] = None
    out["frozen_windows"] = int(sum((len(p) - 1) // size for p in frozen_pos))
    out["frozen_frames"] = int(sum(len(p) for p in frozen_pos))

    if np.isfinite(refs.novelty_typical):
        gen = np.concatenate([_novelty_windows(p, s.quats, fps, size)
                              for p, s in zip(pos, segments)])
        res = metrics.novelty(gen, refs.novelty_windows, refs.novelty_ids, frac=NOVELTY_FRAC,
                              typical=refs.novelty_typical)
        out["novelty"] = res.score
        out["novelty_median_nn"] = float(np.median(res.nn_distance)) if len(gen) else None
    else:
        out["novelty"] = None

    beats_m = sum(len(s.music_beats) for s in segments)
    if beats_m:
        # The pooled mean over every music beat of every segment (the formula's mean).
        total = sum(metrics.beat_align_score(s.music_beats, metrics.motion_beats(p, fps),
                                             fps=fps) * len(s.music_beats)
                    for s, p in zip(segments, pos) if len(s.music_beats))
        out["beat_align"] = float(total / beats_m)
    else:
        out["beat_align"] = None
    out["music_beats"] = int(beats_m)
    return out


def yardstick(genre: GenreReference, extra: Sequence[tuple[str, str, np.ndarray]],
              refs: References) -> dict[str, Any]:
    """Each real clip of ``genre`` (training clips, plus ``extra`` (clip, take, quats) such
    as its validation clips) against the genre's training clips without its take."""
    fps = refs.fps
    rows = list(zip(genre.clips, genre.takes, genre.pos, genre.quats))
    rows += [(c, t, pinned_positions(refs.skeleton, q), q) for c, t, q in extra]
    per_clip = {}
    for clip, take, pos, quats in rows:
        if not genre.has_other_than(take):
            continue  # the genre's only training take: nothing to measure it against
        ref_kin = metrics.zscore(genre.kin_without(take), genre.kin_stats)
        f = metrics.fid(metrics.zscore(_kin_windows(pos, fps), genre.kin_stats), ref_kin)
        ref_speed, ref_jerk = genre.speed_without(take)
        per_clip[clip] = {
            "fid_k": f,
            "speed_ratio": float(metrics.joint_speed(pos, fps).mean() / ref_speed),
            "jerk_ratio": float(metrics.jerk(pos, fps).mean() / ref_jerk),
            "hip_flips": metrics.hip_flips(quats[:, 0], FLIP_DEG),
            "frozen": metrics.frozen_windows(pos, fps, ref_speed, FROZEN_FRAC, SHORT_S),
        }

    def spread(key):
        v = np.array([r[key] for r in per_clip.values()], np.float64)
        if not len(v):
            return {"median": float("nan"), "min": float("nan"), "max": float("nan")}
        return {"median": float(np.median(v)), "min": float(v.min()), "max": float(v.max())}

    div = metrics.diversity(metrics.zscore(np.concatenate(genre.kin), genre.kin_stats))
    return {
        "clips": len(per_clip),
        "genre_accuracy_loto": refs.loto.get(genre.name),
        "fid_k": spread("fid_k"), "speed_ratio": spread("speed_ratio"),
        "jerk_ratio": spread("jerk_ratio"), "div_k": div,
        "hip_flips": int(sum(r["hip_flips"] for r in per_clip.values())),
        "frozen": int(sum(r["frozen"] for r in per_clip.values())),
        "per_clip": per_clip,
    }


# ----------------------------------------------------------------------------------------
# Music


class _Songs:
    """Beat times and frame counts of songs, each computed once."""

    def __init__(self, fps: float):
        self.fps = fps
        self._beats: dict[Path, tuple[np.ndarray, int]] = {}

    def beats(self, path: Path) -> tuple[np.ndarray, int]:
        """``(beats (K,) seconds, T frames at fps)``."""
        path = Path(path)
        if path not in self._beats:
            y = audio.load(path)
            self._beats[path] = (audio.beat_times(y), audio.num_frames(len(y), fps=self.fps))
        return self._beats[path]

    def looped_beats(self, path: Path, offset: int, frames: int) -> np.ndarray:
        """Beats, in seconds from frame 0, of the song cut or looped to ``frames`` frames
        from frame ``offset`` (as :func:`dancejax.data` pairs a clip with a song)."""
        beats, song_frames = self.beats(path)
        period = song_frames / self.fps
        start, stop = offset / self.fps, frames / self.fps
        loops = np.arange(-1, math.ceil((start + stop) / period) + 1)
        t = (beats[None, :] + loops[:, None] * period - start).reshape(-1)
        return np.sort(t[(t >= 0) & (t < stop)])


# ----------------------------------------------------------------------------------------
# The whole evaluation


def _mean_pose(quats: Sequence[np.ndarray]) -> np.ndarray:
    """Per joint the average rotation of all frames ``(J, 4)``: the principal eigenvector
    of ``sum q q^T`` (sign-free, so ``q`` and ``-q`` count alike)."""
    q = np.concatenate(quats).astype(np.float64)  # (N, J, 4)
    m = np.einsum("nji,njk->jik", q, q)
    _, vecs = np.linalg.eigh(m)
    mean = vecs[..., -1]
    return np.where(mean[:, :1] < 0, -mean, mean).astype(np.float32)


def _genre_of_song(path: Path, given: str | None, genres: Sequence[str]) -> str:
    if given is not None:
        name = given
    else:
        name = path.parent.parent.name if path.parent.name == "music" else path.parent.name
    if name not in genres:
        source = "--song-genre" if given else "its folder"
        raise EvaluateError(f"{path}: genre {name!r} (from {source}) is not one of the "
                             f"model's genres: {', '.join(genres)}")
    return name


def _dance(loaded, quats: np.ndarray, raw: bool) -> np.ndarray:
    """The dance as measured: what sample.py writes (filtered BVH) unless ``raw``."""
    if raw:
        return quats
    _, q = skeleton.motion_to_pose(sample_lib.to_motion(loaded, quats))
    return q


def _generate(loaded, songs: dict[str, list[Path]], genres: Sequence[str], long_frames: int,
              raw: bool, cache: Path | None, songs_info: _Songs
              ) -> tuple[dict[str, list[Segment]], dict[str, Segment | None]]:
    """Per genre: a segment per song and one long generation (the first song looped)."""
    fps = loaded.config.fps
    feats, ids, keys = [], [], []
    for g, paths in songs.items():
        song_feats = [data.song_features(p, fps, cache) for p in paths]
        feats += song_feats
        ids += [genres.index(g)] * len(paths)
        keys += [(g, p, False) for p in paths]
        if paths and long_frames > 0:  # the first song, looped to long_frames
            first = song_feats[0]
            feats.append(first[np.arange(long_frames) % len(first)])
            ids.append(genres.index(g))
            keys.append((g, paths[0], True))
    out = sample_lib.generate_poses(loaded, feats, genre_ids=ids)
    segs: dict[str, list[Segment]] = {g: [] for g in songs}
    longs: dict[str, Segment | None] = {g: None for g in songs}
    louds = [loudness(f) for f in feats]
    del feats
    for (g, p, is_long), q, loud in zip(keys, out, louds):
        seg = Segment(quats=_dance(loaded, q, raw), raw_root=q[:, 0],
                      music_beats=np.zeros(0) if is_long else songs_info.beats(p)[0],
                      loudness=loud)
        if is_long:
            longs[g] = seg
        else:
            segs[g].append(seg)
    return segs, longs


def _check_match(loaded, dataset: data.Dataset, where: str) -> None:
    if tuple(loaded.genres) != tuple(dataset.genres):
        raise EvaluateError(f"{where}: the model's genres ({', '.join(loaded.genres)}) are not "
                            f"the corpus's ({', '.join(dataset.genres)})")
    if loaded.skeleton.names != dataset.skeleton.names:
        raise EvaluateError(f"{where}: the model's skeleton is not the corpus's")


def evaluate(checkpoint_path: str | os.PathLike, data_root: str | os.PathLike = "data", *,
             songs: Sequence[str | os.PathLike] | None = None, song_genre: str | None = None,
             baseline_checkpoint: str | os.PathLike | None = None,
             long_frames: int = LONG_FRAMES, raw: bool = False,
             cache_dir: str | os.PathLike | None = None, progress: bool = False,
             log: Callable[[str], None] = lambda s: None) -> dict[str, Any]:
    """Run the whole evaluation; returns the results (the JSON that is written).

    ``results["genres"][genre]["rows"]`` maps each dance (``model``, ``replica``,
    ``mean pose``, ``real clip``, ``other genre``) to :func:`figures`;
    ``results["genres"][genre]["real clips"]`` is :func:`yardstick`.
    """
    if long_frames < 0:
        raise EvaluateError(f"--long-frames must not be negative, got {long_frames}")
    cache = Path(cache_dir) if cache_dir else data.default_cache_dir()
    loaded = sample_lib.load_model(checkpoint_path)
    replica = sample_lib.load_model(baseline_checkpoint) if baseline_checkpoint else None
    config = loaded.config
    fps = float(config.fps)
    given = [Path(s) for s in songs or []]
    for p in given:
        audio.duration(p)  # every song opens, before the long work
    log(f"loading the corpus {data_root} (split of seed {config.seed})")
    dataset = data.load_dataset(data_root, config, cache_dir=cache, progress=progress)
    _check_match(loaded, dataset, str(checkpoint_path))
    notes = []
    digest = loaded.info.get("data_digest")
    if digest and digest != train_lib.data_digest(data_root):
        notes.append(f"{data_root} is not the corpus this model was trained on (data digest "
                     f"differs): its validation split may not be held out")
    if replica is not None:
        _check_match(replica, dataset, str(baseline_checkpoint))
        if replica.config.seed != config.seed or (
                replica.config.val_songs_per_genre, replica.config.val_clips_per_genre) != (
                config.val_songs_per_genre, config.val_clips_per_genre):
            notes.append("the replica was trained with another split: the validation songs "
                         "may have been among its training songs")
    for n in notes:
        log(f"note: {n}")

    genres = list(dataset.genres)
    if given:
        by_genre: dict[str, list[Path]] = {g: [] for g in genres}
        for p in given:
            by_genre[_genre_of_song(p, song_genre, genres)].append(p)
        train_names = {s.name for v in dataset.train_songs.values() for s in v}
        for p in given:
            if p.name in train_names:
                notes.append(f"{p.name} is one of the training songs")
        by_genre = {g: v for g, v in by_genre.items() if v}
    else:
        by_genre = {g: list(dataset.val_songs[g]) for g in genres if dataset.val_songs[g]}
        if not by_genre:
            raise EvaluateError(f"{data_root}: no validation song in any genre (every genre "
                                f"needs two songs or more)")

    refs = build_references(dataset, fps, log)
    songs_info = _Songs(fps)
    log("generating: " + ", ".join(f"{g}: {', '.join(p.name for p in v)}"
                                   for g, v in by_genre.items())
        + (f" (+ {long_frames} frames per genre)" if long_frames else ""))
    gen, gen_long = _generate(loaded, by_genre, genres, long_frames, raw, cache, songs_info)
    if replica is not None:
        log("generating with the replica")
        rep, rep_long = _generate(replica, by_genre, genres, long_frames, raw, cache,
                                  songs_info)

    song_paths = {s.name: s for v in list(dataset.val_songs.values())
                  + list(dataset.train_songs.values()) for s in v}
    val_by_genre = {g: [ex for ex in dataset.val if ex.genre == g] for g in genres}

    def real_segment(ex: data.Example) -> Segment:
        beats = songs_info.looped_beats(song_paths[ex.song], ex.offset, ex.num_frames)
        return Segment(quats=ex.quats, raw_root=ex.quats[:, 0], music_beats=beats)

    results: dict[str, Any] = {
        "checkpoint": str(checkpoint_path), "data": str(data_root),
        "baseline_checkpoint": str(baseline_checkpoint) if baseline_checkpoint else None,
        "epoch": loaded.info.get("epoch"), "fps": fps, "long_frames": long_frames,
        "measured": "raw model output" if raw else "the filtered BVH that sample.py writes",
        "classifier": {"kind": "multinomial logistic regression on z-scored "
                               "classifier_features of 4-s windows",
                       "windows": refs.classifier_windows,
                       "leave_one_take_out_accuracy": refs.loto_all,
                       "per_genre": refs.loto},
        "novelty": {"typical_distance": refs.novelty_typical,
                    "threshold": NOVELTY_FRAC * refs.novelty_typical,
                    "training_windows": int(len(refs.novelty_windows))},
        "notes": notes, "genres": {},
    }
    for g, paths in by_genre.items():
        ref = refs.genres[genres.index(g)]
        log(f"scoring {g}")
        rows: dict[str, Any] = {}
        rows["model"] = figures(gen[g], ref, refs, long=gen_long[g])
        rows["replica"] = (figures(rep[g], ref, refs, long=rep_long[g]) if replica is not None
                           else "not given")
        mean = _mean_pose(ref.quats)
        const = [Segment(quats=np.repeat(mean[None], len(s.quats), 0),
                         raw_root=np.repeat(mean[None, 0], len(s.quats), 0),
                         music_beats=s.music_beats, loudness=s.loudness) for s in gen[g]]
        const_long = None
        if long_frames:
            q = np.repeat(mean[None], long_frames, 0)
            const_long = Segment(quats=q, raw_root=q[:, 0], music_beats=np.zeros(0),
                                 loudness=gen_long[g].loudness if gen_long[g] else None)
        rows["mean pose"] = figures(const, ref, refs, long=const_long)
        same = val_by_genre.get(g) or []
        if same:
            rows["real clip"] = dict(figures([real_segment(same[0])], ref, refs),
                                     clip=same[0].clip)
        else:
            rows["real clip"] = "no validation clip"
        others = [ex for h in genres[genres.index(g) + 1:] + genres[:genres.index(g)]
                  for ex in val_by_genre[h]]
        if others:
            rows["other genre"] = dict(figures([real_segment(others[0])], ref, refs),
                                       clip=others[0].clip, genre=others[0].genre)
        else:
            rows["other genre"] = "no validation clip of another genre"
        extra = [(ex.clip, data.take_of(Path(ex.clip)), ex.quats) for ex in same]
        results["genres"][g] = {"songs": [p.name for p in paths], "rows": rows,
                                "real clips": yardstick(ref, extra, refs)}
    return results


# ----------------------------------------------------------------------------------------
# The table

COLUMNS = ("genre", "dance", "acc", "FID_k", "Div_k", "speed", "jerk", "flips", "frozen",
           "novelty", "BA")


def _num(x: Any, fmt: str = ".2f") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return format(x, fmt)


def _spread(s: dict, fmt: str) -> str:
    if not all(isinstance(s[k], float) and math.isfinite(s[k]) for k in ("median", "min", "max")):
        return "-"
    return f"{format(s['median'], fmt)} ({format(s['min'], fmt)}-{format(s['max'], fmt)})"


def _frozen_cell(row: dict) -> str:
    """``frozen/windows``, then ``(n in music)`` where some frozen windows are silent."""
    cell = f"{row['frozen']}/{row['frozen_windows']}"
    in_music = row.get("frozen_in_music")
    if in_music is not None and in_music != row["frozen"]:
        cell += f" ({in_music} in music)"
    return cell


def table_rows(results: dict[str, Any]) -> list[list[str]]:
    """The table as rows of cells (the header first)."""
    out = [list(COLUMNS)]
    epoch = results.get("epoch")
    for g, res in results["genres"].items():
        for key, row in res["rows"].items():
            label = {"model": "model" + (f" (epoch {epoch})" if epoch is not None else ""),
                     "replica": "replica (plain MSE)", "mean pose": "mean pose"}.get(key, key)
            if isinstance(row, str):
                out.append([g, label, row] + [""] * (len(COLUMNS) - 3))
                continue
            if key == "real clip":
                label = f"real clip {row['clip']}"
            elif key == "other genre":
                label = f"real {row['genre']} clip {row['clip']}"
            flips = str(row["hip_flips"])
            if row["hip_flips_raw"] != row["hip_flips"]:
                flips += f" (raw {row['hip_flips_raw']})"
            out.append([g, label, _num(row["genre_accuracy"]), _num(row["fid_k"], ".1f"),
                        _num(row["div_k"]), _num(row["speed_ratio"]), _num(row["jerk_ratio"]),
                        flips, _frozen_cell(row),
                        _num(row["novelty"]), _num(row["beat_align"])])
        y = res["real clips"]
        out.append([g, f"real clips ({y['clips']}): median (range)",
                    _num(y["genre_accuracy_loto"]) + " loto", _spread(y["fid_k"], ".1f"),
                    _num(y["div_k"]), _spread(y["speed_ratio"], ".2f"),
                    _spread(y["jerk_ratio"], ".2f"), str(y["hip_flips"]), str(y["frozen"]),
                    "", ""])
    return out


def format_table(results: dict[str, Any]) -> str:
    """One aligned plain-text table (first two columns left-aligned, the rest right)."""
    rows = table_rows(results)
    widths = [max(len(r[i]) for r in rows) for i in range(len(COLUMNS))]
    lines = []
    for n, r in enumerate(rows):
        cells = [c.ljust(w) if i < 2 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths))]
        lines.append("  ".join(cells).rstrip())
        if n == 0:
            lines.append("-" * len(lines[0]))
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------
# Command line


def json_ready(x: Any) -> Any:
    """``x`` with NumPy scalars as Python numbers and NaN/inf as None (strict JSON)."""
    if isinstance(x, dict):
        return {str(k): json_ready(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_ready(v) for v in x]
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def evaluate_command(args: argparse.Namespace) -> int:
    out = Path(args.out)
    if out.is_dir():
        raise cli.UsageError(f"--out {out}: is a folder, not a file")
    if out.exists() and not args.overwrite:
        raise cli.UsageError(f"--out {out}: exists; pass --overwrite to replace it")
    if args.song_genre and not args.songs:
        raise cli.UsageError("--song-genre needs --songs")
    log = (lambda s: None) if args.quiet else (lambda s: print(s, file=sys.stderr))
    try:
        results = evaluate(args.checkpoint, args.data, songs=args.songs,
                           song_genre=args.song_genre,
                           baseline_checkpoint=args.baseline_checkpoint,
                           long_frames=args.long_frames, raw=args.raw, cache_dir=args.cache,
                           progress=not args.quiet, log=log)
    except (EvaluateError, sample_lib.SampleError) as e:
        if args.debug:
            raise
        raise cli.UsageError(str(e)) from None
    print(format_table(results))
    for n in results["notes"]:
        print(f"note: {n}")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(json.dumps(json_ready(results), indent=1, allow_nan=False) + "\n")
    os.replace(tmp, out)
    print(f"wrote {out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m dancejax.evaluate",
        description="Score a model's dances on the validation songs against real motion.")
    p.add_argument("--checkpoint", default=str(DEFAULT_CHECKPOINT),
                   help="exported model, step folder, checkpoints folder or training workdir "
                        "(default: models/default)")
    p.add_argument("--data", default="data", help="the corpus the model was trained on")
    p.add_argument("--songs", nargs="+", metavar="PATH",
                   help="evaluate on these songs instead of the validation songs; genre from "
                        "the folder (<genre>/music/x.ogg) or --song-genre")
    p.add_argument("--song-genre", help="the genre of every --songs song")
    p.add_argument("--baseline-checkpoint", metavar="CKPT",
                   help="the thesis replica (plain MSE) for the baseline row")
    p.add_argument("--out", default="results.json", help="JSON file (default %(default)s)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    p.add_argument("--long-frames", type=int, default=LONG_FRAMES,
                   help="length of the frozen test's generation (default %(default)s; 0: off)")
    p.add_argument("--raw", action="store_true",
                   help="measure the raw model output, not the filtered BVH")
    p.add_argument("--cache", help="feature cache folder (default ~/.cache/dancejax)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument("--debug", action="store_true", help="show tracebacks")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return cli.run(evaluate_command, args)


if __name__ == "__main__":
    sys.exit(main())
