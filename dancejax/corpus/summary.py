"""``dancejax data``: a corpus's summary, and its music features prepared."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from dancejax.core import errors, io
from dancejax.core.config import Config
from dancejax.motion import bvh
from dancejax.audio import decode
from dancejax.corpus.clips import has_reference_frame
from dancejax.corpus.dataset import load_dataset, split
from dancejax.corpus.files import DataError, clip_name, discover, take_of



def summary(root: str | os.PathLike, config: Config | None = None) -> list[dict]:
    """Per genre: clips, frames and minutes of motion (at the files' own rate, reference
    frames excluded) and songs and minutes of music. Reads every file fully, so a bad file
    is reported here too."""
    config = config or Config()
    corpus = discover(root)
    parts = split(corpus, config)
    rows = []
    for genre in corpus.genres:
        frames, seconds = 0, 0.0
        for c in corpus.motion[genre]:
            m = bvh.read(c)
            n = m.num_frames - (1 if has_reference_frame(m) else 0)
            frames += n
            seconds += n * m.frame_time
        music_s = 0.0
        for s in corpus.music[genre]:
            song_s = decode.duration(s)
            if song_s * config.fps < 1:
                raise DataError(f"{s}: audio is too short ({1000 * song_s:.1f} ms is less than "
                                f"one motion frame at {config.fps:g} fps)")
            music_s += song_s
        rows.append(dict(genre=genre, clips=len(corpus.motion[genre]), takes=len(
            {take_of(p) for p in corpus.motion[genre]}), motion_frames=frames,
            motion_fps=round(1.0 / m.frame_time, 3), motion_minutes=seconds / 60.0,
            model_frames=int(seconds * config.fps), songs=len(corpus.music[genre]),
            music_minutes=music_s / 60.0,
            val_clips=[clip_name(p) for p in parts[genre]["val_clips"]],
            val_songs=[p.name for p in parts[genre]["val_songs"]]))
    return rows


def format_summary(rows: list[dict]) -> str:
    head = (f"{'genre':<10} {'clips':>5} {'takes':>5} {'frames':>8} {'fps':>6} {'motion min':>10}"
            f" {'songs':>5} {'music min':>9}")
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(f"{r['genre']:<10} {r['clips']:>5} {r['takes']:>5} {r['motion_frames']:>8}"
                     f" {r['motion_fps']:>6g} {r['motion_minutes']:>10.2f} {r['songs']:>5}"
                     f" {r['music_minutes']:>9.2f}")
    tot = lambda k: sum(r[k] for r in rows)  # noqa: E731
    lines.append("-" * len(head))
    lines.append(f"{'total':<10} {tot('clips'):>5} {tot('takes'):>5} {tot('motion_frames'):>8}"
                 f" {'':>6} {tot('motion_minutes'):>10.2f} {tot('songs'):>5}"
                 f" {tot('music_minutes'):>9.2f}")
    for r in rows:
        lines.append(f"validation {r['genre']}: clips {', '.join(r['val_clips']) or '-'}; "
                     f"songs {', '.join(r['val_songs']) or '-'}")
    return "\n".join(lines)


def command(args: argparse.Namespace) -> int:
    """``dancejax data`` with its parsed flags (:func:`add_arguments`)."""
    if not (args.summary or args.prepare or args.json):
        args.summary = True
    if args.summary or args.json:
        rows = summary(args.data)
        print(json.dumps(rows, indent=2) if args.json else format_summary(rows))
    if args.prepare:
        import warnings

        cache = Path(args.cache) if args.cache else io.default_cache_dir()
        # Here the cache is what was asked for: a cache that cannot be written is an error.
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("error", io.CacheWarning)
                ds = load_dataset(args.data, Config(), cache_dir=cache)
        except io.CacheWarning as w:
            raise DataError(f"{w.folder}: cannot write the {w.what}: {w.cause}") from None
        print(f"prepared {len(ds.train)} training and {len(ds.val)} validation "
              f"clips; features cached in {cache}")
    return 0


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The flags of ``dancejax data`` and ``python -m dancejax.corpus.summary`` (run:
    :func:`command`)."""
    p.add_argument("--data", default="data", help="corpus folder (default: data)")
    p.add_argument("--summary", action="store_true",
                   help="print clips, frames and minutes of motion and music per genre")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--prepare", action="store_true",
                   help="compute and cache the music features of every song")
    p.add_argument("--cache", default=None, help="feature cache folder")
    p.add_argument("--debug", action="store_true", help="show tracebacks")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m dancejax data",
                                description="Inspect or prepare a dance corpus.")
    add_arguments(p)
    # Like every entry point: bad input is one line and exit code 2 (dancejax.core.errors.run).
    return errors.run(command, p.parse_args(argv))


if __name__ == "__main__":
    from dancejax.core import entry

    sys.exit(entry.program(main))
