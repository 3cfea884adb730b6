"""Sampling: songs -> dances as BVH files (what ``sample.py`` runs).

Per song::

    audio file --music_features.feature_stream--> raw STFT magnitudes (T, A)
      --dancejax.dancing.generate (the one generation path: genre, seed pose, batched chunks)-->
      unit quaternions (T, J, 4)
      --dancejax.dancing.beat_sync.beat_sync (re-timed so that its kinematic beats fall on
        the song's beats; --no-beat-sync: off)-->
      --dancejax.dancing.post (hemisphere and Euler continuity, zero-phase Butterworth,
        root path)-->
      BVH (or glb), plus the extras asked for (plot, video, page)

This module keeps what is the command's own:

* **Frames.** The output has exactly as many frames as the song has motion frames at the
  model's rate: ``floor(duration * 30)`` (see :mod:`dancejax.audio`). ``fps_out=120``
  slerps those frames up to ``4 * T`` frames (the last ones hold the last pose).
* **Root.** A model that does not travel predicts joint rotations only: every frame's
  root position is the training clips' mean root position (``stats.root_mean``), so the
  dancer dances on the spot.
* **Genre, seed, chunks.** :mod:`dancejax.dancing.generate`'s (``genre=None``: the recognizer
  chooses; ``seed``: the seed pose's jitter and a sampling model's draws).
* **Beat.** Each dance is re-timed onto its own song's beats (librosa's tracker,
  :func:`dancejax.audio.rhythm.beat_times`) by :func:`dancejax.dancing.beat_sync.beat_sync`,
  within 0.8-1.25x of its speed and half a second of its time, keeping its frame count;
  ``beat_sync=False`` writes the model's own timing.
* **Filter.** The continuity and the zero-phase Butterworth are :mod:`dancejax.dancing.post`'s.
* **Files.** Every output path is checked (writable, not there unless ``overwrite``)
  before any computation; files are written to a temporary name and renamed, so there
  is never a half-written BVH, and nothing is written when anything fails first.
"""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np

from dancejax.core import paths
from dancejax.motion import body_parts, bvh, retarget, skeleton
from dancejax.formats import files, page, video, viz
from dancejax.audio import decode, music_features, rhythm
from dancejax.nn import checkpoint, precision as precision_lib
from dancejax.dancing import beat_sync as beat_sync_lib
from dancejax.dancing.generate import DEFAULT_CHUNK, choose_genres, generate_dances
from dancejax.dancing.post import (DEFAULT_CUTOFF_HZ, DEFAULT_FILTER_ORDER, check_filter,
                                 frozen_after, to_motion)
from dancejax.dancing.settings import SampleError, check_seed, check_temperature

__all__ = ["Extras", "dance", "out_paths_for", "sample"]


# ----------------------------------------------------------------------------------------
# Files


def out_paths_for(audio_paths: Sequence[str | os.PathLike], out_dir: str | os.PathLike
                  ) -> list[Path]:
    """``out_dir/<song stem>.bvh`` per song; SampleError when two songs share a stem."""
    outs = [Path(out_dir) / f"{Path(a).stem}.bvh" for a in audio_paths]
    seen: dict[Path, Path] = {}
    for a, o in zip(audio_paths, outs):
        if o in seen:
            raise SampleError(f"{seen[o]} and {a} would both be written to {o}; give the "
                              f"songs distinct names")
        seen[o] = Path(a)
    return outs


class Extras(NamedTuple):
    """The files beside one dance: its plot, its video (mp4 with the music, or a gif
    where there is no ffmpeg) and its page; None where not asked for."""

    plot: Path | None = None
    video: Path | None = None
    page: Path | None = None


def _extras(out: Path, plot: bool, video_: bool, view: bool) -> Extras:
    base = paths.stem(out, files.DANCE_SUFFIXES)
    suffix = ".mp4" if video.available() else ".gif"
    return Extras(out.with_name(base + ".png") if plot else None,
                  out.with_name(base + suffix) if video_ else None,
                  out.with_name(base + ".html") if view else None)


def _check_writable(paths: Sequence[Path], overwrite: bool) -> None:
    """Every path can be created (its folder exists or can be made, and takes a file) and
    is not there already unless ``overwrite``. Probes with a temporary file, removed at
    once (permission bits alone say nothing for root or a read-only file system)."""
    resolved = [Path(os.path.abspath(p)) for p in paths]
    for p, r in zip(paths, resolved):
        if resolved.count(r) > 1:
            raise SampleError(f"{p}: named twice as an output")
        if r.is_dir():
            raise SampleError(f"{p}: is a folder, not a file")
        if r.exists() and not overwrite:
            raise SampleError(f"{p}: exists; pass --overwrite to replace it")
        folder = r.parent
        while not folder.exists() and folder != folder.parent:
            folder = folder.parent
        if not folder.is_dir():
            raise SampleError(f"{p}: cannot be written ({folder} is not a folder)")
        try:
            fd, probe = tempfile.mkstemp(dir=folder, prefix=".dancejax-probe-")
            os.close(fd)
            os.unlink(probe)
        except OSError as e:
            raise SampleError(f"{p}: cannot be written ({e.strerror or e})") from None


def sample(checkpoint_path: str | os.PathLike | None,
           audio_paths: Sequence[str | os.PathLike],
           out_paths: Sequence[str | os.PathLike], *, overwrite: bool = False, seed: int = 0,
           temperature: float = 1.0,
           genre: str | None = None, fps: float | None = None,
           filter_order: int = DEFAULT_FILTER_ORDER, cutoff: float = DEFAULT_CUTOFF_HZ,
           plot: bool = False, video: bool = False, view: bool = False,
           chunk_size: int = DEFAULT_CHUNK, in_place: bool = False,
           precision: str = "auto", rig: str | os.PathLike | None = None,
           map_path: str | os.PathLike | None = None, show_map: bool = False,
           beat_sync: bool = True, debug: bool = False,
           log: Callable[[str], None] = print,
           on_dance: Callable[[Path, dict], None] | None = None) -> list[Path]:
    """Dance to every song in ``audio_paths``, one file per song at ``out_paths``: BVH
    (``.bvh``, ``.bvh.gz``) or binary glTF (``.glb``, :func:`dancejax.formats.gltf.write_glb`),
    as each name says, with the model at ``checkpoint_path`` (None: the bundled model,
    :func:`dancejax.nn.checkpoint.bundled_model`).

    A model that travels (``config.predict_root``) moves the dancer across the floor with
    planted feet held (:func:`to_motion`); ``in_place`` keeps the root still instead.

    ``plot`` adds ``<name>.png`` (:func:`dancejax.formats.viz.plot_dynamics`), ``video``
    adds ``<name>.mp4``, the figure in 3D with the music
    (:func:`dancejax.formats.video.render_video`; ``<name>.gif``, a stick figure without
    sound, where there is no ffmpeg), ``view`` adds ``<name>.html``, the dance in 3D in any
    browser with the song (:func:`dancejax.formats.page.write_page`), beside each dance.
    ``precision``: of the matrix products, "auto", "f32" or "bf16"
    (:mod:`dancejax.nn.precision`). ``rig``: a character (``.bvh`` or skinned ``.glb``) the
    dance is put on (:mod:`dancejax.motion.retarget`; ``map_path`` its bone-map overrides,
    ``show_map`` logs the map). ``beat_sync``: re-time each dance onto its song's beats
    (:func:`dancejax.dancing.beat_sync.beat_sync`); ``debug`` logs what it did.
    ``on_dance(out, meta)`` is called after each dance file is written, with how it was made
    (song, genre, seed, temperature, model: what a glb keeps in its ``asset.extras``).
    Everything that can be checked is checked before any computation (outputs, settings,
    checkpoint, genre, that each song opens); nothing is written if that fails. Returns
    every path written, in order.
    """
    audio_paths = [Path(p) for p in audio_paths]
    out_paths = [Path(p) for p in out_paths]
    extras = _check_request(audio_paths, out_paths, seed, fps, filter_order, cutoff,
                            Extras(plot, video, view), overwrite)
    _check_settings(seed, fps, filter_order, cutoff, temperature, precision)
    if checkpoint_path is None:
        checkpoint_path = checkpoint.bundled_model()
    loaded = checkpoint.Bundle.load(checkpoint_path)
    dances = _dances(loaded, str(checkpoint_path), audio_paths, seed=seed,
                     temperature=temperature, genre=genre, fps=fps, filter_order=filter_order,
                     cutoff=cutoff, chunk_size=chunk_size, in_place=in_place,
                     precision=precision, rig=rig, map_path=map_path, show_map=show_map,
                     beat_sync=beat_sync, debug=debug, log=log)
    written: list[Path] = []
    for song, out, d, extra in zip(audio_paths, out_paths, dances, extras):
        meta = {"song": song.name, "genre": d.genre, "seed": seed,
                "temperature": float(temperature) if loaded.config.head == "mixture" else None,
                "model": str(checkpoint_path)}
        written += _write_dance(loaded, song, out, d.motion, d.poses, extra, fps_out=d.fps,
                                title=f"{song.name}: {d.genre}", overwrite=overwrite, log=log,
                                meta=meta, rig=d.rig)
        if on_dance is not None:
            on_dance(out, meta)
    return written


def dance(song: str | os.PathLike, *, model: str | os.PathLike | checkpoint.Bundle | None = None,
          genre: str | None = None, seed: int = 0, temperature: float = 1.0,
          fps: float | None = None, filter_order: int = DEFAULT_FILTER_ORDER,
          cutoff: float = DEFAULT_CUTOFF_HZ, in_place: bool = False, precision: str = "auto",
          rig: str | os.PathLike | None = None, map_path: str | os.PathLike | None = None,
          beat_sync: bool = True,
          log: Callable[[str], None] = lambda s: None) -> bvh.Motion:
    """The dance to ``song`` as a :class:`dancejax.motion.bvh.Motion` (``floor(duration * 30)``
    frames, or ``fps`` frames a second), what :func:`sample` writes for it, in memory.

    ``model``: a loaded :class:`dancejax.nn.checkpoint.Bundle`, a model's folder, or None
    (the bundled model). ``genre`` None: the genre the model's recognizer hears in the
    song. ``rig``: a character (``.bvh`` or skinned ``.glb``) the dance is put on
    (:mod:`dancejax.motion.retarget`). Other arguments as :func:`sample`'s; ``log`` gets the
    notes (the genre heard, ...)."""
    song = Path(song)
    _check_settings(seed, fps, filter_order, cutoff, temperature, precision)
    decode.duration(song)  # opens the song (AudioError) before the model loads
    if isinstance(model, checkpoint.Bundle):
        loaded, name = model, str(model.path or "model")
    else:
        loaded = checkpoint.Bundle.load(model)
        name = str(loaded.path)
    (d,) = _dances(loaded, name, [song], seed=seed, temperature=temperature, genre=genre,
                   fps=fps, filter_order=filter_order, cutoff=cutoff,
                   chunk_size=DEFAULT_CHUNK, in_place=in_place, precision=precision, rig=rig,
                   map_path=map_path, show_map=False, beat_sync=beat_sync, debug=False,
                   log=log)
    return d.motion


class _Dance(NamedTuple):
    motion: bvh.Motion  # the dance as written (filtered, at ``fps``; on the rig if any)
    poses: np.ndarray  # (T, J, 4) the model's unit quaternions, at the model's rate
    genre: str  # the genre danced ("no genre" for a model's unknown genre)
    fps: float  # the motion's frame rate
    rig: body_parts.Rig | None  # the character it dances on


def _dances(loaded: checkpoint.Bundle, name: str, audio_paths: list[Path], *, seed: int,
            temperature: float, genre: str | None, fps: float | None, filter_order: int,
            cutoff: float, chunk_size: int, in_place: bool, precision: str, rig, map_path,
            show_map: bool, beat_sync: bool, debug: bool,
            log: Callable[[str], None]) -> list[_Dance]:
    """The dances of ``loaded`` (named ``name`` in messages) to each song: the one path of
    :func:`sample` and :func:`dance` (the settings checked by :func:`_check_settings`)."""
    chosen, _ = precision_lib.resolve(precision)
    character, how = _character(loaded, name, rig, map_path, show_map, log)
    fps_out = float(fps or loaded.fps)
    check_filter(fps_out, filter_order, cutoff)
    kind = loaded.config.audio_features
    if loaded.config.audio_dim != music_features.feature_dim(kind):
        raise SampleError(f"{name}: the model takes {loaded.config.audio_dim} "
                          f"audio values per frame, its {kind!r} features are "
                          f"{music_features.feature_dim(kind)}")
    choices = choose_genres(loaded, audio_paths, genre, log)
    # Decoded now, their STFT computed chunk by chunk as the model consumes them (float16,
    # as the feature cache holds them): a long song never holds its T x 6150 features.
    feats = [music_features.feature_stream(p, loaded.fps, np.float16, kind)
             for p in audio_paths]
    dances = generate_dances(loaded, feats, genre_ids=[c.genre for c in choices], seed=seed,
                             temperature=float(temperature), chunk_size=chunk_size,
                             seed_genre_ids=[c.seed_genre for c in choices],
                             graphdef=precision_lib.graphdef_for(loaded.graphdef,
                                                                 loaded.params, chosen))
    del feats
    if in_place and not loaded.config.predict_root:
        log("note: this model does not travel: it always dances on the spot")
    out = []
    for song, d, c in zip(audio_paths, dances, choices):
        if beat_sync:  # each song by its own beats
            d, synced = beat_sync_lib.beat_sync(loaded.skeleton, d,
                                                rhythm.beat_times(decode.load(song)),
                                       loaded.fps)
            if debug:
                log(f"beat sync: {song.name}: {synced.summary()}")
        motion = to_motion(loaded.skeleton, loaded.stats, loaded.fps, d.poses, fps_out=fps_out,
                           filter_order=filter_order, cutoff=cutoff, root=d.root,
                           in_place=in_place)
        if character is not None:
            motion = retarget.retarget(motion, character, how=how).motion
        genre_name = loaded.genres[c.genre] if c.genre < len(loaded.genres) else "no genre"
        out.append(_Dance(motion, d.poses, genre_name, fps_out, character))
    return out


def _character(loaded: checkpoint.Bundle, name: str, rig, map_path, show_map: bool,
               log: Callable[[str], None]) -> tuple[body_parts.Rig | None, retarget.Plan | None]:
    """The rig to dance on and its bone map (``(None, None)`` without ``rig``), found before
    any computation: a rig that cannot be mapped is an error now, not after the dance."""
    if rig is None:
        return None, None
    character = files.load_rig(rig)
    how = retarget.plan(loaded.skeleton, character, map_path=map_path, dance_name=name)
    if show_map:
        log(how.shown)
    return character, how


def _check_settings(seed: int, fps: float | None, filter_order: int, cutoff: float,
                    temperature: float = 1.0, precision: str = "auto") -> None:
    """The seed, the output frame rate and the filter at it, the temperature and the
    precision, checked before any work."""
    check_seed(seed)
    check_temperature(temperature)
    try:
        precision_lib.resolve(precision)
    except ValueError as e:
        raise SampleError(str(e)) from None
    if fps is not None and not (math.isfinite(fps) and fps > 0):
        raise SampleError(f"fps must be positive, got {fps!r}")
    if fps is not None:
        check_filter(fps, filter_order, cutoff)


def _check_request(audio_paths: list[Path], out_paths: list[Path], seed: int,
                   fps: float | None, filter_order: int, cutoff: float, asked: Extras,
                   overwrite: bool) -> list[Extras]:
    """Everything about a request that can be checked before loading the model; returns
    the files beside each output (``asked``: which kinds, as booleans)."""
    if not audio_paths:
        raise SampleError("no song given")
    if len(audio_paths) != len(out_paths):
        raise SampleError(f"{len(audio_paths)} song(s) but {len(out_paths)} output path(s)")
    _check_settings(seed, fps, filter_order, cutoff)
    extras = [_extras(o, bool(asked.plot), bool(asked.video), bool(asked.page))
              for o in out_paths]
    _check_writable(out_paths + [e for ex in extras for e in ex if e is not None], overwrite)
    for o in out_paths:  # an output of a type not written is an error before any work
        files.check_suffix(o, files.WRITABLE, "output")
    for p in audio_paths:
        decode.duration(p)  # opens each song (AudioError) before anything is computed
    return extras


def _write_dance(loaded: checkpoint.Bundle, song: Path, out: Path, motion: bvh.Motion,
                 q: np.ndarray, extra: Extras, *, fps_out: float, title: str,
                 overwrite: bool, log: Callable[[str], None], meta: dict | None = None,
                 rig: body_parts.Rig | None = None) -> list[Path]:
    """One song's dance file (and its plot, video and page) of ``motion`` (from the
    model's poses ``q``); returns the paths written. ``meta``: how it was made (song,
    genre, seed, temperature, model), kept in a glb's ``asset.extras["dancejax"]``."""
    out.parent.mkdir(parents=True, exist_ok=True)
    if rig is None:
        written = [files.write_dance(motion, out, overwrite=overwrite, meta=meta)]
    else:  # onto the character's own glb (its mesh) where both are glb
        written = [files.write_rig(motion, rig, out, files.check_suffix(out, files.WRITABLE,
                                                                      "output"),
                                  overwrite=overwrite, meta=meta)]
    log(f"wrote {out} ({motion.num_frames} frames at {fps_out:g} fps, "
        f"{len(q) / loaded.fps:.2f} s)")
    still = frozen_after(q, loaded.fps)
    if still is not None:
        log(f"warning: {out}: the dance stands still from {still:.1f} s on (the model "
            f"settled into a fixed pose)")
    if extra.plot is not None:
        written.append(viz.plot_dynamics(motion, extra.plot, overwrite=overwrite, title=title))
        log(f"wrote {extra.plot}")
    if extra.video is not None:
        if extra.video.suffix == ".mp4":
            written.append(video.render_video(motion, extra.video, audio_path=song,
                                              overwrite=overwrite))
        else:  # no ffmpeg: the stick figure as a gif, without sound
            written.append(viz.render_video(skeleton.Skeleton.from_motion(motion),
                                            skeleton.motion_positions(motion),
                                            extra.video, fps_out, overwrite=overwrite))
        log(f"wrote {extra.video}")
    if extra.page is not None:
        written.append(page.write_page(motion, extra.page, audio_path=song,
                                       overwrite=overwrite))
        log(f"wrote {extra.page} (open it in a browser)")
    return written
