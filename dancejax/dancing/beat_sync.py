"""On the beat: a generated dance re-timed so that its kinematic beats land on its song's
beats (:func:`beat_sync`), within 0.8-1.25x of its speed and half a second of its time,
keeping its frame count: ``sample.py`` and the evaluation run it before post-processing
(``--no-beat-sync``: off). From the skeleton, the dance and the beats alone."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import jax
import numpy as np
import scipy.interpolate
import scipy.signal

from dancejax.core import shapes
from dancejax.motion import beats, quat, skeleton
from dancejax.dancing.generate import Dance
from dancejax.dancing.settings import SampleError

DEFAULT_SPEED_RANGE = (0.8, 1.25)  # beat_sync: the local speed-up stays within these


DEFAULT_MAX_SHIFT_S = 0.5  # ... and the dance is never more than this ahead or behind


HALF_BEAT_REWARD = 0.25  # a dance beat put on a half beat, against 1 on a beat


DISTORTION_WEIGHT = 10.0  # cost of a re-timed stretch: this * seconds * log(speed-up)^2


_HORIZON_S = 8.0  # the longest stretch between two matched beats (beyond: via others)


class BeatSync(NamedTuple):
    """What :func:`beat_sync` did to one dance.

    ``dance_beats``: kinematic beats found in the dance; ``music_beats``: the song's beats
    within it; ``matched``: dance beats put on a music beat, ``matched_half`` on a half
    beat; ``max_speedup``, ``min_speedup``: the largest and smallest local speed-up (source
    seconds per second played: 1.25 plays that moment 25% faster; 1 and 1 for no warp);
    ``time_map (T,)``: the source frame played at each frame (fractional); ``pairs (K,
    2)``: each matched dance beat's time in the dance as generated and the music's (half)
    beat it was put on, seconds.
    """

    dance_beats: int
    music_beats: int
    matched: int
    matched_half: int
    max_speedup: float
    min_speedup: float
    time_map: np.ndarray
    pairs: np.ndarray

    def summary(self) -> str:
        """One line for ``--debug``."""
        return (f"{self.matched} of {self.music_beats} music beats matched by a dance beat "
                f"(+{self.matched_half} on half beats; {self.dance_beats} dance beats), "
                f"local speed-up {self.min_speedup:.2f}-{self.max_speedup:.2f}")


def check_speed_range(speed_range) -> tuple[float, float]:
    """``(lo, hi)`` with ``0 < lo <= 1 <= hi``, finite; SampleError otherwise."""
    try:
        lo, hi = (float(v) for v in speed_range)
    except (TypeError, ValueError):
        raise SampleError(f"speed range must be two numbers, got {speed_range!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= 1 <= hi):
        raise SampleError(f"speed range must hold 1 (0 < low <= 1 <= high), got "
                          f"{speed_range!r}")
    return lo, hi


def _beat_grid(music_frames: np.ndarray, half_beats: bool) -> tuple[np.ndarray, np.ndarray]:
    """The music's beats and (with ``half_beats``) the midpoints between consecutive ones:
    ``(times (G,) sorted, is_beat (G,) bool)``."""
    b = np.sort(music_frames)
    if not half_beats or len(b) < 2:
        return b, np.ones(len(b), bool)
    mid = 0.5 * (b[1:] + b[:-1])
    times = np.empty(2 * len(b) - 1)
    times[0::2], times[1::2] = b, mid
    is_beat = np.zeros(len(times), bool)
    is_beat[0::2] = True
    return times, is_beat


def match_beats(dance_frames, music_frames, num_frames: int, *,
                speed_range=DEFAULT_SPEED_RANGE, max_shift: float = 15.0,
                half_beats: bool = True, half_reward: float = HALF_BEAT_REWARD,
                distortion: float = DISTORTION_WEIGHT, fps: float = 30.0
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Which dance beat goes on which music beat: a monotone one-to-one matching, by
    dynamic programming. All times in frames (fractional) of a dance of ``num_frames``.

    Candidate pairs put dance beat ``d`` on a beat or half beat ``g`` (the grid: the beats
    and, with ``half_beats``, the midpoints between them) no more than ``max_shift`` frames
    away. A chain of pairs, from (0, 0) to (T-1, T-1), is a piecewise-linear time map
    (output frame ``g`` plays source frame ``d``); each of its stretches must have a
    speed-up ``Δd / Δg`` within ``speed_range`` (a pair the clamp forbids is left out, not
    forced). Between two pairs any number of dance beats and grid points may be skipped: a
    dance beat per half beat, per beat, per two beats (or one and a half) are all chains, and
    the cost chooses. The chain maximises ``Σ reward - distortion * Σ Δg/fps *
    log(speed-up)²``, where a pair on a beat earns 1 and one on a half beat ``half_reward``.

    Returns ``(dance (K,), music (K,), on_beat (K,) bool)``: the matched pairs in order.
    """
    lo, hi = check_speed_range(speed_range)
    d = np.sort(np.asarray(dance_frames, np.float64).reshape(-1))
    last = float(num_frames - 1)
    d = d[(d > 0) & (d < last)]
    grid, is_beat = _beat_grid(np.asarray(music_frames, np.float64).reshape(-1), half_beats)
    keep = (grid > 0) & (grid < last)
    grid, is_beat = grid[keep], is_beat[keep]
    empty = (np.zeros(0), np.zeros(0), np.zeros(0, bool))
    if not len(d) or not len(grid) or last <= 0:
        return empty
    # Every candidate pair (dance beat i, grid point j), ordered by grid time then dance.
    gi, di = np.nonzero(np.abs(grid[:, None] - d[None, :]) <= max_shift)
    if not len(gi):
        return empty
    sg, sd = grid[gi], d[di]  # (N,) output frame, source frame of each pair
    reward = np.where(is_beat[gi], 1.0, half_reward)
    weight = distortion / fps
    log_lo, log_hi = math.log(lo), math.log(hi)

    def step_cost(dg, dd):  # NaN-safe: dg > 0 and dd > 0 wherever the result is used
        ok = (dg > 0) & (dd > 0)
        r = np.log(np.where(ok, dd, 1.0) / np.where(ok, dg, 1.0))
        ok &= (r >= log_lo - 1e-12) & (r <= log_hi + 1e-12)
        return np.where(ok, weight * dg * r * r, np.inf)

    horizon = _HORIZON_S * fps
    n = len(sg)
    best = np.full(n, -np.inf)
    prev = np.full(n, -1)  # -1: from the start (0, 0)
    first = np.searchsorted(sg, sg - horizon, side="left")
    for k in range(n):
        score = reward[k] - step_cost(sg[k], sd[k])  # from the start
        p = np.arange(first[k], k)
        if len(p):
            # A predecessor is earlier on both axes (one-to-one, monotone).
            cand = best[p] - step_cost(sg[k] - sg[p], sd[k] - sd[p])
            cand = np.where((gi[p] < gi[k]) & (di[p] < di[k]), cand, -np.inf)
            m = int(np.argmax(cand))
            if cand[m] + reward[k] > score:
                score, prev[k] = cand[m] + reward[k], p[m]
        best[k] = score
    # Into the end (T-1, T-1); from the start straight to the end costs nothing.
    finish = best - step_cost(last - sg, last - sd)
    k = int(np.argmax(finish))
    if not finish[k] > 0.0:
        return empty
    chain = []
    while k >= 0:
        chain.append(k)
        k = prev[k]
    chain = np.asarray(chain[::-1])
    return sd[chain], sg[chain], is_beat[gi[chain]]


def _time_map(src: np.ndarray, out: np.ndarray, on_beat: np.ndarray, num_frames: int,
              lo: float, hi: float) -> tuple[np.ndarray, np.ndarray]:
    """The source frame played at each output frame, ``(T,)``, and which pairs it keeps.

    A cubic spline through ``(0, 0)``, the pairs ``(out, src)`` and ``(T-1, T-1)``, played
    at normal speed at both ends: the smoothest map through them (least squared second
    derivative), so that the speed-up changes gradually, and is nearly constant across each
    matched beat (a dance beat lands where its pair says only if the speed around it is
    even: a faster side would pull the stop towards the slower). Where its slope leaves
    ``[lo, hi]`` (the pairs' straight stretches keep within, a spline may swing past), a
    pair next to the stretch is dropped (a half beat before a beat, else the one at the
    sharper turn of speed) and the spline fitted again, until it keeps within.
    """
    last = float(num_frames - 1)
    keep = np.ones(len(src), bool)
    fine = np.linspace(0.0, last, 4 * (num_frames - 1) + 1)  # quarter frames
    while True:
        knots_out = np.concatenate([[0.0], out[keep], [last]])
        knots_src = np.concatenate([[0.0], src[keep], [last]])
        spline = scipy.interpolate.CubicSpline(knots_out, knots_src,
                                               bc_type=((1, 1.0), (1, 1.0)))
        slope = spline(fine, 1)
        bad = (slope < lo - 1e-9) | (slope > hi + 1e-9)
        if not bad.any():
            break
        stretch = np.unique(np.searchsorted(knots_out, fine[bad], side="right") - 1)
        stretch = np.minimum(stretch, len(knots_out) - 2)
        log_s = np.log(np.diff(knots_src) / np.diff(knots_out))  # per straight stretch
        turn = np.concatenate([[0.0], np.abs(np.diff(log_s)), [0.0]])  # per knot
        kept = np.flatnonzero(keep)
        is_beat = np.concatenate([[True], on_beat[kept], [True]])  # per knot
        inner = len(knots_out) - 1  # knots 1 .. inner - 1 are the kept pairs
        drop: list[int] = []  # knots; never two neighbours in one round
        for j in stretch:  # between knots j and j + 1
            options = [k for k in (j, j + 1) if 0 < k < inner and not (
                drop and abs(drop[-1] - k) <= 1)]
            if options:
                drop.append(min(options, key=lambda k: (bool(is_beat[k]), -turn[k])))
        if not drop:  # an end's stretch alone cannot swing past: it is straight enough
            break
        drop_arr = kept[np.asarray(drop) - 1]
        keep[drop_arr] = False
    tau = np.clip(spline(np.arange(num_frames, dtype=np.float64)), 0.0, last)
    return tau, keep


def _catmull_rom(q_before, q0, q1, q_after, t):
    """Rotations at ``t (N,)`` in [0, 1] between ``q0`` and ``q1 (N, 4)``, with their
    neighbours ``q_before``, ``q_after``: a Catmull-Rom spline of the rotation vectors
    relative to ``q0`` (``q0 · exp(p(t))``; ``t = 0`` gives ``q0``, ``t = 1`` ``q1``).

    Slerp's four-point counterpart: slerp between two frames is a straight line through
    them, which averages away part of a fast movement (an 8% lower jerk over a warped dance
    of the bundled model, where this keeps within 2%). ``log`` takes the short way, so
    either sign of a neighbour gives the same rotation."""
    inv = quat.conj(q0)
    a, b, c = (quat.log(quat.mul(inv, x)) for x in (q_before, q1, q_after))
    t = t[..., None]
    # The Catmull-Rom polynomial through (a, 0, b, c) between its middle two points.
    p = 0.5 * ((b - a) * t + (2.0 * a + 4.0 * b - c) * t * t + (c - a - 3.0 * b)
               * t * t * t)
    return quat.mul(q0, quat.exp(p))


_catmull_rom_jit = jax.jit(_catmull_rom)


def _resample_at(quats: np.ndarray, root: np.ndarray | None, tau: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray | None]:
    """``quats (T, J, 4)`` (hemisphere-continuous) at the fractional source frames ``tau
    (T',)``, by :func:`_catmull_rom`, and ``root (T, R)`` interpolated linearly there."""
    n, num = quats.shape[:2]
    i0 = np.minimum(np.floor(tau).astype(np.int64), max(n - 2, 0))
    i1 = np.minimum(i0 + 1, n - 1)
    frac = np.clip(tau - i0, 0.0, 1.0).astype(np.float32)
    q = np.empty((len(tau), num, 4), np.float32)
    block = max(shapes.MAX_ROWS // (4 * num), 1)  # frames at a time: bounded temporaries

    def rows(i):
        return quats[np.clip(i, 0, n - 1)].reshape(-1, 4)

    for start in range(0, len(tau), block):
        at = slice(start, start + block)
        q[at] = shapes.rowwise(_catmull_rom_jit, rows(i0[at] - 1), rows(i0[at]),
                               rows(i1[at]), rows(i0[at] + 2),
                               np.repeat(frac[at], num)).reshape(-1, num, 4)
    r = None
    if root is not None:
        r = (root[i0] + frac[:, None] * (root[i1] - root[i0])).astype(np.float32)
    return skeleton.make_continuous(q), r


def beat_sync(skel: skeleton.Skeleton, dance: Dance, music_beats, fps: float, *,
              speed_range=DEFAULT_SPEED_RANGE, max_shift_s: float = DEFAULT_MAX_SHIFT_S,
              half_beats: bool = True
              ) -> tuple[Dance, BeatSync]:
    """A dance re-timed so that its kinematic beats fall on the music's beats.

    Its beats are :func:`dancejax.motion.beats.motion_beats` of its joint positions (root pinned
    at the origin, as the evaluation measures them), refined to a fraction of a frame;
    :func:`match_beats` chooses which goes on which beat (or half beat) of
    ``music_beats``, each straight stretch between them within ``speed_range`` (the local
    speed-up: by default 0.8-1.25, so that nothing looks fast-forwarded or slowed down) and
    the dance no more than ``max_shift_s`` ahead of or behind the music; the time map is
    the smoothest curve through those pairs (a cubic spline, :func:`_time_map`: where it
    would leave ``speed_range`` a pair is left out rather than the motion distorted). The
    dance keeps its length: frame ``t`` plays source frame ``time_map[t]``, the rotations
    interpolated on the sphere (hemisphere-continuous, :func:`_catmull_rom`), the root
    output linearly, its velocities scaled by the local speed-up (the same path,
    re-timed). Dances of a batch: :func:`beat_sync_each`, each by its own song's beats.

    Args:
      skel: the dance's skeleton. dance: ``poses (T, J, 4)``, ``root (T, 5)`` or None.
      music_beats: ``(K,)`` the song's beats in seconds from the dance's first frame.
      fps: the dance's frame rate.

    Returns ``(the re-timed dance (same shapes), BeatSync)``. A dance with no beat to
    match (a still pose, a song without beats) comes back unchanged.
    """
    lo, hi = check_speed_range(speed_range)
    for name, v, least in (("max_shift_s", max_shift_s, 0.0), ("fps", fps, 1e-9)):
        if not (isinstance(v, (int, float, np.number)) and math.isfinite(v) and v >= least):
            raise SampleError(f"beat sync: {name} must be a number >= {least:g}, got {v!r}")
    q = np.asarray(dance.poses, np.float32)
    if q.ndim != 3 or q.shape[1:] != (skel.num_joints, 4) or q.shape[0] < 1:
        raise ValueError(f"poses: expected (T >= 1, {skel.num_joints}, 4), got {q.shape}")
    root = None if dance.root is None else np.asarray(dance.root, np.float32)
    if root is not None and (root.ndim != 2 or len(root) != len(q)):
        raise ValueError(f"root: expected ({len(q)}, R), got {root.shape}")
    music = np.asarray(music_beats, np.float64).reshape(-1)
    n = len(q)
    in_song = int(np.sum((music >= 0) & (music < n / fps)))
    found = beats.motion_beats(skeleton.positions(skel, np.zeros((n, 3), np.float32), q),
                               fps, subframe=True) * fps  # frames
    src, out, on_beat = match_beats(found, music * fps, n, speed_range=(lo, hi),
                                    max_shift=max_shift_s * fps, half_beats=half_beats,
                                    fps=fps)
    tau, keep = _time_map(src, out, on_beat, n, lo, hi) if len(src) else (None, None)
    if keep is None or not keep.any():  # nothing to match: the dance as it is
        return dance, BeatSync(len(found), in_song, 0, 0, 1.0, 1.0,
                               np.arange(n, dtype=np.float64), np.zeros((0, 2)))
    src, out, on_beat = src[keep], out[keep], on_beat[keep]
    slope = np.diff(tau) if n > 1 else np.ones(1)
    q_out, r_out = _resample_at(skeleton.make_continuous(q), root, tau)
    if r_out is not None:  # velocities per second of the dance: played faster, faster
        speedup = np.concatenate([slope[:1], 0.5 * (slope[1:] + slope[:-1]), slope[-1:]]
                                 ) if n > 2 else np.ones(n)
        r_out[:, :2] *= speedup[:n, None].astype(np.float32)
    figures = BeatSync(len(found), in_song, int(on_beat.sum()), int((~on_beat).sum()),
                       float(slope.max()), float(slope.min()), tau,
                       np.stack([src, out], axis=1) / fps)
    return Dance(q_out, r_out), figures


def beat_sync_each(skel: skeleton.Skeleton, dances: Sequence[Dance],
                   music_beats: Sequence, fps: float, **kwargs
                   ) -> list[tuple[Dance, BeatSync]]:
    """:func:`beat_sync` of every dance of a batch by its own song's beats
    (``music_beats[i]`` for ``dances[i]``)."""
    if len(dances) != len(music_beats):
        raise ValueError(f"{len(dances)} dances but {len(music_beats)} songs' beats")
    return [beat_sync(skel, d, b, fps, **kwargs) for d, b in zip(dances, music_beats)]
