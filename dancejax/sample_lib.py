"""Sampling: songs -> dances as BVH files (what ``sample.py`` runs).

Per song::

    audio file --audio.features--> raw STFT magnitudes (T, A), T = floor(duration * 30)
      --normalise per chunk (log1p, z-score with the training statistics, as
        data.normalize_audio; inside the compiled chunk, so it runs fused on all cores)-->
      --model: audio encoder + lax.scan over one chunk, carrying LSTM states and last pose-->
      unit quaternions (T, J, 4)
      --hemisphere continuity--> Euler angles in each joint's own channel order, continuous
      in time (no ±180° or gimbal jumps) --zero-phase Butterworth low-pass--> BVH

What is fixed here, and why:

* **Frames.** The output has exactly as many frames as the song has motion frames at the
  model's rate: ``floor(duration * 30)`` (see :mod:`dancejax.audio`). ``fps_out=120``
  slerps those frames up to ``4 * T`` frames (the last ones hold the last pose).
* **Root.** The model predicts joint rotations only, no root translation: every frame's
  root position is the training clips' mean root position (``stats.root_mean``), so the
  dancer dances on the spot.
* **Seed pose.** Generation starts from the genre's stored seed pose
  (``stats.seed_poses[genre]``, a real first frame of that genre's training data).
  ``seed=0`` uses it as it is; any other seed rotates each of its joints by a small random
  rotation (about 5°, from ``jax.random.key(seed)``), which gives another dance on the
  same song. The model itself is deterministic.
* **Genre.** ``genre=None`` means: the genre the model's music-genre recognizer hears in
  each song (:func:`choose_genres`; a ``heard:`` line says which, a ``warning:`` where it
  cannot place a song); models saved without a recognizer dance genre 0, with a note.
* **Chunks.** The scan runs ``chunk_size`` frames at a time (default 1024), every song of
  the batch padded to the same chunk grid, so one compiled shape serves every song
  length, device memory stays bounded for a 10-minute song, and only one chunk of
  normalised float32 features exists at a time. The model is causal, so the result equals
  one unrolled scan (up to float rounding).
* **Filter.** The continuity and the zero-phase Butterworth are :mod:`dancejax.post`'s.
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

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from dancejax import (audio, bvh, checkpoint, data, gltf, model, music_features, page,
                      quat, recognizer, skeleton, video, viz)
from dancejax import precision as precision_lib
# The post-processing lives in dancejax.post; its names stay here too, where callers of
# sample_lib have always found them.
from dancejax.post import (DEFAULT_CUTOFF_HZ, DEFAULT_FILTER_ORDER, SampleError,
                           check_filter, continuous_euler, frozen_after, lowpass, root_path,
                           to_motion)

__all__ = ["DEFAULT_CHUNK", "DEFAULT_CUTOFF_HZ", "DEFAULT_FILTER_ORDER", "SampleError",
           "check_filter", "continuous_euler", "frozen_after",
           "generate_poses", "genre_id", "lowpass", "out_paths_for", "root_path", "sample",
           "seed_pose",
           "to_motion", "Choice", "choose_genres", "generate_dances", "has_unknown_genre",
           "predict_clip"]

DEFAULT_CHUNK = 1024  # frames per compiled scan chunk (34 s at 30 fps)
SEED_JITTER_DEG = 3.0  # per-axis std of the seed-pose rotation for seed != 0 (~5° in all)


# ----------------------------------------------------------------------------------------
# The model


def genre_id(loaded: checkpoint.Bundle, name: str | None) -> int:
    """Index of genre ``name`` (exact, else case-insensitive); ``None`` means 0."""
    if name is None:
        return 0
    if name in loaded.genres:
        return loaded.genres.index(name)
    lower = [g.lower() for g in loaded.genres]
    if name.lower() in lower:
        return lower.index(name.lower())
    raise SampleError(f"unknown genre {name!r}; this model knows {', '.join(loaded.genres)}")


def has_unknown_genre(loaded: checkpoint.Bundle) -> bool:
    """Whether the model learned an "unknown genre" input (trained with genre dropout)."""
    return loaded.has_genre_embedding and loaded.config.genre_dropout > 0


class Choice(NamedTuple):
    """The genre a song is danced in: ``genre`` (the conditioning id; the unknown genre
    is ``len(genres)``), ``seed_genre`` (whose seed pose starts it), and how it was
    chosen: ``asked`` (--genre), ``heard`` (the recognizer, sure), ``unsure`` (the
    recognizer, under its threshold) or ``default`` (genre 0: the model has no
    recognizer); ``heard`` is what the recognizer heard, if it was asked."""

    genre: int
    seed_genre: int
    how: str
    heard: recognizer.Heard | None = None


def choose_genres(loaded: checkpoint.Bundle, songs: Sequence[Path], genre: str | None,
                  log: Callable[[str], None] = lambda s: None) -> list[Choice]:
    """Per song the genre to dance: ``genre`` if given; else the genre its music is heard
    as (the model's music-genre recognizer), said in a ``heard:`` line, or a ``warning:``
    where the recognizer cannot place the song (then a model with an unknown-genre input
    dances that, following the music; others dance the likeliest genre). Models without a
    recognizer dance genre 0, with a note."""
    if genre is not None:
        gid = genre_id(loaded, genre)
        if not loaded.has_genre_embedding:
            log(f"note: this model has no genre conditioning; --genre {loaded.genres[gid]} only "
                f"picks its seed pose")
        return [Choice(gid, gid, "asked")] * len(songs)
    if loaded.recognizer is None:
        if loaded.has_genre_embedding and len(loaded.genres) > 1:
            log(f"note: no --genre given and this model has no music-genre recognizer; "
                f"dancing {loaded.genres[0]!r} (the model knows {', '.join(loaded.genres)})")
        return [Choice(0, 0, "default")] * len(songs)
    out = []
    for song in songs:
        heard = loaded.recognizer.hear(song)
        gid = loaded.genres.index(heard.genre)
        where = f" ({song.name})" if len(songs) > 1 else ""
        if heard.confident:
            log(f"heard: {heard.genre} ({heard.probability:.2f}); dancing {heard.genre}{where}")
            out.append(Choice(gid, gid, "heard", heard))
            continue
        odds = ", ".join(f"{g} {p:.2f}" for g, p in heard.probabilities.items())
        if has_unknown_genre(loaded):
            what, chosen = "with no genre (the unknown-genre input: the music leads)", len(
                loaded.genres)
        else:
            what, chosen = heard.genre, gid
        log(f"warning: {song}: cannot place its genre ({odds}); dancing {what}")
        out.append(Choice(chosen, gid, "unsure", heard))
    return out


def seed_pose(loaded: checkpoint.Bundle, genre: int, seed: int = 0) -> np.ndarray:
    """The pose generation starts from, ``(J, 4)``: the genre's stored seed pose, rotated
    per joint by a small random rotation from ``jax.random.key(seed)`` unless seed is 0."""
    pose = np.asarray(loaded.stats.seed_poses[genre], np.float32)
    if seed == 0:
        return pose
    rotvec = jax.random.normal(jax.random.key(seed), pose.shape[:-1] + (3,))
    jitter = quat.exp(rotvec * math.radians(SEED_JITTER_DEG))
    return np.asarray(quat.normalize(quat.mul(pose, jitter)), np.float32)


def generate_poses(loaded: checkpoint.Bundle, features_list: Sequence[np.ndarray],
                   **kwargs) -> list[np.ndarray]:
    """The poses of :func:`generate_dances`: per song ``(T_i, J, 4)``."""
    return [d.poses for d in generate_dances(loaded, features_list, **kwargs)]


def predict_clip(graphdef: nnx.GraphDef, params: dict, stats: model.Stats,
                 example: data.Example, max_frames: int | None = None) -> model.Dance:
    """The model's dance for a corpus clip: started from the clip's first real pose and
    danced to the music paired with it (the training pairing), so that frame ``t`` of the
    result stands beside frame ``t`` of the clip.

    Returns a :class:`dancejax.model.Dance` of ``n = min(F, max_frames)`` frames: poses
    ``(n, J, 4)`` (frame 0 is the clip's own) and, for a model that travels, root ``(n,
    5)`` (frame 0, which the model did not generate, repeats frame 1's).
    """
    n = example.num_frames if max_frames is None else min(example.num_frames, max_frames)
    feats = data.normalize_audio(example.audio[:n], stats)
    seed = example.quats[:1]
    genre = jnp.asarray([example.genre_id], jnp.int32)
    (dance,) = model.generate(graphdef, params, [feats[1:]], jnp.asarray(seed), genre=genre)
    root = None if dance.root is None else np.concatenate([dance.root[:1], dance.root], 0)
    return model.Dance(poses=np.concatenate([seed, dance.poses], axis=0), root=root)


def generate_dances(loaded: checkpoint.Bundle, features_list: Sequence[np.ndarray], *,
                   genre_ids: Sequence[int] | None = None, seed: int = 0,
                   temperature: float = 1.0,
                   chunk_size: int = DEFAULT_CHUNK, graphdef: nnx.GraphDef | None = None,
                   seed_genre_ids: Sequence[int] | None = None) -> list[model.Dance]:
    """Dance for several songs at once: one batch of B = ``len(features_list)``
    (:func:`dancejax.model.generate`, features normalised inside the compiled chunk).

    Args:
      loaded: a :class:`dancejax.checkpoint.Bundle` with parameters.
      features_list: per song its raw features ``(T_i, A)`` (:func:`dancejax.audio.features`,
        float16 or float32; normalised here, one chunk at a time).
      genre_ids: per song a genre index (default 0 each). It picks the seed pose and, if
        the model has a genre embedding, the conditioning; ``len(loaded.genres)`` is the
        "unknown genre" of a model trained with genre dropout.
      seed_genre_ids: per song the genre whose seed pose starts the dance (default
        ``genre_ids``; needed with the unknown genre).
      seed: see :func:`seed_pose`; also, for a sampling model (``config.head`` "mixture"),
        every song's draws come from ``jax.random.key(seed)``.
      temperature: a sampling model's noise (:func:`dancejax.mixture.sample`).
      chunk_size: frames per compiled scan; every song is padded to a multiple of it.
      graphdef: another structure to run the parameters in (default the bundle's own).

    Returns:
      per song a :class:`dancejax.model.Dance`: ``(T_i, J, 4)`` float32 unit quaternions
      and, for a model that travels, its root output ``(T_i, 5)``; song ``i`` alone gives
      the same frames as song ``i`` in a batch (up to float rounding).
    """
    cfg = loaded.config
    feats = list(features_list)
    if not feats:
        raise ValueError("features_list is empty")
    for i, f in enumerate(feats):
        if f.ndim != 2 or f.shape[1] != cfg.audio_dim or f.shape[0] < 1:
            raise ValueError(f"features_list[{i}]: expected (T >= 1, {cfg.audio_dim}), "
                             f"got {f.shape}")
    if isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size < 1:
        raise ValueError(f"chunk_size must be a positive int, got {chunk_size!r}")
    bsz = len(feats)
    genres = np.zeros(bsz, np.int32) if genre_ids is None else np.asarray(genre_ids, np.int32)
    top = len(loaded.genres) + (1 if has_unknown_genre(loaded) else 0)
    if genres.shape != (bsz,) or genres.min() < 0 or genres.max() >= top:
        raise ValueError(f"genre_ids: expected {bsz} indices in [0, {top}), got {genre_ids!r}")
    seeds = genres if seed_genre_ids is None else np.asarray(seed_genre_ids, np.int32)
    if seeds.shape != (bsz,) or seeds.min() < 0 or seeds.max() >= len(loaded.genres):
        raise ValueError(f"seed_genre_ids: expected {bsz} indices in "
                         f"[0, {len(loaded.genres)}), got {seed_genre_ids!r}")
    pose = jnp.asarray(np.stack([seed_pose(loaded, int(g), seed) for g in seeds]))
    stats = (jnp.asarray(loaded.stats.audio_mean, jnp.float32),
             jnp.asarray(loaded.stats.audio_std, jnp.float32))
    return model.generate(graphdef or loaded.graphdef, loaded.params, feats, pose,
                          genre=jnp.asarray(genres) if loaded.has_genre_embedding else None,
                          chunk_size=chunk_size, audio_stats=stats,
                          key=jax.random.key(seed), temperature=temperature)


# ----------------------------------------------------------------------------------------
# Files


def _base(path: Path) -> str:
    name = path.name
    for suffix in (".bvh.gz", ".bvh", ".glb"):
        if name.lower().endswith(suffix) and len(name) > len(suffix):
            return name[:-len(suffix)]
    return path.stem or name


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
    base = _base(out)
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


def sample(checkpoint_path: str | os.PathLike, audio_paths: Sequence[str | os.PathLike],
           out_paths: Sequence[str | os.PathLike], *, overwrite: bool = False, seed: int = 0,
           temperature: float = 1.0,
           genre: str | None = None, fps: float | None = None,
           filter_order: int = DEFAULT_FILTER_ORDER, cutoff: float = DEFAULT_CUTOFF_HZ,
           plot: bool = False, video: bool = False, view: bool = False,
           chunk_size: int = DEFAULT_CHUNK, in_place: bool = False,
           precision: str = "auto", log: Callable[[str], None] = print) -> list[Path]:
    """Dance to every song in ``audio_paths``, one file per song at ``out_paths``: BVH
    (``.bvh``, ``.bvh.gz``) or binary glTF (``.glb``, :func:`dancejax.gltf.write_glb`),
    as each name says.

    A model that travels (``config.predict_root``) moves the dancer across the floor with
    planted feet held (:func:`to_motion`); ``in_place`` keeps the root still instead.

    ``plot`` adds ``<name>.png`` (:func:`dancejax.viz.plot_dynamics`), ``video`` adds
    ``<name>.mp4``, the figure in 3D with the music (:func:`dancejax.video.render_video`;
    ``<name>.gif``, a stick figure without sound, where there is no ffmpeg), ``view`` adds
    ``<name>.html``, the dance in 3D in any browser with the song
    (:func:`dancejax.page.write_page`), beside each dance. ``precision``: of the matrix
    products, "auto", "f32" or "bf16" (:mod:`dancejax.precision`).
    Everything that can be checked is checked before any computation (outputs, settings,
    checkpoint, genre, that each song opens); nothing is written if that fails. Returns
    every path written, in order.
    """
    audio_paths = [Path(p) for p in audio_paths]
    out_paths = [Path(p) for p in out_paths]
    extras = _check_request(audio_paths, out_paths, seed, fps, filter_order, cutoff,
                            Extras(plot, video, view), overwrite)
    if not (isinstance(temperature, (int, float)) and math.isfinite(temperature)
            and temperature >= 0):
        raise SampleError(f"temperature must be a number >= 0, got {temperature!r}")
    try:
        chosen, _ = precision_lib.resolve(precision)
    except ValueError as e:
        raise SampleError(str(e)) from None
    loaded = checkpoint.Bundle.load(checkpoint_path)
    fps_out = float(fps or loaded.fps)
    check_filter(fps_out, filter_order, cutoff)
    kind = loaded.config.audio_features
    if loaded.config.audio_dim != music_features.feature_dim(kind):
        raise SampleError(f"{checkpoint_path}: the model takes {loaded.config.audio_dim} "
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
    written: list[Path] = []
    for song, out, dance, extra, c in zip(audio_paths, out_paths, dances, extras, choices):
        name = loaded.genres[c.genre] if c.genre < len(loaded.genres) else "no genre"
        motion = to_motion(loaded, dance.poses, fps_out=fps_out, filter_order=filter_order,
                           cutoff=cutoff, root=dance.root, in_place=in_place)
        meta = {"song": song.name, "genre": name, "seed": seed,
                "temperature": float(temperature) if loaded.config.head == "mixture" else None,
                "model": str(checkpoint_path)}
        written += _write_dance(loaded, song, out, motion, dance.poses, extra, fps_out=fps_out,
                                title=f"{song.name}: {name}", overwrite=overwrite, log=log,
                                meta=meta)
    return written


def _check_request(audio_paths: list[Path], out_paths: list[Path], seed: int,
                   fps: float | None, filter_order: int, cutoff: float, asked: Extras,
                   overwrite: bool) -> list[Extras]:
    """Everything about a request that can be checked before loading the model; returns
    the files beside each output (``asked``: which kinds, as booleans)."""
    if not audio_paths:
        raise SampleError("no song given")
    if len(audio_paths) != len(out_paths):
        raise SampleError(f"{len(audio_paths)} song(s) but {len(out_paths)} output path(s)")
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**31:
        raise SampleError(f"seed must be an integer in [0, 2**31), got {seed!r}")
    extras = [_extras(o, bool(asked.plot), bool(asked.video), bool(asked.page))
              for o in out_paths]
    _check_writable(out_paths + [e for ex in extras for e in ex if e is not None], overwrite)
    for o in out_paths:  # an output of a type not written is an error before any work
        gltf.check_suffix(o, gltf.WRITABLE, "output")
    if fps is not None and not (math.isfinite(fps) and fps > 0):
        raise SampleError(f"fps must be positive, got {fps!r}")
    if fps is not None:
        check_filter(fps, filter_order, cutoff)
    for p in audio_paths:
        audio.duration(p)  # opens each song (AudioError) before anything is computed
    return extras


def _write_dance(loaded: checkpoint.Bundle, song: Path, out: Path, motion: bvh.Motion,
                 q: np.ndarray, extra: Extras, *, fps_out: float, title: str,
                 overwrite: bool, log: Callable[[str], None], meta: dict | None = None
                 ) -> list[Path]:
    """One song's dance file (and its plot, video and page) of ``motion`` (from the
    model's poses ``q``); returns the paths written. ``meta``: how it was made (song,
    genre, seed, temperature, model), kept in a glb's ``asset.extras["dancejax"]``."""
    out.parent.mkdir(parents=True, exist_ok=True)
    written = [gltf.write_dance(motion, out, overwrite=overwrite, meta=meta)]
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
            written.append(viz.render_video(loaded.skeleton, skeleton.motion_positions(motion),
                                            extra.video, fps_out, overwrite=overwrite))
        log(f"wrote {extra.video}")
    if extra.page is not None:
        written.append(page.write_page(motion, extra.page, audio_path=song,
                                       overwrite=overwrite))
        log(f"wrote {extra.page} (open it in a browser)")
    return written
