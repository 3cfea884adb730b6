"""What the libraries print while dancejax waits on them (Orbax saving: absl, asyncio,
tensorstore's callbacks, from any thread) caught and sent to a log, not to the terminal,
and the threads a failed library call left running waited for.

A save that fails (a full disk) fails in Orbax's threads; what they print would bury the
one line dancejax answers with. Used by the inference export (:mod:`dancejax.nn.checkpoint`)
and a run's checkpoints (:mod:`dancejax.training.checkpointer`).

The standard library only.
"""

from __future__ import annotations

import contextlib
import gc
import io
import os
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

__all__ = ["join_new_threads", "library_output"]


@contextlib.contextmanager
def library_output(log: Path | None) -> Iterator[Callable[[], None]]:
    """What the libraries print while Orbax saves (any thread, through ``sys.stderr`` or a
    handler holding the standard error stream) goes to ``log`` (appended; dropped where it
    cannot be written, or ``log`` is None), not to the terminal. Yields ``failed()``, to
    call when the save failed: the objects of the failed save are then collected before
    the terminal is given back.

    Why: a save that fails (a full disk) fails in Orbax's threads, and absl, asyncio and
    tensorstore's callbacks into Orbax's closed event loops print hundreds of lines of
    tracebacks (337 to 548 measured on a full 2 MB disk), the answer buried under them;
    asyncio's "exception was never retrieved" comes when the failed save's futures are
    collected. absl's handler holds the stream it found when it was made, so both
    ``sys.stderr`` and file descriptor 2 are redirected.
    """
    captured = io.StringIO()
    spool = _redirect_fd(2)
    terminal, sys.stderr = sys.stderr, captured
    failures = []
    try:
        yield lambda: failures.append(True)
    finally:
        try:
            if failures:
                gc.collect()
                _late_callbacks_to(log)
        finally:
            sys.stderr = terminal
            text = captured.getvalue() + (spool() if spool is not None else "")
        _append(log, text)


def _append(log: Path | None, text: str) -> None:
    if text and log is not None:
        with contextlib.suppress(OSError), open(log, "a", encoding="utf-8") as f:
            f.write(f"--- {time.strftime('%Y-%m-%d %H:%M:%S')}\n{text}")


def _late_callbacks_to(log: Path | None) -> None:
    """After a failed save, tensorstore may still call back into Orbax's event loops, closed
    by then; each call is an unraisable ``RuntimeError: Event loop is closed``, which
    Python prints as a bare traceback. From now on, those go to ``log`` (or nowhere), every
    other unraisable error to the hook there was."""
    previous = sys.unraisablehook
    if getattr(previous, "_dancejax_late_callbacks", False):
        return

    def hook(unraisable) -> None:
        e = unraisable.exc_value
        if isinstance(e, RuntimeError) and str(e) == "Event loop is closed":
            import traceback

            _append(log, "".join(traceback.format_exception(e)))
            return
        previous(unraisable)

    hook._dancejax_late_callbacks = True
    sys.unraisablehook = hook


def _redirect_fd(fd: int) -> Callable[[], str] | None:
    """Point ``fd`` at an anonymous file in memory; returns the function that points it back
    and returns what was written meanwhile (None where ``fd`` cannot be redirected)."""
    try:
        saved = os.dup(fd)
    except OSError:
        return None
    try:
        spool = os.memfd_create("dancejax-library-output") if hasattr(
            os, "memfd_create") else os.open(os.devnull, os.O_RDWR)
    except OSError:
        os.close(saved)
        return None
    for stream in (sys.__stderr__, sys.__stdout__):  # what they hold goes where it was going
        with contextlib.suppress(Exception):
            stream.flush()
    os.dup2(spool, fd)

    def restore() -> str:
        with contextlib.suppress(Exception):
            sys.__stderr__.flush()  # a handler's line still in the buffer goes to the spool
        os.dup2(saved, fd)
        os.close(saved)
        try:
            os.lseek(spool, 0, os.SEEK_SET)
            chunks = iter(lambda: os.read(spool, 1 << 16), b"")
            return b"".join(chunks).decode("utf-8", "replace")
        except OSError:
            return ""
        finally:
            os.close(spool)

    return restore


def join_new_threads(threads_before: set[threading.Thread], timeout_s: float = 60.0) -> None:
    """Wait (up to ``timeout_s`` in all) for the threads started since ``threads_before``:
    the writers of a save that failed, which go on after Orbax raised."""
    deadline = time.monotonic() + timeout_s
    for thread in set(threading.enumerate()) - threads_before:
        while True:
            try:
                thread.join(max(deadline - time.monotonic(), 0.0))
                break
            except RuntimeError as e:
                # started but not yet running: join() refuses it; try again
                if "before it is started" not in str(e) or time.monotonic() >= deadline:
                    break
                time.sleep(0.01)
            except Exception:  # noqa: BLE001 - Orbax's threads' join() raises what failed
                break          # in them: it is over
