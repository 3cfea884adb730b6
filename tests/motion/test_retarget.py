"""Retargeting (dancejax.motion.retarget): a corpus dance onto rigs made from the CMU skeleton
(tests/rigs.py) in every naming convention, rest pose, local-axis layout and proportion
the module claims; a glb rig with a mesh; the command's map and its errors."""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import rigs
from shared import BLENDER_GLTF_PREAMBLE

from dancejax.motion import bvh, ground, quat, body_parts, retarget, skeleton
from dancejax.formats import files
from dancejax.formats import files
from dancejax.formats import gltf

REPO = Path(__file__).resolve().parents[2]
CLIP = REPO / "data" / "salsa" / "motion" / "cmu60_01.bvh.gz"
FIXTURE = Path(__file__).parents[1] / "data" / "cmu_style.bvh.gz"


@pytest.fixture(scope="module")
def dance() -> bvh.Motion:
    """Six seconds of a salsa clip at 30 fps (the corpus's CMU skeleton, 43 joints)."""
    m = bvh.read(CLIP if CLIP.exists() else FIXTURE)
    start = min(1600, max(m.num_frames - 720, 0))
    return dataclasses.replace(m, values=m.values[start:start + 720:4],
                               frame_time=m.frame_time * 4)


@pytest.fixture(scope="module")
def rest(dance):
    return rigs.rest_rig(dance)  # (skel, root standing on the dance's floor, rest)


def _positions(motion: bvh.Motion) -> np.ndarray:
    """Every joint's world position, then every End Site's, ``(T, J + S, 3)``."""
    root, q = skeleton.motion_to_pose(motion)
    return skeleton.points(skeleton.Skeleton.from_motion(motion), root, q)


def _point(motion: bvh.Motion, name: str | None, above: str) -> int:
    """The point index of joint ``name``; where the rig has none (None), the End Site of
    joint ``above`` (a forearm ending in its wrist)."""
    if name is not None:
        return motion.names.index(name)
    j = motion.names.index(above)
    return len(motion.names) + next(i for i, (s, _) in enumerate(motion.end_sites) if s == j)


def limb_errors(dance: bvh.Motion, out: bvh.Motion, names: dict, yaw: float = 0.0,
                worst: bool = False) -> dict:
    """Per limb the mean angle (degrees; the worst frame's with ``worst``) between the
    rig's bone and the dance's, after FK (the rig turned back by ``yaw``); a limb the rig
    ends early (no hand joint) ends at its End Site."""
    src, got = _positions(dance), _positions(out)
    back = quat.from_axis_angle(np.array([0.0, 1.0, 0.0]), -math.radians(yaw))
    errors = {}
    for limb, (a, b) in rigs.limb_pairs().items():
        ia, ib = _point(out, names[a], ""), _point(out, names[b], names[a])
        d = np.asarray(quat.rotate(back, got[:, ib] - got[:, ia]), np.float64)
        s = (src[:, dance.names.index(b)] - src[:, dance.names.index(a)]).astype(np.float64)
        cos = np.sum(d * s, -1) / np.linalg.norm(d, axis=-1) / np.linalg.norm(s, axis=-1)
        angle = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
        errors[limb] = float(angle.max() if worst else angle.mean())
    return errors


def test_onto_its_own_skeleton_is_the_dance_itself(dance, rest):
    skel, start, zero = rest
    rig = body_parts.rig_of_motion(rigs.as_motion(skel, start, zero), "cmu.bvh")
    out = retarget.retarget(dance, rig).motion
    root0, q0 = skeleton.motion_to_pose(dance)
    root1, q1 = skeleton.motion_to_pose(out)
    assert out.names == dance.names and out.channels == dance.channels
    np.testing.assert_array_equal(out.offsets, dance.offsets)
    angle = np.degrees(np.asarray(quat.geodesic_angle(q0, q1)))
    assert angle.max() < 0.01, angle.max()
    # The rig stands on the dance's floor where the dance starts: the root path is the
    # dance's (to the floor estimate's percentile: a fraction of a unit).
    assert np.abs(root1 - root0).max() < 1.5


# (Rigify's, Daz's and MakeHuman's names are tried with their split halves, below.)
@pytest.mark.parametrize("convention", sorted(set(rigs.CONVENTIONS) - set(rigs.HALVES))
                         + ["smpl", "nameless"])
def test_every_naming_convention_maps_every_limb(dance, rest, convention):
    skel, start, zero = rest
    if convention == "smpl":
        rig_skel, names = rigs.smpl(skel)
        zero = np.tile(np.array([1.0, 0, 0, 0], np.float32), (rig_skel.num_joints, 1))
    elif convention == "nameless":
        rig_skel, names = rigs.nameless(skel)
    else:
        rig_skel, names = rigs.renamed(skel, convention)
    rig = body_parts.rig_of_motion(rigs.as_motion(rig_skel, start, zero), f"{convention}.bvh")
    done = retarget.retarget(dance, rig)
    assert done.motion.names == rig_skel.names
    assert done.motion.channels == rig_skel.channels
    errors = limb_errors(dance, done.motion, names)
    assert max(errors.values()) <= 3.0, errors
    inverse = {v: k for k, v in names.items()}
    mapped = {inverse[rig_skel.names[t]]: dance.names[s] for t, s in done.plan.mapping.items()}
    for cmu in ("lHand", "rFoot", "lShldr", "rThigh", "head", "hip"):
        assert mapped.get(cmu) == cmu, (cmu, mapped.get(cmu))


def _hard_rigs(rest):
    """(what, skeleton, rest rotations, root, names, yaw) of the rigs that differ from CMU
    in more than names."""
    skel, start, zero = rest
    sk, names = rigs.renamed(skel, "unreal")
    axes_skel, axes_rest = rigs.other_axes(sk, zero, seed=3)
    return [
        ("A-pose by the first frame", sk, rigs.a_pose_by_rotation(sk, zero, names), start,
         names, 0.0),
        ("A-pose by the offsets", rigs.a_pose_by_offsets(sk, names), zero, start, names, 0.0),
        ("bones along other local axes", axes_skel, axes_rest, start, names, 0.0),
        ("long legs, short arms, metres", rigs.scaled(sk, names, 1.25, 0.8, 0.01), zero,
         start * 0.01, names, 0.0),
        ("facing +X", sk, rigs.turned(zero, 90.0), start, names, 90.0),
    ]


@pytest.mark.parametrize("which", range(5))
def test_rest_poses_axes_and_proportions(dance, rest, which):
    what, sk, rest_q, root, names, yaw = _hard_rigs(rest)[which]
    rig = body_parts.rig_of_motion(rigs.as_motion(sk, root, rest_q), "rig.bvh")
    done = retarget.retarget(dance, rig)
    errors = limb_errors(dance, done.motion, names, yaw)
    assert max(errors.values()) <= 3.0, (what, errors)


def test_a_combined_rig_a_pose_other_axes_scaled(dance, rest):
    skel, start, zero = rest
    sk, names = rigs.renamed(skel, "blender_dot")
    sk = rigs.scaled(rigs.a_pose_by_offsets(sk, names, 30.0), names, 0.9, 1.15)
    sk, q = rigs.other_axes(sk, zero, seed=7)
    rig = body_parts.rig_of_motion(rigs.as_motion(sk, start, q), "rig.bvh")
    errors = limb_errors(dance, retarget.retarget(dance, rig).motion, names)
    assert max(errors.values()) <= 3.0, errors


def _mapped(done: retarget.Retargeted) -> dict[str, str]:
    """Rig joint name -> the dance joint name that drives it (``"(rest)"`` for none)."""
    rig, dance = done.motion.names, done.plan.dance.skeleton.names
    return {n: dance[done.plan.mapping[t]] if t in done.plan.mapping else "(rest)"
            for t, n in enumerate(rig)}


def _identity(skel: skeleton.Skeleton) -> np.ndarray:
    return np.tile(np.array([1.0, 0, 0, 0], np.float32), (skel.num_joints, 1))


def _no_hands_rig(rest, keep: dict, path: str, hard: bool = False
                  ) -> tuple[body_parts.Rig, skeleton.Skeleton, dict]:
    """The issue's rig: no hand and no toe joints (each forearm ends in an End Site at the
    wrist), XYZ rotation channels on every joint, 24 fps; ``keep``'s names; ``hard``: in
    a 30-degree A-pose, legs x0.9, arms x1.15, every joint's local axes turned."""
    skel, start, _ = rest
    sk, names = rigs.pruned(skel, keep, rotation=rigs.XYZ)
    q = _identity(sk)
    if hard:
        sk = rigs.scaled(rigs.a_pose_by_offsets(sk, names, 30.0), names, 0.9, 1.15)
        sk, q = rigs.other_axes(sk, q, seed=7)
    motion = dataclasses.replace(rigs.as_motion(sk, start, q), frame_time=1 / 24)
    return body_parts.rig_of_motion(motion, path), sk, names


@pytest.mark.parametrize("keep, hard", [(rigs.NO_HANDS_BLENDER, False),
                                        (rigs.NO_HANDS_MIXAMO, False),
                                        (rigs.NO_HANDS_BLENDER, True)],
                         ids=["blender", "mixamo", "blender-a-pose-axes-scaled"])
def test_a_rig_without_hands_and_toes_by_its_names(dance, rest, keep, hard):
    """pelvis, spine, spine.001, neck -> face, shoulder.L -> upper_arm.L -> forearm.L ->
    End Site, thigh.L -> shin.L -> foot.L: every bone takes the dance's bone its name
    says (not the next one down its chain), and the limbs point where the dance's do."""
    rig, sk, names = _no_hands_rig(rest, keep, "nohands.bvh", hard)
    done = retarget.retarget(dance, rig)
    mapped = _mapped(done)
    for cmu in ("hip", "abdomen", "chest", "neck", "head", "lCollar", "lShldr", "lForeArm",
                "rCollar", "rShldr", "rForeArm", "lThigh", "lShin", "lFoot", "rFoot"):
        assert mapped[names[cmu]] == cmu, (names[cmu], mapped[names[cmu]])
    errors = limb_errors(dance, done.motion, names)
    worst = limb_errors(dance, done.motion, names, worst=True)
    assert max(errors.values()) <= 3.0 and max(worst.values()) <= 3.0, (errors, worst)
    warned = [w for w in done.plan.warnings if "arm has 3 bones" in w]
    assert len(warned) == 2 and all("Hand drives nothing" in w for w in warned), warned
    assert done.plan.shown.count("\nwarning: ") == len(done.plan.warnings)


def test_show_map_warns_before_the_dance_is_written(dance, rest, tmp_path):
    rig, sk, _ = _no_hands_rig(rest, rigs.NO_HANDS_BLENDER, "nohands.bvh")
    bvh.write(skeleton.pose_to_motion(sk, rig.root[None], rig.rest[None], 1 / 24),
              tmp_path / "rig.bvh")
    out, shown = tmp_path / "out.bvh", []
    files.retarget_file(_dance_file(dance, tmp_path), tmp_path / "rig.bvh", out,
                           show=lambda text: shown.append((text, out.exists())))
    (text, written), = shown
    assert not written  # shown before the dance is made
    lines = text.splitlines()
    assert lines[0] == "names read as: rig Blender / Rigify, dance CMU"
    assert any(x.startswith("upper_arm.L") and "<- lShldr  (upper_arm.l)" in x for x in lines)
    assert any(x.startswith("face") and "<- head  (head)" in x for x in lines)
    warnings = [x for x in lines if x.startswith("warning: ")]
    assert len(warnings) == 3 and lines[-3:] == warnings, warnings
    assert "warning: the rig has no bone named head: face, above neck, takes the head's " \
           "turn" in warnings
    assert "warning: the rig's left arm has 3 bones (shoulder.L upper_arm.L forearm.L), the " \
           "dance's 4 (lCollar lShldr lForeArm lHand): lHand drives nothing" in warnings
    assert bvh.read(out).channels == sk.channels


def test_a_head_with_face_bones_is_the_head(dance, rest):
    """The head's children (face, jaw, ears, eyes) are not the head, and do not turn it:
    the head keeps its own rest pose on the neck (its eyes look where the dance's do)."""
    skel, start, _ = rest
    sk, names = rigs.renamed(skel, "blender_dot")
    keep = {n: names[n] for n in skel.names}
    sk, names = rigs.pruned(skel, keep, extra={
        "face": ("head", (0.0, 2.0, 9.0)), "jaw": ("head", (0.0, -3.0, 6.0)),
        "ear.L": ("head", (7.0, 4.0, 0.0)), "ear.R": ("head", (-7.0, 4.0, 0.0))})
    rig = body_parts.rig_of_motion(rigs.as_motion(sk, start, _identity(sk)), "face.bvh")
    done = retarget.retarget(dance, rig)
    mapped = _mapped(done)
    assert mapped["head"] == "head" and mapped["neck"] == "neck"
    assert mapped["face"] == mapped["jaw"] == mapped["ear.L"] == "(rest)"
    errors = limb_errors(dance, done.motion, names)
    assert max(errors.values()) <= 3.0, errors
    src, got = _positions(dance), _positions(done.motion)
    for side in ("left", "right"):
        eye = f"{side}Eye"
        s = src[:, dance.names.index(eye)] - src[:, dance.names.index("head")]
        d = got[:, sk.names.index(names[eye])] - got[:, sk.names.index("head")]
        cos = np.sum(d * s, -1) / np.linalg.norm(d, axis=-1) / np.linalg.norm(s, axis=-1)
        assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() <= 3.0, side
    assert not done.plan.warnings, done.plan.warnings


@pytest.mark.parametrize("convention, hard", [(c, False) for c in sorted(rigs.HALVES)]
                         + [("rigify", True)])
def test_limb_bones_split_in_halves(dance, rest, convention, hard):
    """Rigify's DEF-upper_arm.L / DEF-upper_arm.L.001 (Daz's lShldrBend / lShldrTwist,
    MakeHuman's upperarm01.L / upperarm02.L): the top half takes the segment's turn, the
    other follows it at rest; the legs' IK holds the feet through the halves (``hard``:
    in a 40-degree A-pose, every joint's local axes turned, so that the halves' own rest
    rotations are not the identity)."""
    skel, start, _ = rest
    sk, names = rigs.renamed(skel, convention)
    halves = rigs.halves_of(convention)
    sk, q = rigs.with_halves(sk, names, halves), None
    if hard:
        sk, q = rigs.other_axes(rigs.a_pose_by_offsets(sk, names, 40.0), _identity(sk), seed=5)
    rig = body_parts.rig_of_motion(rigs.as_motion(sk, start, _identity(sk) if q is None else q),
                                 f"{convention}.bvh")
    done = retarget.retarget(dance, rig)
    mapped = _mapped(done)
    for cmu, half in halves.items():
        assert mapped[names[cmu]] == cmu and mapped[half] == "(rest)", (cmu, half)
    for cmu in ("hip", "abdomen", "neck", "head", "lCollar", "rHand", "lFoot"):
        assert mapped[names[cmu]] == cmu, (cmu, mapped[names[cmu]])
    assert any(x.startswith(halves["lShldr"]) and "(upper_arm.l, its half)" in x
               for x in done.plan.shown.splitlines()), done.plan.shown
    errors = limb_errors(dance, done.motion, names)
    worst = limb_errors(dance, done.motion, names, worst=True)
    assert max(errors.values()) <= 3.0 and max(worst.values()) <= 3.0, (errors, worst)
    assert not done.plan.warnings, done.plan.warnings
    assert 0.2 < done.contacts.mean() < 0.9  # the dance plants its feet: the IK ran


def test_clavicles_on_the_neck_as_biped_hangs_them(dance, rest):
    """3ds Max's Biped hangs its clavicles from Bip01 Neck: the arms meet at the neck, and
    still the neck is the neck (by its name), the spine below it the spine."""
    skel, start, zero = rest
    sk, names = rigs.renamed(skel, "biped")
    sk = rigs.clavicles_on_neck(sk, names)
    rig = body_parts.rig_of_motion(rigs.as_motion(sk, start, zero), "biped.bvh")
    done = retarget.retarget(dance, rig)
    mapped = _mapped(done)
    for cmu in ("neck", "head", "chest", "abdomen", "lCollar", "rShldr"):
        assert mapped[names[cmu]] == cmu, (cmu, mapped[names[cmu]])
    errors = limb_errors(dance, done.motion, names)
    assert max(errors.values()) <= 3.0, errors


def test_names_outrank_the_shape_which_warns_where_they_disagree(dance, rest):
    """A rig whose arms are named one bone down their chains (its clavicle named
    upper_arm.L, its upper arm forearm.L, its forearm hand.L): the names are used, as
    named, and the map warns that the bones' lengths say otherwise."""
    keep = dict(rigs.NO_HANDS_BLENDER)
    for s in "LR":
        keep[f"{s.lower()}Collar"], keep[f"{s.lower()}Shldr"] = f"upper_arm.{s}", f"forearm.{s}"
        keep[f"{s.lower()}ForeArm"] = f"hand.{s}"
    rig, sk, names = _no_hands_rig(rest, keep, "shifted.bvh")
    how = retarget.plan(skeleton.Skeleton.from_motion(dance), rig)
    mapped = {sk.names[t]: how.dance.skeleton.names[s] for t, s in how.mapping.items()}
    assert mapped["upper_arm.L"] == "lShldr" and mapped["hand.L"] == "lHand"
    warned = [w for w in how.warnings if "two longest bones" in w]
    assert len(warned) == 2, how.warnings
    assert "the rig's left arm: the names give upper arm upper_arm.L and forearm forearm.L, " \
           "its two longest bones start at forearm.L and hand.L" in warned[0] + warned[1]


def test_feet_are_planted_where_the_dances_are(dance, rest):
    skel, start, zero = rest
    sk, names = rigs.renamed(skel, "mixamo")
    legs, units = 1.25, 0.01
    sk = rigs.scaled(sk, names, legs, 0.8, units)
    rig = body_parts.rig_of_motion(rigs.as_motion(sk, start * units, zero), "rig.bvh")
    done = retarget.retarget(dance, rig)
    assert 0.2 < done.contacts.mean() < 0.9  # the dance does plant its feet, not always
    scale = units * legs  # the hips' travel scales by the legs' length ratio
    src, got = _positions(dance), _positions(done.motion)
    feet = [(dance.names.index(f"{s}Foot"), sk.names.index(names[f"{s}Foot"])) for s in "lr"]
    hips_s, hips_t = dance.names.index("hip"), sk.names.index(names["hip"])
    leg_length = 0.0
    for side in "lr":
        a, b, c = (sk.names.index(names[f"{side}{p}"]) for p in ("Thigh", "Shin", "Foot"))
        leg_length += (np.linalg.norm(got[0, a] - got[0, b]) + np.linalg.norm(got[0, b] - got[0,
                                                                                              c]))
    leg_length /= 2
    for leg, (js, jt) in enumerate(feet):
        on = _held(done.contacts[:, leg])
        want = got[0, hips_t, [0, 2]] + scale * (src[:, js, [0, 2]] - src[0, hips_s, [0, 2]])
        miss = np.linalg.norm(got[:, jt, [0, 2]] - want, axis=-1)
        assert miss[on].max() < 0.02 * leg_length, miss[on].max() / leg_length
    # The rig's own planted frames (its feet near its floor and still) are the dance's.
    stand = skeleton.points(sk, (start * units)[None], zero[None])[0]
    ft = [sk.names.index(names[f"{s}Foot"]) for s in "lr"]
    sites = [sk.num_joints + i for i, (j, _) in enumerate(sk.end_sites) if j in ft]
    floor_t = float(stand[ft + sites, 1].min())
    pts = skeleton.foot_points(sk, *skeleton.motion_to_pose(done.motion), ft)
    mine = ground.foot_contacts(pts.astype(np.float64), 30.0, floor_t,
                               height=ground.CONTACT_HEIGHT * scale,
                               speed=ground.CONTACT_SPEED * scale)
    assert np.mean(mine == done.contacts) > 0.9, np.mean(mine == done.contacts)


def _held(planted: np.ndarray, min_frames: int = 3) -> np.ndarray:
    """The planted frames that lock_feet holds: runs of at least ``min_frames``."""
    out = np.zeros_like(planted)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], planted.astype(np.int8), [0]])))
    for s, e in zip(edges[::2], edges[1::2]):
        out[s:e] = e - s >= min_frames
    return out


def test_a_rig_without_legs_is_one_error(dance, rest):
    skel, start, zero = rest
    sk = rigs.without_legs(skel, {n: n for n in skel.names})
    rig = body_parts.rig_of_motion(
        rigs.as_motion(sk, start, zero[:sk.num_joints]), "nolegs.bvh")
    with pytest.raises(body_parts.RetargetError) as e:
        retarget.retarget(dance, rig)
    assert str(e.value).startswith("nolegs.bvh: cannot map this rig: no legs found")
    assert "\n" not in str(e.value)


def _run(*args, cwd=REPO):
    return subprocess.run([sys.executable, "-m", "dancejax", "retarget", *map(str, args)],
                          capture_output=True, text=True, cwd=cwd, timeout=300)


def test_command_map_show_map_and_errors(dance, rest, tmp_path):
    skel, start, zero = rest
    sk, names = rigs.renamed(skel, "mixamo")
    bvh.write(rigs.as_motion(sk, start, zero), tmp_path / "rig.bvh")
    bvh.write(dance, tmp_path / "dance.bvh")
    override = tmp_path / "map.json"
    override.write_text(json.dumps({"mixamorig:LeftForeArm": None}))
    out = tmp_path / "out.bvh"
    r = _run(tmp_path / "dance.bvh", "--rig", tmp_path / "rig.bvh", "--out", out,
             "--map", override, "--show-map")
    assert r.returncode == 0, r.stderr
    assert "mixamorig:LeftHand" in r.stdout and "<- lHand" in r.stdout
    assert any(line.startswith("mixamorig:LeftForeArm") and "(rest)" in line
               for line in r.stdout.splitlines())
    got = bvh.read(out)
    assert got.names == sk.names and got.num_frames == dance.num_frames
    _, q = skeleton.motion_to_pose(got)
    fore = sk.names.index("mixamorig:LeftForeArm")
    np.testing.assert_allclose(np.abs(q[:, fore, 0]), 1.0, atol=1e-6)  # kept at rest
    # Exists, no --overwrite: kept.
    before = out.read_bytes()
    r = _run(tmp_path / "dance.bvh", "--rig", tmp_path / "rig.bvh", "--out", out)
    assert r.returncode == 2 and "exists" in r.stderr and out.read_bytes() == before
    # No legs: one line, exit 2, nothing written.
    bvh.write(rigs.as_motion(rigs.without_legs(skel, {n: n for n in skel.names}), start,
                             zero[:skel.num_joints - 8]), tmp_path / "nolegs.bvh")
    r = _run(tmp_path / "dance.bvh", "--rig", tmp_path / "nolegs.bvh", "--out",
             tmp_path / "x.bvh")
    assert r.returncode == 2 and not (tmp_path / "x.bvh").exists()
    assert r.stderr.strip().count("\n") == 0 and "no legs found" in r.stderr, r.stderr
    # A map naming a joint the rig has not.
    override.write_text(json.dumps({"NoSuchJoint": "lHand"}))
    r = _run(tmp_path / "dance.bvh", "--rig", tmp_path / "rig.bvh", "--out",
             tmp_path / "y.bvh", "--map", override)
    assert r.returncode == 2 and "no joint 'NoSuchJoint'" in r.stderr
    assert not (tmp_path / "y.bvh").exists()


@pytest.fixture(scope="module")
def glb_rig(rest, tmp_path_factory):
    """A glb character: Mixamo names, longer legs, a skinned body mesh (gltf.write_glb)."""
    skel, start, zero = rest
    sk, names = rigs.renamed(skel, "mixamo")
    sk = rigs.scaled(sk, names, 1.1, 0.9)
    path = tmp_path_factory.mktemp("rig") / "character.glb"
    gltf.write_glb(rigs.as_motion(sk, start, zero), path)
    return path, sk, names


def test_glb_rig_keeps_its_mesh_and_skin(dance, glb_rig, tmp_path):
    import pygltflib

    rig_path, sk, names = glb_rig
    out, shown = files.retarget_file(_dance_file(dance, tmp_path), rig_path,
                                        tmp_path / "out.glb")
    a, b = pygltflib.GLTF2().load(str(rig_path)), pygltflib.GLTF2().load(str(out))
    assert len(b.meshes) == len(a.meshes) == 1
    vertices = [[doc.accessors[p.attributes.POSITION].count for p in doc.meshes[0].primitives]
                for doc in (a, b)]
    assert vertices[0] == vertices[1] and sum(vertices[0]) > 0
    assert b.skins[0].joints == a.skins[0].joints
    assert [n.name for n in b.nodes] == [n.name for n in a.nodes]
    back = gltf.read_motion(out)
    assert back.num_frames == dance.num_frames and back.names == sk.names
    errors = limb_errors(dance, back, names)
    assert max(errors.values()) <= 3.0, errors
    # The same dance as a BVH output: the same rotations.
    bvh_out, _ = files.retarget_file(_dance_file(dance, tmp_path), rig_path,
                                        tmp_path / "out.bvh")
    _, qa = skeleton.motion_to_pose(back)
    _, qb = skeleton.motion_to_pose(bvh.read(bvh_out))
    assert np.degrees(np.asarray(quat.geodesic_angle(qa, qb))).max() < 0.01


def _dance_file(dance: bvh.Motion, tmp_path: Path) -> Path:
    path = tmp_path / "dance.bvh"
    if not path.exists():
        bvh.write(dance, path)
    return path


BLENDER_SCRIPT = BLENDER_GLTF_PREAMBLE + r'''

path = sys.argv[sys.argv.index("--") + 1]
scene = bpy.context.scene
scene.render.fps, scene.render.fps_base = 30, 1.0
bpy.ops.import_scene.gltf(filepath=path)
arm = next(o for o in bpy.data.objects if o.type == "ARMATURE")
action = arm.animation_data.action
meshes = [o for o in bpy.data.objects if o.type == "MESH" and o.parent == arm]
print("DANCEJAX " + json.dumps({"bones": len(arm.data.bones), "meshes": len(meshes),
                                "frame_range": list(action.frame_range)}))
'''


@pytest.mark.skipif(shutil.which("blender") is None,
                    reason="blender is not installed (apt-get install blender python3-numpy)")
def test_blender_imports_the_retargeted_character(dance, glb_rig, tmp_path):
    rig_path, sk, _ = glb_rig
    out, _ = files.retarget_file(_dance_file(dance, tmp_path), rig_path,
                                    tmp_path / "danced.glb")
    script = tmp_path / "import.py"
    script.write_text(BLENDER_SCRIPT)
    r = subprocess.run(["blender", "-b", "--factory-startup", "--python-exit-code", "1",
                        "--python", str(script), "--", str(out)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    if "DANCEJAX-NO-NUMPY" in r.stdout:
        pytest.skip("Blender's Python has no numpy (apt-get install python3-numpy)")
    line = next(x for x in r.stdout.splitlines() if x.startswith("DANCEJAX "))
    got = json.loads(line.split(" ", 1)[1])
    assert got["bones"] == sk.num_joints and got["meshes"] == 1
    start, end = got["frame_range"]
    assert round(end - start) + 1 == dance.num_frames


def test_convert_page_and_video_take_the_retargeted_dance(dance, rest, tmp_path):
    from dancejax.formats import page, video
    from dancejax.apps import convert

    skel, start, zero = rest
    sk, _ = rigs.renamed(skel, "unreal")
    rig = body_parts.rig_of_motion(rigs.as_motion(sk, start, zero), "rig.bvh")
    out = retarget.retarget(dance, rig).motion
    bvh.write(out, tmp_path / "danced.bvh")
    glb = convert.convert(tmp_path / "danced.bvh", tmp_path / "danced.glb")
    back = gltf.read_motion(glb)
    assert back.names == sk.names and back.num_frames == out.num_frames
    html = page.write_page(out, tmp_path / "danced.html").read_text()
    assert "hand_l" in html and "pelvis" in html
    if shutil.which("ffmpeg") is None:
        pytest.skip("ffmpeg is not installed: the video part cannot run")
    short = dataclasses.replace(out, values=out.values[:15])
    mp4 = video.render_video(short, tmp_path / "danced.mp4", width=160, height=120)
    assert mp4.stat().st_size > 1000


def test_sample_py_dances_on_a_rig(rest, tmp_path):
    from conftest import make_song
    from shared import export_random_model

    from dancejax.dancing import sampling

    skel, start, zero = rest
    model = export_random_model(tmp_path / "model", skel, zero, start)
    song = tmp_path / "song.wav"
    make_song(song, 2.0, seed=5)
    sk, names = rigs.renamed(skel, "blender_dot")
    rig_path = tmp_path / "character.bvh"
    bvh.write(rigs.as_motion(sk, start, rigs.a_pose_by_rotation(sk, zero, names)), rig_path)
    lines = []
    (out,) = sampling.sample(model, [song], [tmp_path / "dance.bvh"], rig=rig_path,
                               show_map=True, log=lines.append)
    got = bvh.read(out)
    assert got.names == sk.names and got.channels == sk.channels
    np.testing.assert_array_equal(got.offsets, np.asarray(sk.offsets))
    assert got.num_frames == 60 and np.isfinite(got.values).all()
    assert any("hand.L" in line and "<- lHand" in line for line in lines)
    # Nothing is written for a rig that cannot be mapped, before the model runs.
    bad = tmp_path / "nolegs.bvh"
    bvh.write(rigs.as_motion(rigs.without_legs(skel, {n: n for n in skel.names}), start,
                             zero[:skel.num_joints - 8]), bad)
    with pytest.raises(body_parts.RetargetError, match="no legs found"):
        sampling.sample(model, [song], [tmp_path / "other.bvh"], rig=bad, log=lines.append)
    assert not (tmp_path / "other.bvh").exists()


def test_glb_rig_under_a_turned_armature(dance, rest, tmp_path):
    """A Z-up character: its armature node turns it upright (as exported from tools that
    author Z-up), its root joint's rest turned the other way; the world sees the same
    figure, and the dance in the world is the same."""
    import pygltflib

    skel, start, zero = rest
    sk, names = rigs.renamed(skel, "left_right")
    path = tmp_path / "zup.glb"
    gltf.write_glb(rigs.as_motion(sk, start, zero), path)
    doc = pygltflib.GLTF2().load(str(path))
    turn = quat.from_axis_angle(np.array([1.0, 0, 0]), -math.pi / 2)  # armature: Z-up -> Y-up
    top = next(i for i, n in enumerate(doc.nodes) if n.scale)
    xyzw = lambda q: [float(x) for x in np.asarray(q)[[1, 2, 3, 0]]]  # noqa: E731
    doc.nodes[top].rotation = xyzw(turn)
    doc.nodes[0].rotation = xyzw(quat.conj(turn))  # the hips: authored Z-up
    t = np.asarray(doc.nodes[0].translation) + start  # standing on the dance's floor
    doc.nodes[0].translation = [float(x) for x in np.asarray(quat.rotate(quat.conj(turn), t))]
    doc.animations = []  # the rest is the nodes' own TRS
    doc.save(str(path))
    motion, up = gltf.read_rig(path)
    np.testing.assert_allclose(up, [0.0, 0.0, 1.0], atol=1e-6)
    out, _ = files.retarget_file(_dance_file(dance, tmp_path), path, tmp_path / "out.glb")
    world = gltf.read_positions(out)  # (T, J, 3) in the scene, armature applied
    src = _positions(dance)
    for limb, (a, b) in rigs.limb_pairs().items():
        ia, ib = sk.names.index(names[a]), sk.names.index(names[b])
        d = world[:, ib] - world[:, ia]
        s = src[:, dance.names.index(b)] - src[:, dance.names.index(a)]
        cos = np.sum(d * s, -1) / np.linalg.norm(d, axis=-1) / np.linalg.norm(s, axis=-1)
        assert np.degrees(np.arccos(np.clip(cos, -1, 1))).mean() <= 3.0, limb
    # Its feet stand on the world's floor as the dance's do (scaled to metres).
    feet = [sk.names.index(names[f"{s}Foot"]) for s in "lr"]
    low = np.percentile(world[:, feet, 1].min(axis=1), 5)
    want = np.percentile(src[:, [dance.names.index("lFoot"), dance.names.index("rFoot")], 1]
                         .min(axis=1), 5) * gltf.UNIT_SCALE
    assert abs(low - want) < 0.03, (low, want)
