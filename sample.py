"""Dance to music: python sample.py --audio song.mp3 --out dance.bvh [--checkpoint RUN].

Kept short on purpose: flags -> sample_lib.sample. See README.md, "Sampling".
"""

import argparse
import sys
from pathlib import Path

from dancejax import cli
from dancejax.sample_lib import DEFAULT_CUTOFF_HZ, DEFAULT_FILTER_ORDER

DEFAULT_CHECKPOINT = Path(__file__).resolve().parent / "models" / "default"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description="Generate a dance (BVH) for each song.")
    p.add_argument("--audio", nargs="+", required=True, metavar="PATH",
                   help="songs: wav, flac, ogg or mp3")
    out = p.add_mutually_exclusive_group()
    out.add_argument("--out", metavar="FILE",
                     help="the dance file (one song): .bvh, .bvh.gz or .glb (glTF)")
    out.add_argument("--out-dir", metavar="DIR",
                     help="folder for DIR/<song name>.bvh (default: the current folder)")
    p.add_argument("--checkpoint", default=str(DEFAULT_CHECKPOINT),
                   help="exported model, step folder, checkpoints folder or training workdir "
                        "(default: the bundled models/default)")
    p.add_argument("--genre", help="dance in this genre (default: the genre heard in each song)")
    p.add_argument("--in-place", action="store_true",
                   help="keep the dancer on the spot (the root does not travel)")
    p.add_argument("--rig", metavar="CHARACTER",
                   help="dance on this character: a .bvh (first frame = rest pose) or a "
                        "skinned .glb (with --out x.glb its mesh dances too)")
    p.add_argument("--map", metavar="FILE.json",
                   help='with --rig: bone map overrides, {"rig joint": "dance joint" or null}')
    p.add_argument("--show-map", action="store_true", help="with --rig: print the bone map")
    p.add_argument("--seed", type=int, default=0,
                   help="another dance for each seed, the same for the same seed (a sampling "
                        "model's draws; the seed pose varied slightly unless 0)")
    p.add_argument("--temperature", type=float, default=1.0,
                   help="a sampling model's noise: 1 as trained (default), 0 its most likely "
                        "dance, between: calmer")
    p.add_argument("--fps", type=int, choices=(30, 120), help="BVH frame rate (default 30)")
    p.add_argument("--filter-order", type=int, default=DEFAULT_FILTER_ORDER,
                   help="Butterworth low-pass order (default %(default)s)")
    p.add_argument("--cutoff", type=float, default=DEFAULT_CUTOFF_HZ,
                   help="low-pass cutoff in Hz, 0 = no filter (default %(default)s)")
    p.add_argument("--no-beat-sync", action="store_true",
                   help="keep the model's own timing (default: each dance re-timed, 0.8-1.25x, "
                        "so that its movements stop and turn on the song's beats)")
    p.add_argument("--overwrite", action="store_true", help="replace existing output files")
    p.add_argument("--plot", action="store_true",
                   help="also NAME.png: angular velocity, acceleration, jerk")
    p.add_argument("--video", action="store_true",
                   help="also NAME.mp4: the figure in 3D with the music (NAME.gif without ffmpeg)")
    p.add_argument("--view", action="store_true",
                   help="also NAME.html: the dance in 3D with the song, in any browser")
    p.add_argument("--precision", choices=("auto", "f32", "bf16"), default="auto",
                   help="matrix products in f32, or bf16 with f32 sums; auto (default): "
                        "bf16 where the hardware multiplies bf16 natively")
    p.add_argument("--debug", action="store_true",
                   help="show tracebacks, the precision chosen and the beat sync's figures")
    args = p.parse_args(argv)
    return cli.run(cli.sample_command, args)


if __name__ == "__main__":
    sys.exit(cli.program(main))
