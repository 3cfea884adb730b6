"""Dance files by their name: a ``.bvh``, ``.bvh.gz`` or ``.glb`` is read and written as its
name says (:func:`read_dance`, :func:`write_dance`; a name of another type is a
:class:`ConvertError` before any work), and so is a character to dance on
(:func:`load_rig`, :func:`write_rig`), and a dance file onto a character file
(:func:`retarget_file`): ``dancejax convert``, ``retarget``, ``view``, ``sample.py`` and
live's ``--bvh`` all check names here."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

from dancejax.core import paths
from dancejax.core.errors import DancejaxError
from dancejax.motion import bvh, skeleton
from dancejax.motion.body_parts import Rig, rig_of_motion
from dancejax.motion.retarget import plan, retarget
from dancejax.formats import gltf

__all__ = ["READABLE", "WRITABLE", "ConvertError", "check_suffix", "load_rig", "read_dance",
           "retarget_file", "write_dance", "write_rig"]

DANCE_SUFFIXES = (".bvh.gz", ".bvh", ".glb")
READABLE = (".bvh", ".bvh.gz", ".glb")
WRITABLE = (".bvh", ".bvh.gz", ".glb")


class ConvertError(DancejaxError, ValueError):
    """A file name whose type is not known. ``source: cause``."""

    def __init__(self, source, cause: str):
        super().__init__(f"{os.fspath(source)}: {cause}")


def check_suffix(path: str | os.PathLike, known: tuple[str, ...], what: str) -> str:
    """``path``'s dance type (``".bvh"``, ``".bvh.gz"`` or ``".glb"``), or ConvertError
    when it is not one of ``known``."""
    suffix = paths.suffix(path, DANCE_SUFFIXES)
    if suffix not in known:
        raise ConvertError(path, f"unknown {what} type; use {', '.join(known)}")
    return suffix


def read_dance(path: str | os.PathLike) -> bvh.Motion:
    """A ``.bvh``, ``.bvh.gz`` or ``.glb`` file as a :class:`dancejax.motion.bvh.Motion`."""
    if check_suffix(path, READABLE, "input") == ".glb":
        return gltf.read_motion(path)
    return bvh.read(path)


def write_dance(motion: bvh.Motion, path: str | os.PathLike, *,
                overwrite: bool = False, meta: dict | None = None) -> Path:
    """``motion`` to ``path`` in the type its name says (``.glb``, ``.bvh``, ``.bvh.gz``);
    ``meta`` goes into a glb's ``asset.extras["dancejax"]`` (BVH has no place for it)."""
    if check_suffix(path, WRITABLE, "output") == ".glb":
        return gltf.write_glb(motion, path, overwrite=overwrite, meta=meta)
    return bvh.write(motion, path, overwrite=overwrite)


def load_rig(path: str | os.PathLike) -> Rig:
    """A ``.bvh``/``.bvh.gz`` or a skinned ``.glb`` character (BvhError/GltfError when it
    cannot be read)."""
    name = os.fspath(path)
    if check_suffix(name, READABLE, "rig") == ".glb":
        motion, up = gltf.read_rig(name)
        return rig_of_motion(motion, name, up)
    return rig_of_motion(bvh.read(name), name)


def write_rig(motion: bvh.Motion, rig: Rig, out: str | os.PathLike, suffix: str, *,
              overwrite: bool = False, meta: dict | None = None) -> Path:
    """The rig's dance to ``out``: onto the rig's own glb (its meshes kept) when both are
    glb, else as :func:`write_dance` writes any dance."""
    if suffix == ".glb" and check_suffix(rig.path, READABLE, "rig") == ".glb":
        return gltf.write_onto(rig.path, motion, out, overwrite=overwrite, meta=meta)
    return write_dance(motion, out, overwrite=overwrite, meta=meta)


def retarget_file(dance_path: str | os.PathLike, rig_path: str | os.PathLike,
                  out: str | os.PathLike, *, map_path: str | os.PathLike | None = None,
                  overwrite: bool = False, meta: dict | None = None,
                  show: Callable[[str], None] | None = None) -> tuple[Path, str]:
    """Read a dance and a rig, write the rig's dance to ``out`` (``.bvh``, ``.bvh.gz`` or
    ``.glb``; a glb rig's meshes go into a glb output); returns the path and the map as
    :func:`dancejax.motion.retarget.format_map` prints it (given to ``show`` too, before
    the dance is made). Nothing is written when anything fails."""
    suffix = check_suffix(out, WRITABLE, "output")
    if not overwrite and (Path(out).exists() or Path(out).is_symlink()):
        raise FileExistsError(17, "file exists; pass --overwrite to replace it", os.fspath(out))
    rig = load_rig(rig_path)
    dance = read_dance(dance_path)
    how = plan(skeleton.Skeleton.from_motion(dance), rig, map_path=map_path,
               dance_name=os.fspath(dance_path))
    if show is not None:
        show(how.shown)
    done = retarget(dance, rig, how=how)
    return write_rig(done.motion, rig, out, suffix, overwrite=overwrite, meta=meta), done.plan.shown
