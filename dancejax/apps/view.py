"""Watch a dance in a browser: ``python -m dancejax view DANCE.bvh|.bvh.gz|.glb [--audio
SONG] --out dance.html [--overwrite]`` writes one self-contained page
(:func:`dancejax.formats.page.write_page`): three.js inlined, the song embedded, offline.
"""

from __future__ import annotations

import argparse
import sys

from dancejax.core import errors
from dancejax.formats import files
from dancejax.formats.page import audio_type, check_page_path, write_page

__all__ = ["add_arguments", "command", "main"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The flags of ``dancejax view`` and ``python -m dancejax view`` (run: :func:`command`)."""
    p.add_argument("dance", help="the dance: .bvh, .bvh.gz or .glb")
    p.add_argument("--audio", metavar="SONG", help="the song (ogg, mp3, wav, flac, m4a)")
    p.add_argument("--out", required=True, metavar="PAGE", help="the page to write (.html)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing page")
    p.add_argument("--debug", action="store_true", help="show tracebacks")


def command(args: argparse.Namespace) -> int:
    out = check_page_path(args.out)  # before any work
    if args.audio is not None:
        audio_type(args.audio)
    files.check_suffix(args.dance, files.READABLE, "input")
    motion = files.read_dance(args.dance)
    written = write_page(motion, out, audio_path=args.audio, overwrite=args.overwrite)
    print(f"wrote {written} ({written.stat().st_size / 1e6:.1f} MB)")
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m dancejax view",
                                description=__doc__.split("\n")[0])
    add_arguments(p)
    return errors.run(command, p.parse_args(argv))


if __name__ == "__main__":
    from dancejax.core import entry

    sys.exit(entry.program(main))
