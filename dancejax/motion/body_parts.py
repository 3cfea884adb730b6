"""A skeleton's body parts (:func:`find_roles`): the hips, the spine to the chest, the neck
and the head, each limb's clavicle, upper arm, forearm and hand or thigh, shin, foot and
toe, found on a dance's skeleton and on any humanoid rig (:class:`Rig`, its rest pose) —
by the bones' names first, read in the convention the rig's names as a whole follow
(:mod:`dancejax.motion.bone_names`), and by the hierarchy's shape for what no name gives.
:mod:`dancejax.motion.retarget` maps one skeleton's parts onto the other's.

One concept, so one module despite its length."""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from dancejax.core.errors import DancejaxError
from dancejax.motion import bone_names, bvh, npquat, skeleton

__all__ = ["CHAINS", "CORE", "SIDE", "UP", "RetargetError", "Rig", "Roles", "children",
           "find_roles", "rest_points", "rig_of_motion", "site_points"]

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
    ``"foot.l"``, ``"toe.l"``: the roles of :mod:`dancejax.motion.bone_names`; a rig may lack the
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


def rig_of_motion(motion: bvh.Motion, path: str = "<rig>", up=UP) -> Rig:
    """A rig from a motion: its hierarchy, its first frame as the rest pose."""
    root, quats = skeleton.motion_to_pose(motion)
    if not len(quats):
        raise RetargetError(f"{path}: the rig has no frame (its first one is the rest pose)")
    return Rig(skeleton.Skeleton.from_motion(motion), np.asarray(quats[0], np.float64),
               np.asarray(root[0], np.float64), npquat.unit(np.asarray(up, np.float64)), path)


def rest_points(rig: Rig) -> np.ndarray:
    """World positions at rest: every joint, then every End Site, ``(J + S, 3)``."""
    return _points_at(rig.skeleton, rig.root.tobytes(), rig.rest.tobytes())


@functools.lru_cache(maxsize=16)
def _points_at(skel: skeleton.Skeleton, root: bytes, rest: bytes) -> np.ndarray:
    root_ = np.frombuffer(root, np.float64).reshape(1, 3)
    rest_ = np.frombuffer(rest, np.float64).reshape(1, skel.num_joints, 4)
    out = skeleton.points(skel, root_, rest_)[0].astype(np.float64)
    out.flags.writeable = False
    return out


CORE = {"arm": ("upper_arm", "forearm", "hand"), "leg": ("thigh", "shin", "foot")}


CHAINS = {"arm": ("clavicle",) + CORE["arm"], "leg": CORE["leg"] + ("toe",)}


SIDE = {"l": "left", "r": "right"}


_PREFIX_RANK = {"def": 0, "org": 2}  # Rigify: its deform bones before its original ones


def children(parents: Sequence[int]) -> list[list[int]]:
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


def site_points(skel: skeleton.Skeleton, j: int) -> list[int]:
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
    sites = site_points(skel, chain[-1])
    return chain + ([max(sites, key=score)] if sites else [])


def _limbs_by_shape(skel: skeleton.Skeleton, pos: np.ndarray,
                    up: np.ndarray) -> dict[str, tuple[int, int, int]]:
    """Each limb's (upper, lower, end) from the hierarchy's shape alone (for rigs named
    ``joint12``): ``{"leg.l": (thigh, shin, ankle), "arm.r": (upper arm, forearm,
    wrist), ...}``, point indices (the end an End Site where the limb has no hand or
    foot joint)."""
    kids = children(skel.parents)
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
    reach = lambda n: np.linalg.norm(np.cross(pos[n] - pos[hips], npquat.unit(axis)))  # noqa: E731
    arms = sorted(kids[chest], key=lambda c: -max(reach(n) for n in _subtree(kids, c)))[:2]
    arms = [_limb_triple(_with_site(skel, _main_chain(kids, c, reach), reach), pos)
            for c in arms]
    if None in arms:
        return {}
    forward = np.zeros(3)
    for _, _, foot in legs:  # the toes point forward
        if foot < skel.num_joints:
            tip = [n for n in _subtree(kids, foot) if n != foot] + site_points(skel, foot)
            forward += (np.mean(pos[tip], 0) if tip else pos[foot]) - pos[foot]
    if np.linalg.norm(forward - np.dot(forward, up) * up) < 1e-9:
        forward = np.array([0.0, 0, 1.0])  # no toes: BVH's own forward, +Z
    left = np.cross(up, npquat.unit(forward - np.dot(forward, up) * up))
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
    """One skeleton's body parts, names first (:mod:`dancejax.motion.bone_names`), the shape for
    what no name gives; ``notes`` collects where they disagree."""

    def __init__(self, rig: Rig, what: str):
        self.rig, self.what = rig, what
        self.skel = rig.skeleton
        self.names = self.skel.names
        self.parents = self.skel.parents
        self.kids = children(self.parents)
        self.pos = rest_points(rig)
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
        core = CORE[limb]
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
                    end = next(iter(site_points(self.skel, last)), None)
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
        core = CORE[limb]
        chain = [self.up(got[core[0]]), got[core[0]]]
        while True:
            c = _down(self.skel, self.kids, self.pos, self.named.halves, chain[-1])
            if c is None:
                break
            chain.append(c)
        last = self.named.halves.get(chain[-1], [chain[-1]])[-1]
        chain += site_points(self.skel, last)[:1]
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
            f"the {self.what}'s {SIDE[side]} {limb}: the names give {said}, "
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
                missing.append(f"{SIDE[s]} {limb}")
                continue
            bones, end = f
            one.update({f"{r}.{s}": j for r, j in bones.items()})
            ends[f"{limb}.{s}"] = end
    for s in "lr":
        if f"leg.{s}" in ends and ends[f"leg.{s}"] is None:
            missing.append(f"{SIDE[s]} ankle (its shin has no End Site)")
    if missing:
        raise RetargetError(f"{rig.path}: cannot map this {what}: no {', '.join(missing)} found "
                            f"(it needs two legs and two arms; --map FILE.json can name them)")
    spine, neck = finder.trunk(one)
    return Roles(one, spine, neck, ends, finder.named.halves, finder.read_as,
                 tuple(finder.notes))
