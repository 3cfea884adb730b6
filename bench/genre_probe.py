"""Does the genre input choose the dance? Prints, for each song and each genre asked for,
the share of the dance's 4-s windows that the evaluation's motion classifier assigns to
each genre, per 20 s of dance, and the mean joint speed.

    python bench/genre_probe.py --data data [--seconds 60]

Songs: each genre's validation song (never trained on) and one training song per genre.
A model whose genre input is ignored prints the same shares for both genres asked for.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from dancejax import evaluate
from dancejax.core import io, classify
from dancejax.motion import beats
from dancejax.nn import checkpoint
from dancejax.corpus import clips, dataset as dataset_lib
from dancejax.dancing import generate


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", help="default: the bundled model")
    p.add_argument("--data", default="data")
    p.add_argument("--seconds", type=float, default=60.0)
    args = p.parse_args()

    loaded = checkpoint.Bundle.load(args.checkpoint)
    fps = loaded.config.fps
    dataset = dataset_lib.load_dataset(args.data, loaded.config, progress=False)
    refs = evaluate.build_references(dataset, fps)
    songs = {}
    for genre in dataset.genres:
        songs[f"{genre} val"] = dataset.val_songs[genre][0]
        train_song = next(ex.song for ex in dataset.train if ex.genre == genre)
        songs[f"{genre} train"] = Path(args.data) / genre / "music" / train_song
    frames = int(args.seconds * fps)
    per = int(round(20.0 * fps / (evaluate.references.WINDOW_STRIDE_S * fps)))  # windows per 20 s
    print(f"{loaded.path}: genre input {'yes' if loaded.has_genre_embedding else 'no'}; "
          f"share of windows classified as the asked genre, per 20 s")
    for label, path in songs.items():
        feats = clips.song_features(path, fps, io.default_cache_dir(),
                                   loaded.config.audio_features)[:frames]
        asked = list(dataset.genres)
        ids = [generate.genre_id(loaded, g) for g in asked]
        dances = generate.generate_poses(loaded, [feats] * len(ids), genre_ids=ids)
        for genre, gid, quats in zip(asked, ids, dances):
            pos = refs.pinned(evaluate.measured_dance(loaded, quats, raw=False))
            pred = classify.predict(refs.classifier, refs.classifier_inputs(pos))
            shares = " ".join(f"{np.mean(pred[i:i + per] == gid):.2f}"
                              for i in range(0, len(pred), per))
            speed = float(beats.joint_speed(pos, fps).mean())
            print(f"  {label:14s} ({path.name[:32]:32s}) asked {genre:8s} {shares}   "
                  f"speed {speed:.1f}")


if __name__ == "__main__":
    main()
