"""Padding, so that arrays of every length share a few compiled programs.

``jax.jit`` compiles one program per input shape: a clip of 1,001 frames after one of
1,000 would compile everything again (seconds each). The NumPy-facing wrappers of the
package pad the leading (time) axis instead, to a power of two (:func:`bucketed`) or to
fixed chunks (:func:`chunked`), and cut the padding off the result. Both are only for
functions that act on each leading index alone or causally along it, so that padding at
the end cannot change the results that are kept. :func:`pad` is the one padding rule.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

__all__ = ["bucket_size", "bucketed", "chunked", "pad"]


def bucket_size(n: int, minimum: int = 16) -> int:
    """The smallest power of two ``>= n`` and ``>= minimum``."""
    return max(minimum, 1 << max(int(n) - 1, 0).bit_length())


def pad(x, size: int, *, mode: str = "edge") -> np.ndarray:
    """``x (n, ...)`` padded along axis 0 to ``size >= n`` rows: ``"edge"`` repeats the last
    row, ``"zeros"`` appends zeros. A NumPy array (``x`` itself when ``n == size``)."""
    x = np.asarray(x)
    extra = size - x.shape[0]
    if extra < 0:
        raise ValueError(f"cannot pad {x.shape[0]} rows to {size}")
    if extra == 0:
        return x
    if mode == "zeros":
        return np.concatenate([x, np.zeros((extra, *x.shape[1:]), x.dtype)])
    if mode == "edge":
        return np.concatenate([x, np.repeat(x[-1:], extra, axis=0)])
    raise ValueError(f"unknown padding mode {mode!r}")


def bucketed(fn: Callable[..., object], *arrays, minimum: int = 16) -> np.ndarray:
    """``fn(*arrays)`` with every array edge-padded along axis 0 to :func:`bucket_size`.

    The result is cut to ``n - (size - m)`` rows, where ``m`` is its own length: ``n`` rows
    for a function that keeps the length, ``n - 1`` for one of frame differences.
    """
    n = np.shape(arrays[0])[0]
    size = bucket_size(n, minimum)
    out = np.asarray(fn(*(pad(a, size) for a in arrays)))
    return out[:out.shape[0] - (size - n)]


MAX_ROWS = 1 << 20  # rows of one compiled call of a row-wise function (rowwise)


def rowwise(fn: Callable[..., object], *arrays, max_rows: int = MAX_ROWS) -> np.ndarray:
    """:func:`bucketed` for ``n <= max_rows`` rows, else :func:`chunked` by ``max_rows``:
    memory bounded whatever ``n`` (a 1-hour dance's 4.6 M joint rotations would otherwise
    be one 8.4 M-row call with its temporaries). Only for a ``fn`` that treats every row
    on its own (``fn(x)[i]`` depends on ``x[i]`` alone), where the split cannot show."""
    n = np.shape(arrays[0])[0]
    if n <= max_rows:
        return bucketed(fn, *arrays)
    return chunked(fn, *arrays, chunk=max_rows)


def chunked(fn: Callable[..., object], *arrays, chunk: int) -> np.ndarray:
    """``fn`` over ``chunk`` rows at a time (the last chunk edge-padded), concatenated: one
    compiled shape for every length. ``fn`` must keep the length of axis 0."""
    n = np.shape(arrays[0])[0]
    parts = []
    for start in range(0, n, chunk):
        pieces = [np.asarray(a)[start:start + chunk] for a in arrays]
        kept = pieces[0].shape[0]
        parts.append(np.asarray(fn(*(pad(p, chunk) for p in pieces)))[:kept])
    return np.concatenate(parts) if parts else np.asarray(fn(*arrays))
