"""What do a model's draws do? For each validation song (never trained on):

* per temperature (``--temperatures``), the raw model output's per-frame change (mean
  angle per joint between consecutive frames; real clips 0.8-1.7 degrees at 30 fps), over
  the whole stretch and its last 5 s, and the genre effect with the seed pose held (genre 0
  against genre 1 from the same starting pose: what the genre input alone changes);
* at ``--temperature``, the mean angle per joint between the dances of ``--seeds`` as
  sample.py writes them (low-pass filtered), and each one's mean joint speed.

    python bench/sampling_probe.py --checkpoint runs/mdn --data data [--seconds 30]

A model that does not sample differs between seeds only by its starting pose (seed 0
against a turned one), which fades; the sampled-dancer issue asks for at least 10 degrees.
"""

from __future__ import annotations

import argparse

import numpy as np

from dancejax import evaluate
from dancejax.core import io
from dancejax.motion import beats, quat
from dancejax.nn import checkpoint
from dancejax.corpus import clips, dataset as dataset_lib
from dancejax.dancing import generate


def _deg(a, b) -> np.ndarray:
    return np.degrees(np.asarray(quat.geodesic_angle(a, b)))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", help="default: the bundled model")
    p.add_argument("--data", default="data")
    p.add_argument("--seconds", type=float, default=30.0)
    p.add_argument("--seeds", type=int, nargs=2, default=(0, 1))
    p.add_argument("--temperature", type=float, default=1.0)
    p.add_argument("--temperatures", type=float, nargs="*", default=(0.0, 0.5, 1.0))
    args = p.parse_args()

    loaded = checkpoint.Bundle.load(args.checkpoint)
    fps = loaded.config.fps
    dataset = dataset_lib.load_dataset(args.data, loaded.config, progress=False)
    refs = evaluate.build_references(dataset, fps)
    frames = int(args.seconds * fps)
    tail = int(5 * fps)
    print(f"{loaded.path} (head {loaded.config.head}), first {args.seconds:g} s")
    for genre in dataset.genres:
        for path in dataset.val_songs[genre]:
            feats = clips.song_features(path, fps, io.default_cache_dir(),
                                       loaded.config.audio_features)[:frames]
            gid = generate.genre_id(loaded, genre)
            print(f"  {genre} song {path.name}")
            for t in args.temperatures:
                a, b = generate.generate_poses(loaded, [feats, feats], genre_ids=[0, 1],
                                                 seed_genre_ids=[gid, gid], temperature=t)
                step = _deg(a[1:], a[:-1]).mean(axis=1)
                print(f"    temperature {t:g}: per-frame change {step.mean():.2f} deg (last "
                      f"5 s {step[-tail:].mean():.2f}), genre effect {_deg(a, b).mean():.2f} deg")
            dances = [evaluate.measured_dance(loaded, generate.generate_poses(
                loaded, [feats], genre_ids=[gid], seed=s, temperature=args.temperature)[0],
                raw=False) for s in args.seeds]
            speeds = [float(beats.joint_speed(refs.pinned(q), fps).mean()) for q in dances]
            print(f"    seeds {args.seeds[0]} and {args.seeds[1]} at temperature "
                  f"{args.temperature:g}: {_deg(*dances).mean():.1f} deg apart, speed "
                  f"{speeds[0]:.1f} / {speeds[1]:.1f}")


if __name__ == "__main__":
    main()
