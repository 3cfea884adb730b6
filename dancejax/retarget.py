"""Retargeting: a dance on one skeleton -> the same dance on any humanoid rig.

    python -m dancejax.retarget dance.bvh --rig character.glb --out dance.glb
    sample.py --audio song.ogg --rig character.bvh --out dance.bvh

The **rig** is a BVH (its hierarchy, and its first frame as the rest pose) or a glTF
``.glb`` with a skin (its joints' rest TRS; a ``.glb`` output keeps its meshes, skins and
materials, :func:`dancejax.gltf.write_onto`). The output has exactly the rig's joints,
names, hierarchy, offsets and channel order; joints the dance does not drive (fingers,
twist bones, props) keep their rest rotation.

**The bone map is found** (:func:`find_roles`), on the dance's skeleton and on the rig
alike, **names first, shape second, bone by bone**. The names are read in the naming
convention that the skeleton's names as a whole follow (:mod:`dancejax.bone_names`: Mixamo,
Blender / Rigify, Unreal, CMU, SMPL, 3ds Max Biped, VRM, Daz Genesis, Character Creator,
MakeHuman; ``shoulder`` is the clavicle to Blender and Mixamo but the upper arm to SMPL):
every bone a name calls a clavicle, upper arm, forearm, hand, thigh, shin, foot, toe,
spine, neck or head is that. A segment split in halves (Rigify's ``upper_arm.L`` /
``upper_arm.L.001``, Daz's ``lShldrBend`` / ``lShldrTwist``) is driven at its top bone, its
other halves follow at rest. What no name gives comes from the hierarchy next to what the
names give (the forearm above a named hand, past twist and roll helpers; the hand below a
named forearm, or none: a chain may end at the forearm or the shin, its End Site then the
wrist or the ankle), or, for a limb no name gives at all, from the hierarchy's shape (the
hips: the joint whose subtrees go down twice and up once; each limb's two longest
consecutive bones, End Sites included; the left side from the toes' forward and the
world's up). The trunk: the hips (by name, else where the legs meet), the chest (where the
arms meet), the neck (from the first bone named neck, else above the chest), the head (by
name; else the top of the chain above the neck, before any face, jaw, eye or ear bone: the
head is not its face). Chains of different lengths (3 spine joints onto 5) are spread
evenly. :func:`plan` warns where a chain of the rig has fewer bones than the dance's and
where a limb's names and its bones' lengths disagree (``--show-map`` prints the warnings).
``--map FILE.json`` overrides entries (``{"rig joint": "dance joint" or null}``).

**Rest poses and proportions.** With ``R`` a joint's rest world rotation (dance ``R_s``, rig
``R_t``), the dance's world turn of its joint ``D = G_s R_s^-1`` is carried onto the rig's
joint as ``G_t = W D W^-1 A R_t``: ``W`` turns the dance's body frame (left, up, forward at
rest) onto the rig's, and ``A`` is the shortest arc that turns the rig's rest bone onto the
dance's rest bone (so a T-pose dance drives an A-pose rig correctly, and bones along any
local axis; the head, whose rest bone may point at its face or its crown, takes the neck's
arc and keeps its own rest pose on the neck). The hips' travel is scaled by the legs'
length ratio; the floor is where the rig's feet stand at rest; and each foot the dance
plants (:func:`dancejax.floor.foot_contacts`) is held, by the two-bone IK of
:func:`dancejax.floor.lock_feet` on the rig's legs (those that end in a foot joint), where
the dance's foot is, scaled.

Quaternions are wxyz, ``(..., 4)``, as everywhere in dancejax.
"""

from __future__ import annotations

import functools
import json
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np

from dancejax import bone_names, bvh, floor, gltf, quat, skeleton
from dancejax.errors import DancejaxError

__all__ = ["Plan", "RetargetError", "Retargeted", "Rig", "Roles", "add_arguments", "bone_map",
           "command", "find_roles", "format_map", "load_rig", "main", "plan", "retarget",
           "retarget_file", "rig_of_motion", "write"]

UP = np.array([0.0, 1.0, 0.0])  # BVH's and glTF's world up
_SKIP = ("twist", "roll")  # helper bones that are not in a limb's chain


class RetargetError(DancejaxError, ValueError):
    """A rig, a map or a dance that cannot be retargeted; the message names the file."""


class Rig(NamedTuple):
    """A character's skeleton at rest: ``rest (J, 4)`` local rotations, ``root (3,)`` the
    root's position, ``up (3,)`` the world's up in the joints' space (+Y unless a glb's
    armature turns it), ``path`` where it came from (for messages and a glb output)."""

    skeleton: skeleton.Skeleton
    rest: np.ndarray
    root: np.ndarray
    up: np.ndarray
    path: str


class Roles(NamedTuple):
    """Body parts -> joint indices: ``one`` (``"hips"``, ``"head"``, ``"clavicle.l"``,
    ``"upper_arm.r"``, ``"forearm.l"``, ``"hand.l"``, ``"thigh.l"``, ``"shin.l"``,
    ``"foot.l"``, ``"toe.l"``: the roles of :mod:`dancejax.bone_names`; a rig may lack the
    head, hands, feet, toes and clavicles), the chains ``spine`` (hips excluded, chest
    last) and ``neck`` (head excluded); ``ends``: each limb's (``"arm.l"``, ``"leg.r"``)
    wrist or ankle as an index into :func:`skeleton.points` (its hand or foot joint, else
    the End Site its forearm or shin ends in; None where it has neither); ``halves``:
    a split segment's top bone -> the halves below it (they follow it at rest);
    ``convention``: the naming convention its names were read in (``""`` where none of
    them reads as a body part); ``notes``: where its names and its shape disagree (one
    sentence each)."""

    one: dict[str, int]
    spine: list[int]
    neck: list[int]
    ends: dict[str, int | None]
    halves: dict[int, list[int]]
    convention: str
    notes: tuple[str, ...] = ()


# ----------------------------------------------------------------------------------------
# Rigs


def rig_of_motion(motion: bvh.Motion, path: str = "<rig>", up=UP) -> Rig:
    """A rig from a motion: its hierarchy, its first frame as the rest pose."""
    root, quats = skeleton.motion_to_pose(motion)
    if not len(quats):
        raise RetargetError(f"{path}: the rig has no frame (its first one is the rest pose)")
    return Rig(skeleton.Skeleton.from_motion(motion), np.asarray(quats[0], np.float64),
               np.asarray(root[0], np.float64), _unit(np.asarray(up, np.float64)), path)


def load_rig(path: str | os.PathLike) -> Rig:
    """A ``.bvh``/``.bvh.gz`` or a skinned ``.glb`` character (BvhError/GltfError when it
    cannot be read)."""
    name = os.fspath(path)
    if gltf.check_suffix(name, gltf.READABLE, "rig") == ".glb":
        motion, up = gltf.read_rig(name)
        return rig_of_motion(motion, name, up)
    return rig_of_motion(bvh.read(name), name)


# ----------------------------------------------------------------------------------------
# Small geometry (NumPy, float64)


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 1e-12, n, 1.0)


# The few quaternion products here in NumPy float64 (dancejax.quat's, wxyz): eager jax
# would compile a program for every new shape, seconds per rig for microseconds of work.


def _mul(a, b) -> np.ndarray:
    """Hamilton product ``a b`` of ``(..., 4)`` wxyz quaternions (as :func:`quat.mul`)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    aw, av = a[..., :1], a[..., 1:]
    bw, bv = b[..., :1], b[..., 1:]
    return np.concatenate([aw * bw - np.sum(av * bv, -1, keepdims=True),
                           aw * bv + bw * av + np.cross(av, bv)], axis=-1)


def _conj(q) -> np.ndarray:
    return np.asarray(q, np.float64) * np.array([1.0, -1.0, -1.0, -1.0])


def _rotate(q, v) -> np.ndarray:
    """``v (..., 3)`` rotated by unit ``q (..., 4)`` (as :func:`quat.rotate`)."""
    q, v = np.asarray(q, np.float64), np.asarray(v, np.float64)
    u = q[..., 1:]
    t = 2.0 * np.cross(u, v)
    return v + q[..., :1] * t + np.cross(u, t)


def _arc(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The shortest rotation ``(4,)`` turning direction ``a (3,)`` onto ``b (3,)``."""
    a, b = _unit(a), _unit(b)
    c = float(np.dot(a, b))
    if c < -1.0 + 1e-9:  # opposite: half a turn about any axis normal to a
        axis = np.cross(a, [1.0, 0, 0] if abs(a[0]) < 0.9 else [0, 1.0, 0])
        return np.concatenate([[0.0], _unit(axis)])
    q = np.concatenate([[1.0 + c], np.cross(a, b)])
    return q / np.linalg.norm(q)


def _globals(parents: Sequence[int], local: np.ndarray) -> np.ndarray:
    """Local rotations ``(..., J, 4)`` -> world rotations ``(..., J, 4)`` (parents first)."""
    g = np.empty_like(local, dtype=np.float64)
    for j, p in enumerate(parents):
        g[..., j, :] = local[..., j, :] if p < 0 else _mul(g[..., p, :], local[..., j, :])
    return g


def _rest_points(rig: Rig) -> np.ndarray:
    """World positions at rest: every joint, then every End Site, ``(J + S, 3)``."""
    return _points_at(rig.skeleton, rig.root.tobytes(), rig.rest.tobytes())


@functools.lru_cache(maxsize=16)
def _points_at(skel: skeleton.Skeleton, root: bytes, rest: bytes) -> np.ndarray:
    root_ = np.frombuffer(root, np.float64).reshape(1, 3)
    rest_ = np.frombuffer(rest, np.float64).reshape(1, skel.num_joints, 4)
    out = skeleton.points(skel, root_, rest_)[0].astype(np.float64)
    out.flags.writeable = False
    return out


# ----------------------------------------------------------------------------------------
# Finding the body parts

_CORE = {"arm": ("upper_arm", "forearm", "hand"), "leg": ("thigh", "shin", "foot")}
_CHAINS = {"arm": ("clavicle",) + _CORE["arm"], "leg": _CORE["leg"] + ("toe",)}
_SIDE = {"l": "left", "r": "right"}
_PREFIX_RANK = {"def": 0, "org": 2}  # Rigify: its deform bones before its original ones


def _children(parents: Sequence[int]) -> list[list[int]]:
    kids: list[list[int]] = [[] for _ in parents]
    for j, p in enumerate(parents):
        if p >= 0:
            kids[p].append(j)
    return kids


def _subtree(kids: list[list[int]], j: int) -> list[int]:
    out, stack = [], [j]
    while stack:
        n = stack.pop()
        out.append(n)
        stack += kids[n]
    return out


def _depth(parents: Sequence[int], j: int) -> int:
    d = 0
    while parents[j] >= 0:
        j, d = parents[j], d + 1
    return d


def _below(parents: Sequence[int], j: int, top: int) -> bool:
    """Whether joint ``j`` is strictly below ``top``."""
    j = parents[j]
    while j >= 0 and j != top:
        j = parents[j]
    return j == top


def _sites(skel: skeleton.Skeleton, j: int) -> list[int]:
    """Point indices (:func:`skeleton.points`) of joint ``j``'s End Sites."""
    return [skel.num_joints + i for i, (s, _) in enumerate(skel.end_sites) if s == j]


def _limb_triple(chain: list[int], pos: np.ndarray) -> tuple[int, int, int] | None:
    """The consecutive ``(a, b, c)`` of ``chain`` (point indices) with the longest two
    bones a-b, b-c."""
    best, out = -1.0, None
    for a, b, c in zip(chain, chain[1:], chain[2:]):
        length = np.linalg.norm(pos[b] - pos[a]) + np.linalg.norm(pos[c] - pos[b])
        if length > best + 1e-9:
            best, out = length, (a, b, c)
    return out


def _main_chain(kids: list[list[int]], start: int, score) -> list[int]:
    """From ``start`` down, always into the child whose subtree reaches furthest by
    ``score`` (a joint -> number)."""
    chain = [start]
    while kids[chain[-1]]:
        chain.append(max(kids[chain[-1]],
                         key=lambda c: max(score(n) for n in _subtree(kids, c))))
    return chain


def _with_site(skel: skeleton.Skeleton, chain: list[int], score) -> list[int]:
    """``chain`` and, where its last joint ends in End Sites, the one ``score`` ranks
    first (so that a limb may end at its forearm or shin: the End Site is the wrist or
    the ankle)."""
    sites = _sites(skel, chain[-1])
    return chain + ([max(sites, key=score)] if sites else [])


def _limbs_by_shape(skel: skeleton.Skeleton, pos: np.ndarray,
                    up: np.ndarray) -> dict[str, tuple[int, int, int]]:
    """Each limb's (upper, lower, end) from the hierarchy's shape alone (for rigs named
    ``joint12``): ``{"leg.l": (thigh, shin, ankle), "arm.r": (upper arm, forearm,
    wrist), ...}``, point indices (the end an End Site where the limb has no hand or
    foot joint)."""
    kids = _children(skel.parents)
    height = pos @ up
    span = float(np.ptp(height[:skel.num_joints])) or 1.0
    best = None
    for j in range(skel.num_joints):  # the hips: two subtrees go down, one goes up
        if len(kids[j]) < 3:
            continue
        lows = sorted(kids[j], key=lambda c: min(height[n] for n in _subtree(kids, c)))
        top = max(kids[j], key=lambda c: max(height[n] for n in _subtree(kids, c)))
        drop = [height[j] - min(height[n] for n in _subtree(kids, c)) for c in lows[:2]]
        rise = max(height[n] for n in _subtree(kids, top)) - height[j]
        if min(drop) > 0.25 * span and rise > 0.25 * span and top not in lows[:2]:
            score = min(drop) + rise
            best = max(best or (score, j, lows[:2], top), (score, j, lows[:2], top))
    if best is None:
        return {}
    _, hips, legs, spine_top = best
    low = lambda n: -height[n]  # noqa: E731
    legs = [_limb_triple(_with_site(skel, _main_chain(kids, c, low), low), pos) for c in legs]
    spine = _main_chain(kids, spine_top, lambda n: height[n])
    chest = next((j for j in spine if len(kids[j]) >= 3), None)
    if chest is None or None in legs:
        return {}
    axis = pos[chest] - pos[hips]
    reach = lambda n: np.linalg.norm(np.cross(pos[n] - pos[hips], _unit(axis)))  # noqa: E731
    arms = sorted(kids[chest], key=lambda c: -max(reach(n) for n in _subtree(kids, c)))[:2]
    arms = [_limb_triple(_with_site(skel, _main_chain(kids, c, reach), reach), pos)
            for c in arms]
    if None in arms:
        return {}
    forward = np.zeros(3)
    for _, _, foot in legs:  # the toes point forward
        if foot < skel.num_joints:
            tip = [n for n in _subtree(kids, foot) if n != foot] + _sites(skel, foot)
            forward += (np.mean(pos[tip], 0) if tip else pos[foot]) - pos[foot]
    if np.linalg.norm(forward - np.dot(forward, up) * up) < 1e-9:
        forward = np.array([0.0, 0, 1.0])  # no toes: BVH's own forward, +Z
    left = np.cross(up, _unit(forward - np.dot(forward, up) * up))
    out = {}
    for part, (l3, r3) in (("leg", legs), ("arm", arms)):
        if np.dot(pos[l3[2]] - pos[r3[2]], left) < 0:
            l3, r3 = r3, l3
        out[f"{part}.l"], out[f"{part}.r"] = l3, r3
    return out


def _helper(name: str) -> bool:
    """A twist or roll helper bone (not in a limb's chain)."""
    return any(w in name.lower() for w in _SKIP)


def _up_one(skel: skeleton.Skeleton, j: int) -> int:
    """The parent of ``j``, passing over twist and roll helpers."""
    p = skel.parents[j]
    while p >= 0 and _helper(skel.names[p]):
        p = skel.parents[p]
    return p


def _path(parents: Sequence[int], top: int, j: int) -> list[int]:
    """Joints from below ``top`` down to ``j`` (``top`` excluded), or [] if not under it."""
    out = []
    while j >= 0 and j != top:
        out.append(j)
        j = parents[j]
    return out[::-1] if j == top else []


def _lowest_common(parents: Sequence[int], a: int, b: int) -> int:
    above = set()
    while a >= 0:
        above.add(a)
        a = parents[a]
    while b >= 0 and b not in above:
        b = parents[b]
    return b


class _Names(NamedTuple):
    """What a rig's names say: ``roles`` role key (``"hips"``, ``"neck"``,
    ``"upper_arm.l"``, ...) -> its joints, top first (one per sided role: the segment's
    top bone); ``halves`` segment bone -> the other halves of its segment below it."""

    roles: dict[str, list[int]]
    halves: dict[int, list[int]]


def _by_name(skel: skeleton.Skeleton, convention: bone_names.Convention) -> _Names:
    found: dict[str, list[int]] = {}
    for j, name in enumerate(skel.names):
        role = bone_names.role_of(name, convention)
        if role is not None:
            key = role if role in bone_names.CENTRE else f"{role}.{bone_names.parse(name).side}"
            found.setdefault(key, []).append(j)
    roles, halves = {}, {}
    for key, js in found.items():
        rank = lambda j: _PREFIX_RANK.get(bone_names.parse(skel.names[j]).prefix, 1)  # noqa: E731
        first = min(rank(j) for j in js)
        js = sorted((j for j in js if rank(j) == first), key=lambda j: (_depth(skel.parents, j), j))
        if key in bone_names.CENTRE:
            roles[key] = js
            continue
        roles[key] = js[:1]
        below = [j for j in js[1:] if _below(skel.parents, j, js[0])]
        if below:
            halves[js[0]] = below
    return _Names(roles, halves)


def _down(skel: skeleton.Skeleton, kids: list[list[int]], pos: np.ndarray,
          halves: dict[int, list[int]], j: int) -> int | None:
    """The next bone of a limb's chain below segment ``j`` (past its halves and twist
    helpers): the child that reaches furthest; None where the chain ends there."""
    frontier = [halves.get(j, [j])[-1]]
    while frontier:
        below = [c for f in frontier for c in kids[f]]
        options = [c for c in below if not _helper(skel.names[c])]
        if options:
            return max(options, key=lambda c: max(np.linalg.norm(pos[n] - pos[j])
                                                  for n in _subtree(kids, c)))
        frontier = below  # only twist helpers: the chain goes on below them
    return None


class _Finder:
    """One skeleton's body parts, names first (:mod:`dancejax.bone_names`), the shape for
    what no name gives; ``notes`` collects where they disagree."""

    def __init__(self, rig: Rig, what: str):
        self.rig, self.what = rig, what
        self.skel = rig.skeleton
        self.names = self.skel.names
        self.parents = self.skel.parents
        self.kids = _children(self.parents)
        self.pos = _rest_points(rig)
        self.convention = bone_names.detect(self.names)
        self.named = _by_name(self.skel, self.convention)
        # The convention's name, "" where it reads none of the names (joint00, ...).
        self.read_as = self.convention.name if self.named.roles else ""
        self.top_of = {h: top for top, hs in self.named.halves.items() for h in hs}
        self.notes: list[str] = []
        self.shape: dict | None = None

    def up(self, j: int) -> int:
        p = _up_one(self.skel, j)
        return self.top_of.get(p, p)

    def name_of(self, key: str) -> int | None:
        js = self.named.roles.get(key)
        return js[0] if js else None

    def limb(self, limb: str, side: str) -> tuple[dict[str, int], int | None] | None:
        """A limb's bones (role -> joint, its upper, lower and end; the end absent where
        the chain ends before it) and its end point (the hand or foot joint, else the End
        Site below the forearm or shin); None where it cannot be found."""
        core = _CORE[limb]
        got = {r: self.name_of(f"{r}.{side}") for r in core}
        got = {r: j for r, j in got.items() if j is not None}
        above = None
        for r in core:  # the names in the hierarchy's order only
            if r not in got:
                continue
            if above is not None and not _below(self.parents, got[r], got[above]):
                self.notes.append(f"the {self.what}'s {self.names[got[r]]} is named as a "
                                  f"{r.replace('_', ' ')} but is not below "
                                  f"{self.names[got[above]]}: its name is not used")
                del got[r]
            else:
                above = r
        if got:
            for i in reversed(range(len(core) - 1)):  # up from the names, past helpers
                if core[i] not in got and core[i + 1] in got:
                    p = self.up(got[core[i + 1]])
                    if p >= 0:
                        got[core[i]] = p
            for i in range(1, len(core)):  # down from them: the chain may end early
                if core[i] not in got and core[i - 1] in got:
                    c = _down(self.skel, self.kids, self.pos, self.named.halves,
                              got[core[i - 1]])
                    if c is None:
                        break
                    got[core[i]] = c
            if core[0] in got and core[1] in got:
                end = got.get(core[2])
                if end is None:
                    last = self.named.halves.get(got[core[1]], [got[core[1]]])[-1]
                    end = next(iter(_sites(self.skel, last)), None)
                self._check_shape(limb, side, got)
                return got, end
        # No name gives the limb (or too little of it to place it): its shape does.
        if self.shape is None:
            self.shape = _limbs_by_shape(self.skel, self.pos, self.rig.up)
        if f"{limb}.{side}" not in self.shape:
            return None
        a, b, c = self.shape[f"{limb}.{side}"]
        got = {core[0]: a, core[1]: b}
        if c < self.skel.num_joints:
            got[core[2]] = c
        return got, c

    def _check_shape(self, limb: str, side: str, got: dict[str, int]):
        """A note where the limb's two longest consecutive bones (halves joined) are not
        the ones its names give."""
        core = _CORE[limb]
        chain = [self.up(got[core[0]]), got[core[0]]]
        while True:
            c = _down(self.skel, self.kids, self.pos, self.named.halves, chain[-1])
            if c is None:
                break
            chain.append(c)
        last = self.named.halves.get(chain[-1], [chain[-1]])[-1]
        chain += _sites(self.skel, last)[:1]
        chain = [j for j in chain if j >= 0]
        shape = _limb_triple(chain, self.pos)
        if shape is None or shape[:2] == (got[core[0]], got[core[1]]):
            return
        name = lambda j: (self.names[j] if j < self.skel.num_joints  # noqa: E731
                          else f"{self.names[self.skel.end_sites[j - self.skel.num_joints][0]]}"
                               f"'s End Site")
        said = " and ".join(f"{core[i].replace('_', ' ')} {self.names[got[core[i]]]}"
                            for i in (0, 1))
        self.notes.append(
            f"the {self.what}'s {_SIDE[side]} {limb}: the names give {said}, "
            f"its two longest bones start at {name(shape[0])} and {name(shape[1])}; the "
            f"names are used (--map FILE.json can change it)")

    def trunk(self, one: dict[str, int]) -> tuple[list[int], list[int]]:
        """The hips, spine, clavicles, neck, head and toes, given the limbs (into ``one``);
        returns the spine (hips excluded, chest last) and the neck (head excluded)."""
        parents, names = self.parents, self.names
        legs = _lowest_common(parents, one["thigh.l"], one["thigh.r"])
        for s in "lr":  # a named clavicle only where it is above its upper arm
            c = self.name_of(f"clavicle.{s}")
            if c is not None and _below(parents, one[f"upper_arm.{s}"], c):
                one[f"clavicle.{s}"] = c
            elif c is not None:
                self.notes.append(f"the {self.what}'s {names[c]} is named as a clavicle but "
                                  f"is not above {names[one[f'upper_arm.{s}']]}: its name is "
                                  f"not used")
        tops = [one.get(f"clavicle.{s}", one[f"upper_arm.{s}"]) for s in "lr"]
        chest = _lowest_common(parents, *tops)
        if legs < 0 or chest < 0:
            raise RetargetError(f"{self.rig.path}: cannot map this {self.what}: its legs or "
                                f"arms do not meet in one joint")
        named_hips = [j for j in self.named.roles.get("hips", [])
                      if (j == legs or _below(parents, legs, j)) and _below(parents, chest, j)]
        if named_hips:
            hips = max(named_hips, key=lambda j: _depth(parents, j))
        elif chest == legs or _below(parents, chest, legs):
            hips = legs
        else:
            hips = _lowest_common(parents, legs, chest)
        one["hips"] = hips
        for s in "lr":
            if f"clavicle.{s}" not in one:
                between = _path(parents, chest, one[f"upper_arm.{s}"])[:-1]
                if between:
                    one[f"clavicle.{s}"] = between[-1]
            toe = self.name_of(f"toe.{s}")
            foot = one.get(f"foot.{s}")
            if foot is None:
                continue
            if toe is not None and _below(parents, toe, foot):
                one[f"toe.{s}"] = toe
                continue
            toes = [c for c in self.kids[self.named.halves.get(foot, [foot])[-1]]
                    if not _helper(names[c])]
            if toes:
                one[f"toe.{s}"] = max(toes, key=lambda c: len(_subtree(self.kids, c)))
        necks = [j for j in self.named.roles.get("neck", []) if _below(parents, j, hips)]
        heads = [j for j in self.named.roles.get("head", []) if _below(parents, j, hips)]
        head = heads[0] if heads else self._head_by_shape(chest, necks, tops)
        if head is not None:
            one["head"] = head
            trunk = _path(parents, hips, head)[:-1]
        else:
            trunk = _path(parents, hips, max(necks, key=lambda j: _depth(parents, j))
                          if necks else chest)
        first_neck = next((i for i, j in enumerate(trunk) if j in necks), None)
        if first_neck is not None:
            cut = first_neck
        elif chest in trunk:
            cut = trunk.index(chest) + 1
        else:
            cut = 0 if chest == hips else len(trunk)
        return trunk[:cut], trunk[cut:]

    def _head_by_shape(self, chest: int, necks: list[int], tops: list[int]) -> int | None:
        """No bone is named head: the top of the chain above the neck (named) or the
        chest; a chain's last leaf is an end marker (``HeadTop_End``) unless its name says
        spine, neck or head; a bone named as a part of the head (face, jaw, eye, ear)
        is not the head, but its parent is (where that is the neck, it stands in)."""
        parents, names = self.parents, self.names
        start = max(necks, key=lambda j: _depth(parents, j)) if necks else chest
        arms = {p[0] for p in (_path(parents, start, t) for t in tops) if p}
        rest = [c for c in self.kids[start] if c not in arms]
        if not rest:
            return None
        height = lambda n: float(self.pos[n] @ self.rig.up)  # noqa: E731
        chain = _main_chain(self.kids, max(rest, key=lambda c: max(
            height(n) for n in _subtree(self.kids, c))), height)
        part = next((i for i, j in enumerate(chain) if bone_names.head_part(names[j])), None)
        if part == 0:
            self.notes.append(f"the {self.what} has no bone named head: {names[chain[0]]}, "
                              f"above {names[start]}, takes the head's turn")
            return chain[0]
        if part is not None:
            return chain[part - 1]
        last_role = bone_names.role_of(names[chain[-1]], self.convention)
        return chain[-1] if len(chain) == 1 or last_role in bone_names.CENTRE else chain[-2]


def find_roles(rig: Rig, what: str = "rig") -> Roles:
    """The rig's body parts (see the module docstring); RetargetError naming what is
    missing when it has no two legs and two arms (``what``: "rig" or "dance", for it)."""
    finder = _Finder(rig, what)
    one: dict[str, int] = {}
    ends: dict[str, int | None] = {}
    missing = []
    for limb in ("leg", "arm"):
        found = {s: finder.limb(limb, s) for s in "lr"}
        if all(f is None for f in found.values()):
            missing.append(f"{limb}s")
            continue
        for s, f in found.items():
            if f is None:
                missing.append(f"{_SIDE[s]} {limb}")
                continue
            bones, end = f
            one.update({f"{r}.{s}": j for r, j in bones.items()})
            ends[f"{limb}.{s}"] = end
    for s in "lr":
        if f"leg.{s}" in ends and ends[f"leg.{s}"] is None:
            missing.append(f"{_SIDE[s]} ankle (its shin has no End Site)")
    if missing:
        raise RetargetError(f"{rig.path}: cannot map this {what}: no {', '.join(missing)} found "
                            f"(it needs two legs and two arms; --map FILE.json can name them)")
    spine, neck = finder.trunk(one)
    return Roles(one, spine, neck, ends, finder.named.halves, finder.read_as,
                 tuple(finder.notes))


# ----------------------------------------------------------------------------------------
# The bone map: rig joint -> dance joint


def _spread(targets: list[int], sources: list[int]) -> dict[int, int]:
    if not targets or not sources:
        return {}
    if len(targets) == 1:
        return {targets[0]: sources[-1]}
    return {t: sources[round(i * (len(sources) - 1) / (len(targets) - 1))]
            for i, t in enumerate(targets)}


def _driver(roles: Roles, key: str) -> int:
    """The dance joint that drives a part: a split segment's last half (its world turn
    carries the whole segment's, twist included)."""
    j = roles.one[key]
    return roles.halves.get(j, [j])[-1]


def bone_map(rig: Roles, dance: Roles, rig_names: Sequence[str] = (),
             dance_names: Sequence[str] = ()) -> dict[int, int]:
    """Rig joint -> the dance joint that drives it: every body part both have, then every
    other rig joint whose name the dance has too (fingers, say; compared without a
    namespace prefix, letter case or separators). A split segment's other halves are
    left at rest: they follow its top bone."""
    out = {rig.one[k]: _driver(dance, k) for k in rig.one if k in dance.one}
    out.update(_spread(rig.spine, dance.spine))
    out.update(_spread(rig.neck, dance.neck or dance.spine[-1:]))
    used = set(out.values())
    halves = {h for hs in rig.halves.values() for h in hs}
    by_name = {bone_names.plain(n): j for j, n in enumerate(dance_names)}
    for t, name in enumerate(rig_names):
        s = by_name.get(bone_names.plain(name))
        if t not in out and t not in halves and s is not None and s not in used:
            out[t] = s
    return out


def _chain_notes(rig: Roles, dance: Roles, rig_names: Sequence[str],
                 dance_names: Sequence[str]) -> list[str]:
    """Where a chain of the rig has fewer bones than the dance's: what of the dance's
    drives nothing."""
    notes = []
    show = lambda names, js: " ".join(names[j] for j in js)  # noqa: E731
    for s in "lr":
        for limb, chain in _CHAINS.items():
            r = [rig.one[f"{c}.{s}"] for c in chain if f"{c}.{s}" in rig.one]
            d = [dance.one[f"{c}.{s}"] for c in chain if f"{c}.{s}" in dance.one]
            lost = [dance_names[dance.one[f"{c}.{s}"]] for c in chain
                    if f"{c}.{s}" in dance.one and f"{c}.{s}" not in rig.one]
            if len(r) < len(d):
                notes.append(f"the rig's {_SIDE[s]} {limb} has {len(r)} bones "
                             f"({show(rig_names, r)}), the dance's {len(d)} "
                             f"({show(dance_names, d)}): {', '.join(lost) or 'some'} "
                             f"drive{'s' if len(lost) == 1 else ''} nothing")
    for part in ("spine", "neck"):
        r, d = getattr(rig, part), getattr(dance, part)
        if d and not r:
            notes.append(f"the rig has no {part}: the dance's {show(dance_names, d)} "
                         f"drive{'s' if len(d) == 1 else ''} nothing")
        elif len(r) < len(d):
            notes.append(f"the rig's {part} has {len(r)} bones ({show(rig_names, r)}), "
                         f"the dance's {len(d)} ({show(dance_names, d)}): the dance's are "
                         f"spread over them")
    if "head" in dance.one and "head" not in rig.one:
        notes.append(f"the rig has no head: the dance's {dance_names[dance.one['head']]} "
                     f"drives nothing")
    return notes


def _override(mapping: dict[int, int], path: str | os.PathLike, rig: skeleton.Skeleton,
              dance: skeleton.Skeleton) -> dict[int, int]:
    """``mapping`` with ``--map FILE.json``'s entries (``{"rig joint": "dance joint" | null}``)."""
    name = os.fspath(path)
    try:
        entries = json.loads(Path(name).read_text())
    except OSError as e:
        raise RetargetError(f"{name}: cannot read: {e.strerror or e}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise RetargetError(f"{name}: not JSON ({e})") from None
    if not isinstance(entries, dict):
        raise RetargetError(f'{name}: expected an object {{"rig joint": "dance joint" or null}}')
    out = dict(mapping)
    for t, s in entries.items():
        if t not in rig.names:
            raise RetargetError(f"{name}: the rig has no joint {t!r}")
        if s is not None and (not isinstance(s, str) or s not in dance.names):
            raise RetargetError(f"{name}: the dance has no joint {s!r} (for {t!r})")
        if s is None:
            out.pop(rig.names.index(t), None)
        else:
            out[rig.names.index(t)] = dance.names.index(s)
    return out


def format_map(roles: Roles, mapping: dict[int, int], rig: skeleton.Skeleton,
               dance: skeleton.Skeleton, warnings: Sequence[str] = (),
               conventions: tuple[str, str] | None = None) -> str:
    """The map as lines ``rig joint <- dance joint  (part)``, in the rig's joint order;
    after a first line naming the conventions the names were read in (rig's, dance's),
    and before a ``warning: ...`` line per warning."""
    part = {j: k for k, j in roles.one.items()}
    part.update({j: "spine" for j in roles.spine})
    part.update({j: "neck" for j in roles.neck})
    for top, hs in roles.halves.items():
        part.update({h: f"{part.get(top, rig.names[top])}, its half" for h in hs})
    width = max(len(n) for n in rig.names)
    lines = []
    if conventions is not None:
        title = {c.name: c.title for c in bone_names.CONVENTIONS} | {
            "": "by the shape alone (no name known)"}
        lines.append(f"names read as: rig {title[conventions[0]]}, dance {title[conventions[1]]}")
    for t in range(rig.num_joints):
        src = dance.names[mapping[t]] if t in mapping else "(rest)"
        lines.append(f"{rig.names[t]:<{width}} <- {src}" + (f"  ({part[t]})" if t in part else ""))
    lines += [f"warning: {w}" for w in warnings]
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------
# The retarget


def _body_frame(roles: Roles, pos: np.ndarray, up: np.ndarray) -> np.ndarray:
    """The body's frame at rest, ``(3, 3)``: columns left, up, forward."""
    o = roles.one
    left = (pos[o["thigh.l"]] - pos[o["thigh.r"]]) + (pos[o["upper_arm.l"]] - pos[o["upper_arm.r"]])
    left = _unit(left - np.dot(left, up) * up)
    return np.stack([left, up, np.cross(left, up)], axis=1)


def _tips(rig: Rig, roles: Roles, pos: np.ndarray) -> dict[int, np.ndarray]:
    """Where each joint's bone points at rest: joint -> the world point its bone reaches
    (the next bone of its part's chain, or the wrist or ankle its limb ends in; else the
    mean of its children, else its End Sites); a split segment's halves all point at the
    segment's end; joints with none are left out."""
    skel = rig.skeleton
    o, nxt = roles.one, {}
    trunk = [o["hips"], *roles.spine, *roles.neck] + ([o["head"]] if "head" in o else [])
    nxt.update(zip(trunk, trunk[1:]))
    for s in "lr":
        for limb, chain in _CHAINS.items():
            js = [o[f"{c}.{s}"] for c in chain if f"{c}.{s}" in o]
            nxt.update(zip(js, js[1:]))
            upper, lower, end = (f"{c}.{s}" for c in _CORE[limb])
            if end not in o and roles.ends.get(f"{limb}.{s}") is not None:
                nxt[o[lower]] = roles.ends[f"{limb}.{s}"]
    for top, hs in roles.halves.items():
        if top in nxt:
            nxt.update({h: nxt[top] for h in hs})
    kids = _children(skel.parents)
    out = {}
    for j in range(skel.num_joints):
        ends = [nxt[j]] if j in nxt else (kids[j] or _sites(skel, j))
        if ends:
            tip = np.mean(pos[ends], axis=0)
            if np.linalg.norm(tip - pos[j]) > 1e-9:
                out[j] = tip
    for s in "lr":  # a forearm with no hand, no End Site (a glb's leaf): straight on
        upper, lower = (o[f"{c}.{s}"] for c in _CORE["arm"][:2])
        if lower not in out:
            out[lower] = 2.0 * pos[lower] - pos[upper]
    return out


def _leg_length(roles: Roles, pos: np.ndarray) -> float:
    o = roles.one
    return float(np.mean([np.linalg.norm(pos[o[f"thigh.{s}"]] - pos[o[f"shin.{s}"]])
                          + np.linalg.norm(pos[o[f"shin.{s}"]] - pos[roles.ends[f"leg.{s}"]])
                          for s in "lr"]))


def _foot_points(rig: Rig, roles: Roles, side: str) -> list[int]:
    """Indices into :func:`skeleton.points` of a foot: its ankle, toe and End Sites (the
    ankle alone where the leg ends at the shin's End Site)."""
    o = roles.one
    if f"foot.{side}" not in o:
        return [roles.ends[f"leg.{side}"]]
    js = [o[f"foot.{side}"]] + ([o[f"toe.{side}"]] if f"toe.{side}" in o else [])
    return js + [p for j in js for p in _sites(rig.skeleton, j)]


def _gather(points: np.ndarray, per: list[list[int]]) -> np.ndarray:
    """``points (T, N, 3)`` -> ``(T, F, P, 3)``: per foot its points (a foot with fewer
    repeats its last), as :func:`floor.foot_contacts` takes them."""
    p = max(len(x) for x in per)
    return points[:, np.asarray([x + [x[-1]] * (p - len(x)) for x in per])]


class Plan(NamedTuple):
    """What a retarget needs before the frames: the dance's skeleton at rest (``dance``, a
    :class:`Rig` with zero rotations), both skeletons' body parts, the bone map (rig joint
    -> dance joint), the ``warnings`` (one line each: chains of the rig shorter than the
    dance's, names that disagree with the shape) and the map as :func:`format_map`
    prints it, warnings included."""

    dance: Rig
    dance_roles: Roles
    rig_roles: Roles
    mapping: dict[int, int]
    shown: str
    warnings: tuple[str, ...] = ()


def plan(dance: skeleton.Skeleton, rig: Rig, *, map_path: str | os.PathLike | None = None,
         dance_name: str = "<dance>") -> Plan:
    """The bone map of ``dance``'s skeleton onto ``rig`` (:func:`find_roles` on both,
    :func:`bone_map`, then ``--map``'s overrides from ``map_path``). RetargetError before
    any frame is touched when either cannot be mapped."""
    num = dance.num_joints
    src = Rig(dance, np.tile([1.0, 0, 0, 0], (num, 1)), np.zeros(3), UP, dance_name)
    src_roles, rig_roles = find_roles(src, "dance"), find_roles(rig)
    mapping = bone_map(rig_roles, src_roles, rig.skeleton.names, dance.names)
    if map_path is not None:
        mapping = _override(mapping, map_path, rig.skeleton, dance)
    warnings = (rig_roles.notes + src_roles.notes
                + tuple(_chain_notes(rig_roles, src_roles, rig.skeleton.names, dance.names)))
    shown = format_map(rig_roles, mapping, rig.skeleton, dance, warnings,
                       (rig_roles.convention, src_roles.convention))
    return Plan(src, src_roles, rig_roles, mapping, shown, warnings)


class Retargeted(NamedTuple):
    """The rig's dance: ``motion`` (the rig's skeleton and channels), the ``plan`` it
    followed, and each foot's planted frames ``contacts (T, 2)`` (left, right) as the
    dance plants them."""

    motion: bvh.Motion
    plan: Plan
    contacts: np.ndarray


def retarget(dance: bvh.Motion, rig: Rig, *, how: Plan | None = None,
             lock_feet: bool = True, dance_name: str = "<dance>") -> Retargeted:
    """``dance`` (any humanoid BVH motion; its rest is its zero pose) on ``rig``, by
    ``how`` (default :func:`plan` of the dance's skeleton); with ``lock_feet`` the planted
    feet are held by IK (on the legs that end in a foot joint)."""
    how = how or plan(skeleton.Skeleton.from_motion(dance), rig, dance_name=dance_name)
    src, src_roles, rig_roles = how.dance, how.dance_roles, how.rig_roles
    root_s, quats_s = skeleton.motion_to_pose(dance)
    pos_s, pos_t = _rest_points(src), _rest_points(rig)
    frame_s, frame_t = _body_frame(src_roles, pos_s, UP), _body_frame(rig_roles, pos_t, rig.up)
    w = np.asarray(quat.from_matrix(frame_t @ frame_s.T), np.float64)
    q = _carry_rotations(src, rig, how.mapping, w, (_tips(src, src_roles, pos_s),
                                                    _tips(rig, rig_roles, pos_t)), quats_s,
                         _same_arc(rig_roles))
    scale = _leg_length(rig_roles, pos_t) / max(_leg_length(src_roles, pos_s), 1e-9)
    fps = 1.0 / dance.frame_time
    dance_pts = skeleton.points(src.skeleton, root_s, quats_s).astype(np.float64)
    feet_s = [_foot_points(src, src_roles, s) for s in "lr"]
    floor_s = floor.floor_height(np.concatenate([dance_pts[:, f] for f in feet_s], 1) @ UP)
    floor_t = float(min((pos_t[_foot_points(rig, rig_roles, s)] @ rig.up).min() for s in "lr"))
    place = _Placement(w, scale, dance_pts[0, src_roles.one["hips"]], floor_s,
                       pos_t[rig_roles.one["hips"]], floor_t, rig.up)
    root_t = _root_path(rig, rig_roles, q, place.map(dance_pts[:, src_roles.one["hips"]]))
    ankles_s = [src_roles.ends[f"leg.{s}"] for s in "lr"]
    contacts = floor.foot_contacts(_gather(dance_pts, feet_s), fps, floor_s)
    if lock_feet:
        ankles = np.stack([place.map(dance_pts[:, a]) for a in ankles_s], 1)
        q = _plant(rig, rig_roles, root_t, q, contacts, ankles, floor_t)
    motion = skeleton.pose_to_motion(rig.skeleton, root_t, q.astype(np.float32),
                                     dance.frame_time)
    return Retargeted(motion, how, contacts)


def _same_arc(roles: Roles) -> dict[int, int]:
    """Joints whose rest bone is not comparable across rigs, -> the joint whose arc they
    take: the head (its tip may be its face, its eyes or the top of its skull) takes the
    neck's, so that it keeps its own rest pose on the neck."""
    o = roles.one
    below = ([o["hips"], *roles.spine, *roles.neck])[-1]
    return {o["head"]: below} if "head" in o else {}


def _carry_rotations(src: Rig, rig: Rig, mapping: dict[int, int], w: np.ndarray,
                     tips: tuple[dict, dict], quats_s: np.ndarray,
                     same_arc: dict[int, int]) -> np.ndarray:
    """The rig's local rotations ``(T, J, 4)``: ``G_t = W D W^-1 A R_t`` per mapped joint
    (``A`` the shortest arc from the rig's rest bone onto the dance's, or the arc of the
    joint ``same_arc`` names), the rest rotation elsewhere."""
    g_s = _globals(src.skeleton.parents, np.asarray(quats_s, np.float64))
    rest_s = _globals(src.skeleton.parents, src.rest)
    rest_t = _globals(rig.skeleton.parents, rig.rest)
    pos_s, pos_t = _rest_points(src), _rest_points(rig)
    tips_s, tips_t = tips
    n, num = len(g_s), rig.skeleton.num_joints
    local = np.empty((n, num, 4))
    world = np.empty((n, num, 4))
    arcs: dict[int, np.ndarray] = {}
    for t, p in enumerate(rig.skeleton.parents):
        if t in mapping:
            s = mapping[t]
            turn = _mul(_mul(w, _mul(g_s[:, s], _conj(rest_s[s]))), _conj(w))
            arc = np.array([1.0, 0, 0, 0])
            if t in same_arc:
                arc = arcs.get(same_arc[t], arc)
            elif t in tips_t and s in tips_s:
                arc = _arc(tips_t[t] - pos_t[t], _rotate(w, tips_s[s] - pos_s[s]))
            arcs[t] = arc
            world[:, t] = _mul(turn, _mul(arc, rest_t[t]))
            local[:, t] = world[:, t] if p < 0 else _mul(_conj(world[:, p]), world[:, t])
        else:
            local[:, t] = rig.rest[t]
            world[:, t] = local[:, t] if p < 0 else _mul(world[:, p], local[:, t])
    return np.asarray(skeleton.make_continuous(local.astype(np.float32)), np.float64)


class _Placement(NamedTuple):
    """Dance world -> rig world for points: the horizontal travel turned by ``w`` and
    scaled from the dance's first hips position onto the rig's rest hips; the height
    above the floor scaled from the dance's floor onto the rig's."""

    w: np.ndarray
    scale: float
    start_s: np.ndarray
    floor_s: float
    start_t: np.ndarray
    floor_t: float
    up: np.ndarray

    def map(self, p: np.ndarray) -> np.ndarray:
        """``(T, 3)`` dance points -> ``(T, 3)`` rig points."""
        d = np.array(_rotate(self.w, (p - self.start_s) * self.scale))
        d -= np.outer(d @ self.up, self.up)
        height = self.floor_t + self.scale * (p @ UP - self.floor_s)
        base = self.start_t - np.dot(self.start_t, self.up) * self.up
        return base + d + np.outer(height, self.up)


def _root_path(rig: Rig, roles: Roles, q: np.ndarray, hips: np.ndarray) -> np.ndarray:
    """The root's position ``(T, 3)`` that puts the rig's hips at ``hips (T, 3)``."""
    root = np.tile(rig.root, (len(q), 1))
    at = skeleton.points(rig.skeleton, root, q.astype(np.float32))[:, roles.one["hips"]]
    return (root + hips - at).astype(np.float32)


def _plant(rig: Rig, roles: Roles, root: np.ndarray, q: np.ndarray, contacts: np.ndarray,
           ankles: np.ndarray, floor_t: float) -> np.ndarray:
    """Hold each planted foot where the dance plants it (``ankles (T, 2, 3)``, in the
    rig's world), by two-bone IK on the rig's legs that end in a foot joint; in a +Y-up
    turn of the rig's world (what :func:`dancejax.floor.lock_feet` expects), turned back
    after."""
    skel, o = rig.skeleton, roles.one
    legs = [i for i, s in enumerate("lr") if f"foot.{s}" in o]
    if not legs:
        return q
    turn = _arc(rig.up, UP)
    pos = skeleton.points(skel, root, q.astype(np.float32))[:, :skel.num_joints].astype(
        np.float64)
    roots = [j for j, p in enumerate(skel.parents) if p < 0]
    upright = q.copy()
    upright[:, roots] = _mul(turn, q[:, roots])
    chains = [(o[f"thigh.{s}"], o[f"shin.{s}"], o[f"foot.{s}"]) for s in "lr" if f"foot.{s}" in o]
    at = _rotate(turn, ankles[:, legs])
    planted = floor.lock_feet(skel.parents, upright, _rotate(turn, pos), chains,
                              contacts[:, legs], at=at, floor=floor_t)
    planted = np.asarray(planted, np.float64)
    planted[:, roots] = q[:, roots]
    return planted


# ----------------------------------------------------------------------------------------
# Files


def retarget_file(dance_path: str | os.PathLike, rig_path: str | os.PathLike,
                  out: str | os.PathLike, *, map_path: str | os.PathLike | None = None,
                  overwrite: bool = False, meta: dict | None = None,
                  show: Callable[[str], None] | None = None) -> tuple[Path, str]:
    """Read a dance and a rig, write the rig's dance to ``out`` (``.bvh``, ``.bvh.gz`` or
    ``.glb``; a glb rig's meshes go into a glb output); returns the path and the map as
    :func:`format_map` prints it (given to ``show`` too, before the dance is made).
    Nothing is written when anything fails."""
    suffix = gltf.check_suffix(out, gltf.WRITABLE, "output")
    if not overwrite and (Path(out).exists() or Path(out).is_symlink()):
        raise FileExistsError(17, "file exists; pass --overwrite to replace it", os.fspath(out))
    rig = load_rig(rig_path)
    dance = gltf.read_dance(dance_path)
    how = plan(skeleton.Skeleton.from_motion(dance), rig, map_path=map_path,
               dance_name=os.fspath(dance_path))
    if show is not None:
        show(how.shown)
    done = retarget(dance, rig, how=how)
    return write(done.motion, rig, out, suffix, overwrite=overwrite, meta=meta), done.plan.shown


def write(motion: bvh.Motion, rig: Rig, out: str | os.PathLike, suffix: str, *,
          overwrite: bool = False, meta: dict | None = None) -> Path:
    """The rig's dance to ``out``: onto the rig's own glb (its meshes kept) when both are
    glb, else as :func:`dancejax.gltf.write_dance` writes any dance."""
    if suffix == ".glb" and gltf.check_suffix(rig.path, gltf.READABLE, "rig") == ".glb":
        return gltf.write_onto(rig.path, motion, out, overwrite=overwrite, meta=meta)
    return gltf.write_dance(motion, out, overwrite=overwrite, meta=meta)


def add_arguments(p) -> None:
    """The flags (an ``argparse.ArgumentParser`` ``p``) of ``dancejax retarget`` and
    ``python -m dancejax.retarget`` (run: :func:`command`)."""
    p.add_argument("dance", metavar="DANCE", help="the dance: .bvh, .bvh.gz or .glb")
    p.add_argument("--rig", required=True, metavar="CHARACTER",
                   help="the character: a .bvh (first frame = rest pose) or a skinned .glb")
    p.add_argument("--out", required=True, metavar="OUT", help=".bvh, .bvh.gz or .glb")
    p.add_argument("--map", metavar="FILE.json", default=None,
                   help='bone map overrides: {"rig joint": "dance joint" or null}')
    p.add_argument("--show-map", action="store_true",
                   help="print the bone map used and its warnings (chains of the rig shorter "
                        "than the dance's, names the shape disagrees with)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing OUT")
    p.add_argument("--debug", action="store_true", help="show tracebacks")


def command(args) -> int:
    """``dancejax retarget`` with its parsed flags."""
    path, _ = retarget_file(args.dance, args.rig, args.out, map_path=args.map,
                            overwrite=args.overwrite, show=print if args.show_map else None)
    print(f"wrote {path}")
    return 0


def main(argv: list[str] | None = None) -> int:
    import argparse

    from dancejax import errors

    p = argparse.ArgumentParser(prog="python -m dancejax.retarget",
                                description="Put a dance on another character's rig.")
    add_arguments(p)
    return errors.run(command, p.parse_args(argv))


if __name__ == "__main__":
    import sys

    from dancejax import entry

    sys.exit(entry.program(main))
