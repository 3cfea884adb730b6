"""Per-element training losses on poses: quaternion MSE, geodesic angle, Laban effort, FK.

Every loss returns one value per element (per frame and joint, or per frame) and leaves
the reduction to the caller, as optax's regression losses do; :func:`total_loss` is the
one caller in the package that reduces (with means) and weights the terms.

Shapes: B batch, T frames (time is axis 1), J joints. Poses are ``(B, T, J, 4)`` unit
``wxyz`` quaternions, one per joint and frame (the package convention). Every function
checks ranks and sizes in Python, so a bad shape raises :class:`ValueError` while tracing,
also under ``jax.jit``.

Every square root, division and arccos below has a NaN-safe branch, commented where it is:
the losses are evaluated (and differentiated) exactly at their singular points all the
time -- a prediction equal to its target, a dancer standing still -- and a term weighted by
0 still poisons the gradient if its own gradient is NaN (0 * NaN = NaN).

The loss schedules of the thesis (:data:`LOSS_SCHEDULES`, :func:`loss_weights`) pick the
weight of each term per epoch; the weights reach the jitted step as traced scalars, so a
change between epochs does not recompile.
"""

from __future__ import annotations

import numbers
from typing import Any, Mapping

import jax
import jax.numpy as jnp
import numpy as np

from dancejax.core.config import LOSSES
from dancejax.motion import quat, skeleton

Array = jax.Array

LOSS_SCHEDULES = LOSSES
"""The names accepted by :func:`loss_weights`: the config's ``loss`` values."""

TERMS = ("mse", "geodesic", "laban", "fk")
"""The terms :func:`total_loss` reports, in this order."""


# ----------------------------------------------------------------------------------------
# Shape checks (plain Python on static shapes: they raise at trace time, also under jit)


def _check_poses(name: str, x: Any) -> tuple[int, ...]:
    shape = tuple(np.shape(x))
    if len(shape) != 4 or shape[-1] != 4:
        raise ValueError(f"{name}: expected poses of shape (B, T, J, 4) (wxyz quaternions), "
                         f"got shape {shape}")
    return shape


def _check_pair(pred: Any, target: Any) -> tuple[int, ...]:
    ps = _check_poses("pred", pred)
    ts = _check_poses("target", target)
    if ps != ts:
        raise ValueError(f"pred and target must have the same shape, got {ps} and {ts}")
    return ps


def _check_frames(shape: tuple[int, ...], what: str) -> None:
    if shape[1] < 2:
        raise ValueError(f"{what} needs at least 2 frames along axis 1 (an angular velocity "
                         f"is a difference of frames), got shape {shape}")


def _safe_norm(x: Array, axis: int = -1) -> Array:
    """Euclidean norm over ``axis`` with gradient 0 (not NaN) at ``x = 0``.

    NaN-safe: d|x|/dx = x/|x| is 0/0 at x = 0. The double ``where`` feeds sqrt a 1 where
    the squared norm is 0, so neither branch's gradient is NaN, and returns exactly 0
    there; 0 is a subgradient of |x| at its minimum. Unlike ``sqrt(x + eps)`` the value
    has no bias, so a still pose has effort exactly 0.
    """
    sq = jnp.sum(jnp.square(x), axis=axis)
    nonzero = sq > 0
    return jnp.where(nonzero, jnp.sqrt(jnp.where(nonzero, sq, 1.0)), 0.0)


# ----------------------------------------------------------------------------------------
# Per-element losses


def quat_mse(pred: Array, target: Array) -> Array:
    """Sign-invariant squared quaternion error per frame and joint.

    ``q`` and ``-q`` are the same rotation, so the error is the smaller of the two::

        quat_mse = min(|p - t|^2, |p + t|^2)      summed over the 4 components
                 = |p|^2 + |t|^2 - 2 |p . t|      (= 2 - 2 cos(theta / 2) for unit p, t)

    where theta is the rotation angle between ``p`` and ``t`` (see :func:`geodesic`). It
    is 0 for identical rotations and at most 2 (theta = pi). At a tie (p . t = 0, a 180
    degree difference) ``jnp.minimum`` splits the gradient between the two branches: finite.

    Args:
      pred: ``(B, T, J, 4)`` predicted quaternions (need not be exactly unit).
      target: ``(B, T, J, 4)`` true quaternions.

    Returns:
      ``(B, T, J)`` squared errors.
    """
    _check_pair(pred, target)
    minus = jnp.sum(jnp.square(pred - target), axis=-1)
    plus = jnp.sum(jnp.square(pred + target), axis=-1)
    return jnp.minimum(minus, plus)


def geodesic(pred: Array, target: Array) -> Array:
    """Rotation angle between predicted and true joint rotations, in radians.

    ``theta = quat.geodesic_angle(pred, target)`` in ``[0, pi]``, sign-invariant. Its
    gradient is finite at ``pred == target`` (angle 0, where arccos-based formulas give
    an infinite slope) and at a 180 degree difference.

    Args:
      pred: ``(B, T, J, 4)`` unit quaternions.
      target: ``(B, T, J, 4)`` unit quaternions.

    Returns:
      ``(B, T, J)`` angles in radians.
    """
    _check_pair(pred, target)
    return quat.geodesic_angle(pred, target)


def effort(poses: Array, fps: float, *, exact: bool = False) -> Array:
    """The Laban *weight effort* curve: mean angular speed over the joints, per frame.

    Per frame pair (t, t+1) and joint j, ``omega[t, j] = quat.angular_velocity(poses,
    1 / fps, axis=1, exact=exact)`` (rad/s), and::

        effort[b, t] = (1 / J) * sum_j |omega[b, t, j]|        in rad/s

    The thesis defines the weight effort as the *sum* over joints of the angular-velocity
    magnitude; this is that sum divided by J (a mean), so that the effort and the Laban
    loss keep their scale whatever the skeleton (43 joints or 5). Thesis effort = J * this.
    Scale, measured on the CMU salsa and indian clips at 30 fps (43 joints): the effort
    averages 0.7-0.9 rad/s (95th percentile ~1.5); a prediction frozen at the first frame
    scores a mean :func:`laban` of 0.7-1.1 against a mean :func:`quat_mse` of 0.08-0.10,
    so the two terms are within an order of magnitude at ``laban_weight = 1`` (with the
    thesis's sum the Laban term would be 43^2 ~ 1850 times larger).

    ``exact=False`` is the thesis's small-angle velocity omega = 2 vec(dq) / dt, whose
    magnitude is 2 sin(phi / 2) * fps for a rotation of phi per frame; ``exact=True`` is
    log(dq) / dt, magnitude phi * fps.

    Args:
      poses: ``(B, T, J, 4)`` unit quaternions, ``T >= 2``.
      fps: frames per second (a Python number or a scalar array).
      exact: see above.

    Returns:
      ``(B, T - 1)`` effort in rad/s; frame t is the motion from t to t + 1.
    """
    shape = _check_poses("poses", poses)
    _check_frames(shape, "effort")
    omega = quat.angular_velocity(poses, 1.0 / fps, axis=1, exact=exact)  # (B, T-1, J, 3)
    # NaN-safe: |omega| at omega = 0 (a joint holding still) has gradient 0, not NaN.
    return jnp.mean(_safe_norm(omega, axis=-1), axis=-1)


def laban(pred: Array, target: Array, fps: float, *, exact: bool = False) -> Array:
    """Laban effort loss: squared difference of predicted and true effort curves.

    Exactly::

        laban[b, t] = (effort(pred, fps)[b, t] - effort(target, fps)[b, t]) ** 2

    with :func:`effort` the *mean* over the J joints of the angular speed |omega| in rad/s.
    It is raw, in (rad/s)^2, not divided by anything else; the thesis's sum-over-joints
    version is J^2 times this value (absorb it into ``laban_weight`` to reproduce it).

    Gradient: finite everywhere. A joint of ``pred`` that is *exactly* still (omega = 0)
    gets gradient 0 from this term (|omega| has no preferred direction there; the safe norm
    returns the subgradient 0), so only the MSE term can start it moving; the slightest
    motion gets a push of full size, d|omega|/d omega = omega / |omega|.

    Args:
      pred: ``(B, T, J, 4)`` predicted unit quaternions, ``T >= 2``.
      target: ``(B, T, J, 4)`` true unit quaternions.
      fps: frames per second.
      exact: passed to :func:`effort`.

    Returns:
      ``(B, T - 1)`` squared effort differences in (rad/s)^2.
    """
    shape = _check_pair(pred, target)
    _check_frames(shape, "laban")
    return jnp.square(effort(pred, fps, exact=exact) - effort(target, fps, exact=exact))


def fk_position(pred: Array, target: Array, skel: Any, root_pos: Array | None = None) -> Array:
    """Squared distance between forward-kinematics joint positions, per frame and joint.

    Squared, with no square root, so it is smooth (gradient 0) at ``pred == target``.

    Both poses are put on the same skeleton at the same root position, so the root
    translation cancels and only the rotations matter: an error at the hips moves every
    joint below them, which is what this term adds over :func:`quat_mse`. The unit is the
    skeleton's offset unit squared (cm^2 for Mixamo BVH); ``fk_weight = 1 / L^2`` in
    :func:`total_loss` makes it dimensionless for a skeleton of size L. Optional: it only
    enters the training loss with a nonzero ``fk_weight``.

    Args:
      pred: ``(B, T, J, 4)`` predicted unit quaternions.
      target: ``(B, T, J, 4)`` true unit quaternions.
      skel: a :class:`dancejax.motion.skeleton.Skeleton` with J joints (hashable: close over it
        or pass it as a static argument under jit), or a ``(parents, offsets)`` pair as
        :func:`dancejax.motion.skeleton.forward_kinematics` takes.
      root_pos: ``(B, T, 3)`` root positions shared by both; ``None`` means the origin
        (the value does not change the loss).

    Returns:
      ``(B, T, J)`` squared distances.
    """
    b, t, j, _ = _check_pair(pred, target)
    if isinstance(skel, skeleton.Skeleton) and j != skel.num_joints:
        raise ValueError(f"poses have {j} joints but the skeleton has {skel.num_joints}")
    if root_pos is None:
        root_pos = jnp.zeros((3,), jnp.result_type(pred))  # broadcasts over (B, T)
    elif tuple(np.shape(root_pos)) != (b, t, 3):
        raise ValueError(f"root_pos: expected shape {(b, t, 3)}, got {tuple(np.shape(root_pos))}")
    # forward_kinematics raises ValueError itself for a (parents, offsets) pair of the
    # wrong size.
    p = skeleton.forward_kinematics(skel, root_pos, pred)
    q = skeleton.forward_kinematics(skel, root_pos, target)
    return jnp.sum(jnp.square(p - q), axis=-1)


# ----------------------------------------------------------------------------------------
# Schedules and the reduced training loss


def loss_weights(name: str, epoch: int, laban_weight: float = 1.0) -> dict[str, float]:
    """Weights of the MSE and Laban terms at ``epoch`` under the schedule ``name``.

    Epochs count from 1. Schedules:

    * ``"mse"``: mse 1, laban 0.
    * ``"laban"``: mse 0, laban ``laban_weight``.
    * ``"mse+laban"``: mse 1, laban ``laban_weight``.
    * ``"mse+laban-every-4"``: mse 1 always; laban ``laban_weight`` on every 4th epoch
      (epochs 4, 8, 12, ..., i.e. ``epoch % 4 == 0``) and 0 otherwise.
    * ``"nll"``, ``"nll+laban"`` (a mixture head, :mod:`dancejax.nn.mixture`): the negative
      log-likelihood of the true frame, weight 1 (key ``"nll"``), beside no Laban term or
      ``laban_weight`` of it (on the sampled frames); mse 0.

    Returns:
      ``{"mse": float, "laban": float}`` (and ``"nll"`` for the likelihood schedules),
      plain Python floats; pass them to the jitted step as arrays so that a change does
      not recompile.

    Raises:
      ValueError: unknown ``name``, an epoch below 1 or not an integer, a negative weight.
    """
    if name not in LOSS_SCHEDULES:
        raise ValueError(f"unknown loss schedule {name!r}; choose one of "
                         f"{', '.join(LOSS_SCHEDULES)}")
    if isinstance(epoch, bool) or not isinstance(epoch, numbers.Integral) or epoch < 1:
        raise ValueError(f"epoch must be an integer >= 1 (epochs count from 1), got {epoch!r}")
    w = float(laban_weight)
    if not w >= 0.0:  # also rejects NaN
        raise ValueError(f"laban_weight must be >= 0, got {laban_weight!r}")
    if name == "nll":
        return {"mse": 0.0, "laban": 0.0, "nll": 1.0}
    if name == "nll+laban":
        return {"mse": 0.0, "laban": w, "nll": 1.0}
    if name == "mse":
        return {"mse": 1.0, "laban": 0.0}
    if name == "laban":
        return {"mse": 0.0, "laban": w}
    if name == "mse+laban":
        return {"mse": 1.0, "laban": w}
    return {"mse": 1.0, "laban": w if epoch % 4 == 0 else 0.0}


def root_mse(pred: Array, target: Array) -> Array:
    """Squared error of the root features (normalised heading-frame velocity and height),
    mean over the 3: ``(B, T, 3)`` x2 -> ``(B, T)``."""
    if np.shape(pred) != np.shape(target) or np.shape(pred)[-1:] != (3,):
        raise ValueError(f"root features: expected two (B, T, 3), got {np.shape(pred)} and "
                         f"{np.shape(target)}")
    return jnp.mean(jnp.square(pred - target), axis=-1)


def contact_bce(logits: Array, labels: Array) -> Array:
    """Binary cross-entropy of foot-contact logits against 0/1 labels, elementwise:
    ``(B, T, 2)`` x2 -> ``(B, T, 2)``.

    NaN-safe: ``softplus(x) - x y`` with ``softplus = logaddexp(x, 0)``, which never
    exponentiates a large number and is smooth everywhere (gradient ``sigmoid(x) - y``,
    also at 0, where ``max(x, 0) + log1p(exp(-|x|))`` would give a one-sided one).
    """
    if np.shape(logits) != np.shape(labels):
        raise ValueError(f"contacts: shapes differ, {np.shape(logits)} and {np.shape(labels)}")
    x = jnp.asarray(logits)
    return jax.nn.softplus(x) - x * labels


def total_loss(pred: Array, target: Array, weights: Mapping[str, Any], fps: float, *,
               skel: Any = None, root_pos: Array | None = None, fk_weight: Any = 0.0,
               exact: bool = False, root: tuple[Array, Array, Array] | None = None,
               root_weight: Any = 1.0, contact_weight: Any = 0.5
               ) -> tuple[Array, dict[str, Array]]:
    """The weighted training loss and the mean of every term, for logging.

    ::

        loss = weights["mse"] * mean(quat_mse) + weights["laban"] * mean(laban)
             + weights.get("geodesic", 0) * mean(geodesic) + fk_weight * mean(fk_position)

    Every mean is over all elements of that term (B*T*J, or B*(T-1) for laban). The
    geodesic term is always computed and reported, with weight 0 unless ``weights`` has
    ``"geodesic"``. The FK term needs ``skel``; without one it is reported as 0 and
    ``fk_weight`` must be 0.

    Args:
      pred, target: ``(B, T, J, 4)`` unit quaternions, ``T >= 2``.
      weights: scalars (Python floats or 0-d arrays, traced under jit) with keys ``"mse"``
        and ``"laban"`` and optionally ``"geodesic"``; e.g. :func:`loss_weights`'s result.
      fps: frames per second, for the Laban term.
      skel, root_pos: see :func:`fk_position`.
      fk_weight: weight of the FK term (a scalar, may be traced).
      exact: passed to :func:`effort`.
      root: for a model that travels, ``(root_out (B, T, 5), root_target (B, T, 3),
        contacts (B, T, 2))``: adds ``root_weight * mean(root_mse)`` and
        ``contact_weight * mean(contact_bce)``, reported as ``"root"`` and ``"contact"``.

    Returns:
      ``(loss, terms)``: a scalar and ``{"mse", "geodesic", "laban", "fk"}`` scalars (and
      ``"root"``, ``"contact"`` given ``root``).
    """
    _check_pair(pred, target)
    missing = sorted({"mse", "laban"} - set(weights))
    unknown = sorted(set(weights) - {"mse", "laban", "geodesic"})
    if missing or unknown:
        raise ValueError(f"weights need keys 'mse' and 'laban' (optionally 'geodesic'); "
                         f"missing {missing}, unknown {unknown}")
    for k, v in list(weights.items()) + [("fk_weight", fk_weight)]:
        if np.ndim(v) != 0:
            raise ValueError(f"weight {k!r} must be a scalar, got shape {np.shape(v)}")
    if skel is None and isinstance(fk_weight, numbers.Number) and fk_weight != 0:
        raise ValueError("fk_weight is nonzero but no skeleton was given (skel=None)")

    terms = {
        "mse": jnp.mean(quat_mse(pred, target)),
        "geodesic": jnp.mean(geodesic(pred, target)),
        "laban": jnp.mean(laban(pred, target, fps, exact=exact)),
        "fk": (jnp.mean(fk_position(pred, target, skel, root_pos)) if skel is not None
               else jnp.zeros((), jnp.result_type(pred))),
    }
    loss = (weights["mse"] * terms["mse"] + weights["laban"] * terms["laban"]
            + weights.get("geodesic", 0.0) * terms["geodesic"])
    if skel is not None:
        loss = loss + fk_weight * terms["fk"]
    if root is not None:
        out, root_target, contacts = root
        terms["root"] = jnp.mean(root_mse(out[..., :3], root_target))
        terms["contact"] = jnp.mean(contact_bce(out[..., 3:], contacts))
        loss = loss + root_weight * terms["root"] + contact_weight * terms["contact"]
    return jnp.asarray(loss), terms
