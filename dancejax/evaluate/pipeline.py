"""The whole evaluation: generate the dances, build the references, score every row
(see :mod:`dancejax.evaluate`)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from dancejax.core import io
from dancejax.motion import beats as beats_lib, ground, skeleton
from dancejax.audio import decode, recognizer
from dancejax.nn import checkpoint, precision as precision_lib
from dancejax.corpus import clips, dataset as dataset_lib, files
from dancejax.dancing import beat_sync as beat_sync_lib, generate, post, settings
from dancejax.evaluate.references import EvaluateError, build_references
from dancejax.evaluate.scores import (NOVELTY_FRAC, Segment, Songs, figures, loudness, mean_pose,
                                      yardstick)

DEFAULT_CHECKPOINT = checkpoint.bundled_model()  # the installed copy, from any folder
# The long test: 11 minutes at 30 fps (the thesis's was 13,000 frames, 7.2 minutes): freezing,
# and how far a travelling dancer gets from the start.
LONG_FRAMES = 19800


def _genre_of_song(path: Path, given: str | None, genres: Sequence[str]) -> str:
    if given is not None:
        name = given
    else:
        name = path.parent.parent.name if path.parent.name == "music" else path.parent.name
    if name not in genres:
        source = "--song-genre" if given else "its folder"
        raise EvaluateError(f"{path}: genre {name!r} (from {source}) is not one of the "
                             f"model's genres: {', '.join(genres)}")
    return name


def measured_dance(loaded, quats: np.ndarray, raw: bool, root: np.ndarray | None = None,
                   filter_order: int = post.DEFAULT_FILTER_ORDER,
                   cutoff: float = post.DEFAULT_CUTOFF_HZ) -> np.ndarray:
    """The dance's rotations as measured: what sample.py writes (filtered BVH) unless
    ``raw``. ``root``: a travelling model's root output (its feet are locked)."""
    return measured(loaded, quats, raw, root, filter_order, cutoff)[1]


def measured(loaded, quats: np.ndarray, raw: bool, root: np.ndarray | None = None,
             filter_order: int = post.DEFAULT_FILTER_ORDER,
             cutoff: float = post.DEFAULT_CUTOFF_HZ) -> tuple[np.ndarray, np.ndarray]:
    """``(root path (T, 3), rotations (T, J, 4))`` of a dance as measured: what sample.py
    writes (the BVH low-pass filtered with ``filter_order`` and ``cutoff``, as sample.py's
    flags, travelling and with planted feet held where the model travels) unless ``raw``
    (the model's own output, its root path integrated)."""
    if raw:
        path = (post.root_path(loaded.stats, loaded.fps, root, quats) if root is not None else
                np.repeat(np.asarray(loaded.stats.root_mean, np.float32)[None], len(quats), 0))
        return path, quats
    return skeleton.motion_to_pose(post.to_motion(
        loaded.skeleton, loaded.stats, loaded.fps, quats, root=root, filter_order=filter_order,
        cutoff=cutoff))


class _Dances:
    """Every dance of one model, generated in one batch: per (genre asked, song) the dance
    as measured, and one long generation per genre (its first song, looped)."""

    def __init__(self, loaded: checkpoint.Bundle, jobs: Sequence[tuple[int, Path]],
                 longs: Sequence[tuple[int, Path]], long_frames: int, raw: bool,
                 cache: Path | None, songs_info: Songs,
                 seeds: dict[tuple[int, Path], int] | None = None, precision: str = "f32",
                 filt: tuple[int, float] = (post.DEFAULT_FILTER_ORDER,
                                            post.DEFAULT_CUTOFF_HZ),
                 sampling: tuple[int, float] = (0, 1.0), beat_sync: bool = True):
        fps = loaded.config.fps
        keys = [(gid, path, False) for gid, path in dict.fromkeys(jobs)]
        keys += [(gid, path, True) for gid, path in longs] if long_frames > 0 else []
        feats = []
        song_feats: dict[Path, np.ndarray] = {}
        for gid, path, is_long in keys:
            if path not in song_feats:
                song_feats[path] = clips.song_features(path, fps, cache,
                                                      loaded.config.audio_features)
            f = song_feats[path]
            feats.append(f[np.arange(long_frames) % len(f)] if is_long else f)
        seeds = seeds or {}
        out = generate.generate_dances(
            loaded, feats, genre_ids=[k[0] for k in keys],
            seed_genre_ids=[seeds.get(k[:2], k[0]) for k in keys],
            seed=sampling[0], temperature=sampling[1],
            graphdef=precision_lib.graphdef_for(loaded.graphdef, loaded.params, precision))
        # With beat_sync, every dance as sample.py writes it (re-timed onto its song's
        # beats, the long one onto the looped song's) and, in ``plain``, as generated.
        self.segments: dict[tuple[int, Path], Segment] = {}
        self.long: dict[int, Segment] = {}
        self.plain: dict[tuple[int, Path], Segment] = {}
        self.plain_long: dict[int, Segment] = {}
        self.synced: dict[tuple[int, Path], beat_sync_lib.BeatSync] = {}
        for (gid, path, is_long), dance, f in zip(keys, out, feats):
            beats = (songs_info.looped_beats(path, 0, long_frames) if is_long
                     else songs_info.beats(path)[0])
            key = gid if is_long else (gid, path)
            plain = self._segment(loaded, dance, raw, filt, beats, f, is_long)
            (self.plain_long if is_long else self.plain)[key] = plain
            if beat_sync:
                dance, synced = beat_sync_lib.beat_sync(loaded.skeleton, dance, beats, fps)
                if not is_long:
                    self.synced[key] = synced
            (self.long if is_long else self.segments)[key] = (
                self._segment(loaded, dance, raw, filt, beats, f, is_long) if beat_sync
                else plain)

    @staticmethod
    def _segment(loaded, dance, raw: bool, filt: tuple[int, float], beats: np.ndarray,
                 feats: np.ndarray, is_long: bool) -> Segment:
        root, q = measured(loaded, dance.poses, raw, dance.root, *filt)
        return Segment(quats=q, raw_root=dance.poses[:, 0], root=root,
                       music_beats=np.zeros(0) if is_long else beats,
                       loudness=loudness(feats))

    def of(self, gid: int, paths: Sequence[Path], plain: bool = False) -> list[Segment]:
        return [(self.plain if plain else self.segments)[(gid, p)] for p in paths]


def _generate(loaded: checkpoint.Bundle, by_genre: dict[str, list[Path]],
              genres: Sequence[str], long_frames: int, raw: bool, cache: Path | None,
              songs_info: Songs, heard: dict[Path, generate.Choice] | None = None,
              precision: str = "f32", filt: tuple[int, float] = (
                  post.DEFAULT_FILTER_ORDER, post.DEFAULT_CUTOFF_HZ),
              sampling: tuple[int, float] = (0, 1.0), beat_sync: bool = True) -> _Dances:
    """Each genre danced to its songs (with the long test) and to every other genre's
    songs; and, given ``heard``, each song danced in the genre chosen for it."""
    every = [p for v in by_genre.values() for p in v]
    jobs = [(genres.index(g), p) for g in by_genre for p in every]
    seeds = {}
    for p, c in (heard or {}).items():
        jobs.append((c.genre, p))
        seeds[(c.genre, p)] = c.seed_genre
    longs = [(genres.index(g), v[0]) for g, v in by_genre.items() if v]
    return _Dances(loaded, jobs, longs, long_frames, raw, cache, songs_info, seeds, precision,
                   filt, sampling, beat_sync)


def check_match(loaded, dataset: dataset_lib.Dataset, where: str) -> None:
    """EvaluateError (naming ``where``) unless the model's genres and skeleton are the
    corpus's."""
    if tuple(loaded.genres) != tuple(dataset.genres):
        raise EvaluateError(f"{where}: the model's genres ({', '.join(loaded.genres)}) are not "
                            f"the corpus's ({', '.join(dataset.genres)})")
    if loaded.skeleton.names != dataset.skeleton.names:
        raise EvaluateError(f"{where}: the model's skeleton is not the corpus's")


def evaluate(checkpoint_path: str | os.PathLike | None, data_root: str | os.PathLike = "data", *,
             songs: Sequence[str | os.PathLike] | None = None, song_genre: str | None = None,
             baseline_checkpoint: str | os.PathLike | None = None,
             long_frames: int = LONG_FRAMES, raw: bool = False,
             cache_dir: str | os.PathLike | None = None, progress: bool = False,
             precision: str = "f32", filter_order: int = post.DEFAULT_FILTER_ORDER,
             cutoff: float = post.DEFAULT_CUTOFF_HZ, seed: int = 0,
             temperature: float = 1.0, beat_sync: bool = True,
             log: Callable[[str], None] = lambda s: None) -> dict[str, Any]:
    """Run the whole evaluation of the model at ``checkpoint_path`` (None: the bundled
    model); returns the results (the JSON that is written).

    ``beat_sync``: every dance is re-timed onto its song's beats, as sample.py writes it
    (:func:`dancejax.dancing.beat_sync.beat_sync`; the long one onto its looped song's), and
    each genre gets a ``model, no beat sync`` row, the same dances as generated; the model
    row's ``beat_sync`` holds what the warp did. Off with ``raw`` (the model's own output).
    Recorded as ``results["beat_sync"]``.

    ``filter_order``, ``cutoff``: the low-pass filter of the measured BVH, as sample.py's
    ``--filter-order``/``--cutoff`` (order 0: unfiltered; ignored with ``raw``); recorded as
    ``results["filter"]``.

    ``precision`` of the dances' matrix products (:mod:`dancejax.nn.precision`): "f32" by
    default, so that figures compare across machines; "auto" or "bf16" measure what
    ``sample.py`` makes on bf16 hardware. Recorded as ``results["precision"]``.

    ``seed``, ``temperature``: as sample.py's (a sampling model's draws; recorded as
    ``results["sampling"]`` unless 0 and 1).

    ``results["genres"][genre]["rows"]`` maps each dance (``model``, ``replica``,
    ``mean pose``, ``real clip``, ``other genre``) to :func:`figures`;
    ``results["genres"][genre]["real clips"]`` is :func:`yardstick`.
    """
    if long_frames < 0:
        raise EvaluateError(f"--long-frames must not be negative, got {long_frames}")
    try:
        precision, _ = precision_lib.resolve(precision)
    except ValueError as e:
        raise EvaluateError(str(e)) from None
    filt, sampling = (filter_order, cutoff), (int(seed), float(temperature))
    cache = Path(cache_dir) if cache_dir else io.default_cache_dir()
    checkpoint_path, loaded, replica = _models(checkpoint_path, baseline_checkpoint, filt)
    given = [Path(s) for s in songs or []]
    for p in given:
        decode.duration(p)  # every song opens, before the long work
    log(f"loading the corpus {data_root} (split of seed {loaded.config.seed})")
    dataset = dataset_lib.load_dataset(data_root, loaded.config, cache_dir=cache, progress=progress)
    notes = _check_models(loaded, replica, dataset, data_root)
    for n in notes:
        log(f"note: {n}")
    by_genre = _songs_by_genre(given, song_genre, dataset, data_root, notes)
    fps = float(loaded.config.fps)
    refs = build_references(dataset, fps, log)
    songs_info = Songs(fps)
    log("generating: " + ", ".join(f"{g}: {', '.join(p.name for p in v)}"
                                   for g, v in by_genre.items())
        + (f" (+ {long_frames} frames per genre)" if long_frames else ""))
    every = [p for v in by_genre.values() for p in v]
    heard = (dict(zip(every, generate.choose_genres(loaded, every, None)))
             if loaded.recognizer is not None else None)
    sync = bool(beat_sync) and not raw
    gen = _generate(loaded, by_genre, dataset.genres, long_frames, raw, cache, songs_info,
                    heard, precision, filt, sampling, sync)
    rep = None
    if replica is not None:
        log("generating with the replica")
        rep = _generate(replica, by_genre, dataset.genres, long_frames, raw, cache, songs_info,
                        precision=precision, filt=filt, beat_sync=sync)
    results = _header(loaded, refs, checkpoint_path, data_root, baseline_checkpoint,
                      long_frames, raw, notes)
    _record_settings(results, precision, raw, filt, sync, sampling)
    results["recognizer"] = _recognizer_figures(loaded, dataset, cache, log)
    real = _RealClips(dataset, songs_info)
    for g, paths in by_genre.items():
        log(f"scoring {g}")
        results["genres"][g] = _score_genre(g, paths, refs, gen, rep, real, long_frames,
                                            by_genre, heard)
    return results


def _models(checkpoint_path, baseline_checkpoint, filt: tuple[int, float]
            ) -> tuple[Any, checkpoint.Bundle, checkpoint.Bundle | None]:
    """``(the checkpoint's path, the model, the replica or None)``: the bundled model where
    no path is given; EvaluateError for a filter the model's frame rate cannot take."""
    if checkpoint_path is None:
        checkpoint_path = checkpoint.bundled_model()
    loaded = checkpoint.Bundle.load(checkpoint_path)
    try:  # the dances are measured at the model's rate
        post.check_filter(loaded.config.fps, *filt)
    except settings.SampleError as e:
        raise EvaluateError(str(e)) from None
    replica = checkpoint.Bundle.load(baseline_checkpoint) if baseline_checkpoint else None
    return checkpoint_path, loaded, replica


def _record_settings(results: dict, precision: str, raw: bool, filt: tuple[int, float],
                     sync: bool, sampling: tuple[int, float]) -> None:
    """How the dances were made, in ``results`` (the defaults keep the older layout)."""
    if precision != "f32":  # f32 results keep their layout
        results["precision"] = precision
    if not raw:
        results["filter"] = {"order": filt[0], "cutoff_hz": filt[1]}
    results["beat_sync"] = sync
    results.update({"sampling": dict(zip(("seed", "temperature"), sampling))}
                   if sampling != (0, 1.0) else {})  # the defaults keep the layout


def _recognizer_figures(loaded: checkpoint.Bundle, dataset: dataset_lib.Dataset,
                        cache: Path | None, log) -> dict[str, Any] | None:
    """The model's music-genre recognizer, leave-one-song-out over every song of the
    corpus (training and validation), per 10-s window; None for a model without one."""
    if loaded.recognizer is None:
        return None
    songs = {g: list(dataset.train_songs[g]) + list(dataset.val_songs[g])
             for g in dataset.genres}
    log("the music-genre recognizer, leave-one-song-out")
    res = recognizer.leave_one_song_out(songs, dataset.genres,
                                        augment=loaded.config.recognizer_augment,
                                        cache_dir=cache)
    return dict(res, augment=loaded.config.recognizer_augment)


def _check_models(loaded: checkpoint.Bundle, replica: checkpoint.Bundle | None,
                  dataset: dataset_lib.Dataset, data_root) -> list[str]:
    """Errors where a model does not fit the corpus; notes where the figures may mislead."""
    check_match(loaded, dataset, str(loaded.path))
    notes = []
    if len(dataset.genres) < 2:
        notes.append(f"a model of one genre ({dataset.genres[0]}): no genre accuracy (the "
                     f"genre classifier needs two genres); the other figures compare with "
                     f"that genre's real clips as for any model")
    digest = loaded.info.get("data_digest")
    if digest and digest != files.data_digest(data_root):
        notes.append(f"{data_root} is not the corpus this model was trained on (data digest "
                     f"differs): its validation split may not be held out")
    if replica is not None:
        check_match(replica, dataset, str(replica.path))
        config = loaded.config
        if replica.config.seed != config.seed or (
                replica.config.val_songs_per_genre, replica.config.val_clips_per_genre) != (
                config.val_songs_per_genre, config.val_clips_per_genre):
            notes.append("the replica was trained with another split: the validation songs "
                         "may have been among its training songs")
    return notes


def _songs_by_genre(given: list[Path], song_genre: str | None, dataset: dataset_lib.Dataset,
                    data_root, notes: list[str]) -> dict[str, list[Path]]:
    """The songs to dance to, per genre: ``given`` (genre from its folder or
    ``song_genre``), else each genre's validation songs."""
    genres = list(dataset.genres)
    if not given:
        by_genre = {g: list(dataset.val_songs[g]) for g in genres if dataset.val_songs[g]}
        if not by_genre:
            raise EvaluateError(f"{data_root}: no validation song in any genre (every genre "
                                f"needs two songs or more)")
        return by_genre
    by_genre = {g: [] for g in genres}
    for p in given:
        by_genre[_genre_of_song(p, song_genre, genres)].append(p)
    train_names = {s.name for v in dataset.train_songs.values() for s in v}
    for p in given:
        if p.name in train_names:
            notes.append(f"{p.name} is one of the training songs")
    return {g: v for g, v in by_genre.items() if v}


def _header(loaded, refs, checkpoint_path, data_root, baseline_checkpoint, long_frames, raw,
            notes) -> dict[str, Any]:
    return {
        "checkpoint": str(checkpoint_path), "data": str(data_root),
        "baseline_checkpoint": str(baseline_checkpoint) if baseline_checkpoint else None,
        "epoch": loaded.info.get("epoch"), "fps": float(loaded.config.fps),
        "long_frames": long_frames,
        "measured": "raw model output" if raw else "the filtered BVH that sample.py writes",
        "classifier": {"kind": "multinomial logistic regression on z-scored "
                               "classifier_features of 4-s windows",
                       "windows": refs.classifier_windows,
                       "leave_one_take_out_accuracy": refs.loto_all,
                       "per_genre": refs.loto},
        "novelty": {"typical_distance": refs.novelty_typical,
                    "threshold": NOVELTY_FRAC * refs.novelty_typical,
                    "training_windows": int(len(refs.novelty_windows))},
        "notes": notes, "genres": {},
    }


class _RealClips:
    """The validation clips per genre, as segments with the music paired in training."""

    def __init__(self, dataset: dataset_lib.Dataset, songs_info: Songs):
        self.genres = list(dataset.genres)
        self.songs_info = songs_info
        self.song_paths = {s.name: s for v in list(dataset.val_songs.values())
                           + list(dataset.train_songs.values()) for s in v}
        self.val = {g: [ex for ex in dataset.val if ex.genre == g] for g in self.genres}

    def segment(self, ex: dataset_lib.Example, refs) -> Segment:
        beats = self.songs_info.looped_beats(self.song_paths[ex.song], ex.offset,
                                             ex.num_frames)
        pts = refs.foot_points(ex.root, ex.quats)
        own = (None if pts is None else
               ground.floor_height(pts[..., ground.UP].reshape(len(pts), -1)))
        return Segment(quats=ex.quats, raw_root=ex.quats[:, 0], music_beats=beats,
                       root=ex.root, floor=own)

    def of_other_genres(self, g: str) -> list[dataset_lib.Example]:
        i = self.genres.index(g)
        return [ex for h in self.genres[i + 1:] + self.genres[:i] for ex in self.val[h]]


def _mean_pose_segments(mean: np.ndarray, segs: list[Segment], long: Segment | None,
                        long_frames: int) -> tuple[list[Segment], Segment | None]:
    """The genre's mean pose held still, as long as each dance (and the long one)."""
    const = [Segment(quats=np.repeat(mean[None], len(s.quats), 0),
                     raw_root=np.repeat(mean[None, 0], len(s.quats), 0),
                     music_beats=s.music_beats, loudness=s.loudness) for s in segs]
    const_long = None
    if long_frames:
        q = np.repeat(mean[None], long_frames, 0)
        const_long = Segment(quats=q, raw_root=q[:, 0], music_beats=np.zeros(0),
                             loudness=long.loudness if long else None)
    return const, const_long


def _score_genre(g: str, paths: list[Path], refs, gen: _Dances, rep: _Dances | None,
                 real: _RealClips, long_frames: int, by_genre: dict[str, list[Path]],
                 heard: dict[Path, generate.Choice] | None) -> dict[str, Any]:
    """Every row of one genre, the genre effect, and the real clips' yardstick."""
    gi = real.genres.index(g)
    ref = refs.genres[gi]
    segs = gen.of(gi, paths)
    rows: dict[str, Any] = {"model": figures(segs, ref, refs, long=gen.long.get(gi))}
    if gen.synced:  # the same dances as generated, before the warp
        rows["no beat sync"] = figures(gen.of(gi, paths, plain=True), ref, refs,
                                       long=gen.plain_long.get(gi))
        rows["model"]["beat_sync"] = _sync_figures([gen.synced[(gi, p)] for p in paths])
    others = [p for h, v in by_genre.items() if h != g for p in v]
    rows["other songs"] = (dict(figures(gen.of(gi, others), ref, refs),
                                songs=[p.name for p in others])
                           if others else "no song of another genre")
    rows["heard"] = _heard_row(gen, paths, heard, ref, refs, real.genres)
    rows["replica"] = (figures(rep.of(gi, paths), ref, refs, long=rep.long.get(gi))
                       if rep is not None else "not given")
    const, const_long = _mean_pose_segments(mean_pose(ref.quats), segs, gen.long.get(gi),
                                            long_frames)
    rows["mean pose"] = figures(const, ref, refs, long=const_long)
    same = real.val.get(g) or []
    rows["real clip"] = (dict(figures([real.segment(same[0], refs)], ref, refs),
                              clip=same[0].clip) if same else "no validation clip")
    others = real.of_other_genres(g)
    rows["other genre"] = (dict(figures([real.segment(others[0], refs)], ref, refs),
                                clip=others[0].clip, genre=others[0].genre)
                           if others else "no validation clip of another genre")
    for key, plain in (("model", False), ("no beat sync", True)):
        if isinstance(rows.get(key), dict):
            rows[key]["beat_align_gain"] = _beat_gain(gen.plain if plain else gen.segments,
                                                      gi, paths, by_genre, real.songs_info,
                                                      refs)
    extra = [(ex.clip, files.take_of(Path(ex.clip)), ex.quats) for ex in same]
    return {"songs": [p.name for p in paths], "rows": rows,
            "genre_effect_deg": _genre_effect(gen, gi, paths, len(real.genres)),
            "real clips": yardstick(ref, extra, refs)}


def _sync_figures(synced: Sequence[beat_sync_lib.BeatSync]) -> dict[str, Any]:
    """What the beat sync did to a genre's dances, all songs together."""
    return {"music_beats": sum(s.music_beats for s in synced),
            "dance_beats": sum(s.dance_beats for s in synced),
            "matched": sum(s.matched for s in synced),
            "matched_half": sum(s.matched_half for s in synced),
            "max_speedup": max(s.max_speedup for s in synced),
            "min_speedup": min(s.min_speedup for s in synced)}


def _beat_gain(segments: dict[tuple[int, Path], Segment], gi: int, paths: list[Path],
               by_genre: dict[str, list[Path]], songs_info: Songs, refs) -> float | None:
    """``beat_align_gain`` of a genre's dances to its songs: their Beat Align score
    against their own songs' beats less the mean of the same dances against every other
    song's beats (a dance that follows its music scores more on its own; chance scores the
    same on any)."""
    others = [p for v in by_genre.values() for p in v]
    gains = []
    for p in paths:
        seg = segments[(gi, p)]
        dance_beats = beats_lib.motion_beats(refs.pinned(seg.quats), refs.fps)
        own = beats_lib.beat_align_score(seg.music_beats, dance_beats, fps=refs.fps)
        other = [beats_lib.beat_align_score(songs_info.beats(q)[0], dance_beats, fps=refs.fps)
                 for q in others if q != p]
        if other and np.isfinite(own):
            gains.append(own - float(np.nanmean(other)))
    return float(np.mean(gains)) if gains else None


def _heard_row(gen: _Dances, paths: list[Path], heard, ref, refs, genres) -> Any:
    """The dances with no genre asked (the recognizer chooses, as sample.py does), scored
    against the songs' own genre."""
    if heard is None:
        return "no music-genre recognizer in this model"
    row = figures([gen.segments[(heard[p].genre, p)] for p in paths], ref, refs)
    row["heard"] = {p.name: {"genre": (genres[heard[p].genre]
                                       if heard[p].genre < len(genres) else "unknown"),
                             "how": heard[p].how,
                             "probability": heard[p].heard.probability} for p in paths}
    return row


def _genre_effect(gen: _Dances, gi: int, paths: list[Path], num_genres: int) -> float | None:
    """Mean angle (degrees) per joint and frame between this genre's dance to each of its
    songs and every other genre's dance to the same song: how much ``--genre`` changes.
    On the dances as generated: the beat sync re-times each on its own, and frames of two
    timings would differ by more than the genre input does."""
    angles = []
    for p in paths:
        mine = gen.plain[(gi, p)].quats.astype(np.float64)
        for h in range(num_genres):
            if h != gi and (h, p) in gen.plain:
                other = gen.plain[(h, p)].quats.astype(np.float64)
                dot = np.clip(np.abs(np.sum(mine * other, axis=-1)), 0.0, 1.0)
                angles.append(np.degrees(2.0 * np.arccos(dot)).mean())
    return float(np.mean(angles)) if angles else None
