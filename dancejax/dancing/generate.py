"""How a trained model dances: the one generation path.

Every dance a trained model makes starts here: ``sample.py`` (:mod:`dancejax.dancing.sampling`),
``python -m dancejax evaluate``, training's prediction exports (:func:`predict_clip`),
``bench/`` and the live :class:`dancejax.Dancer` all take the genre (:func:`genre_id`,
:func:`choose_genres`) and the seed pose (:func:`seed_pose`) from this module, and all run
the model through :func:`unroll_chunk`: the one generation loop, :func:`generate`, a chunk
of frames per compiled call for a batch of whole songs (:func:`generate_dances` for a
trained model's songs, :func:`predict_clip` for a corpus clip), the ``Dancer`` one frame
per call as the audio comes.

Per song::

    raw STFT magnitudes (T, A), T = floor(duration * 30)
      --normalise per chunk (log1p, z-score with the training statistics,
        dancejax.nn.stats.normalize_audio, inside the compiled chunk: fused on all cores)-->
      --model: audio encoder + lax.scan over one chunk, carrying LSTM states and last pose-->
      unit quaternions (T, J, 4) (and, for a model that travels, its root output (T, 5))

What is fixed here, and why:

* **Seed pose.** Generation starts from the genre's stored seed pose
  (``stats.seed_poses[genre]``, a real first frame of that genre's training data).
  ``seed=0`` uses it as it is; any other seed rotates each of its joints by a small random
  rotation (about 5°, from ``jax.random.key(seed)``), which gives another dance on the
  same song. A deterministic model is otherwise deterministic; a sampling model draws from
  ``jax.random.key(seed)``.
* **Genre.** ``genre=None`` means: the genre the model's music-genre recognizer hears in
  each song (:func:`choose_genres`; a ``heard:`` line says which, a ``warning:`` where it
  cannot place a song); models saved without a recognizer dance genre 0, with a note.
* **Chunks.** The scan runs ``chunk_size`` frames at a time (default 1024), every song of
  the batch padded to the same chunk grid, so one compiled shape serves every song
  length, device memory stays bounded for a 10-minute song, and only one chunk of
  normalised float32 features exists at a time. The model is causal, so the result equals
  one unrolled scan (up to float rounding), and the ``Dancer``'s frames too.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from dancejax.motion import quat
from dancejax.audio import recognizer
from dancejax.nn import cell, checkpoint, unroll
from dancejax.nn.cell import ROOT_OUT
from dancejax.nn.stats import Stats, normalize_audio
from dancejax.corpus import dataset
from dancejax.dancing.settings import SampleError, check_chunk_size, check_temperature

__all__ = ["DEFAULT_CHUNK", "Choice", "Dance", "choose_genres", "generate", "generate_dances",
           "generate_poses", "genre_id", "has_unknown_genre", "predict_clip", "seed_pose",
           "unroll_chunk"]

DEFAULT_CHUNK = 1024  # frames per compiled scan chunk (34 s at 30 fps)
SEED_JITTER_DEG = 3.0  # per-axis std of the seed-pose rotation for seed != 0 (~5° in all)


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


class Dance(NamedTuple):
    """A generated dance: ``poses (T, J, 4)`` and, for a model that travels, ``root
    (T, 5)``: per frame its root features (normalised,
    :func:`dancejax.nn.stats.normalize_root`) and the left and right foot's contact
    logits; None otherwise."""

    poses: np.ndarray
    root: np.ndarray | None = None


def unroll_chunk(graphdef, params, audio, audio_stats, pose, carry, genre, root=None,
                 draw=None):
    """One chunk ``(B, C, A)`` -> the poses and the final state (and, for a model that
    travels, its root output; ``root`` continues the previous chunk's). With
    ``audio_stats = (mean, std)`` the chunk is raw STFT magnitudes, normalised here
    (:func:`dancejax.nn.stats.normalize_audio` in the compiled program: one fused pass on
    every core instead of three single-threaded NumPy ones). ``draw = (keys (B,), start,
    temperature)`` for a mixture head: each song's key, the chunk's first frame."""
    if audio_stats is not None:
        audio = normalize_audio(audio, *audio_stats, xp=jnp)
    net = cell.merge(graphdef, params)
    keys, start, temperature = (None, 0, 1.0) if draw is None else draw
    if not net.root_out:
        return unroll.unroll(net, audio, pose, genre=genre, deterministic=True, carry=carry,
                             key=keys, start=start, temperature=temperature)[::2]
    poses, roots, final = unroll.unroll(net, audio, pose, genre=genre, deterministic=True,
                                        carry=carry, seed_root=root, key=keys, start=start,
                                        temperature=temperature)
    return (poses, roots), final


unroll_chunk_jit = jax.jit(unroll_chunk, static_argnums=0)


def generate(graphdef: nnx.GraphDef, params: dict, audio, seed_pose, *,
             genre: jax.Array | None = None, chunk_size: int | None = None,
             audio_stats: tuple[Any, Any] | None = None, key: jax.Array | None = None,
             temperature: float = 1.0) -> list[Dance]:
    """The generation loop: dance for B songs at once, a chunk of frames per compiled
    call (:func:`unroll_chunk`); always the model's own previous output, no dropout.

    Args:
      graphdef, params: from :func:`dancejax.nn.cell.init`, :func:`~dancejax.nn.cell.split`
        or a loaded checkpoint.
      audio: B arrays ``(T_i, A)`` (a ``(B, T, A)`` array is B of them), NumPy or jax;
        normalised features, or raw magnitudes with ``audio_stats``.
      seed_pose: ``(B, J, 4)`` the pose fed into the first step.
      genre: ``(B,)`` int, for a model with a genre embedding.
      chunk_size: frames per compiled scan (None: the longest song in one). Every chunk
        is zero-padded to this size (the model is causal, so padding cannot change the
        frames kept), so one shape serves every length, and the LSTM states and last pose
        carry from chunk to chunk: the result equals one unrolled scan (up to float
        rounding), and only one chunk of features is on the device at a time.
      audio_stats: ``(mean (A,), std (A,))`` to normalise raw features chunk by chunk.
      key, temperature: a mixture head's sampling (:func:`dancejax.nn.mixture.sample`): every
        song draws from ``key`` (default ``jax.random.key(0)``), frame ``t`` from
        ``fold_in(key, t)``, so the chunking and the batch change nothing; temperature 0
        is the mode (no randomness). A pose head ignores both.

    Returns:
      per song a :class:`Dance`: ``(T_i, J, 4)`` float32 NumPy unit quaternions and, for a
      model that travels, its root output ``(T_i, 5)``; song ``i`` alone gives the same
      frames as song ``i`` in a batch (up to float rounding).
    """
    feats = list(audio)
    if not feats:
        raise ValueError("audio holds no song")
    lengths = [int(np.shape(f)[0]) for f in feats]
    total = max(lengths)
    chunk = total if chunk_size is None else check_chunk_size(chunk_size)
    bsz = len(feats)
    num_joints = seed_pose.shape[-2]
    net = cell.merge(graphdef, params)
    carry, travels = net.init_carry(bsz), bool(net.root_out)
    pose = jnp.asarray(seed_pose)
    root = jnp.zeros((bsz, 3), jnp.float32) if travels else None
    # Raw features travel as they are (float16 from clips.song_features: half the bytes).
    dtype = np.float16 if all(np.asarray(f[:1]).dtype == np.float16 for f in feats) else (
        np.float32)
    buf = np.zeros((bsz, chunk, np.shape(feats[0])[1]), dtype)
    out = np.empty((bsz, total, num_joints, 4), np.float32)
    out_root = np.empty((bsz, total, ROOT_OUT), np.float32) if travels else None
    draws = None
    if net.mixture:
        temperature = check_temperature(temperature)
        keys = jnp.broadcast_to(jax.random.key(0) if key is None else key, (bsz,))
        temp = jnp.asarray(temperature, jnp.float32)
    for start in range(0, total, chunk):
        if net.mixture:
            draws = (keys, jnp.asarray(start, jnp.int32), temp)
        buf[:] = 0.0  # past a song's end: padding, never kept (the model is causal)
        for b, f in enumerate(feats):
            piece = np.asarray(f[start:start + chunk])
            buf[b, :len(piece)] = piece
        kept = min(chunk, total - start)
        if travels:
            (poses, roots), (carry, pose, root) = unroll_chunk_jit(
                graphdef, params, buf, audio_stats, pose, carry, genre, root, draws)
            out_root[:, start:start + kept] = np.asarray(roots[:, :kept])
        else:
            poses, (carry, pose, _) = unroll_chunk_jit(graphdef, params, buf, audio_stats,
                                                        pose, carry, genre, None, draws)
        out[:, start:start + kept] = np.asarray(poses[:, :kept])
    if bsz == 1:  # the one song is the whole buffer: no copy (a 1-hour dance is 74 MB)
        return [Dance(out[0], None if out_root is None else out_root[0])]
    return [Dance(out[b, :n].copy(), None if out_root is None else out_root[b, :n].copy())
            for b, n in enumerate(lengths)]


def generate_poses(loaded: checkpoint.Bundle, features_list: Sequence[np.ndarray],
                   **kwargs) -> list[np.ndarray]:
    """The poses of :func:`generate_dances`: per song ``(T_i, J, 4)``."""
    return [d.poses for d in generate_dances(loaded, features_list, **kwargs)]


def predict_clip(graphdef: nnx.GraphDef, params: dict, stats: Stats,
                 example: dataset.Example, max_frames: int | None = None) -> Dance:
    """The model's dance for a corpus clip: started from the clip's first real pose and
    danced to the music paired with it (the training pairing), so that frame ``t`` of the
    result stands beside frame ``t`` of the clip.

    Returns a :class:`Dance` of ``n = min(F, max_frames)`` frames: poses
    ``(n, J, 4)`` (frame 0 is the clip's own) and, for a model that travels, root ``(n,
    5)`` (frame 0, which the model did not generate, repeats frame 1's).
    """
    n = example.num_frames if max_frames is None else min(example.num_frames, max_frames)
    feats = normalize_audio(example.audio[:n], stats.audio_mean, stats.audio_std)
    seed = example.quats[:1]
    genre = jnp.asarray([example.genre_id], jnp.int32)
    (dance,) = generate(graphdef, params, [feats[1:]], jnp.asarray(seed), genre=genre)
    root = None if dance.root is None else np.concatenate([dance.root[:1], dance.root], 0)
    return Dance(poses=np.concatenate([seed, dance.poses], axis=0), root=root)


def generate_dances(loaded: checkpoint.Bundle, features_list: Sequence[np.ndarray], *,
                   genre_ids: Sequence[int] | None = None, seed: int = 0,
                   temperature: float = 1.0,
                   chunk_size: int = DEFAULT_CHUNK, graphdef: nnx.GraphDef | None = None,
                   seed_genre_ids: Sequence[int] | None = None) -> list[Dance]:
    """Dance for several songs at once: one batch of B = ``len(features_list)``
    (:func:`generate`, features normalised inside the compiled chunk).

    Args:
      loaded: a :class:`dancejax.nn.checkpoint.Bundle` with parameters.
      features_list: per song its raw features ``(T_i, A)`` (:func:`dancejax.audio.stft.features`,
        float16 or float32; normalised here, one chunk at a time).
      genre_ids: per song a genre index (default 0 each). It picks the seed pose and, if
        the model has a genre embedding, the conditioning; ``len(loaded.genres)`` is the
        "unknown genre" of a model trained with genre dropout.
      seed_genre_ids: per song the genre whose seed pose starts the dance (default
        ``genre_ids``; needed with the unknown genre).
      seed: see :func:`seed_pose`; also, for a sampling model (``config.head`` "mixture"),
        every song's draws come from ``jax.random.key(seed)``.
      temperature: a sampling model's noise (:func:`dancejax.nn.mixture.sample`).
      chunk_size: frames per compiled scan; every song is padded to a multiple of it.
      graphdef: another structure to run the parameters in (default the bundle's own).

    Returns:
      per song a :class:`Dance`: ``(T_i, J, 4)`` float32 unit quaternions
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
    check_chunk_size(chunk_size)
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
    audio_stats = (jnp.asarray(loaded.stats.audio_mean, jnp.float32),
                   jnp.asarray(loaded.stats.audio_std, jnp.float32))
    return generate(graphdef or loaded.graphdef, loaded.params, feats, pose,
                    genre=jnp.asarray(genres) if loaded.has_genre_embedding else None,
                    chunk_size=chunk_size, audio_stats=audio_stats,
                    key=jax.random.key(seed), temperature=temperature)
