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

A full disk (``ENOSPC``), a spent quota (``EDQUOT``) or a file-size limit (``EFBIG``)
while writing is a :class:`DiskFullError`: an ``OSError`` whose message is one line naming
the file and the free space left (``out/dance.glb: no space left on device (312 kB free on
that disk)``). :func:`atomic_path` (so every writer above) raises it after removing its
temporary file; :func:`disk_full` names a path for a write done another way (an append, a
library's own writer). A cache entry that cannot be written is a :class:`CacheWarning`,
once per folder, never an error.

NumPy and the standard library only; nothing here knows about dancejax's formats.
"""

from __future__ import annotations

import contextlib
import errno
import gzip
import hashlib
import os
import re
import secrets
import shutil
import warnings
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

import numpy as np

__all__ = ["CacheWarning", "DiskFullError", "FULL_DISK_ERRNOS", "atomic_path", "cache_not_written",
           "cached_array", "cached_arrays", "default_cache_dir", "disk_full", "file_digest",
           "free_space", "full_disk_errno", "write_bytes", "write_cause", "write_chunks",
           "write_text"]

# --- a full disk ---------------------------------------------------------------------------

FULL_DISK_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EFBIG})
_CAUSES = {errno.ENOSPC: "no space left on device", errno.EDQUOT: "disk quota exceeded",
           errno.EFBIG: "file too large for the file system or for this process's "
                        "file-size limit, ulimit -f"}
# How the same errors read where a library reports them as text: the C library's words
# (ffmpeg, numba's child), tensorstore's (Orbax: "... No space left on device
# [os_error_code='28']").
_FULL_DISK_WORDS = {**{os.strerror(n).lower(): n for n in FULL_DISK_ERRNOS},
                    **{f"os_error_code='{n}'": n for n in FULL_DISK_ERRNOS}}
_FULL_DISK_TEXT = re.compile("|".join(map(re.escape, _FULL_DISK_WORDS)), re.IGNORECASE)

def free_space(path: str | os.PathLike) -> int | None:
    """Bytes free to this user on the disk that holds ``path`` (or its nearest existing
    parent); None where that cannot be told."""
    p = Path(os.path.abspath(os.fspath(path)))
    while not p.exists() and p != p.parent:
        p = p.parent
    try:
        return shutil.disk_usage(p).free
    except OSError:
        return None


def _size(n: int) -> str:
    for unit, scale in (("GB", 1e9), ("MB", 1e6)):
        if n >= scale:
            return f"{n / scale:.1f} {unit}"
    return f"{n / 1e3:.0f} kB"


class DiskFullError(OSError):
    """A write of ``path`` that found its disk full (``ENOSPC``), the user's quota spent
    (``EDQUOT``) or a file-size limit reached (``EFBIG``). ``str()`` is one line:
    ``PATH: no space left on device (N kB free on that disk)``; ``.free``: the bytes free
    when it was raised (after the failed write's own temporary file was removed)."""

    def __init__(self, path: str | os.PathLike, code: int = errno.ENOSPC):
        code = code if code in FULL_DISK_ERRNOS else errno.ENOSPC
        super().__init__(code, os.strerror(code), os.fspath(path))
        self.free = free_space(path)

    @property
    def cause(self) -> str:
        """``no space left on device (N kB free on that disk)``, without the path."""
        free = "" if self.free is None else f" ({_size(self.free)} free on that disk)"
        return f"{_CAUSES[self.errno]}{free}"

    def __str__(self) -> str:
        return f"{self.filename}: {self.cause}"

    def __reduce__(self):
        return type(self), (self.filename, self.errno)


def full_disk_errno(error: BaseException | str) -> int | None:
    """The errno (ENOSPC, EDQUOT or EFBIG) if ``error``, or an exception it was raised from,
    is a full disk, as an ``OSError`` or in a library's words (tensorstore's
    ``RESOURCE_EXHAUSTED: ... No space left on device``; a child's stderr, given as a
    ``str``); else None."""
    seen: set[int] = set()
    e: BaseException | str | None = error
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        if isinstance(e, OSError) and e.errno in FULL_DISK_ERRNOS:
            return e.errno
        m = _FULL_DISK_TEXT.search(str(e))
        if m:
            return _FULL_DISK_WORDS[m.group(0).lower()]
        e = None if isinstance(e, str) else (e.__cause__ or e.__context__)
    return None


@contextlib.contextmanager
def disk_full(path: str | os.PathLike) -> Iterator[None]:
    """Inside, a write that finds the disk full raises :class:`DiskFullError` naming
    ``path`` (for writes that do not go through :func:`atomic_path`: an append, a
    library's writer); other errors go on as they are."""
    try:
        yield
    except DiskFullError:
        raise
    except OSError as e:
        code = full_disk_errno(e)
        if code is None:
            raise
        raise DiskFullError(path, code) from e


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
    on any exception it is removed and the exception goes on, except that a full disk
    (an ``OSError`` with errno ENOSPC, EDQUOT or EFBIG, or a library's error that says so)
    becomes :class:`DiskFullError` naming ``path``, raised once the temporary file is gone
    (so its free space is what the user has). Raises FileExistsError, before and after the
    writing, if ``path`` exists and ``overwrite`` is False.
    """
    path = Path(os.fspath(path))
    if not overwrite and (path.exists() or path.is_symlink()):
        raise _exists_error(path)
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp{path.suffix}")
    full = None
    try:
        yield tmp
        if tmp.is_dir() and not tmp.is_symlink():
            _move_dir(tmp, path, overwrite)
        elif overwrite:
            os.replace(tmp, path)
        else:
            _move_file_no_clobber(tmp, path)
    except Exception as e:  # noqa: BLE001 - only a full disk is changed; the rest go on
        full = full_disk_errno(e)
        if full is None:
            raise
        cause = e
    finally:
        _remove(tmp)
    if full is not None:
        raise DiskFullError(path, full) from cause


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
                 name: str = "array", strict: bool = False,
                 what: str = "cache") -> np.ndarray:
    """``compute()``, kept as array ``name`` in the ``.npz`` file ``entry`` (None: no
    cache); see :func:`cached_arrays`."""
    return cached_arrays(entry, lambda: {name: compute()}, strict=strict, what=what)[name]


class CacheWarning(UserWarning):
    """A cache folder that cannot be written (a full disk, no permission): the work goes on
    without it, only slower. Shown once per folder and process. ``.folder``, ``.what``
    (``"feature cache"``), ``.cause`` (``"no space left on device (N kB free ...)"``)."""

    def __init__(self, folder: str | os.PathLike, what: str, cause: str):
        self.folder, self.what, self.cause = os.fspath(folder), what, cause
        super().__init__(f"{self.folder}: cannot write the {what}: {cause}; going on "
                         f"without it")


# The folders already warned about: process state on purpose, as the warning is once per
# process (a corpus has hundreds of entries, each of which would say the same).
_UNWRITABLE_CACHES: set[str] = set()


def cache_not_written(folder: str | os.PathLike, error: OSError, what: str = "cache") -> None:
    """One :class:`CacheWarning` per ``folder`` and process: ``FOLDER: cannot write the
    <what>: <cause>; going on without it``."""
    key = os.path.abspath(os.fspath(folder))
    if key in _UNWRITABLE_CACHES:
        return
    _UNWRITABLE_CACHES.add(key)
    warnings.warn(CacheWarning(folder, what, write_cause(error, folder)), stacklevel=3)


def write_cause(error: OSError, path: str | os.PathLike) -> str:
    """Why a write of ``path`` failed, in words, without the path: a full disk as
    :attr:`DiskFullError.cause` (with the free space), else the system's words."""
    if isinstance(error, DiskFullError):
        return error.cause
    code = full_disk_errno(error)
    if code is not None:
        return DiskFullError(path, code).cause
    return (error.strerror or str(error)).lower()


def cached_arrays(entry: str | os.PathLike | None,
                  compute: Callable[[], dict[str, np.ndarray]], *,
                  strict: bool = False, what: str = "cache") -> dict[str, np.ndarray]:
    """``compute()`` (a dict of arrays), kept in the ``.npz`` file ``entry`` (None: no
    cache).

    An entry that is there and reads is returned as it is; a damaged one is recomputed,
    never trusted. A new result is written whole (:func:`atomic_path`), so the cache never
    holds a partial entry. An entry that cannot be written (a full disk, a folder under a
    file, no permission) is only slower: one :class:`CacheWarning` for its folder
    (``what`` names the cache in it), unless ``strict``: then the OSError is raised (after
    computing).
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
    except OSError as e:
        if strict:
            raise
        cache_not_written(entry.parent, e, what)
    return value
