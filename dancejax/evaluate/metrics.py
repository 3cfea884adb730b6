"""Evaluation figures for generated dance: pure NumPy functions on joint positions.

Everything here takes joint world positions ``pos (T, J, 3)`` (from
:func:`dancejax.motion.skeleton.positions`) at a
frame rate ``fps``, in the skeleton's units, with **Y up** (as in the BVH files), and
returns plain NumPy values. Nothing here knows about models, checkpoints or the corpus;
``dancejax.evaluate`` puts the pieces together.

The figures and where they come from:

* :func:`kinetic_features`: the AIST++ kinetic features (Li et al. 2021, ``KineticFeatures``
  in ``aist_plusplus_final``; the same code is Bailando's ``extract_kinetic_features``):
  per joint the average horizontal and vertical kinetic energy and the average energy
  expenditure, ``(3 J,)``. :func:`fid` (Fréchet distance) and :func:`diversity` (mean
  pairwise distance) on them, after :func:`zscore` by the real windows, are FID_k and Div_k.
* :func:`dancejax.motion.beats.joint_speed`, :func:`jerk`, :func:`hip_flips`,
  :func:`frozen_windows`.
* :func:`laban_efforts`: Laban's four Effort factors, measured (Weight, Time, Space,
  Flow; after Larboulette & Gibet 2015, "A review of computable expressive descriptors of
  human motion", the thesis's future work).
* :func:`canonical_windows` + :func:`novelty`: is a generated window a near-copy of a
  training window?
* Bailando's Beat Align Score: :func:`dancejax.motion.beats.motion_beats` and
  :func:`~dancejax.motion.beats.beat_align_score`.
* :func:`classifier_features`, :func:`leave_one_out_predictions`: a small motion-genre
  classifier (:mod:`dancejax.core.classify`: multinomial logistic regression, full-batch
  gradient descent in NumPy).

Every division and square root guards its singular point (a still pose, a single window,
an empty list): the figures stay finite, or are NaN only where the docstring says so.

One concept, the figures of a dance on its joint positions, so one module of about 500
lines: each figure is a few small pure functions, and they share the windows.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.linalg
import scipy.ndimage
import scipy.signal

from dancejax.core.classify import fit_classifier, predict
from dancejax.motion import ground
from dancejax.motion.beats import joint_speed

__all__ = [
    "EFFORTS", "NoveltyResult", "canonical_windows", "classifier_features", "dance_efforts",
    "diversity", "end_effectors", "fid", "foot_figures", "frozen_windows", "heading_angle",
    "hip_flips", "jerk", "kinetic_features", "laban_efforts", "leave_one_clip_out_accuracy",
    "leave_one_out_predictions", "max_distance", "novelty", "travel_speed",
    "typical_distance", "weighted_efforts", "windows", "zscore",
]


# ----------------------------------------------------------------------------------------
# Windows


def windows(x: np.ndarray, length: int, stride: int) -> np.ndarray:
    """Every whole window of ``length`` frames, ``stride`` apart: ``(T, ...)`` ->
    ``(N, length, ...)`` with ``N = (T - length) // stride + 1`` (0 when ``T < length``).

    A copy, not a view.
    """
    x = np.asarray(x)
    if length < 1 or stride < 1:
        raise ValueError(f"length and stride must be positive, got {length}, {stride}")
    n = (x.shape[0] - length) // stride + 1 if x.shape[0] >= length else 0
    idx = np.arange(n)[:, None] * stride + np.arange(length)[None, :]
    return x[idx.reshape(-1)].reshape(n, length, *x.shape[1:])


# ----------------------------------------------------------------------------------------
# Speed, jerk, flips, freezing


def _check_pos(pos, min_frames: int = 1) -> np.ndarray:
    pos = np.asarray(pos, np.float64)
    if pos.ndim != 3 or pos.shape[-1] != 3:
        raise ValueError(f"pos: expected (T, J, 3), got {pos.shape}")
    if pos.shape[0] < min_frames:
        raise ValueError(f"pos: needs at least {min_frames} frames, got {pos.shape[0]}")
    return pos


def jerk(pos, fps: float) -> np.ndarray:
    """Mean over joints of the jerk's magnitude: ``(T, J, 3)`` -> ``(T - 3,)``, units/s³.

    Third finite difference ``|p[t+3] - 3 p[t+2] + 3 p[t+1] - p[t]| * fps³``.
    """
    pos = _check_pos(pos, 1)
    return np.linalg.norm(np.diff(pos, n=3, axis=0), axis=-1).mean(axis=-1) * fps ** 3


EFFORTS = ("weight", "time", "space", "flow")
"""Laban's Effort factors, in the order :func:`laban_efforts` returns them."""

_END_NAMES = ("hand", "wrist", "foot", "ankle")


def end_effectors(names) -> list[int]:
    """Indices of the hands and feet (wrist and ankle joints where there are no hand or
    foot joints), by name in any letter case; every joint if none is found."""
    found = [i for i, n in enumerate(names) if any(k in n.lower() for k in _END_NAMES[::2])]
    if len(found) < 4:
        found = [i for i, n in enumerate(names) if any(k in n.lower() for k in _END_NAMES)]
    return found if found else list(range(len(names)))


def laban_efforts(pos, fps: float, ends, window_s: float = 1.0) -> dict[str, float]:
    """Laban's four Effort factors of a dance, ``pos (T, J, 3)``, per frame means:

    * ``weight``: kinetic energy, ``mean_t sum_j |v_j|^2 / J`` (units²/s², unit masses);
    * ``time``: suddenness, the mean acceleration magnitude over joints (units/s²);
    * ``space``: directness of the hands' and feet's paths (joints ``ends``): per
      ``window_s`` window, straight-line distance over path length, in [0, 1] (1 = a
      straight line; windows where a joint barely moves are left out, NaN if all are);
    * ``flow``: the mean jerk magnitude over joints (units/s³), :func:`jerk` (bound flow
      is smooth, free flow jerky).
    """
    pos = _check_pos(pos, 4)
    vel = np.diff(pos, axis=0) * fps
    acc = np.diff(pos, n=2, axis=0) * fps ** 2
    out = {"weight": float(np.mean(np.sum(vel ** 2, -1))),
           "time": float(np.mean(np.linalg.norm(acc, axis=-1))),
           "flow": float(jerk(pos, fps).mean())}
    size = max(2, int(round(window_s * fps)))
    p = pos[:, list(ends)]
    ratios = []
    for start in range(0, len(p) - size + 1, size):
        w = p[start:start + size]
        path = np.linalg.norm(np.diff(w, axis=0), axis=-1).sum(axis=0)  # (E,)
        chord = np.linalg.norm(w[-1] - w[0], axis=-1)
        moving = path > 1.0  # units: a joint that moved at least this far in the window
        ratios.append(chord[moving] / path[moving])
    flat = np.concatenate(ratios) if ratios else np.zeros(0)
    out["space"] = float(flat.mean()) if flat.size else float("nan")
    return {k: out[k] for k in EFFORTS}


def weighted_efforts(efforts: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """Frame-weighted mean of per-dance Effort factors ``(n, 4)`` -> ``(4,)``, NaN-aware."""
    efforts = np.asarray(efforts, np.float64).reshape(-1, len(EFFORTS))
    w = np.asarray(frames, np.float64)[:, None] * np.isfinite(efforts)
    total = w.sum(0)
    summed = (np.nan_to_num(efforts) * w).sum(0)
    return np.where(total > 0, summed / np.where(total > 0, total, 1.0), np.nan)


def dance_efforts(pos: list[np.ndarray], fps: float, ends: list[int]
                  ) -> tuple[np.ndarray, np.ndarray]:
    """``((n, 4) Effort factors, (n,) frames)`` of n dances; one under 4 frames is NaN
    with weight 0 (no jerk to measure)."""
    rows = [[laban_efforts(p, fps, ends)[k] for k in EFFORTS]
            if len(p) >= 4 else [np.nan] * 4 for p in pos]
    return (np.asarray(rows, np.float64).reshape(-1, 4),
            np.asarray([len(p) if len(p) >= 4 else 0 for p in pos]))


def hip_flips(root_quats, threshold_deg: float = 90.0) -> int:
    """Frames where the root turns more than ``threshold_deg`` from the previous frame.

    ``root_quats (T, 4)`` wxyz: the root joint's (global = local) rotation per frame. The
    turn between frames is the geodesic angle ``2 arccos |<q[t], q[t+1]>|`` (so ``q`` and
    ``-q``, the same rotation, are no turn). Returns the count (an int >= 0).
    """
    q = np.asarray(root_quats, np.float64)
    if q.ndim != 2 or q.shape[-1] != 4:
        raise ValueError(f"root_quats: expected (T, 4), got {q.shape}")
    q = q / np.maximum(np.linalg.norm(q, axis=-1, keepdims=True), 1e-12)
    dot = np.clip(np.abs(np.sum(q[1:] * q[:-1], axis=-1)), 0.0, 1.0)  # arccos domain
    angle = np.degrees(2.0 * np.arccos(dot))
    return int(np.sum(angle > threshold_deg))


def frozen_windows(pos, fps: float, real_speed: float, frac: float = 0.1,
                   window_s: float = 1.0) -> int:
    """Number of non-overlapping ``window_s`` windows whose mean joint speed is under
    ``frac * real_speed`` (``real_speed``: mean joint speed of real motion, units/s).

    The speed series :func:`joint_speed` (``T - 1`` values) is cut into whole windows of
    ``round(window_s * fps)`` values; a partial last window is not counted.
    """
    return int(np.sum(frozen_mask(pos, fps, real_speed, frac, window_s)))


def frozen_mask(pos, fps: float, real_speed: float, frac: float = 0.1,
                window_s: float = 1.0) -> np.ndarray:
    """``(n,)`` bool: which of the windows of :func:`frozen_windows` are frozen."""
    speed = joint_speed(pos, fps)
    size = max(int(round(window_s * fps)), 1)
    n = speed.shape[0] // size
    means = speed[:n * size].reshape(n, size).mean(axis=1)
    return means < frac * real_speed


def silent_windows(loudness, fps: float, window_s: float = 1.0,
                   frac: float = 0.1) -> np.ndarray:
    """``(n,)`` bool: the windows of :func:`frozen_windows` in which the music is (nearly)
    silent.

    ``loudness (T,)`` per motion frame (e.g. the mean log1p STFT magnitude of its audio
    features). The speed series has ``T - 1`` values; window ``i`` covers the speeds between
    frames ``i*size .. (i+1)*size``, so its loudness is the mean of those ``size + 1``
    frames. Silent: under ``frac`` times the piece's 90th-percentile window loudness (its
    loud part, so that a piece that is mostly silent still has its silences found).
    """
    x = np.asarray(loudness, np.float64)
    if x.ndim != 1:
        raise ValueError(f"loudness: expected (T,), got shape {x.shape}")
    size = max(int(round(window_s * fps)), 1)
    if x.shape[0] < size + 1:
        return np.zeros(0, bool)
    means = windows(x, size + 1, size).mean(axis=1)
    return means < frac * np.percentile(means, 90)


# ----------------------------------------------------------------------------------------
# AIST++ kinetic features, FID_k, Div_k


def _window_mean(x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Mean of ``x[lo[i] : hi[i] + 1]`` along axis 0 for each i (``hi >= lo``)."""
    c = np.concatenate([np.zeros((1, *x.shape[1:])), np.cumsum(x, axis=0)], axis=0)
    count = (hi - lo + 1).reshape(-1, *([1] * (x.ndim - 1)))
    return (c[hi + 1] - c[lo]) / count


def kinetic_features(pos, fps: float, sliding_window: int = 2) -> np.ndarray:
    """AIST++ kinetic features of one motion: ``(T, J, 3)`` -> ``(3 J,)`` float64.

    Per joint, in this order: average horizontal kinetic energy, average vertical kinetic
    energy, average energy expenditure (AIST++ ``extract_kinetic_features``, Y up):

    * velocity at frame ``i = 1 .. T-1``: the mean of the frame differences
      ``(p[k] - p[k-1]) * fps`` for ``k`` in ``[i - w, i + w] ∩ [1, T - 1]``
      (``w = sliding_window``);
    * horizontal KE = mean over ``i`` of ``|v_xz|²``, vertical KE = mean of ``v_y²``
      (AIST++ has no factor 1/2; it would vanish in the z-scoring anyway);
    * energy expenditure = mean over ``i`` of ``|a|``, ``a`` the mean of the second
      differences ``(p[k+1] - 2 p[k] + p[k-1]) * fps²`` for ``k`` in
      ``[i - w, i + w] ∩ [1, T - 2]``. (AIST++'s code divides only ``p[k-1]`` by the frame
      time in its first velocity, an operator-precedence slip; this is the intended
      formula, as in later copies of that code.)

    A still pose gives all zeros. Needs ``T >= 3``.
    """
    pos = _check_pos(pos, 3)
    t = pos.shape[0]
    w = int(sliding_window)
    i = np.arange(1, t)
    d = np.diff(pos, axis=0) * fps  # d[k-1] = (p[k] - p[k-1]) * fps, k = 1 .. T-1
    lo, hi = np.maximum(i - w, 1), np.minimum(i + w, t - 1)
    v = _window_mean(d, lo - 1, hi - 1)  # (T-1, J, 3)
    ke_h = np.mean(v[..., 0] ** 2 + v[..., 2] ** 2, axis=0)
    ke_v = np.mean(v[..., 1] ** 2, axis=0)
    acc = np.diff(pos, n=2, axis=0) * fps ** 2  # acc[k-1] is centred on frame k = 1 .. T-2
    lo, hi = np.maximum(i - w, 1), np.minimum(i + w, t - 2)
    hi = np.maximum(hi, lo)  # i = T-1 with w = 0 has no second difference: use the last
    a = _window_mean(acc, lo - 1, hi - 1)
    energy = np.mean(np.linalg.norm(a, axis=-1), axis=0)
    return np.stack([ke_h, ke_v, energy], axis=-1).reshape(-1)


def zscore(feats, stats: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """``(N, D)`` -> ``(N, D)`` float64 ``(x - mean) / std`` with :func:`zscore_stats`."""
    mean, std = stats
    return (np.asarray(feats, np.float64) - mean) / std


def _cov(x: np.ndarray) -> np.ndarray:
    if x.shape[0] < 2:  # np.cov of one row is NaN (ddof=1): a single sample has no spread
        return np.zeros((x.shape[1], x.shape[1]))
    return np.atleast_2d(np.cov(x, rowvar=False))


def fid(feats_a, feats_b, eps: float = 1e-6) -> float:
    """Fréchet distance between Gaussians fitted to ``(N, D)`` and ``(M, D)`` rows.

    ``|mu_a - mu_b|² + tr(S_a + S_b - 2 (S_a S_b)^½)``, with ``eps * I`` added to both
    covariances (with fewer rows than dimensions the covariances are singular and the
    matrix square root is ill-conditioned: the ridge keeps it finite) and the real part of
    ``scipy.linalg.sqrtm`` taken. One row gives a zero covariance. Clipped at 0 (rounding
    can make an identical pair slightly negative).
    """
    a, b = np.asarray(feats_a, np.float64), np.asarray(feats_b, np.float64)
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != b.shape[1] or not len(a) or not len(b):
        raise ValueError(f"fid: expected (N >= 1, D) and (M >= 1, D), got {a.shape} and "
                         f"{b.shape}")
    ridge = eps * np.eye(a.shape[1])
    sa, sb = _cov(a) + ridge, _cov(b) + ridge
    diff = a.mean(0) - b.mean(0)
    covmean = scipy.linalg.sqrtm(sa @ sb)
    if not np.all(np.isfinite(covmean)):  # pragma: no cover - the ridge makes this rare
        covmean = scipy.linalg.sqrtm((sa + 1e-3 * np.eye(a.shape[1]))
                                     @ (sb + 1e-3 * np.eye(a.shape[1])))
    value = diff @ diff + np.trace(sa) + np.trace(sb) - 2.0 * np.trace(np.real(covmean))
    return float(max(value, 0.0))


def diversity(feats) -> float:
    """Div_k: mean Euclidean distance over all pairs of distinct rows of ``(N, D)``.

    NaN for fewer than two rows.
    """
    x = np.asarray(feats, np.float64)
    if x.ndim != 2:
        raise ValueError(f"feats: expected (N, D), got {x.shape}")
    n = x.shape[0]
    if n < 2:
        return float("nan")
    sq = np.sum(x * x, axis=1)
    d2 = np.maximum(sq[:, None] + sq[None, :] - 2.0 * x @ x.T, 0.0)
    iu = np.triu_indices(n, k=1)
    return float(np.mean(np.sqrt(d2[iu])))


# ----------------------------------------------------------------------------------------
# Novelty


heading_angle = ground.heading  # the root's twist about Y, radians: (..., 4) -> (...)


def canonical_windows(pos_windows, root_quats) -> np.ndarray:
    """Root-relative, heading-aligned windows: ``(N, F, J, 3)`` -> ``(N, F, J, 3)`` float32.

    Each frame's root joint (joint 0) position is subtracted from all its joints (root
    translation removed), and the whole window is rotated about Y by minus the heading of
    its first frame's root (``root_quats (N, 4)``, or ``(N, F, 4)`` of which frame 0 is
    used), so that every window starts facing the same way; turning within the window is
    kept.
    """
    w = np.asarray(pos_windows, np.float64)
    if w.ndim != 4 or w.shape[-1] != 3:
        raise ValueError(f"pos_windows: expected (N, F, J, 3), got {w.shape}")
    q = np.asarray(root_quats, np.float64)
    if q.ndim == 3:
        q = q[:, 0]
    if q.shape != (w.shape[0], 4):
        raise ValueError(f"root_quats: expected ({w.shape[0]}, 4) or (N, F, 4), got {q.shape}")
    rel = w - w[:, :, :1]
    theta = heading_angle(q)
    c, s = np.cos(theta)[:, None, None], np.sin(theta)[:, None, None]
    x, y, z = rel[..., 0], rel[..., 1], rel[..., 2]
    # R_y(-theta) v: undoes a rotation by theta about Y (x' = c x - s z, z' = s x + c z).
    out = np.stack([c * x - s * z, y, s * x + c * z], axis=-1)
    return out.astype(np.float32)


def _nn_distances(query: np.ndarray, ref: np.ndarray, query_groups=None, ref_groups=None,
                  block: int = 512) -> np.ndarray:
    """RMS joint distance from each query row to its nearest ref row (excluding refs of
    the same group when groups are given). ``(N, D)``, ``(M, D)`` -> ``(N,)``; inf when
    no ref row is allowed."""
    dim = query.shape[1] // 3  # distances are per joint and frame: divide by F * J
    # float32 products (the reference is tens of thousands of windows): the cancellation
    # error in |a|² + |b|² - 2ab is ~1e-7 of |a|², i.e. ~0.01 units of RMS distance,
    # far below any threshold used here; an exact copy still comes out near 0.
    ref = ref.astype(np.float32)
    ref_sq = np.sum(ref.astype(np.float64) ** 2, axis=1)
    out = np.empty(query.shape[0])
    for start in range(0, query.shape[0], block):
        qb = query[start:start + block].astype(np.float32)
        cross = (qb @ ref.T).astype(np.float64)
        d2 = np.sum(qb.astype(np.float64) ** 2, axis=1)[:, None] + ref_sq[None, :] - 2.0 * cross
        if query_groups is not None:
            same = query_groups[start:start + block, None] == ref_groups[None, :]
            d2 = np.where(same, np.inf, d2)
        out[start:start + block] = np.sqrt(np.maximum(d2.min(axis=1), 0.0) / dim)
    return out


def typical_distance(train_windows, clip_ids, queries=None) -> float:
    """Median over (query) windows of the RMS joint distance to the nearest window of a
    *different* clip: the typical nearest-neighbour distance between real clips.

    ``train_windows (M, F, J, 3)`` as for :func:`novelty`, ``clip_ids (M,)``; ``queries``:
    indices of the windows to take the median over (default all; a subset, e.g. one
    window per second, costs less and estimates the same median). Raises ValueError with
    fewer than two clips.
    """
    train = np.asarray(train_windows, np.float32)
    ids = np.asarray(clip_ids)
    if len(np.unique(ids)) < 2:
        raise ValueError("novelty: the typical distance needs windows of two clips")
    q = np.arange(len(train)) if queries is None else np.asarray(queries, np.int64)
    flat = train.reshape(len(train), -1)
    return float(np.median(_nn_distances(flat[q], flat, ids[q], ids)))


class NoveltyResult(NamedTuple):
    """What :func:`novelty` found."""

    score: float  # share of generated windows that are not near-copies, in [0, 1]
    nn_distance: np.ndarray  # (N,) RMS joint distance of each generated window to its NN
    threshold: float  # frac * typical
    typical: float  # median NN distance between windows of different real clips


def novelty(gen_windows, train_windows, clip_ids, *, frac: float = 0.3,
            typical: float | None = None) -> NoveltyResult:
    """Share of generated windows that are not near-copies of any training window.

    Args:
      gen_windows: ``(N, F, J, 3)`` generated windows, from :func:`canonical_windows`.
      train_windows: ``(M, F, J, 3)`` training windows, likewise (dense in time, e.g. a
        stride of a few frames, so that a replay is near one of them).
      clip_ids: ``(M,)`` the real clip (or take) of each training window.
      frac: a generated window nearer than ``frac * typical`` to its nearest training
        window counts as a copy.
      typical: the typical nearest-neighbour distance; by default the median, over
        training windows, of the distance to the nearest window of a *different* clip.

    Distances are RMS joint distances, ``sqrt(mean_{f,j} |a_fj - b_fj|²)``, in position
    units. Returns a :class:`NoveltyResult`; score NaN for ``N == 0``.
    """
    gen = np.asarray(gen_windows, np.float32)
    train = np.asarray(train_windows, np.float32)
    if gen.ndim != 4 or train.ndim != 4 or gen.shape[1:] != train.shape[1:]:
        raise ValueError(f"novelty: expected (N, F, J, 3) and (M, F, J, 3) alike, got "
                         f"{gen.shape} and {train.shape}")
    ids = np.asarray(clip_ids)
    if ids.shape != (train.shape[0],):
        raise ValueError(f"clip_ids: expected ({train.shape[0]},), got {ids.shape}")
    g = gen.reshape(gen.shape[0], -1)
    t = train.reshape(train.shape[0], -1)
    if typical is None:
        typical = typical_distance(train, ids)
    threshold = frac * float(typical)
    if g.shape[0] == 0:
        return NoveltyResult(float("nan"), np.zeros(0), threshold, float(typical))
    nn = _nn_distances(g, t)
    return NoveltyResult(float(np.mean(nn >= threshold)), nn, threshold, float(typical))


# ----------------------------------------------------------------------------------------
# Beats


# ----------------------------------------------------------------------------------------
# Genre classifier


def classifier_features(pos, fps: float) -> np.ndarray:
    """Features of one motion window for the genre classifier: ``(T, J, 3)`` -> ``(5 J,)``.

    Per joint: ``log(1 + k)`` of its three :func:`kinetic_features` ``k`` (the energies are
    heavy-tailed; the log makes a window twice as energetic one step away, not ten), and
    the mean and standard deviation of its root-relative height (posture: how low the
    dancer goes, how much the arms rise).
    """
    pos = _check_pos(pos, 3)
    k = np.log1p(kinetic_features(pos, fps).reshape(-1, 3))
    height = pos[..., 1] - pos[:, :1, 1]
    return np.concatenate([k, height.mean(0)[:, None], height.std(0)[:, None]],
                          axis=1).reshape(-1)


def leave_one_out_predictions(feats, labels, clip_ids, num_classes: int,
                              **fit_kwargs) -> np.ndarray:
    """``(N,)`` int64: each window's class by a classifier fit without its clip.

    For each distinct ``clip_ids`` value, fit on every other clip's windows and predict
    this clip's; pass take ids rather than clip ids where clips of one take (two partners)
    are alike. ``(N, D)``, ``(N,)``, ``(N,)`` -> predictions for all N windows.
    """
    x = np.asarray(feats, np.float64)
    y = np.asarray(labels, np.int64)
    ids = np.asarray(clip_ids)
    if len(np.unique(ids)) < 2:
        raise ValueError("leave-one-clip-out needs at least two clips")
    preds = np.zeros(len(y), np.int64)
    for clip in np.unique(ids):
        held = ids == clip
        clf = fit_classifier(x[~held], y[~held], num_classes, **fit_kwargs)
        preds[held] = predict(clf, x[held])
    return preds


def leave_one_clip_out_accuracy(feats, labels, clip_ids, num_classes: int,
                                **fit_kwargs) -> float:
    """Share of windows classified right by :func:`leave_one_out_predictions`."""
    preds = leave_one_out_predictions(feats, labels, clip_ids, num_classes, **fit_kwargs)
    return float(np.mean(preds == np.asarray(labels, np.int64)))


# ----------------------------------------------------------------------------------------
# Travel and feet (world positions, with the root's own path)


def travel_speed(root, fps: float) -> float:
    """Mean horizontal speed of the root ``(T, 3)``, units/s (0 for a single frame)."""
    r = np.asarray(root, np.float64)
    if len(r) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(r[:, [0, 2]], axis=0), axis=-1).mean() * fps)


def max_distance(root) -> float:
    """How far the root ``(T, 3)`` gets from where it started, horizontally (units)."""
    r = np.asarray(root, np.float64)
    return float(np.linalg.norm(r[:, [0, 2]] - r[:1, [0, 2]], axis=-1).max())


def foot_figures(foot_points, fps: float, floor: float, *,
                 height: float = ground.CONTACT_HEIGHT) -> dict[str, float]:
    """What the feet do on the floor at height ``floor``: ``foot_points (T, F, P, 3)`` (per
    foot its points, e.g. ankle and toe; :func:`dancejax.motion.skeleton.foot_points`).

    * ``skating``: mean horizontal speed (units/s) of the foot points while they are
      within ``height`` of the floor (a planted foot should not move); NaN if none is;
    * ``airborne``: share of frames in which every point of every foot is higher than
      that (both feet off the floor);
    * ``penetration``: mean depth (units) of the lowest foot point below the floor over
      all frames (0 where it is above).
    """
    pts = np.asarray(foot_points, np.float64)
    if pts.ndim != 4 or pts.shape[-1] != 3 or len(pts) < 2:
        raise ValueError(f"foot_points: expected (T >= 2, F, P, 3), got {pts.shape}")
    above = pts[..., ground.UP] - floor  # (T, F, P)
    near = above < height
    speed = np.linalg.norm(np.diff(pts[..., [0, 2]], axis=0), axis=-1) * fps  # (T-1, F, P)
    planted = near[1:] & near[:-1]  # on the floor at both ends of the move
    lowest = above.reshape(len(pts), -1).min(axis=1)
    return {"skating": float(speed[planted].mean()) if planted.any() else float("nan"),
            "airborne": float(np.mean(~near.reshape(len(pts), -1).any(axis=1))),
            "penetration": float(np.mean(np.maximum(-lowest, 0.0)))}
