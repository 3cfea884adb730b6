"""The settings every way of dancing checks, checked one way: the seed, the temperature,
the chunk size (:func:`check_seed`, :func:`check_temperature`, :func:`check_chunk_size`),
and :class:`SampleError`, what a dance that cannot start says (a bad setting, output path,
genre or song). ``sample.py``, the live :class:`dancejax.dancing.dancer.Dancer` and the
generation loop all call these; each names the bad value in one line.
"""

from __future__ import annotations

import math

from dancejax.core.errors import DancejaxError

__all__ = ["SampleError", "check_chunk_size", "check_seed", "check_temperature"]


class SampleError(DancejaxError, ValueError):
    """A dance cannot start or go on: a bad output path, setting, genre or song."""


def check_seed(seed) -> int:
    """``seed``, an int in [0, 2**31) (what ``jax.random.key`` and the seed pose take);
    SampleError otherwise."""
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**31:
        raise SampleError(f"seed must be an integer in [0, 2**31), got {seed!r}")
    return seed


def check_temperature(temperature) -> float:
    """``temperature`` as a float, a finite number >= 0 (a sampling model's noise: 0 is its
    most likely dance); SampleError otherwise."""
    if not (isinstance(temperature, (int, float)) and math.isfinite(temperature)
            and temperature >= 0):
        raise SampleError(f"temperature must be a number >= 0, got {temperature!r}")
    return float(temperature)


def check_chunk_size(chunk_size) -> int:
    """``chunk_size``, a positive int (frames per compiled scan); SampleError otherwise."""
    if isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size < 1:
        raise SampleError(f"chunk_size must be a positive int, got {chunk_size!r}")
    return chunk_size
