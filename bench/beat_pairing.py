"""How well beat-aware pairing puts music beats on the motion's beats: the share of the
training windows' kinematic beats (local minima of joint speed, ``dancejax.motion.beats``) that
meet a beat of the music they are paired with, within one frame, for each clip's fixed
song (the thesis's pairing) and for ``beat_pairing`` (``beats.align``: a song of the
clip's genre played from the offset and at the rate, within +-10%, that line the beats up).

    python bench/beat_pairing.py [--data data] [--stride 60]

One window of ``seq_len`` frames every ``--stride`` frames of every training clip.
"""

from __future__ import annotations

import argparse

import numpy as np

from dancejax.core import io
from dancejax.motion import beats
from dancejax.corpus import dataset as dataset_lib
from dancejax.core.config import get_config


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", default="data")
    p.add_argument("--stride", type=int, default=60, help="frames between windows")
    args = p.parse_args()

    config = get_config("default", beat_pairing=True)
    dataset = dataset_lib.load_dataset(args.data, config, cache_dir=io.default_cache_dir(),
                                progress=False)
    songs = {dataset.genres.index(g): s for g, s in dataset.songs.items()}
    rng = np.random.default_rng(0)
    seq = config.seq_len + 1
    met: dict[str, list[bool]] = {"fixed": [], "paired": []}
    for ex in dataset.train:
        own = songs[ex.genre_id]
        fixed_song = next(s for s in own if s.name == ex.song)
        n_fixed = len(fixed_song.features)
        fixed = np.concatenate([fixed_song.beats + k * n_fixed for k in (-1, 0, 1)])
        for start in range(0, ex.num_frames - seq, args.stride):
            mine = ex.beats[(ex.beats >= start) & (ex.beats < start + seq)] - start
            pick = rng.random(3)
            song = own[min(int(pick[0] * len(own)), len(own) - 1)]
            n = len(song.features)
            offset, rate = beats.align(mine, song.beats, seq, n, pick[1:])
            heard = (np.concatenate([song.beats - n, song.beats, song.beats + n])
                     - offset) / rate
            for key, where in (("paired", heard), ("fixed", fixed - (ex.offset + start))):
                met[key] += [bool(np.abs(where - x).min() <= 1.0) for x in mine]
    for key, hits in met.items():
        print(f"{key:7s} pairing: {np.mean(hits):.3f} of {len(hits)} kinematic beats meet "
              f"a music beat within one frame")


if __name__ == "__main__":
    main()
