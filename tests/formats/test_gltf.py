"""Binary glTF of a dance: valid, the same pose as BVH forward kinematics, a skinned body,
the BVH back from it, one-line errors; and Blender imports it (where it is installed).

The Blender test needs Debian's ``blender`` (3.4) and ``python3-numpy`` (its glTF
importer imports numpy; ``.ci/run`` installs both). Blender 3.4's importer uses
``numpy.bool``, gone from numpy 1.24 on, so the script sets it first; ``--python-exit-code
1`` makes a Python error fail the run (Blender exits 0 otherwise).
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pygltflib
import pytest

from shared import BLENDER_GLTF_PREAMBLE, DEGENERATE
from dancejax.motion import bvh, skeleton
from dancejax.formats import figure, gltf

REPO = Path(__file__).resolve().parents[2]
CORPUS_CLIP = REPO / "data" / "salsa" / "motion" / "cmu60_01.bvh.gz"  # 43 CMU joints
DATA = Path(__file__).parents[1] / "data"


def first_frames(motion: bvh.Motion, n: int) -> bvh.Motion:
    return dataclasses.replace(motion, values=motion.values[:n])


@pytest.fixture(scope="module")
def clip() -> bvh.Motion:
    if not CORPUS_CLIP.exists():
        pytest.skip("the bundled corpus (data/salsa) is not here")
    return first_frames(bvh.read(CORPUS_CLIP), 120)  # 1 s at 120 fps


@pytest.fixture(scope="module")
def glb(clip, tmp_path_factory) -> Path:
    return gltf.write_glb(clip, tmp_path_factory.mktemp("glb") / "clip.glb")


def height_of(motion: bvh.Motion) -> float:
    return figure.skeleton_height(skeleton.Skeleton.from_motion(motion))


def test_glb_is_valid_gltf_with_a_skeleton_skin_and_every_frame(clip, glb):
    doc = pygltflib.GLTF2.load(glb)
    assert doc.asset.version == "2.0"
    assert len(doc.skins) == 1 and len(doc.animations) == 1 and len(doc.meshes) == 1
    joints = doc.skins[0].joints
    assert len(joints) == 43 == clip.num_joints
    assert [doc.nodes[j].name for j in joints] == list(clip.names)
    for j, node in zip(joints, (doc.nodes[j] for j in joints)):
        np.testing.assert_allclose(node.translation, clip.offsets[j])  # rest = OFFSET
        assert node.rotation is None
    top = doc.nodes[doc.scenes[doc.scene].nodes[0]]
    assert top.scale == [gltf.UNIT_SCALE] * 3 and top.children == [0]
    assert doc.accessors[doc.skins[0].inverseBindMatrices].count == 43

    anim = doc.animations[0]
    targets = sorted((c.target.node, c.target.path) for c in anim.channels)
    assert targets == sorted([(j, "rotation") for j in joints] + [(0, "translation")])
    doc_arrays = gltf._Doc(glb)
    for s in anim.samplers:
        assert s.interpolation == "LINEAR"
        times = doc_arrays.accessor(s.input)
        np.testing.assert_allclose(times, np.arange(120) / clip.fps, atol=1e-6)
        out = doc_arrays.accessor(s.output)
        assert out.shape[0] == 120
        if out.shape[1] == 4:
            np.testing.assert_allclose(np.linalg.norm(out, axis=1), 1.0, atol=1e-6)

    # glTF quaternions are xyzw: frame 60's root rotation is dancejax's wxyz reordered.
    _, quats = skeleton.motion_to_pose(clip)
    root_rot = next(s for c, s in zip(anim.channels, anim.samplers)
                    if c.target.node == 0 and c.target.path == "rotation")
    np.testing.assert_allclose(doc_arrays.accessor(root_rot.output)[60],
                               quats[60, 0, [1, 2, 3, 0]], atol=1e-6)


def test_read_back_positions_match_bvh_forward_kinematics(clip, glb):
    got = gltf.read_positions(glb)
    assert got.shape == (120, 43, 3)
    want = skeleton.motion_positions(clip).astype(np.float64) * gltf.UNIT_SCALE
    frames = np.arange(0, 120, 7)
    tol = 1e-3 * height_of(clip) * gltf.UNIT_SCALE
    np.testing.assert_allclose(got[frames], want[frames], rtol=0, atol=tol)
    assert np.ptp(got[:, 0, 1]) > 0 or np.ptp(got[:, 0, 0]) > 0  # the root really moves
    assert 1.3 < height_of(clip) * gltf.UNIT_SCALE < 2.0  # a person, in metres


def test_the_mesh_is_skinned_rigidly_to_its_bones(clip, glb):
    doc = pygltflib.GLTF2.load(glb)
    arrays = gltf._Doc(glb)
    skel = skeleton.Skeleton.from_motion(clip)
    fig = figure.make(skel)
    rest = figure.rest_points(skel)  # the mesh and the bind pose are in file units
    ibm = arrays.accessor(doc.skins[0].inverseBindMatrices).reshape(-1, 4, 4).transpose(0, 2, 1)
    # Each inverse bind matrix takes its joint's rest position to the joint's origin.
    at_joint = ibm @ np.concatenate([rest[:43], np.ones((43, 1))], 1)[..., None]
    np.testing.assert_allclose(at_joint[:, :3, 0], 0.0, atol=1e-5 * height_of(clip))

    vertices = 0
    for prim in doc.meshes[0].primitives:
        assert prim.material is not None
        a = prim.attributes
        pos, joints, weights = (arrays.accessor(i) for i in (a.POSITION, a.JOINTS_0, a.WEIGHTS_0))
        assert len(pos) == len(joints) == len(weights) > 0
        np.testing.assert_allclose(weights.sum(1), 1.0, atol=1e-6)  # every vertex's weights
        owner = joints[:, 0].astype(int)
        assert owner.min() >= 0 and owner.max() < 43
        tri = arrays.accessor(prim.indices).astype(int).reshape(-1, 3)
        assert tri.max() < len(pos)
        normals = arrays.accessor(a.NORMAL)
        np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-6)
        # Front faces are counter-clockwise (glTF): each triangle turns towards its normal.
        p0, p1, p2 = pos[tri[:, 0]], pos[tri[:, 1]], pos[tri[:, 2]]
        assert np.all(np.sum(np.cross(p1 - p0, p2 - p0) * normals[tri[:, 0]], 1) > 0)
        # Every vertex sits on a bone carried by its joint (within the box's corner).
        for v, o in zip(pos, owner):
            bones = np.nonzero(fig.owner == o)[0]
            a0, b0 = rest[fig.start[bones]], rest[fig.end[bones]]
            d = b0 - a0
            t = np.clip(np.sum((v - a0) * d, 1) / np.maximum(np.sum(d * d, 1), 1e-30), 0, 1)
            dist = np.linalg.norm(a0 + t[:, None] * d - v, axis=1)
            assert dist.min() <= 1.5 * fig.radius[bones].max()
        vertices += len(pos)
    assert vertices >= 24 * len(fig.start)
    names = sorted(m.name for m in doc.materials)
    assert names == ["centre", "left", "right"]


def test_read_motion_gives_the_bvh_back(clip, glb):
    back = gltf.read_motion(glb)
    assert back.names == clip.names and back.channels == clip.channels
    assert back.end_sites == clip.end_sites and back.frame_time == clip.frame_time
    np.testing.assert_array_equal(back.parents, clip.parents)
    np.testing.assert_allclose(back.offsets, clip.offsets)
    np.testing.assert_allclose(skeleton.motion_positions(back), skeleton.motion_positions(clip),
                               atol=1e-4 * height_of(clip))


@pytest.mark.parametrize("source", ["degenerate", "two_roots", "mixamo"])
def test_awkward_skeletons(source, tmp_path):
    motion = {"degenerate": lambda: bvh.parse(DEGENERATE, "degenerate.bvh"),
              "two_roots": lambda: bvh.read(DATA / "two_roots.bvh"),
              "mixamo": lambda: bvh.read(DATA / "mixamo_crlf.bvh")}[source]()
    out = gltf.write_glb(motion, tmp_path / "a.glb")
    got = gltf.read_positions(out)
    want = skeleton.motion_positions(motion) * gltf.UNIT_SCALE
    np.testing.assert_allclose(got, want, atol=1e-3 * height_of(motion) * gltf.UNIT_SCALE)
    doc = pygltflib.GLTF2.load(out)
    assert sum(gltf._Doc(out).accessor(p.attributes.POSITION).shape[0]
               for p in doc.meshes[0].primitives) > 0
    back = gltf.read_motion(out)
    np.testing.assert_allclose(skeleton.motion_positions(back), skeleton.motion_positions(motion),
                               atol=1e-4 * height_of(motion))


def test_overwrite_rules(clip, tmp_path):
    out = tmp_path / "d.glb"
    gltf.write_glb(first_frames(clip, 2), out)
    before = out.read_bytes()
    with pytest.raises(FileExistsError):
        gltf.write_glb(clip, out)
    assert out.read_bytes() == before
    gltf.write_glb(clip, out, overwrite=True)
    assert out.read_bytes() != before and gltf.read_positions(out).shape[0] == 120
    with pytest.raises(gltf.GltfError, match=r"d\.gltf: .*\.glb"):
        gltf.write_glb(clip, tmp_path / "d.gltf")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.glb"]  # no temporary left


def test_bad_files_are_one_line_errors(clip, glb, tmp_path):
    cases = {"missing.glb": None, "text.glb": b"hello, not glTF",
             "cut.glb": glb.read_bytes()[:200],
             "noskin.glb": None}
    doc = pygltflib.GLTF2.load(glb)
    doc.skins = []
    for node in doc.nodes:
        node.skin = None
    cases["noskin.glb"] = b"".join(doc.save_to_bytes())
    for name, data in cases.items():
        path = tmp_path / name
        if data is not None:
            path.write_bytes(data)
        with pytest.raises(gltf.GltfError) as e:
            gltf.read_positions(path)
        message = str(e.value)
        assert message.startswith(f"{path}: ") and "\n" not in message, message
        assert isinstance(e.value, ValueError)
    with pytest.raises(gltf.GltfError, match="no skin"):
        gltf.read_motion(tmp_path / "noskin.glb")


# ------------------------------------------------------------------------------ Blender


BLENDER_SCRIPT = BLENDER_GLTF_PREAMBLE + r'''

path, fps, frame = sys.argv[sys.argv.index("--") + 1:]
scene = bpy.context.scene
scene.render.fps, scene.render.fps_base = int(fps), 1.0  # one Blender frame per BVH frame
bpy.ops.import_scene.gltf(filepath=path)
arm = next(o for o in bpy.data.objects if o.type == "ARMATURE")
action = arm.animation_data.action
scene.frame_set(int(frame))
depsgraph = bpy.context.evaluated_depsgraph_get()
body = next(o for o in bpy.data.objects if o.type == "MESH" and o.parent == arm)
mesh = body.evaluated_get(depsgraph).to_mesh()
verts = [list(body.matrix_world @ v.co) for v in mesh.vertices]
print("DANCEJAX " + json.dumps({
    "bones": [b.name for b in arm.data.bones],
    "frame_range": list(action.frame_range),
    "keys": sorted({len(fc.keyframe_points) for fc in action.fcurves}),
    "heads": [list(arm.matrix_world @ b.head) for b in arm.pose.bones],
    "vertices": verts,
}))
'''


@pytest.mark.skipif(shutil.which("blender") is None,
                    reason="blender is not installed (apt-get install blender python3-numpy): "
                           "the Blender glTF import test cannot run")
def test_blender_imports_the_glb(clip, glb, tmp_path):
    script = tmp_path / "import_glb.py"
    script.write_text(BLENDER_SCRIPT)
    frame = 60
    r = subprocess.run(["blender", "-b", "--factory-startup", "--python-exit-code", "1",
                        "--python", str(script), "--", str(glb), "120", str(frame)],
                       capture_output=True, text=True, check=False, timeout=300)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    if "DANCEJAX-NO-NUMPY" in r.stdout:
        pytest.skip("Blender's Python has no numpy (apt-get install python3-numpy): its glTF "
                    "importer cannot run")
    lines = [line.split(" ", 1)[1] for line in r.stdout.splitlines()
             if line.startswith("DANCEJAX ")]
    assert len(lines) == 1, r.stdout[-2000:]
    got = json.loads(lines[0])
    assert got["bones"] == list(clip.names)  # an armature of 43 bones
    assert got["frame_range"] == pytest.approx([0, 119], abs=1e-3)  # every frame ...
    assert got["keys"] == [120]  # ... keyed on every channel
    # Blender is Z up: its (x, y, z) is glTF's (x, -z, y). Bone heads are the joints.

    def to_gltf(p):
        return np.asarray(p)[..., [0, 2, 1]] * [1, 1, -1]

    want = gltf.read_positions(glb)[frame]
    tol = 1e-3 * height_of(clip) * gltf.UNIT_SCALE
    np.testing.assert_allclose(to_gltf(got["heads"]), want, atol=tol)
    # The deformed body wraps the skeleton in that frame.
    verts = to_gltf(got["vertices"])
    lo, hi = verts.min(0), verts.max(0)
    margin = 0.05 * height_of(clip) * gltf.UNIT_SCALE
    assert np.all(want >= lo - margin) and np.all(want <= hi + margin)
    assert np.all(hi - lo <= np.ptp(want, axis=0) + 2 * margin)
