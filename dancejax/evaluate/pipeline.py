"""The whole evaluation: generate the dances, build the references, score every row
(see :mod:`dancejax.evaluate`)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from dancejax import audio, checkpoint, data, sample_lib, skeleton
from dancejax.evaluate.references import EvaluateError, build_references
from dancejax.evaluate.scores import (NOVELTY_FRAC, Segment, Songs, figures, loudness,
                                      mean_pose, yardstick)

DEFAULT_CHECKPOINT = Path(__file__).resolve().parents[2] / "models" / "default"
LONG_FRAMES = 13000  # the thesis's long-sequence test: about 7 minutes at 30 fps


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


def measured_dance(loaded, quats: np.ndarray, raw: bool) -> np.ndarray:
    """The dance as measured: what sample.py writes (filtered BVH) unless ``raw``."""
    if raw:
        return quats
    _, q = skeleton.motion_to_pose(sample_lib.to_motion(loaded, quats))
    return q


def _generate(loaded, songs: dict[str, list[Path]], genres: Sequence[str], long_frames: int,
              raw: bool, cache: Path | None, songs_info: Songs
              ) -> tuple[dict[str, list[Segment]], dict[str, Segment | None]]:
    """Per genre: a segment per song and one long generation (the first song looped)."""
    fps = loaded.config.fps
    feats, ids, keys = [], [], []
    for g, paths in songs.items():
        song_feats = [data.song_features(p, fps, cache) for p in paths]
        feats += song_feats
        ids += [genres.index(g)] * len(paths)
        keys += [(g, p, False) for p in paths]
        if paths and long_frames > 0:  # the first song, looped to long_frames
            first = song_feats[0]
            feats.append(first[np.arange(long_frames) % len(first)])
            ids.append(genres.index(g))
            keys.append((g, paths[0], True))
    out = sample_lib.generate_poses(loaded, feats, genre_ids=ids)
    segs: dict[str, list[Segment]] = {g: [] for g in songs}
    longs: dict[str, Segment | None] = {g: None for g in songs}
    louds = [loudness(f) for f in feats]
    del feats
    for (g, p, is_long), q, loud in zip(keys, out, louds):
        seg = Segment(quats=measured_dance(loaded, q, raw), raw_root=q[:, 0],
                      music_beats=np.zeros(0) if is_long else songs_info.beats(p)[0],
                      loudness=loud)
        if is_long:
            longs[g] = seg
        else:
            segs[g].append(seg)
    return segs, longs


def _check_match(loaded, dataset: data.Dataset, where: str) -> None:
    if tuple(loaded.genres) != tuple(dataset.genres):
        raise EvaluateError(f"{where}: the model's genres ({', '.join(loaded.genres)}) are not "
                            f"the corpus's ({', '.join(dataset.genres)})")
    if loaded.skeleton.names != dataset.skeleton.names:
        raise EvaluateError(f"{where}: the model's skeleton is not the corpus's")


def evaluate(checkpoint_path: str | os.PathLike, data_root: str | os.PathLike = "data", *,
             songs: Sequence[str | os.PathLike] | None = None, song_genre: str | None = None,
             baseline_checkpoint: str | os.PathLike | None = None,
             long_frames: int = LONG_FRAMES, raw: bool = False,
             cache_dir: str | os.PathLike | None = None, progress: bool = False,
             log: Callable[[str], None] = lambda s: None) -> dict[str, Any]:
    """Run the whole evaluation; returns the results (the JSON that is written).

    ``results["genres"][genre]["rows"]`` maps each dance (``model``, ``replica``,
    ``mean pose``, ``real clip``, ``other genre``) to :func:`figures`;
    ``results["genres"][genre]["real clips"]`` is :func:`yardstick`.
    """
    if long_frames < 0:
        raise EvaluateError(f"--long-frames must not be negative, got {long_frames}")
    cache = Path(cache_dir) if cache_dir else data.default_cache_dir()
    loaded = checkpoint.Bundle.load(checkpoint_path)
    replica = checkpoint.Bundle.load(baseline_checkpoint) if baseline_checkpoint else None
    given = [Path(s) for s in songs or []]
    for p in given:
        audio.duration(p)  # every song opens, before the long work
    log(f"loading the corpus {data_root} (split of seed {loaded.config.seed})")
    dataset = data.load_dataset(data_root, loaded.config, cache_dir=cache, progress=progress)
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
    gen = _generate(loaded, by_genre, dataset.genres, long_frames, raw, cache, songs_info)
    rep = None
    if replica is not None:
        log("generating with the replica")
        rep = _generate(replica, by_genre, dataset.genres, long_frames, raw, cache, songs_info)
    results = _header(loaded, refs, checkpoint_path, data_root, baseline_checkpoint,
                      long_frames, raw, notes)
    real = _RealClips(dataset, songs_info)
    for g, paths in by_genre.items():
        log(f"scoring {g}")
        results["genres"][g] = _score_genre(g, paths, refs, gen, rep, real, long_frames)
    return results


def _check_models(loaded: checkpoint.Bundle, replica: checkpoint.Bundle | None,
                  dataset: data.Dataset, data_root) -> list[str]:
    """Errors where a model does not fit the corpus; notes where the figures may mislead."""
    _check_match(loaded, dataset, str(loaded.path))
    notes = []
    digest = loaded.info.get("data_digest")
    if digest and digest != data.data_digest(data_root):
        notes.append(f"{data_root} is not the corpus this model was trained on (data digest "
                     f"differs): its validation split may not be held out")
    if replica is not None:
        _check_match(replica, dataset, str(replica.path))
        config = loaded.config
        if replica.config.seed != config.seed or (
                replica.config.val_songs_per_genre, replica.config.val_clips_per_genre) != (
                config.val_songs_per_genre, config.val_clips_per_genre):
            notes.append("the replica was trained with another split: the validation songs "
                         "may have been among its training songs")
    return notes


def _songs_by_genre(given: list[Path], song_genre: str | None, dataset: data.Dataset,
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

    def __init__(self, dataset: data.Dataset, songs_info: Songs):
        self.genres = list(dataset.genres)
        self.songs_info = songs_info
        self.song_paths = {s.name: s for v in list(dataset.val_songs.values())
                           + list(dataset.train_songs.values()) for s in v}
        self.val = {g: [ex for ex in dataset.val if ex.genre == g] for g in self.genres}

    def segment(self, ex: data.Example) -> Segment:
        beats = self.songs_info.looped_beats(self.song_paths[ex.song], ex.offset,
                                             ex.num_frames)
        return Segment(quats=ex.quats, raw_root=ex.quats[:, 0], music_beats=beats)

    def of_other_genres(self, g: str) -> list[data.Example]:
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


def _score_genre(g: str, paths: list[Path], refs, gen, rep, real: _RealClips,
                 long_frames: int) -> dict[str, Any]:
    """Every row of one genre, and the real clips' yardstick."""
    ref = refs.genres[real.genres.index(g)]
    (segs, longs) = gen
    rows: dict[str, Any] = {"model": figures(segs[g], ref, refs, long=longs[g])}
    rows["replica"] = (figures(rep[0][g], ref, refs, long=rep[1][g]) if rep is not None
                       else "not given")
    const, const_long = _mean_pose_segments(mean_pose(ref.quats), segs[g], longs[g],
                                            long_frames)
    rows["mean pose"] = figures(const, ref, refs, long=const_long)
    same = real.val.get(g) or []
    rows["real clip"] = (dict(figures([real.segment(same[0])], ref, refs), clip=same[0].clip)
                         if same else "no validation clip")
    others = real.of_other_genres(g)
    rows["other genre"] = (dict(figures([real.segment(others[0])], ref, refs),
                                clip=others[0].clip, genre=others[0].genre)
                           if others else "no validation clip of another genre")
    extra = [(ex.clip, data.take_of(Path(ex.clip)), ex.quats) for ex in same]
    return {"songs": [p.name for p in paths], "rows": rows,
            "real clips": yardstick(ref, extra, refs)}
