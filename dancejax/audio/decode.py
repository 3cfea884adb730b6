"""Audio in: any wav, flac, ogg or mp3 file (m4a and aac where ffmpeg is installed), or
samples in memory, -> mono float32 at :data:`SAMPLE_RATE` (16 kHz), resampled with soxr.

NumPy, soundfile and soxr only (audioread lazily, for files libsndfile cannot read); no
JAX. Every failure to turn a file into usable audio raises :class:`AudioError`, a
``ValueError`` whose one-line message starts with the file name; a silent song is a
:class:`SilentAudioWarning`, not an error.
"""

from __future__ import annotations

import os
import shutil
import warnings

import numpy as np
import soundfile as sf
import soxr

from dancejax.core import errors
from dancejax.core.errors import DancejaxError

SAMPLE_RATE = 16000  # Hz; everything after decoding works at this rate
_NEEDS_FFMPEG = frozenset({".m4a", ".aac", ".mp4", ".m4b", ".3gp", ".wma", ".webm"})
SILENCE_PEAK = 1e-4  # a whole song whose peak stays below this (-80 dBFS) is silent


class AudioError(DancejaxError, ValueError):
    """Audio that cannot be used; the message is ``"<file>: <cause>"`` on one line."""


class SilentAudioWarning(UserWarning):
    """A song with no sound in it (digital silence): its features are all (near) zero."""


def _reason(exc: BaseException) -> str:
    """A decoder's exception as one line without the path (the message puts it in front)."""
    text = errors.one_line(exc)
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
            first = _reason(exc)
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


def resample(y: np.ndarray, orig_sr: int, target_sr: int) -> np.ndarray:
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


def prepare(samples, sr, name: str) -> np.ndarray:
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
    return resample(y.astype(np.float32, copy=False), int(sr), SAMPLE_RATE)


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
    return resample(y, native_sr, int(sr))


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
        raise _NotSoundfile(_reason(exc)) from None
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
                raise _NotSoundfile(_reason(exc)) from None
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
    n_out = -(-n_native * sr // native_sr)  # as resample: pad or cut to ceil(N * sr / sr0)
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
