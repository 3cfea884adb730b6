"""Tests for dancejax.nn.losses: hand-computed values, schedules, NaN-free gradients at the
singular points, shape errors (also under jit), and the reduced training loss."""

from __future__ import annotations

import math

import hypothesis.extra.numpy as hnp
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import shared_data_or_skip
from dancejax.core import config
from dancejax.motion import skeleton
from dancejax.nn import losses
from dancejax.corpus import clips

FPS = 30.0
S45 = math.sin(math.pi / 4)


def axis_angle(axis, angle):
    """(..., 4) wxyz quaternion of a rotation by ``angle`` about ``axis``, by hand."""
    axis = np.asarray(axis, np.float64)
    axis = axis / np.linalg.norm(axis)
    angle = np.asarray(angle, np.float64)[..., None]
    return np.concatenate([np.cos(angle / 2), np.sin(angle / 2) * axis], -1).astype(np.float32)


def still(b=2, t=5, j=3):
    """Every joint at the identity, every frame: angular velocity 0."""
    q = np.zeros((b, t, j, 4), np.float32)
    q[..., 0] = 1.0
    return q


def spin(omega, b=2, t=5, j=3, joint=0, axis=(0.0, 0.0, 1.0)):
    """Joint ``joint`` spins at ``omega`` rad/s about ``axis``; the others hold still."""
    q = still(b, t, j)
    q[:, :, joint] = axis_angle(axis, omega * np.arange(t) / FPS)
    return q


def random_poses(seed, shape=(2, 5, 3)):
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(*shape, 4))
    return (q / np.linalg.norm(q, axis=-1, keepdims=True)).astype(np.float32)


def one(q):
    """A single quaternion as a (1, 1, 1, 4) pose."""
    return np.asarray(q, np.float32).reshape(1, 1, 1, 4)


ROT = ("Zrotation", "Xrotation", "Yrotation")
# A chain Hips -> Spine (1 up) -> Head (2 further up), in the file's units.
CHAIN = skeleton.Skeleton(names=("Hips", "Spine", "Head"), parents=(-1, 0, 1),
                          offsets=((0, 0, 0), (0, 1, 0), (0, 2, 0)),
                          channels=(("Xposition", "Yposition", "Zposition", *ROT), ROT, ROT))

IDENTITY = one([1, 0, 0, 0])
X90 = one([S45, S45, 0, 0])  # 90 degrees about X
X180 = one([0, 1, 0, 0])


# ----------------------------------------------------------------------------------------
# quat_mse and geodesic against hand values


def test_quat_mse_hand_values():
    # |(1,0,0,0) - (c45, s45, 0, 0)|^2 = (1 - c45)^2 + s45^2 = 2 - 2 c45 = 2 - sqrt(2)
    np.testing.assert_allclose(losses.quat_mse(IDENTITY, X90), [[[2 - math.sqrt(2)]]],
                               rtol=1e-6)
    # 180 degrees: |p - t|^2 = |p + t|^2 = 2
    np.testing.assert_allclose(losses.quat_mse(IDENTITY, X180), [[[2.0]]], rtol=1e-6)
    assert losses.quat_mse(IDENTITY, IDENTITY).shape == (1, 1, 1)


def test_quat_mse_sign_invariant():
    q = random_poses(0)
    np.testing.assert_allclose(losses.quat_mse(q, -q), 0.0, atol=1e-6)
    np.testing.assert_allclose(losses.quat_mse(q, q), 0.0, atol=1e-6)
    # -X90 is the same rotation as X90: same error against the identity
    np.testing.assert_allclose(losses.quat_mse(IDENTITY, -X90), 2 - math.sqrt(2), rtol=1e-6)


def test_geodesic_hand_values():
    np.testing.assert_allclose(losses.geodesic(IDENTITY, X90), [[[math.pi / 2]]], rtol=1e-6)
    np.testing.assert_allclose(losses.geodesic(IDENTITY, -X90), [[[math.pi / 2]]], rtol=1e-6)
    np.testing.assert_allclose(losses.geodesic(IDENTITY, X180), [[[math.pi]]], rtol=1e-6)
    np.testing.assert_allclose(losses.geodesic(X90, X90), [[[0.0]]], atol=1e-6)


_mse_jit = jax.jit(losses.quat_mse)
_geodesic_jit = jax.jit(losses.geodesic)


@settings(deadline=None, max_examples=20)
@given(shape=st.sampled_from([(1, 2, 1), (2, 5, 3)]), seed=st.integers(0, 999))
def test_mse_geodesic_properties(shape, seed):
    """Over batch shapes: symmetric, sign-invariant, and quat_mse = 2 - 2 cos(theta / 2)."""
    p = random_poses(seed, shape)
    q = random_poses(seed + 1, shape)
    mse = np.asarray(_mse_jit(p, q))
    theta = np.asarray(_geodesic_jit(p, q))
    assert mse.shape == theta.shape == shape
    np.testing.assert_allclose(mse, _mse_jit(q, -p), atol=1e-6)
    np.testing.assert_allclose(theta, _geodesic_jit(-q, p), atol=1e-5)
    assert np.all((theta >= 0) & (theta <= math.pi + 1e-6))
    np.testing.assert_allclose(mse, 2 - 2 * np.cos(theta / 2), atol=1e-5)


@settings(deadline=None, max_examples=15)
@given(hnp.arrays(np.float32, (1, 2, 1, 4), elements=st.floats(-2, 2, width=32)))
def test_quat_mse_nonunit_is_min_of_both_signs(x):
    """For any (not just unit) prediction the loss is the smaller of the two distances."""
    t = random_poses(3, (1, 2, 1))
    want = np.minimum(((x - t) ** 2).sum(-1), ((x + t) ** 2).sum(-1))
    np.testing.assert_allclose(_mse_jit(x, t), want, rtol=1e-5, atol=1e-5)


# ----------------------------------------------------------------------------------------
# effort and laban


_effort = jax.jit(losses.effort, static_argnames="exact")
_laban = jax.jit(losses.laban, static_argnames="exact")


def test_effort_of_constant_spin():
    omega, j = 3.0, 3  # 0.1 rad per frame at 30 fps, on one of three joints
    q = spin(omega, j=j)
    # exact: |log(dq)| * fps = omega on the spinning joint, 0 elsewhere; mean over joints
    np.testing.assert_allclose(_effort(q, FPS, exact=True), omega / j, rtol=1e-5)
    # thesis form: |2 vec(dq)| * fps = 2 sin(0.05) * 30 on the spinning joint
    want = 2 * math.sin(omega / FPS / 2) * FPS / j
    np.testing.assert_allclose(_effort(q, FPS), want, rtol=1e-5)
    assert _effort(q, FPS).shape == (2, 4)


def test_effort_axis_and_sign_independent():
    omega = 3.0
    q = spin(omega, axis=(1.0, -2.0, 0.5), joint=2)
    flipped = q * np.where(np.arange(5) % 2, -1.0, 1.0)[None, :, None, None]  # q and -q
    np.testing.assert_allclose(_effort(flipped, FPS, exact=True), omega / 3, rtol=1e-5)


def test_effort_of_still_motion_is_zero():
    np.testing.assert_array_equal(_effort(still(), FPS), 0.0)
    np.testing.assert_array_equal(_effort(still(), FPS, exact=True), 0.0)


def test_laban_hand_values():
    q = spin(3.0)
    np.testing.assert_allclose(_laban(q, q, FPS), 0.0, atol=1e-10)
    # still vs spinning: (0 - omega / J)^2 = (3 / 3)^2 = 1 (rad/s)^2
    np.testing.assert_allclose(_laban(still(), q, FPS, exact=True), 1.0, rtol=1e-5)
    want = (2 * math.sin(0.05) * FPS / 3) ** 2
    np.testing.assert_allclose(_laban(q, still(), FPS), want, rtol=1e-5)
    assert _laban(q, q, FPS).shape == (2, 4)


def test_laban_ignores_which_joint_moves():
    """Effort is a per-frame mean over joints: the same speed on another joint costs 0."""
    np.testing.assert_allclose(_laban(spin(3.0, joint=0), spin(3.0, joint=2), FPS),
                               0.0, atol=1e-8)


def test_effort_scale_on_real_dance():
    """The documented scale: mean effort ~1 rad/s, laban of a frozen pose ~1 vs mse ~0.1."""
    root = shared_data_or_skip()
    clip = sorted((root / "salsa" / "motion").glob("*.bvh*"))[0]
    _, _, q = clips.load_motion(clip, FPS)
    q = q[None, :300]  # (1, 300, 43, 4): 10 s
    frozen = np.repeat(q[:, :1], q.shape[1], axis=1)
    effort = float(jnp.mean(_effort(q, FPS)))
    lab = float(jnp.mean(_laban(frozen, q, FPS)))
    mse = float(jnp.mean(losses.quat_mse(frozen, q)))
    assert 0.3 < effort < 3.0
    assert 0.1 < lab < 10.0 and 0.01 < mse < 1.0
    assert 1 < lab / mse < 100  # within two orders of magnitude, not J^2 = 1849 apart


# ----------------------------------------------------------------------------------------
# forward-kinematics positions


def test_fk_position_hand_values():
    z90 = axis_angle((0, 0, 1), math.pi / 2)
    x180 = axis_angle((1, 0, 0), math.pi)
    target = still(1, 2, 3)
    pred = still(1, 2, 3)
    pred[0, 0, 0] = z90  # frame 0: hips turned 90 deg about Z
    pred[0, 1, 1] = x180  # frame 1: spine turned 180 deg about X
    got = np.asarray(losses.fk_position(pred, target, CHAIN))
    assert got.shape == (1, 2, 3)
    # frame 0: spine (0,1,0) -> (-1,0,0): |.|^2 = 2; head (0,3,0) -> (-3,0,0): 18
    # frame 1: only the head moves, (0,3,0) -> (0,1,0) + (0,-2,0) = (0,-1,0): 16
    np.testing.assert_allclose(got, [[[0, 2, 18], [0, 0, 16]]], atol=1e-5)
    # the shared root translation cancels
    root = np.full((1, 2, 3), 7.0, np.float32)
    np.testing.assert_allclose(losses.fk_position(pred, target, CHAIN, root), got, atol=1e-4)


def test_fk_position_errors():
    q = still(1, 2, 3)
    with pytest.raises(ValueError, match="skeleton has 3"):
        losses.fk_position(still(1, 2, 2), still(1, 2, 2), CHAIN)
    with pytest.raises(ValueError, match="root_pos"):
        losses.fk_position(q, q, CHAIN, np.zeros((2, 3)))
    with pytest.raises(ValueError):
        jax.jit(lambda p, t: losses.fk_position(p, t, CHAIN))(q[..., :3], q[..., :3])


# ----------------------------------------------------------------------------------------
# schedules


def test_schedule_names_match_config():
    assert losses.LOSS_SCHEDULES == config.LOSSES


@pytest.mark.parametrize("name, mse, laban", [
    ("mse", [1] * 8, [0] * 8),
    ("laban", [0] * 8, [0.5] * 8),
    ("mse+laban", [1] * 8, [0.5] * 8),
    ("mse+laban-every-4", [1] * 8, [0, 0, 0, 0.5, 0, 0, 0, 0.5]),
])
def test_loss_weights_epochs_1_to_8(name, mse, laban):
    got = [losses.loss_weights(name, e, laban_weight=0.5) for e in range(1, 9)]
    assert [g["mse"] for g in got] == mse
    assert [g["laban"] for g in got] == laban
    assert all(set(g) == {"mse", "laban"} and all(type(v) is float for v in g.values())
               for g in got)


@pytest.mark.parametrize("args", [("l1", 1), ("mse", 0), ("mse", 1.5), ("mse", True),
                                  ("mse+laban", 1, -1.0)])
def test_loss_weights_errors(args):
    with pytest.raises(ValueError):
        losses.loss_weights(*args)


# ----------------------------------------------------------------------------------------
# gradients: finite at every singular point


_GRADS = {}


def _grad(fn, pred, target):
    """d sum(fn(pred, target)) / d pred, jitted once per loss (every case has one shape)."""
    if fn not in _GRADS:
        _GRADS[fn] = jax.jit(jax.grad(lambda p, t: jnp.sum(fn(p, t))))
    return np.asarray(_GRADS[fn](jnp.asarray(pred), jnp.asarray(target)))


LOSSES = {
    "quat_mse": losses.quat_mse,
    "geodesic": losses.geodesic,
    "laban": lambda p, t: losses.laban(p, t, FPS),
    "laban_exact": lambda p, t: losses.laban(p, t, FPS, exact=True),
    "effort": lambda p, t: losses.effort(p, FPS) - losses.effort(t, FPS),
    "fk": lambda p, t: losses.fk_position(p, t, CHAIN),
    "total": lambda p, t: losses.total_loss(
        p, t, {"mse": 1.0, "laban": 1.0, "geodesic": 1.0}, FPS, skel=CHAIN, fk_weight=0.1)[0],
}


def _x180(q):
    """Every joint of ``q`` turned a further 180 degrees about X (quat_mse's tie)."""
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([-x, w, -z, y], -1)  # (0, 1, 0, 0) * q


CASES = {
    "moving_equal": (random_poses(1), random_poses(1)),
    "still_equal": (still(), still()),
    "pred_still": (still(), spin(3.0)),
    "target_still": (spin(3.0), still()),
    "half_turn": (_x180(random_poses(2)), random_poses(2)),
    "still_half_turn": (_x180(still()), still()),
    # a joint jumping 180 degrees every frame: dq has w = 0, the hemisphere boundary
    "frame_flips": (np.where((np.arange(5) % 2)[None, :, None, None] == 1, _x180(still()),
                             still()).astype(np.float32), still()),
}


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("name", sorted(LOSSES))
def test_gradients_finite(name, case):
    pred, target = CASES[case]
    g = _grad(LOSSES[name], pred, target)
    assert g.shape == pred.shape
    assert np.all(np.isfinite(g)), f"{name} at {case}: {g}"
    if case in ("moving_equal", "still_equal") and name in ("quat_mse", "laban", "laban_exact",
                                                            "fk"):
        # a smooth minimum: the gradient is 0. (geodesic is a cone, |x| at 0: where the
        # round-off of conj(p) * p leaves a vec of 1e-8 its gradient is a unit vector.)
        # laban: effort(pred) and effort(target) differ by round-off (~1e-7 rad/s; they are
        # computed by differently fused code), times d effort / d q ~ fps.
        np.testing.assert_allclose(g, 0.0, atol=1e-3 if name.startswith("laban") else 1e-6)


def test_laban_gradient_descends():
    """A slow prediction of a fast target: one gradient step lowers the Laban loss."""
    p, t = spin(0.3), spin(3.0)
    g = _grad(LOSSES["laban"], p, t)
    assert np.all(np.isfinite(g)) and np.abs(g).max() > 0
    assert float(jnp.sum(_laban(p - 1e-3 * g, t, FPS))) < float(jnp.sum(_laban(p, t, FPS)))


def test_laban_gradient_is_zero_at_exact_stillness():
    """At omega = 0 exactly no direction is preferred: the (safe) gradient of |omega| is 0.

    So a prediction that is *exactly* still gets no push from the Laban term (the MSE term
    still moves it); the slightest motion gets a unit-size push (previous test).
    """
    np.testing.assert_array_equal(_grad(LOSSES["laban"], still(), spin(3.0)), 0.0)


# ----------------------------------------------------------------------------------------
# shape errors, eagerly and under jit

BAD_PAIRS = [
    (np.zeros((2, 5, 3, 3)), np.zeros((2, 5, 3, 3))),  # last dim 3
    (np.zeros((5, 3, 4)), np.zeros((5, 3, 4))),  # rank 3
    (np.zeros((2, 5, 3, 4)), np.zeros((2, 5, 2, 4))),  # mismatch
]


@pytest.mark.parametrize("use_jit", [False, True])
@pytest.mark.parametrize("pair", range(len(BAD_PAIRS)))
@pytest.mark.parametrize("name", ["quat_mse", "geodesic", "laban", "total"])
def test_bad_shapes_raise(name, pair, use_jit):
    fn = jax.jit(LOSSES[name]) if use_jit else LOSSES[name]
    p, t = BAD_PAIRS[pair]
    with pytest.raises(ValueError):
        fn(p, t)


@pytest.mark.parametrize("use_jit", [False, True])
def test_effort_errors(use_jit):
    eff = jax.jit(losses.effort, static_argnames="exact") if use_jit else losses.effort
    with pytest.raises(ValueError, match="2 frames"):
        eff(still(t=1), FPS)
    with pytest.raises(ValueError, match=r"\(B, T, J, 4\)"):
        eff(np.zeros((5, 3, 4)), FPS)
    with pytest.raises(ValueError, match="2 frames"):
        (jax.jit(LOSSES["laban"]) if use_jit else LOSSES["laban"])(still(t=1), still(t=1))


def test_total_loss_argument_errors():
    q = still()
    with pytest.raises(ValueError, match="missing"):
        losses.total_loss(q, q, {"mse": 1.0}, FPS)
    with pytest.raises(ValueError, match="unknown"):
        losses.total_loss(q, q, {"mse": 1.0, "laban": 1.0, "lbn": 1.0}, FPS)
    with pytest.raises(ValueError, match="scalar"):
        losses.total_loss(q, q, {"mse": jnp.ones(2), "laban": 1.0}, FPS)
    with pytest.raises(ValueError, match="skeleton"):
        losses.total_loss(q, q, {"mse": 1.0, "laban": 1.0}, FPS, fk_weight=1.0)


# ----------------------------------------------------------------------------------------
# total_loss


def test_total_loss_terms_and_weighted_sum():
    p, t = random_poses(4), random_poses(5)
    w = {"mse": 0.7, "laban": 0.3, "geodesic": 0.2}
    loss, terms = losses.total_loss(p, t, w, FPS)
    assert set(terms) == set(losses.TERMS) == {"mse", "geodesic", "laban", "fk"}
    assert loss.shape == () and all(v.shape == () for v in terms.values())
    np.testing.assert_allclose(terms["mse"], np.mean(losses.quat_mse(p, t)), rtol=1e-6)
    np.testing.assert_allclose(terms["geodesic"], np.mean(losses.geodesic(p, t)), rtol=1e-6)
    np.testing.assert_allclose(terms["laban"], np.mean(losses.laban(p, t, FPS)), rtol=1e-6)
    assert float(terms["fk"]) == 0.0
    want = 0.7 * terms["mse"] + 0.3 * terms["laban"] + 0.2 * terms["geodesic"]
    np.testing.assert_allclose(loss, want, rtol=1e-6)
    # geodesic is reported but weighs nothing unless asked for
    loss2, _ = losses.total_loss(p, t, {"mse": 0.7, "laban": 0.3}, FPS)
    np.testing.assert_allclose(loss2, 0.7 * terms["mse"] + 0.3 * terms["laban"], rtol=1e-6)


def test_total_loss_jit_matches_eager_and_weights_do_not_retrace():
    p, t = random_poses(6), random_poses(7)
    traces = []

    @jax.jit
    def step(p, t, weights):
        traces.append(1)
        return losses.total_loss(p, t, weights, FPS)

    for epoch in (1, 4):
        w = losses.loss_weights("mse+laban-every-4", epoch, laban_weight=2.0)
        loss_j, terms_j = step(p, t, {k: jnp.float32(v) for k, v in w.items()})
        loss_e, terms_e = losses.total_loss(p, t, w, FPS)
        np.testing.assert_allclose(loss_j, loss_e, rtol=1e-5)
        for k in losses.TERMS:
            np.testing.assert_allclose(terms_j[k], terms_e[k], rtol=1e-5, atol=1e-7)
    assert len(traces) == 1


def test_total_loss_with_fk():
    p, t = random_poses(8), random_poses(9)
    w = {"mse": 1.0, "laban": 0.0}
    loss, terms = jax.jit(lambda p, t, fk_w: losses.total_loss(
        p, t, w, FPS, skel=CHAIN, fk_weight=fk_w))(p, t, jnp.float32(0.25))
    np.testing.assert_allclose(terms["fk"], np.mean(losses.fk_position(p, t, CHAIN)), rtol=1e-5)
    assert float(terms["fk"]) > 0
    np.testing.assert_allclose(loss, terms["mse"] + 0.25 * terms["fk"], rtol=1e-5)


def test_root_and_contact_terms():
    from dancejax.nn import losses

    pred = jnp.zeros((2, 5, 3))
    np.testing.assert_allclose(losses.root_mse(pred, pred + 2.0), 4.0)
    logits = jnp.array([[[-50.0, 50.0], [0.0, 3.0]]])
    labels = jnp.array([[[0.0, 1.0], [1.0, 0.0]]])
    bce = np.asarray(losses.contact_bce(logits, labels))
    np.testing.assert_allclose(bce[0, 0], 0.0, atol=1e-12)  # sure and right: no loss, no NaN
    np.testing.assert_allclose(bce[0, 1], [np.log(2.0), 3.0 + np.log1p(np.exp(-3.0))],
                               rtol=1e-6)
    g = jax.grad(lambda x: jnp.sum(losses.contact_bce(x, labels)))(logits)
    np.testing.assert_allclose(g, jax.nn.sigmoid(logits) - labels, atol=1e-6)
    with pytest.raises(ValueError):
        losses.root_mse(pred, pred[..., :2])
