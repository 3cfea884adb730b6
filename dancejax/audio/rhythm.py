"""The music's rhythm (librosa): onset strength, beats and the beat phase per motion frame."""

from __future__ import annotations

import numpy as np

from dancejax.audio import numba_cache
from dancejax.audio.decode import SAMPLE_RATE, prepare
from dancejax.audio.stft import check_fps, frame_bounds, frames_or_raise

ONSET_HOP = 160  # samples (10 ms at 16 kHz) between onset-envelope frames for the extras


def _onset_envelope(y: np.ndarray) -> np.ndarray:
    """``(N,)`` at 16 kHz -> librosa onset envelope, frame ``j`` at sample ``j * ONSET_HOP``."""
    librosa = numba_cache.librosa()

    env = librosa.onset.onset_strength(y=y, sr=SAMPLE_RATE, hop_length=ONSET_HOP)
    return np.asarray(env, dtype=np.float32)


def onset_strength(samples, fps: float = 30.0, *, sr: int = SAMPLE_RATE) -> np.ndarray:
    """Per-motion-frame onset strength: ``(N,)`` samples at ``sr`` -> ``(T,)`` float32 >= 0.

    librosa's onset envelope (spectral flux of the log-mel spectrogram, 10 ms hop); frame
    ``t`` takes the largest envelope value whose time lies in its chunk ``[s_t, s_{t+1})``
    (the nearest one if a chunk holds none). Same ``T`` as :func:`features_from_samples`.
    """
    fps = check_fps(fps)
    y = prepare(samples, sr, "<samples>")
    n_frames = frames_or_raise(y, fps, "<samples>")
    env = np.append(_onset_envelope(y), np.float32(0.0))  # sentinel so stop may equal len
    bounds = frame_bounds(n_frames, fps)
    start = np.minimum(-(-bounds[:-1] // ONSET_HOP), len(env) - 2)
    stop = np.minimum(np.maximum(-(-bounds[1:] // ONSET_HOP), start + 1), len(env) - 1)
    idx = np.stack([start, stop], axis=1).reshape(-1)
    return np.maximum.reduceat(env, idx)[::2].astype(np.float32)


def beat_times(samples, *, sr: int = SAMPLE_RATE) -> np.ndarray:
    """Beat times in seconds, ``(num_beats,)`` float64, from ``librosa.beat.beat_track``.

    Empty for audio with no detectable beat (silence).
    """
    librosa = numba_cache.librosa()

    y = prepare(samples, sr, "<samples>")
    env = _onset_envelope(y)
    _, beats = librosa.beat.beat_track(
        onset_envelope=env, sr=SAMPLE_RATE, hop_length=ONSET_HOP, units="time"
    )
    return np.asarray(beats, dtype=np.float64).reshape(-1)


def beat_phase(samples, fps: float = 30.0, *, sr: int = SAMPLE_RATE) -> np.ndarray:
    """Phase within the current beat at each motion frame: ``(T,)`` float32 in ``[0, 1)``.

    Frame ``t`` at time ``t / fps``: ``(time - b_i) / (b_{i+1} - b_i)`` between beats
    ``b_i <= time < b_{i+1}``; before the first and after the last beat the nearest beat
    period is extended. Zeros when fewer than two beats are found.
    """
    fps = check_fps(fps)
    y = prepare(samples, sr, "<samples>")
    n_frames = frames_or_raise(y, fps, "<samples>")
    beats = beat_times(y, sr=SAMPLE_RATE)
    if len(beats) < 2:
        return np.zeros(n_frames, dtype=np.float32)
    time = np.arange(n_frames, dtype=np.float64) / fps
    i = np.clip(np.searchsorted(beats, time, side="right") - 1, 0, len(beats) - 2)
    phase = np.mod((time - beats[i]) / (beats[i + 1] - beats[i]), 1.0)
    phase = phase.astype(np.float32)
    phase[phase >= 1.0] = 0.0  # float32 rounding of 0.99999999 wraps to the next beat
    return phase
