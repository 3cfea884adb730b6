"""What a dance is measured against: the real motion of each genre, the motion-genre
classifier, the novelty windows (see :mod:`dancejax.evaluate`)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Callable

import numpy as np

from dancejax.core import classify
from dancejax.core.errors import DancejaxError
from dancejax.motion import beats, ground, skeleton
from dancejax.corpus import dataset as dataset_lib, files
import dancejax.evaluate.metrics as metrics

WINDOW_S = 4.0  # classifier and kinetic-feature windows
WINDOW_STRIDE_S = 2.0
SHORT_S = 1.0  # freezing and novelty windows
TRAIN_NOVELTY_STRIDE = 1  # every training window, so that a replay lands on one exactly


class EvaluateError(DancejaxError, ValueError):
    """The evaluation cannot run: a corpus that does not match the checkpoint, a bad song."""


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
    # Laban's Effort factors per clip (clips, 4: metrics.EFFORTS) and each clip's frames.
    efforts: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 4)))
    effort_frames: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    # On the floor (NaN without named feet): per clip its root speed, how fast its
    # planted feet move, its floor, and the mean of the clips' floors (a dance is measured
    # on it: a model predicts the genre's absolute height).
    travel: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    skating: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    floors: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))

    @property
    def floor(self) -> float:
        return float(np.median(self.floors)) if len(self.floors) else float("nan")

    def floor_without(self, take: str | None) -> tuple[float, float]:
        """Mean root speed and mean planted-foot speed (NaN without named feet) of the
        clips not of ``take``."""
        keep = np.array([t != take for t in self.takes])
        skate = self.skating[keep]
        skate = skate[np.isfinite(skate)]
        return (float(np.mean(self.travel[keep])),
                float(np.mean(skate)) if len(skate) else float("nan"))

    def has_other_than(self, take: str | None) -> bool:
        return any(t != take for t in self.takes)

    def kin_without(self, take: str | None) -> np.ndarray:
        """``(n, 3J)`` kinetic features of every window of clips not of ``take``
        (check :meth:`has_other_than` first)."""
        return np.concatenate([k for k, t in zip(self.kin, self.takes) if t != take])

    def efforts_without(self, take: str | None) -> np.ndarray:
        """``(4,)`` Laban's Effort factors (:data:`dancejax.evaluate.metrics.EFFORTS`) of the clips
        not of ``take``, frame-weighted (NaN where no clip has the factor)."""
        keep = np.array([t != take for t in self.takes])
        return metrics.weighted_efforts(self.efforts[keep], self.effort_frames[keep])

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
    classifier: classify.Classifier
    classifier_windows: int
    loto: dict[str, float]  # per genre: leave-one-take-out accuracy on its real windows
    loto_all: float
    novelty_windows: np.ndarray  # (M, F, J, 3) canonical 1-s training windows, all genres
    novelty_ids: np.ndarray  # (M,) "genre/take" of each
    novelty_typical: float
    short_s: float = SHORT_S  # freezing and novelty windows, seconds

    # How windows are cut, the same for the real clips here and for the dances scored.

    def frames(self, seconds: float) -> int:
        return _frames(seconds, self.fps)

    def pinned(self, quats: np.ndarray) -> np.ndarray:
        """``(T, J, 4)`` -> ``(T, J, 3)`` joint positions with the root at the origin."""
        return pinned_positions(self.skeleton, quats)

    def kin_windows(self, pos: np.ndarray) -> np.ndarray:
        """``(T, J, 3)`` -> ``(n, 3J)`` kinetic features of its 4-s windows (2 s apart)."""
        return _window_rows(pos, self.fps, metrics.kinetic_features)

    def classifier_inputs(self, pos: np.ndarray) -> np.ndarray:
        """``(T, J, 3)`` -> ``(n, D)`` classifier features of its 4-s windows (2 s apart)."""
        return _window_rows(pos, self.fps, metrics.classifier_features)

    def foot_points(self, root: np.ndarray, quats: np.ndarray) -> np.ndarray | None:
        """``(T, 2, P, 3)`` world positions of the feet's points (ankle, toe) with the root
        at ``root (T, 3)``; None for a skeleton without named feet."""
        feet = ground.find_feet(self.skeleton.names)
        if feet is None:
            return None
        return skeleton.foot_points(self.skeleton, root, quats, feet)

    def novelty_inputs(self, pos: np.ndarray, quats: np.ndarray, stride: int) -> np.ndarray:
        """Canonical 1-s windows, ``stride`` frames apart (see :func:`metrics.novelty`)."""
        return _novelty_windows(pos, quats, self.fps, stride)


def _frames(seconds: float, fps: float) -> int:
    return max(int(round(seconds * fps)), 1)


def pinned_positions(skel: skeleton.Skeleton, quats: np.ndarray) -> np.ndarray:
    """``(T, J, 4)`` -> ``(T, J, 3)`` joint positions with the root at the origin."""
    return skeleton.positions(skel, np.zeros((len(quats), 3), np.float32), quats)


def _window_rows(pos: np.ndarray, fps: float, feature) -> np.ndarray:
    w = metrics.windows(pos, _frames(WINDOW_S, fps), _frames(WINDOW_STRIDE_S, fps))
    if len(w) == 0:  # shorter than one window: the whole clip is the one window
        w = pos[None]
    return np.stack([feature(x, fps) for x in w])


def _novelty_windows(pos: np.ndarray, quats: np.ndarray, fps: float, stride: int) -> np.ndarray:
    size = _frames(SHORT_S, fps)
    return metrics.canonical_windows(metrics.windows(pos, size, stride),
                                     metrics.windows(quats[:, 0], size, stride))


def _genre_reference(name: str, gi: int, examples: list[dataset_lib.Example],
                     skel: skeleton.Skeleton, fps: float) -> GenreReference:
    pos = [pinned_positions(skel, ex.quats) for ex in examples]
    efforts, effort_frames = metrics.dance_efforts(pos, fps, metrics.end_effectors(skel.names))
    kin = [_window_rows(p, fps, metrics.kinetic_features) for p in pos]
    speeds = [beats.joint_speed(p, fps) for p in pos]
    jerks = [metrics.jerk(p, fps) for p in pos]
    feet = ground.find_feet(skel.names)
    travel, skating, floors = [], [], []
    for ex in examples:
        travel.append(metrics.travel_speed(ex.root, fps))
        if feet is None:
            skating.append(float("nan"))
            floors.append(float("nan"))
            continue
        pts = skeleton.foot_points(skel, ex.root, ex.quats, feet)
        floors.append(ground.floor_height(pts[..., ground.UP].reshape(len(pts), -1)))
        skating.append(metrics.foot_figures(pts, fps, floors[-1])["skating"])
    return GenreReference(
        name=name, index=gi, clips=[ex.clip for ex in examples],
        takes=[files.take_of(Path(ex.clip)) for ex in examples], pos=pos,
        quats=[ex.quats for ex in examples], kin=kin,
        kin_stats=classify.zscore_stats(np.concatenate(kin)),
        speed_sums=np.array([[v.sum(), len(v)] for v in speeds]),
        jerk_sums=np.array([[v.sum(), len(v)] for v in jerks]),
        piece_frames=int(np.median([len(p) for p in pos])), efforts=efforts,
        effort_frames=effort_frames,
        travel=np.asarray(travel), skating=np.asarray(skating), floors=np.asarray(floors))


def build_references(dataset: dataset_lib.Dataset, fps: float,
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
        ref = _genre_reference(name, gi, examples, skel, fps)
        genres.append(ref)
        for p, ex, take in zip(ref.pos, examples, ref.takes):
            f = _window_rows(p, fps, metrics.classifier_features)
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
        preds = metrics.leave_one_out_predictions(x, y, ids, num)
        loto = {g.name: float(np.mean(preds[y == g.index] == g.index)) for g in genres}
        loto_all = float(np.mean(preds == y))
    classifier = classify.fit_classifier(x, y, num)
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
