"""Convert a dance between BVH and binary glTF:

    python -m dancejax convert IN.bvh OUT.glb [--overwrite]

``IN``: ``.bvh``, ``.bvh.gz`` or a ``.glb`` (read back with
:func:`dancejax.formats.gltf.read_motion`). ``OUT``: ``.glb``
(:func:`dancejax.formats.gltf.write_glb`), or ``.bvh`` / ``.bvh.gz`` (a plain copy,
(de)compressed as the name says; from a ``.glb``, the BVH again). An output name it does
not know is an error before any work.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from dancejax.core import errors
from dancejax.formats.files import READABLE, WRITABLE, check_suffix, read_dance, write_dance

__all__ = ["add_arguments", "command", "convert", "main"]


def convert(src: str | os.PathLike, dst: str | os.PathLike, *,
            overwrite: bool = False) -> Path:
    """Read ``src``, write ``dst`` (types from the names; checked before any reading)."""
    check_suffix(dst, WRITABLE, "output")
    check_suffix(src, READABLE, "input")
    if not overwrite and (Path(dst).exists() or Path(dst).is_symlink()):
        raise FileExistsError(17, "file exists; pass overwrite=True (--overwrite) to "
                                  "replace it", os.fspath(dst))
    return write_dance(read_dance(src), dst, overwrite=overwrite)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The flags of ``dancejax convert`` and ``python -m dancejax convert`` (run:
    :func:`command`)."""
    p.add_argument("src", metavar="IN", help="the dance: .bvh, .bvh.gz or .glb")
    p.add_argument("dst", metavar="OUT", help="the file to write: .glb, .bvh or .bvh.gz")
    p.add_argument("--overwrite", action="store_true", help="replace an existing OUT")
    p.add_argument("--debug", action="store_true", help="show tracebacks")


def command(args: argparse.Namespace) -> int:
    print(f"wrote {convert(args.src, args.dst, overwrite=args.overwrite)}")
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m dancejax convert",
                                description=__doc__.split("\n")[0])
    add_arguments(p)
    return errors.run(command, p.parse_args(argv))


if __name__ == "__main__":
    from dancejax.core import entry

    sys.exit(entry.program(main))
