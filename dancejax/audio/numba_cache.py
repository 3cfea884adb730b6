"""librosa, loaded so that no dancejax run can break another: numba's cache, one writer.

librosa compiles its numba functions (beat tracking, pitch, peak picking, zero crossings)
and keeps the machine code on disk (``cache=True``), by default inside its own
site-packages folder. numba writes that cache with no lock between processes (numba
issues 4807 and 10128): two processes compiling at once can leave an index that points at
another function's code, and from then on every process that loads it dies by SIGSEGV,
silently. Two ``sample.py`` started together on a new install did exactly that.

So dancejax keeps librosa's numba cache in a folder of its own, one per librosa, numba,
Python and CPU (:func:`cache_folder`), and lets one process at a time write it:

- A folder is *ready* when its ``ready.json`` lists exactly the files in it (name, size,
  modification time) and librosa's sources are as they were then (numba's own staleness
  key). A ready folder is only read: no lock, and the check is a listing of ~80 files.
- Otherwise the process takes the folder's lock (``flock`` on ``<folder>.lock``; the
  operating system releases it when its holders end, however they end) and runs every
  librosa call dancejax makes in a child process (``python -m dancejax.audio.librosa_warmup``),
  which compiles what is missing; the child holds the lock too, so a parent killed
  meanwhile lets nobody in while its child still writes. Then again, until a child runs
  them all from disk and writes nothing; only then is ``ready.json`` written. Every other
  process waits for the lock, then finds the folder ready.
- A child that dies by a signal means a damaged cache (an older version's, or a numba
  bug's): one line says so, the folder is emptied and compiled afresh. If a fresh compile
  dies too, the error says so in one line, naming the folder.
- A folder that cannot be written (a read-only home, a full disk: the child's numba fails
  to save, or ``ready.json`` cannot be written) is one ``warning:`` line, and librosa runs
  with no numba cache on disk for that process (slower to start; nothing half-written).

:func:`librosa` is how dancejax imports librosa. A program that imported librosa itself
before calling dancejax keeps its own settings for the librosa modules it loaded.
"""

from __future__ import annotations

import contextlib
import errno
import functools
import hashlib
import importlib.metadata
import importlib.util
import json
import os
import shutil
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType

from dancejax.core import io
from dancejax.core.errors import DancejaxError, signal_message

__all__ = ["NumbaCacheError", "cache_folder", "ensure_ready", "is_ready", "librosa"]

_CHILD_ENV = "DANCEJAX_NUMBA_WARMUP"  # set in the warm-up child: use this folder as it is
_READY = "ready.json"
_LOCK_WAIT_S = 1800.0  # a compile takes about a minute; a live holder this slow is stuck
_MAX_CHILDREN = 4  # compile, check; after a crash: compile afresh, check
_WARMUP = ("-m", "dancejax.audio.librosa_warmup")  # what the child runs (a test may point it
# at a script that crashes)


class NumbaCacheError(DancejaxError):
    """librosa's numba functions could not be made ready (the message names the folder)."""


def _cpu_key() -> str:
    """The CPU that numba compiles for (its own overrides included), as numba names it."""
    import llvmlite.binding as llvm

    name = os.environ.get("NUMBA_CPU_NAME") or llvm.get_host_cpu_name()
    features = os.environ.get("NUMBA_CPU_FEATURES") or llvm.get_host_cpu_features().flatten()
    return f"{name}-{hashlib.sha256(features.encode()).hexdigest()[:8]}"


def cache_folder() -> Path:
    """``<root>/librosa-V-numba-V-pyXY-CPU``, root ``$NUMBA_CACHE_DIR`` if set, else
    ``<dancejax cache>/numba`` (:func:`dancejax.core.io.default_cache_dir`). A
    ``$NUMBA_CACHE_DIR`` that already names such a folder (a child of ours) is used as is."""
    key = (f"librosa-{importlib.metadata.version('librosa')}"
           f"-numba-{importlib.metadata.version('numba')}"
           f"-py{sys.version_info.major}{sys.version_info.minor}-{_cpu_key()}")
    user = os.environ.get("NUMBA_CACHE_DIR")
    root = Path(user) if user else io.default_cache_dir() / "numba"
    return root if root.name == key else root / key


def _sources() -> dict[str, list[int]]:
    """librosa's source files -> [size, mtime_ns]: numba's cache is stale when they move."""
    spec = importlib.util.find_spec("librosa")
    base = Path(next(iter(spec.submodule_search_locations)))
    return {str(p.relative_to(base)): [p.stat().st_size, p.stat().st_mtime_ns]
            for p in sorted(base.rglob("*.py"))}


def _listing(folder: Path) -> dict[str, list[int]]:
    """The cache's files -> [size, mtime_ns] (``ready.json`` and temporary files aside)."""
    out = {}
    for p in sorted(folder.rglob("*")):
        if p.is_file() and p.name != _READY:
            st = p.stat()
            out[str(p.relative_to(folder))] = [st.st_size, st.st_mtime_ns]
    return out


def _state(folder: Path) -> dict:
    return {"files": _listing(folder), "librosa_sources": _sources()}


def is_ready(folder: str | os.PathLike) -> bool:
    """Whether ``folder`` holds a checked cache that nothing has changed since."""
    folder = Path(folder)
    try:
        recorded = json.loads((folder / _READY).read_text())
    except (OSError, ValueError):
        return False
    return recorded == _state(folder)


def _empty(folder: Path) -> None:
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(parents=True, exist_ok=True)


def _warm_child(folder: Path, lock_fd: int) -> subprocess.CompletedProcess:
    """Every librosa call dancejax makes, in a child process using ``folder`` as its cache
    and holding the folder's lock with its parent (``lock_fd``)."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(folder), **{_CHILD_ENV: str(folder)})
    return subprocess.run([sys.executable, *_WARMUP], env=env, pass_fds=(lock_fd,),
                          stdin=subprocess.DEVNULL, capture_output=True, text=True)


def _build(folder: Path, lock_fd: int) -> None:
    """Run the warm-up child until one writes nothing; then record the folder as ready.
    Called with the folder's lock held."""
    crashed = 0
    for _ in range(_MAX_CHILDREN):
        if not _listing(folder):
            print(f"compiling librosa's numba functions into {folder} (once per install, "
                  "about a minute)", file=sys.stderr, flush=True)
        before = _listing(folder)
        proc = _warm_child(folder, lock_fd)
        if proc.returncode == -signal.SIGXFSZ:  # past the file-size limit (ulimit -f)
            raise io.DiskFullError(folder, errno.EFBIG)
        died = signal_message(proc.returncode)
        if died is not None:
            crashed += 1
            if crashed == 2:
                raise NumbaCacheError(
                    f"{folder}: librosa's numba functions died by {died} even when freshly "
                    "compiled; reinstall numba and librosa (pip install --force-reinstall "
                    "numba librosa)")
            print(f"warning: {folder}: librosa's numba cache is damaged (the check died by "
                  f"{died}); compiling it afresh", file=sys.stderr, flush=True)
            _empty(folder)
            continue
        if proc.returncode != 0:
            full = io.full_disk_errno(proc.stderr)
            if full is not None:  # the child's numba could not write its cache
                raise io.DiskFullError(folder, full)
            last = (proc.stderr.strip().splitlines() or [f"exit code {proc.returncode}"])[-1]
            raise NumbaCacheError(f"{folder}: compiling librosa's numba functions failed: "
                                  f"{last}")
        if _listing(folder) == before and before:  # ran everything from disk: sound
            io.write_text(folder / _READY, json.dumps(_state(folder)), overwrite=True)
            return
    raise NumbaCacheError(f"{folder}: librosa's numba cache changes on every run; "
                          "delete the folder and try again")


@contextlib.contextmanager
def _locked(path: Path) -> Iterator[int]:
    """Hold an exclusive ``flock`` on ``path`` (created if missing); yields its descriptor.
    One line on stderr if another process holds it first. The lock belongs to the open
    file, so a child given the descriptor (``pass_fds``) holds it too: a parent killed
    while its child compiles leaves the lock held until that child ends."""
    import fcntl
    import time

    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            print(f"waiting for another dancejax process to compile librosa's numba "
                  f"functions into {path.with_suffix('')}", file=sys.stderr, flush=True)
            deadline = time.monotonic() + _LOCK_WAIT_S
            while True:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                    break
                except BlockingIOError:
                    if time.monotonic() > deadline:
                        raise NumbaCacheError(f"{path}: still held after {_LOCK_WAIT_S:.0f} "
                                              "s by another process") from None
                    time.sleep(0.2)
        yield fd
    finally:
        os.close(fd)  # closing the last descriptor of the open file releases the lock


def ensure_ready(folder: str | os.PathLike) -> Path:
    """Make ``folder`` a ready cache (see the module's text); returns it. Waits, with one
    line on stderr, while another process builds it."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    if is_ready(folder):
        return folder
    with _locked(folder.with_name(folder.name + ".lock")) as fd:
        if not is_ready(folder):
            _build(folder, fd)
    return folder


def _point_numba_at(folder: Path) -> None:
    """numba re-reads ``NUMBA_CACHE_DIR`` at every compilation: set it, and its config."""
    os.environ["NUMBA_CACHE_DIR"] = str(folder)
    if "numba" in sys.modules:
        sys.modules["numba"].config.CACHE_DIR = str(folder)


def _without_disk_cache() -> Path:
    """numba with no cache on disk for this process: it neither reads nor writes one
    (librosa's functions are compiled in memory as they are first called). numba has no
    switch for that, so its ``Cache`` loads and saves nothing from here on, as its own
    ``NullCache`` (numba 0.6x; the class has kept these two methods since 0.3x). numba still
    wants a writable folder to choose as the cache's place when librosa is imported: a
    private temporary one, else the folder it already has."""
    import tempfile

    from numba.core import caching

    caching.Cache.load_overload = caching.NullCache.load_overload
    caching.Cache.save_overload = caching.NullCache.save_overload
    try:
        folder = Path(tempfile.mkdtemp(prefix="dancejax-numba-"))
    except OSError:
        return cache_folder()
    import atexit

    atexit.register(shutil.rmtree, folder, ignore_errors=True)  # holds empty folders only
    return folder


@functools.cache
def librosa() -> ModuleType:
    """The librosa module, with its numba cache in a ready folder of dancejax's own.

    Use ``librosa = numba_cache.librosa()`` where one would ``import librosa``. Where the
    cache cannot be made ready (a read-only home, a full disk), one ``warning:`` line, and
    librosa runs without a cache on disk (:func:`_without_disk_cache`: slower to start,
    each run compiles)."""
    child = os.environ.get(_CHILD_ENV)
    if child:  # the warm-up child: the parent holds the lock
        folder = Path(child)
    else:
        try:
            folder = ensure_ready(cache_folder())
        except OSError as e:
            where = e.filename or cache_folder()
            print(f"warning: {where}: cannot write librosa's numba cache: "
                  f"{io.write_cause(e, where)}; going on without it (each run compiles librosa's "
                  f"functions again)", file=sys.stderr, flush=True)
            folder = _without_disk_cache()
    _point_numba_at(folder)
    import librosa as module

    return module
