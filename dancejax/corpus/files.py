"""The files of a corpus, found by their names, and what a model was fed of them.

Corpus layout (the bundled ``data/`` and a user's own corpus alike)::

    <root>/<genre>/motion/*.bvh | *.bvh.gz     dance motion capture, any frame rate
    <root>/<genre>/music/*.wav|flac|ogg|mp3    music of that genre (m4a, aac with ffmpeg)

Clips whose file names end in the same ``_NN`` (``cmu60_01`` and ``cmu61_01``: the two
partners of one salsa take) are one take (:func:`take_of`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import re
from pathlib import Path

from dancejax.core import paths
from dancejax.core.errors import DancejaxError

MOTION_SUFFIXES = (".bvh", ".bvh.gz")
# m4a and aac decode only where ffmpeg is installed; without it they fail with a message
# saying so (dancejax.audio.decode), rather than being skipped without a word.
MUSIC_SUFFIXES = (".wav", ".flac", ".ogg", ".mp3", ".m4a", ".aac")


class DataError(DancejaxError, ValueError):
    """A corpus that cannot be used; the message names the path and the cause."""


@dataclasses.dataclass(frozen=True)
class Corpus:
    """The files of a corpus, per genre, sorted by name."""

    root: Path
    genres: tuple[str, ...]
    motion: dict[str, tuple[Path, ...]]
    music: dict[str, tuple[Path, ...]]


def clip_name(path: Path) -> str:
    """A clip's (or song's) name: its file name without the motion or music suffix."""
    return paths.stem(path, MOTION_SUFFIXES + MUSIC_SUFFIXES)


def _files(folder: Path, wanted, what: str) -> tuple[Path, ...]:
    """The entries of ``folder`` whose lower-case names ``wanted`` accepts, sorted; a folder
    among them is an error (it was given where a file belongs)."""
    out = []
    for p in folder.iterdir():
        if not wanted(p.name.lower()):
            continue
        if p.is_dir():
            raise DataError(f"{p}: is a folder, not {what}")
        if p.is_file():
            out.append(p)
    return tuple(sorted(out))


def discover(root: str | os.PathLike) -> Corpus:
    """Find genres and their motion and music files under ``root``.

    A genre is a sub-folder with a ``motion/`` folder holding at least one BVH file.
    Raises DataError when ``root`` is missing, not a folder, or holds no genre, and for a
    folder named like a motion or music file (``motion/x.bvh/``): a file was meant.
    """
    root = Path(root)
    if not root.exists():
        raise DataError(f"{root}: corpus folder does not exist")
    if not root.is_dir():
        raise DataError(f"{root}: is not a folder (expected <genre>/motion and <genre>/music)")
    motion, music = {}, {}
    for genre_dir in sorted(p for p in root.iterdir() if p.is_dir()):
        mdir = genre_dir / "motion"
        if not mdir.is_dir():
            continue
        clips = _files(mdir, lambda name: name.endswith(MOTION_SUFFIXES), "a BVH file")
        if not clips:
            continue
        sdir = genre_dir / "music"
        songs = ()
        if sdir.is_dir():
            songs = _files(sdir, lambda name: name.endswith(MUSIC_SUFFIXES), "a music file")
        motion[genre_dir.name] = clips
        music[genre_dir.name] = songs
    if not motion:
        raise DataError(f"{root}: no genre found (expected <genre>/motion/*.bvh[.gz])")
    return Corpus(root=root, genres=tuple(motion), motion=motion, music=music)


def take_of(path: Path) -> str:
    """The take a clip belongs to: the ``_NN`` suffix of its name, else the whole name."""
    stem = clip_name(path)
    m = re.search(r"_(\d+)$", stem)
    return m.group(1) if m else stem


def data_digest(root: str | os.PathLike) -> str:
    """sha256 over the corpus files' relative paths and bytes (what a model was fed)."""
    corpus = discover(root)
    h = hashlib.sha256()
    for genre in corpus.genres:
        for p in corpus.motion[genre] + corpus.music[genre]:
            h.update(str(p.relative_to(corpus.root)).encode())
            h.update(hashlib.sha256(p.read_bytes()).digest())
    return h.hexdigest()
