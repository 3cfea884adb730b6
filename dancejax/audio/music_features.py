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

Live, the compact features are streamed (:class:`CompactStream`, what the live
:class:`dancejax.dancing.dancer.Dancer` hears): the mel, onset and chroma columns from the STFT
frames as they complete (each needs only its own STFT frames and the one before: frame
``t`` waits for the samples up to ~61 ms past its chunk, as the STFT does), and the beat
columns from :class:`CausalBeats`, a tracker over the music heard so far
(:mod:`dancejax.audio.beat_tracker`) instead of librosa's whole-song beats. Its offline form,
``CompactFeatures(y, fps, beats="causal")`` (``feature_stream(..., beats="causal")``),
gives the same rows from a whole song.
"""

from __future__ import annotations

import functools
import math
import os

import numpy as np

from dancejax.core.config import AUDIO_FEATURES as KINDS
from dancejax.audio import beat_tracker, decode, numba_cache, rhythm, stft as stft_lib

__all__ = ["COMPACT_DIM", "KINDS", "CausalBeats", "CompactFeatures", "CompactStream",
           "feature_dim", "feature_stream", "features"]

N_MELS = 64
N_CHROMA = 12
COMPACT_DIM = N_MELS + 1 + N_CHROMA + 3  # 80
FEATURE_VERSION = 2  # part of the feature cache key: bump when the compact values change (2: the
# chroma a product per frame)
_TRACK_BLOCK = 512  # frames of STFT per block when the causal beats run over a whole song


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


def _columns(mags: np.ndarray, before: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                            np.ndarray]:
    """The 77 spectral columns of ``n`` frames from their STFT magnitudes ``mags (n, 6,
    1025)`` float32 and ``before (64,)``, ``log1p(mel)`` of the STFT frame before them
    (zeros before the song) -> ``(columns (n, 77), rises (n, 6), last (64,))``: rises the
    onset strength of each STFT frame (the frame's flux is their sum), last the
    ``log1p(mel)`` of the last STFT frame, the next call's ``before``. Each frame's values
    are computed alone (stacks of ``(6, 1025) @ (1025, 64)`` and ``(1, 1025) @ (1025, 12)``
    products), so any split of a song into calls gives the same columns, bit for bit (one
    ``(n, 1025) @ (1025, 12)`` product would round by ``n``: the live dance would then
    depend on its block sizes)."""
    mel_w, chroma_w = _filterbanks()
    n = len(mags)
    mel = mags @ mel_w  # (n, 6, 64)
    log_mel = np.log1p(mel).reshape(-1, N_MELS)
    rise = np.maximum(np.diff(log_mel, axis=0, prepend=before[None]), 0.0).sum(axis=1)
    rises = rise.reshape(n, stft_lib.STFT_PER_FRAME)
    flux = rises.sum(axis=1)
    chroma = (mags.mean(axis=1)[:, None, :] @ chroma_w)[:, 0]  # (n, 1, 1025) @: per frame
    cols = [mel.mean(axis=1), flux[:, None], chroma]
    return np.concatenate(cols, axis=1), rises, log_mel[-1]


class CompactFeatures(stft_lib.BlockFeatures):
    """The ``(T, 80)`` compact features of a 16 kHz signal (module docstring), computed
    when sliced (:class:`dancejax.audio.stft.BlockFeatures`), like the STFT they are made from.
    The beats are found once, at construction: ``beats="song"`` librosa's beat tracker
    over the whole song (what a model is trained on and ``sample.py`` hears), ``"causal"``
    the live dancer's :class:`CausalBeats` run over the song frame by frame (what
    :class:`CompactStream` gives, the offline form of the live path)."""

    def __init__(self, y: np.ndarray, fps: float, name: str = "<samples>",
                 dtype=np.float32, beats: str = "song"):
        self._stft = stft_lib.SongFeatures(y, fps, name, np.float32)
        if beats == "song":
            self._beats = _beat_columns(self._stft.samples, fps)
        elif beats == "causal":
            self._beats = _causal_beat_columns(self._stft, fps)
        else:
            raise ValueError(f"beats must be 'song' or 'causal', got {beats!r}")
        self.dtype = np.dtype(dtype)
        self.shape = (len(self._stft), COMPACT_DIM)

    def _block(self, t0: int, t1: int) -> np.ndarray:
        """Frames ``[t0, t1)`` as float32 ``(t1 - t0, 80)``."""
        lo = max(t0 - 1, 0)  # the previous chunk's last STFT frame starts the flux
        mags = self._stft[lo:t1].reshape(t1 - lo, stft_lib.STFT_PER_FRAME, stft_lib.N_BINS)
        cols, _, _ = _columns(mags, np.zeros(N_MELS, np.float32))
        return np.concatenate([cols, self._beats[lo:t1]], axis=1)[t0 - lo:]


def _rise_times(fps: float, t0: int, t1: int) -> tuple[np.ndarray, np.ndarray]:
    """Frames ``[t0, t1)`` -> ``(stamps (n, 6), starts (n,))`` seconds: each STFT frame's
    rise stamped with its window's leading edge (centre + 1024 samples: where a sound that
    starts the rise has arrived, as ``librosa.onset.onset_strength`` shifts its envelope
    by half a window), and each motion frame's start (its chunk's first sample)."""
    t = np.arange(t0, t1 + 1, dtype=np.float64)  # stft.frame_bounds' rule, from t0 on
    bounds = np.floor(t * decode.SAMPLE_RATE / fps + 0.5).astype(np.int64)
    centres = stft_lib.stft_centres(bounds)  # (n, 6)
    sr = float(decode.SAMPLE_RATE)
    return (centres + stft_lib.N_FFT // 2) / sr, bounds[:-1] / sr


class CausalBeats:
    """The live dancer's beat columns: :class:`dancejax.audio.beat_tracker.BeatTracker` on the
    compact features' own onsets (each STFT frame's rise, 6 a motion frame), read at each
    frame's start: ``1 + sin``, ``1 + cos`` of the phase and the tempo, as the song's
    columns (:func:`_beat_columns`). The very first STFT frame's rise (against the
    silence before the song: all of its level) is not an onset and is not fed."""

    def __init__(self, fps: float):
        self.fps = float(fps)
        self.tracker = beat_tracker.BeatTracker(stft_lib.STFT_PER_FRAME * self.fps)
        self.frames = 0

    def push(self, rises: np.ndarray) -> np.ndarray:
        """The rises of the next ``n`` frames ``(n, 6)`` -> their columns ``(n, 3)``."""
        n = len(rises)
        stamps, starts = _rise_times(self.fps, self.frames, self.frames + n)
        out = np.zeros((n, 3), np.float64)
        for i in range(n):
            x = rises[i]
            if self.frames + i == 0:
                x = np.concatenate([[0.0], x[1:]])
            phase, tempo = self.tracker.step(x, stamps[i], starts[i])
            angle = 2.0 * np.pi * phase
            out[i] = 1.0 + math.sin(angle), 1.0 + math.cos(angle), tempo
        self.frames += n
        return out.astype(np.float32)


def _causal_beat_columns(stft: stft_lib.SongFeatures, fps: float) -> np.ndarray:
    """``(T, 3)`` float32: :class:`CausalBeats` over the whole song, frame by frame."""
    beats, before = CausalBeats(fps), np.zeros(N_MELS, np.float32)
    out = []
    for b0 in range(0, len(stft), _TRACK_BLOCK):
        b1 = min(b0 + _TRACK_BLOCK, len(stft))
        mags = stft[b0:b1].reshape(b1 - b0, stft_lib.STFT_PER_FRAME, stft_lib.N_BINS)
        _, rises, before = _columns(mags, before)
        out.append(beats.push(rises))
    return np.concatenate(out)


class CompactStream:
    """The compact features of a 16 kHz signal that arrives a block at a time, as the live
    dancer hears them: the STFT frames of :class:`dancejax.audio.stft.StreamFeatures` (the
    same rows as offline), their mel, onset and chroma columns (those of
    :class:`CompactFeatures`, bit for bit)
    and :class:`CausalBeats`' beat columns. ``CompactFeatures(y, fps, beats="causal")`` of
    the whole signal is its offline form. :meth:`push`, :meth:`finish` and
    :attr:`received` as the STFT stream's, rows ``(k, 80)``."""

    def __init__(self, fps: float = 30.0):
        _filterbanks()  # librosa's import and filters now (seconds), not on the first frame
        self._stft = stft_lib.StreamFeatures(fps)
        self._before = np.zeros(N_MELS, np.float32)
        self._beats = CausalBeats(self._stft.fps)

    @property
    def received(self) -> int:
        """Samples pushed so far."""
        return self._stft.received

    def push(self, y16) -> np.ndarray:
        """The next samples ``(n,)`` at 16 kHz -> the frames now complete ``(k, 80)``."""
        return self._rows(self._stft.push(y16))

    def finish(self) -> np.ndarray:
        """The signal has ended: its remaining frames ``(k, 80)``."""
        return self._rows(self._stft.finish())

    def _rows(self, spectra: np.ndarray) -> np.ndarray:
        if len(spectra) == 0:
            return np.zeros((0, COMPACT_DIM), np.float32)
        mags = spectra.reshape(len(spectra), stft_lib.STFT_PER_FRAME, stft_lib.N_BINS)
        cols, rises, self._before = _columns(mags, self._before)
        return np.concatenate([cols, self._beats.push(rises)], axis=1)


def feature_stream(path, fps: float = 30.0, dtype=np.float32, kind: str = "stft",
                   beats: str = "song"):
    """The features of ``kind`` of the song at ``path``, computed when sliced (decoded now;
    a silent song warns, as :func:`dancejax.audio.stft.feature_stream`); ``beats``: the compact
    features' beat columns, ``"song"`` (librosa's, the whole song's) or ``"causal"`` (the
    live dancer's: :class:`CompactFeatures`)."""
    feature_dim(kind)  # checks the kind
    if kind == "stft":
        return stft_lib.feature_stream(path, fps, dtype)
    stft = stft_lib.feature_stream(path, fps, np.float32)  # decodes; warns if silent
    return CompactFeatures(stft.samples, fps, os.fspath(path), dtype, beats)


def features(path, fps: float = 30.0, kind: str = "stft") -> np.ndarray:
    """``(T, feature_dim(kind))`` float32 features of the song at ``path``, whole."""
    return np.asarray(feature_stream(path, fps, np.float32, kind))
