"""The beat sync's settings on the training songs: a model's dance to every training song
of the corpus (in the song's genre), re-timed by ``post.beat_sync`` with each setting, and
per setting the mean Beat Align gain (a dance's BA against its own song's beats less its
mean BA against every other song's), and the speed, jerk and Laban Time ratios of the
re-timed dance over the dance as generated (mean, and the lowest song's).

    python bench/beat_sync.py [--checkpoint models/default] [--data data] [--quick]

Measured as the evaluation measures it: the filtered BVH that ``sample.py`` writes, joint
positions with the root pinned. The validation songs are left out (the evaluation's
figures are theirs, so the settings are not chosen on them). ``--quick``: the default
setting only.
"""

from __future__ import annotations

import argparse
import functools

import numpy as np

from dancejax.core import io
from dancejax.motion import beats as beats_lib, skeleton as skeleton_lib
from dancejax.audio import decode, rhythm
from dancejax.nn import checkpoint
from dancejax.corpus import clips, dataset as dataset_lib
from dancejax.dancing import generate, beat_sync, post
from dancejax.evaluate import metrics

# (distortion weight, max shift in seconds, half-beat reward); the first is the default.
SETTINGS = [(beat_sync.DISTORTION_WEIGHT, beat_sync.DEFAULT_MAX_SHIFT_S,
             beat_sync.HALF_BEAT_REWARD),
            (3.0, 0.5, 0.25), (30.0, 0.5, 0.25), (10.0, 0.25, 0.25), (10.0, 0.35, 0.25),
            (10.0, 0.5, 0.0), (10.0, 0.5, 0.5)]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", default="models/default")
    p.add_argument("--data", default="data")
    p.add_argument("--quick", action="store_true", help="the default setting only")
    args = p.parse_args()

    loaded = checkpoint.Bundle.load(args.checkpoint)
    cache = io.default_cache_dir()
    dataset = dataset_lib.load_dataset(args.data, loaded.config, cache_dir=cache, progress=False)
    songs = [(loaded.genres.index(g), s) for g in dataset.genres for s in dataset.train_songs[g]]
    feats = [clips.song_features(s, loaded.fps, cache, loaded.config.audio_features)
             for _, s in songs]
    dances = generate.generate_dances(loaded, feats, genre_ids=[g for g, _ in songs])
    beats = [rhythm.beat_times(decode.load(s)) for _, s in songs]
    fps, skel = float(loaded.fps), loaded.skeleton
    ends = metrics.end_effectors(skel.names)

    def measured(poses):
        q = skeleton_lib.motion_to_pose(post.to_motion(loaded, poses))[1]
        pos = skeleton_lib.positions(skel, np.zeros((len(q), 3), np.float32), q)
        efforts = metrics.laban_efforts(pos, fps, ends)
        return {"beats": beats_lib.motion_beats(pos, fps),
                "speed": beats_lib.joint_speed(pos, fps).mean(),
                "jerk": metrics.jerk(pos, fps).mean(), "time": efforts["time"]}

    def gains(measures):
        out = []
        for i, m in enumerate(measures):
            own = beats_lib.beat_align_score(beats[i], m["beats"], fps=fps)
            other = [beats_lib.beat_align_score(b, m["beats"], fps=fps)
                     for j, b in enumerate(beats) if j != i]
            out.append(own - float(np.mean(other)))
        return np.asarray(out)

    plain = [measured(d.poses) for d in dances]
    print(f"{len(songs)} training songs; as generated: mean BA gain {gains(plain).mean():+.3f}")
    base = beat_sync.match_beats
    for dist, shift, half in SETTINGS[:1] if args.quick else SETTINGS:
        beat_sync.match_beats = functools.partial(base, distortion=dist, half_reward=half)
        try:
            synced = [beat_sync.beat_sync(skel, generate.Dance(d.poses, d.root), b, fps,
                                     max_shift_s=shift) for d, b in zip(dances, beats)]
        finally:
            beat_sync.match_beats = base
        warped = [measured(d.poses) for d, _ in synced]
        ratio = {k: np.asarray([w[k] / p[k] for w, p in zip(warped, plain)])
                 for k in ("speed", "jerk", "time")}
        matched = sum(s.matched for _, s in synced) / sum(s.music_beats for _, s in synced)
        print(f"distortion {dist:g}, max shift {shift:g} s, half beat {half:g}: mean BA gain "
              f"{gains(warped).mean():+.3f}, beats matched {matched:.0%}; "
              + ", ".join(f"{k} x{v.mean():.3f} (lowest {v.min():.3f})"
                          for k, v in ratio.items()), flush=True)


if __name__ == "__main__":
    main()
