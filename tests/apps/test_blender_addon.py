"""The Blender add-on (dancejax/apps/blender.py, dancejax/apps/blender_addon/).

Without Blender: the add-on's files parse as Blender's oldest Python (3.10), the pose-bone
keys put every bone where the retargeted BVH has it when posed the way Blender evaluates a
pose, the zip is built with this interpreter in it, the child-process helper ends what it
starts, and ``python -m dancejax blender dance`` answers bad input in one line.

With Debian's Blender (``blender``, 3.4; ``.ci/run`` installs it): headless Blender installs
the built zip and dances examples/character.glb and a BVH rig with other bone names to a
5-second cut of a bundled song (tests/apps/blender_addon_script.py), and the error cases leave
the scene alone. Under Xvfb (``xvfb-run``) the same operator runs modal from a window: its
progress, Esc, and undo (tests/apps/blender_modal_script.py).
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import importlib.util
import json
import os
import shutil
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

import rigs
from dancejax.motion import bvh, skeleton
from dancejax.apps import blender

REPO = Path(__file__).resolve().parents[2]
ADDON = REPO / "dancejax" / "apps" / "blender_addon"
SONG = REPO / "examples" / "samba_isobel_30s.ogg"
GLB = REPO / "examples" / "character.glb"
CLIP = REPO / "data" / "salsa" / "motion" / "cmu60_01.bvh.gz"
FIXTURE_CLIP = Path(__file__).parents[1] / "data" / "cmu_style.bvh.gz"
A = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])  # Blender -> BVH axes (x, z, -y)

needs_blender = pytest.mark.skipif(
    shutil.which("blender") is None,
    reason="blender is not installed (apt-get install blender): the add-on cannot be tried")
needs_xvfb = pytest.mark.skipif(
    shutil.which("xvfb-run") is None or shutil.which("blender") is None,
    reason="blender and xvfb-run are needed for the add-on's modal run (apt-get install "
           "blender xvfb)")


def load_job_module():
    spec = importlib.util.spec_from_file_location("dancejax_addon_job", ADDON / "job.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


# ----------------------------------------------------------------------------------------
# Without Blender


def test_addon_sources_parse_as_blenders_python_and_import_no_dancejax():
    for name in blender.ADDON_FILES:
        tree = ast.parse((ADDON / name).read_text("utf-8"), feature_version=(3, 10))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                assert not any(a.name.split(".")[0] == "dancejax" for a in node.names), name
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                assert (node.module or "").split(".")[0] != "dancejax", name
    assert sorted(p.name for p in ADDON.glob("*.py")) == sorted(blender.ADDON_FILES)


def _random_rotation(rng) -> np.ndarray:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    return blender._quat_matrix(q)


@functools.lru_cache(maxsize=1)
def cmu_rest():
    """The corpus's CMU skeleton at rest: ``(skel, start (3,), zero rotations (J, 4))``."""
    return rigs.rest_rig(bvh.read(CLIP if CLIP.exists() else FIXTURE_CLIP))


def random_armature(seed: int) -> tuple[dict, np.ndarray]:
    """A description (as the add-on writes it) of the CMU skeleton as an armature with
    random bone rolls, under an object turned and scaled at random; and the object's
    translation (3,)."""
    rng = np.random.default_rng(seed)
    skel, _, _ = cmu_rest()
    pts = skeleton.points(skel, np.zeros((1, 3)), np.tile([1.0, 0, 0, 0], (1, skel.num_joints, 1)))
    world = _random_rotation(rng) * rng.uniform(0.5, 2.0)
    # Bone heads in armature space: the rig's points in Blender's axes, under `world`.
    heads = np.linalg.solve(world, (pts[0, :skel.num_joints] @ A).T).T * 0.01
    bones = [{"name": n, "parent": int(p), "head": list(h),
              "matrix": _random_rotation(rng).tolist()}
             for n, p, h in zip(skel.names, skel.parents, heads)]
    shuffled = rng.permutation(len(bones))  # Blender's bone order need not be depth-first
    where = {int(old): new for new, old in enumerate(shuffled)}
    bones = [dict(bones[i], parent=where[bones[i]["parent"]] if bones[i]["parent"] >= 0 else -1)
             for i in shuffled]
    desc = {"format": blender.ARMATURE_FORMAT, "name": f"arm{seed}",
            "matrix_world": world.tolist(), "floor": None, "bones": bones}
    return desc, rng.normal(size=3)


def numpy_fk(motion: bvh.Motion) -> tuple[np.ndarray, np.ndarray]:
    """Joint positions ``(T, J, 3)`` and world rotations ``(T, J, 3, 3)`` of a BVH motion, in
    NumPy (a first root at its OFFSET plus its position channels, others at their parent's
    position plus their OFFSET turned by the parent's world rotation)."""
    root, local = skeleton.motion_to_pose(motion)
    num_frames, num = local.shape[:2]
    rot = np.zeros((num_frames, num, 3, 3))
    pos = np.zeros((num_frames, num, 3))
    for j, p in enumerate(motion.parents):
        m = np.stack([blender._quat_matrix(x) for x in local[:, j]])
        if p < 0:
            rot[:, j] = m
            pos[:, j] = motion.offsets[j] + (root if j == 0 else 0)
        else:
            rot[:, j] = rot[:, p] @ m
            pos[:, j] = pos[:, p] + rot[:, p] @ motion.offsets[j]
    return pos, rot


def blender_pose(arm: blender.Armature, keys: blender.PoseKeys) -> tuple[np.ndarray, np.ndarray]:
    """Blender's pose evaluation, in NumPy: each bone's pose matrix in armature space is its
    parent's pose, then its rest relative to its parent's rest, then its own basis
    (location, rotation); a root's is its rest, then its basis. Returns heads ``(T, J, 3)``
    and rotations ``(T, J, 3, 3)`` in armature space."""
    num_frames, num = keys.rotations.shape[:2]
    rest = np.zeros((num, 4, 4))
    for j in range(num):
        rest[j, :3, :3] = blender._quat_matrix(arm.rests[j])
        rest[j, :3, 3] = arm.heads[j]
        rest[j, 3, 3] = 1
    pose = np.zeros((num_frames, num, 4, 4))
    for t in range(num_frames):
        for j, p in enumerate(arm.parents):
            basis = np.eye(4)
            basis[:3, :3] = blender._quat_matrix(keys.rotations[t, j])
            if j == 0:
                basis[:3, 3] = keys.location[t]
            above = rest[j] if p < 0 else pose[t, p] @ np.linalg.inv(rest[p]) @ rest[j]
            pose[t, j] = above @ basis
    return pose[..., :3, 3], pose[..., :3, :3]


@pytest.mark.parametrize("seed", range(6))
def test_pose_keys_put_every_bone_where_the_dance_has_it(seed):
    desc, _ = random_armature(seed)
    path = Path(os.environ.get("TMPDIR", "/tmp")) / f"dancejax-arm-{os.getpid()}-{seed}.json"
    path.write_text(json.dumps(desc))
    try:
        arm = blender.read_armature(path)
    finally:
        path.unlink()
    rig = blender.armature_rig(arm)
    world = np.asarray(desc["matrix_world"])
    # At rest the rig is the armature, in the rig's Y-up world.
    rest_pts, _ = numpy_fk(blender.rig_motion(rig))
    np.testing.assert_allclose(rest_pts[0], arm.heads @ (A @ world).T, atol=1e-6)  # float32
    # A random dance on the rig: random turns, a root that travels.
    rng = np.random.default_rng(seed)
    num_frames = 4
    q = rng.normal(size=(num_frames, len(arm.names), 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    root = rig.root + rng.normal(size=(num_frames, 3)) * 0.1
    motion = skeleton.pose_to_motion(rig.skeleton, root, q, 1 / 30)
    keys = blender.pose_keys(arm, motion)
    heads, rots = blender_pose(arm, keys)
    fk, glob = numpy_fk(motion)  # (T, J, 3) in the rig's space, world rotations
    np.testing.assert_allclose(heads @ (A @ world).T, fk, atol=1e-4)
    # Each bone's turn from its rest is the dance's, in armature space.
    c = blender._rotation_part(A @ world)
    rest_rot = np.stack([blender._quat_matrix(r) for r in arm.rests])
    np.testing.assert_allclose(rots, c.T @ glob @ c @ rest_rot, atol=1e-4)
    assert set(keys.moving) == set(range(len(arm.names)))


def test_read_armature_refuses_what_is_not_one(tmp_path):
    desc, _ = random_armature(0)
    cases = {"text.json": "not json", "other.json": json.dumps({"format": "x"}),
             "names.json": json.dumps({**desc, "bones": desc["bones"][:2] + desc["bones"][:1]}),
             "loop.json": json.dumps({**desc, "bones": [dict(b, parent=(i + 1) % 3)
                                                        for i, b in enumerate(desc["bones"][:3])]}),
             "nan.json": json.dumps({**desc, "matrix_world": [[float("nan")] * 3] * 3})}
    for name, text in cases.items():
        (tmp_path / name).write_text(text)
        with pytest.raises(blender.BlenderError, match=name):
            blender.read_armature(tmp_path / name)


def test_floor_lift_puts_the_dance_on_the_meshs_floor(tmp_path):
    desc, _ = random_armature(1)
    path = tmp_path / "arm.json"
    path.write_text(json.dumps(desc))
    arm = blender.read_armature(path)
    rig = blender.armature_rig(arm)
    assert blender.floor_lift(arm, rig) == 0.0  # no mesh
    pts = skeleton.points(rig.skeleton, rig.root[None], rig.rest[None])[0]
    feet = min(pts[rig.skeleton.names.index(n), 1] for n in ("lFoot", "rFoot"))
    lower = arm._replace(floor=float(feet) - 0.05)
    assert blender.floor_lift(lower, rig) == pytest.approx(-0.05)
    assert blender.floor_lift(arm._replace(floor=float(feet) + 0.3), rig) == 0.0  # above the feet
    motion = blender.rig_motion(rig)
    up = blender.lifted(motion, -0.05)
    np.testing.assert_allclose(skeleton.positions(rig.skeleton, *skeleton.motion_to_pose(up))
                               - skeleton.positions(rig.skeleton,
                                                    *skeleton.motion_to_pose(motion)),
                               np.broadcast_to([0, -0.05, 0], (1, rig.skeleton.num_joints, 3)),
                               atol=1e-6)  # float32 FK


@pytest.fixture(scope="module")
def addon_zip(tmp_path_factory) -> Path:
    return blender.build(tmp_path_factory.mktemp("addon") / "dancejax_blender.zip")


def test_build_writes_the_addon_with_this_python(addon_zip):
    with zipfile.ZipFile(addon_zip) as z:
        names = sorted(z.namelist())
        defaults = json.loads(z.read("dancejax_blender/defaults.json"))
        for name in blender.ADDON_FILES:
            assert z.read(f"dancejax_blender/{name}") == (ADDON / name).read_bytes()
    assert names == sorted([f"dancejax_blender/{n}" for n in blender.ADDON_FILES]
                           + ["dancejax_blender/defaults.json"])
    assert defaults["python"] == os.path.abspath(sys.executable)
    assert defaults["genres"] == ["indian", "salsa"]
    assert Path(defaults["checkpoint"]) == blender.DEFAULT_CHECKPOINT
    # Where this dancejax is not installed, the add-on puts this checkout on the path.
    assert defaults["pythonpath"] in ("", str(REPO))
    with pytest.raises(FileExistsError):
        blender.build(addon_zip)
    with pytest.raises(blender.BlenderError, match="zip"):
        blender.build(addon_zip.with_suffix(".tar"))


def test_job_starts_reports_and_ends_its_child(tmp_path):
    job = load_job_module()
    with pytest.raises(job.JobError, match="does not exist"):
        job.start(str(tmp_path / "nothing"), ["info"], str(tmp_path))
    not_exec = tmp_path / "python-text"
    not_exec.write_text("not a program")
    with pytest.raises(job.JobError, match="cannot run"):
        job.start(str(not_exec), ["info"], str(tmp_path))
    # A Python without dancejax: its last line, and where to set another.
    fake = tmp_path / "python"
    fake.write_text("#!/bin/sh\necho 'progress 0.40 half way'\n"
                    "echo 'ModuleNotFoundError: No module named dancejax' >&2\nexit 1\n")
    fake.chmod(0o755)
    child = job.start(str(fake), ["dance"], str(tmp_path))
    assert child.wait() == 1
    assert child.progress() == (0.4, "half way")
    assert "No module named dancejax" in child.failure() and "Preferences" in child.failure()
    # dancejax's own error line is the message.
    fake.write_text("#!/bin/sh\necho 'warning: quiet' >&2\necho 'error: song.ogg: cannot be "
                    "decoded' >&2\nexit 2\n")
    child = job.start(str(fake), ["dance"], str(tmp_path))
    child.wait()
    assert child.failure() == "song.ogg: cannot be decoded"
    # stop() ends the child and what it started, at once.
    fake.write_text(f"#!/bin/sh\n{sys.executable} -c 'import time; time.sleep(60)' &\n"
                    "echo $! > grandchild.pid\nsleep 60\n")
    child = job.start(str(fake), ["dance"], str(tmp_path))
    deadline = time.monotonic() + 20
    pid_file = tmp_path / "grandchild.pid"
    while not pid_file.exists() or not pid_file.read_text().strip():
        assert time.monotonic() < deadline
        time.sleep(0.05)
    grandchild = int((tmp_path / "grandchild.pid").read_text())
    started = time.monotonic()
    child.stop()
    assert time.monotonic() - started < 2.5 and child.poll() is not None
    deadline = time.monotonic() + 5
    while True:
        try:
            os.kill(grandchild, 0)
        except ProcessLookupError:
            break
        if Path(f"/proc/{grandchild}/stat").exists() and \
                Path(f"/proc/{grandchild}/stat").read_text().split()[2] == "Z":
            break  # ended, not yet reaped by its (ended) parent's reaper
        assert time.monotonic() < deadline, "the grandchild outlived stop()"
        time.sleep(0.05)


def test_dance_command_errors_are_one_line_and_write_nothing(tmp_path, capsys):
    skel, _, _ = cmu_rest()
    legless = rigs.without_legs(skel, {n: n for n in skel.names})
    pts = skeleton.points(legless, np.zeros((1, 3)),
                          np.tile([1.0, 0, 0, 0], (1, legless.num_joints, 1)))[0]
    desc = {"format": blender.ARMATURE_FORMAT, "name": "Torso", "matrix_world": np.eye(3).tolist(),
            "bones": [{"name": n, "parent": int(p), "head": list(A.T @ x),
                       "matrix": np.eye(3).tolist()}
                      for n, p, x in zip(legless.names, legless.parents, pts[:legless.num_joints])]}
    arm = tmp_path / "torso.json"
    arm.write_text(json.dumps(desc))
    bad_song = tmp_path / "bad.ogg"
    bad_song.write_text("not a song")
    out = tmp_path / "keys.json"
    legs = "armature 'Torso': cannot map this rig: no legs found"
    for args, expected in (([str(arm), str(SONG)], legs),
                           ([str(arm), str(bad_song)], str(bad_song)),
                           ([str(tmp_path / "none.json"), str(SONG)], "none.json")):
        code = blender.main(["dance", "--armature", args[0], "--song", args[1],
                             "--out", str(out), "--genre", "salsa"])
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(err) == 1 and err[0].startswith("error: "), err
        assert expected in err[0]
        assert not out.exists()


# ----------------------------------------------------------------------------------------
# With Blender


def _cut_song(path: Path, seconds: float) -> Path:
    import soundfile as sf

    rate = sf.info(SONG).samplerate
    data, _ = sf.read(SONG, frames=int(seconds * rate), dtype="float32", always_2d=True)
    sf.write(path, data, rate)
    return path


def _glb_bones() -> dict[str, str]:
    return {p: f"mixamorig:{n}" for p, n in (
        ("hips", "Hips"), ("thigh.l", "LeftUpLeg"), ("thigh.r", "RightUpLeg"),
        ("shin.l", "LeftLeg"), ("shin.r", "RightLeg"), ("upper_arm.l", "LeftArm"),
        ("upper_arm.r", "RightArm"), ("forearm.l", "LeftForeArm"),
        ("forearm.r", "RightForeArm"))}


_CMU_PART = {"hips": "hip", "thigh": "Thigh", "shin": "Shin", "upper_arm": "Shldr",
             "forearm": "ForeArm"}


def _cmu(part: str) -> str:
    if part == "hips":
        return "hip"
    limb, side = part.split(".")
    return side + _CMU_PART[limb]


@pytest.fixture(scope="module")
def blender_run(addon_zip, tmp_path_factory):
    """One headless Blender session through every case (tests/apps/blender_addon_script.py)."""
    tmp = tmp_path_factory.mktemp("blender_addon")
    skel, start, zero = cmu_rest()
    sk, names = rigs.renamed(skel, "blender_dot")
    sk = rigs.scaled(rigs.a_pose_by_offsets(sk, names), names, 1.1, 0.9, 0.01)  # metres
    bvh.write(rigs.as_motion(sk, start * 0.01, zero), tmp / "blender_rig.bvh")
    legless = rigs.without_legs(skel, {n: n for n in skel.names})
    bvh.write(rigs.as_motion(legless, start, zero[:legless.num_joints]), tmp / "torso.bvh")
    broken = tmp / "broken-python"
    broken.write_text("#!/bin/sh\necho 'boom: this is not Python' >&2\nexit 3\n")
    broken.chmod(0o755)
    (tmp / "bad.ogg").write_text("not a song")
    config = {"zip": str(addon_zip), "song": str(_cut_song(tmp / "song5.wav", 5.0)),
              "bad_song": str(tmp / "bad.ogg"), "broken_python": str(broken), "glb": str(GLB),
              "rig_bvh": str(tmp / "blender_rig.bvh"), "legless_bvh": str(tmp / "torso.bvh"),
              "out": str(tmp), "glb_bones": _glb_bones(),
              "rig_bones": {p: names[_cmu(p)] for p in _glb_bones()}}
    (tmp / "config.json").write_text(json.dumps(config))
    env = {**os.environ, "BLENDER_USER_SCRIPTS": str(tmp / "user_scripts"),
           "BLENDER_USER_CONFIG": str(tmp / "user_config")}
    r = subprocess.run(["nice", "-n", "10", "blender", "-b", "--factory-startup",
                        "--python-exit-code", "1", "--python",
                        str(Path(__file__).parent / "blender_addon_script.py"), "--",
                        str(tmp / "config.json")],
                       capture_output=True, text=True, timeout=1200, env=env)
    lines = [line[:300] for line in r.stdout.splitlines() if not line.startswith("DANCEJAX ")]
    log = "\n".join(lines[-40:]) + "\n" + r.stderr[-3000:]
    assert r.returncode == 0, log
    cases = {}
    for line in r.stdout.splitlines():
        if line.startswith("DANCEJAX "):
            found = json.loads(line.split(" ", 1)[1])
            cases[found["case"]] = found
    return cases, config, log


@needs_blender
def test_blender_installs_and_compiles_the_addon(blender_run):
    cases, _, log = blender_run
    compiled, installed = cases["compiled"], cases["installed"]
    assert sorted(compiled["files"]) == sorted(f"dancejax_blender/{n}"
                                               for n in blender.ADDON_FILES), log
    assert installed["python"] == os.path.abspath(sys.executable)
    assert installed["genres"] == "indian,salsa" and installed["panel"]


@needs_blender
@pytest.mark.parametrize("case, says", [("no_selection", "select"), ("cube_selected", "select"),
                                        ("missing_python", "does not exist"),
                                        ("broken_python", "boom"), ("bad_song", "bad.ogg"),
                                        ("legless", "leg")])
def test_blender_errors_are_one_line_and_change_nothing(blender_run, case, says):
    cases, _, log = blender_run
    found = cases[case]
    assert found["result"] == ["CANCELLED"], log
    error = found["error"].strip()
    assert "\n" not in error and says in error, error
    assert found["unchanged"] and found["state"]["strips"] == [], found
    if case == "legless":
        assert "'torso'" in error or "torso" in error.lower(), error


def _check_dance(found: dict, config: dict, bones: dict[str, str], bvh_path: Path,
                 new_actions: int = 1) -> None:
    assert found["result"] == ["FINISHED"] and found["error"] is None, found["error"]
    after = found["after"]
    frames = after["range"][1]
    assert after["range"][0] == 1 and abs(frames - 150) <= 2  # 5 s at 30 fps
    assert after["fps"] == 30
    assert found["keys_per_curve"] == [frames] and found["curve_ranges"] == [[1, frames]]
    assert found["fake_user"]
    (strip,) = after["strips"]
    assert strip[1] == config["song"] and strip[2] == 1 and abs(strip[3] - frames) <= 2
    # Each limb turns against its parent (the hips: in the armature), a mean over 5 degrees.
    for part, name in bones.items():
        turn = found["world_deg" if part == "hips" else "local_deg"][name]
        assert turn > 5, (part, found["local_deg"])
    # Blender's posed bones are where the kept BVH (the dance on the rig) has its joints.
    motion = bvh.read(bvh_path)
    assert motion.num_frames == frames
    fk = skeleton.positions(skeleton.Skeleton.from_motion(motion),
                            *skeleton.motion_to_pose(motion))
    world = np.asarray(found["matrix_world"])
    for f, heads in found["heads"].items():
        got = np.array([heads[n] for n in motion.names])
        want = fk[int(f) - 1] @ A + world[:3, 3]  # rig (x, z, -y) -> Blender, at the origin
        assert np.abs(got - want).max() < 2e-3 * np.ptp(want, axis=0).max(), f


@needs_blender
def test_blender_dances_the_glb_character_undo_and_another_seed(blender_run):
    cases, config, log = blender_run
    first = cases["glb_seed0"]
    before, after = first["before"], first["after"]
    new = sorted(set(after["actions"]) - set(before["actions"]))
    assert new == ["song5 salsa seed0"] and after["action"] == new[0], log
    _check_dance(first, config, config["glb_bones"], Path(config["out"]) / "glb_seed0.bvh")
    undo = cases["undo"]
    assert undo["undone"] == before  # action, strip, fps, range: one step
    assert undo["redone"] == after
    second = cases["glb_seed1"]["after"]
    assert cases["glb_seed1"]["result"] == ["FINISHED"], cases["glb_seed1"]["error"]
    assert sorted(set(second["actions"]) - set(before["actions"])) == [
        "song5 salsa seed0", "song5 salsa seed1"]
    assert second["action"] == "song5 salsa seed1" and len(second["strips"]) == 1


@needs_blender
def test_the_armature_blender_imports_dances_as_sample_py_rig_glb(blender_run):
    """Blender's import of character.glb, as the add-on describes it, is the same character
    as the glb that ``sample.py --rig`` reads: a dance puts every limb the same way (the glb
    has End Sites that Blender's importer drops; they change nothing here but the floor)."""
    from dancejax.motion import retarget
    from dancejax.formats import files

    _, config, _ = blender_run
    arm = blender.read_armature(Path(config["out"]) / "glb_armature.json")
    clip = bvh.read(CLIP if CLIP.exists() else FIXTURE_CLIP)
    clip = dataclasses.replace(clip, values=clip.values[1:241:4], frame_time=clip.frame_time * 4)
    # (Feet unplanted: the two-bone IK is retarget's own, tested there, and slow to compile.)
    ours = retarget.retarget(clip, blender.armature_rig(arm), lock_feet=False).motion
    glb = retarget.retarget(clip, files.load_rig(GLB), lock_feet=False).motion
    assert ours.names == glb.names
    p_ours, _ = numpy_fk(ours)
    p_glb, _ = numpy_fk(glb)
    pairs = [(f"{s}{a}", f"{s}{b}") for s in ("Left", "Right")
             for a, b in (("Arm", "ForeArm"), ("ForeArm", "Hand"), ("UpLeg", "Leg"),
                          ("Leg", "Foot"))] + [("Spine", "Neck"), ("Neck", "Head")]
    for a, b in pairs:
        i, j = ours.names.index(f"mixamorig:{a}"), ours.names.index(f"mixamorig:{b}")
        u, v = p_ours[:, j] - p_ours[:, i], p_glb[:, j] - p_glb[:, i]
        cos = (u * v).sum(-1) / np.linalg.norm(u, axis=-1) / np.linalg.norm(v, axis=-1)
        assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 0.1, (a, b)
    # The floor: the mesh's lowest point (the soles), a little below the glb's toe sites.
    lift = blender.floor_lift(arm, blender.armature_rig(arm))
    assert -0.1 < lift < 0


@needs_blender
def test_blender_dances_a_bvh_rig_with_other_bone_names(blender_run):
    cases, config, log = blender_run
    found = cases["rig_seed0"]
    assert "song5 salsa seed0.001" in found["after"]["actions"], log  # never overwritten
    assert found["after"]["action"] == "song5 salsa seed0.001"
    _check_dance(found, config, config["rig_bones"], Path(config["out"]) / "rig_seed0.bvh")


@needs_xvfb
def test_blender_modal_dance_shows_progress_esc_cancels_and_undo_removes_it(blender_run,
                                                                          addon_zip, tmp_path):
    cases, config, _ = blender_run
    saved = cases["saved"]
    (tmp_path / "config.json").write_text(json.dumps(
        {"zip": str(addon_zip), "song": config["song"], "armature": saved["armature"]}))
    env = {**os.environ, "BLENDER_USER_SCRIPTS": str(tmp_path / "user_scripts"),
           "BLENDER_USER_CONFIG": str(tmp_path / "user_config")}
    r = subprocess.run(["nice", "-n", "10", "xvfb-run", "-a", "-s", "-screen 0 1280x800x24",
                        "blender", "--factory-startup", "--enable-event-simulate",
                        saved["blend"], "--python",
                        str(Path(__file__).parent / "blender_modal_script.py"), "--",
                        str(tmp_path / "config.json")],
                       capture_output=True, text=True, timeout=1200, env=env)
    found = {}
    for line in r.stdout.splitlines():
        if line.startswith("DANCEJAX "):
            case = json.loads(line.split(" ", 1)[1])
            found[case["case"]] = case
    log = r.stdout[-3000:] + r.stderr[-3000:]
    if not found and any(s in log for s in ("Unable to open a display", "GHOST",
                                            "OpenGL", "GPU")):
        pytest.skip(f"Blender could not open a window under Xvfb: {log.strip()[-300:]}")
    assert r.returncode == 0 and "cancelled" in found, log
    assert found["invoked"] == {"case": "invoked", "result": ["RUNNING_MODAL"], "running": True}
    done = found["finished"]
    fractions = [f for _, f, _ in done["progress"]]
    assert fractions == sorted(fractions) and len(set(fractions)) >= 3, done["progress"]
    assert done["during"]["actions"] == done["before"]["actions"]  # nothing until it is done
    new = sorted(set(done["after"]["actions"]) - set(done["before"]["actions"]))
    assert new == ["song5 salsa seed2"] and done["after"]["strips"] == 1
    assert found["undone"]["state"] == done["before"]  # Ctrl-Z: the action and the strip
    cancelled = found["cancelled"]
    assert cancelled["result"] == ["RUNNING_MODAL"] and not cancelled["running"]
    # The add-on ends the child within its grace (3 s) once it has the key; the key's way
    # to it runs through Blender's event loop, slow on a loaded machine (8 s seen in CI).
    assert cancelled["stopped_in"] is not None and cancelled["stopped_in"] < 5, cancelled
    assert cancelled["seconds"] < 30 and not cancelled["child_alive"], cancelled
    assert not cancelled["folder_left"] and cancelled["after"] == cancelled["before"]
