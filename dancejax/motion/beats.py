"""Rhythm: the beats of motion and of music, how well they align, and how to pair a
window of motion with music whose beats fall on its own.

Kinematic beats are the local minima of a dance's (smoothed) joint speed, after Bailando:
the moments a movement stops or turns. Music beats come from librosa's beat tracker
(:func:`dancejax.audio.rhythm.beat_times`). NumPy and SciPy only.

The corpus's motion was not danced to its music (CMU recorded none), so nothing in a clip
follows a song's beat; :func:`align` chooses, for a window of motion, where in a song and
how fast (within ±10%) to play it so that the song's beats land on the window's kinematic
beats. Training on such pairs is what can teach a model *when* to move.
"""

from __future__ import annotations

import numpy as np
import scipy.ndimage
import scipy.signal

__all__ = ["align", "beat_align_score", "joint_speed", "motion_beats"]

MAX_STRETCH = 0.1  # align: play the music at most 10% faster or slower


def joint_speed(pos, fps: float) -> np.ndarray:
    """Mean over joints of each joint's speed: ``(T, J, 3)`` -> ``(T - 1,)``, units/s.

    ``mean_j |p[t+1, j] - p[t, j]| * fps``.
    """
    pos = np.asarray(pos, np.float64)
    if pos.ndim != 3 or pos.shape[-1] != 3 or pos.shape[0] < 1:
        raise ValueError(f"pos: expected (T >= 1, J, 3), got {pos.shape}")
    return np.linalg.norm(np.diff(pos, axis=0), axis=-1).mean(axis=-1) * fps


def motion_beats(pos, fps: float, sigma_frames: float = 2.5, *,
                 subframe: bool = False) -> np.ndarray:
    """Kinematic beats in seconds: local minima of the Gaussian-smoothed joint speed.

    Bailando's ``calc_db``: mean joint speed (:func:`joint_speed`), smoothed with
    ``scipy.ndimage.gaussian_filter1d(sigma)``, beats at its strict local minima
    (``scipy.signal.argrelextrema(np.less)``). Bailando smooths with sigma 5 frames at
    60 fps; the default 2.5 frames at 30 fps is the same time (1/12 s). Speed sample ``k``
    lies between frames ``k`` and ``k + 1``: its time is ``(k + 0.5) / fps``. With
    ``subframe`` each beat moves to the bottom of the parabola through its sample and the
    two beside it (by at most half a frame): where the stop really is, between samples.
    ``(T, J, 3)`` -> ``(num_beats,)`` float64; empty for a still pose.
    """
    speed = joint_speed(pos, fps)
    if speed.shape[0] < 3:
        return np.zeros(0)
    smooth = scipy.ndimage.gaussian_filter1d(speed, sigma_frames)
    (idx,) = scipy.signal.argrelextrema(smooth, np.less)  # never the first or last sample
    at = idx.astype(np.float64)
    if subframe and len(idx):
        left, mid, right = smooth[idx - 1], smooth[idx], smooth[idx + 1]
        curve = left - 2.0 * mid + right  # > 0 at a strict minimum
        # NaN-safe: a flat bottom (curve 0) keeps the sample's own time.
        step = 0.5 * (left - right) / np.where(curve > 0, curve, 1.0)
        at += np.where(curve > 0, np.clip(step, -0.5, 0.5), 0.0)
    return (at + 0.5) / fps


def beat_align_score(music_beats_s, motion_beats_s, sigma_frames: float = 3.0,
                     fps: float = 30.0) -> float:
    """Bailando's Beat Align Score: ``1/|B_m| Σ_{b in B_m} exp(-min_{d in B_d} (b - d)² /
    (2 σ²))``, times in frames at ``fps``, ``σ = sigma_frames``.

    The mean runs over the **music** beats ``B_m`` (each looks for its nearest dance beat
    ``B_d``), exactly as Bailando's ``BA(music_beats, motion_beats)`` code does and as its
    paper's numbers were computed (the AIST++/FACT paper writes the sum over kinematic
    beats instead). In this direction a dance that moves on few of the music's beats
    scores low; a dance that stops (no dance beats) scores 0.

    Both arguments in seconds, any order. NaN when there is no music beat.
    """
    m = np.sort(np.asarray(music_beats_s, np.float64).reshape(-1)) * fps
    d = np.sort(np.asarray(motion_beats_s, np.float64).reshape(-1)) * fps
    if m.size == 0:
        return float("nan")
    if d.size == 0:
        return 0.0
    i = np.clip(np.searchsorted(d, m), 1, max(d.size - 1, 1))
    near = np.minimum(np.abs(m - d[i - 1]), np.abs(m - d[np.minimum(i, d.size - 1)]))
    return float(np.mean(np.exp(-near ** 2 / (2.0 * sigma_frames ** 2))))


def align(motion_beats_frames, music_beats_frames, length: int, music_frames: int,
          pick, *, max_stretch: float = MAX_STRETCH, tolerance: float = 1.0,
          rates: int = 21) -> tuple[float, float]:
    """Where and how fast to play a song under a window of motion so that their beats
    coincide: ``(offset, rate)``, the music frame under window frame ``t`` being
    ``offset + rate * t`` (looped over ``music_frames``).

    Args:
      motion_beats_frames: the window's kinematic beats, in frames from its start.
      music_beats_frames: the song's beats, in frames (at the motion's frame rate).
      length: the window's frames. music_frames: the song's frames.
      pick: two uniform numbers in [0, 1): where in the song to look (a stretch of about
        the window's length from ``pick[0]`` of the song), and the offset where there is
        nothing to align (``pick[1]`` of the song).
      max_stretch: the rate stays within ``1 ± max_stretch``; ``rates`` rates are tried.
      tolerance: frames within which two beats coincide.

    Every rate, and every way of putting one of the window's beats on one of the looked-at
    stretch's beats, is tried; the one under which most of the window's kinematic beats
    meet a music beat (within ``tolerance``) wins, ties going to the rate nearest 1. With
    no beat on either side the rate is 1.
    """
    m = np.sort(np.asarray(motion_beats_frames, np.float64).reshape(-1))
    b = np.sort(np.asarray(music_beats_frames, np.float64).reshape(-1))
    m = m[(m >= 0) & (m < length)]
    if len(m) == 0 or len(b) == 0:
        return float(pick[1] * music_frames), 1.0
    looped = np.concatenate([b - music_frames, b, b + music_frames])  # the song loops
    start = pick[0] * music_frames
    span = length * (1.0 + max_stretch)
    near = looped[(looped >= start) & (looped <= start + span)]
    if len(near) == 0:  # no beat in that stretch: the first one after it
        near = looped[looped >= start][:1]
    r = np.linspace(1.0 - max_stretch, 1.0 + max_stretch, rates)  # (R,)
    offsets = near[None, :, None] - m[None, None, :] * r[:, None, None]  # (R, J, I)
    # Where each of the window's beats falls in the music, for every candidate: (R, J, I, I),
    # and how far (in window frames) the nearest music beat is.
    at = offsets[..., None] + r[:, None, None, None] * m[None, None, None, :]
    i = np.clip(np.searchsorted(looped, at), 1, len(looped) - 1)
    nearest = np.minimum(np.abs(at - looped[i - 1]), np.abs(looped[i] - at))
    gap = nearest / r[:, None, None, None]
    hits = (gap <= tolerance).sum(axis=-1)  # (R, J, I) window beats met
    score = hits - 1e-3 * np.abs(np.log(r))[:, None, None]  # ties: the rate nearest 1
    k = np.unravel_index(int(np.argmax(score)), score.shape)
    return float(offsets[k] % music_frames), float(r[k[0]])
