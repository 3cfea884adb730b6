"""How every entry point runs as a program: ``sys.exit(entry.program(main))``.

The ``__main__`` of ``train.py``, ``sample.py`` and every ``python -m dancejax COMMAND``
goes through :func:`program`. It lives at the bottom of the house (it needs only
:mod:`dancejax.core.io`), so that a module with a ``python -m`` entry, such as
:mod:`dancejax.corpus.summary`, can run itself without importing a sub-package above it.
"""

from __future__ import annotations

import contextlib
import faulthandler
import os
from collections.abc import Callable
from pathlib import Path

from dancejax.core import io

__all__ = ["enable_compilation_cache", "program"]


def enable_compilation_cache(cache_dir: str | os.PathLike | None = None) -> Path | None:
    """Keep compiled XLA programs on disk, so that the next process skips compiling them.

    Every entry point calls this at start-up through :func:`program` (never at import: a
    library must not change a program's JAX settings). The folder is ``cache_dir``, else
    ``<feature cache>/jax`` (``$DANCEJAX_CACHE``, else ``~/.cache/dancejax``:
    :func:`dancejax.core.io.default_cache_dir`). Every compilation is kept, however short (the
    chunk scan takes seconds; the many small ones add up too). A cache the user set up
    (``JAX_COMPILATION_CACHE_DIR``) is kept as it is. Returns the folder, or None when it
    cannot be created (then nothing is cached and nothing fails). A cache entry that cannot
    be written (a full disk) is one ``warning:`` line, and the run goes on without writing
    more (:func:`_tolerate_write_failures`).
    """
    import jax

    if jax.config.jax_compilation_cache_dir:
        _tolerate_write_failures()
        return Path(jax.config.jax_compilation_cache_dir)
    path = Path(cache_dir) if cache_dir is not None else io.default_cache_dir() / "jax"
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:  # a read-only home, say: run without the cache
        return None
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    _tolerate_write_failures()
    return path


def _tolerate_write_failures() -> None:
    """A compiled program that cannot be written to the cache: one ``warning:`` line
    (:class:`dancejax.core.io.CacheWarning`) for the folder, its partial entry removed, and no
    more writes in this process.

    JAX itself warns once per program that fails ("Error writing persistent compilation
    cache entry"), and its cache writes an entry in place: on a full disk it leaves a
    truncated file, which every later run fails to read (a warning each) and never
    replaces (an entry that exists is kept). So the one function that writes an entry,
    ``jax._src.compilation_cache.put_executable_and_time`` (JAX 0.4.2x-0.10; looked up
    by the compiler at each call), is wrapped; where it is not there, JAX's own handling
    stays.
    """
    try:
        from jax._src import compilation_cache as cc
    except ImportError:
        return
    put = getattr(cc, "put_executable_and_time", None)
    if put is None or getattr(put, "_dancejax_tolerant", False):
        return
    failed = []

    def tolerant_put(cache_key, *args, **kwargs):
        if failed:
            return None
        try:
            return put(cache_key, *args, **kwargs)
        except OSError as e:
            import jax

            failed.append(e)
            folder = Path(jax.config.jax_compilation_cache_dir or ".")
            for suffix in ("-cache", "-atime"):  # jax._src.lru_cache's names of an entry
                with contextlib.suppress(OSError):
                    (folder / f"{cache_key}{suffix}").unlink()
            io.cache_not_written(folder, e, "compilation cache")
            return None

    tolerant_put._dancejax_tolerant = True
    cc.put_executable_and_time = tolerant_put


def program(main: Callable[[], int]) -> int:
    """Run ``main()`` as a program. Compiled programs persist on disk
    (:func:`enable_compilation_cache`), so the next run loads them instead of compiling;
    ``main()`` itself (what the tests call) changes nothing. A crash inside native code (a
    segmentation fault) prints where it happened (``faulthandler``) instead of ending the
    program silently."""
    faulthandler.enable()
    enable_compilation_cache()
    return main()
