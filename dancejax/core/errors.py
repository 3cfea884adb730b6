"""What bad input looks like to a user: one line, exit code 2, no traceback.

Every error that a user can cause (a bad file, a bad flag, a full disk) is a
:class:`DancejaxError` (each module has its own subclass: ``bvh.BvhError``,
``decode.AudioError``, ``files.DataError``, ...) or an ``OSError``; :func:`run` turns them
into ``error: <message>`` on stderr and exit code 2, and anything else (a bug) into a traceback.
``--debug`` shows the traceback of expected errors too.
"""

from __future__ import annotations

import argparse
import signal
import sys
import warnings
from collections.abc import Callable

__all__ = ["DancejaxError", "one_line", "run", "signal_message"]


class DancejaxError(Exception):
    """Base of every error a user can cause; the message names the file and the cause."""


def one_line(exc: BaseException, limit: int | None = None) -> str:
    """An exception's message as one line (white space folded; the exception type's name
    where it has none), cut to ``limit`` characters (ending in ``...``) where longer."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    if limit is not None and len(text) > limit:
        text = text[:limit - 3] + "..."
    return text


def signal_message(returncode: int) -> str | None:
    """``"SIGSEGV (segmentation fault)"`` for a child's negative return code, else None."""
    if returncode >= 0:
        return None
    try:
        sig = signal.Signals(-returncode)
    except ValueError:
        return f"signal {-returncode}"
    return f"{sig.name} ({(signal.strsignal(sig) or sig.name).lower()})"


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    print(f"warning: {message}", file=sys.stderr)


def run(command: Callable[[argparse.Namespace], int | None], args: argparse.Namespace) -> int:
    """Run ``command(args)``; expected errors become one line on stderr and exit code 2.
    Warnings (a silent song, say) are one ``warning: ...`` line each."""
    try:
        with warnings.catch_warnings():
            warnings.showwarning = _show_warning
            return int(command(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # noqa: BLE001 - sorted below
        if getattr(args, "debug", False) or not isinstance(e, (DancejaxError, OSError)):
            raise
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        print(f"error: {msg}", file=sys.stderr)
        return 2
