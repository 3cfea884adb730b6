"""The few quaternion (and direction) operations that run in NumPy float64 (wxyz ``(..., 4)``, as
:mod:`dancejax.motion.quat` states the convention): a rig's rest pose and bone map, a glb's
keyframes. Work this small costs microseconds in NumPy; eager JAX would compile a program
for every new shape, seconds per rig."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["arc", "conj", "mul", "rotate", "slerp", "unit", "world"]


def mul(a, b) -> np.ndarray:
    """Hamilton product ``a b`` of ``(..., 4)`` wxyz quaternions (as
    :func:`dancejax.motion.quat.mul`)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    aw, av = a[..., :1], a[..., 1:]
    bw, bv = b[..., :1], b[..., 1:]
    return np.concatenate([aw * bw - np.sum(av * bv, -1, keepdims=True),
                           aw * bv + bw * av + np.cross(av, bv)], axis=-1)


def conj(q) -> np.ndarray:
    """The conjugate (the inverse of a unit quaternion), ``(..., 4)``."""
    return np.asarray(q, np.float64) * np.array([1.0, -1.0, -1.0, -1.0])


def rotate(q, v) -> np.ndarray:
    """``v (..., 3)`` rotated by unit ``q (..., 4)`` (as :func:`dancejax.motion.quat.rotate`)."""
    q, v = np.asarray(q, np.float64), np.asarray(v, np.float64)
    u = q[..., 1:]
    t = 2.0 * np.cross(u, v)
    return v + q[..., :1] * t + np.cross(u, t)


def slerp(a, b, u):
    """Unit quaternions ``a, b (T, 4)``, fractions ``u (T,)``: the shortest-arc slerp."""
    dot = np.sum(a * b, -1)
    b = np.where(dot[:, None] < 0, -b, b)
    dot = np.abs(dot)
    theta = np.arctan2(np.linalg.norm(a - b * dot[:, None], axis=-1), dot)
    sin = np.sin(theta)
    # A guard: for nearly equal quaternions (sin ~ 0) the weights tend to (1 - u, u).
    small = sin < 1e-9
    safe = np.where(small, 1.0, sin)
    wa = np.where(small, 1 - u, np.sin((1 - u) * theta) / safe)
    wb = np.where(small, u, np.sin(u * theta) / safe)
    out = wa[:, None] * a + wb[:, None] * b
    return out / np.maximum(np.linalg.norm(out, axis=-1, keepdims=True), 1e-30)


def unit(v: np.ndarray) -> np.ndarray:
    """Vectors ``(..., 3)`` scaled to length 1 (a zero vector stays zero)."""
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 1e-12, n, 1.0)


def arc(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The shortest rotation ``(4,)`` turning direction ``a (3,)`` onto ``b (3,)``."""
    a, b = unit(a), unit(b)
    c = float(np.dot(a, b))
    if c < -1.0 + 1e-9:  # opposite: half a turn about any axis normal to a
        axis = np.cross(a, [1.0, 0, 0] if abs(a[0]) < 0.9 else [0, 1.0, 0])
        return np.concatenate([[0.0], unit(axis)])
    q = np.concatenate([[1.0 + c], np.cross(a, b)])
    return q / np.linalg.norm(q)


def world(parents: Sequence[int], local: np.ndarray) -> np.ndarray:
    """Local rotations ``(..., J, 4)`` -> world rotations ``(..., J, 4)`` (parents first)."""
    g = np.empty_like(local, dtype=np.float64)
    for j, p in enumerate(parents):
        g[..., j, :] = local[..., j, :] if p < 0 else mul(g[..., p, :], local[..., j, :])
    return g
