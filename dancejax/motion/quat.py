"""Quaternions in pure ``jax.numpy``.

Convention, stated once for the whole package:

* A quaternion is ``wxyz`` (scalar first), an array of shape ``(..., 4)``, of unit norm.
  ``q`` and ``-q`` are the same rotation. ``q`` maps body-frame vectors to the world
  frame: ``rotate(q, v) = q · (0, v) · q̄``, and ``mul(a, b)`` is "first ``b``, then ``a``"
  (``to_matrix(mul(a, b)) == to_matrix(a) @ to_matrix(b)``).
* Rotation vectors (``exp``/``log``, angular velocity) are ``(..., 3)``: angle (radians)
  times unit axis.
* Euler angles are in **degrees**, ``(..., 3)``, intrinsic, in BVH channel order:
  ``angles[..., i]`` is the angle about axis ``order[i]`` and
  ``R = R_{order[0]} @ R_{order[1]} @ R_{order[2]}``; a BVH joint whose channels read
  ``Zrotation Xrotation Yrotation`` has order ``"ZXY"``. This is scipy's uppercase
  (intrinsic) convention: ``Rotation.from_euler(order, angles, degrees=True)``.

Every function accepts arbitrary leading batch shapes (broadcasting where two arguments
meet), NumPy or JAX arrays, and works under ``jax.jit`` and ``jax.grad``. Every division,
square root and arctangent has a NaN-safe branch ("double ``where``": the unsafe input is
replaced *before* the operation, so neither the value nor the gradient of the branch that
is thrown away can be NaN), and ``tests/motion/test_quat.py`` differentiates through each
singular point.

One concept, quaternion math (wxyz, as :mod:`dancejax` states it), so one module despite
its length; :mod:`dancejax.motion.npquat` has the few operations in NumPy.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

__all__ = [
    "EULER_ORDERS",
    "angular_velocity",
    "conj",
    "exp",
    "from_axis_angle",
    "from_euler",
    "from_matrix",
    "geodesic_angle",
    "identity",
    "inv",
    "log",
    "make_continuous",
    "mul",
    "normalize",
    "rotate",
    "slerp",
    "to_euler",
    "to_matrix",
]

EULER_ORDERS = (
    "XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX",  # Tait-Bryan
    "XYX", "XZX", "YXY", "YZY", "ZXZ", "ZYZ",  # proper Euler
)  # fmt: skip
_AXIS_INDEX = {"X": 0, "Y": 1, "Z": 2}

# Below these squared sizes the closed forms switch to Taylor series. The series carry
# enough terms that their remainder is below float64 precision, so one constant serves
# float32 and float64.
_SMALL_ANGLE_SQ = 1e-6  # theta^2 in exp; (|v|/w)^2 in log
_SLERP_SMALL_SQ = 1e-8  # |q0 - q1|^2, i.e. 4-D angle below ~1e-4 rad: nlerp is exact enough
# Euler gimbal lock: the middle angle within this many radians of its singular value.
_GIMBAL_TOL = 1e-6


# --------------------------------------------------------------------------- helpers


def _as_float(x) -> jax.Array:
    """``x`` as a JAX array of an inexact dtype (ints become the default float)."""
    x = jnp.asarray(x)
    if not jnp.issubdtype(x.dtype, jnp.inexact):
        x = x.astype(jnp.result_type(float))
    return x


def _check_last(x: jax.Array, size: int, name: str) -> None:
    if x.ndim < 1 or x.shape[-1] != size:
        raise ValueError(f"{name} must have shape (..., {size}), got {x.shape}")


def _safe_sqrt(x: jax.Array) -> jax.Array:
    """``sqrt(x)`` for ``x >= 0`` whose gradient at ``x == 0`` is 0 instead of inf/NaN."""
    positive = x > 0
    # NaN-safe: sqrt'(0) = inf; feed 1 to the discarded branch so its gradient stays finite.
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, x, 1.0)), 0.0)


def _dot(a: jax.Array, b: jax.Array) -> jax.Array:
    return jnp.sum(a * b, axis=-1)


def _positive_w(q: jax.Array) -> jax.Array:
    """``q`` or ``-q``, whichever has ``w >= 0`` (the same rotation)."""
    return jnp.where(q[..., :1] < 0, -q, q)


def _time_axis(ndim: int, axis: int) -> int:
    """Validate a time axis of a ``(..., 4)`` array; return it as a non-negative int."""
    if ndim < 2:
        raise ValueError(f"a time series of quaternions needs ndim >= 2, got ndim={ndim}")
    ax = axis + ndim if axis < 0 else axis
    if not 0 <= ax < ndim - 1:
        raise ValueError(
            f"axis={axis} is not a time axis of an array with ndim={ndim} "
            "(the last axis holds the quaternion)"
        )
    return ax


def _check_order(order) -> str:
    if not isinstance(order, str) or order not in EULER_ORDERS:
        hint = ""
        if isinstance(order, str) and order.upper() in EULER_ORDERS:
            hint = " (dancejax orders are intrinsic and uppercase, as in BVH channels)"
        raise ValueError(f"Euler order must be one of {EULER_ORDERS}, got {order!r}{hint}")
    return order


# --------------------------------------------------------------------------- algebra


def identity(shape: tuple[int, ...] | int = ()) -> jax.Array:
    """Identity quaternions ``(1, 0, 0, 0)`` of shape ``(*shape, 4)``."""
    shape = (shape,) if isinstance(shape, int) else tuple(shape)
    return jnp.zeros((*shape, 4)).at[..., 0].set(1.0)


def mul(a, b) -> jax.Array:
    """Hamilton product ``a · b``: rotate by ``b``, then by ``a``.

    Args:
      a: ``(..., 4)``.
      b: ``(..., 4)``, batch shape broadcastable with ``a``'s.

    Returns:
      ``(..., 4)``, the broadcast batch shape.
    """
    a, b = _as_float(a), _as_float(b)
    _check_last(a, 4, "a")
    _check_last(b, 4, "b")
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return jnp.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def conj(q) -> jax.Array:
    """Conjugate ``(w, -x, -y, -z)``: the inverse rotation of a unit quaternion.

    ``(..., 4) -> (..., 4)``.
    """
    q = _as_float(q)
    _check_last(q, 4, "q")
    return q * jnp.array([1.0, -1.0, -1.0, -1.0], dtype=q.dtype)


def inv(q) -> jax.Array:
    """Multiplicative inverse ``conj(q) / |q|^2``, for quaternions of any norm.

    ``(..., 4) -> (..., 4)``. The zero quaternion has no inverse; it maps to zero (with
    finite gradients) instead of to inf/NaN.
    """
    q = _as_float(q)
    _check_last(q, 4, "q")
    n2 = _dot(q, q)[..., None]
    ok = n2 > 0
    # NaN-safe division: the zero quaternion divides by 1 in the discarded branch.
    return jnp.where(ok, conj(q) / jnp.where(ok, n2, 1.0), 0.0)


def normalize(q, eps: float = 1e-12) -> jax.Array:
    """Unit quaternion ``q / |q|``; a quaternion with ``|q| <= eps`` becomes the identity.

    ``(..., 4) -> (..., 4)``. Gradients are finite everywhere (zero at the zero quaternion).
    """
    q = _as_float(q)
    _check_last(q, 4, "q")
    n2 = _dot(q, q)[..., None]
    ok = n2 > eps * eps  # compare squares: no sqrt at 0
    # NaN-safe rsqrt: the discarded branch sees 1, never 0.
    unit = q * jax.lax.rsqrt(jnp.where(ok, n2, 1.0))
    return jnp.where(ok, unit, identity().astype(q.dtype))


def rotate(q, v) -> jax.Array:
    """Rotate vectors ``v`` by unit quaternions ``q`` (``q · (0, v) · q̄``).

    Args:
      q: ``(..., 4)`` unit quaternions.
      v: ``(..., 3)``, batch shape broadcastable with ``q``'s.

    Returns:
      ``(..., 3)``, equal to ``to_matrix(q) @ v``.
    """
    q, v = _as_float(q), _as_float(v)
    _check_last(q, 4, "q")
    _check_last(v, 3, "v")
    w, u = q[..., :1], q[..., 1:]
    t = 2.0 * jnp.cross(u, v)
    return v + w * t + jnp.cross(u, t)


def to_matrix(q) -> jax.Array:
    """Rotation matrices of unit quaternions. ``(..., 4) -> (..., 3, 3)``."""
    q = _as_float(q)
    _check_last(q, 4, "q")
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    rows = [
        [1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy)],
        [2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx)],
        [2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy)],
    ]
    return jnp.stack([jnp.stack(r, axis=-1) for r in rows], axis=-2)


def from_matrix(m) -> jax.Array:
    """Unit quaternions (``w >= 0``) of rotation matrices. ``(..., 3, 3) -> (..., 4)``.

    Shepperd's method: of the four ways to read the quaternion off the matrix, use the
    one whose leading component is largest (by ``trace, m00, m11, m22``), so nothing is
    ever divided by a small number. Nearly-orthogonal input gives the nearest-ish unit
    quaternion (the result is normalized).
    """
    m = _as_float(m)
    if m.ndim < 2 or m.shape[-2:] != (3, 3):
        raise ValueError(f"m must have shape (..., 3, 3), got {m.shape}")
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    trace = m00 + m11 + m22
    # Each candidate is 4 * c * q, with c the component that candidate assumes largest.
    cands = jnp.stack(
        [
            jnp.stack([1 + trace, m21 - m12, m02 - m20, m10 - m01], axis=-1),
            jnp.stack([m21 - m12, 1 + m00 - m11 - m22, m01 + m10, m02 + m20], axis=-1),
            jnp.stack([m02 - m20, m01 + m10, 1 - m00 + m11 - m22, m12 + m21], axis=-1),
            jnp.stack([m10 - m01, m02 + m20, m12 + m21, 1 - m00 - m11 + m22], axis=-1),
        ],
        axis=-2,
    )  # (..., 4 candidates, 4)
    choice = jnp.argmax(jnp.stack([trace, m00, m11, m22], axis=-1), axis=-1)
    q = jnp.take_along_axis(cands, choice[..., None, None], axis=-2)[..., 0, :]
    # The chosen candidate has norm 4|c| >= 2 for a rotation matrix; normalize() is
    # still the NaN-safe division should m be garbage (e.g. all zeros).
    return _positive_w(normalize(q))


# --------------------------------------------------------------------------- exp / log


def exp(rotvec) -> jax.Array:
    """Quaternion of a rotation vector (angle · axis, radians). ``(..., 3) -> (..., 4)``.

    ``exp(v) = (cos(|v|/2), sin(|v|/2) · v / |v|)``; a Taylor series near ``v = 0``
    keeps the value and gradient exact at the identity.
    """
    v = _as_float(rotvec)
    _check_last(v, 3, "rotvec")
    theta2 = _dot(v, v)[..., None]
    small = theta2 < _SMALL_ANGLE_SQ
    # NaN-safe: sqrt and the division by theta see 1 in the discarded (small) branch.
    theta = jnp.sqrt(jnp.where(small, 1.0, theta2))
    half = 0.5 * theta
    real = jnp.where(small, 1.0 - theta2 / 8.0 + theta2 * theta2 / 384.0, jnp.cos(half))
    imag = jnp.where(
        small, 0.5 - theta2 / 48.0 + theta2 * theta2 / 3840.0, jnp.sin(half) / theta
    )
    return jnp.concatenate([real, imag * v], axis=-1)


def log(q) -> jax.Array:
    """Rotation vector (angle · axis) of quaternions. ``(..., 4) -> (..., 3)``.

    ``q`` is first put in the ``w >= 0`` hemisphere, so the angle is in ``[0, π]`` and
    ``q``, ``-q`` give the same vector. The angle is ``2·atan2(|v|, w)`` (well
    conditioned everywhere, unlike ``2·arccos(w)``); a Taylor series near the identity
    keeps the gradient finite there, and at ``π`` (``w = 0``) nothing is singular.
    Any non-zero scale of ``q`` gives the same result; the zero quaternion gives zero.
    """
    q = _positive_w(_as_float(q))
    _check_last(q, 4, "q")
    w, vec = q[..., :1], q[..., 1:]
    n2 = _dot(vec, vec)[..., None]
    w2 = w * w
    small = n2 <= _SMALL_ANGLE_SQ * w2  # (|v|/w)^2 small; also true for the zero quaternion
    # NaN-safe: 1/w in the series sees 1 where w is 0 (zero quaternion or discarded branch);
    # sqrt and /|v| see 1 in the small branch.
    w_safe = jnp.where(small & (w > 0), w, 1.0)
    r2 = n2 / (w_safe * w_safe)
    series = (2.0 / w_safe) * (1.0 - r2 / 3.0 + r2 * r2 / 5.0)  # 2·atan(r)/r / w
    norm = jnp.sqrt(jnp.where(small, 1.0, n2))
    closed = 2.0 * jnp.arctan2(norm, w) / norm  # arctan2(>0, w>=0): never (0, 0)
    return jnp.where(small, series, closed) * vec


def from_axis_angle(axis, angle_rad) -> jax.Array:
    """Rotation by ``angle_rad`` about ``axis``.

    Args:
      axis: ``(..., 3)``, any non-zero length (normalized here); a zero axis gives the
        identity.
      angle_rad: ``(...)`` radians, broadcastable with ``axis``'s batch shape.

    Returns:
      ``(..., 4)``.
    """
    axis, angle = _as_float(axis), _as_float(angle_rad)
    _check_last(axis, 3, "axis")
    n2 = _dot(axis, axis)[..., None]
    ok = n2 > 0
    # NaN-safe rsqrt: a zero axis sees 1; its half-angle is forced to 0 (identity).
    unit = axis * jax.lax.rsqrt(jnp.where(ok, n2, 1.0))
    half = jnp.where(ok, 0.5 * angle[..., None], 0.0)
    return jnp.concatenate([jnp.cos(half), jnp.sin(half) * unit], axis=-1)


# --------------------------------------------------------------------------- interpolation


def slerp(q0, q1, t) -> jax.Array:
    """Spherical linear interpolation along the shortest path.

    Args:
      q0: ``(..., 4)`` unit quaternions (``t = 0``).
      q1: ``(..., 4)`` unit quaternions (``t = 1``); flipped to ``q0``'s hemisphere.
      t: ``(...)``, broadcastable with the batch shape; values outside ``[0, 1]``
        extrapolate.

    Returns:
      ``(..., 4)`` unit quaternions. When ``q0 ≈ q1`` (4-D angle below ~1e-4 rad) it falls
      back to normalized linear interpolation, which is exact there to float precision.
    """
    q0, q1, t = _as_float(q0), _as_float(q1), _as_float(t)
    _check_last(q0, 4, "q0")
    _check_last(q1, 4, "q1")
    t = t[..., None]
    q1 = jnp.where(_dot(q0, q1)[..., None] < 0, -q1, q1)
    diff = q0 - q1
    diff2 = _dot(diff, diff)[..., None]
    small = diff2 < _SLERP_SMALL_SQ
    # Half of the 4-D angle is atan2(|q0 - q1|, |q0 + q1|): accurate at every angle,
    # unlike arccos(dot). NaN-safe: the small branch feeds sqrt(1); |q0 + q1| >= sqrt(2)
    # after the hemisphere flip, so that sqrt is never at 0 (safe_sqrt all the same).
    dist = jnp.sqrt(jnp.where(small, 1.0, diff2))
    total = _safe_sqrt(_dot(q0 + q1, q0 + q1)[..., None])
    phi = 2.0 * jnp.arctan2(dist, total)  # (0, π/2] off the small branch
    # NaN-safe division: sin(phi) >= sin(~1e-4) off the small branch, and 1 on it.
    sin_phi = jnp.where(small, 1.0, jnp.sin(phi))
    spherical = (jnp.sin((1.0 - t) * phi) * q0 + jnp.sin(t * phi) * q1) / sin_phi
    linear = normalize((1.0 - t) * q0 + t * q1)
    return jnp.where(small, linear, spherical)


# --------------------------------------------------------------------------- Euler angles


def _elementary(axis: int, half: jax.Array) -> jax.Array:
    zero = jnp.zeros_like(half)
    comps = [jnp.cos(half), zero, zero, zero]
    comps[axis + 1] = jnp.sin(half)
    return jnp.stack(comps, axis=-1)


def from_euler(angles_deg, order: str) -> jax.Array:
    """Quaternions of intrinsic Euler angles in degrees (BVH semantics).

    Args:
      angles_deg: ``(..., 3)``; ``angles_deg[..., i]`` is the angle about ``order[i]``.
      order: one of :data:`EULER_ORDERS` (uppercase, e.g. ``"ZXY"``).

    Returns:
      ``(..., 4)``: ``q_{order[0]}(a0) · q_{order[1]}(a1) · q_{order[2]}(a2)``, i.e.
      ``R = R_{order[0]} R_{order[1]} R_{order[2]}``; equal (up to sign) to scipy's
      ``Rotation.from_euler(order, angles_deg, degrees=True)``.

    Raises:
      ValueError: for any other order (including lowercase, which scipy reads as
        extrinsic).
    """
    order = _check_order(order)
    angles = _as_float(angles_deg)
    _check_last(angles, 3, "angles_deg")
    half = 0.5 * jnp.deg2rad(angles)
    q0, q1, q2 = (_elementary(_AXIS_INDEX[c], half[..., i]) for i, c in enumerate(order))
    return mul(mul(q0, q1), q2)


def to_euler(q, order: str) -> jax.Array:
    """Intrinsic Euler angles in degrees, the inverse of :func:`from_euler`.

    Args:
      q: ``(..., 4)`` quaternions (any non-zero scale; ``q`` and ``-q`` agree).
      order: one of :data:`EULER_ORDERS`.

    Returns:
      ``(..., 3)`` degrees in ``[-180, 180)``, ``[..., i]`` about ``order[i]``; the
      middle angle is in ``[-90, 90]`` for Tait-Bryan orders and ``[0, 180]`` (with 180
      written as -180) for proper Euler orders. Equal to scipy's
      ``Rotation.as_euler(order, degrees=True)`` away from gimbal lock. At gimbal lock
      (middle angle within ~1e-6 rad of its singular value) the third angle is set to 0
      and the first carries the whole rotation, as scipy does; values and gradients stay
      finite and ``from_euler(to_euler(q))`` is always ``±q``.

    Raises:
      ValueError: for an order not in :data:`EULER_ORDERS`.

    Method: Bernardes & Viollet (2022), "Quaternion to Euler angles conversion: a direct,
    general and computationally efficient method", as in scipy's ``as_euler``. The
    quaternion is permuted (and, for Tait-Bryan orders, rotated by 45°) into
    ``(a, b, c, d)``; then ``middle = 2·atan2(|(c, d)|, |(a, b)|)`` and, with
    ``s = atan2(b, a)``, ``d' = atan2(d, c)``: ``first = s + d'``, ``third = s - d'``
    (``first`` times the permutation's sign for Tait-Bryan orders).
    """
    order = _check_order(order)
    q = _as_float(q)
    _check_last(q, 4, "q")
    # scipy's algorithm is written for extrinsic sequences; intrinsic = reversed extrinsic.
    i, j, k = (_AXIS_INDEX[c] for c in reversed(order))
    proper = i == k
    if proper:
        k = 3 - i - j
    sign = (i - j) * (j - k) * (k - i) // 2  # +1 for an even permutation of xyz, else -1
    w, qi, qj, qk = q[..., 0], q[..., i + 1], q[..., j + 1], sign * q[..., k + 1]
    if proper:
        a, b, c, d = w, qi, qj, qk
    else:
        a, b, c, d = w - qj, qi + qk, qj + w, qk - qi
    ab2 = a * a + b * b
    cd2 = c * c + d * d
    # |(a,b)|^2 + |(c,d)|^2 is |q|^2 (proper) or 2|q|^2 (Tait-Bryan): never both zero.
    # NaN-safe: sqrt at 0 (exact gimbal lock) has zero gradient via _safe_sqrt.
    middle = 2.0 * jnp.arctan2(_safe_sqrt(cd2), _safe_sqrt(ab2))
    tan2 = math.tan(0.5 * _GIMBAL_TOL) ** 2
    lock_0 = cd2 <= tan2 * ab2  # middle ≈ 0: only first + third is defined
    lock_pi = ab2 <= tan2 * cd2  # middle ≈ π: only first - third is defined
    # NaN-safe atan2: at a lock one of (a, b), (c, d) is ~(0, 0), where atan2 has a NaN
    # gradient; that pair is unused there, so feed it (1, 0).
    half_sum = jnp.arctan2(jnp.where(lock_pi, 0.0, b), jnp.where(lock_pi, 1.0, a))
    half_diff = jnp.arctan2(jnp.where(lock_0, 0.0, d), jnp.where(lock_0, 1.0, c))
    first = jnp.where(
        lock_0, 2.0 * half_sum, jnp.where(lock_pi, 2.0 * half_diff, half_sum + half_diff)
    )
    third = jnp.where(lock_0 | lock_pi, 0.0, half_sum - half_diff)
    if not proper:
        first = sign * first
        middle = middle - 0.5 * math.pi
    angles = jnp.stack([first, middle, third], axis=-1)
    angles = jnp.remainder(angles + math.pi, 2.0 * math.pi) - math.pi
    return jnp.rad2deg(angles)


# --------------------------------------------------------------------------- time series


def angular_velocity(q, dt, *, axis: int = 0, exact: bool = False) -> jax.Array:
    """World-frame angular velocity (rad/s) between consecutive frames.

    With ``Δq = q[t+1] · q̄[t]`` (the rotation taking frame ``t`` to ``t+1``, expressed in
    the world frame) taken in the ``w >= 0`` hemisphere (the shortest rotation, so a
    sign flip of ``q`` between frames does not matter):

    * ``exact=False`` (the thesis form): ``ω = 2·vec(Δq) / dt``. This is the finite
      difference of ``ω = 2·q̇·q̄``; it equals ``2·sin(θ/2)/dt · axis`` for a step of
      angle ``θ``, i.e. the true ``θ/dt`` to first order (relative error ``θ²/24``).
    * ``exact=True``: ``ω = log(Δq) / dt``, the rotation vector of the step over ``dt``:
      exact for a constant-rate rotation for any step below ``π``.

    Args:
      q: ``(..., T, ..., 4)`` unit quaternions with time along ``axis`` (not the last).
      dt: seconds between frames, a positive scalar (or broadcastable to the output).
      axis: the time axis of ``q``.
      exact: choose the form above.

    Returns:
      Same shape as ``q`` with length ``T - 1`` along ``axis`` and the last axis 3; e.g.
      ``(T, J, 4), axis=0 -> (T-1, J, 3)``; ``(B, T, J, 4), axis=1 -> (B, T-1, J, 3)``.
      Gradients are finite when ``Δq`` is the identity (both forms).
    """
    q = _as_float(q)
    _check_last(q, 4, "q")
    ax = _time_axis(q.ndim, axis)
    nxt = jax.lax.slice_in_dim(q, 1, None, axis=ax)
    prv = jax.lax.slice_in_dim(q, 0, q.shape[ax] - 1, axis=ax)
    dq = _positive_w(mul(nxt, conj(prv)))
    rotvec = log(dq) if exact else 2.0 * dq[..., 1:]
    return rotvec / dt  # dt > 0 is the caller's contract: no branch


def make_continuous(q, *, axis: int = 0) -> jax.Array:
    """Flip signs along time so each quaternion is in its predecessor's hemisphere.

    ``q'[t] = s[t] · q[t]`` with ``s[0] = 1`` and ``s[t] = s[t-1] · sign(q[t] · q[t-1])``
    (a dot of 0 counts as +1); then ``q'[t] · q'[t-1] >= 0`` for every ``t`` and every
    rotation is unchanged. This removes the "hip flips 180° between frames" artefact of
    per-frame Euler→quaternion conversion before quaternions are learned or interpolated.

    Args:
      q: ``(..., T, ..., 4)`` quaternions with time along ``axis`` (not the last).
      axis: the time axis.

    Returns:
      The same shape as ``q``.
    """
    q = _as_float(q)
    _check_last(q, 4, "q")
    ax = _time_axis(q.ndim, axis)
    nxt = jax.lax.slice_in_dim(q, 1, None, axis=ax)
    prv = jax.lax.slice_in_dim(q, 0, q.shape[ax] - 1, axis=ax)
    flips = (_dot(nxt, prv) < 0).astype(jnp.int32)  # (..., T-1, ...) time at ax
    # The product of ±1 signs is a parity: count flips so far instead of multiplying.
    parity = jnp.cumsum(flips, axis=ax) % 2
    pad = [(0, 0)] * parity.ndim
    pad[ax] = (1, 0)  # frame 0 keeps its sign
    parity = jnp.pad(parity, pad)
    signs = (1 - 2 * parity).astype(q.dtype)[..., None]
    return q * signs


# --------------------------------------------------------------------------- distances


def geodesic_angle(a, b) -> jax.Array:
    """Angle in radians, in ``[0, π]``, of the rotation between ``a`` and ``b``.

    Args:
      a: ``(..., 4)`` unit quaternions.
      b: ``(..., 4)``, batch shape broadcastable with ``a``'s.

    Returns:
      ``(...)``. Sign-invariant (``a`` and ``-a`` are the same rotation); computed as
      ``2·atan2(|vec(ā·b)|, |w(ā·b)|)``, accurate at every angle. The gradient at
      ``a == b`` is finite (zero: the minimum of the cone).
    """
    r = mul(conj(a), b)
    # NaN-safe: |vec| at 0 (a == b) via _safe_sqrt; atan2's arguments are never both 0
    # for unit inputs (|vec|^2 + w^2 = 1).
    vec_norm = _safe_sqrt(_dot(r[..., 1:], r[..., 1:]))
    return 2.0 * jnp.arctan2(vec_norm, jnp.abs(r[..., 0]))
