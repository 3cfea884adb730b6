"""Audio in: any wav/flac/ogg/mp3 -> 16 kHz mono -> STFT features aligned to motion frames.

NumPy, SciPy, soundfile and soxr only at this floor (audioread lazily, for files libsndfile
cannot read; librosa lazily, through :mod:`dancejax.audio.numba_cache`, for the optional
onset/beat extras). No JAX.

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
a bin peaks at about ``512 * A``). The data module normalises them (log1p, then z-score
with corpus statistics).

Errors: every failure to turn a file into usable audio raises :class:`AudioError`, a
``ValueError`` whose one-line message starts with the file name.
"""

from __future__ import annotations

import math
import os
import shutil
import warnings
from fractions import Fraction

import numpy as np
import scipy.fft
import soundfile as sf
import soxr

from dancejax.audio import numba_cache
from dancejax.core.errors import DancejaxError

SAMPLE_RATE = 16000  # Hz; everything below works at this rate
N_FFT = 2048  # STFT frame length in samples (128 ms at 16 kHz)
STFT_PER_FRAME = 6  # STFT frames per motion frame
N_BINS = N_FFT // 2 + 1  # 1025 rfft bins
FEATURE_DIM = STFT_PER_FRAME * N_BINS  # 6150 values per motion frame

ONSET_HOP = 160  # samples (10 ms at 16 kHz) between onset-envelope frames for the extras

_BLOCK_FRAMES = 512  # motion frames per STFT block: bounds the scratch memory (~60 MB)
_NEEDS_FFMPEG = frozenset({".m4a", ".aac", ".mp4", ".m4b", ".3gp", ".wma", ".webm"})
_WINDOW = (0.5 - 0.5 * np.cos(2.0 * np.pi * np.arange(N_FFT) / N_FFT)).astype(np.float32)


SILENCE_PEAK = 1e-4  # a whole song whose peak stays below this (-80 dBFS) is silent


class AudioError(DancejaxError, ValueError):
    """Audio that cannot be used; the message is ``"<file>: <cause>"`` on one line."""


class SilentAudioWarning(UserWarning):
    """A song with no sound in it (digital silence): its features are all (near) zero."""


# --------------------------------------------------------------------------------------
# The frame rule
# --------------------------------------------------------------------------------------


def _check_fps(fps: float) -> float:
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
    fps = _check_fps(fps)
    return math.floor(Fraction(num_samples) * Fraction(fps) / Fraction(sr))


def frame_bounds(n_frames: int, fps: float = 30.0, sr: int = SAMPLE_RATE) -> np.ndarray:
    """Chunk boundaries ``s``: ``(n_frames + 1,)`` int64, ``s_t = round(t * sr / fps)``.

    Rounded half up, each from its exact position (no accumulated hop). Motion frame
    ``t`` owns the samples ``[s[t], s[t + 1])``.
    """
    fps = _check_fps(fps)
    t = np.arange(int(n_frames) + 1, dtype=np.float64)
    # t * sr is an exact integer in float64 (< 2**53), so the one division rounds once.
    return np.floor(t * sr / fps + 0.5).astype(np.int64)


def _stft_centres(bounds: np.ndarray) -> np.ndarray:
    """``(T + 1,)`` chunk bounds -> ``(T, 6)`` int64 STFT frame centres (half-up rounding).

    ``c = floor(s_t + (2k + 1) * L_t / 12 + 1 / 2)`` in exact integer arithmetic.
    """
    start = bounds[:-1, None]
    length = np.diff(bounds)[:, None]
    odd = 2 * np.arange(STFT_PER_FRAME, dtype=np.int64) + 1
    den = 2 * STFT_PER_FRAME
    return (den * start + odd * length + den // 2) // den


# --------------------------------------------------------------------------------------
# Decoding
# --------------------------------------------------------------------------------------


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    # soundfile says "Error opening '<path>': <reason>"; the path is already in front.
    if text.startswith("Error opening ") and ": " in text:
        text = text.split(": ", 1)[1]
    return text


def _decode_cause(reason: str) -> str:
    # libsndfile's mp3 reader reports unreadable data as "File does not exist or is not a
    # regular file"; _check_path has already shown that it is one, so drop the reason.
    if "does not exist" in reason or not reason:
        return "cannot decode audio (not a supported audio file)"
    return f"cannot decode audio (not a supported audio file: {reason.rstrip('.')})"


def _looks_like_text(head: bytes) -> bool:
    """Whether a file's first bytes are plain text. Every audio container starts with
    binary header bytes (RIFF sizes, ID3 versions, the OggS and fLaC block headers)."""
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError as e:
        if e.start < len(head) - 3:  # not just a character cut by the 512-byte limit
            return False
        text = head[:e.start].decode("utf-8")
    return all(c.isprintable() or c in "\t\r\n" for c in text)


def _check_path(path: str) -> None:
    if not os.path.exists(path):
        raise AudioError(f"{path}: no such file")
    if os.path.isdir(path):
        raise AudioError(f"{path}: is a directory, not an audio file")
    if os.path.getsize(path) == 0:
        raise AudioError(f"{path}: file is empty (0 bytes)")
    try:
        with open(path, "rb") as f:
            head = f.read(512)
    except OSError as exc:
        raise AudioError(f"{path}: cannot read ({exc.strerror or exc})") from None
    # Checked before any decoder sees it: libsndfile's mp3 decoder prints "Note: Illegal
    # Audio-MPEG-Header" lines straight to stderr for a text file named .mp3.
    if _looks_like_text(head):
        raise AudioError(f"{path}: is a text file, not audio")


def _needs_ffmpeg(path: str) -> bool:
    return os.path.splitext(path)[1].lower() in _NEEDS_FFMPEG and shutil.which("ffmpeg") is None


def _ffmpeg_error(path: str) -> AudioError:
    ext = os.path.splitext(path)[1].lower().lstrip(".")
    what = "m4a/aac" if ext in ("m4a", "aac", "mp4", "m4b", "3gp") else ext
    return AudioError(
        f"{path}: {what} needs ffmpeg, which is not installed; "
        "convert it to wav, flac, ogg or mp3"
    )


def downmix(y: np.ndarray) -> np.ndarray:
    """``(N, C)`` -> ``(N,)`` float32 mean of the channels (a loop: no (N, C) temporaries)."""
    out = np.array(y[:, 0], dtype=np.float32)
    for c in range(1, y.shape[1]):
        out += y[:, c]
    if y.shape[1] > 1:
        out *= np.float32(1.0 / y.shape[1])
    return out


def _audioread_decode(path: str) -> tuple[np.ndarray, int]:
    """``path`` through audioread -> ``((N,) float32 mono, native rate)``; its 16-bit
    samples scaled by 1/32768, as ``librosa.load`` does."""
    with warnings.catch_warnings():  # its stdlib readers (aifc, sunau) warn on import
        warnings.simplefilter("ignore")
        import audioread

        blocks = []
        with audioread.audio_open(path) as f:
            native_sr, channels = int(f.samplerate), int(f.channels)
            for buf in f:
                blocks.append(np.frombuffer(buf, "<i2"))
    y = np.concatenate(blocks) if blocks else np.zeros(0, "<i2")
    y = y[: len(y) - len(y) % max(channels, 1)].reshape(-1, max(channels, 1))
    return downmix(y.astype(np.float32) * np.float32(1.0 / 32768.0)), native_sr


def _decode(path: str, first: str | None = None) -> tuple[np.ndarray, int]:
    """File -> ``((N,) float32 mono, native sample rate)``; AudioError on any failure.

    ``first``: why soundfile could not open it, when :func:`load` has already tried."""
    if first is None:
        _check_path(path)
        try:
            y, native_sr = sf.read(path, dtype="float32", always_2d=True)
        except Exception as exc:  # noqa: BLE001 - soundfile raises several types
            first = _one_line(exc)
        else:
            return downmix(y), int(native_sr)
    if _needs_ffmpeg(path):
        raise _ffmpeg_error(path)
    # libsndfile could not read it; audioread (ffmpeg, gstreamer, or the stdlib readers:
    # what librosa.load falls back on, called directly so that decoding needs neither
    # librosa nor its numba functions) may. Anything it raises is still "cannot decode".
    try:
        y, native_sr = _audioread_decode(path)
    except Exception:  # noqa: BLE001 - audioread's backends raise many types
        raise AudioError(f"{path}: {_decode_cause(first)}") from None
    y = np.asarray(y, dtype=np.float32).reshape(-1)
    if y.size == 0 or not native_sr or native_sr <= 0:
        # ffmpeg "decodes" a header with no frames to 0 samples at 0 Hz.
        raise AudioError(f"{path}: audio is empty (0 samples)")
    return y, int(native_sr)


def _resample(y: np.ndarray, orig_sr: int, target_sr: int) -> np.ndarray:
    """``(N,)`` -> ``(ceil(N * target / orig),)`` float32, soxr high quality.

    The same resampler and output length as ``librosa.resample(res_type="soxr_hq")``,
    called directly: librosa's first call costs seconds of lazy imports.
    """
    if orig_sr == target_sr:
        return np.ascontiguousarray(y, dtype=np.float32)
    n_out = -(-len(y) * int(target_sr) // int(orig_sr))
    out = soxr.resample(np.ascontiguousarray(y, dtype=np.float32), orig_sr, target_sr, "HQ")
    out = np.asarray(out, dtype=np.float32).reshape(-1)
    if len(out) < n_out:
        out = np.pad(out, (0, n_out - len(out)))
    return out[:n_out]


def _prepare(samples, sr, name: str) -> np.ndarray:
    """Validate an in-memory signal and bring it to ``(N,)`` float32 at SAMPLE_RATE."""
    y = np.asarray(samples)
    if not np.issubdtype(y.dtype, np.number) or np.iscomplexobj(y):
        raise ValueError(f"{name}: samples must be real numbers, got dtype {y.dtype}")
    if y.ndim == 2:
        if y.shape[1] > 16:
            raise ValueError(
                f"{name}: expected (N,) or channels-last (N, C) samples, got shape {y.shape}; "
                "librosa's (C, N) needs a .T"
            )
        y = downmix(y) if y.shape[0] else np.zeros(0, np.float32)
    elif y.ndim != 1:
        raise ValueError(f"{name}: expected (N,) or (N, C) samples, got shape {y.shape}")
    if y.size == 0:
        raise AudioError(f"{name}: audio is empty")
    if not np.isfinite(y).all():
        raise AudioError(f"{name}: audio contains NaN or infinite samples")
    if not (isinstance(sr, (int, np.integer)) or float(sr).is_integer()) or sr <= 0:
        raise ValueError(f"{name}: sr must be a positive whole number of Hz, got {sr!r}")
    return _resample(y.astype(np.float32, copy=False), int(sr), SAMPLE_RATE)


def _frames_or_raise(y: np.ndarray, fps: float, name: str) -> int:
    n = num_frames(len(y), SAMPLE_RATE, fps)
    if n < 1:
        raise AudioError(
            f"{name}: audio is too short: {len(y)} samples at {SAMPLE_RATE} Hz "
            f"({1000 * len(y) / SAMPLE_RATE:.1f} ms) is less than one motion frame "
            f"({1000 / fps:.1f} ms at {fps:g} fps)"
        )
    return n


# --------------------------------------------------------------------------------------
# Public API
# --------------------------------------------------------------------------------------


def load(path, sr: int = SAMPLE_RATE) -> np.ndarray:
    """Decode ``path`` (wav, flac, ogg, mp3) to mono float32 at ``sr`` Hz: ``(N,)``.

    soundfile (libsndfile >= 1.1 reads all four) first, librosa/audioread as fallback;
    channels are averaged; resampled with soxr HQ to ``N = ceil(N_native * sr /
    native_sr)`` samples. m4a/aac need ffmpeg and fail with a message saying so.
    Raises AudioError (missing file, directory, empty file, undecodable, no samples,
    NaN samples).

    soundfile decodes in blocks that are downmixed and resampled as they come (soxr's
    stream gives the same samples as its one-shot call), so the memory held is the result
    and one block: a 67-minute song at 44.1 kHz stereo is 257 MB at 16 kHz, not the
    1.4 GB of its decoded samples.
    """
    path = os.fspath(path)
    _check_path(path)
    try:
        y = _stream_decode(path, int(sr))
    except _NotSoundfile as exc:
        first = exc.reason
    else:
        if y.size == 0:
            raise AudioError(f"{path}: audio is empty (0 samples)")
        return y
    y, native_sr = _decode(path, first)
    if y.size == 0:
        raise AudioError(f"{path}: audio is empty (0 samples)")
    if not np.isfinite(y).all():
        raise AudioError(f"{path}: audio contains NaN or infinite samples")
    return _resample(y, native_sr, int(sr))


class _NotSoundfile(Exception):
    """libsndfile cannot open the file (``reason``): try the fallback decoder."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


_DECODE_BLOCK = 1 << 18  # native samples per decoded block (~6 s at 44.1 kHz)


def _stream_decode(path: str, sr: int) -> np.ndarray:
    """soundfile's blocks -> downmix -> soxr stream: ``(N,)`` float32 at ``sr``."""
    try:
        f = sf.SoundFile(path)
    except Exception as exc:  # noqa: BLE001 - soundfile raises several types; all mean "no"
        raise _NotSoundfile(_one_line(exc)) from None
    with f:
        native_sr, channels = int(f.samplerate), int(f.channels)
        stream = None if native_sr == sr else soxr.ResampleStream(
            native_sr, sr, 1, dtype="float32", quality="HQ")
        est = -(-max(int(f.frames), 0) * sr // native_sr) + 1024  # grown if it is short
        out = np.empty(est, np.float32)
        filled = n_native = 0

        def put(piece: np.ndarray) -> None:
            nonlocal out, filled
            if filled + len(piece) > len(out):
                out = np.resize(out, max(2 * len(out), filled + len(piece)))
            out[filled:filled + len(piece)] = piece
            filled += len(piece)

        while True:
            try:
                block = f.read(_DECODE_BLOCK, dtype="float32", always_2d=True)
            except Exception as exc:  # noqa: BLE001 - a decoder error mid-file: fall back
                raise _NotSoundfile(_one_line(exc)) from None
            if len(block) == 0:
                break
            if not np.isfinite(block).all():
                raise AudioError(f"{path}: audio contains NaN or infinite samples")
            mono = downmix(block) if channels > 1 else np.ascontiguousarray(block[:, 0])
            n_native += len(mono)
            put(mono if stream is None else stream.resample_chunk(mono, last=False))
        if stream is not None:
            put(stream.resample_chunk(np.zeros(0, np.float32), last=True))
    if n_native == 0:
        return np.zeros(0, np.float32)
    n_out = -(-n_native * sr // native_sr)  # as _resample: pad or cut to ceil(N * sr / sr0)
    if filled < n_out:
        put(np.zeros(n_out - filled, np.float32))
    return out[:n_out].copy() if len(out) > n_out + (1 << 16) else out[:n_out]


def duration(path) -> float:
    """Length of ``path`` in seconds, from the header where possible (no decoding).

    ``frames / samplerate`` from ``soundfile.info``; for mp3 that count comes from
    libsndfile's decoder and may differ from ``len(load(path))`` by the encoder's padding.
    Falls back to decoding. Raises AudioError on failure and for 0-sample audio.
    """
    path = os.fspath(path)
    _check_path(path)
    try:
        info = sf.info(path)
        seconds = info.frames / info.samplerate
    except Exception:  # noqa: BLE001 - let the decoding path name the cause
        y, native_sr = _decode(path)  # raises AudioError if it cannot be read
        seconds = len(y) / native_sr
    if not seconds > 0:
        raise AudioError(f"{path}: audio is empty (0 samples)")
    return float(seconds)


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
    fps = _check_fps(fps)
    y = _prepare(samples, sr, name)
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
    fps = _check_fps(fps)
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
    :func:`dancejax.nn.cell.generate` can consume it chunk by chunk.
    """

    def __init__(self, y: np.ndarray, fps: float, name: str = "<samples>",
                 dtype=np.float32):
        self._y = np.ascontiguousarray(y, dtype=np.float32)
        n_frames = _frames_or_raise(self._y, _check_fps(fps), name)
        self._centres = _stft_centres(frame_bounds(n_frames, fps))  # (T, 6)
        self.dtype = np.dtype(dtype)
        self.shape = (n_frames, FEATURE_DIM)

    def _block(self, t0: int, t1: int) -> np.ndarray:
        """Frames ``[t0, t1)`` as float32 ``(t1 - t0, 6150)``."""
        return _spectra(self._y, 0, self._centres[t0:t1])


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
        self.fps = _check_fps(fps)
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
        return _stft_centres(bounds)

    def needs(self, t: int) -> int:
        """Samples that must have arrived before frame ``t`` is complete: its last STFT
        frame's centre + 1024 (:func:`_stft_centres`' rule, in Python integers)."""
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


# --------------------------------------------------------------------------------------
# Optional per-frame extras (librosa), aligned to the same T frames
# --------------------------------------------------------------------------------------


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
    fps = _check_fps(fps)
    y = _prepare(samples, sr, "<samples>")
    n_frames = _frames_or_raise(y, fps, "<samples>")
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

    y = _prepare(samples, sr, "<samples>")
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
    fps = _check_fps(fps)
    y = _prepare(samples, sr, "<samples>")
    n_frames = _frames_or_raise(y, fps, "<samples>")
    beats = beat_times(y, sr=SAMPLE_RATE)
    if len(beats) < 2:
        return np.zeros(n_frames, dtype=np.float32)
    time = np.arange(n_frames, dtype=np.float64) / fps
    i = np.clip(np.searchsorted(beats, time, side="right") - 1, 0, len(beats) - 2)
    phase = np.mod((time - beats[i]) / (beats[i + 1] - beats[i]), 1.0)
    phase = phase.astype(np.float32)
    phase[phase >= 1.0] = 0.0  # float32 rounding of 0.99999999 wraps to the next beat
    return phase
