"""The figures of one dance against its genre's real motion, and the real clips' own
figures (the yardstick); music beats of the songs (see :mod:`dancejax.evaluate`)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from dancejax.core import classify
from dancejax.motion import beats as beats_lib
from dancejax.audio import decode, rhythm, stft
import dancejax.evaluate.metrics as metrics



# The references (``GenreReference``, ``References`` of dancejax.evaluate.references) come in
# as arguments and cut every window themselves, so both sides are measured alike.

NOVELTY_FRAC = 0.3  # nearer than this times the typical real distance: a copy
FROZEN_FRAC = 0.1  # a window slower than this times the real mean speed: frozen
SILENCE_FRAC = 0.1  # a 1-s window under this times the song's loud (90th pct) level is silent
FLIP_DEG = 90.0  # a root turn above this between frames: a hip flip


@dataclasses.dataclass(frozen=True)
class Segment:
    """One stretch of dance with its music.

    quats (T, J, 4): the dance as measured; raw_root (T, 4): the root rotation before any
    filtering (for hip flips); music_beats: (K,) seconds from the segment's first frame;
    loudness: (T,) of its music per frame (:func:`loudness`), or None when not known;
    root: (T, 3) where the root goes (a dance on the spot stands at one place), for the
    floor figures; floor: the height of its floor (real clips: their own, as subjects
    stand on floors of different heights), None for the genre's.
    """

    quats: np.ndarray
    raw_root: np.ndarray
    music_beats: np.ndarray
    loudness: np.ndarray | None = None
    root: np.ndarray | None = None  # (T, 3) the root's world path; None: not measured
    floor: float | None = None  # its own floor (a real clip); None: the genre's


def loudness(features: np.ndarray) -> np.ndarray:
    """``(T, A)`` raw audio features -> ``(T,)`` mean log1p magnitude per frame."""
    return np.log1p(np.asarray(features, np.float32)).mean(axis=1)



# ----------------------------------------------------------------------------------------
# The figures of one dance


def _pieces(pos: np.ndarray, size: int) -> list[np.ndarray]:
    """Contiguous pieces of ``size`` frames (the whole if shorter than 1.5 pieces)."""
    n = len(pos) // size
    if n < 2 and len(pos) < 1.5 * size:
        return [pos]
    return [pos[i * size:(i + 1) * size] for i in range(n)]


def effort_ratios(pos: Sequence[np.ndarray], genre, refs, take: str | None
                  ) -> dict[str, float]:
    """Laban's Effort factors of a dance (its pieces ``pos``, each ``(T, J, 3)``) over the
    genre's real clips' (not of ``take``): ``{"weight_ratio", ..., "flow_ratio"}``."""
    mine = metrics.weighted_efforts(*metrics.dance_efforts(
        list(pos), refs.fps, metrics.end_effectors(refs.skeleton.names)))
    return {f"{name}_ratio": float(m / r) if np.isfinite(r) and r > 0 else float("nan")
            for name, m, r in zip(metrics.EFFORTS, mine, genre.efforts_without(take))}


def figures(segments: Sequence[Segment], genre, refs, *,
            long: Segment | None = None, take: str | None = None) -> dict[str, Any]:
    """Every figure of one dance (one or more segments, e.g. one per song) against the
    real motion of ``genre``; ``take`` excludes a real clip's own take from the reference;
    ``long``: a long generation for the frozen test (else the segments themselves).
    ``genre``, ``refs``: a ``GenreReference`` and the ``References`` it is part of."""
    fps = refs.fps
    pos = [refs.pinned(s.quats) for s in segments]
    out: dict[str, Any] = {"frames": int(sum(len(p) for p in pos))}

    clf_feats = np.concatenate([refs.classifier_inputs(p) for p in pos])
    pred = classify.predict(refs.classifier, clf_feats)
    # One genre (a --genres run): a classifier of one class says nothing.
    out["genre_accuracy"] = (float(np.mean(pred == genre.index)) if len(refs.genres) > 1
                             else None)
    out["windows"] = int(len(pred))

    stats = genre.kin_stats
    ref_kin = metrics.zscore(genre.kin_without(take), stats)
    kin_all = metrics.zscore(np.concatenate([refs.kin_windows(p) for p in pos]), stats)
    pieces = [q for p in pos for q in _pieces(p, genre.piece_frames)]
    fids = [metrics.fid(metrics.zscore(refs.kin_windows(q), stats), ref_kin) for q in pieces]
    out["fid_k"] = float(np.median(fids))
    out["fid_k_pieces"] = len(fids)
    out["div_k"] = metrics.diversity(kin_all)

    ref_speed, ref_jerk = genre.speed_without(take)
    speed = np.concatenate([beats_lib.joint_speed(p, fps) for p in pos]).mean()
    jerk = np.concatenate([metrics.jerk(p, fps) for p in pos if len(p) > 3] or [np.zeros(1)])
    out["speed_ratio"] = float(speed / ref_speed)
    out["jerk_ratio"] = float(jerk.mean() / ref_jerk)
    out.update(effort_ratios(pos, genre, refs, take))

    flips_raw = sum(metrics.hip_flips(s.raw_root, FLIP_DEG) for s in segments)
    flips = sum(metrics.hip_flips(s.quats[:, 0], FLIP_DEG) for s in segments)
    if long is not None:
        flips_raw += metrics.hip_flips(long.raw_root, FLIP_DEG)
        flips += metrics.hip_flips(long.quats[:, 0], FLIP_DEG)
    out["hip_flips"] = int(flips)
    out["hip_flips_raw"] = int(flips_raw)

    frozen_segs = [long] if long is not None else list(segments)
    frozen_pos = [refs.pinned(long.quats)] if long is not None else pos
    size = refs.frames(refs.short_s)
    masks = [metrics.frozen_mask(p, fps, ref_speed, FROZEN_FRAC, refs.short_s)
             for p in frozen_pos]
    out["frozen"] = int(sum(m.sum() for m in masks))
    # Of those, the ones while the music plays (a dancer may rest in a silent intro).
    if all(s.loudness is not None for s in frozen_segs):
        out["frozen_in_music"] = int(sum(
            np.sum(m & ~metrics.silent_windows(s.loudness, fps, refs.short_s, SILENCE_FRAC))
            for m, s in zip(masks, frozen_segs)))
    else:
        out["frozen_in_music"] = None
    out["frozen_windows"] = int(sum((len(p) - 1) // size for p in frozen_pos))
    out["frozen_frames"] = int(sum(len(p) for p in frozen_pos))

    if np.isfinite(refs.novelty_typical):
        gen = np.concatenate([refs.novelty_inputs(p, s.quats, size)
                              for p, s in zip(pos, segments)])
        res = metrics.novelty(gen, refs.novelty_windows, refs.novelty_ids, frac=NOVELTY_FRAC,
                              typical=refs.novelty_typical)
        out["novelty"] = res.score
        out["novelty_median_nn"] = float(np.median(res.nn_distance)) if len(gen) else None
    else:
        out["novelty"] = None

    out.update(floor_figures(segments, genre, refs, long=long, take=take))

    beats_m = sum(len(s.music_beats) for s in segments)
    if beats_m:
        # The pooled mean over every music beat of every segment (the formula's mean).
        total = sum(beats_lib.beat_align_score(s.music_beats, beats_lib.motion_beats(p, fps),
                                             fps=fps) * len(s.music_beats)
                    for s, p in zip(segments, pos) if len(s.music_beats))
        out["beat_align"] = float(total / beats_m)
    else:
        out["beat_align"] = None
    out["music_beats"] = int(beats_m)
    return out


def floor_figures(segments: Sequence[Segment], genre, refs, *, long: Segment | None = None,
                  take: str | None = None) -> dict[str, Any]:
    """Travel and feet of a dance on the genre's floor: ``travel_ratio`` (root speed / the
    real clips'), ``skating_ratio`` (planted-foot speed / the real clips'), ``airborne``
    (share of frames with both feet off the floor), ``penetration`` (mean depth of the
    lowest foot point under the floor, units) and ``max_distance`` (farthest from the start,
    units, over the long generation if there is one); None where the segments carry no
    root path or the skeleton has no named feet."""
    out = dict.fromkeys(("travel_ratio", "skating_ratio", "airborne", "penetration",
                         "max_distance"))
    if any(s.root is None for s in segments):
        return out
    ref_travel, ref_skate = genre.floor_without(take)
    frames = sum(len(s.root) - 1 for s in segments)
    travel = sum(metrics.travel_speed(s.root, refs.fps) * (len(s.root) - 1) for s in segments)
    if ref_travel > 0:
        out["travel_ratio"] = float(travel / max(frames, 1) / ref_travel)
    far = long if long is not None and long.root is not None else None
    out["max_distance"] = max(metrics.max_distance(s.root)
                              for s in ([far] if far is not None else segments))
    if not np.isfinite(genre.floor):  # no named feet
        return out
    feet = [metrics.foot_figures(refs.foot_points(s.root, s.quats), refs.fps,
                                 genre.floor if s.floor is None else s.floor)
            for s in segments]
    skate = [f["skating"] for f in feet if np.isfinite(f["skating"])]
    out.update(skating_ratio=float(np.mean(skate) / ref_skate) if skate else None,
               airborne=float(np.mean([f["airborne"] for f in feet])),
               penetration=float(np.mean([f["penetration"] for f in feet])))
    return out


def spread_of(values) -> dict[str, float]:
    """``{"median", "min", "max"}`` of the finite values (NaN each when there are none)."""
    v = np.asarray(values, np.float64)
    v = v[np.isfinite(v)]
    if not len(v):
        return {"median": float("nan"), "min": float("nan"), "max": float("nan")}
    return {"median": float(np.median(v)), "min": float(v.min()), "max": float(v.max())}


def yardstick(genre, extra: Sequence[tuple[str, str, np.ndarray]], refs) -> dict[str, Any]:
    """Each real clip of ``genre`` (training clips, plus ``extra`` (clip, take, quats) such
    as its validation clips) against the genre's training clips without its take."""
    fps = refs.fps
    rows = list(zip(genre.clips, genre.takes, genre.pos, genre.quats))
    rows += [(c, t, refs.pinned(q), q) for c, t, q in extra]
    per_clip = {}
    for clip, take, pos, quats in rows:
        if not genre.has_other_than(take):
            continue  # the genre's only training take: nothing to measure it against
        ref_kin = metrics.zscore(genre.kin_without(take), genre.kin_stats)
        f = metrics.fid(metrics.zscore(refs.kin_windows(pos), genre.kin_stats), ref_kin)
        ref_speed, ref_jerk = genre.speed_without(take)
        per_clip[clip] = {
            "fid_k": f,
            "speed_ratio": float(beats_lib.joint_speed(pos, fps).mean() / ref_speed),
            "jerk_ratio": float(metrics.jerk(pos, fps).mean() / ref_jerk),
            "hip_flips": metrics.hip_flips(quats[:, 0], FLIP_DEG),
            "frozen": metrics.frozen_windows(pos, fps, ref_speed, FROZEN_FRAC, refs.short_s),
        }

    def spread(key):
        return spread_of([r[key] for r in per_clip.values()])

    for i, (clip, take) in enumerate(zip(genre.clips, genre.takes)):
        if clip in per_clip and len(genre.travel):  # training clips: their floor figures
            travel, skate = genre.floor_without(take)
            per_clip[clip]["travel_ratio"] = float(genre.travel[i] / travel)
            if np.isfinite(skate):
                per_clip[clip]["skating_ratio"] = float(genre.skating[i] / skate)
    div = metrics.diversity(metrics.zscore(np.concatenate(genre.kin), genre.kin_stats))
    floor_keys = [k for k in ("travel_ratio", "skating_ratio")
                  if any(k in r for r in per_clip.values())]
    return {
        **{k: spread_of([r[k] for r in per_clip.values() if k in r]) for k in floor_keys},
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


class Songs:
    """Beat times and frame counts of songs, each computed once."""

    def __init__(self, fps: float):
        self.fps = fps
        self._beats: dict[Path, tuple[np.ndarray, int]] = {}

    def beats(self, path: Path) -> tuple[np.ndarray, int]:
        """``(beats (K,) seconds, T frames at fps)``."""
        path = Path(path)
        if path not in self._beats:
            y = decode.load(path)
            self._beats[path] = (rhythm.beat_times(y), stft.num_frames(len(y), fps=self.fps))
        return self._beats[path]

    def looped_beats(self, path: Path, offset: int, frames: int) -> np.ndarray:
        """Beats, in seconds from frame 0, of the song cut or looped to ``frames`` frames
        from frame ``offset`` (as :func:`dancejax.corpus.dataset` pairs a clip with a song)."""
        beats, song_frames = self.beats(path)
        period = song_frames / self.fps
        start, stop = offset / self.fps, frames / self.fps
        loops = np.arange(-1, math.ceil((start + stop) / period) + 1)
        t = (beats[None, :] + loops[:, None] * period - start).reshape(-1)
        return np.sort(t[(t >= 0) & (t < stop)])


def mean_pose(quats: Sequence[np.ndarray]) -> np.ndarray:
    """Per joint the average rotation of all frames ``(J, 4)``: the principal eigenvector
    of ``sum q q^T`` (sign-free, so ``q`` and ``-q`` count alike)."""
    q = np.concatenate(quats).astype(np.float64)  # (N, J, 4)
    m = np.einsum("nji,njk->jik", q, q)
    _, vecs = np.linalg.eigh(m)
    mean = vecs[..., -1]
    return np.where(mean[:, :1] < 0, -mean, mean).astype(np.float32)
