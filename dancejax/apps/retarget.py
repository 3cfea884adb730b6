"""python -m dancejax retarget: a dance made earlier onto another humanoid rig."""

from __future__ import annotations

import os
from pathlib import Path

from dancejax.motion import skeleton
from dancejax.motion.retarget import plan, retarget
from dancejax.formats import files
from dancejax.formats.files import load_rig, write_rig



def retarget_file(dance_path: str | os.PathLike, rig_path: str | os.PathLike,
                  out: str | os.PathLike, *, map_path: str | os.PathLike | None = None,
                  overwrite: bool = False, meta: dict | None = None) -> tuple[Path, str]:
    """Read a dance and a rig, write the rig's dance to ``out`` (``.bvh``, ``.bvh.gz`` or
    ``.glb``; a glb rig's meshes go into a glb output); returns the path and the map as
    :func:`format_map` prints it. Nothing is written when anything fails."""
    suffix = files.check_suffix(out, files.WRITABLE, "output")
    if not overwrite and (Path(out).exists() or Path(out).is_symlink()):
        raise FileExistsError(17, "file exists; pass --overwrite to replace it", os.fspath(out))
    rig = load_rig(rig_path)
    dance = files.read_dance(dance_path)
    done = retarget(dance, rig, how=plan(skeleton.Skeleton.from_motion(dance), rig,
                                         map_path=map_path, dance_name=os.fspath(dance_path)))
    return write_rig(done.motion, rig, out, suffix, overwrite=overwrite, meta=meta), done.plan.shown


def main(argv: list[str] | None = None) -> int:
    import argparse

    from dancejax.core import errors

    p = argparse.ArgumentParser(prog="python -m dancejax retarget",
                                description="Put a dance on another character's rig.")
    p.add_argument("dance", metavar="DANCE", help="the dance: .bvh, .bvh.gz or .glb")
    p.add_argument("--rig", required=True, metavar="CHARACTER",
                   help="the character: a .bvh (first frame = rest pose) or a skinned .glb")
    p.add_argument("--out", required=True, metavar="OUT", help=".bvh, .bvh.gz or .glb")
    p.add_argument("--map", metavar="FILE.json", default=None,
                   help='bone map overrides: {"rig joint": "dance joint" or null}')
    p.add_argument("--show-map", action="store_true", help="print the bone map used")
    p.add_argument("--overwrite", action="store_true", help="replace an existing OUT")
    p.add_argument("--debug", action="store_true", help="show tracebacks")
    args = p.parse_args(argv)

    def command(a):
        path, shown = retarget_file(a.dance, a.rig, a.out, map_path=a.map,
                                    overwrite=a.overwrite)
        if a.show_map:
            print(shown)
        print(f"wrote {path}")

    return errors.run(command, args)


if __name__ == "__main__":
    import sys

    from dancejax.core import entry

    sys.exit(entry.program(main))
