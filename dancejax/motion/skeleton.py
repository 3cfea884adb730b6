"""Skeletons, BVH channels <-> poses, forward kinematics and resampling.

A *pose* sequence is ``root_pos (F, 3)`` (the first root's translation, in the file's
units) and ``quats (F, J, 4)`` (each joint's local rotation relative to its parent, wxyz,
unit norm; see :mod:`dancejax.motion.quat`). Euler angles exist only at the BVH boundary
(:func:`motion_to_pose`, :func:`pose_to_motion`), each joint in its own channel order.

What the pose does not carry: position channels on non-root joints and on extra roots
(they are read as the joint's OFFSET by forward kinematics and written back as the
OFFSET by :func:`pose_to_motion`). CMU and Mixamo clips have none.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from dancejax.core import shapes
from dancejax.motion import bvh, quat

__all__ = [
    "Skeleton",
    "motion_to_pose",
    "pose_to_motion",
    "forward_kinematics",
    "end_site_positions",
    "motion_positions",
    "positions",
    "points",
    "foot_points",
    "resample",
    "make_continuous",
    "rotation_groups",
]

_POSITION = ("Xposition", "Yposition", "Zposition")
_ROTATION = ("Xrotation", "Yrotation", "Zrotation")
_DICT_KEYS = ("names", "parents", "offsets", "channels", "end_sites")

Vec3 = bvh.Vec3


@dataclasses.dataclass(frozen=True)
class Skeleton:
    """A joint hierarchy: hashable (usable as a static argument of ``jax.jit``).

    Fields, per joint in file (depth-first) order:
      names:     joint names, unique.
      parents:   parent index, -1 for a root; parents come before children.
      offsets:   (x, y, z) offset from the parent, in the file's units.
      channels:  BVH channel names in file order, e.g. ``("Zrotation", "Xrotation",
                 "Yrotation")``.
      end_sites: ((joint, (x, y, z)), ...) End Site offsets, sorted by joint.
    """

    names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: tuple[Vec3, ...]
    channels: tuple[tuple[str, ...], ...]
    end_sites: tuple[tuple[int, Vec3], ...] = ()

    def __post_init__(self) -> None:
        h = bvh.check_hierarchy(self.names, self.parents, self.offsets, self.channels,
                                self.end_sites)
        for field, value in h._asdict().items():
            object.__setattr__(self, field, value)

    # ---------------------------------------------------------------- construction

    @classmethod
    def from_motion(cls, motion: bvh.Motion) -> "Skeleton":
        return cls(
            names=motion.names,
            parents=tuple(int(p) for p in motion.parents),
            offsets=tuple(tuple(float(x) for x in o) for o in motion.offsets),
            channels=motion.channels,
            end_sites=motion.end_sites,
        )

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: plain lists, strings, ints and floats."""
        return {
            "names": list(self.names),
            "parents": list(self.parents),
            "offsets": [list(o) for o in self.offsets],
            "channels": [list(c) for c in self.channels],
            "end_sites": [[j, list(o)] for j, o in self.end_sites],
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "Skeleton":
        """Inverse of :meth:`to_dict`. Raises ValueError on unknown, missing or bad keys."""
        if not isinstance(data, Mapping):
            raise ValueError(f"a skeleton must be a JSON object, got {type(data).__name__}")
        unknown = sorted(set(data) - set(_DICT_KEYS))
        missing = [k for k in _DICT_KEYS if k not in data]
        if unknown or missing:
            raise ValueError(f"skeleton keys: unknown {unknown}, missing {missing}")
        return cls(**{k: data[k] for k in _DICT_KEYS})

    # ---------------------------------------------------------------- properties

    @property
    def num_joints(self) -> int:
        return len(self.names)

    @property
    def root_channels(self) -> tuple[str, ...]:
        """Channels of the (first) root, e.g. CMU's ``Xposition ... Xrotation``."""
        return self.channels[0]

    @property
    def rotation_orders(self) -> tuple[str, ...]:
        """Per joint the axes of its rotation channels in file order, e.g. ``"ZXY"``.

        ``""`` for a joint without rotation channels; fewer than 3 letters for a joint
        with only some rotation channels.
        """
        return tuple("".join(c[0] for c in chans if c in _ROTATION) for chans in self.channels)

    @property
    def channel_slices(self) -> tuple[slice, ...]:
        """Per joint, its columns in ``Motion.values``."""
        return bvh.channel_slices(self.channels)

    @property
    def num_channels(self) -> int:
        return sum(len(c) for c in self.channels)

    def __repr__(self) -> str:
        return f"Skeleton({self.num_joints} joints, root {self.names[0]!r})"


# ------------------------------------------------------------------------ batching

# The NumPy-facing conversions below run jitted kernels on inputs whose leading axis is
# padded to a power of two (dancejax.core.shapes.bucketed): clips of every length then share a
# handful of compiled programs (eager jnp ops would recompile for every new clip length).
_from_euler = jax.jit(quat.from_euler, static_argnums=1)
_to_euler = jax.jit(quat.to_euler, static_argnums=1)
_slerp = jax.jit(quat.slerp)
_continuous = jax.jit(lambda q: quat.make_continuous(q, axis=0))


def make_continuous(quats) -> np.ndarray:
    """:func:`dancejax.motion.quat.make_continuous` along axis 0 of ``quats (T, ..., 4)``, for
    NumPy arrays of any length (a few compiled programs serve every length)."""
    q = np.asarray(quats, np.float32)
    chunk = max(shapes.MAX_ROWS // max(int(np.prod(q.shape[1:-1])), 1), 2)
    if len(q) <= chunk:
        return shapes.bucketed(_continuous, q)
    # In pieces, each led by the previous piece's last (already continuous) frame: every
    # frame is compared with the same neighbour as in one call, so the result is the same.
    out = np.empty_like(q)
    out[:chunk] = shapes.bucketed(_continuous, q[:chunk])
    for start in range(chunk, len(q), chunk - 1):
        piece = np.concatenate([out[start - 1:start], q[start:start + chunk - 1]])
        out[start:start + len(piece) - 1] = shapes.bucketed(_continuous, piece)[1:]
    return out


# ------------------------------------------------------------------------ channels


def _full_order(axes: str) -> str:
    """A 3-letter Euler order starting with ``axes``; the missing axes get angle 0."""
    return axes + "".join(a for a in "XYZ" if a not in axes)


def rotation_groups(skel: Skeleton) -> dict[str, tuple[list[int], list[list[int]]]]:
    """Euler order -> (joints, their value columns per axis in that order).

    Joints without rotation channels are in no group. A joint with fewer than 3 rotation
    channels is in the group of its completed order with -1 for the missing columns.
    """
    groups: dict[str, tuple[list[int], list[list[int]]]] = {}
    for j, (chans, sl, axes) in enumerate(
            zip(skel.channels, skel.channel_slices, skel.rotation_orders)):
        if not axes:
            continue
        col = {c[0]: sl.start + i for i, c in enumerate(chans) if c in _ROTATION}
        order = _full_order(axes)
        joints, cols = groups.setdefault(order, ([], []))
        joints.append(j)
        cols.append([col.get(a, -1) for a in order])
    return groups


def _root_position_columns(skel: Skeleton) -> list[int]:
    """Column of the root's X, Y, Z position channel, -1 where it has none."""
    sl = skel.channel_slices[0]
    return [sl.start + skel.channels[0].index(c) if c in skel.channels[0] else -1
            for c in _POSITION]


def motion_to_pose(motion: bvh.Motion) -> tuple[np.ndarray, np.ndarray]:
    """BVH channels -> ``(root_pos (F, 3) float32, quats (F, J, 4) float32)``.

    The root position is the first root's position channels (0 where it has none);
    each joint's rotation comes from its rotation channels in its own order. Joints
    without rotation channels get the identity. ``quats`` is hemisphere-continuous in
    time (:func:`dancejax.motion.quat.make_continuous`).
    """
    skel = Skeleton.from_motion(motion)
    values = motion.values
    num_frames, num = motion.num_frames, skel.num_joints
    root = np.zeros((num_frames, 3), np.float64)
    for axis, col in enumerate(_root_position_columns(skel)):
        if col >= 0:
            root[:, axis] = values[:, col]

    quats = np.zeros((num_frames, num, 4), np.float32)
    quats[..., 0] = 1.0
    padded = np.concatenate([values, np.zeros((num_frames, 1))], axis=1)  # column -1 -> 0
    for order, (joints, cols) in rotation_groups(skel).items():
        angles = padded[:, np.asarray(cols)]  # (F, n, 3), float64
        # Reduce to [-180, 180) in float64 before float32 (CMU roots reach ±2800°): the
        # rotation is the same, and float32 keeps ~1e-5° instead of ~2e-4°.
        angles = np.remainder(angles + 180.0, 360.0) - 180.0
        flat = angles.astype(np.float32).reshape(-1, 3)
        quats[:, joints] = shapes.rowwise(lambda a: _from_euler(a, order), flat).reshape(
            num_frames, len(joints), 4)
    quats = make_continuous(quats)
    return root.astype(np.float32), quats


def pose_to_motion(skeleton: Skeleton, root_pos, quats, frame_time: float) -> bvh.Motion:
    """``(root_pos (F, 3), quats (F, J, 4))`` -> a :class:`dancejax.motion.bvh.Motion`.

    The inverse of :func:`motion_to_pose`: Euler angles in each joint's own channel order
    (:func:`dancejax.motion.quat.to_euler`), unwrapped in time per channel (no ±360° jumps, so a
    later low-pass filter sees none); the root position into the root's position
    channels; any other position channel set to that joint's offset component.
    """
    root_pos = np.asarray(root_pos, np.float64)
    q = np.asarray(quats)
    num = skeleton.num_joints
    if q.ndim != 3 or q.shape[1:] != (num, 4):
        raise ValueError(f"quats: expected (F, {num}, 4), got {q.shape}")
    num_frames = q.shape[0]
    if root_pos.shape != (num_frames, 3):
        raise ValueError(f"root_pos: expected ({num_frames}, 3), got {root_pos.shape}")

    values = np.zeros((num_frames, skeleton.num_channels), np.float64)
    for j, (chans, sl) in enumerate(zip(skeleton.channels, skeleton.channel_slices)):
        for i, c in enumerate(chans):
            if c in _POSITION:
                values[:, sl.start + i] = skeleton.offsets[j][_POSITION.index(c)]
    for axis, col in enumerate(_root_position_columns(skeleton)):
        if col >= 0:
            values[:, col] = root_pos[:, axis]
    for order, (joints, cols) in rotation_groups(skeleton).items():
        cols = np.asarray(cols)
        keep = cols >= 0  # drop the angles of axes the joint has no channel for
        # Frames a block at a time (MAX_ROWS rotations: 24,385 frames at 43 joints), so a
        # long dance never holds all its rotations in float32 and float64 at once.
        block = max(shapes.MAX_ROWS // len(joints), 1)
        for f0 in range(0, num_frames, block):
            flat = np.asarray(q[f0:f0 + block, joints], np.float32).reshape(-1, 4)
            angles = shapes.bucketed(lambda x: _to_euler(x, order), flat)
            angles = angles.astype(np.float64).reshape(-1, len(joints), 3)
            values[f0:f0 + block, cols[keep]] = angles[:, keep]
        for c in cols[keep]:  # column by column: np.unwrap's temporaries stay small
            values[:, c] = np.unwrap(values[:, c], period=360.0)
    return bvh.Motion(
        names=skeleton.names,
        parents=np.asarray(skeleton.parents, np.int64),
        offsets=np.asarray(skeleton.offsets, np.float64),
        channels=skeleton.channels,
        end_sites=skeleton.end_sites,
        frame_time=frame_time,
        values=values,
    )


# ------------------------------------------------------------------------ kinematics


def _parents_offsets(skel) -> tuple[tuple[int, ...], Any]:
    if isinstance(skel, Skeleton):
        return skel.parents, skel.offsets
    try:
        parents, offsets = skel
    except (TypeError, ValueError):
        raise ValueError("expected a Skeleton or a (parents, offsets) pair") from None
    parents = tuple(int(p) for p in np.asarray(parents).reshape(-1))
    for j, p in enumerate(parents):
        if not -1 <= p < j:
            raise ValueError(f"parents: joint {j} has parent {p}; parents must come first")
    return parents, offsets


@functools.lru_cache(maxsize=64)
def _levels(parents: tuple[int, ...]):
    """Joints grouped by depth: per level (joints, index of each parent in the level above),
    and the permutation from level order back to joint order."""
    depth: list[int] = []
    for p in parents:
        depth.append(0 if p < 0 else depth[p] + 1)
    levels, pos_in_level = [], {}
    for d in range(max(depth) + 1):
        joints = [j for j, dj in enumerate(depth) if dj == d]
        for k, j in enumerate(joints):
            pos_in_level[j] = k
        par = [pos_in_level[parents[j]] if d else -1 for j in joints]
        levels.append((np.asarray(joints), np.asarray(par)))
    order = np.concatenate([j for j, _ in levels])
    return levels, np.argsort(order)


def _global(skel, root_pos, quats):
    """Global rotations ``(..., J, 4)`` and positions ``(..., J, 3)``.

    One step per depth level (each level's parents are all in the level above), not per
    joint: 8 steps for the 43-joint CMU skeleton, which keeps compile times short.
    """
    parents, offsets = _parents_offsets(skel)
    quats = jnp.asarray(quats)
    if not jnp.issubdtype(quats.dtype, jnp.floating):
        quats = quats.astype(jnp.result_type(float))
    num = len(parents)
    if quats.ndim < 2 or quats.shape[-2:] != (num, 4):
        raise ValueError(f"quats: expected (..., {num}, 4), got {quats.shape}")
    root_pos = jnp.asarray(root_pos, quats.dtype)
    if root_pos.shape[-1:] != (3,):
        raise ValueError(f"root_pos: expected (..., 3), got {root_pos.shape}")
    offsets = jnp.asarray(offsets, quats.dtype)
    if offsets.shape != (num, 3):
        raise ValueError(f"offsets: expected ({num}, 3), got {offsets.shape}")
    batch = jnp.broadcast_shapes(root_pos.shape[:-1], quats.shape[:-2])
    quats = jnp.broadcast_to(quats, (*batch, num, 4))
    levels, back = _levels(parents)

    roots, _ = levels[0]
    first = jnp.asarray(roots == 0, quats.dtype)[:, None]  # only joint 0 takes root_pos
    rot = quats[..., roots, :]
    pos = offsets[roots] + first * root_pos[..., None, :]
    pos = jnp.broadcast_to(pos, (*batch, len(roots), 3))
    rots, poss = [rot], [pos]
    for joints, par in levels[1:]:
        parent_rot = rot[..., par, :]
        pos = pos[..., par, :] + quat.rotate(parent_rot, offsets[joints])
        rot = quat.mul(parent_rot, quats[..., joints, :])
        rots.append(rot)
        poss.append(pos)
    rot = jnp.concatenate(rots, axis=-2)[..., back, :]
    pos = jnp.concatenate(poss, axis=-2)[..., back, :]
    return rot, pos


def forward_kinematics(skeleton, root_pos, quats) -> jax.Array:
    """World positions of every joint. Differentiable and jittable.

    Global rotation of ``j`` = global(parent) · local(j); position of ``j`` =
    position(parent) + rotate(global(parent), offset_j); the first root sits at
    ``root_pos + offset_root`` (as a BVH root's position channels add to its OFFSET),
    other roots at their offset.

    Args:
      skeleton: a :class:`Skeleton`, or a ``(parents, offsets)`` pair with ``parents``
        static ints (J,) and ``offsets`` (J, 3) (may be traced).
      root_pos: ``(..., 3)``.
      quats: ``(..., J, 4)`` local rotations; batch shape broadcastable with root_pos's.

    Returns:
      ``(..., J, 3)`` in the offsets' units, dtype of ``quats``.
    """
    return _global(skeleton, root_pos, quats)[1]


def end_site_positions(skeleton: Skeleton, root_pos, quats) -> jax.Array:
    """World positions of the End Sites, ``(..., S, 3)`` in ``skeleton.end_sites`` order."""
    rot, pos = _global(skeleton, root_pos, quats)
    joints = np.asarray([j for j, _ in skeleton.end_sites], np.int64)
    offsets = jnp.asarray(np.asarray([o for _, o in skeleton.end_sites]).reshape(-1, 3),
                          pos.dtype)
    return pos[..., joints, :] + quat.rotate(rot[..., joints, :], offsets)


def motion_positions(motion: bvh.Motion) -> np.ndarray:
    """NumPy path: joint world positions of a BVH clip, ``(F, J, 3)`` float32."""
    root, quats = motion_to_pose(motion)
    return shapes.bucketed(_fk_jit(Skeleton.from_motion(motion)), root, quats)


@functools.lru_cache(maxsize=8)
def _fk_jit(skel: Skeleton):
    return jax.jit(functools.partial(forward_kinematics, skel))


FK_CHUNK = 2048  # frames per jitted forward-kinematics call: one compiled shape


def positions(skel: Skeleton, root, quats) -> np.ndarray:
    """Joint world positions ``(T, J, 3)`` float32 of ``root (T, 3)``, ``quats (T, J, 4)``.

    :func:`forward_kinematics`, run in chunks of a fixed size (:func:`dancejax.core.shapes.
    chunked`) so that clips of every length share one compiled program.
    """
    root = np.asarray(root, np.float32)
    quats = np.asarray(quats, np.float32)
    if quats.ndim != 3 or quats.shape[1:] != (skel.num_joints, 4):
        raise ValueError(f"quats: expected (T, {skel.num_joints}, 4), got {quats.shape}")
    if root.shape != (quats.shape[0], 3):
        raise ValueError(f"root: expected ({quats.shape[0]}, 3), got {root.shape}")
    return shapes.chunked(_fk_jit(skel), root, quats, chunk=FK_CHUNK).astype(np.float32)


@functools.lru_cache(maxsize=8)
def _points_jit(skel: Skeleton):
    def fn(root, quats):
        joints = forward_kinematics(skel, root, quats)
        sites = end_site_positions(skel, root, quats)
        return jnp.concatenate([joints, sites.astype(joints.dtype)], axis=-2)
    return jax.jit(fn)


def points(skel: Skeleton, root, quats) -> np.ndarray:
    """World positions of every joint, then every End Site (``skel.end_sites`` order),
    ``(T, J + S, 3)`` float32, for ``root (T, 3)`` and ``quats (T, J, 4)``; in chunks of
    one compiled shape, like :func:`positions`."""
    root = np.asarray(root, np.float32)
    quats = np.asarray(quats, np.float32)
    if quats.ndim != 3 or quats.shape[1:] != (skel.num_joints, 4) or not len(quats):
        raise ValueError(f"quats: expected (T >= 1, {skel.num_joints}, 4), got {quats.shape}")
    if root.shape != (quats.shape[0], 3):
        raise ValueError(f"root: expected ({quats.shape[0]}, 3), got {root.shape}")
    return shapes.chunked(_points_jit(skel), root, quats, chunk=FK_CHUNK).astype(np.float32)


def foot_points(skel: Skeleton, root, quats, feet) -> np.ndarray:
    """World positions of each foot's points ``(T, F, P, 3)``: per foot joint in ``feet``
    (indices) the joint itself (the ankle) and its End Sites (the toe); P is the most any
    foot has, a foot with fewer repeats its last point."""
    pts = points(skel, root, quats)
    j = skel.num_joints
    per = [[f] + [j + i for i, (site, _) in enumerate(skel.end_sites) if site == f]
           for f in feet]
    p = max(len(x) for x in per)
    idx = np.asarray([x + [x[-1]] * (p - len(x)) for x in per])  # (F, P)
    return pts[:, idx].astype(np.float32)


# ------------------------------------------------------------------------ resampling


def resample(root_pos, quats, src_fps: float, dst_fps: float) -> tuple[np.ndarray, np.ndarray]:
    """Change the frame rate of a pose sequence.

    If ``src_fps / dst_fps`` is an integer ``k`` (within 1e-6 relative; e.g. 120 -> 30,
    and CMU's 1 / 0.00833333 = 120.0000048 -> 30), frames ``0, k, 2k, ...`` are taken.
    Otherwise the sequence is sampled at times ``n / dst_fps`` for
    ``n = 0 .. floor((F - 1) * dst_fps / src_fps)``: the root linearly, rotations by
    :func:`dancejax.motion.quat.slerp`.

    Args:
      root_pos: ``(F, 3)``.
      quats: ``(F, J, 4)`` unit quaternions.
      src_fps, dst_fps: positive frame rates.

    Returns:
      ``(root_pos (N, 3), quats (N, J, 4))`` float32 NumPy arrays.
    """
    root_pos = np.asarray(root_pos, np.float32)
    quats = np.asarray(quats, np.float32)
    if quats.ndim != 3 or quats.shape[-1] != 4 or quats.shape[0] < 1:
        raise ValueError(f"quats: expected (F >= 1, J, 4), got {quats.shape}")
    if root_pos.shape != (quats.shape[0], 3):
        raise ValueError(f"root_pos: expected ({quats.shape[0]}, 3), got {root_pos.shape}")
    for name, fps in (("src_fps", src_fps), ("dst_fps", dst_fps)):
        if not (isinstance(fps, (int, float, np.number)) and math.isfinite(fps) and fps > 0):
            raise ValueError(f"{name} must be a positive number, got {fps!r}")
    ratio = float(src_fps) / float(dst_fps)
    k = round(ratio)
    if k >= 1 and abs(ratio - k) <= 1e-6 * k:
        return root_pos[::k].copy(), quats[::k].copy()

    num_frames = quats.shape[0]
    # A hair of slack so that an exact product (e.g. 239 * 50 / 120 ... = 99.58) is
    # not lost to rounding when it lands on an integer.
    count = math.floor((num_frames - 1) / ratio + 1e-9) + 1
    t = np.minimum(np.arange(count) * ratio, num_frames - 1)  # in source frames
    i0 = np.minimum(np.floor(t).astype(np.int64), max(num_frames - 2, 0))
    i1 = np.minimum(i0 + 1, num_frames - 1)
    frac = (t - i0).astype(np.float32)
    root = root_pos[i0] + frac[:, None] * (root_pos[i1] - root_pos[i0])
    num = quats.shape[1]
    rot = shapes.rowwise(_slerp, quats[i0].reshape(-1, 4), quats[i1].reshape(-1, 4),
                    np.repeat(frac, num)).reshape(count, num, 4)
    return root.astype(np.float32), rot.astype(np.float32)
