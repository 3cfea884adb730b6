"""Writing files so that nothing is ever half-written or silently replaced.

Every file or folder that dancejax writes (BVH, plots, videos, JSON, cache entries,
exported models) goes through :func:`atomic_path`: the writer fills a temporary sibling
(same folder, so the final move is a rename on one file system), and only a complete
result is moved into place. Without ``overwrite`` an existing path is never replaced, not
even one that appeared while the writer was busy (files are moved with a hard link, which
fails on an existing name).

:func:`cached_array` is the one content-addressed cache of computed arrays (song
features, beats, the recognizer's window features): an ``.npz`` entry written the same
way, read with ``allow_pickle=False``.

NumPy and the standard library only; nothing here knows about dancejax's formats.
"""

from __future__ import annotations

import contextlib
import gzip
import hashlib
import os
import secrets
import shutil
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

import numpy as np

__all__ = ["atomic_path", "cached_array", "cached_arrays", "default_cache_dir", "file_digest",
           "write_bytes", "write_chunks", "write_text"]


def default_cache_dir() -> Path:
    """Where dancejax keeps what it can compute again (features, compiled programs, numba's
    machine code): ``$DANCEJAX_CACHE``, else the user's cache folder from ``platformdirs``
    (``$XDG_CACHE_HOME/dancejax``, else ``~/.cache/dancejax`` on Linux)."""
    if os.environ.get("DANCEJAX_CACHE"):
        return Path(os.environ["DANCEJAX_CACHE"])
    import platformdirs

    return Path(platformdirs.user_cache_dir("dancejax", appauthor=False))


def _exists_error(path: Path) -> FileExistsError:
    return FileExistsError(17, "file exists; pass overwrite=True (--overwrite) to replace it",
                           str(path))


def _remove(path: Path) -> None:
    """Remove a file or folder tree if it is there; never raises."""
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        with contextlib.suppress(OSError):
            path.unlink()


def _move_file_no_clobber(tmp: Path, path: Path) -> None:
    """Move ``tmp`` to ``path`` unless ``path`` exists (atomically where links work)."""
    try:
        os.link(tmp, path)  # fails if path exists, even if it appeared a moment ago
    except FileExistsError:
        raise _exists_error(path) from None
    except OSError:  # no hard links on this file system: check, then move
        if path.exists():
            raise _exists_error(path) from None
        os.replace(tmp, path)
        return
    os.unlink(tmp)


def _move_dir(tmp: Path, path: Path, overwrite: bool) -> None:
    """Move the folder ``tmp`` to ``path``; an existing ``path`` is replaced only with
    ``overwrite`` (set aside first, removed once the new folder is in place)."""
    if not (path.exists() or path.is_symlink()):
        os.rename(tmp, path)
        return
    if not overwrite:
        raise _exists_error(path)
    old = path.with_name(f".{path.name}.{secrets.token_hex(4)}.old")
    os.rename(path, old)
    try:
        os.rename(tmp, path)
    except BaseException:
        os.rename(old, path)
        raise
    _remove(old)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, *, overwrite: bool = False) -> Iterator[Path]:
    """Write ``path`` through a temporary sibling: ``with atomic_path(p) as tmp: <write tmp>``.

    ``tmp`` (``.<name>.<random>.tmp<suffix>``, in ``path``'s folder, which must exist) keeps
    ``path``'s suffix, for writers that look at it (``np.savez`` adds ``.npz`` otherwise).
    The writer may make a file or a folder there. On a clean exit it is moved to ``path``;
    on any exception it is removed and the exception goes on. Raises FileExistsError,
    before and after the writing, if ``path`` exists and ``overwrite`` is False.
    """
    path = Path(os.fspath(path))
    if not overwrite and (path.exists() or path.is_symlink()):
        raise _exists_error(path)
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp{path.suffix}")
    try:
        yield tmp
        if tmp.is_dir() and not tmp.is_symlink():
            _move_dir(tmp, path, overwrite)
        elif overwrite:
            os.replace(tmp, path)
        else:
            _move_file_no_clobber(tmp, path)
    finally:
        _remove(tmp)


def write_bytes(path: str | os.PathLike, data: bytes, *, overwrite: bool = False) -> Path:
    """Write ``data`` to ``path`` whole or not at all (flushed to disk before the move);
    returns the path. See :func:`atomic_path`."""
    return write_chunks(path, (data,), overwrite=overwrite)


def write_chunks(path: str | os.PathLike, chunks: Iterable[bytes], *,
                 overwrite: bool = False, gzip_level: int | None = None) -> Path:
    """:func:`write_bytes` of ``b"".join(chunks)``, written as the chunks come (a long
    file is never whole in memory); ``gzip_level``: gzip them on the way (mtime 0, so the
    same data gives the same file). Whole or not at all, like :func:`write_bytes`."""
    path = Path(os.fspath(path))
    with atomic_path(path, overwrite=overwrite) as tmp:
        # os.open with mode 0o666 lets the umask decide permissions, as open() would.
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        with os.fdopen(fd, "wb") as f:
            if gzip_level is None:
                for chunk in chunks:
                    f.write(chunk)
            else:
                with gzip.GzipFile(fileobj=f, mode="wb", compresslevel=gzip_level,
                                   mtime=0, filename="") as z:
                    for chunk in chunks:
                        z.write(chunk)
            f.flush()
            os.fsync(f.fileno())
    return path


def write_text(path: str | os.PathLike, text: str, *, overwrite: bool = False) -> Path:
    """:func:`write_bytes` of UTF-8 ``text``."""
    return write_bytes(path, text.encode("utf-8"), overwrite=overwrite)


def file_digest(path: str | os.PathLike) -> str:
    """sha256 hex of a file's bytes (read in 1 MiB blocks)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def cached_array(entry: str | os.PathLike | None, compute: Callable[[], np.ndarray], *,
                 name: str = "array", strict: bool = False) -> np.ndarray:
    """``compute()``, kept as array ``name`` in the ``.npz`` file ``entry`` (None: no
    cache); see :func:`cached_arrays`."""
    return cached_arrays(entry, lambda: {name: compute()}, strict=strict)[name]


def cached_arrays(entry: str | os.PathLike | None,
                  compute: Callable[[], dict[str, np.ndarray]], *,
                  strict: bool = False) -> dict[str, np.ndarray]:
    """``compute()`` (a dict of arrays), kept in the ``.npz`` file ``entry`` (None: no
    cache).

    An entry that is there and reads is returned as it is; a damaged one is recomputed,
    never trusted. A new result is written whole (:func:`atomic_path`), so the cache never
    holds a partial entry. An entry that cannot be written is only slower, unless
    ``strict``: then the OSError is raised (after computing).
    """
    if entry is None:
        return compute()
    entry = Path(entry)
    if entry.exists():
        try:
            with np.load(entry, allow_pickle=False) as z:
                return {k: z[k] for k in z.files}
        except Exception:  # noqa: BLE001 - any damage means: compute it again
            pass
    value = compute()
    try:
        entry.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(entry, overwrite=True) as tmp:
            np.savez(tmp, **value)
    except OSError:
        if strict:
            raise
    return value
