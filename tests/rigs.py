"""Rigs for the retarget tests, made here from the CMU skeleton of the corpus: renamed in
each naming convention, cut down to SMPL's 24 joints, posed in an A-pose (by the first
frame's rotations or by the offsets), with bones along other local axes, scaled, turned.

Every builder returns ``(motion, names)``: the rig as a one-frame BVH motion (its first
frame is its rest pose) and, per CMU joint name, the rig's name for it (None where the rig
has no such joint), so that a test can find each limb on the rig without the module's
own bone map.
"""

from __future__ import annotations

import math
import re

import numpy as np

from dancejax.motion import bvh, quat, skeleton

# CMU (the corpus's Poser-style names) -> (side, part).
_SIDED = re.compile(r"^(l|r|left|right)([A-Z].*)$")

PARTS = {
    "mixamo": {"hip": "Hips", "abdomen": "Spine", "chest": "Spine2", "neck": "Neck",
               "head": "Head", "Collar": "Shoulder", "Shldr": "Arm", "ForeArm": "ForeArm",
               "Hand": "Hand", "Buttock": "HipOffset", "Thigh": "UpLeg", "Shin": "Leg",
               "Foot": "Foot", "Eye": "Eye"},
    "blender": {"hip": "hips", "abdomen": "spine", "chest": "chest", "neck": "neck",
                "head": "head", "Collar": "shoulder", "Shldr": "upper_arm",
                "ForeArm": "forearm", "Hand": "hand", "Buttock": "pelvis", "Thigh": "thigh",
                "Shin": "shin", "Foot": "foot", "Eye": "eye"},
    "unreal": {"hip": "pelvis", "abdomen": "spine_01", "chest": "spine_03", "neck": "neck_01",
               "head": "head", "Collar": "clavicle", "Shldr": "upperarm",
               "ForeArm": "lowerarm", "Hand": "hand", "Buttock": "pelvis_offset",
               "Thigh": "thigh", "Shin": "calf", "Foot": "foot", "Eye": "eye"},
    "cmu_asf": {"hip": "Hips", "abdomen": "LowerBack", "chest": "Spine", "neck": "Neck",
                "head": "Head", "Collar": "Shoulder", "Shldr": "Arm", "ForeArm": "ForeArm",
                "Hand": "Hand", "Buttock": "HipJoint", "Thigh": "UpLeg", "Shin": "Leg",
                "Foot": "Foot", "Eye": "Eye"},
    "biped": {"hip": "Pelvis", "abdomen": "Spine", "chest": "Spine1", "neck": "Neck",
              "head": "Head", "Collar": "Clavicle", "Shldr": "UpperArm", "ForeArm": "Forearm",
              "Hand": "Hand", "Buttock": "HipOffset", "Thigh": "Thigh", "Shin": "Calf",
              "Foot": "Foot", "Eye": "Eye"},
    "vrm": {"hip": "Hips", "abdomen": "Spine", "chest": "UpperChest", "neck": "Neck",
            "head": "Head", "Collar": "Shoulder", "Shldr": "UpperArm", "ForeArm": "LowerArm",
            "Hand": "Hand", "Buttock": "HipOffset", "Thigh": "UpperLeg", "Shin": "LowerLeg",
            "Foot": "Foot", "Eye": "Eye"},
    "rigify": {"hip": "spine", "abdomen": "spine.001", "chest": "spine.003",
               "neck": "spine.004", "head": "spine.006", "Collar": "shoulder",
               "Shldr": "upper_arm", "ForeArm": "forearm", "Hand": "hand", "Buttock": "pelvis",
               "Thigh": "thigh", "Shin": "shin", "Foot": "foot", "Eye": "eye"},
    "daz": {"hip": "hip", "abdomen": "abdomenLower", "chest": "chestUpper", "neck": "neckLower",
            "head": "head", "Collar": "Collar", "Shldr": "ShldrBend", "ForeArm": "ForearmBend",
            "Hand": "Hand", "Buttock": "Buttock", "Thigh": "ThighBend", "Shin": "Shin",
            "Foot": "Foot", "Eye": "Eye"},
    "cc": {"hip": "Hip", "abdomen": "Waist", "chest": "Spine02", "neck": "NeckTwist01",
           "head": "Head", "Collar": "Clavicle", "Shldr": "Upperarm", "ForeArm": "Forearm",
           "Hand": "Hand", "Buttock": "Buttock", "Thigh": "Thigh", "Shin": "Calf",
           "Foot": "Foot", "Eye": "Eye"},
    "makehuman": {"hip": "root", "abdomen": "spine05", "chest": "spine01", "neck": "neck01",
                  "head": "head", "Collar": "clavicle", "Shldr": "upperarm01",
                  "ForeArm": "lowerarm01", "Hand": "wrist", "Buttock": "pelvis",
                  "Thigh": "upperleg01", "Shin": "lowerleg01", "Foot": "foot", "Eye": "eye"},
}

# naming convention -> (parts, how a sided name is made)
CONVENTIONS = {
    "mixamo": ("mixamo", lambda s, p: f"mixamorig:{'Left' if s == 'l' else 'Right'}{p}"),
    "left_right": ("mixamo", lambda s, p: f"{'Left' if s == 'l' else 'Right'}{p}"),
    "blender_dot": ("blender", lambda s, p: f"{p}.{s.upper()}"),
    "blender_underscore": ("blender", lambda s, p: f"{p}_{s}"),
    "l_prefix": ("blender", lambda s, p: f"{s}_{p}"),
    "unreal": ("unreal", lambda s, p: f"{p}_{s}"),
    "cmu_asf": ("cmu_asf", lambda s, p: (f"{s.upper()}{p}" if p == "HipJoint"
                                         else f"{'Left' if s == 'l' else 'Right'}{p}")),
    "biped": ("biped", lambda s, p: f"Bip01 {s.upper()} {p}"),  # 3ds Max
    "vrm": ("vrm", lambda s, p: f"J_Bip_{s.upper()}_{p}"),  # VRoid / VRM
    "rigify": ("rigify", lambda s, p: f"DEF-{p}.{s.upper()}"),  # Rigify's deform bones
    "daz": ("daz", lambda s, p: f"{s}{p}"),  # Daz Genesis 8
    "cc": ("cc", lambda s, p: f"CC_Base_{s.upper()}_{p}"),  # Character Creator
    "makehuman": ("makehuman", lambda s, p: f"{p}.{s.upper()}"),
}
CENTRE_PREFIX = {"mixamo": "mixamorig:", "biped": "Bip01 ", "vrm": "J_Bip_C_",
                 "rigify": "DEF-", "cc": "CC_Base_"}
# Each convention's second halves of split limb bones (CMU part -> name), for with_halves.
HALVES = {"rigify": {p: f"{n}.{{S}}.001" for p, n in (
              ("Shldr", "DEF-upper_arm"), ("ForeArm", "DEF-forearm"), ("Thigh", "DEF-thigh"),
              ("Shin", "DEF-shin"))},
          "daz": {"Shldr": "{s}ShldrTwist", "ForeArm": "{s}ForearmTwist",
                  "Thigh": "{s}ThighTwist"},
          "makehuman": {"Shldr": "upperarm02.{S}", "ForeArm": "lowerarm02.{S}",
                        "Thigh": "upperleg02.{S}", "Shin": "lowerleg02.{S}"}}


def halves_of(convention: str) -> dict[str, str]:
    """CMU joint (``"lShldr"``) -> the name of its second half in ``convention``."""
    return {f"{s}{part}": name.format(s=s, S=s.upper())
            for part, name in HALVES[convention].items() for s in "lr"}

LIMBS = {"upper arm": ("Shldr", "ForeArm"), "forearm": ("ForeArm", "Hand"),
         "thigh": ("Thigh", "Shin"), "shin": ("Shin", "Foot")}
TRUNK = {"spine": ("abdomen", "neck"), "neck": ("neck", "head")}


def limb_pairs() -> dict[str, tuple[str, str]]:
    """Limb -> (from, to) CMU joint names: both arms and legs, the spine and the neck."""
    out = {f"{side} {limb}": (f"{side[0]}{a}", f"{side[0]}{b}")
           for limb, (a, b) in LIMBS.items() for side in ("left", "right")}
    return {**out, **TRUNK}


def rest_rig(motion: bvh.Motion) -> tuple[skeleton.Skeleton, np.ndarray, np.ndarray]:
    """The CMU skeleton at its zero pose, standing on the dance's floor: ``(skel, root (3,),
    rest (J, 4))``."""
    skel = skeleton.Skeleton.from_motion(motion)
    root, quats = skeleton.motion_to_pose(motion)
    rest = np.tile(np.array([1.0, 0, 0, 0], np.float32), (skel.num_joints, 1))
    pts = skeleton.points(skel, root, quats)
    feet = [j for j, n in enumerate(skel.names) if n in ("lFoot", "rFoot")]
    sites = [skel.num_joints + i for i, (j, _) in enumerate(skel.end_sites) if j in feet]
    floor_y = float(np.percentile(pts[:, feet + sites, 1].min(axis=1), 5))
    stand = skeleton.points(skel, np.zeros((1, 3)), rest[None])[0]
    low = float(stand[feet + sites, 1].min())
    start = np.array([root[0, 0], floor_y - low, root[0, 2]], np.float32)
    return skel, start, rest


def as_motion(skel: skeleton.Skeleton, root, rest) -> bvh.Motion:
    return skeleton.pose_to_motion(skel, np.asarray(root, np.float32)[None],
                                   np.asarray(rest, np.float32)[None], 1 / 30)


def renamed(skel: skeleton.Skeleton, convention: str) -> tuple[skeleton.Skeleton, dict]:
    """``skel`` with every joint named in ``convention``; and CMU name -> new name."""
    parts_key, sided = CONVENTIONS[convention]
    parts = PARTS[parts_key]
    prefix = CENTRE_PREFIX.get(convention, "")
    names = {}
    for n in skel.names:
        m = _SIDED.match(n)
        if m:
            side, part = m.group(1)[0], m.group(2)
            names[n] = sided(side, parts.get(part, part))
        else:
            names[n] = prefix + parts.get(n, n)
    new = skeleton.Skeleton(names=tuple(names[n] for n in skel.names), parents=skel.parents,
                            offsets=skel.offsets, channels=skel.channels,
                            end_sites=skel.end_sites)
    return new, names


def nameless(skel: skeleton.Skeleton) -> tuple[skeleton.Skeleton, dict]:
    """Joints named ``joint00``, ``joint01``, ...: only the hierarchy's shape is left."""
    names = {n: f"joint{j:02d}" for j, n in enumerate(skel.names)}
    return skeleton.Skeleton(names=tuple(names[n] for n in skel.names), parents=skel.parents,
                             offsets=skel.offsets, channels=skel.channels,
                             end_sites=skel.end_sites), names


SMPL = {"hip": "pelvis", "abdomen": "spine1", "chest": "spine3", "neck": "neck",
        "head": "head", "Collar": "collar", "Shldr": "shoulder", "ForeArm": "elbow",
        "Hand": "wrist", "Mid1": "hand", "Thigh": "hip", "Shin": "knee", "Foot": "ankle",
        "Toe": "foot"}


def smpl(skel: skeleton.Skeleton) -> tuple[skeleton.Skeleton, dict]:
    """SMPL's names on a cut-down CMU skeleton: no eyes, no buttock bones (folded into the
    thighs' offsets), one finger joint per hand (``left_hand``) and a toe joint
    (``left_foot``) made from the foot's End Site. (Zero rest rotations: offsets add.)"""
    keep, offsets, parents, channels, sites = [], [], [], [], []
    index, names = {}, {}
    for j, n in enumerate(skel.names):
        m = _SIDED.match(n)
        part = m.group(2) if m else n
        if part not in SMPL or (m and m.group(1) in ("left", "right")):
            continue
        side = "" if not m else ("left_" if m.group(1)[0] == "l" else "right_")
        off = np.asarray(skel.offsets[j], np.float64)
        p = skel.parents[j]
        while p >= 0 and p not in index:  # a dropped parent: its offset folds into ours
            off = off + np.asarray(skel.offsets[p], np.float64)
            p = skel.parents[p]
        index[j] = len(keep)
        names[n] = side + SMPL[part]
        keep.append(names[n])
        offsets.append(tuple(off))
        parents.append(index[p] if p >= 0 else -1)
        channels.append(skel.channels[j])
        if part == "Mid1":
            sites.append((index[j], (3.0 * (1 if side == "left_" else -1), 0.0, 0.0)))
        if part == "Foot":
            toe = next(o for f, o in skel.end_sites if f == j)
            index[("toe", j)] = len(keep)
            keep.append(side + "foot")
            offsets.append(tuple(toe))
            parents.append(index[j])
            channels.append(("Zrotation", "Xrotation", "Yrotation"))
            sites.append((index[("toe", j)], (0.0, 0.0, 3.0)))
    if "head" in keep:
        sites.append((keep.index("head"), (0.0, 8.0, 0.0)))
    new = skeleton.Skeleton(names=tuple(keep), parents=tuple(parents), offsets=tuple(offsets),
                            channels=tuple(channels), end_sites=tuple(sorted(sites)))
    return new, names


def _subtree(skel: skeleton.Skeleton, j: int) -> list[int]:
    out = [j]
    for c, p in enumerate(skel.parents):
        if p in out:
            out.append(c)
    return out


def a_pose_by_rotation(skel: skeleton.Skeleton, rest: np.ndarray, names: dict,
                       degrees: float = 45.0) -> np.ndarray:
    """Rest rotations with each upper arm turned ``degrees`` down (the first frame's
    rotations carry the A-pose)."""
    out = np.array(rest, np.float32)
    for side, sign in (("l", -1.0), ("r", 1.0)):
        j = skel.names.index(names[f"{side}Shldr"])
        turn = quat.from_axis_angle(np.array([0.0, 0, 1.0]), sign * math.radians(degrees))
        out[j] = np.asarray(quat.mul(turn, out[j]))
    return out


def a_pose_by_offsets(skel: skeleton.Skeleton, names: dict,
                      degrees: float = 45.0) -> skeleton.Skeleton:
    """The arms' offsets (and End Sites) below each upper arm turned ``degrees`` down: the
    zero pose itself is an A-pose."""
    offsets = [np.asarray(o, np.float64) for o in skel.offsets]
    sites = dict()
    for side, sign in (("l", -1.0), ("r", 1.0)):
        top = skel.names.index(names[f"{side}Shldr"])
        turn = quat.from_axis_angle(np.array([0.0, 0, 1.0]), sign * math.radians(degrees))
        for j in _subtree(skel, top)[1:]:
            offsets[j] = np.asarray(quat.rotate(turn, offsets[j]))
        for j in _subtree(skel, top):
            for k, (s, o) in enumerate(skel.end_sites):
                if s == j:
                    sites[k] = tuple(np.asarray(quat.rotate(turn, np.asarray(o))).tolist())
    end_sites = tuple((s, sites.get(k, o)) for k, (s, o) in enumerate(skel.end_sites))
    return skeleton.Skeleton(names=skel.names, parents=skel.parents,
                             offsets=tuple(tuple(o) for o in offsets), channels=skel.channels,
                             end_sites=end_sites)


def other_axes(skel: skeleton.Skeleton, rest: np.ndarray,
               seed: int = 0) -> tuple[skeleton.Skeleton, np.ndarray]:
    """The same rest shape with every joint's local axes turned at random: rest rotations
    ``Q_j`` and offsets re-expressed in the turned parents' frames."""
    rng = np.random.default_rng(seed)
    q = np.asarray(quat.normalize(rng.normal(size=(skel.num_joints, 4))), np.float64)
    q = np.asarray(quat.mul(np.asarray(rest, np.float64), q))
    world_old = np.zeros((skel.num_joints, 4))
    world_new = np.zeros((skel.num_joints, 4))
    offsets, sites = [], []
    for j, p in enumerate(skel.parents):
        world_old[j] = rest[j] if p < 0 else np.asarray(quat.mul(world_old[p], rest[j]))
        world_new[j] = q[j] if p < 0 else np.asarray(quat.mul(world_new[p], q[j]))
        o = np.asarray(skel.offsets[j], np.float64)
        if p >= 0:  # the same world offset, seen from the new parent frame
            o = np.asarray(quat.rotate(quat.conj(world_new[p]), quat.rotate(world_old[p], o)))
        offsets.append(tuple(o))
    for j, o in skel.end_sites:
        v = quat.rotate(quat.conj(world_new[j]), quat.rotate(world_old[j], np.asarray(o)))
        sites.append((j, tuple(np.asarray(v).tolist())))
    new = skeleton.Skeleton(names=skel.names, parents=skel.parents, offsets=tuple(offsets),
                            channels=skel.channels, end_sites=tuple(sites))
    return new, q.astype(np.float32)


def scaled(skel: skeleton.Skeleton, names: dict, legs: float, arms: float,
           units: float = 1.0) -> skeleton.Skeleton:
    """Leg bones times ``legs``, arm bones times ``arms``, everything times ``units``."""
    factor = np.full(skel.num_joints, units)
    for side in "lr":
        for part, f in (("Thigh", legs), ("Collar", arms)):
            for j in _subtree(skel, skel.names.index(names[f"{side}{part}"]))[1:]:
                factor[j] = units * f
    offsets = tuple(tuple(np.asarray(o) * factor[j]) for j, o in enumerate(skel.offsets))
    sites = tuple((j, tuple(np.asarray(o) * factor[j])) for j, o in skel.end_sites)
    return skeleton.Skeleton(names=skel.names, parents=skel.parents, offsets=offsets,
                             channels=skel.channels, end_sites=sites)


def turned(rest: np.ndarray, degrees: float) -> np.ndarray:
    """The root's rest rotation turned ``degrees`` about +Y: the rig faces elsewhere."""
    out = np.array(rest, np.float32)
    yaw = quat.from_axis_angle(np.array([0.0, 1.0, 0.0]), math.radians(degrees))
    out[0] = np.asarray(quat.mul(yaw, out[0]))
    return out


def without_legs(skel: skeleton.Skeleton, names: dict) -> skeleton.Skeleton:
    """``skel`` with both legs cut off at the buttocks."""
    drop = set()
    for side in "lr":
        drop |= set(_subtree(skel, skel.names.index(names[f"{side}Buttock"])))
    keep = [j for j in range(skel.num_joints) if j not in drop]
    index = {j: k for k, j in enumerate(keep)}
    return skeleton.Skeleton(
        names=tuple(skel.names[j] for j in keep),
        parents=tuple(index.get(skel.parents[j], -1) for j in keep),
        offsets=tuple(skel.offsets[j] for j in keep),
        channels=tuple(skel.channels[j] for j in keep),
        end_sites=tuple((index[j], o) for j, o in skel.end_sites if j in index))


def pruned(skel: skeleton.Skeleton, keep: dict[str, str], *,
           rotation: tuple[str, ...] | None = None,
           extra: dict[str, tuple[str, tuple[float, float, float]]] | None = None
           ) -> tuple[skeleton.Skeleton, dict]:
    """Only the CMU joints in ``keep`` (CMU name -> rig name), in the CMU order: a dropped
    joint's offset folds into its kept children's; a kept joint left without children
    ends in an End Site where its dropped children start (its own End Site where it had
    one, else ``(0, 8, 0)`` above it). ``rotation``: every joint's rotation channels (the
    root keeps its positions first). ``extra``: new leaf joints, rig name -> (parent's
    rig name, offset), each ending in an End Site 3 units along its offset. Returns the
    skeleton and CMU name -> rig name (None where the rig has no such joint)."""
    kids = {j: [c for c, p in enumerate(skel.parents) if p == j] for j in range(skel.num_joints)}
    sites_of = {j: o for j, o in skel.end_sites}
    index, names, offsets, parents, channels, sites = {}, [], [], [], [], []
    for j, n in enumerate(skel.names):
        if n not in keep:
            continue
        off = np.asarray(skel.offsets[j], np.float64)
        p = skel.parents[j]
        while p >= 0 and skel.names[p] not in keep:
            off = off + np.asarray(skel.offsets[p], np.float64)
            p = skel.parents[p]
        index[j] = len(names)
        names.append(keep[n])
        offsets.append(tuple(off))
        parents.append(index[p] if p >= 0 else -1)
        ch = skel.channels[j]
        if rotation is not None:
            ch = tuple(c for c in ch if c.endswith("position")) + tuple(rotation)
        channels.append(ch)
    for j, k in index.items():
        below = [c for c in _subtree(skel, j)[1:] if c in index]
        if below:
            continue
        if j in sites_of:
            sites.append((k, tuple(sites_of[j])))
        elif kids[j]:  # where its dropped children started (a forearm's: the wrist)
            sites.append((k, tuple(np.mean([skel.offsets[c] for c in kids[j]], 0).tolist())))
        else:
            sites.append((k, (0.0, 8.0, 0.0)))
    for name, (parent, off) in (extra or {}).items():
        k = len(names)
        names.append(name)
        offsets.append(tuple(float(x) for x in off))
        parents.append(names.index(parent))
        channels.append(tuple(rotation or ("Zrotation", "Xrotation", "Yrotation")))
        sites.append((k, tuple(3.0 * float(x) / max(np.linalg.norm(off), 1e-9) for x in off)))
    return _depth_first(names, parents, offsets, channels, sites), {
        n: keep.get(n) for n in skel.names}


def _depth_first(names, parents, offsets, channels, sites) -> skeleton.Skeleton:
    """A skeleton from joint lists in any parents-first order, put in depth-first order
    (each joint's subtree together), as a BVH file has it."""
    order, stack = [], [i for i, p in enumerate(parents) if p < 0][::-1]
    while stack:
        i = stack.pop()
        order.append(i)
        stack += [c for c, p in enumerate(parents) if p == i][::-1]
    new = {old: k for k, old in enumerate(order)}
    return skeleton.Skeleton(
        names=tuple(names[i] for i in order),
        parents=tuple(new[parents[i]] if parents[i] >= 0 else -1 for i in order),
        offsets=tuple(offsets[i] for i in order),
        channels=tuple(channels[i] for i in order),
        end_sites=tuple(sorted((new[j], o) for j, o in sites)))




# The issue's rig: Blender's names, no hands and no toes, XYZ channels.
NO_HANDS_BLENDER = {"hip": "pelvis", "abdomen": "spine", "chest": "spine.001", "neck": "neck",
                    "head": "face", **{f"{s}{cmu}": f"{blender}.{s.upper()}" for s in "lr"
                                       for cmu, blender in (
                                           ("Collar", "shoulder"), ("Shldr", "upper_arm"),
                                           ("ForeArm", "forearm"), ("Thigh", "thigh"),
                                           ("Shin", "shin"), ("Foot", "foot"))}}
NO_HANDS_MIXAMO = {"hip": "mixamorig:Hips", "abdomen": "mixamorig:Spine",
                   "chest": "mixamorig:Spine1", "neck": "mixamorig:Neck",
                   "head": "mixamorig:Head",
                   **{f"{s}{cmu}": f"mixamorig:{'Left' if s == 'l' else 'Right'}{mixamo}"
                      for s in "lr" for cmu, mixamo in (
                          ("Collar", "Shoulder"), ("Shldr", "Arm"), ("ForeArm", "ForeArm"),
                          ("Thigh", "UpLeg"), ("Shin", "Leg"), ("Foot", "Foot"))}}
XYZ = ("Xrotation", "Yrotation", "Zrotation")

# Each limb bone's chain child (CMU names, without the side): where a split's half goes.
_NEXT = {"Shldr": "ForeArm", "ForeArm": "Hand", "Thigh": "Shin", "Shin": "Foot"}


def with_halves(skel: skeleton.Skeleton, names: dict,
                halves: dict[str, str]) -> skeleton.Skeleton:
    """Limb bones split in two halves: ``halves`` CMU joint (``"lShldr"``) -> the rig's
    name for a new joint halfway down its bone (``"DEF-upper_arm.L.001"``), the bone's
    next joint below it (rest rotations stay the identity: offsets add)."""
    offsets = [tuple(o) for o in skel.offsets]
    out_names, parents, channels = list(skel.names), list(skel.parents), list(skel.channels)
    sites = list(skel.end_sites)
    for cmu, half in halves.items():
        m = _SIDED.match(cmu)
        top = out_names.index(names[cmu])
        below = out_names.index(names[f"{m.group(1)}{_NEXT[m.group(2)]}"])
        off = np.asarray(offsets[below], np.float64) / 2
        # The half goes just before the joint below (its subtree stays contiguous).
        at = below
        out_names.insert(at, half)
        offsets.insert(at, tuple(off))
        channels.insert(at, channels[top])
        parents = [p + (p >= at) for p in parents]
        parents.insert(at, top)
        offsets[at + 1] = tuple(off)
        parents[at + 1] = at
        sites = [(j + (j >= at), o) for j, o in sites]
    return skeleton.Skeleton(names=tuple(out_names), parents=tuple(parents),
                             offsets=tuple(offsets), channels=tuple(channels),
                             end_sites=tuple(sites))


def clavicles_on_neck(skel: skeleton.Skeleton, names: dict) -> skeleton.Skeleton:
    """The clavicles hung from the neck, as 3ds Max's Biped hangs them (their offsets
    re-expressed from the neck; the zero pose keeps its shape)."""
    neck = skel.names.index(names["neck"])
    parents, offsets = list(skel.parents), [tuple(o) for o in skel.offsets]
    for side in "lr":
        j = skel.names.index(names[f"{side}Collar"])
        offsets[j] = tuple(np.asarray(offsets[j]) - np.asarray(skel.offsets[neck]))
        parents[j] = neck
    return _depth_first(skel.names, parents, offsets, skel.channels, skel.end_sites)
