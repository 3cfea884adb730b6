"""How every entry point runs as a program: ``sys.exit(entry.program(main))``.

The ``__main__`` of ``train.py``, ``sample.py`` and every ``python -m dancejax COMMAND``
goes through :func:`program`. It lives at the bottom of the house (it needs only
:mod:`dancejax.core.io`), so that a module with a ``python -m`` entry, such as
:mod:`dancejax.corpus.summary`, can run itself without importing a sub-package above it.
"""

from __future__ import annotations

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
    cannot be created (then nothing is cached and nothing fails).
    """
    import jax

    if jax.config.jax_compilation_cache_dir:
        return Path(jax.config.jax_compilation_cache_dir)
    path = Path(cache_dir) if cache_dir is not None else io.default_cache_dir() / "jax"
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:  # a read-only home, say: run without the cache
        return None
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    return path


def program(main: Callable[[], int]) -> int:
    """Run ``main()`` as a program. Compiled programs persist on disk
    (:func:`enable_compilation_cache`), so the next run loads them instead of compiling;
    ``main()`` itself (what the tests call) changes nothing. A crash inside native code (a
    segmentation fault) prints where it happened (``faulthandler``) instead of ending the
    program silently."""
    faulthandler.enable()
    enable_compilation_cache()
    return main()
