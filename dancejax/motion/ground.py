"""The ground under the dancer: root travel in the dancer's own heading frame, foot contacts, and
planted feet that stay where they are (two-bone IK).

Conventions: Y is up (as in the BVH files), positions in the skeleton's units, quaternions
wxyz ``(..., 4)`` (:mod:`dancejax.motion.quat`); the *heading* of a root rotation is its twist
about Y, ``2 atan2(y, w)``. Plain arrays in and out (a skeleton enters as its parents and
offsets), so that the data pipeline, sampling and the metrics can all use it: the root
features and the floor in NumPy; the IK's quaternion products through
:mod:`dancejax.motion.quat` (``jax.numpy``, a few calls over all frames at once, not per
frame), read back as NumPy arrays.

* :func:`root_features` / :func:`integrate_root`: the root's horizontal velocity in the
  heading frame (forward = the heading-frame +Z, side = +X) and its height, per frame, and
  back. Velocity in the heading frame does not change when a whole dance is turned about
  Y, so it is what a model predicts (turn augmentation stays valid).
* :func:`integrate_root` keeps a dance of any length on a floor: beyond ``radius`` from
  its start the root is pulled back (a spring of rate ``pull`` per second on the distance
  past the radius), so a 10-minute dance does not walk off.
* :func:`floor_height`, :func:`foot_contacts`: where the floor is and which frames a foot
  is planted on it (low and slow), the training labels a model learns to predict.
* :func:`two_bone_ik`, :func:`lock_feet`: move a foot to a target by turning its hip and
  knee only (leg lengths kept), and keep planted feet still, blending in and out.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from dancejax.motion import quat

__all__ = ["CONTACT_HEIGHT", "CONTACT_SPEED", "find_feet", "floor_height", "foot_contacts",
           "heading", "integrate_root", "leg_chain", "lock_feet", "root_features",
           "two_bone_ik", "yaw_rotate"]

UP = 1  # the vertical axis
CONTACT_HEIGHT = 4.0  # a foot within this of the floor may be planted (units)
CONTACT_SPEED = 40.0  # ... if it moves slower than this horizontally (units/s)
FLOOR_PERCENTILE = 10.0  # the floor: this low percentile of a dance's lowest foot points
PULL_RADIUS = 150.0  # integrate_root: free travel within this distance of the start
PULL_RATE = 1.0  # ... and a pull back of this rate (1/s) on the distance beyond it


def heading(root_quats) -> np.ndarray:
    """The twist about Y (radians) of rotations ``(..., 4)`` wxyz: ``2 atan2(y, w)``.
    Undefined only for a root lying exactly on its side (``w = y = 0``), where it is 0."""
    q = np.asarray(root_quats, np.float64)
    return 2.0 * np.arctan2(q[..., 2], q[..., 0])


def yaw_rotate(xz, angle) -> np.ndarray:
    """Rotate horizontal vectors ``(..., 2)`` (x, z) about Y by ``angle (...)`` radians
    (the same turn as the rotation ``(cos a/2, 0, sin a/2, 0)``)."""
    xz = np.asarray(xz, np.float64)
    c, s = np.cos(angle), np.sin(angle)
    x, z = xz[..., 0], xz[..., 1]
    return np.stack([c * x + s * z, -s * x + c * z], axis=-1)


def root_features(root_pos, root_quats, fps: float) -> np.ndarray:
    """``root_pos (T, 3)``, ``root_quats (T, 4)`` -> ``(T, 3)``: per frame the root's
    horizontal velocity in its own heading frame (side, forward; units/s; frame 0 takes
    frame 1's) and its height.

    The velocity of frame t is ``(p[t] - p[t-1]) * fps`` turned by minus the heading of
    frame t, so :func:`integrate_root` with the same rotations gives ``root_pos`` back.
    """
    p = np.asarray(root_pos, np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 1:
        raise ValueError(f"root_pos: expected (T >= 1, 3), got {p.shape}")
    theta = heading(root_quats)
    v = np.zeros((len(p), 2))
    if len(p) > 1:
        v[1:] = np.diff(p[:, [0, 2]], axis=0) * fps
        v[0] = v[1]
    local = yaw_rotate(v, -theta)
    return np.concatenate([local, p[:, UP:UP + 1]], axis=1)


def integrate_root(features, root_quats, fps: float, start, *, radius: float = PULL_RADIUS,
                   pull: float = PULL_RATE) -> np.ndarray:
    """Root positions ``(T, 3)`` from :func:`root_features` ``(T, 3)`` and the rotations
    they are relative to, starting at ``start (3,)`` (only its x and z are used: frame 0
    stands there at its own height).

    Each frame moves by its velocity turned to the world by its heading. Beyond ``radius``
    from the start the move is pulled back by ``pull * (distance - radius) / fps`` toward
    the start (``pull = 0``: plain integration, which :func:`root_features` inverts).
    """
    f = np.asarray(features, np.float64)
    if f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"features: expected (T, 3), got {f.shape}")
    world = yaw_rotate(f[:, :2], heading(root_quats)) / fps  # (T, 2) steps
    origin = np.asarray(start, np.float64)[[0, 2]]
    out = np.empty((len(f), 3))
    here = origin.copy()
    for t in range(len(f)):
        if t > 0:
            here = here + world[t]
            away = here - origin
            dist = math.hypot(away[0], away[1])
            if pull > 0 and dist > radius:  # NaN-safe: dist > radius > 0 here
                here = here - away / dist * min(pull * (dist - radius) / fps, dist - radius)
        out[t, 0], out[t, 2] = here
    out[:, UP] = f[:, 2]
    return out


def floor_height(foot_heights) -> float:
    """The floor under a dance: a low percentile of its lowest foot point per frame
    (``foot_heights (T, P)``, the heights of its foot points)."""
    h = np.asarray(foot_heights, np.float64)
    return float(np.percentile(h.min(axis=-1), FLOOR_PERCENTILE))


def foot_contacts(foot_points, fps: float, floor: float, *, height: float = CONTACT_HEIGHT,
                  speed: float = CONTACT_SPEED) -> np.ndarray:
    """Which frames each foot is planted: ``foot_points (T, F, P, 3)`` (per foot its P
    points, e.g. ankle and toe) -> ``(T, F)`` bool.

    A foot is planted where one of its points is within ``height`` of ``floor`` and moves
    slower than ``speed`` horizontally (the speed of frame t is the mean of the moves into
    and out of it).
    """
    pts = np.asarray(foot_points, np.float64)
    if pts.ndim != 4 or pts.shape[-1] != 3:
        raise ValueError(f"foot_points: expected (T, F, P, 3), got {pts.shape}")
    low = pts[..., UP] - floor < height  # (T, F, P)
    step = np.linalg.norm(np.diff(pts[..., [0, 2]], axis=0), axis=-1) * fps  # (T-1, F, P)
    if len(pts) > 1:
        v = np.concatenate([step[:1], step]) + np.concatenate([step, step[-1:]])
        slow = v / 2.0 < speed
    else:
        slow = np.ones(low.shape, bool)
    return np.any(low & slow, axis=-1)


# ----------------------------------------------------------------------------------------
# Feet that stay where they are planted


_FOOT_NAMES = {"left": ("lfoot", "leftfoot", "l_foot", "left_foot", "lankle", "leftankle",
                        "l_ankle", "left_ankle"),
               "right": ("rfoot", "rightfoot", "r_foot", "right_foot", "rankle", "rightankle",
                         "r_ankle", "right_ankle")}


def find_feet(names: Sequence[str]) -> tuple[int, int] | None:
    """``(left, right)`` indices of the foot (ankle) joints, by name (CMU ``lFoot``,
    ``LeftFoot``, ``mixamorig:LeftFoot``, ``l_ankle``, ... in any letter case), or None."""
    plain = [n.split(":")[-1].lower() for n in names]
    found = []
    for side in ("left", "right"):
        hit = next((plain.index(c) for c in _FOOT_NAMES[side] if c in plain), None)
        if hit is None:
            return None
        found.append(hit)
    return found[0], found[1]


def leg_chain(parents: Sequence[int], ankle: int) -> tuple[int, int, int]:
    """``(hip, knee, ankle)`` joint indices of the leg ending in joint ``ankle``: the foot
    joint, its parent and grandparent (CMU: lThigh, lShin, lFoot)."""
    a = ankle
    k = parents[a]
    h = parents[k] if k >= 0 else -1
    if k < 0 or h < 0:
        raise ValueError(f"joint {ankle} has no knee and hip above it")
    return h, k, a


def _global_rotations(parents: Sequence[int], quats: np.ndarray) -> np.ndarray:
    """Local rotations ``(T, J, 4)`` -> global (world) rotations ``(T, J, 4)``."""
    g = np.empty_like(quats)
    for j, p in enumerate(parents):
        g[:, j] = quats[:, j] if p < 0 else np.asarray(quat.mul(g[:, p], quats[:, j]))
    return g


def _unit(v: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    # NaN-safe: a zero vector (a straight leg has no bend plane) takes the fallback.
    return np.where(n > 1e-9, v / np.where(n > 1e-9, n, 1.0), fallback)


def _angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle between vectors, atan2 of |a x b| and a . b (well conditioned at 0 and pi)."""
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, axis=-1))


def two_bone_ik(parents: Sequence[int], quats, positions, chain: tuple[int, int, int],
                target) -> np.ndarray:
    """Turn the hip and knee of ``chain = (hip, knee, ankle)`` so that the ankle reaches
    ``target (T, 3)`` (as near as the leg's length allows); returns new local rotations
    ``(T, J, 4)``. ``positions (T, J, 3)`` are the joints' world positions under ``quats``.

    The analytic two-bone solution: first bend the knee so that the hip-ankle distance is
    the hip-target distance (clamped to what the thigh and shin lengths can make), in the
    leg's own bend plane, then swing the whole leg at the hip onto the target. Leg lengths
    are kept (only rotations change) and the foot keeps its world rotation.
    """
    q = np.array(quats, np.float64)
    pos = np.asarray(positions, np.float64)
    tgt = np.asarray(target, np.float64)
    h, k, a = chain
    ph, pk, pa = pos[:, h], pos[:, k], pos[:, a]
    len_a = np.linalg.norm(pk - ph, axis=-1)
    len_b = np.linalg.norm(pa - pk, axis=-1)
    lo, hi = np.abs(len_a - len_b) + 1e-4, len_a + len_b - 1e-4
    d = np.clip(np.linalg.norm(tgt - ph, axis=-1), lo, np.maximum(hi, lo))
    # Current and wanted angles at the hip (between thigh and hip->ankle) and the knee.
    hip0 = _angle(pk - ph, pa - ph)
    knee0 = _angle(ph - pk, pa - pk)
    # NaN-safe: the law of cosines is clipped into arccos's domain, and its denominators
    # floored, for degenerate legs (a zero-length bone).
    hip1 = np.arccos(np.clip((len_a ** 2 + d ** 2 - len_b ** 2)
                             / np.maximum(2.0 * len_a * d, 1e-9), -1.0, 1.0))
    knee1 = np.arccos(np.clip((len_a ** 2 + len_b ** 2 - d ** 2)
                              / np.maximum(2.0 * len_a * len_b, 1e-9), -1.0, 1.0))
    up = np.broadcast_to(np.array([0.0, 0.0, 1.0]), ph.shape)
    bend = _unit(np.cross(pa - ph, pk - ph), _unit(np.cross(pa - ph, up), up))
    g = _global_rotations(parents, q)
    r_hip = np.asarray(quat.from_axis_angle(bend, hip1 - hip0))
    r_knee = np.asarray(quat.from_axis_angle(bend, knee1 - knee0))
    # The bend is applied first (it moves the ankle in the bend plane, to distance d from
    # the hip), then the swing of the whole leg at the hip from that ankle onto the target.
    g_hip = np.asarray(quat.mul(r_hip, g[:, h]))
    g_knee = np.asarray(quat.mul(r_knee, quat.mul(r_hip, g[:, k])))
    new_ankle = ph + np.asarray(quat.rotate(r_hip, pk - ph)) + np.asarray(
        quat.rotate(quat.mul(r_knee, r_hip), pa - pk))
    r_swing = quat.from_axis_angle(_unit(np.cross(new_ankle - ph, tgt - ph), bend),
                                   _angle(new_ankle - ph, tgt - ph))
    g_hip = np.asarray(quat.mul(r_swing, g_hip))
    g_knee = np.asarray(quat.mul(r_swing, g_knee))
    parent_h = parents[h]
    g_parent = g[:, parent_h] if parent_h >= 0 else np.tile([1.0, 0, 0, 0], (len(q), 1))
    q[:, h] = np.asarray(quat.mul(quat.conj(g_parent), g_hip))
    # Bones between the hip and the knee, or the knee and the ankle (a thigh split in two
    # halves), keep their local rotations: they turn with the joint above them.
    turned_h = quat.mul(g_hip, quat.conj(g[:, h]))
    turned_k = quat.mul(g_knee, quat.conj(g[:, k]))
    q[:, k] = np.asarray(quat.mul(quat.conj(quat.mul(turned_h, g[:, parents[k]])), g_knee))
    q[:, a] = np.asarray(quat.mul(quat.conj(quat.mul(turned_k, g[:, parents[a]])),
                                  g[:, a]))  # the foot's world turn kept
    return q.astype(np.float32)


def _segments(mask: np.ndarray) -> list[tuple[int, int]]:
    """``[(start, stop), ...]`` of the runs of True in a 1-D bool array."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    return list(zip(edges[::2], edges[1::2]))


def lock_feet(parents: Sequence[int], quats, positions, chains: Sequence[tuple[int, int, int]],
              contacts, *, blend: int = 4, min_frames: int = 3, floor: float | None = None,
              at=None) -> np.ndarray:
    """Keep planted feet where they were planted: ``contacts (T, F)`` bool per leg of
    ``chains``; returns new local rotations ``(T, J, 4)``.

    Each run of at least ``min_frames`` planted frames holds its ankle at its position on
    the run's first frame (horizontally; vertically at that height, or at ``floor`` if it
    was below it); over ``blend`` frames before and after a run the target eases from the
    foot's own path to the lock and back (smoothstep weights), so nothing jumps. The legs
    are moved by :func:`two_bone_ik`; ``positions (T, J, 3)`` are the world positions
    under ``quats``. ``at (T, F, 3)``: where each leg's ankle goes instead, frame by frame
    through each run and its blends (e.g. where another skeleton's dance plants it).
    """
    q = np.array(quats, np.float32)
    pos = np.asarray(positions, np.float64)
    con = np.asarray(contacts, bool)
    n = len(q)
    for leg, chain in enumerate(chains):
        ankle = pos[:, chain[2]]
        target = ankle.copy()
        weight = np.zeros(n)
        for s, e in _segments(con[:, leg]):
            if e - s < min_frames:
                continue
            lo, hi = max(s - blend, 0), min(e + blend, n)
            lock = np.array(np.broadcast_to(ankle[s], (hi - lo, 3)) if at is None
                            else np.asarray(at, np.float64)[lo:hi, leg])
            if floor is not None:
                lock[:, UP] = np.maximum(lock[:, UP], floor)
            ramp = np.ones(hi - lo)
            for i, t in enumerate(range(lo, hi)):
                x = (t - (s - blend)) / blend if t < s else ((e - 1 + blend - t) / blend
                                                             if t >= e else 1.0)
                ramp[i] = min(max(x, 0.0), 1.0) ** 2 * (3.0 - 2.0 * min(max(x, 0.0), 1.0))
            w = np.maximum(weight[lo:hi], ramp)
            target[lo:hi] = (w[:, None] * lock + (1.0 - w[:, None]) * ankle[lo:hi])
            weight[lo:hi] = w
        moved = weight > 0
        if moved.any():
            q[moved] = two_bone_ik(parents, q[moved], pos[moved], chain, target[moved])
    return q
