"""The figure people see: a skeleton's bones as capsules, their sides, sizes and colours,
where the floor is and where a camera should look.

Shared by the glTF body mesh (:mod:`dancejax.formats.gltf`), the browser page
(:mod:`dancejax.formats.page`) and the 3D video (:mod:`dancejax.formats.video`), so that all
three show the same figure.

A figure has ``P = J + S`` *points*: the J joints, then the S End Sites in
``Skeleton.end_sites`` order. A *bone* is a segment between two points: from each joint's
parent to the joint, and from a joint to each of its End Sites. Bones shorter than
:data:`MIN_BONE` × the skeleton's height are left out (CMU and Mixamo files have
zero-length offsets); a joint with no bone at all gets a *marker* instead (a ball), so
that every joint is seen. Every bone moves rigidly with its *owner*, the joint at its
start (a bone from parent to child turns with the parent's rotation).

Units are the file's (BVH: centimetre-like, Y up). NumPy only; the world positions of
the points come from :func:`dancejax.motion.skeleton.points`.
"""

from __future__ import annotations

import functools
import math
from typing import Any, NamedTuple

import numpy as np



# A skeleton comes in as a dancejax.motion.skeleton.Skeleton (names, parents, offsets, end_sites
# are all that is read): this module is geometry on plain arrays, below the skeleton.
Skeleton = Any

__all__ = [
    "AZIMUTH",
    "COLOURS",
    "ELEVATION",
    "FOV",
    "LEASH",
    "LOOK",
    "MIN_BONE",
    "Figure",
    "camera_distance",
    "facing",
    "floor_height",
    "follow",
    "make",
    "rest_points",
    "side",
    "skeleton_height",
]

MIN_BONE = 1e-4  # bones shorter than this fraction of the height are left out
LEASH = 0.35  # the camera target follows the root once it is this many heights away
# The page's and the video's camera: vertical field of view; a three-quarter view turned
# AZIMUTH degrees from the way the dancer first faces, looking down ELEVATION degrees.
# It looks at a point LOOK heights above the floor over the camera target.
FOV, AZIMUTH, ELEVATION, LOOK = 40.0, 35.0, 12.0, 0.45
# sRGB 0-255 per side: the stick-figure video's red/blue (dancejax.formats.viz), a dark centre.
COLOURS = {"left": (200, 60, 50), "right": (40, 80, 160), "centre": (70, 70, 78)}


class Figure(NamedTuple):
    """A skeleton's bones. Fields (B bones, J joints, P = J + S points):

    start, end:   (B,) int, the bone's two points (indices into ``points``).
    owner:        (B,) int, the joint that carries the bone (``start``'s joint).
    local_end:    (B, 3) float, ``end`` in the owner's frame (its OFFSET or End Site
                  OFFSET; ``start`` is the owner's origin).
    radius:       (B,) float, capsule radius in file units.
    sides:        (B,) ``"left"``, ``"right"`` or ``"centre"``.
    joint_radius: (J,) float, ball radius of each joint (0: no ball).
    joint_sides:  (J,) the side of each joint.
    height:       the rest pose's height (positive; 1.0 for a skeleton of one point).
    """

    start: np.ndarray
    end: np.ndarray
    owner: np.ndarray
    local_end: np.ndarray
    radius: np.ndarray
    sides: tuple[str, ...]
    joint_radius: np.ndarray
    joint_sides: tuple[str, ...]
    height: float


# ----------------------------------------------------------------------------- names


def side(name: str) -> str:
    """``"left"``, ``"right"`` or ``"centre"`` from a joint name.

    Left: ``lForeArm``, ``LeftArm``, ``mixamorig:LeftHand``, ``l_knee``, ``thigh_l``,
    ``Arm.L`` (prefixes as in CMU and Mixamo files, suffixes as in Unreal and Blender);
    right the same with ``r``/``Right``. The figure's colours everywhere (glTF, page,
    video, the gif stick figure) come from it.
    """
    base = name.split(":")[-1]
    low = base.lower()
    for word, letter in (("left", "l"), ("right", "r")):
        if low.startswith(word) or (len(base) > 1 and base[0] == letter
                                    and (base[1].isupper() or base[1] == "_")):
            return word
        if len(low) > 2 and low[-2] in "._" and low[-1] == letter:
            return word
    return "centre"


# ----------------------------------------------------------------------------- geometry


def rest_points(skel: Skeleton) -> np.ndarray:
    """``(P, 3)`` float64: every joint and End Site with all rotations the identity."""
    offsets = np.asarray(skel.offsets, np.float64).reshape(-1, 3)
    pos = np.zeros_like(offsets)
    for j, p in enumerate(skel.parents):
        pos[j] = offsets[j] + (pos[p] if p >= 0 else 0.0)
    sites = [pos[j] + np.asarray(o, np.float64) for j, o in skel.end_sites]
    return np.concatenate([pos, np.asarray(sites).reshape(-1, 3)])


def skeleton_height(skel: Skeleton) -> float:
    """The rest pose's vertical (Y) extent; where that is zero (a flat skeleton) its
    largest extent on any axis; 1.0 for a skeleton that is one point."""
    p = rest_points(skel)
    extent = p.max(axis=0) - p.min(axis=0)
    for h in (extent[1], extent.max()):
        if math.isfinite(h) and h > 0:
            return float(h)
    return 1.0


@functools.lru_cache(maxsize=16)
def make(skel: Skeleton) -> Figure:
    """The bones, their radii and sides, and the joint balls of ``skel`` (cached)."""
    num = skel.num_joints
    height = skeleton_height(skel)
    offsets = np.asarray(skel.offsets, np.float64).reshape(-1, 3)
    start, end, owner, local = [], [], [], []
    for j, p in enumerate(skel.parents):
        if p >= 0:
            start.append(p), end.append(j), owner.append(p), local.append(offsets[j])
    for s, (j, off) in enumerate(skel.end_sites):
        start.append(j), end.append(num + s), owner.append(j), local.append(off)
    local = np.asarray(local, np.float64).reshape(-1, 3)
    length = np.linalg.norm(local, axis=-1)
    keep = length > MIN_BONE * height
    start, end, owner = (np.asarray(a, np.int64)[keep] for a in (start, end, owner))
    local, length = local[keep], length[keep]
    # Thicker for longer bones, within limits set by the whole figure's size: a thigh
    # comes out ~4 cm in radius on a 170-cm figure, a finger ~1.4 cm.
    radius = np.clip(0.12 * length, 0.008 * height, 0.03 * height)
    joint_sides = tuple(side(n) for n in skel.names)
    point_side = joint_sides + tuple(joint_sides[j] for j, _ in skel.end_sites)
    sides = tuple(point_side[e] for e in end)  # a bone takes its far end's side

    joint_radius = np.zeros(num)
    for b in range(len(start)):
        for point in (start[b], end[b]):
            if point < num:
                joint_radius[point] = max(joint_radius[point], 1.15 * radius[b])
    joint_radius[joint_radius == 0] = 0.02 * height  # a joint without bones: a marker
    return Figure(start, end, owner, local, radius, sides, joint_radius, joint_sides,
                  height)


# ----------------------------------------------------------------------------- the scene


def floor_height(fig: Figure, pts) -> float:
    """The floor under the figure: the lowest point of any capsule or ball over all
    frames of ``pts (F, P, 3)`` (Y up)."""
    y = np.asarray(pts, np.float64)[..., 1]
    num = len(fig.joint_radius)
    lows = [np.min(y[:, :num] - fig.joint_radius)]
    if len(fig.start):
        bone_low = np.minimum(y[:, fig.start], y[:, fig.end]) - fig.radius
        lows.append(np.min(bone_low))
    low = float(min(lows))
    return low if math.isfinite(low) else 0.0


def facing(fig: Figure, pts0) -> np.ndarray:
    """``(2,)`` unit (x, z): the way the figure faces in one frame ``pts0 (P, 3)``.

    Forward is (left - right) × up, from the mean of the left and of the right joints;
    +Z (BVH's usual front) where the skeleton has no sides or they coincide.
    """
    p = np.asarray(pts0, np.float64)[:len(fig.joint_sides)]
    sides = np.asarray(fig.joint_sides)
    left, right = p[sides == "left"], p[sides == "right"]
    if len(left) and len(right):
        across = left.mean(0) - right.mean(0)
        forward = np.array([-across[2], across[0]])  # (across × up) on (x, z)
        n = float(np.hypot(*forward))
        # A guard: coinciding sides (or a NaN) give no direction.
        if math.isfinite(n) and n > 1e-9:
            return forward / n
    return np.array([0.0, 1.0])


def camera_distance(height: float, leash: float) -> float:
    """How far a camera with :data:`FOV` looking at :data:`LOOK` heights above the
    floor must be to see a figure of ``height`` whole (arms up: 1.3 heights) anywhere
    within ``leash`` of its target."""
    return (1.3 - LOOK) * height / math.tan(math.radians(FOV / 2)) + leash


def follow(xz, radius: float) -> np.ndarray:
    """A camera target that follows ``xz (F, 2)`` on a leash: it stays put while the point
    is within ``radius`` of it, then is dragged along (never further than ``radius``).

    Returns ``(F, 2)``, starting at ``xz[0]``. Causal, so a video and a page that seeks
    agree: frame ``f``'s target depends on frames ``0..f`` only.
    """
    xz = np.asarray(xz, np.float64)
    if xz.ndim != 2 or xz.shape[1] != 2 or not len(xz):
        raise ValueError(f"xz: expected (F >= 1, 2), got {xz.shape}")
    out = np.empty_like(xz)
    target = xz[0].copy()
    for f, p in enumerate(xz):
        d = p - target
        n = float(np.hypot(*d))
        if n > radius:  # n > radius >= 0, so the division is safe
            target += d * (1.0 - radius / n)
        out[f] = target
    return out
