"""The music features a model hears, by kind (``Config.audio_features``).

- ``"stft"``: the thesis's 1025 x 6 STFT magnitudes per motion frame (6150 values;
  :class:`dancejax.audio.stft.SongFeatures`).
- ``"compact"``: 80 values per motion frame, made from the *same* six STFT frames of each
  motion frame's chunk (so aligned to the motion exactly as the STFT chunks are), plus the
  song's beats:

  ====================  =====  ==========================================================
  values                count  what
  ====================  =====  ==========================================================
  mel envelope          64     the chunk's mean STFT magnitude through a 64-band mel
                               filterbank (librosa's, Slaney), 0-8 kHz
  onset strength        1      spectral flux: the rise of ``log1p(mel)`` from each STFT
                               frame to the next, summed over bands and the chunk's six
                               frames (the first frame against the previous chunk's last)
  chroma                12     the chunk's mean magnitude through librosa's chroma
                               filterbank (pitch classes, A440 tuning)
  beat phase            2      ``1 + sin(2 pi phase)``, ``1 + cos(2 pi phase)``, phase in
                               [0, 1) between the song's beats
                               (:func:`dancejax.audio.rhythm.beat_phase`)
  tempo                 1      beats per second (1 / the median beat interval; 0 where
                               fewer than two beats are found)
  ====================  =====  ==========================================================

  Every value is >= 0, so both kinds are normalised the same way (log1p, then z-scores
  with the training statistics: :func:`dancejax.nn.stats.normalize_audio`).

Both kinds are computed a block of frames at a time when sliced (``x[t0:t1]``), identical
to the same rows of the whole array, so a long song never holds all its features.
"""

from __future__ import annotations

import functools
import os

import numpy as np

from dancejax.core.config import AUDIO_FEATURES as KINDS
from dancejax.audio import decode, numba_cache, rhythm, stft as stft_lib

__all__ = ["COMPACT_DIM", "KINDS", "CompactFeatures", "feature_dim", "feature_stream",
           "features"]

N_MELS = 64
N_CHROMA = 12
COMPACT_DIM = N_MELS + 1 + N_CHROMA + 3  # 80
FEATURE_VERSION = 1  # part of the feature cache key: bump when the compact values change


def feature_dim(kind: str) -> int:
    """Values per motion frame of ``kind``: 6150 (stft) or 80 (compact)."""
    if kind not in KINDS:
        raise ValueError(f"unknown audio features {kind!r}; choose one of {', '.join(KINDS)}")
    return stft_lib.FEATURE_DIM if kind == "stft" else COMPACT_DIM


@functools.cache
def _filterbanks() -> tuple[np.ndarray, np.ndarray]:
    """``(mel (1025, 64), chroma (1025, 12))`` float32: librosa's, transposed for ``x @ W``."""
    librosa = numba_cache.librosa()
    mel = librosa.filters.mel(sr=decode.SAMPLE_RATE, n_fft=stft_lib.N_FFT, n_mels=N_MELS)
    chroma = librosa.filters.chroma(sr=decode.SAMPLE_RATE, n_fft=stft_lib.N_FFT,
                                    n_chroma=N_CHROMA, tuning=0.0)
    return (np.ascontiguousarray(mel.T, np.float32), np.ascontiguousarray(chroma.T, np.float32))


def _beat_columns(y: np.ndarray, fps: float) -> np.ndarray:
    """``(T, 3)`` float32: ``1 + sin``, ``1 + cos`` of the beat phase, and the tempo."""
    phase = rhythm.beat_phase(y, fps).astype(np.float64)
    beats = rhythm.beat_times(y)
    tempo = 1.0 / float(np.median(np.diff(beats))) if len(beats) >= 2 else 0.0
    angle = 2.0 * np.pi * phase
    return np.stack([1.0 + np.sin(angle), 1.0 + np.cos(angle),
                     np.full_like(phase, tempo)], axis=1).astype(np.float32)


class CompactFeatures(stft_lib.BlockFeatures):
    """The ``(T, 80)`` compact features of a 16 kHz signal (module docstring), computed
    when sliced (:class:`dancejax.audio.stft.BlockFeatures`), like the STFT they are made from.
    The beats are found once, at construction (librosa's beat tracker over the whole
    song)."""

    def __init__(self, y: np.ndarray, fps: float, name: str = "<samples>",
                 dtype=np.float32):
        self._stft = stft_lib.SongFeatures(y, fps, name, np.float32)
        self._beats = _beat_columns(self._stft.samples, fps)
        self.dtype = np.dtype(dtype)
        self.shape = (len(self._stft), COMPACT_DIM)

    def _block(self, t0: int, t1: int) -> np.ndarray:
        """Frames ``[t0, t1)`` as float32 ``(t1 - t0, 80)``."""
        mel_w, chroma_w = _filterbanks()
        lo = max(t0 - 1, 0)  # the previous chunk's last STFT frame starts the flux
        mags = self._stft[lo:t1].reshape(t1 - lo, stft_lib.STFT_PER_FRAME, stft_lib.N_BINS)
        mel = mags @ mel_w  # (n, 6, 64)
        log_mel = np.log1p(mel).reshape(-1, N_MELS)
        first = np.zeros((1, N_MELS), log_mel.dtype)  # frame 0's first rise: from silence
        rise = np.maximum(np.diff(log_mel, axis=0, prepend=first), 0.0).sum(axis=1)
        flux = rise.reshape(t1 - lo, stft_lib.STFT_PER_FRAME).sum(axis=1)
        mean_mag = mags.mean(axis=1)
        cols = [mel.mean(axis=1), flux[:, None], mean_mag @ chroma_w, self._beats[lo:t1]]
        return np.concatenate(cols, axis=1)[t0 - lo:]


def feature_stream(path, fps: float = 30.0, dtype=np.float32, kind: str = "stft"):
    """The features of ``kind`` of the song at ``path``, computed when sliced (decoded now;
    a silent song warns, as :func:`dancejax.audio.stft.feature_stream`)."""
    feature_dim(kind)  # checks the kind
    if kind == "stft":
        return stft_lib.feature_stream(path, fps, dtype)
    stft = stft_lib.feature_stream(path, fps, np.float32)  # decodes; warns if silent
    return CompactFeatures(stft.samples, fps, os.fspath(path), dtype)


def features(path, fps: float = 30.0, kind: str = "stft") -> np.ndarray:
    """``(T, feature_dim(kind))`` float32 features of the song at ``path``, whole."""
    return np.asarray(feature_stream(path, fps, np.float32, kind))
