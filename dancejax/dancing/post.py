"""Post-processing: a generated dance (quaternions, and a travelling model's root output)
in, a BVH :class:`dancejax.motion.bvh.Motion` out, as ``sample.py`` writes it. Pure functions
(the arrays in, new arrays out), shared by ``sample.py`` (:mod:`dancejax.dancing.sampling`), the
evaluation and the live dancer's settings.

* **Beat.** :func:`dancejax.dancing.beat_sync.beat_sync` re-times a generated dance
  (before all of the below) so that its kinematic beats fall on its song's beats.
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

import numpy as np
import scipy.interpolate
import scipy.signal

from dancejax.motion import bvh, ground, skeleton
from dancejax.formats import viz
from dancejax.nn.cell import ROOT_OUT
from dancejax.nn.stats import Stats, denormalize_root
from dancejax.dancing.settings import SampleError

__all__ = ["DEFAULT_CUTOFF_HZ", "DEFAULT_FILTER_ORDER", "FREEZE_DEG_S", "FREEZE_SECONDS",
           "check_filter", "continuous_euler", "frozen_after", "lowpass", "root_path",
           "to_motion"]

DEFAULT_CUTOFF_HZ = 6.0
DEFAULT_FILTER_ORDER = 2
FREEZE_DEG_S = 1.0  # mean joint angular speed below which a dance counts as standing still
FREEZE_SECONDS = 5.0  # ... for at least this long at the end of the song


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


def to_motion(skel: skeleton.Skeleton, stats: Stats, fps: float, quats, *,
              fps_out: float | None = None, filter_order: int = DEFAULT_FILTER_ORDER,
              cutoff: float = DEFAULT_CUTOFF_HZ, root=None, in_place: bool = False,
              lock_feet: bool = True) -> bvh.Motion:
    """Generated ``quats (T, J, 4)`` at the model's rate ``fps`` -> a BVH Motion of its
    training skeleton ``skel`` at ``fps_out`` (default ``fps``; 120 gives ``4 T`` frames
    from 30); ``stats`` are the model's training statistics (:class:`dancejax.nn.stats.Stats`).

    Hemisphere continuity; optional slerp resampling; Euler angles in each joint's own
    channel order, continuous in time (:func:`continuous_euler`); then :func:`lowpass`
    on every rotation channel.

    The root: with ``root (T, 5)``, a travelling model's root output
    (:class:`dancejax.dancing.generate.Dance`), the dancer travels: the root path is integrated from
    the predicted heading-frame velocity and height (:func:`root_path`, starting at the
    training clips' mean position and kept on the floor), low-pass filtered like the
    rotations, and, with ``lock_feet``, each foot the model says is planted is held where
    it was planted (:func:`dancejax.motion.ground.lock_feet`, two-bone IK on the legs, after the
    filter). Without ``root``, or with ``in_place``, the root stays at
    ``stats.root_mean``: the dancer dances on the spot.
    """
    fps_in = float(fps)
    fps_out = fps_in if fps_out is None else float(fps_out)
    if not (math.isfinite(fps_out) and fps_out > 0):
        raise SampleError(f"fps must be positive, got {fps_out!r}")
    check_filter(fps_out, filter_order, cutoff)
    q = np.asarray(quats, np.float32)
    num = skel.num_joints
    if q.ndim != 3 or q.shape[1:] != (num, 4) or q.shape[0] < 1:
        raise ValueError(f"quats: expected (T >= 1, {num}, 4), got {q.shape}")
    if not np.all(np.isfinite(q)):
        raise ValueError("quats: non-finite values")
    q = skeleton.make_continuous(q)
    travels = root is not None and not in_place
    if travels:
        root = np.asarray(root, np.float32)
        if root.shape != (len(q), ROOT_OUT):
            raise ValueError(f"root: expected ({len(q)}, {ROOT_OUT}), got {root.shape}")
        contacts = root[:, 3:] > 0.0  # logit > 0: more likely planted than not
        root = root_path(stats, fps_in, root, q)
    else:
        root = np.repeat(np.asarray(stats.root_mean, np.float32)[None], len(q), axis=0)
    if fps_out != fps_in:
        frames = max(1, math.floor(len(q) * fps_out / fps_in + 1e-9))
        root, q = skeleton.resample(root, q, fps_in, fps_out)
        if len(q) < frames:  # the last source frame's span: hold it
            pad = frames - len(q)
            root = np.concatenate([root, np.repeat(root[-1:], pad, axis=0)])
            q = np.concatenate([q, np.repeat(q[-1:], pad, axis=0)])
        root, q = root[:frames], q[:frames]
    motion = skeleton.pose_to_motion(skel, root, q, 1.0 / fps_out)
    values = continuous_euler(skel, motion.values)
    _lowpass_columns(values, _rotation_columns(skel), fps_out, cutoff, filter_order)
    if travels:
        _lowpass_columns(values, _root_position_columns(skel), fps_out, cutoff, filter_order)
    motion = dataclasses.replace(motion, values=values)
    if travels and lock_feet:
        steps = np.minimum((np.arange(motion.num_frames) * fps_in / fps_out).astype(int),
                           len(contacts) - 1)
        motion = _lock_planted_feet(skel, motion, contacts[steps])
    return motion


def root_path(stats: Stats, fps: float, root_out, quats) -> np.ndarray:
    """World root positions ``(T, 3)`` of a travelling model's root output ``(T, 5)`` and
    its poses ``(T, J, 4)`` at ``fps`` (their root rotations give the heading): the
    predicted velocity integrated from the training clips' mean root position
    (``stats.root_mean``), with the floor's pull (:func:`dancejax.motion.ground.integrate_root`),
    at the predicted height."""
    feat = denormalize_root(np.asarray(root_out)[:, :3], stats)
    return ground.integrate_root(feat, np.asarray(quats)[:, 0], fps,
                                 stats.root_mean).astype(np.float32)


def _root_position_columns(skel: skeleton.Skeleton) -> list[int]:
    sl = skel.channel_slices[0]
    return [sl.start + i for i, c in enumerate(skel.channels[0]) if c.endswith("position")]


def _lock_planted_feet(skel: skeleton.Skeleton, motion: bvh.Motion, contacts) -> bvh.Motion:
    """The motion with its planted feet held (``contacts (F, 2)``: left, right), Euler
    angles kept continuous; unchanged for a skeleton without named feet."""
    feet = ground.find_feet(skel.names)
    if feet is None:
        return motion
    root, q = skeleton.motion_to_pose(motion)
    pos = skeleton.positions(skel, root, q)
    chains = [ground.leg_chain(skel.parents, f) for f in feet]
    q = ground.lock_feet(skel.parents, q, pos, chains, contacts)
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


