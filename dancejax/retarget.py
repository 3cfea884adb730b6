"""Retargeting: a dance on one skeleton -> the same dance on any humanoid rig.

    python -m dancejax.retarget dance.bvh --rig character.glb --out dance.glb
    sample.py --audio song.ogg --rig character.bvh --out dance.bvh

The **rig** is a BVH (its hierarchy, and its first frame as the rest pose) or a glTF
``.glb`` with a skin (its joints' rest TRS; a ``.glb`` output keeps its meshes, skins and
materials, :func:`dancejax.gltf.write_onto`). The output has exactly the rig's joints,
names, hierarchy, offsets and channel order; joints the dance does not drive (fingers,
twist bones, props) keep their rest rotation.

**The bone map is found** (:func:`find_roles`), on the dance's skeleton and on the rig
alike: the hands and feet by name (``LeftHand``, ``mixamorig:LeftFoot``, ``hand.L``,
``hand_l``, ``l_hand``, ``lHand``, ``L_Wrist``, ``left_ankle``, ...: the side as a prefix or
suffix word, ``left``/``right`` or ``l``/``r``; a wrist before a hand and an ankle before a
foot, as in SMPL, whose ``left_foot`` is the toes), or, where names say nothing, by the
hierarchy's shape (the hips: the joint whose subtrees go down twice and up once; each limb's
two longest consecutive bones; the left side from the toes' forward and the world's up). The
rest follows from the hierarchy: the knee and hip above a foot, the elbow and shoulder above
a hand, the collar bone between the chest (where the arms meet) and the upper arm, the spine
from the hips (where the legs meet) to the chest, the neck up to the head (by name, else
the chain's end). Chains of different lengths (3 spine joints onto 5) are spread evenly.
``--map FILE.json`` overrides entries (``{"rig joint": "dance joint" or null}``).

**Rest poses and proportions.** With ``R`` a joint's rest world rotation (dance ``R_s``, rig
``R_t``), the dance's world turn of its joint ``D = G_s R_s^-1`` is carried onto the rig's
joint as ``G_t = W D W^-1 A R_t``: ``W`` turns the dance's body frame (left, up, forward at
rest) onto the rig's, and ``A`` is the shortest arc that turns the rig's rest bone onto the
dance's rest bone (so a T-pose dance drives an A-pose rig correctly, and bones along any
local axis). The hips' travel is scaled by the legs' length ratio; the floor is where the
rig's feet stand at rest; and each foot the dance plants (:func:`dancejax.floor.
foot_contacts`) is held, by the two-bone IK of :func:`dancejax.floor.lock_feet` on the rig's
legs, where the dance's foot is, scaled.

Quaternions are wxyz, ``(..., 4)``, as everywhere in dancejax.
"""

from __future__ import annotations

import functools
import json
import os
import re
from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np

from dancejax import bvh, floor, gltf, quat, skeleton
from dancejax.errors import DancejaxError

__all__ = ["Plan", "RetargetError", "Retargeted", "Rig", "Roles", "add_arguments", "bone_map",
           "command", "find_roles", "format_map", "load_rig", "main", "plan", "retarget",
           "retarget_file", "rig_of_motion", "write"]

UP = np.array([0.0, 1.0, 0.0])  # BVH's and glTF's world up
_SKIP = ("twist", "roll")  # helper bones that are not in a limb's chain
# Namespace-like prefixes (Mixamo, Rigify, 3ds Max Biped, Character Creator, VRM, SMPL's FBX)
_PREFIXES = ("mixamorig", "def-", "org-", "mch-", "bip001", "bip01", "cc_base_", "j_bip_c_",
             "j_bip_", "m_avg_", "f_avg_", "smpl_")
_ENDS = {"wrist": "hand", "hand": "hand", "ankle": "foot", "foot": "foot"}
_PREFER = ("wrist", "hand", "ankle", "foot")  # SMPL has both: its hand/foot are fingers/toes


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
    """Body parts -> joint indices: ``one`` (``"hips"``, ``"head"``, ``"hand.l"``,
    ``"upper_arm.r"``, ...) and the chains ``spine`` (hips excluded, chest last) and
    ``neck`` (head excluded)."""

    one: dict[str, int]
    spine: list[int]
    neck: list[int]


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


def _side_word(name: str) -> tuple[str | None, str]:
    """``"mixamorig:LeftHand"`` -> ``("l", "hand")``; ``"hand.R"`` -> ``("r", "hand")``;
    ``"Head"`` -> ``(None, "head")``."""
    n = _plain(name)
    for side, word in (("l", "left"), ("r", "right")):
        if n.startswith(word) and len(n) > len(word):
            return side, n[len(word):]
        if n.endswith(word) and len(n) > len(word):
            return side, n[:-len(word)]
    for side in "lr":
        if n.startswith(side) and n[1:] in _ENDS:
            return side, n[1:]
        if n.endswith(side) and n[:-1] in _ENDS:
            return side, n[:-1]
    return None, n


def _ends_by_name(names: Sequence[str]) -> dict[str, int]:
    """``{"hand.l": j, "foot.r": j, "head": j, ...}`` of the names that say it."""
    found: dict[str, tuple[int, int]] = {}  # role -> (preference, joint)
    for j, name in enumerate(names):
        side, word = _side_word(name)
        if side and word in _ENDS:
            role, rank = f"{_ENDS[word]}.{side}", _PREFER.index(word)
            if role not in found or rank < found[role][0]:
                found[role] = (rank, j)
        elif side is None and word == "head" and "head" not in found:
            found["head"] = (0, j)
    return {role: j for role, (_, j) in found.items()}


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


def _limb_triple(chain: list[int], pos: np.ndarray) -> tuple[int, int, int] | None:
    """The consecutive ``(a, b, c)`` of ``chain`` with the longest two bones a-b, b-c."""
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


def _ends_by_shape(skel: skeleton.Skeleton, pos: np.ndarray, up: np.ndarray) -> dict[str, int]:
    """The hands and feet from the hierarchy's shape alone (for rigs named ``joint12``)."""
    kids = _children(skel.parents)
    height = pos[:, :3] @ up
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
    legs = [_limb_triple(_main_chain(kids, c, lambda n: -height[n]), pos) for c in legs]
    spine = _main_chain(kids, spine_top, lambda n: height[n])
    chest = next((j for j in spine if len(kids[j]) >= 3), None)
    if chest is None or None in legs:
        return {}
    axis = pos[chest] - pos[hips]
    reach = lambda n: np.linalg.norm(np.cross(pos[n] - pos[hips], _unit(axis)))  # noqa: E731
    arms = sorted(kids[chest], key=lambda c: -max(reach(n) for n in _subtree(kids, c)))[:2]
    arms = [_limb_triple(_main_chain(kids, c, reach), pos) for c in arms]
    if None in arms:
        return {}
    forward = np.zeros(3)
    for _, _, foot in legs:  # the toes point forward
        tip = [n for n in _subtree(kids, foot) if n != foot] + [
            skel.num_joints + i for i, (j, _) in enumerate(skel.end_sites) if j == foot]
        forward += (np.mean(pos[tip], 0) if tip else pos[foot]) - pos[foot]
    left = np.cross(up, _unit(forward - np.dot(forward, up) * up))
    out = {}
    for part, (l3, r3) in (("foot", legs), ("hand", arms)):
        if np.dot(pos[l3[2]] - pos[r3[2]], left) < 0:
            l3, r3 = r3, l3
        out[f"{part}.l"], out[f"{part}.r"] = l3[2], r3[2]
    return out


def _up_one(skel: skeleton.Skeleton, j: int) -> int:
    """The parent of ``j``, passing over twist and roll helpers."""
    p = skel.parents[j]
    while p >= 0 and any(w in skel.names[p].lower() for w in _SKIP):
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


def find_roles(rig: Rig, what: str = "rig") -> Roles:
    """The rig's body parts (see the module docstring); RetargetError naming what is
    missing when it has no two legs and two arms (``what``: "rig" or "dance", for it)."""
    skel = rig.skeleton
    pos = _rest_points(rig)
    ends = _ends_by_name(skel.names)
    if not all(k in ends for k in ("hand.l", "hand.r", "foot.l", "foot.r")):
        ends = {**ends, **_ends_by_shape(skel, pos, rig.up)}
    missing = [limbs for limbs, keys in (("legs", ("foot.l", "foot.r")),
                                         ("arms", ("hand.l", "hand.r")))
               if not all(k in ends for k in keys)]
    one: dict[str, int] = {}
    for side in "lr":
        for part, chain in (("foot", ("lower_leg", "upper_leg")),
                            ("hand", ("forearm", "upper_arm"))):
            j = ends.get(f"{part}.{side}", -1)
            if j < 0:
                continue
            one[f"{part}.{side}"] = j
            for role in chain:
                j = _up_one(skel, j)
                if j < 0:
                    missing.append(f"the {part}'s {role.replace('_', ' ')} ({side})")
                    break
                one[f"{role}.{side}"] = j
    if missing:
        raise RetargetError(f"{rig.path}: cannot map this {what}: no {', '.join(missing)} found "
                            f"(it needs two legs and two arms; --map FILE.json can name them)")
    return _trunk(rig, one, ends.get("head"), what)


def _trunk(rig: Rig, one: dict[str, int], head: int | None, what: str) -> Roles:
    """The hips, spine, collar bones, neck, head and toes, given the limbs."""
    skel, parents = rig.skeleton, rig.skeleton.parents
    kids = _children(parents)
    hips = _lowest_common(parents, one["upper_leg.l"], one["upper_leg.r"])
    chest = _lowest_common(parents, one["upper_arm.l"], one["upper_arm.r"])
    if hips < 0 or chest < 0:
        raise RetargetError(f"{rig.path}: cannot map this {what}: its legs or arms do not meet "
                            f"in one joint")
    one["hips"] = hips
    spine = _path(parents, hips, chest)
    for side in "lr":
        between = _path(parents, chest, one[f"upper_arm.{side}"])[:-1]
        if between:
            one[f"shoulder.{side}"] = between[-1]
        toes = [c for c in kids[one[f"foot.{side}"]]
                if not any(w in skel.names[c].lower() for w in _SKIP)]
        if toes:
            one[f"toe.{side}"] = max(toes, key=lambda c: len(_subtree(kids, c)))
    if head is None or not _path(parents, chest, head):
        arms = {_path(parents, chest, one[f"upper_arm.{s}"])[0] for s in "lr"}
        rest = [c for c in kids[chest] if c not in arms]
        if not rest:
            return Roles(one, spine, [])
        pos = _rest_points(rig)
        height = lambda n: float(pos[n] @ rig.up)  # noqa: E731
        chain = _main_chain(kids, max(rest, key=lambda c: max(
            height(n) for n in _subtree(kids, c))), height)
        head = chain[-1] if len(chain) == 1 or kids[chain[-1]] else chain[-2]
    one["head"] = head
    return Roles(one, spine, _path(parents, chest, head)[:-1])


# ----------------------------------------------------------------------------------------
# The bone map: rig joint -> dance joint


def _spread(targets: list[int], sources: list[int]) -> dict[int, int]:
    if not targets or not sources:
        return {}
    if len(targets) == 1:
        return {targets[0]: sources[-1]}
    return {t: sources[round(i * (len(sources) - 1) / (len(targets) - 1))]
            for i, t in enumerate(targets)}


def _plain(name: str) -> str:
    n = re.split(r"[:|]", name)[-1].lower()
    for p in _PREFIXES:
        if n.startswith(p) and len(n) > len(p):
            n = n[len(p):]
    return re.sub(r"[\s_.\-]+", "", n)


def bone_map(rig: Roles, dance: Roles, rig_names: Sequence[str] = (),
             dance_names: Sequence[str] = ()) -> dict[int, int]:
    """Rig joint -> the dance joint that drives it: every body part both have, then every
    other rig joint whose name the dance has too (fingers, say; compared without a
    namespace prefix, letter case or separators)."""
    out = {rig.one[k]: dance.one[k] for k in rig.one if k in dance.one}
    out.update(_spread(rig.spine, dance.spine))
    out.update(_spread(rig.neck, dance.neck or dance.spine[-1:]))
    used = set(out.values())
    by_name = {_plain(n): j for j, n in enumerate(dance_names)}
    for t, name in enumerate(rig_names):
        s = by_name.get(_plain(name))
        if t not in out and s is not None and s not in used:
            out[t] = s
    return out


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
               dance: skeleton.Skeleton) -> str:
    """The map as lines ``rig joint <- dance joint  (part)``, in the rig's joint order."""
    part = {j: k for k, j in roles.one.items()}
    part.update({j: "spine" for j in roles.spine})
    part.update({j: "neck" for j in roles.neck})
    width = max(len(n) for n in rig.names)
    lines = []
    for t in range(rig.num_joints):
        src = dance.names[mapping[t]] if t in mapping else "(rest)"
        lines.append(f"{rig.names[t]:<{width}} <- {src}" + (f"  ({part[t]})" if t in part else ""))
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------
# The retarget


def _body_frame(roles: Roles, pos: np.ndarray, up: np.ndarray) -> np.ndarray:
    """The body's frame at rest, ``(3, 3)``: columns left, up, forward."""
    o = roles.one
    left = (pos[o["upper_leg.l"]] - pos[o["upper_leg.r"]]) + (
        pos[o["upper_arm.l"]] - pos[o["upper_arm.r"]])
    left = _unit(left - np.dot(left, up) * up)
    return np.stack([left, up, np.cross(left, up)], axis=1)


def _tips(rig: Rig, roles: Roles, pos: np.ndarray) -> dict[int, np.ndarray]:
    """Where each joint's bone points at rest: joint -> the world point its bone reaches
    (the next joint of its part's chain, else the mean of its children, else its End
    Sites); joints with none are left out."""
    skel = rig.skeleton
    o, nxt = roles.one, {}
    trunk = [o["hips"], *roles.spine, *roles.neck, o["head"]]
    nxt.update(zip(trunk, trunk[1:]))
    for s in "lr":
        for chain in (("shoulder", "upper_arm", "forearm", "hand"),
                      ("upper_leg", "lower_leg", "foot", "toe")):
            js = [o[f"{c}.{s}"] for c in chain if f"{c}.{s}" in o]
            nxt.update(zip(js, js[1:]))
    kids = _children(skel.parents)
    sites = {}
    for i, (j, _) in enumerate(skel.end_sites):
        sites.setdefault(j, []).append(skel.num_joints + i)
    out = {}
    for j in range(skel.num_joints):
        ends = [nxt[j]] if j in nxt else (kids[j] or sites.get(j, []))
        if ends:
            tip = np.mean(pos[ends], axis=0)
            if np.linalg.norm(tip - pos[j]) > 1e-9:
                out[j] = tip
    return out


def _leg_length(roles: Roles, pos: np.ndarray) -> float:
    o = roles.one
    return float(np.mean([np.linalg.norm(pos[o[f"upper_leg.{s}"]] - pos[o[f"lower_leg.{s}"]])
                          + np.linalg.norm(pos[o[f"lower_leg.{s}"]] - pos[o[f"foot.{s}"]])
                          for s in "lr"]))


def _foot_points(rig: Rig, roles: Roles, side: str) -> list[int]:
    """Indices into :func:`skeleton.points` of a foot: its ankle, toe and End Sites."""
    skel, o = rig.skeleton, roles.one
    js = [o[f"foot.{side}"]] + ([o[f"toe.{side}"]] if f"toe.{side}" in o else [])
    return js + [skel.num_joints + i for i, (j, _) in enumerate(skel.end_sites) if j in js]


class Plan(NamedTuple):
    """What a retarget needs before the frames: the dance's skeleton at rest (``dance``, a
    :class:`Rig` with zero rotations), both skeletons' body parts, the bone map (rig joint
    -> dance joint) and that map as :func:`format_map` prints it."""

    dance: Rig
    dance_roles: Roles
    rig_roles: Roles
    mapping: dict[int, int]
    shown: str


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
    return Plan(src, src_roles, rig_roles, mapping,
                format_map(rig_roles, mapping, rig.skeleton, dance))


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
    feet are held by IK."""
    how = how or plan(skeleton.Skeleton.from_motion(dance), rig, dance_name=dance_name)
    src, src_roles, rig_roles = how.dance, how.dance_roles, how.rig_roles
    root_s, quats_s = skeleton.motion_to_pose(dance)
    pos_s, pos_t = _rest_points(src), _rest_points(rig)
    frame_s, frame_t = _body_frame(src_roles, pos_s, UP), _body_frame(rig_roles, pos_t, rig.up)
    w = np.asarray(quat.from_matrix(frame_t @ frame_s.T), np.float64)
    q = _carry_rotations(src, rig, how.mapping, w, (_tips(src, src_roles, pos_s),
                                                    _tips(rig, rig_roles, pos_t)), quats_s)
    scale = _leg_length(rig_roles, pos_t) / max(_leg_length(src_roles, pos_s), 1e-9)
    fps = 1.0 / dance.frame_time
    dance_pts = skeleton.points(src.skeleton, root_s, quats_s).astype(np.float64)
    feet_s = [_foot_points(src, src_roles, s) for s in "lr"]
    floor_s = floor.floor_height(np.concatenate([dance_pts[:, f] for f in feet_s], 1) @ UP)
    floor_t = float(min((pos_t[_foot_points(rig, rig_roles, s)] @ rig.up).min() for s in "lr"))
    place = _Placement(w, scale, dance_pts[0, src_roles.one["hips"]], floor_s,
                       pos_t[rig_roles.one["hips"]], floor_t, rig.up)
    root_t = _root_path(rig, rig_roles, q, place.map(dance_pts[:, src_roles.one["hips"]]))
    pts = skeleton.foot_points(src.skeleton, root_s, quats_s,
                               [src_roles.one["foot.l"], src_roles.one["foot.r"]])
    contacts = floor.foot_contacts(pts.astype(np.float64), fps, floor_s)
    if lock_feet:
        ankles = np.stack([place.map(dance_pts[:, src_roles.one[f"foot.{s}"]]) for s in "lr"], 1)
        q = _plant(rig, rig_roles, root_t, q, contacts, ankles, floor_t)
    motion = skeleton.pose_to_motion(rig.skeleton, root_t, q.astype(np.float32),
                                     dance.frame_time)
    return Retargeted(motion, how, contacts)


def _carry_rotations(src: Rig, rig: Rig, mapping: dict[int, int],
                     w: np.ndarray, tips: tuple[dict, dict], quats_s: np.ndarray) -> np.ndarray:
    """The rig's local rotations ``(T, J, 4)``: ``G_t = W D W^-1 A R_t`` per mapped joint,
    the rest rotation elsewhere."""
    g_s = _globals(src.skeleton.parents, np.asarray(quats_s, np.float64))
    rest_s = _globals(src.skeleton.parents, src.rest)
    rest_t = _globals(rig.skeleton.parents, rig.rest)
    pos_s, pos_t = _rest_points(src), _rest_points(rig)
    tips_s, tips_t = tips
    n, num = len(g_s), rig.skeleton.num_joints
    local = np.empty((n, num, 4))
    world = np.empty((n, num, 4))
    for t, p in enumerate(rig.skeleton.parents):
        if t in mapping:
            s = mapping[t]
            turn = _mul(_mul(w, _mul(g_s[:, s], _conj(rest_s[s]))), _conj(w))
            arc = np.array([1.0, 0, 0, 0])
            if t in tips_t and s in tips_s:
                arc = _arc(tips_t[t] - pos_t[t], _rotate(w, tips_s[s] - pos_s[s]))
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
    rig's world), by two-bone IK on the rig's legs; in a +Y-up turn of the rig's world
    (what :func:`dancejax.floor.lock_feet` expects), turned back after."""
    skel, o = rig.skeleton, roles.one
    turn = _arc(rig.up, UP)
    pos = skeleton.points(skel, root, q.astype(np.float32))[:, :skel.num_joints].astype(
        np.float64)
    roots = [j for j, p in enumerate(skel.parents) if p < 0]
    upright = q.copy()
    upright[:, roots] = _mul(turn, q[:, roots])
    chains = [(o[f"upper_leg.{s}"], o[f"lower_leg.{s}"], o[f"foot.{s}"]) for s in "lr"]
    at = _rotate(turn, ankles)
    planted = floor.lock_feet(skel.parents, upright, _rotate(turn, pos), chains, contacts,
                              at=at, floor=floor_t)
    planted = np.asarray(planted, np.float64)
    planted[:, roots] = q[:, roots]
    return planted


# ----------------------------------------------------------------------------------------
# Files


def retarget_file(dance_path: str | os.PathLike, rig_path: str | os.PathLike,
                  out: str | os.PathLike, *, map_path: str | os.PathLike | None = None,
                  overwrite: bool = False, meta: dict | None = None) -> tuple[Path, str]:
    """Read a dance and a rig, write the rig's dance to ``out`` (``.bvh``, ``.bvh.gz`` or
    ``.glb``; a glb rig's meshes go into a glb output); returns the path and the map as
    :func:`format_map` prints it. Nothing is written when anything fails."""
    suffix = gltf.check_suffix(out, gltf.WRITABLE, "output")
    if not overwrite and (Path(out).exists() or Path(out).is_symlink()):
        raise FileExistsError(17, "file exists; pass --overwrite to replace it", os.fspath(out))
    rig = load_rig(rig_path)
    dance = gltf.read_dance(dance_path)
    done = retarget(dance, rig, how=plan(skeleton.Skeleton.from_motion(dance), rig,
                                         map_path=map_path, dance_name=os.fspath(dance_path)))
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
    p.add_argument("--show-map", action="store_true", help="print the bone map used")
    p.add_argument("--overwrite", action="store_true", help="replace an existing OUT")
    p.add_argument("--debug", action="store_true", help="show tracebacks")


def command(args) -> int:
    """``dancejax retarget`` with its parsed flags."""
    path, shown = retarget_file(args.dance, args.rig, args.out, map_path=args.map,
                                overwrite=args.overwrite)
    if args.show_map:
        print(shown)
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
