"""``dancejax retarget``: a dance made earlier onto another humanoid rig
(:func:`dancejax.formats.files.retarget_file`, the retargeting itself
:mod:`dancejax.motion.retarget`)."""

from __future__ import annotations

from dancejax.formats.files import retarget_file

__all__ = ["add_arguments", "command", "main"]


def add_arguments(p) -> None:
    """The flags (an ``argparse.ArgumentParser`` ``p``) of ``dancejax retarget`` and
    ``python -m dancejax.apps.retarget`` (run: :func:`command`)."""
    p.add_argument("dance", metavar="DANCE", help="the dance: .bvh, .bvh.gz or .glb")
    p.add_argument("--rig", required=True, metavar="CHARACTER",
                   help="the character: a .bvh (first frame = rest pose) or a skinned .glb")
    p.add_argument("--out", required=True, metavar="OUT", help=".bvh, .bvh.gz or .glb")
    p.add_argument("--map", metavar="FILE.json", default=None,
                   help='bone map overrides: {"rig joint": "dance joint" or null}')
    p.add_argument("--show-map", action="store_true",
                   help="print the bone map used and its warnings (chains of the rig shorter "
                        "than the dance's, names the shape disagrees with)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing OUT")
    p.add_argument("--debug", action="store_true", help="show tracebacks")


def command(args) -> int:
    """``dancejax retarget`` with its parsed flags."""
    path, _ = retarget_file(args.dance, args.rig, args.out, map_path=args.map,
                            overwrite=args.overwrite, show=print if args.show_map else None)
    print(f"wrote {path}")
    return 0


def main(argv: list[str] | None = None) -> int:
    import argparse

    from dancejax.core import errors

    p = argparse.ArgumentParser(prog="python -m dancejax retarget",
                                description="Put a dance on another character's rig.")
    add_arguments(p)
    return errors.run(command, p.parse_args(argv))


if __name__ == "__main__":
    import sys

    from dancejax.core import entry

    sys.exit(entry.program(main))
