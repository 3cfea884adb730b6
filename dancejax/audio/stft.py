"""16 kHz audio (:mod:`dancejax.audio.decode`) -> STFT features aligned to motion frames,
for a whole song (:class:`SongFeatures`, computed a block at a time when sliced) or a
stream (:class:`StreamFeatures`). NumPy and SciPy only; no JAX.

The frame rule, stated once
---------------------------
A signal of ``N`` samples at ``SAMPLE_RATE`` (16 kHz) has ``T = floor(N / 16000 * fps)``
motion frames (:func:`num_frames`, exact rational arithmetic). Motion frame ``t`` owns the
audio chunk ``[s_t, s_{t+1})`` with ``s_t = round(t * 16000 / fps)`` (half up), computed
from the exact position of every frame (:func:`frame_bounds`), never by accumulating a
rounded hop, so a 10-minute song does not drift: ``s_T <= N`` always and
``|s_t - t * 16000 / fps| <= 0.5``.

Inside chunk ``t`` (length ``L_t = s_{t+1} - s_t``, 533 or 534 samples at 30 fps),
``STFT_PER_FRAME = 6`` STFT frames are centred at ``s_t + (k + 0.5) * L_t / 6``,
``k = 0..5`` (rounded half up to a whole sample), so the STFT hop is
``16000 / fps / 6`` samples: ~88.9 samples (5.6 ms) at 30 fps. Each STFT frame is the
``N_FFT = 2048`` samples ``[c - 1024, c + 1024)`` around its centre ``c``, multiplied by a
periodic Hann window; samples outside the signal are zeros. ``|rfft|`` gives
``N_BINS = 1025`` bins, bin ``j`` at ``j * 16000 / 2048`` Hz (7.8125 Hz apart).

Feature layout: frame-major, ``features[t].reshape(6, 1025)[k, j]`` is the magnitude of
bin ``j`` in STFT frame ``k`` of motion frame ``t``; ``FEATURE_DIM = 6 * 1025 = 6150``.

Values are raw magnitudes (no log, no normalisation; a sine of amplitude ``A`` centred on
a bin peaks at about ``512 * A``); :func:`dancejax.nn.stats.normalize_audio` normalises
them (log1p, then z-score with the training split's statistics).
"""

from __future__ import annotations

import math
import os
import warnings
from fractions import Fraction

import numpy as np
import scipy.fft

from dancejax.audio.decode import (AudioError, SAMPLE_RATE, SILENCE_PEAK, SilentAudioWarning, load,
                                   prepare)

N_FFT = 2048  # STFT frame length in samples (128 ms at 16 kHz)
STFT_PER_FRAME = 6  # STFT frames per motion frame
N_BINS = N_FFT // 2 + 1  # 1025 rfft bins
FEATURE_DIM = STFT_PER_FRAME * N_BINS  # 6150 values per motion frame
_BLOCK_FRAMES = 512  # motion frames per STFT block: bounds the scratch memory (~60 MB)
_WINDOW = (0.5 - 0.5 * np.cos(2.0 * np.pi * np.arange(N_FFT) / N_FFT)).astype(np.float32)


# --------------------------------------------------------------------------------------
# The frame rule
# --------------------------------------------------------------------------------------


def check_fps(fps: float) -> float:
    """``fps`` as a float in (0, SAMPLE_RATE]; ValueError otherwise."""
    fps = float(fps)
    if not (math.isfinite(fps) and 0.0 < fps <= SAMPLE_RATE):
        raise ValueError(f"fps must be a finite number in (0, {SAMPLE_RATE}], got {fps!r}")
    return fps


def num_frames(num_samples: int, sr: float = SAMPLE_RATE, fps: float = 30.0) -> int:
    """Number of whole motion frames in ``num_samples`` samples at ``sr`` Hz.

    ``T = floor(num_samples / sr * fps)``, computed exactly (``Fraction``), so that for
    example 600 s at 16 kHz and 30 fps is exactly 18000 frames. The one place this rule
    lives; everything else calls it.
    """
    num_samples = int(num_samples)
    if num_samples < 0:
        raise ValueError(f"num_samples must be >= 0, got {num_samples}")
    if not sr > 0:
        raise ValueError(f"sr must be > 0, got {sr!r}")
    fps = check_fps(fps)
    return math.floor(Fraction(num_samples) * Fraction(fps) / Fraction(sr))


def frame_bounds(n_frames: int, fps: float = 30.0, sr: int = SAMPLE_RATE) -> np.ndarray:
    """Chunk boundaries ``s``: ``(n_frames + 1,)`` int64, ``s_t = round(t * sr / fps)``.

    Rounded half up, each from its exact position (no accumulated hop). Motion frame
    ``t`` owns the samples ``[s[t], s[t + 1])``.
    """
    fps = check_fps(fps)
    t = np.arange(int(n_frames) + 1, dtype=np.float64)
    # t * sr is an exact integer in float64 (< 2**53), so the one division rounds once.
    return np.floor(t * sr / fps + 0.5).astype(np.int64)


def stft_centres(bounds: np.ndarray) -> np.ndarray:
    """``(T + 1,)`` chunk bounds -> ``(T, 6)`` int64 STFT frame centres (half-up rounding).

    ``c = floor(s_t + (2k + 1) * L_t / 12 + 1 / 2)`` in exact integer arithmetic.
    """
    start = bounds[:-1, None]
    length = np.diff(bounds)[:, None]
    odd = 2 * np.arange(STFT_PER_FRAME, dtype=np.int64) + 1
    den = 2 * STFT_PER_FRAME
    return (den * start + odd * length + den // 2) // den


def frames_or_raise(y: np.ndarray, fps: float, name: str) -> int:
    """The motion frames of 16 kHz samples ``y`` (:func:`num_frames`); AudioError naming
    ``name`` when there is not one."""
    n = num_frames(len(y), SAMPLE_RATE, fps)
    if n < 1:
        raise AudioError(
            f"{name}: audio is too short: {len(y)} samples at {SAMPLE_RATE} Hz "
            f"({1000 * len(y) / SAMPLE_RATE:.1f} ms) is less than one motion frame "
            f"({1000 / fps:.1f} ms at {fps:g} fps)"
        )
    return n


# --------------------------------------------------------------------------------------
# The features
# --------------------------------------------------------------------------------------


def features_from_samples(
    samples, sr: int = SAMPLE_RATE, fps: float = 30.0, *, name: str = "<samples>"
) -> np.ndarray:
    """STFT features of an in-memory signal: ``(N,)`` or ``(N, C)`` at ``sr`` -> ``(T, 6150)``.

    The signal is downmixed, resampled to 16 kHz (``N16 = ceil(N * 16000 / sr)``) and
    cut into ``T = num_frames(N16, 16000, fps)`` motion frames as the module docstring
    describes: 6 Hann-windowed 2048-sample STFT frames per motion frame, hop
    ``16000 / fps / 6`` (~88.9 samples at 30 fps), zeros outside the signal, raw
    ``|rfft|`` magnitudes in frame-major order ``(6, 1025).reshape(6150)``, float32.

    Works in blocks of 512 motion frames, so scratch memory stays ~60 MB whatever the
    length; the output itself is ``T * 6150 * 4`` bytes (443 MB for 10 min at 30 fps).
    Raises AudioError for empty, non-finite or shorter-than-one-frame audio (``name``
    goes in front of the message).
    """
    fps = check_fps(fps)
    y = prepare(samples, sr, name)
    return _stft_features(y, fps, name)


def features(path, fps: float = 30.0) -> np.ndarray:
    """``path`` -> ``(T, 6150)`` float32 STFT magnitudes, ``T = floor(N16 / 16000 * fps)``.

    ``load(path)`` followed by :func:`features_from_samples`; see there and the module
    docstring for the layout. Raises AudioError (naming the file) on every failure; warns
    with :class:`SilentAudioWarning` when the whole song is silent (the features are then
    zeros: usable, but there is nothing to follow).
    """
    return np.asarray(feature_stream(path, fps))


def feature_stream(path, fps: float = 30.0, dtype=np.float32) -> "SongFeatures":
    """:func:`features` of ``path`` as a :class:`SongFeatures`: the song is decoded now,
    its features computed a block at a time when sliced (``dtype``: float32, or float16
    as the feature cache keeps them), so a long song never holds its ``T * 6150`` values.
    Same errors and warning as :func:`features`."""
    path = os.fspath(path)
    fps = check_fps(fps)
    y = load(path)
    if not np.abs(y).max() >= SILENCE_PEAK:
        warnings.warn(f"{path}: audio is silent (peak below -80 dBFS); there is no music "
                      f"to dance to", SilentAudioWarning, stacklevel=2)
    return SongFeatures(y, fps, path, dtype)


class BlockFeatures:
    """Per-frame features computed a block of frames at a time when sliced: ``x[t0:t1]``
    is ``(t1 - t0, D)`` of ``self.dtype``, the same rows as the whole array
    (``np.asarray(x)``). Blocks lie on a fixed grid of ``_BLOCK_FRAMES`` frames, so any
    slice takes its rows from the very same computations as the whole array, bit for bit.
    A subclass sets ``shape (T, D)``, ``dtype`` and ``_block(b0, b1) -> (b1 - b0, D)``."""

    shape: tuple[int, int]
    dtype: np.dtype
    ndim = 2

    def __len__(self) -> int:
        return self.shape[0]

    def __getitem__(self, index) -> np.ndarray:
        name = type(self).__name__
        if not isinstance(index, slice):
            raise TypeError(f"{name} takes a slice of frames, e.g. x[t0:t1]")
        t0, t1, step = index.indices(self.shape[0])
        if step != 1:
            raise ValueError(f"{name} slices must be contiguous (step 1)")
        t1 = max(t1, t0)
        out = np.empty((t1 - t0, self.shape[1]), dtype=self.dtype)
        for b0 in range(t0 - t0 % _BLOCK_FRAMES, t1, _BLOCK_FRAMES):
            b1 = min(b0 + _BLOCK_FRAMES, self.shape[0])
            rows = self._block(b0, b1)
            a, b = max(t0, b0), min(t1, b1)
            out[a - t0:b - t0] = rows[a - b0:b - b0]
        return out

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        whole = self[:]
        return whole if dtype is None else whole.astype(dtype, copy=False)

    def _block(self, t0: int, t1: int) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError


class SongFeatures(BlockFeatures):
    """The ``(T, 6150)`` STFT features of a 16 kHz signal, computed when sliced
    (:class:`BlockFeatures`; each motion frame's six STFT frames depend only on the signal
    around them). It holds the signal (``4 * N`` bytes) and nothing per frame, so
    :func:`dancejax.dancing.generate.generate` can consume it chunk by chunk.
    """

    def __init__(self, y: np.ndarray, fps: float, name: str = "<samples>",
                 dtype=np.float32):
        self.samples = np.ascontiguousarray(y, dtype=np.float32)
        n_frames = frames_or_raise(self.samples, check_fps(fps), name)
        self._centres = stft_centres(frame_bounds(n_frames, fps))  # (T, 6)
        self.dtype = np.dtype(dtype)
        self.shape = (n_frames, FEATURE_DIM)

    def _block(self, t0: int, t1: int) -> np.ndarray:
        """Frames ``[t0, t1)`` as float32 ``(t1 - t0, 6150)``."""
        return _spectra(self.samples, 0, self._centres[t0:t1])


def _spectra(y: np.ndarray, y_start: int, centres: np.ndarray) -> np.ndarray:
    """``(n, 6)`` STFT centres (absolute sample positions) -> ``(n, 6150)`` float32 rows,
    from ``y``, the signal's samples from position ``y_start`` on; zeros outside ``y``.
    The one STFT of :class:`SongFeatures` and :class:`StreamFeatures`."""
    half = N_FFT // 2
    flat = centres.reshape(-1)
    # The frame with centre c covers y[c - 1024 : c + 1024]; zeros outside the signal.
    lo, hi = int(flat[0]) - half, int(flat[-1]) + half
    seg = np.zeros(hi - lo, dtype=np.float32)
    a, b = max(lo, y_start), min(hi, y_start + len(y))
    if b > a:
        seg[a - lo:b - lo] = y[a - y_start:b - y_start]
    windows = np.lib.stride_tricks.sliding_window_view(seg, N_FFT)  # a view, no copy
    frames = windows[flat - half - lo]  # (n * 6, 2048) copy
    frames *= _WINDOW
    spectrum = scipy.fft.rfft(frames, axis=-1, overwrite_x=True)  # (n * 6, 1025) c64
    return np.abs(spectrum).reshape(len(centres), FEATURE_DIM)


class StreamFeatures:
    """The STFT features of a 16 kHz signal that arrives a block at a time: the same rows
    as :class:`SongFeatures` of the whole signal.

    :meth:`push` takes the next samples and returns the frames now complete: frame ``t``
    needs the samples up to its last STFT frame's centre + 1024 (its chunk's end + ~980
    samples, 61 ms at 30 fps: the look-ahead). :meth:`finish` ends the signal and returns
    the rest, of the ``T = num_frames(N)`` frames the whole signal has (zeros past its
    end, as offline). It holds the samples from the oldest window still needed: ~2,100,
    whatever the length.
    """

    def __init__(self, fps: float = 30.0):
        self.fps = check_fps(fps)
        self._y = np.zeros(0, np.float32)
        self._pending: list[np.ndarray] = []  # pushed, not yet joined to self._y
        self._y_start = 0  # absolute position of self._y[0]
        self.received = 0  # samples pushed so far
        self.frames = 0  # frames returned so far
        self._need = self.needs(0)

    def _centres(self, t0: int, t1: int) -> np.ndarray:
        """``(t1 - t0, 6)`` centres of frames ``[t0, t1)`` (:func:`frame_bounds`' rule)."""
        t = np.arange(t0, t1 + 1, dtype=np.float64)
        bounds = np.floor(t * SAMPLE_RATE / self.fps + 0.5).astype(np.int64)
        return stft_centres(bounds)

    def needs(self, t: int) -> int:
        """Samples that must have arrived before frame ``t`` is complete: its last STFT
        frame's centre + 1024 (:func:`stft_centres`' rule, in Python integers)."""
        s0, s1 = (math.floor(k * SAMPLE_RATE / self.fps + 0.5) for k in (t, t + 1))
        den = 2 * STFT_PER_FRAME
        return (den * s0 + (den - 1) * (s1 - s0) + den // 2) // den + N_FFT // 2

    def push(self, y16) -> np.ndarray:
        """The next samples ``(n,)`` float32 at 16 kHz -> the frames now complete
        ``(k, 6150)`` float32 (``k`` may be 0)."""
        y16 = np.asarray(y16, np.float32).reshape(-1)
        self._pending.append(y16)
        self.received += len(y16)
        if self.received < self._need:
            return np.zeros((0, FEATURE_DIM), np.float32)
        per = SAMPLE_RATE / self.fps
        t1 = max(self.frames + 1, int((self.received - N_FFT // 2) / per) - 1)  # all ready
        while self.needs(t1) <= self.received:
            t1 += 1
        return self._emit(t1)
    def finish(self) -> np.ndarray:
        """The signal has ended: its remaining frames ``(k, 6150)`` (zeros past its end)."""
        return self._emit(num_frames(self.received, SAMPLE_RATE, self.fps))

    def _emit(self, t1: int) -> np.ndarray:
        t0 = self.frames
        if self._pending:
            self._y = np.concatenate([self._y, *self._pending])
            self._pending = []
        if t1 <= t0:
            return np.zeros((0, FEATURE_DIM), np.float32)
        rows = np.concatenate([_spectra(self._y, self._y_start, self._centres(b, min(b + 64, t1)))
                               for b in range(t0, t1, 64)])
        self.frames = t1
        keep = int(self._centres(t1, t1 + 1)[0, 0]) - N_FFT // 2  # the next window's start
        drop = min(max(keep - self._y_start, 0), len(self._y))
        self._y, self._y_start = self._y[drop:].copy(), self._y_start + drop
        self._need = self.needs(t1)
        return rows


def _stft_features(y: np.ndarray, fps: float, name: str) -> np.ndarray:
    """``(N,)`` float32 at 16 kHz -> ``(T, 6150)`` float32."""
    return SongFeatures(y, fps, name)[:]
