"""Retargeting: a dance on one skeleton -> the same dance on any humanoid rig.

    python -m dancejax retarget dance.bvh --rig character.glb --out dance.glb
    sample.py --audio song.ogg --rig character.bvh --out dance.bvh

The **rig** is a BVH (its hierarchy, and its first frame as the rest pose) or a glTF
``.glb`` with a skin (its joints' rest TRS; a ``.glb`` output keeps its meshes, skins and
materials, :func:`dancejax.formats.gltf.write_onto`; the files are read and written by
:mod:`dancejax.formats.files`). The output has exactly the rig's joints, names, hierarchy,
offsets and channel order; joints the dance does not drive (fingers, twist bones, props)
keep their rest rotation.

**The bone map is found** (:func:`dancejax.motion.body_parts.find_roles`), on the dance's
skeleton and on the rig alike, **names first, shape second, bone by bone**. The names are
read in the naming convention that the skeleton's names as a whole follow
(:mod:`dancejax.motion.bone_names`: Mixamo, Blender / Rigify, Unreal, CMU, SMPL, 3ds Max
Biped, VRM, Daz Genesis, Character Creator, MakeHuman; ``shoulder`` is the clavicle to
Blender and Mixamo but the upper arm to SMPL): every bone a name calls a clavicle, upper
arm, forearm, hand, thigh, shin, foot, toe, spine, neck or head is that. A segment split in
halves (Rigify's ``upper_arm.L`` / ``upper_arm.L.001``, Daz's ``lShldrBend`` /
``lShldrTwist``) is driven at its top bone, its other halves follow at rest. What no name
gives comes from the hierarchy next to what the names give (the forearm above a named hand,
past twist and roll helpers; the hand below a named forearm, or none: a chain may end at the
forearm or the shin, its End Site then the wrist or the ankle), or, for a limb no name gives
at all, from the hierarchy's shape (the hips: the joint whose subtrees go down twice and up
once; each limb's two longest consecutive bones, End Sites included; the left side from the
toes' forward and the world's up). The trunk: the hips (by name, else where the legs meet),
the chest (where the arms meet), the neck (from the first bone named neck, else above the
chest), the head (by name; else the top of the chain above the neck, before any face, jaw,
eye or ear bone: the head is not its face). Chains of different lengths (3 spine joints onto
5) are spread evenly. :func:`plan` warns where a chain of the rig has fewer bones than the
dance's and where a limb's names and its bones' lengths disagree (``--show-map`` prints the
warnings). ``--map FILE.json`` overrides entries (``{"rig joint": "dance joint" or null}``).

**Rest poses and proportions.** With ``R`` a joint's rest world rotation (dance ``R_s``, rig
``R_t``), the dance's world turn of its joint ``D = G_s R_s^-1`` is carried onto the rig's
joint as ``G_t = W D W^-1 A R_t``: ``W`` turns the dance's body frame (left, up, forward at
rest) onto the rig's, and ``A`` is the shortest arc that turns the rig's rest bone onto the
dance's rest bone (so a T-pose dance drives an A-pose rig correctly, and bones along any
local axis; the head, whose rest bone may point at its face or its crown, takes the neck's
arc and keeps its own rest pose on the neck). The hips' travel is scaled by the legs'
length ratio; the floor is where the rig's feet stand at rest; and each foot the dance
plants (:func:`dancejax.motion.ground.foot_contacts`) is held, by the two-bone IK of
:func:`dancejax.motion.ground.lock_feet` on the rig's legs (those that end in a foot joint), where
the dance's foot is, scaled.

Quaternions are wxyz, ``(..., 4)``, as everywhere in dancejax.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np

from dancejax.motion import bone_names, bvh, ground, npquat, quat, skeleton
from dancejax.motion.body_parts import (CHAINS, CORE, RetargetError, Rig, Roles, SIDE, UP,
                                        children, find_roles, rest_points, site_points)

__all__ = ["Plan", "Retargeted", "bone_map", "format_map", "plan", "retarget"]


# ----------------------------------------------------------------------------------------
# Small geometry (NumPy, float64)


# ----------------------------------------------------------------------------------------
# Finding the body parts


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
        for limb, chain in CHAINS.items():
            r = [rig.one[f"{c}.{s}"] for c in chain if f"{c}.{s}" in rig.one]
            d = [dance.one[f"{c}.{s}"] for c in chain if f"{c}.{s}" in dance.one]
            lost = [dance_names[dance.one[f"{c}.{s}"]] for c in chain
                    if f"{c}.{s}" in dance.one and f"{c}.{s}" not in rig.one]
            if len(r) < len(d):
                notes.append(f"the rig's {SIDE[s]} {limb} has {len(r)} bones "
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
    left = npquat.unit(left - np.dot(left, up) * up)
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
        for limb, chain in CHAINS.items():
            js = [o[f"{c}.{s}"] for c in chain if f"{c}.{s}" in o]
            nxt.update(zip(js, js[1:]))
            upper, lower, end = (f"{c}.{s}" for c in CORE[limb])
            if end not in o and roles.ends.get(f"{limb}.{s}") is not None:
                nxt[o[lower]] = roles.ends[f"{limb}.{s}"]
    for top, hs in roles.halves.items():
        if top in nxt:
            nxt.update({h: nxt[top] for h in hs})
    kids = children(skel.parents)
    out = {}
    for j in range(skel.num_joints):
        ends = [nxt[j]] if j in nxt else (kids[j] or site_points(skel, j))
        if ends:
            tip = np.mean(pos[ends], axis=0)
            if np.linalg.norm(tip - pos[j]) > 1e-9:
                out[j] = tip
    for s in "lr":  # a forearm with no hand, no End Site (a glb's leaf): straight on
        upper, lower = (o[f"{c}.{s}"] for c in CORE["arm"][:2])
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
    return js + [p for j in js for p in site_points(rig.skeleton, j)]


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
    pos_s, pos_t = rest_points(src), rest_points(rig)
    frame_s, frame_t = _body_frame(src_roles, pos_s, UP), _body_frame(rig_roles, pos_t, rig.up)
    w = np.asarray(quat.from_matrix(frame_t @ frame_s.T), np.float64)
    q = _carry_rotations(src, rig, how.mapping, w, (_tips(src, src_roles, pos_s),
                                                    _tips(rig, rig_roles, pos_t)), quats_s,
                         _same_arc(rig_roles))
    scale = _leg_length(rig_roles, pos_t) / max(_leg_length(src_roles, pos_s), 1e-9)
    fps = 1.0 / dance.frame_time
    dance_pts = skeleton.points(src.skeleton, root_s, quats_s).astype(np.float64)
    feet_s = [_foot_points(src, src_roles, s) for s in "lr"]
    floor_s = ground.floor_height(np.concatenate([dance_pts[:, f] for f in feet_s], 1) @ UP)
    floor_t = float(min((pos_t[_foot_points(rig, rig_roles, s)] @ rig.up).min() for s in "lr"))
    place = _Placement(w, scale, dance_pts[0, src_roles.one["hips"]], floor_s,
                       pos_t[rig_roles.one["hips"]], floor_t, rig.up)
    root_t = _root_path(rig, rig_roles, q, place.map(dance_pts[:, src_roles.one["hips"]]))
    ankles_s = [src_roles.ends[f"leg.{s}"] for s in "lr"]
    contacts = ground.foot_contacts(_gather(dance_pts, feet_s), fps, floor_s)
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
    g_s = npquat.world(src.skeleton.parents, np.asarray(quats_s, np.float64))
    rest_s = npquat.world(src.skeleton.parents, src.rest)
    rest_t = npquat.world(rig.skeleton.parents, rig.rest)
    pos_s, pos_t = rest_points(src), rest_points(rig)
    tips_s, tips_t = tips
    n, num = len(g_s), rig.skeleton.num_joints
    local = np.empty((n, num, 4))
    world = np.empty((n, num, 4))
    arcs: dict[int, np.ndarray] = {}
    for t, p in enumerate(rig.skeleton.parents):
        if t in mapping:
            s = mapping[t]
            turn = npquat.mul(npquat.mul(w, npquat.mul(g_s[:, s], npquat.conj(rest_s[s]))),
                              npquat.conj(w))
            arc = np.array([1.0, 0, 0, 0])
            if t in same_arc:
                arc = arcs.get(same_arc[t], arc)
            elif t in tips_t and s in tips_s:
                arc = npquat.arc(tips_t[t] - pos_t[t], npquat.rotate(w, tips_s[s] - pos_s[s]))
            arcs[t] = arc
            world[:, t] = npquat.mul(turn, npquat.mul(arc, rest_t[t]))
            local[:, t] = world[:, t] if p < 0 else npquat.mul(npquat.conj(world[:, p]), world[:,
                                                                                               t])
        else:
            local[:, t] = rig.rest[t]
            world[:, t] = local[:, t] if p < 0 else npquat.mul(world[:, p], local[:, t])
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
        d = np.array(npquat.rotate(self.w, (p - self.start_s) * self.scale))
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
    turn of the rig's world (what :func:`dancejax.motion.ground.lock_feet` expects), turned back
    after."""
    skel, o = rig.skeleton, roles.one
    legs = [i for i, s in enumerate("lr") if f"foot.{s}" in o]
    if not legs:
        return q
    turn = npquat.arc(rig.up, UP)
    pos = skeleton.points(skel, root, q.astype(np.float32))[:, :skel.num_joints].astype(
        np.float64)
    roots = [j for j, p in enumerate(skel.parents) if p < 0]
    upright = q.copy()
    upright[:, roots] = npquat.mul(turn, q[:, roots])
    chains = [(o[f"thigh.{s}"], o[f"shin.{s}"], o[f"foot.{s}"]) for s in "lr" if f"foot.{s}" in o]
    at = npquat.rotate(turn, ankles[:, legs])
    planted = ground.lock_feet(skel.parents, upright, npquat.rotate(turn, pos), chains,
                              contacts[:, legs], at=at, floor=floor_t)
    planted = np.asarray(planted, np.float64)
    planted[:, roots] = q[:, roots]
    return planted
