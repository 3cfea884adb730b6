"""``python -m dancejax evaluate``: flags -> :func:`dancejax.evaluate.evaluate` -> the
table on stdout and the JSON file. Bad input is one line and exit code 2."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Sequence

from dancejax.core import errors, io
from dancejax.dancing.post import DEFAULT_CUTOFF_HZ, DEFAULT_FILTER_ORDER
from dancejax.evaluate.pipeline import LONG_FRAMES, evaluate
from dancejax.evaluate.references import EvaluateError
from dancejax.evaluate.report import format_table, json_ready



def _out_path(args: argparse.Namespace, default: str) -> Path:
    """``--out`` (else ``default``), checked before any work: not a folder, and an existing
    file only with ``--overwrite``."""
    out = Path(args.out or default)
    if out.is_dir():
        raise EvaluateError(f"--out {out}: is a folder, not a file")
    if out.exists() and not args.overwrite:
        raise EvaluateError(f"--out {out}: exists; pass --overwrite to replace it")
    return out


def _log(args: argparse.Namespace):
    return (lambda s: None) if args.quiet else (lambda s: print(s, file=sys.stderr))


def evaluate_command(args: argparse.Namespace) -> int:
    if args.plot_clip:
        return plot_clip_command(args)
    out = _out_path(args, "results.json")
    if args.song_genre and not args.songs:
        raise EvaluateError("--song-genre needs --songs")
    log = _log(args)
    results = evaluate(args.checkpoint, args.data, songs=args.songs, song_genre=args.song_genre,
                       baseline_checkpoint=args.baseline_checkpoint,
                       long_frames=args.long_frames, raw=args.raw, cache_dir=args.cache,
                       progress=not args.quiet, precision=args.precision,
                       filter_order=args.filter_order, cutoff=args.cutoff, seed=args.seed,
                       temperature=args.temperature, beat_sync=not args.no_beat_sync,
                       log=log)
    print(format_table(results))
    for n in results["notes"]:
        print(f"note: {n}")
    out.parent.mkdir(parents=True, exist_ok=True)
    io.write_text(out, json.dumps(json_ready(results), indent=1, allow_nan=False) + "\n",
                  overwrite=args.overwrite)
    print(f"wrote {out}")
    return 0


def plot_clip_command(args: argparse.Namespace) -> int:
    from dancejax.evaluate.clip import plot_clip

    out = _out_path(args, f"{args.plot_clip.removesuffix('.gz').removesuffix('.bvh')}"
                          f"-prediction.png")
    if out.suffix.lower() != ".png":
        raise EvaluateError(f"--out {out}: --plot-clip writes a PNG (name it .png)")
    out.parent.mkdir(parents=True, exist_ok=True)
    plot_clip(args.checkpoint, args.data, args.plot_clip, out, raw=args.raw,
              cache_dir=args.cache, precision=args.precision, overwrite=args.overwrite,
              filter_order=args.filter_order, cutoff=args.cutoff, log=_log(args))
    print(f"wrote {out}")
    return 0


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The flags of ``dancejax evaluate`` and ``python -m dancejax evaluate`` (run:
    :func:`evaluate_command`)."""
    p.add_argument("--checkpoint",
                   help="exported model, step folder, checkpoints folder or training workdir "
                        "(default: the bundled model)")
    p.add_argument("--data", default="data", help="the corpus the model was trained on")
    p.add_argument("--songs", nargs="+", metavar="PATH",
                   help="evaluate on these songs instead of the validation songs; genre from "
                        "the folder (<genre>/music/x.ogg) or --song-genre")
    p.add_argument("--song-genre", help="the genre of every --songs song")
    p.add_argument("--baseline-checkpoint", metavar="CKPT",
                   help="the thesis replica (plain MSE) for the baseline row")
    p.add_argument("--out", help="JSON file (default results.json); with --plot-clip the PNG "
                                 "(default CLIP-prediction.png)")
    p.add_argument("--plot-clip", metavar="CLIP",
                   help="instead of scoring: plot this clip's prediction against the real "
                        "clip (angular velocity, acceleration, jerk of the left forearm and "
                        "the abdomen, every 5th frame)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    p.add_argument("--long-frames", type=int, default=LONG_FRAMES,
                   help="length of the frozen test's generation (default %(default)s; 0: off)")
    p.add_argument("--raw", action="store_true",
                   help="measure the raw model output, not the filtered BVH")
    p.add_argument("--filter-order", type=int, default=DEFAULT_FILTER_ORDER,
                   help="Butterworth order of the measured BVH, as sample.py's (default "
                        "%(default)s; 0: unfiltered)")
    p.add_argument("--cutoff", type=float, default=DEFAULT_CUTOFF_HZ,
                   help="low-pass cutoff in Hz, as sample.py's (default %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="as sample.py's (default 0)")
    p.add_argument("--temperature", type=float, default=1.0,
                   help="a sampling model's noise, as sample.py's (default 1)")
    p.add_argument("--no-beat-sync", action="store_true",
                   help="measure the dances as generated, not re-timed onto their songs' "
                        "beats as sample.py writes them (and no 'no beat sync' row)")
    p.add_argument("--cache", help="feature cache folder (default ~/.cache/dancejax)")
    p.add_argument("--precision", choices=("f32", "auto", "bf16"), default="f32",
                   help="matrix products of the dances (default f32: figures that compare "
                        "across machines; auto: what sample.py uses here)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument("--debug", action="store_true", help="show tracebacks")


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m dancejax evaluate",
        description="Score a model's dances on the validation songs against real motion.")
    add_arguments(p)
    return errors.run(evaluate_command, p.parse_args(argv))


if __name__ == "__main__":
    from dancejax.core import entry

    sys.exit(entry.program(main))
