"""A causal beat tracker: the beat phase and tempo of the music heard so far.

The compact features' beat columns (:mod:`dancejax.audio.music_features`) come from librosa's
beat tracker over the whole song, which a live dance cannot wait for. :class:`BeatTracker`
gives the same two quantities from an onset envelope fed a frame at a time, with no
look-ahead: what it says at a frame depends only on the onsets fed up to that frame.

* **Tempo** (librosa's tempo estimator, made causal): the autocorrelation of the last
  ``window_s`` seconds of the envelope (Hann-weighted, normalised by its lag-0 value),
  averaged over the frames so far with exponential forgetting (``tempo_memory_s``), scored
  ``log1p(1e6 * acf) + log-prior`` (a log-normal prior on the tempo, ``prior_bpm`` and
  ``prior_octaves``, as ``librosa.beat.beat_track``'s ``start_bpm`` and ``std_bpm``), the
  best lag between ``max_bpm`` and ``min_bpm`` refined by a parabola through its
  neighbours' scores.
* **Phase** (a resonator, a phase-locked oscillator at the tempo): the envelope, its slow
  level removed (a DC blocker), drives a complex oscillator turning at the tempo and
  decaying with ``phase_memory_s``: ``R <- R exp((2 pi i f - 1 / tau) dt) + x``. Onsets a
  beat apart add up in phase, so ``arg R / (2 pi)`` is the fraction of a beat since the
  onsets' beat, averaged over the last few beats; read at any earlier instant by going
  back ``f * dt`` cycles.

Each onset value is stamped with the time it describes (:meth:`BeatTracker.step`: the
caller knows its analysis frames; :mod:`dancejax.audio.music_features` stamps each spectral rise
with the leading edge of its STFT window, as ``librosa.onset.onset_strength`` shifts its
envelope by half a window). NumPy only; no JAX.

How close it comes (``bench/live_beats.py``, the corpus's 22 songs after their first 8 s,
against librosa's whole-song beats): phase 57 degrees of a beat off on average (chance:
90), within a tenth of a beat in 49% of frames, tempo within 5% in 80% of frames and at
the other octave in 0.02%. On click tracks it locks within 1-3 s, about 30 ms late
(librosa ~20 ms). The defaults were chosen before that measurement, not fitted to it;
none of the variations tried did better (a phase memory of 1, 4 or 8 s, a tempo memory of
30 s or the whole song, a 4-s window: 1 to 4 degrees worse).
"""

from __future__ import annotations

import cmath
import math

import numpy as np

__all__ = ["BeatTracker"]


class BeatTracker:
    """Beat phase and tempo, a frame at a time (module docstring).

    Args:
      rate: onset values per second (they are fed ``m`` per frame, evenly spaced).
      window_s: seconds of envelope each autocorrelation sees.
      tempo_memory_s: time constant of the average of the autocorrelations.
      phase_memory_s: time constant of the resonator.
      min_bpm, max_bpm: the tempo range searched.
      prior_bpm, prior_octaves: the log-normal tempo prior's centre and spread.
      silence: an envelope window whose energy (lag-0 autocorrelation) is at or below this
        has no beat: tempo 0, phase 0 (librosa's answer for a song with no beats).
    """

    def __init__(self, rate: float, *, window_s: float = 8.0, tempo_memory_s: float = 8.0,
                 phase_memory_s: float = 2.0, min_bpm: float = 30.0, max_bpm: float = 320.0,
                 prior_bpm: float = 120.0, prior_octaves: float = 1.0,
                 silence: float = 1e-12):
        if not (math.isfinite(rate) and rate > 0):
            raise ValueError(f"rate must be a positive number of onset values a second, "
                             f"got {rate!r}")
        if not 0 < min_bpm < max_bpm:
            raise ValueError(f"need 0 < min_bpm < max_bpm, got {min_bpm}, {max_bpm}")
        self.rate = float(rate)
        self.window = max(int(round(window_s * rate)), 4)
        self._weights = 0.5 - 0.5 * np.cos(2 * np.pi * np.arange(self.window) / self.window)
        self._nfft = 1 << (2 * self.window - 1).bit_length()  # no circular wrap
        lo = max(int(math.floor(60.0 * rate / max_bpm)), 2)  # lag lo - 1 > 0: a neighbour
        hi = int(math.ceil(60.0 * rate / min_bpm))
        if hi > self.window - 2:
            raise ValueError(f"window_s {window_s} is too short for tempi down to "
                             f"{min_bpm} bpm (a beat of {60.0 / min_bpm:g} s)")
        self._lags = np.arange(lo - 1, hi + 2)  # one more each side for the parabola
        bpm = 60.0 * rate / self._lags
        self._prior = -0.5 * ((np.log2(bpm) - math.log2(prior_bpm)) / prior_octaves) ** 2
        self._tempo_tau = float(tempo_memory_s)
        self._phase_tau = float(phase_memory_s)
        self._silence = float(silence)
        self._dc_pole = math.exp(-1.0 / rate)  # the DC blocker's: a 1-s time constant
        self.reset()

    def reset(self) -> None:
        """Forget the music: the next frame starts a new song."""
        self._env = np.zeros(self.window)  # the last `window` onset values, oldest first
        self._acf = np.zeros(len(self._lags))  # the average normalised autocorrelation
        self._weight = 0.0  # the average's total weight (it starts empty, not at zero)
        self._res = 0j  # the resonator
        self._res_time = None  # the time of its last input
        self._dc_in = self._dc_out = 0.0
        self._tempo = 0.0  # beats a second
        self._frames = 0

    @property
    def tempo(self) -> float:
        """The current tempo, beats per second (0: no beat yet)."""
        return self._tempo

    def step(self, onsets: np.ndarray, times: np.ndarray, at: float) -> tuple[float, float]:
        """The next frame's onset values ``onsets (m,)`` (>= 0), stamped ``times (m,)``
        seconds (increasing, later than the last frame's) -> ``(phase, tempo)`` at the
        instant ``at`` seconds (any instant up to ``times[-1]``; a frame's start): phase
        in ``[0, 1)`` since the last beat, tempo in beats per second; ``(0, 0)`` until the
        envelope holds a beat."""
        x = np.asarray(onsets, np.float64).reshape(-1)
        t = np.asarray(times, np.float64).reshape(-1)
        m = len(x)
        if m >= self.window:
            self._env = x[-self.window:].copy()
        else:
            self._env = np.concatenate([self._env[m:], x])
        self._frames += 1
        self._update_tempo(m)
        f = self._tempo
        for xi, ti in zip(x, t):
            # The DC blocker: y_n = x_n - x_{n-1} + p y_{n-1}.
            self._dc_out = xi - self._dc_in + self._dc_pole * self._dc_out
            self._dc_in = xi
            if self._res_time is not None:
                dt = ti - self._res_time
                self._res *= cmath.exp(complex(-dt / self._phase_tau, 2 * math.pi * f * dt))
            self._res += self._dc_out
            self._res_time = ti
        if f <= 0.0 or self._res == 0:
            return 0.0, f
        cycles = math.atan2(self._res.imag, self._res.real) / (2 * math.pi)
        phase = (cycles - f * (self._res_time - at)) % 1.0
        return (0.0 if phase >= 1.0 else phase), f  # float rounding of 0.99999... wraps

    def _update_tempo(self, m: int) -> None:
        """Fold the window's normalised autocorrelation into the average; pick the tempo."""
        seg = self._env * self._weights
        spec = np.fft.rfft(seg, self._nfft)
        acf = np.fft.irfft(spec.real ** 2 + spec.imag ** 2, self._nfft)
        if not acf[0] > self._silence:
            local = np.zeros(len(self._lags))
        else:
            local = np.maximum(acf[self._lags] / acf[0], 0.0)
        keep = math.exp(-m / (self.rate * self._tempo_tau))
        self._acf = keep * self._acf + local
        self._weight = keep * self._weight + 1.0
        mean = self._acf / self._weight
        if not mean.max() > 0.0:
            self._tempo = 0.0
            return
        score = np.log1p(1e6 * mean) + self._prior
        i = int(np.argmax(score[1:-1])) + 1  # the edges are only the parabola's neighbours
        a, b, c = score[i - 1], score[i], score[i + 1]
        den = a - 2 * b + c
        shift = 0.0 if den >= 0 else min(max(0.5 * (a - c) / den, -0.5), 0.5)
        self._tempo = self.rate / (self._lags[i] + shift)
