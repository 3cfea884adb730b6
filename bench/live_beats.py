"""How close the live dancer's causal beats come to the whole-song beats a compact model is
trained on: per song of the corpus, the beat columns of ``CompactFeatures(beats="causal")``
(``dancejax.audio.beat_tracker``, what ``Dancer`` hears) against ``CompactFeatures(beats="song")``
(librosa's beat tracker over the whole song, what training and ``sample.py`` hear), frame by
frame; and how fast the tracker locks onto click tracks. One JSON line per figure.

    python bench/live_beats.py [--data data] [--skip 8]

Figures (after the first ``--skip`` seconds of each song, where the tracker is still
listening; ``*_first`` for those seconds): the circular phase error in degrees of a beat
(mean of |e|, and its signed mean: < 0 is late), the share of frames within 36 degrees
(a tenth of a beat) and beyond 144 (near the off-beat); the tempo's relative error
(median), its share within 5 % and at the other octave (x2 or /2). Songs weigh by their
length. ``lock_s_<bpm>``: on a click track, the first second from which the phase stays
within a tenth of a beat of the clicks.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from dancejax.audio import decode, stft, music_features

FPS = 30.0


def phase_of(cols: np.ndarray) -> np.ndarray:
    return np.mod(np.arctan2(cols[:, 0] - 1.0, cols[:, 1] - 1.0) / (2 * np.pi), 1.0)


def circular(e: np.ndarray) -> np.ndarray:
    return np.mod(e + 0.5, 1.0) - 0.5


def figure(name: str, value, unit: str, **extra) -> None:
    print(json.dumps({"name": name, "value": round(float(value), 4), "unit": unit, **extra}),
          flush=True)


def compare(y: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """-> (causal (T, 3), song (T, 3), seconds the causal columns took)."""
    song = music_features.CompactFeatures(y, FPS)._beats
    start = time.perf_counter()
    causal = music_features.CompactFeatures(y, FPS, beats="causal")._beats
    return causal, song, time.perf_counter() - start


def stats(causal: np.ndarray, song: np.ndarray) -> dict[str, np.ndarray]:
    e = circular(phase_of(causal) - phase_of(song))
    r = causal[:, 2] / np.maximum(song[:, 2], 1e-9)
    return {"abs": np.abs(e), "signed": e, "tenth": np.abs(e) < 0.1, "off": np.abs(e) > 0.4,
            "tempo": np.abs(r - 1.0), "tempo5": np.abs(r - 1.0) < 0.05,
            "octave": (np.abs(r - 2.0) < 0.1) | (np.abs(r - 0.5) < 0.025)}


def clicks(seconds: float, bpm: float):
    t = np.arange(int(seconds * decode.SAMPLE_RATE)) / decode.SAMPLE_RATE
    y = 0.2 * np.sin(2 * np.pi * 440.0 * t)
    times = np.arange(0.25, seconds - 0.05, 60.0 / bpm)
    for b in times:
        s = int(round(b * decode.SAMPLE_RATE))
        y[s:s + 200] += 0.8 * np.hanning(200)
    return y.astype(np.float32), times


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", default="data")
    p.add_argument("--skip", type=float, default=8.0, help="seconds to listen first")
    args = p.parse_args()
    k0 = int(args.skip * FPS)
    late: dict[str, list] = {}
    first: dict[str, list] = {}
    frames, spent = 0, 0.0
    for path in sorted(Path(args.data).glob("*/music/*")):
        y = decode.load(path)
        causal, song, took = compare(y)
        frames, spent = frames + len(causal), spent + took
        s = stats(causal, song)
        for key, v in s.items():
            late.setdefault(key, []).append(v[k0:])
            first.setdefault(key, []).append(v[:k0])
        err, signed = 360 * s["abs"][k0:].mean(), 360 * s["signed"][k0:].mean()
        print(f"{path.parent.parent.name}/{path.name}: phase error {err:.0f} deg (signed "
              f"{signed:+.0f}), within 36: {s['tenth'][k0:].mean():.2f}; tempo "
              f"{60 * np.median(causal[k0:, 2]):.1f} bpm, librosa {60 * song[0, 2]:.1f}",
              file=sys.stderr, flush=True)
    joined = {k: np.concatenate(v) for k, v in late.items()}
    early = {k: np.concatenate(v) for k, v in first.items()}
    note = f"{len(late['abs'])} songs of {args.data}, after the first {args.skip:g} s"
    figure("live_beat_phase_error_deg", 360 * joined["abs"].mean(), "deg", note=note,
           random=90)
    figure("live_beat_phase_signed_deg", 360 * joined["signed"].mean(), "deg", note=note)
    figure("live_beat_phase_within_36deg", joined["tenth"].mean(), "share", note=note)
    figure("live_beat_phase_offbeat", joined["off"].mean(), "share", note=note)
    figure("live_beat_tempo_error", np.median(joined["tempo"]), "relative", note=note)
    figure("live_beat_tempo_within_5pct", joined["tempo5"].mean(), "share", note=note)
    figure("live_beat_tempo_octave", joined["octave"].mean(), "share", note=note)
    figure("live_beat_phase_error_deg_first", 360 * early["abs"].mean(), "deg",
           note=f"the first {args.skip:g} s of each song")
    figure("live_beat_tempo_within_5pct_first", early["tempo5"].mean(), "share",
           note=f"the first {args.skip:g} s of each song")
    figure("live_beat_ms_per_frame", 1e3 * spent / frames, "ms",
           note="CompactFeatures(beats='causal') over whole songs, STFT and tracker")
    for bpm in (80.0, 97.0, 120.0, 150.0):
        y, times = clicks(20.0, bpm)
        x = music_features.CompactFeatures(y, FPS, beats="causal")._beats
        start = stft.frame_bounds(len(x), FPS)[:-1] / decode.SAMPLE_RATE
        err = np.abs(circular(phase_of(x) - np.mod((start - times[0]) * bpm / 60.0, 1.0)))
        bad = np.nonzero(err >= 0.1)[0]
        lock = 0.0 if not len(bad) else (bad[-1] + 1) / FPS
        figure(f"lock_s_{bpm:g}", lock, "s", after_deg=round(360 * err[bad[-1] + 1:].mean(), 1)
               if len(bad) else None)


if __name__ == "__main__":
    main()
