"""A trained model dancing to music as it arrives: :class:`Dancer`, the live API.

    dancer = Dancer.load(genre="salsa")        # the bundled model (or a path: load(PATH))
    for block in microphone_blocks():          # any length, any sample rate
        frames = dancer.feed(block, sr=44100)  # the frames now complete
        send(frames.quats)                     # (n, J, 4) wxyz, 30 per second of music
    frames = dancer.flush()                    # the song's last frames

What it does with each block, in order:

* downmixes it (``(n,)`` or channels-last ``(n, C)``) and resamples it to 16 kHz with
  soxr's stream (the same samples as the offline decoder's, whatever the block sizes);
* computes the features of the frames now complete: the STFT (:class:`dancejax.audio.
  StreamFeatures`: the same rows as offline; frame ``t`` waits for the samples up to
  ~61 ms past its chunk, the look-ahead), or for a model on compact features those STFT
  frames' mel, onset and chroma columns and **causal** beat columns
  (:class:`dancejax.audio.music_features.CompactStream`: a beat tracker over the music heard so
  far, no further look-ahead);
* runs the model one frame at a time in one compiled program (the LSTM carry, the last
  pose and a sampling model's key kept between calls; frame ``t`` of a sampling model
  draws from ``fold_in(key(seed), t)``, as offline);
* turns the poses into BVH channel values: hemisphere continuity, then a **causal**
  Butterworth low-pass on the quaternions (``scipy.signal.sosfilt`` with its state kept,
  started at the first pose: no start transient), then each joint's Euler angles,
  continuous in time.

Streaming equals offline: ``Frames.raw`` of a whole song, in blocks of any size, equals
``dancejax.dancing.generate.generate_dances`` of the file (same genre, seed and precision) to
float rounding (``tests/dancing/test_dancer.py``; ``auto`` picks f32 live and may pick bf16
offline: :mod:`dancejax.nn.precision`). What differs is the filter: offline runs the
zero-phase ``sosfiltfilt`` on Euler angles, which looks into the future; live runs
causally, so the smoothed pose lags the raw one by the filter's group delay (about 40 ms
at the default 6 Hz, order 2). A model that travels dances on the spot live (its root
path and foot locking need the whole dance).

A model on compact features hears the beats live that a tracker finds in the music so far
(:mod:`dancejax.audio.beat_tracker`), not the whole-song beats (librosa's) it was trained on and
``sample.py`` gives it: on the corpus's songs, after their first 8 s, its beat phase is
57 degrees of a beat from librosa's on average (a tenth of a beat or closer in 49% of
frames; 90 would be chance), its tempo within 5% in 80% of frames (median error 0.9%), and
it locks onto a click track in 1-3 s (``bench/live_beats.py``). So its dance is not
``sample.py``'s; it equals ``generate_dances`` of the song's
``music_features.feature_stream(path, fps, kind="compact", beats="causal")``, the offline
form of what it hears.
"""

from __future__ import annotations

import math
import os
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import scipy.signal
import soxr

from dancejax.core.errors import DancejaxError
from dancejax.motion import bvh, quat, skeleton
from dancejax.audio import decode, music_features, stft
from dancejax.nn import cell, checkpoint, precision as precision_lib
from dancejax.dancing import generate, post, settings

__all__ = ["GENRE_RAMP_S", "Dancer", "DancerError", "Frames", "Layout",
           "Smoothing", "layout", "smooth_frame"]

GENRE_RAMP_S = 1.0  # seconds a genre change takes, blended linearly


class DancerError(DancejaxError, ValueError):
    """A live dance that cannot start or go on: a bad model, genre, setting or block."""


class Frames(NamedTuple):
    """The frames one call produced (``n`` may be 0), in order.

    index ``(n,)`` int: frame numbers from the song's start; time ``(n,)`` seconds
    (``index / fps``); root ``(n, 3)`` the root position; quats ``(n, J, 4)`` wxyz local
    rotations, smoothed (what ``values`` hold); raw ``(n, J, 4)`` the model's own poses
    (hemisphere-continuous, unsmoothed); values ``(n, C)`` the BVH channel values of the
    model's skeleton; lookahead ``(n,)`` seconds of audio that had arrived past each
    frame's start when it came out (its wait for the features)."""

    index: np.ndarray
    time: np.ndarray
    root: np.ndarray
    quats: np.ndarray
    raw: np.ndarray
    values: np.ndarray
    lookahead: np.ndarray


class Layout(NamedTuple):
    """Where a skeleton's rotations go in its BVH channel row (hashable: a static
    argument). ``groups``: per Euler order, ``(order, joints, columns)`` with -1 for an axis
    the joint has no channel for; ``triples``: the three columns of every joint with three
    rotation channels; ``singles``: the other rotation columns."""

    groups: tuple[tuple[str, tuple[int, ...], tuple[tuple[int, ...], ...]], ...]
    triples: tuple[tuple[int, int, int], ...]
    singles: tuple[int, ...]


def layout(skel: skeleton.Skeleton) -> Layout:
    """The :class:`Layout` of ``skel``."""
    groups = tuple((order, tuple(joints), tuple(tuple(c) for c in cols))
                   for order, (joints, cols) in skeleton.rotation_groups(skel).items())
    triples, singles = [], []
    for chans, sl in zip(skel.channels, skel.channel_slices):
        cols = [sl.start + i for i, c in enumerate(chans) if c.endswith("rotation")]
        (triples.append(tuple(cols)) if len(cols) == 3 else singles.extend(cols))
    return Layout(groups, tuple(triples), tuple(singles))


class Smoothing(NamedTuple):
    """What the live post-processing keeps between frames: the last raw pose ``(J, 4)``,
    the filter's state ``(sections, 2, 4 J)``, the last channel row ``(C,)``, each triple's
    Euler branch ``(m,)`` bool, and whether no frame has been seen yet."""

    last_raw: jax.Array
    filter: jax.Array
    last_values: jax.Array
    branch: jax.Array
    first: jax.Array


def _wrap(d):
    return d - 360.0 * jnp.floor((d + 180.0) / 360.0)


def smooth_frame(lay: Layout, sos, zi, template, q, state: Smoothing
                 ) -> tuple[jax.Array, jax.Array, Smoothing]:
    """One raw pose ``q (J, 4)`` -> ``(quats (J, 4), values (C,), state)``, causally.

    The sign of ``q`` turned to the last raw pose's hemisphere; each quaternion component
    through the Butterworth sections ``sos (S, 6)`` (``scipy.signal.sosfilt``'s direct form
    II transposed; the first frame starts the state at ``zi (S, 2)`` times itself, at
    rest); normalised; each joint's Euler angles in its channel order written into
    ``template (C,)`` (the row with the position channels); then every triple turned to the
    Euler solution (a, b, c) or (a + 180, 180 - b, c + 180) nearest the last row (a tie
    keeps the branch), and every rotation channel unwrapped against the last row, as
    :func:`dancejax.dancing.post.continuous_euler` does offline.
    """
    last_raw = jnp.where(state.first, q, state.last_raw)
    q = jnp.where(jnp.sum(q * last_raw, -1, keepdims=True) < 0, -q, q)
    x = q.reshape(-1)
    filt = jnp.where(state.first, zi[:, :, None] * x[None, None, :], state.filter)
    sections = []
    for k in range(sos.shape[0]):
        b0, b1, b2, _, a1, a2 = (sos[k, i] for i in range(6))
        y = b0 * x + filt[k, 0]
        sections.append(jnp.stack([b1 * x - a1 * y + filt[k, 1], b2 * x - a2 * y]))
        x = y
    filt = jnp.stack(sections) if sections else filt
    smooth = quat.normalize(x.reshape(q.shape))
    values = template
    for order, joints, cols in lay.groups:
        angles = quat.to_euler(smooth[jnp.asarray(joints)], order)  # (n, 3)
        cols_a = np.asarray(cols)
        keep = cols_a >= 0
        values = values.at[cols_a[keep]].set(angles[keep])
    last = jnp.where(state.first, values, state.last_values)
    branch = state.branch
    if lay.triples:
        tri = np.asarray(lay.triples)
        a = values[tri]  # (m, 3)
        alt = jnp.stack([a[:, 0] + 180.0, 180.0 - a[:, 1], a[:, 2] + 180.0], -1)
        d0 = jnp.sum(_wrap(a - last[tri]) ** 2, -1)
        d1 = jnp.sum(_wrap(alt - last[tri]) ** 2, -1)
        branch = jnp.where(branch, ~(d0 < d1), d1 < d0) & ~state.first
        values = values.at[tri].set(jnp.where(branch[:, None], alt, a))
    rot = np.asarray(sorted([c for t in lay.triples for c in t] + list(lay.singles)), int)
    if len(rot):
        values = values.at[rot].set(last[rot] + _wrap(values[rot] - last[rot]))
    return smooth, values, Smoothing(q, filt, values, branch, jnp.zeros((), bool))


def _frame(graphdef, lay, params, feats, stats, carry, pose, root, smoothing, genre, draws,
           sos, zi, template):
    """One live frame: ``feats (1, 1, A)`` raw -> ``(row, (carry, pose, root,
    smoothing))``, ``row (8 J + C,)`` the raw pose, the smoothed one and the channel row
    flattened: :func:`dancejax.dancing.generate.unroll_chunk` of one frame, then
    :func:`smooth_frame`."""
    out, (carry, pose, root) = generate.unroll_chunk(graphdef, params, feats, stats, pose,
                                                   carry, genre, root, draws)
    raw = (out[0] if isinstance(out, tuple) else out)[0, 0]
    quats, values, smoothing = smooth_frame(lay, sos, zi, template, raw, smoothing)
    row = jnp.concatenate([smoothing.last_raw.reshape(-1), quats.reshape(-1), values])
    return row, (carry, pose, root, smoothing)  # one row: one transfer a frame


class Dancer:
    """A trained model that dances to music fed to it a block at a time (see the module
    docstring). Build it with :meth:`load`; then :meth:`feed`, :meth:`flush`, :meth:`reset`,
    and :attr:`genre` to change the genre between blocks (blended over ``genre_ramp``
    seconds). A model on STFT or compact features; a compact one hears causal beats, not
    ``sample.py``'s whole-song ones (57 degrees of a beat apart on average on the corpus:
    the module docstring)."""

    def __init__(self, bundle: checkpoint.Bundle, *, genre: str | None = None, seed: int = 0,
                 temperature: float = 1.0, precision: str = "auto",
                 cutoff: float = post.DEFAULT_CUTOFF_HZ,
                 filter_order: int = post.DEFAULT_FILTER_ORDER,
                 genre_ramp: float = GENRE_RAMP_S, name: str = "model"):
        cfg = bundle.config
        if cfg.audio_features not in music_features.KINDS or cfg.audio_dim != (
                music_features.feature_dim(cfg.audio_features)):
            raise DancerError(f"{name}: the model takes {cfg.audio_dim} audio values per "
                              f"frame of {cfg.audio_features!r} features, which a live dance "
                              f"cannot give it")
        try:
            settings.check_seed(seed)
            settings.check_temperature(temperature)
        except settings.SampleError as e:
            raise DancerError(str(e)) from None
        if not (isinstance(genre_ramp, (int, float)) and math.isfinite(genre_ramp)
                and genre_ramp >= 0):
            raise DancerError(f"genre_ramp must be a number of seconds >= 0, got "
                              f"{genre_ramp!r}")
        try:
            post.check_filter(bundle.fps, filter_order, cutoff)
            chosen, self.precision_why = precision_lib.resolve(precision, path="live")
        except ValueError as e:
            raise DancerError(str(e)) from None
        self.bundle, self.seed, self.temperature = bundle, seed, float(temperature)
        self.cutoff, self.filter_order, self.genre_ramp = cutoff, filter_order, genre_ramp
        self.fps = float(bundle.fps)
        self.precision = chosen
        self._graphdef = precision_lib.graphdef_for(bundle.graphdef, bundle.params, chosen)
        # The structure and layout closed over, not static arguments: hashing a GraphDef
        # on every call would cost more than the frame.
        self._stats = (jnp.asarray(bundle.stats.audio_mean, jnp.float32),
                       jnp.asarray(bundle.stats.audio_std, jnp.float32))
        self._rows = (len(bundle.genres) + (1 if generate.has_unknown_genre(bundle) else 0)
                      if bundle.has_genre_embedding else 0)
        self._genre_name = genre
        self._target = self._weights(genre)
        self.compute_s = 0.0  # seconds spent in feed and flush, all songs
        skel = bundle.skeleton
        self._joints = skel.num_joints
        self._layout = layout(skel)
        # The parameters as a plain list of arrays: a list crosses into the compiled
        # program in C++, an NNX State through Python (a millisecond a frame).
        leaves, treedef = jax.tree.flatten(bundle.params)
        self._leaves = leaves
        self._run = jax.jit(lambda leaves, *args: _frame(
            self._graphdef, self._layout, jax.tree.unflatten(treedef, leaves), *args))
        on = cutoff > 0 and filter_order > 0
        sos = (scipy.signal.butter(filter_order, cutoff, btype="low", fs=self.fps,
                                   output="sos") if on else np.zeros((0, 6)))
        self._sos = jnp.asarray(sos, jnp.float32)
        self._zi = jnp.asarray(scipy.signal.sosfilt_zi(sos) if on else np.zeros((0, 2)),
                               jnp.float32)
        root = np.asarray(bundle.stats.root_mean, np.float32)
        self._root_mean = root
        rest = np.tile(np.array([1.0, 0, 0, 0], np.float32), (1, skel.num_joints, 1))
        j, c = skel.num_joints, skel.num_channels
        self._none = Frames(index=np.zeros(0, np.int64), time=np.zeros(0),
                            root=np.zeros((0, 3), np.float32),
                            quats=np.zeros((0, j, 4), np.float32),
                            raw=np.zeros((0, j, 4), np.float32), values=np.zeros((0, c)),
                            lookahead=np.zeros(0))
        self._template = jnp.asarray(
            skeleton.pose_to_motion(skel, root[None], rest, 1.0 / self.fps).values[0],
            jnp.float32)
        self.reset()

    @classmethod
    def load(cls, path: str | os.PathLike | None = None, **kwargs) -> "Dancer":
        """The Dancer of the trained model at ``path`` (an exported model or a run's
        checkpoint; None: the bundled model, :func:`dancejax.nn.checkpoint.bundled_model`);
        ``kwargs`` as :class:`Dancer`: genre (None: the model's "unknown
        genre" if it learned one, else an even blend of its genres), seed (the starting
        pose's jitter and a sampling model's draws, as ``sample.py --seed``), temperature,
        precision ("auto": f32 on every device unless ``DANCEJAX_PRECISION`` says otherwise,
        :func:`dancejax.nn.precision.resolve` with ``path="live"``; :attr:`precision` and
        ``precision_why`` say which), cutoff, filter_order, genre_ramp."""
        bundle = checkpoint.Bundle.load(path)
        return cls(bundle, name=os.fspath(bundle.path), **kwargs)

    # --- the genre -------------------------------------------------------------------

    def _weights(self, genre: str | None) -> np.ndarray:
        """The embedding's row weights ``(rows,)`` of a genre name (None: see :meth:`load`)."""
        if genre is not None:
            try:
                gid = generate.genre_id(self.bundle, genre)
            except settings.SampleError as e:
                raise DancerError(str(e)) from None
            return np.eye(max(self._rows, 1), dtype=np.float32)[min(gid, max(self._rows - 1, 0))]
        w = np.zeros(max(self._rows, 1), np.float32)
        if generate.has_unknown_genre(self.bundle):
            w[-1] = 1.0
        else:
            w[:len(self.bundle.genres)] = 1.0 / len(self.bundle.genres)
        return w

    @property
    def genre(self) -> str | None:
        """The genre danced to (None: see :meth:`load`). Setting it between blocks blends
        the genre input from the current one to the new one over ``genre_ramp`` seconds."""
        return self._genre_name

    @genre.setter
    def genre(self, name: str | None) -> None:
        self._target = self._weights(name)
        self._genre_name = name
        self._from, self._ramp_start = self._current.copy(), self._frame

    def _genre_at(self, frame: int) -> np.ndarray:
        span = self.genre_ramp * self.fps
        u = 1.0 if span <= 0 else min(max((frame + 1 - self._ramp_start) / span, 0.0), 1.0)
        return ((1.0 - u) * self._from + u * self._target).astype(np.float32)

    # --- the stream ------------------------------------------------------------------

    def reset(self) -> None:
        """Forget the song: the next block starts a new dance from the seed pose."""
        b = self.bundle
        net = cell.merge(self._graphdef, b.params)
        # The genre's own seed pose, as sample.py --genre (also for a model without genre
        # conditioning, where the genre only picks it); none asked: genre 0's.
        seed_genre = 0 if self._genre_name is None else generate.genre_id(b, self._genre_name)
        self._pose = jnp.asarray(generate.seed_pose(b, seed_genre, self.seed))[None]
        self._carry = net.init_carry(1)
        self._root = jnp.zeros((1, 3), jnp.float32) if net.root_out else None
        self._mixture = net.mixture
        self._key = jax.random.key(self.seed)[None]
        self._temp = jnp.asarray(self.temperature, jnp.float32)
        self._features = (stft.StreamFeatures(self.fps) if b.config.audio_features == "stft"
                          else music_features.CompactStream(self.fps))
        self._resampler, self._sr, self._native = None, None, 0
        self._frame = 0
        self._current = self._from = self._target.copy()
        self._ramp_start = 0
        self._genre_dev = None  # the genre weights on the device, while they stay
        j, c = b.skeleton.num_joints, b.skeleton.num_channels
        self._smoothing = Smoothing(
            last_raw=jnp.zeros((j, 4)), filter=jnp.zeros((self._sos.shape[0], 2, 4 * j)),
            last_values=jnp.zeros((c,)), branch=jnp.zeros((len(self._layout.triples),), bool),
            first=jnp.ones((), bool))

    def warm_up(self) -> "Dancer":
        """Compile the frame program now (a second or two), not on the first block of
        music; the state stays as it was. Returns the Dancer."""
        saved = dict(self.__dict__)
        self._dance(np.zeros((1, self.bundle.config.audio_dim), np.float32))
        self.__dict__.update(saved)
        return self

    def start_motion(self) -> bvh.Motion:
        """The one-frame :class:`dancejax.motion.bvh.Motion` of the pose the dance starts from,
        on the spot, on the model's skeleton: what the live page shows before frames
        come, and the hierarchy of a recording."""
        skel = self.bundle.skeleton
        return skeleton.pose_to_motion(skel, self._root_mean[None], np.asarray(self._pose),
                                       1.0 / self.fps)

    @property
    def frames(self) -> int:
        """Frames danced since the last reset."""
        return self._frame

    @property
    def received_s(self) -> float:
        """Seconds of audio fed since the last reset."""
        return 0.0 if not self._sr else self._native / self._sr

    def feed(self, samples, sr: int) -> Frames:
        """The next block of the song (``(n,)`` or channels-last ``(n, C)`` at ``sr`` Hz,
        any ``n``; every block of a song at the same rate) -> the frames now complete."""
        start = time.perf_counter()
        y16 = self._resample(samples, sr, last=False)
        out = self._dance(self._features.push(y16))
        self.compute_s += time.perf_counter() - start
        return out

    def flush(self) -> Frames:
        """The song has ended: its last frames (the features' zeros past the end, as
        offline); then :meth:`reset`, ready for the next song."""
        start = time.perf_counter()
        rows = []
        if self._resampler is not None:
            tail = self._resampler.resample_chunk(np.zeros(0, np.float32), last=True)
            n_out = -(-self._native * decode.SAMPLE_RATE // self._sr)  # as decode.load
            have = self._features.received + len(tail)
            tail = (np.pad(tail, (0, n_out - have)) if have < n_out
                    else tail[:max(len(tail) - (have - n_out), 0)])
            rows.append(self._features.push(tail))
        rows.append(self._features.finish())
        out = self._dance(np.concatenate(rows))
        self.compute_s += time.perf_counter() - start
        self.reset()
        return out

    def _resample(self, samples, sr, last: bool) -> np.ndarray:
        """A block -> its 16 kHz mono samples (the resampler's output so far)."""
        if isinstance(sr, bool) or not isinstance(sr, (int, np.integer)) or sr <= 0:
            raise DancerError(f"sr must be a positive whole number of Hz, got {sr!r}")
        if self._sr is not None and sr != self._sr:
            raise DancerError(f"this song is fed at {self._sr} Hz; a block at {sr} Hz needs "
                              f"flush() or reset() first")
        y = np.asarray(samples)
        if y.ndim == 2:
            y = np.ascontiguousarray(y[:, 0]) if y.shape[1] == 1 else decode.downmix(y)
        if y.ndim != 1 or not np.issubdtype(y.dtype, np.number):
            raise DancerError(f"samples must be numbers of shape (n,) or (n, C), got "
                              f"{np.shape(samples)} {y.dtype}")
        y = np.asarray(y, np.float32)
        if not np.isfinite(y).all():
            raise DancerError("samples contain NaN or infinite values")
        if self._sr is None:
            self._sr = int(sr)
            if self._sr != decode.SAMPLE_RATE:
                self._resampler = soxr.ResampleStream(self._sr, decode.SAMPLE_RATE, 1,
                                                      dtype="float32", quality="HQ")
        self._native += len(y)
        if self._resampler is None:
            return y
        return self._resampler.resample_chunk(y, last=last)

    def _dance(self, feats: np.ndarray) -> Frames:
        """Features of the next frames ``(n, A)`` -> their :class:`Frames` (every frame
        dispatched before any is fetched: the device runs while Python goes on)."""
        n = len(feats)
        if n == 0:  # most blocks complete no frame
            return self._none
        first, outs = self._frame, []
        for i in range(n):
            weights = self._genre_at(self._frame)
            if self._rows and (self._genre_dev is None
                               or not np.array_equal(weights, self._current)):
                self._genre_dev = jnp.asarray(weights[None])
            self._current = weights
            draws = ((self._key, jnp.asarray(self._frame, jnp.int32), self._temp)
                     if self._mixture else None)
            piece = np.asarray(feats[i:i + 1], np.float16)[None]  # as sample.py's features
            out, (self._carry, self._pose, self._root, self._smoothing) = self._run(
                self._leaves, piece, self._stats, self._carry, self._pose, self._root,
                self._smoothing, self._genre_dev, draws, self._sos, self._zi, self._template)
            outs.append(out)
            self._frame += 1
        j = self._joints
        width = 8 * j + self._template.shape[0]
        rows = np.asarray(jax.device_get(outs), np.float32).reshape(n, width)
        raw = rows[:, :4 * j].reshape(n, j, 4)
        quats = rows[:, 4 * j:8 * j].reshape(n, j, 4)
        values = rows[:, 8 * j:].astype(np.float64)
        index = np.arange(first, first + n)
        root = np.repeat(self._root_mean[None], n, axis=0)
        return Frames(index=index, time=index / self.fps, root=root, quats=quats, raw=raw,
                      values=values, lookahead=self.received_s - index / self.fps)
