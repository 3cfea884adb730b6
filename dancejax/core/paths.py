"""File names: which of some known suffixes a name ends with (``.bvh.gz`` before ``.bvh``,
in any case), and the name's stem without it. The one place dance files, songs and
corpus clips are named by their suffix."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

__all__ = ["stem", "suffix"]


def suffix(path: str | os.PathLike, known: Sequence[str]) -> str:
    """The first of ``known`` (lower case, longest first where one ends another) that the
    name of ``path`` ends with, in any case; ``""`` for none."""
    name = Path(os.fspath(path)).name.lower()
    return next((s for s in known if name.endswith(s)), "")


def stem(path: str | os.PathLike, known: Sequence[str]) -> str:
    """The name of ``path`` without the first of ``known`` it ends with (``dance.bvh.gz``
    -> ``dance``); with none of them (or nothing before it), the name without its last
    suffix (``Path.stem``), else the name itself."""
    name = Path(os.fspath(path)).name
    found = suffix(name, known)
    if found and len(name) > len(found):
        return name[:-len(found)]
    return Path(name).stem or name
