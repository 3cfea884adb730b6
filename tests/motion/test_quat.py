"""Tests for dancejax.motion.quat: properties over batch shapes, scipy parity, singular gradients.

Every property test runs the function under test eagerly and under ``jax.jit`` (the
``tf`` parameter). Batch shapes are drawn from ``()``, ``(5,)`` and ``(3, 1, 2)`` only, so
that each function compiles a handful of times; reference computations that are not
under test go through cached ``jax.jit`` wrappers (``J``), because eager JAX compiles
every primitive once per shape and that, not arithmetic, is what costs time here.
Tolerances are for float32 (JAX's default).
"""

from __future__ import annotations

import functools
import warnings

import hypothesis.extra.numpy as hnp
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from jax.test_util import check_grads
from scipy.spatial.transform import Rotation

from dancejax.motion import quat

SHAPES = [(), (5,), (3, 1, 2)]
SETTINGS = settings(max_examples=10, deadline=None)
ATOL = 2e-5  # unit-scale float32 values after a few operations
DEG_ATOL = 2e-2  # degrees (float32 atan2 on values near a lock loses a few digits)


def _eager(f, static_argnames=()):
    return f


@functools.cache
def _jit(f, static_argnames=()):
    # Cached so each test reuses one jitted wrapper (compiles once per shape).
    return jax.jit(f, static_argnames=static_argnames)


TRANSFORMS = pytest.mark.parametrize("tf", [_eager, _jit], ids=["eager", "jit"])

# Jitted reference helpers (not the code under test in the test that uses them).
J_MUL = _jit(quat.mul)
J_CONJ = _jit(quat.conj)
J_EXP = _jit(quat.exp)
J_FROM_EULER = _jit(quat.from_euler, static_argnames=("order",))
J_GEO = _jit(quat.geodesic_angle)


# --------------------------------------------------------------------------- strategies


def _floats(lo=-1.0, hi=1.0):
    return st.floats(lo, hi, width=32, allow_nan=False, allow_infinity=False)


@st.composite
def raw_quats(draw, shape=None):
    """Non-unit quaternions ``(*shape, 4)`` with norms in (0.1, 2]."""
    shape = draw(st.sampled_from(SHAPES)) if shape is None else shape
    q = draw(hnp.arrays(np.float32, (*shape, 4), elements=_floats(), fill=st.nothing()))
    assume(np.all(np.linalg.norm(q, axis=-1) > 0.1))  # reject near-zero norms
    return q


@st.composite
def quats(draw, shape=None):
    """Unit quaternions ``(*shape, 4)`` (float32)."""
    q = draw(raw_quats(shape))
    return (q / np.linalg.norm(q, axis=-1, keepdims=True)).astype(np.float32)


@st.composite
def shape_and(draw, n):
    """A batch shape and ``n`` unit quaternion arrays of that shape."""
    shape = draw(st.sampled_from(SHAPES))
    return shape, [draw(quats(shape)) for _ in range(n)]


def vecs(shape, lo=-1.0, hi=1.0):
    """Float32 vectors ``(*shape, 3)`` with entries in ``[lo, hi]`` (exact float32 bounds)."""
    return hnp.arrays(np.float32, (*shape, 3), elements=_floats(lo, hi), fill=st.nothing())


def per_shape(fn):
    """A strategy: draw a batch shape, then ``fn(shape)``."""
    return st.sampled_from(SHAPES).flatmap(fn)


# --------------------------------------------------------------------------- helpers


def assert_same_rotation(a, b, atol=ATOL):
    """``a == ±b`` elementwise over the batch: |<a, b>| == 1 for unit quaternions."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    np.testing.assert_allclose(np.abs(np.sum(a * b, axis=-1)), 1.0, atol=atol)


def to_scipy(q):
    q = np.asarray(q, np.float64).reshape(-1, 4)
    return Rotation.from_quat(q[:, [1, 2, 3, 0]])


def from_scipy(r, shape):
    return r.as_quat()[:, [3, 0, 1, 2]].reshape(*shape, 4)


def wrap_deg(x):
    return (np.asarray(x, np.float64) + 180.0) % 360.0 - 180.0


def gimbal_lock_middles(order):
    """Middle angles (degrees) at which ``order`` is in gimbal lock."""
    return (0.0, 180.0) if order[0] == order[2] else (90.0, -90.0)


def batched_grads(f, *points, exact=(), offset=0.05):
    """``jax.grad`` of scalar ``f`` at each row of ``points``, checked two ways.

    1. At the rows themselves (singular points: identity, 180° turns, zero, gimbal lock),
       value and gradient are finite: the NaN guards hold (one jit, float32).
    2. Against central finite differences (``jax.test_util.check_grads``, float64), at
       each row moved by a small fixed offset (there ``f`` is smooth, and the gradient must
       be right, not only finite), and at the rows ``exact`` themselves: the singular
       points where ``f`` is smooth (a Taylor-series branch, say), so the guard's branch
       must give the true derivative.

    Returns the float32 gradients at the rows, one array per argument.
    """
    argnums = tuple(range(len(points)))
    val, g = jax.jit(jax.vmap(jax.value_and_grad(f, argnums=argnums)))(*points)
    assert np.all(np.isfinite(np.asarray(val))), val
    for gi in g:
        assert np.all(np.isfinite(np.asarray(gi))), gi
    rng = np.random.default_rng(7)
    moves = [offset * rng.standard_normal(np.shape(p)) for p in points]
    with jax.enable_x64(True):
        for i in range(len(points[0])):
            rows = [(np.asarray(p[i], np.float64), m[i]) for p, m in zip(points, moves)]
            for at, args in (("near", [r + d for r, d in rows]),
                             ("at", [r for r, _ in rows] if i in exact else None)):
                if args is not None:
                    try:
                        check_grads(f, args, order=1, modes=("rev",), eps=1e-6,
                                    atol=1e-5, rtol=1e-5)
                    except AssertionError as e:
                        raise AssertionError(f"gradient {at} row {i}: {e}") from None
    return [np.asarray(gi) for gi in g]


# --------------------------------------------------------------------------- algebra


def test_identity_shapes():
    assert quat.identity().shape == (4,)
    assert quat.identity((3, 2)).shape == (3, 2, 4)
    assert quat.identity(5).shape == (5, 4)
    np.testing.assert_array_equal(quat.identity((2,)), [[1, 0, 0, 0], [1, 0, 0, 0]])


@TRANSFORMS
@SETTINGS
@given(shape_and(3))
def test_mul_associative(tf, data):
    _, (a, b, c) = data
    mul = tf(quat.mul)
    np.testing.assert_allclose(mul(mul(a, b), c), mul(a, mul(b, c)), atol=ATOL)


@TRANSFORMS
@SETTINGS
@given(quats())
def test_mul_conj_is_identity(tf, q):
    out = tf(quat.mul)(q, tf(quat.conj)(q))
    np.testing.assert_allclose(out, quat.identity(q.shape[:-1]), atol=ATOL)


@TRANSFORMS
@SETTINGS
@given(raw_quats())
def test_inv_of_any_norm(tf, q):
    out = J_MUL(q, tf(quat.inv)(q))
    np.testing.assert_allclose(out, quat.identity(q.shape[:-1]), atol=1e-4)


@TRANSFORMS
@SETTINGS
@given(per_shape(lambda s: st.tuples(raw_quats(s), raw_quats(s))))
def test_mul_norm_is_multiplicative(tf, ab):
    a, b = ab
    n = np.linalg.norm(np.asarray(tf(quat.mul)(a, b)), axis=-1)
    np.testing.assert_allclose(
        n, np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1), rtol=1e-5, atol=1e-6
    )


def test_mul_broadcasts_and_composes_matrices():
    a = J_FROM_EULER(np.array([[10.0, 20.0, 30.0], [-40.0, 5.0, 70.0]]), order="ZXY")  # (2, 4)
    b = J_FROM_EULER(np.array([[[1.0, 2.0, 3.0]]] * 3), order="XYZ")  # (3, 1, 4)
    ab = J_MUL(a, b)
    assert ab.shape == (3, 2, 4)
    to_m = _jit(quat.to_matrix)
    np.testing.assert_allclose(to_m(ab), to_m(a) @ to_m(b), atol=ATOL)


@TRANSFORMS
@SETTINGS
@given(raw_quats())
def test_normalize_unit_and_same_direction(tf, q):
    u = np.asarray(tf(quat.normalize)(q))
    np.testing.assert_allclose(np.linalg.norm(u, axis=-1), 1.0, atol=1e-6)
    np.testing.assert_allclose(u * np.linalg.norm(q, axis=-1, keepdims=True), q, atol=1e-5)


def test_normalize_zero_is_identity_and_numpy_in_jax_out():
    out = quat.normalize(np.zeros((2, 4), np.float32))
    assert isinstance(out, jax.Array)
    np.testing.assert_array_equal(out, quat.identity((2,)))
    np.testing.assert_array_equal(quat.inv(np.zeros(4, np.float32)), np.zeros(4))
    assert quat.from_euler(np.zeros(3, np.int32), "XYZ").dtype == jnp.float32


@TRANSFORMS
@SETTINGS
@given(per_shape(lambda s: st.tuples(quats(s), vecs(s, -10, 10))))
def test_rotate_keeps_length_and_matches_matrix(tf, qv):
    q, v = qv
    out = np.asarray(tf(quat.rotate)(q, v))
    np.testing.assert_allclose(
        np.linalg.norm(out, axis=-1), np.linalg.norm(v, axis=-1), rtol=1e-5, atol=1e-4
    )
    m = np.asarray(tf(quat.to_matrix)(q))
    np.testing.assert_allclose(out, np.einsum("...ij,...j->...i", m, v), atol=1e-4)
    ref = to_scipy(q).apply(v.reshape(-1, 3)).reshape(v.shape)
    np.testing.assert_allclose(out, ref, atol=1e-4)


@TRANSFORMS
@SETTINGS
@given(quats())
def test_matrix_round_trip(tf, q):
    m = np.asarray(tf(quat.to_matrix)(q))
    eye = np.broadcast_to(np.eye(3), m.shape)
    np.testing.assert_allclose(m @ np.swapaxes(m, -1, -2), eye, atol=ATOL)
    np.testing.assert_allclose(np.linalg.det(m), 1.0, atol=ATOL)
    back = np.asarray(tf(quat.from_matrix)(m))
    assert np.all(back[..., 0] >= 0)
    assert_same_rotation(back, q)


def test_from_matrix_all_branches():
    # 180° turns about each axis exercise the x/y/z branches of Shepperd's method.
    rots = Rotation.from_rotvec(np.pi * np.eye(3)) * Rotation.from_rotvec([0.01, 0.02, 0.0])
    mats = np.concatenate([rots.as_matrix(), np.eye(3)[None]]).astype(np.float32)
    out = _jit(quat.from_matrix)(mats)
    assert_same_rotation(out, from_scipy(Rotation.from_matrix(mats), (4,)))


# --------------------------------------------------------------------------- Euler


# The hypothesis Euler tests draw the order with the data: one compile per (order, shape)
# drawn instead of all 36 pairs; every order at a large batch is in the dense test below.
ORDERS = st.sampled_from(quat.EULER_ORDERS)


@TRANSFORMS
@settings(max_examples=16, deadline=None)
@given(ORDERS, per_shape(lambda s: vecs(s, -180, 180)))
def test_from_euler_matches_scipy(tf, order, angles):
    q = tf(quat.from_euler, static_argnames=("order",))(angles, order=order)
    assert q.shape == (*angles.shape[:-1], 4)
    ref = Rotation.from_euler(order, angles.reshape(-1, 3).astype(np.float64), degrees=True)
    assert_same_rotation(q, from_scipy(ref, angles.shape[:-1]))


@TRANSFORMS
@settings(max_examples=16, deadline=None)
@given(ORDERS, quats())
def test_to_euler_matches_scipy_and_rebuilds(tf, order, q):
    ang = np.asarray(tf(quat.to_euler, static_argnames=("order",))(q, order=order))
    assert ang.shape == (*q.shape[:-1], 3)
    assert np.all(np.isfinite(ang))
    assert np.all((ang >= -180.0) & (ang <= 180.0 + 1e-3))
    # Rotations always agree, gimbal lock or not (hypothesis likes exact 0.5s and 0s).
    # (scipy rebuilds here, to spare a compile; from_euler == scipy is tested above.)
    rebuilt = Rotation.from_euler(order, ang.reshape(-1, 3).astype(np.float64), degrees=True)
    assert_same_rotation(from_scipy(rebuilt, q.shape[:-1]), q, atol=1e-5)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # scipy's gimbal-lock warning
        ref = to_scipy(q).as_euler(order, degrees=True).reshape(ang.shape)
    # Angles agree away from gimbal lock (middle angle off its singular values by 2°).
    mid = ref[..., 1]
    free = np.all([np.abs(mid - x) > 2.0 for x in (*gimbal_lock_middles(order), -180)], 0)
    np.testing.assert_allclose(wrap_deg(ang - ref)[free], 0.0, atol=DEG_ATOL)


@pytest.mark.parametrize("order", quat.EULER_ORDERS)
def test_euler_dense_against_scipy(order):
    """2000 random rotations plus exact gimbal locks, one batch per order."""
    n = 2000
    rng = np.random.default_rng(0)
    q = rng.normal(size=(n, 4))
    grid = np.meshgrid(
        [-170.0, -30.0, 0.0, 45.0, 180.0], gimbal_lock_middles(order), [-90.0, 0.0, 135.0]
    )
    locked = np.stack(grid, -1).reshape(-1, 3)
    q = np.concatenate([q, from_scipy(Rotation.from_euler(order, locked, degrees=True), (30,))])
    q = (q / np.linalg.norm(q, axis=-1, keepdims=True)).astype(np.float32)
    ang = np.asarray(_jit(quat.to_euler, static_argnames=("order",))(q, order=order))
    assert np.all(np.isfinite(ang))
    assert_same_rotation(J_FROM_EULER(ang, order=order), q)  # from_euler(to_euler(q)) = ±q
    ref = to_scipy(q[:n]).as_euler(order, degrees=True)
    np.testing.assert_allclose(wrap_deg(ang[:n] - ref), 0.0, atol=DEG_ATOL)
    # Exact gimbal locks: the middle angle is right and, as in scipy, the third is 0.
    back = ang[n:]
    np.testing.assert_allclose(wrap_deg(back[:, 1] - locked[:, 1]), 0.0, atol=DEG_ATOL)
    np.testing.assert_allclose(back[:, 2], 0.0, atol=DEG_ATOL)


def test_euler_bvh_semantics():
    # ZXY: R = Rz(a0) @ Rx(a1) @ Ry(a2), the BVH channel order "Zrotation Xrotation Yrotation".
    a0, a1, a2 = 30.0, -50.0, 100.0
    rz = quat.from_axis_angle(np.array([0.0, 0, 1]), np.deg2rad(a0))
    rx = quat.from_axis_angle(np.array([1.0, 0, 0]), np.deg2rad(a1))
    ry = quat.from_axis_angle(np.array([0.0, 1, 0]), np.deg2rad(a2))
    q = J_FROM_EULER(np.array([a0, a1, a2]), order="ZXY")
    assert_same_rotation(q, J_MUL(J_MUL(rz, rx), ry))
    to_euler = _jit(quat.to_euler, static_argnames=("order",))
    np.testing.assert_allclose(to_euler(q, order="ZXY"), [a0, a1, a2], atol=DEG_ATOL)


@pytest.mark.parametrize("bad", ["xyz", "XXY", "XY", "XYZW", "ABC", "", 3, None])
def test_bad_euler_order_raises(bad):
    with pytest.raises(ValueError):
        quat.from_euler(np.zeros(3), bad)
    with pytest.raises(ValueError):
        quat.to_euler(quat.identity(), bad)
    with pytest.raises(ValueError):
        _jit(quat.to_euler, static_argnames=("order",))(quat.identity(), order=bad)


def test_bad_shapes_raise():
    with pytest.raises(ValueError):
        quat.mul(np.zeros(3), np.zeros(4))
    with pytest.raises(ValueError):
        quat.rotate(quat.identity(), np.zeros(4))
    with pytest.raises(ValueError):
        quat.from_matrix(np.zeros((4, 4)))
    with pytest.raises(ValueError):
        quat.angular_velocity(quat.identity((3,)), 0.1, axis=1)  # the quaternion axis
    with pytest.raises(ValueError):
        quat.make_continuous(quat.identity(), axis=0)


# --------------------------------------------------------------------------- slerp


@TRANSFORMS
@SETTINGS
@given(shape_and(2))
def test_slerp_endpoints_and_halfway(tf, data):
    shape, (q0, q1) = data
    slerp = tf(quat.slerp)
    zeros, ones = np.zeros(shape, np.float32), np.ones(shape, np.float32)
    assert_same_rotation(slerp(q0, q1, zeros), q0)
    assert_same_rotation(slerp(q0, q1, ones), q1)
    mid = slerp(q0, q1, 0.5 * ones)
    np.testing.assert_allclose(np.linalg.norm(mid, axis=-1), 1.0, atol=1e-6)
    full = np.asarray(J_GEO(q0, q1))
    np.testing.assert_allclose(J_GEO(q0, mid), 0.5 * full, atol=1e-4)
    np.testing.assert_allclose(J_GEO(mid, q1), 0.5 * full, atol=1e-4)
    # Shortest path: the sign of q1 does not matter (unless the turn is exactly 180°,
    # where both ways round are shortest).
    unique = np.abs(np.sum(q0 * q1, axis=-1)) > 1e-3
    flipped, plain = slerp(q0, -q1, 0.3 * ones), slerp(q0, q1, 0.3 * ones)
    assert_same_rotation(np.asarray(flipped)[unique], np.asarray(plain)[unique])


def test_slerp_broadcasts_t_and_is_stable_when_equal():
    q0 = J_FROM_EULER(np.array([[10.0, 20.0, 30.0], [0.0, 0.0, 0.0]]), order="XYZ")  # (2, 4)
    q1 = J_FROM_EULER(np.array([40.0, -20.0, 5.0]), order="XYZ")  # (4,)
    t = np.linspace(0.0, 1.0, 5, dtype=np.float32)[:, None]  # (5, 1)
    slerp = _jit(quat.slerp)
    assert slerp(q0, q1, t).shape == (5, 2, 4)
    expect = jnp.broadcast_to(q0, (5, 2, 4))
    same = slerp(q0, q0, t)
    assert np.all(np.isfinite(np.asarray(same)))
    assert_same_rotation(same, expect)
    assert_same_rotation(slerp(q0, -q0, t), expect)
    near = J_MUL(q0, J_EXP(np.array([1e-6, 0.0, 0.0], np.float32)))
    assert_same_rotation(slerp(q0, near, t), expect)


# --------------------------------------------------------------------------- exp / log


@TRANSFORMS
@SETTINGS
@given(quats())
def test_exp_log_round_trip(tf, q):
    v = np.asarray(tf(quat.log)(q))
    angle = np.linalg.norm(v, axis=-1)
    assert np.all(angle <= np.pi + 1e-5)
    assert_same_rotation(tf(quat.exp)(v), q)
    # Sign-invariant, except at exactly π where ±axis are both right.
    below_pi = angle < 3.1
    np.testing.assert_allclose(np.asarray(tf(quat.log)(-q))[below_pi], v[below_pi], atol=1e-5)
    ref = to_scipy(q).as_rotvec().reshape(v.shape)
    np.testing.assert_allclose(v[below_pi], ref[below_pi], atol=1e-4)


@TRANSFORMS
@SETTINGS
@given(per_shape(lambda s: vecs(s, -1.75, 1.75)))
def test_log_exp_round_trip_and_axis_angle(tf, v):
    q = np.asarray(tf(quat.exp)(v))  # |v| <= 1.75·√3 ≈ 3.03 < π
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-6)
    np.testing.assert_allclose(tf(quat.log)(q), v, atol=1e-4)
    assert_same_rotation(tf(quat.from_axis_angle)(v, np.linalg.norm(v, axis=-1)), q)
    assert_same_rotation(q, from_scipy(Rotation.from_rotvec(v.reshape(-1, 3)), v.shape[:-1]))


def test_exp_log_near_identity_are_accurate():
    v = np.array([[1e-5, -2e-5, 3e-6], [0.0, 0.0, 0.0], [1e-3, 0.0, 0.0]], np.float32)
    np.testing.assert_allclose(_jit(quat.log)(J_EXP(v)), v, rtol=1e-4, atol=1e-9)
    np.testing.assert_array_equal(quat.log(np.zeros(4, np.float32)), np.zeros(3))


# --------------------------------------------------------------------------- time series


@functools.partial(jax.jit, static_argnames=("steps",))
def constant_rate(q0, omega, dt, steps):
    """``q(t) = exp(ω t) · q0`` at ``t = 0, dt, ..., (steps-1)·dt``: ``(steps, *batch, 4)``."""
    t = dt * jnp.arange(steps, dtype=jnp.float32).reshape(-1, *([1] * omega.ndim))
    return quat.mul(quat.exp(t * omega), q0)


@TRANSFORMS
@SETTINGS
@given(per_shape(lambda s: st.tuples(quats(s), vecs(s, -1.5, 1.5))))
def test_angular_velocity_constant_rate(tf, data):
    q0, omega = data
    av = tf(quat.angular_velocity, static_argnames=("axis", "exact"))
    signs = np.array([1.0, -1.0, 1.0, -1.0], np.float32).reshape(4, *[1] * q0.ndim)
    # Exact form: large steps (|ω|·dt up to 2.6 rad), and sign flips between frames change
    # nothing (Δq is taken with w >= 0).
    q = np.asarray(constant_rate(q0, omega, 1.0, steps=4)) * signs
    w = av(q, 1.0, exact=True)
    assert w.shape == (3, *omega.shape)
    np.testing.assert_allclose(w, np.broadcast_to(omega, w.shape), atol=1e-4)
    # Approximate (thesis) form: equals 2·sin(θ/2)/dt·axis, i.e. ω to first order.
    for dt in (1e-2, 1.0 / 30.0):
        q = np.asarray(constant_rate(q0, omega, dt, steps=4)) * signs
        approx = np.asarray(av(q, dt))
        theta = np.linalg.norm(omega, axis=-1, keepdims=True) * dt
        sinc = np.where(theta > 0, 2.0 * np.sin(theta / 2.0) / np.maximum(theta, 1e-30), 1.0)
        noise = 2e-6 / dt  # float32 error of vec(Δq), amplified by 1/dt
        np.testing.assert_allclose(approx, np.broadcast_to(sinc * omega, approx.shape), atol=noise)
        assert np.all(np.abs(approx - omega) <= np.abs(omega) * theta**2 / 24.0 + noise)


def test_angular_velocity_layouts_and_exact_small_steps():
    rng = np.random.default_rng(1)
    omega = rng.uniform(-3, 3, size=(2, 5, 3)).astype(np.float32)  # (B, J, 3)
    q0 = quat.normalize(rng.normal(size=(2, 5, 4)).astype(np.float32))
    dt = 1.0 / 30.0
    q = jax.vmap(lambda a, b: constant_rate(a, b, dt, steps=6))(q0, omega)  # (B, T, J, 4)
    av = _jit(quat.angular_velocity, static_argnames=("axis", "exact"))
    for exact in (False, True):
        w = av(q, dt, axis=1, exact=exact)
        assert w.shape == (2, 5, 5, 3)
        w0 = av(jnp.swapaxes(q, 0, 1), dt, axis=0, exact=exact)  # (T, B, J, 4) layout
        np.testing.assert_allclose(w, jnp.swapaxes(w0, 0, 1), atol=1e-6)
        wneg = av(q, dt, axis=-3, exact=exact)
        np.testing.assert_allclose(w, wneg, atol=0)
    exact = av(q, dt, axis=1, exact=True)
    # 1/dt = 30 amplifies float32 noise in log(Δq): ~1e-7 · 30 per component.
    np.testing.assert_allclose(exact, np.broadcast_to(omega[:, None], exact.shape), atol=5e-4)


@TRANSFORMS
@SETTINGS
@given(
    per_shape(
        lambda s: st.tuples(
            quats(s), vecs(s, -0.5, 0.5), hnp.arrays(np.bool_, (6, *s), fill=st.nothing())
        )
    )
)
def test_make_continuous(tf, data):
    q0, omega, flip = data
    path = np.asarray(constant_rate(q0, omega, 1.0, steps=6))  # steps < 0.9 rad: unambiguous
    q = np.where(flip[..., None], -path, path)
    cont = tf(quat.make_continuous, static_argnames=("axis",))
    out = np.asarray(cont(q))
    np.testing.assert_array_equal(out[0], q[0])
    np.testing.assert_array_equal(np.abs(out), np.abs(q))  # only signs change
    assert np.all(np.sum(out[1:] * out[:-1], axis=-1) >= 0)
    # Every flip is undone: the path, on frame 0's side.
    np.testing.assert_array_equal(out, path * np.where(flip[:1, ..., None], -1, 1))


def test_make_continuous_time_axis():
    rng = np.random.default_rng(3)
    q = quat.normalize(rng.normal(size=(7, 2, 4)).astype(np.float32))  # (T, J, 4)
    cont = _jit(quat.make_continuous, static_argnames=("axis",))
    out = np.asarray(cont(q))
    assert np.all(np.sum(out[1:] * out[:-1], axis=-1) >= 0)
    batch_first = np.stack([q, -q]).swapaxes(0, 1)[None]  # (1, T, 2 copies, J, 4)
    out1 = np.asarray(cont(batch_first, axis=1))  # time on axis 1
    np.testing.assert_array_equal(out1[0, :, 0], out)
    np.testing.assert_array_equal(out1[0, :, 1], -out)
    np.testing.assert_array_equal(np.asarray(cont(q[None], axis=-3))[0], out)
    assert cont(q[:1]).shape == (1, 2, 4)  # a single frame is left alone


# --------------------------------------------------------------------------- geodesic


@TRANSFORMS
@SETTINGS
@given(per_shape(lambda s: st.tuples(quats(s), quats(s), quats(s), vecs(s, -1.75, 1.75))))
def test_geodesic_angle(tf, data):
    a, b, c, v = data
    geo = tf(quat.geodesic_angle)
    ab = np.asarray(geo(a, b))
    assert ab.shape == a.shape[:-1]
    assert np.all((ab >= 0) & (ab <= np.pi))
    np.testing.assert_allclose(geo(b, a), ab, atol=1e-6)
    np.testing.assert_allclose(geo(a, -b), ab, atol=1e-6)
    np.testing.assert_allclose(geo(-a, b), ab, atol=1e-6)
    np.testing.assert_allclose(geo(a, a), 0.0, atol=1e-5)
    assert np.all(ab <= np.asarray(geo(a, c)) + np.asarray(geo(c, b)) + 1e-5)  # triangle
    ref = to_scipy(J_MUL(J_CONJ(a), b)).magnitude().reshape(ab.shape)
    np.testing.assert_allclose(ab, ref, atol=1e-4)
    moved = J_MUL(a, J_EXP(v))  # |v| < π
    np.testing.assert_allclose(geo(a, moved), np.linalg.norm(v, axis=-1), atol=1e-4)


# --------------------------------------------------------------------------- gradients

# Singular points: the identity (both signs), 180° turns (w = 0) and, for normalize, zero.
IDENTITY = np.array([1.0, 0.0, 0.0, 0.0], np.float32)
HALF_TURN = np.array([0.0, 0.0, 1.0, 0.0], np.float32)
HALF_TURN_MIXED = np.array([0.0, 0.6, 0.0, 0.8], np.float32)
Q = np.array([0.5, -0.5, 0.5, 0.5], np.float32)  # 120° turn; gimbal lock for several orders
WEIGHTS = jnp.arange(1.0, 5.0)


def test_grad_normalize_and_inv():
    pts = np.stack([IDENTITY, HALF_TURN, Q, np.zeros(4, np.float32)])
    (g,) = batched_grads(lambda x: jnp.sum(quat.normalize(x) * WEIGHTS), pts,
                         exact=(0, 1, 2))
    for q, gi in zip(pts[:3], g[:3]):  # d(q/|q|) = (I - q qᵀ) at a unit q
        np.testing.assert_allclose(gi, (np.eye(4) - np.outer(q, q)) @ np.arange(1.0, 5.0),
                                   atol=1e-6)  # fmt: skip
    np.testing.assert_array_equal(g[3], 0.0)
    batched_grads(lambda x: jnp.sum(quat.inv(x) * WEIGHTS), pts, exact=(0, 1, 2))


def test_grad_log():
    pts = np.stack([IDENTITY, -IDENTITY, HALF_TURN, HALF_TURN_MIXED, -HALF_TURN, Q])
    (g,) = batched_grads(lambda x: jnp.sum(quat.log(x)), pts, exact=(0, 1, 5))
    np.testing.assert_allclose(g[0], [0.0, 2.0, 2.0, 2.0], atol=1e-6)  # log ≈ 2·vec/w
    np.testing.assert_allclose(g[1], [0.0, -2.0, -2.0, -2.0], atol=1e-6)


def test_grad_exp_and_axis_angle():
    pts = np.array([[0.0, 0, 0], [np.pi, 0, 0], [0, 0, 2 * np.pi], [0, 1e-4, 0]], np.float32)
    (g,) = batched_grads(lambda x: jnp.sum(quat.exp(x) * WEIGHTS), pts, exact=(0, 1, 2, 3))
    np.testing.assert_allclose(g[0], [1.0, 1.5, 2.0], atol=1e-6)  # exp ≈ (1, v/2)
    batched_grads(lambda x, a: jnp.sum(quat.from_axis_angle(x, a) * WEIGHTS), pts, pts[:, 0],
                  exact=(1, 2))


def test_grad_geodesic_angle():
    pairs = [(IDENTITY, IDENTITY), (Q, Q), (Q, -Q), (IDENTITY, HALF_TURN), (Q, HALF_TURN_MIXED)]
    a, b = (np.stack(x) for x in zip(*pairs))
    ga, gb = batched_grads(quat.geodesic_angle, a, b, exact=(4,))
    np.testing.assert_array_equal(ga[:3], 0.0)  # minimum of the cone at a == ±b
    batched_grads(lambda x, y: quat.geodesic_angle(x, y) ** 2, a, b, exact=(0, 1, 2, 4))


@pytest.mark.parametrize("exact", [False, True])
def test_grad_angular_velocity(exact):
    seqs = np.stack(
        [
            np.stack([IDENTITY] * 3),  # Δq = identity
            np.stack([Q, Q, -Q]),  # Δq = identity, in the other hemisphere
            np.stack([IDENTITY, HALF_TURN, IDENTITY]),  # Δq = 180° turns (w = 0)
            np.stack([IDENTITY, HALF_TURN_MIXED, -IDENTITY]),
        ]
    )  # (4 sequences, T=3, 4)

    def f(q):
        w = quat.angular_velocity(q, 1.0 / 30.0, exact=exact)
        return jnp.sum(w**2) + jnp.sum(w) + jnp.sum(quat.make_continuous(q) * WEIGHTS)

    batched_grads(f, seqs, exact=(0, 1))  # 2, 3: the sign rule steps where a dot is 0


@pytest.mark.parametrize("order", quat.EULER_ORDERS)
def test_grad_to_euler_singular_points(order):
    locked = J_FROM_EULER(
        np.array([[20.0, m, 0.0] for m in gimbal_lock_middles(order)], np.float32), order=order
    )
    pts = np.concatenate([np.stack([IDENTITY, -IDENTITY, HALF_TURN, HALF_TURN_MIXED, Q]), locked])

    def f(q):
        return jnp.sum(quat.to_euler(q, order) * jnp.array([1.0, 2.0, 3.0]))

    # The identity is smooth for Tait-Bryan orders, gimbal lock for proper Euler ones
    # (first axis = last); the other rows are ±180° wraps and gimbal lock.
    batched_grads(f, pts, exact=(0, 1) if order[0] != order[2] else ())


def test_grad_slerp():
    pairs = [(IDENTITY, IDENTITY), (Q, Q), (Q, -Q), (IDENTITY, HALF_TURN), (HALF_TURN, Q)]
    a, b = (np.stack(x) for x in zip(*pairs))
    t = np.array([0.0, 0.3, 1.0], np.float32)
    a, b, t = np.repeat(a, 3, 0), np.repeat(b, 3, 0), np.tile(t, len(pairs))
    batched_grads(lambda x, y, s: jnp.sum(quat.slerp(x, y, s) * WEIGHTS), a, b, t,
                  exact=(0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 13, 14))  # 9-11: a·b = 0, a flip


def test_grad_rotation_helpers():
    pts = np.stack([IDENTITY, HALF_TURN, HALF_TURN_MIXED])

    def f(q):
        m = quat.to_matrix(q)
        return jnp.sum(m) + jnp.sum(quat.from_matrix(m) * WEIGHTS) + jnp.sum(
            quat.rotate(q, jnp.ones(3))
        )

    batched_grads(f, pts, exact=(0,))  # 180° turns: from_matrix picks a sign
