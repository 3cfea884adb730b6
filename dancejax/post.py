"""Post-processing: a generated dance (quaternions, and a travelling model's root output)
in, a BVH :class:`dancejax.bvh.Motion` out, as ``sample.py`` writes it. Pure functions
(the arrays in, new arrays out), shared by ``sample.py`` (:mod:`dancejax.sample_lib`), the
evaluation and the live dancer's settings.

* **Beat.** :func:`beat_sync` re-times a generated dance (before all of the below) so
  that its kinematic beats fall on its song's beats, within 0.8-1.25x of its speed and
  half a second of its time, keeping its frame count (``sample.py --no-beat-sync``: off).
* **Filter.** ``filter_order`` (default 2) Butterworth low-pass at ``cutoff`` Hz (default
  6 Hz: dance motion lives well below that, the model's frame-to-frame jitter above),
  run forwards and backwards (``scipy.signal.sosfiltfilt``: zero phase, so no lag; the
  magnitude response is squared, -6 dB at the cutoff). ``cutoff=0`` turns it off. It
  acts on the continuous Euler angles, so a rotation through ±180° is no jump for it.
* **Continuity.** Hemisphere continuity of the quaternions; then Euler angles in each
  joint's own channel order, continuous in time (no ±180° or gimbal jumps).
* **Root.** A model that does not travel dances on the spot, at the training clips' mean
  root position; one that travels has its root path integrated and its planted feet held.
* **Frames.** ``fps_out=120`` slerps the model's ``T`` frames up to ``4 T``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import NamedTuple

import jax
import numpy as np
import scipy.interpolate
import scipy.signal

from dancejax import beats, bvh, checkpoint, data, floor, model, quat, shapes, skeleton, viz
from dancejax.errors import DancejaxError

__all__ = ["DEFAULT_CUTOFF_HZ", "DEFAULT_FILTER_ORDER", "DEFAULT_MAX_SHIFT_S",
           "DEFAULT_SPEED_RANGE", "FREEZE_DEG_S", "FREEZE_SECONDS", "BeatSync", "SampleError",
           "beat_sync", "beat_sync_each", "check_filter", "check_speed_range",
           "continuous_euler", "frozen_after", "lowpass", "match_beats", "root_path",
           "to_motion"]

DEFAULT_CUTOFF_HZ = 6.0
DEFAULT_FILTER_ORDER = 2
FREEZE_DEG_S = 1.0  # mean joint angular speed below which a dance counts as standing still
FREEZE_SECONDS = 5.0  # ... for at least this long at the end of the song


class SampleError(DancejaxError, ValueError):
    """Sampling cannot start or go on: a bad output path, setting, genre or song."""


def check_filter(fps: float, order: int, cutoff: float) -> None:
    """SampleError unless ``cutoff`` is 0 (off) or in (0, fps / 2) and ``order`` >= 0."""
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or order < 0:
        raise SampleError(f"filter order must be a non-negative integer, got {order!r}")
    if not (isinstance(cutoff, (int, float, np.number)) and math.isfinite(cutoff)
            and cutoff >= 0):
        raise SampleError(f"cutoff must be a non-negative number of Hz, got {cutoff!r}")
    if cutoff > 0 and order > 0 and cutoff >= fps / 2:
        raise SampleError(f"cutoff {cutoff:g} Hz must be below half the frame rate "
                          f"({fps / 2:g} Hz at {fps:g} fps); 0 turns the filter off")


def lowpass(x, fps: float, cutoff: float = DEFAULT_CUTOFF_HZ,
            order: int = DEFAULT_FILTER_ORDER) -> np.ndarray:
    """Zero-phase Butterworth low-pass along axis 0 of ``x (T, ...)``, float64.

    ``sosfiltfilt`` with odd extension at both ends; for clips shorter than its default
    padding the padding shrinks to ``T - 1`` frames. ``cutoff == 0``, ``order == 0`` or
    ``T < 2`` returns ``x`` unchanged.
    """
    x = np.asarray(x, np.float64)
    check_filter(fps, order, cutoff)
    if cutoff == 0 or order == 0 or x.shape[0] < 2:
        return x.copy()
    sos = scipy.signal.butter(order, cutoff, btype="low", fs=fps, output="sos")
    ntaps = 2 * len(sos) + 1 - min(int((sos[:, 2] == 0).sum()), int((sos[:, 5] == 0).sum()))
    padlen = min(3 * ntaps, x.shape[0] - 1)  # sosfiltfilt's default, or what fits
    return scipy.signal.sosfiltfilt(sos, x, axis=0, padlen=padlen)


def _lowpass_columns(values: np.ndarray, cols: Sequence[int], fps: float, cutoff: float,
                     order: int, block: int = 16) -> None:
    """:func:`lowpass` of ``values[:, cols]`` in place, ``block`` columns at a time (each
    column is filtered on its own, so this is the same as one call, with a sixth of the
    temporaries for a long dance)."""
    cols = list(cols)
    for i in range(0, len(cols), block):
        part = cols[i:i + block]
        values[:, part] = lowpass(values[:, part], fps, cutoff, order)


def _wrap(d: np.ndarray) -> np.ndarray:
    return np.remainder(d + 180.0, 360.0) - 180.0


def _continuous_triples(angles: np.ndarray) -> np.ndarray:
    """``(T, n, 3)`` Tait-Bryan angles (degrees) of n joints -> the same rotations as a
    path without jumps: per frame the solution (a, b, c) or (a+180, 180-b, c+180) nearest
    the previous frame's, then each channel unwrapped (period 360)."""
    alt = np.stack([angles[..., 0] + 180.0, 180.0 - angles[..., 1], angles[..., 2] + 180.0],
                   axis=-1)
    cand = np.stack([angles, alt])  # (2, T, n, 3)

    def dist(i, k):  # (T-1, n): from solution i at t-1 to solution k at t
        return np.sum(_wrap(cand[k, 1:] - cand[i, :-1]) ** 2, axis=-1)

    next_from_0 = (dist(0, 1) < dist(0, 0)).astype(np.int64)  # ties: stay
    next_from_1 = 1 - (dist(1, 0) < dist(1, 1)).astype(np.int64)
    # Frames where some branch would switch are rare (passes near gimbal lock); walk
    # only those, every other frame keeps the previous frame's branch.
    special = np.flatnonzero(((next_from_0 != 0) | (next_from_1 != 1)).any(axis=1))
    branch = np.zeros(angles.shape[:2], np.int64)
    state = np.zeros(angles.shape[1], np.int64)
    last = 0
    for r in special:
        branch[last:r + 1] = state
        state = np.where(state == 0, next_from_0[r], next_from_1[r])
        last = r + 1
    branch[last:] = state
    chosen = np.where(branch[..., None] == 1, alt, angles)
    return np.unwrap(chosen, period=360.0, axis=0)


def continuous_euler(skel: skeleton.Skeleton, values: np.ndarray) -> np.ndarray:
    """BVH channel values ``(F, C)`` with every joint's rotation channels made continuous
    in time (no ±360° steps, no gimbal flips); same rotations. A copy, float64."""
    values = np.array(values, np.float64)
    for j, (chans, sl) in enumerate(zip(skel.channels, skel.channel_slices)):
        cols = [sl.start + i for i, c in enumerate(chans) if c.endswith("rotation")]
        if len(cols) == 3:
            values[:, cols] = _continuous_triples(values[:, None, cols])[:, 0]
        elif cols:
            values[:, cols] = np.unwrap(values[:, cols], period=360.0, axis=0)
    return values


def _rotation_columns(skel: skeleton.Skeleton) -> list[int]:
    return [sl.start + i for chans, sl in zip(skel.channels, skel.channel_slices)
            for i, c in enumerate(chans) if c.endswith("rotation")]


def to_motion(loaded: checkpoint.Bundle, quats, *, fps_out: float | None = None,
              filter_order: int = DEFAULT_FILTER_ORDER, cutoff: float = DEFAULT_CUTOFF_HZ,
              root=None, in_place: bool = False, lock_feet: bool = True) -> bvh.Motion:
    """Generated ``quats (T, J, 4)`` at the model's rate -> a BVH Motion of the training
    skeleton at ``fps_out`` (default the model's rate; 120 gives ``4 T`` frames).

    Hemisphere continuity; optional slerp resampling; Euler angles in each joint's own
    channel order, continuous in time (:func:`continuous_euler`); then :func:`lowpass`
    on every rotation channel.

    The root: with ``root (T, 5)``, a travelling model's root output
    (:class:`dancejax.model.Dance`), the dancer travels: the root path is integrated from
    the predicted heading-frame velocity and height (:func:`root_path`, starting at the
    training clips' mean position and kept on the floor), low-pass filtered like the
    rotations, and, with ``lock_feet``, each foot the model says is planted is held where
    it was planted (:func:`dancejax.floor.lock_feet`, two-bone IK on the legs, after the
    filter). Without ``root``, or with ``in_place``, the root stays at
    ``stats.root_mean``: the dancer dances on the spot.
    """
    fps_in = float(loaded.config.fps)
    fps_out = fps_in if fps_out is None else float(fps_out)
    if not (math.isfinite(fps_out) and fps_out > 0):
        raise SampleError(f"fps must be positive, got {fps_out!r}")
    check_filter(fps_out, filter_order, cutoff)
    q = np.asarray(quats, np.float32)
    num = loaded.skeleton.num_joints
    if q.ndim != 3 or q.shape[1:] != (num, 4) or q.shape[0] < 1:
        raise ValueError(f"quats: expected (T >= 1, {num}, 4), got {q.shape}")
    if not np.all(np.isfinite(q)):
        raise ValueError("quats: non-finite values")
    q = skeleton.make_continuous(q)
    travels = root is not None and not in_place
    if travels:
        root = np.asarray(root, np.float32)
        if root.shape != (len(q), model.ROOT_OUT):
            raise ValueError(f"root: expected ({len(q)}, {model.ROOT_OUT}), got {root.shape}")
        contacts = root[:, 3:] > 0.0  # logit > 0: more likely planted than not
        root = root_path(loaded, root, q)
    else:
        root = np.repeat(np.asarray(loaded.stats.root_mean, np.float32)[None], len(q), axis=0)
    if fps_out != fps_in:
        frames = max(1, math.floor(len(q) * fps_out / fps_in + 1e-9))
        root, q = skeleton.resample(root, q, fps_in, fps_out)
        if len(q) < frames:  # the last source frame's span: hold it
            pad = frames - len(q)
            root = np.concatenate([root, np.repeat(root[-1:], pad, axis=0)])
            q = np.concatenate([q, np.repeat(q[-1:], pad, axis=0)])
        root, q = root[:frames], q[:frames]
    motion = skeleton.pose_to_motion(loaded.skeleton, root, q, 1.0 / fps_out)
    values = continuous_euler(loaded.skeleton, motion.values)
    _lowpass_columns(values, _rotation_columns(loaded.skeleton), fps_out, cutoff, filter_order)
    if travels:
        _lowpass_columns(values, _root_position_columns(loaded.skeleton), fps_out, cutoff,
                         filter_order)
    motion = dataclasses.replace(motion, values=values)
    if travels and lock_feet:
        steps = np.minimum((np.arange(motion.num_frames) * fps_in / fps_out).astype(int),
                           len(contacts) - 1)
        motion = _lock_planted_feet(loaded.skeleton, motion, contacts[steps])
    return motion


def root_path(loaded: checkpoint.Bundle, root_out, quats) -> np.ndarray:
    """World root positions ``(T, 3)`` of a travelling model's root output ``(T, 5)`` and
    its poses ``(T, J, 4)`` (their root rotations give the heading): the predicted
    velocity integrated from the training clips' mean root position, with the floor's pull
    (:func:`dancejax.floor.integrate_root`), at the predicted height."""
    feat = data.denormalize_root(np.asarray(root_out)[:, :3], loaded.stats)
    return floor.integrate_root(feat, np.asarray(quats)[:, 0], loaded.fps,
                                loaded.stats.root_mean).astype(np.float32)


def _root_position_columns(skel: skeleton.Skeleton) -> list[int]:
    sl = skel.channel_slices[0]
    return [sl.start + i for i, c in enumerate(skel.channels[0]) if c.endswith("position")]


def _lock_planted_feet(skel: skeleton.Skeleton, motion: bvh.Motion, contacts) -> bvh.Motion:
    """The motion with its planted feet held (``contacts (F, 2)``: left, right), Euler
    angles kept continuous; unchanged for a skeleton without named feet."""
    feet = floor.find_feet(skel.names)
    if feet is None:
        return motion
    root, q = skeleton.motion_to_pose(motion)
    pos = skeleton.positions(skel, root, q)
    chains = [floor.leg_chain(skel.parents, f) for f in feet]
    q = floor.lock_feet(skel.parents, q, pos, chains, contacts)
    locked = skeleton.pose_to_motion(skel, root, q, motion.frame_time)
    return dataclasses.replace(locked, values=continuous_euler(skel, locked.values))


def frozen_after(quats, fps: float, *, threshold: float = FREEZE_DEG_S,
                 min_seconds: float = FREEZE_SECONDS) -> float | None:
    """Seconds from which a dance stands still to its end (mean joint angular speed below
    ``threshold`` deg/s, 1-s moving average) if that lasts ``min_seconds`` or more; else
    None. A model that settles into a fixed pose shows up here."""
    q = np.asarray(quats)
    if len(q) < 3 or len(q) / fps < min_seconds:
        return None
    block = 1 << 14  # frames at a time, each block led by the last frame of the previous
    speed = np.concatenate([viz.angular_dynamics(q[s:s + block + 1], fps)[0].mean(axis=1)
                            for s in range(0, len(q) - 1, block)])  # (T-1,)
    width = max(1, int(round(fps)))
    smooth = np.convolve(speed, np.ones(width) / width, mode="same")
    moving = np.flatnonzero(smooth >= threshold)
    start = 0.0 if not len(moving) else (moving[-1] + 1) / fps
    return start if len(q) / fps - start >= min_seconds else None


# ----------------------------------------------------------------------------------------
# On the beat: re-time a dance so that its kinematic beats land on the music's beats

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


def beat_sync(skel: skeleton.Skeleton, dance: model.Dance, music_beats, fps: float, *,
              speed_range=DEFAULT_SPEED_RANGE, max_shift_s: float = DEFAULT_MAX_SHIFT_S,
              half_beats: bool = True
              ) -> tuple[model.Dance, BeatSync]:
    """A dance re-timed so that its kinematic beats fall on the music's beats.

    Its beats are :func:`dancejax.beats.motion_beats` of its joint positions (root pinned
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
    return model.Dance(q_out, r_out), figures


def beat_sync_each(skel: skeleton.Skeleton, dances: Sequence[model.Dance],
                   music_beats: Sequence, fps: float, **kwargs
                   ) -> list[tuple[model.Dance, BeatSync]]:
    """:func:`beat_sync` of every dance of a batch by its own song's beats
    (``music_beats[i]`` for ``dances[i]``)."""
    if len(dances) != len(music_beats):
        raise ValueError(f"{len(dances)} dances but {len(music_beats)} songs' beats")
    return [beat_sync(skel, d, b, fps, **kwargs) for d, b in zip(dances, music_beats)]
