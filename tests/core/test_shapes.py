"""dancejax.core.shapes: padding that lets every length share a few compiled programs."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dancejax.core import shapes


def test_bucket_size_and_pad():
    assert [shapes.bucket_size(n) for n in (0, 1, 16, 17, 100)] == [16, 16, 16, 32, 128]
    x = np.arange(6.0).reshape(3, 2)
    np.testing.assert_array_equal(shapes.pad(x, 5)[3:], [[4, 5], [4, 5]])
    np.testing.assert_array_equal(shapes.pad(x, 4, mode="zeros")[3], [0, 0])
    assert shapes.pad(x, 3) is x
    with pytest.raises(ValueError):
        shapes.pad(x, 2)
    with pytest.raises(ValueError, match="mode"):
        shapes.pad(x, 4, mode="wrap")


@pytest.mark.parametrize("n", [1, 5, 16, 17, 40])
def test_bucketed_cuts_what_it_padded(n):
    x = np.random.default_rng(n).normal(size=(n, 3)).astype(np.float32)
    same = jax.jit(lambda a: a * 2.0)
    diff = jax.jit(lambda a: jnp.diff(a, axis=0))
    np.testing.assert_allclose(shapes.bucketed(same, x), x * 2.0)
    np.testing.assert_allclose(shapes.bucketed(diff, x), np.diff(x, axis=0))


def test_bucketed_and_chunked_compile_a_few_shapes():
    calls = []
    fn = jax.jit(lambda a, b: a + b)

    def counted(a, b):
        calls.append(a.shape)
        return fn(a, b)

    for n in (3, 9, 15, 16):
        shapes.bucketed(counted, np.ones((n, 2)), np.ones((n, 2)))
    assert set(calls) == {(16, 2)}
    calls.clear()
    out = shapes.chunked(counted, np.arange(10.0)[:, None], np.ones((10, 1)), chunk=4)
    np.testing.assert_array_equal(out[:, 0], np.arange(10.0) + 1)
    assert calls == [(4, 1)] * 3
