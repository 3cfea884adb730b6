"""``python -m dancejax.audio.librosa_warmup``: every librosa call dancejax makes, once, on a few
seconds of synthetic music, so that numba compiles (or loads) all of it.

Run by :mod:`dancejax.audio.numba_cache` in a child process holding the cache folder's lock;
not meant to be run by hand. It lives above :mod:`dancejax.audio` and
:mod:`dancejax.audio.recognizer`, whose calls it makes (an entry point above what it runs).
"""

from __future__ import annotations

import sys

import numpy as np

from dancejax.audio import decode, recognizer, rhythm



def warm_up() -> None:
    """Features, onsets, beats and the recognizer's augmentation of 6 s of clicks and a
    tone at 16 kHz (each path with the dtypes the library gives it)."""
    sr = decode.SAMPLE_RATE
    t = np.arange(6 * sr) / sr
    y = (0.1 * np.sin(2 * np.pi * 440.0 * t)).astype(np.float32)
    y[:: sr // 2] += 0.8  # clicks at 120 bpm, for the beat tracker
    recognizer.frame_features(y, sr)
    recognizer.augmented(y, sr, np.random.default_rng(0))
    rhythm.onset_strength(y)
    rhythm.beat_times(y)


if __name__ == "__main__":
    warm_up()
    sys.exit(0)
