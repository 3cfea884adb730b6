"""The sampled BVH opens in Blender (headless): frame count and joint names survive.

Needs Debian's ``blender`` package (3.4; ``.ci/run`` installs it). Its BVH importer opens
files with mode ``'rU'``, which Python 3.11 refuses, so the import script patches
``open``; ``--python-exit-code 1`` makes a Python error fail the run (Blender exits 0
otherwise).
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from conftest import make_song
from dancejax.motion import bvh, skeleton
from dancejax.audio import stft
from dancejax.dancing import sampling
from shared import export_random_model

pytestmark = pytest.mark.skipif(shutil.which("blender") is None,
                                reason="blender is not installed (apt-get install blender): "
                                       "the Blender import test cannot run")

REPO = Path(__file__).resolve().parents[2]
CORPUS_CLIP = REPO / "data" / "salsa" / "motion" / "cmu60_01.bvh.gz"  # 43 CMU joints
FIXTURE_CLIP = Path(__file__).parents[1] / "data" / "cmu_style.bvh.gz"

IMPORT_SCRIPT = r'''
import builtins, json, sys

_open = builtins.open

def _open_without_U(file, mode="r", *args, **kwargs):
    # Blender 3.4's import_bvh opens files with mode "rU", removed in Python 3.11.
    if isinstance(mode, str):
        mode = mode.replace("U", "")
    return _open(file, mode, *args, **kwargs)

builtins.open = _open_without_U

import bpy

for path in sys.argv[sys.argv.index("--") + 1:]:
    bpy.ops.import_anim.bvh(filepath=path, update_scene_fps=True)
    obj = bpy.context.active_object
    start, end = obj.animation_data.action.frame_range
    print("DANCEJAX " + json.dumps({
        "path": path, "type": obj.type, "bones": [b.name for b in obj.data.bones],
        "frames": int(round(end - start)) + 1,
        "fps": bpy.context.scene.render.fps / bpy.context.scene.render.fps_base}))
'''


def test_blender_imports_sampled_bvh(tmp_path):
    clip = CORPUS_CLIP if CORPUS_CLIP.exists() else FIXTURE_CLIP
    motion = bvh.read(clip)
    skel = skeleton.Skeleton.from_motion(motion)
    root, quats = skeleton.motion_to_pose(motion)
    model = export_random_model(tmp_path / "model", skel, quats[-1], root[-1])
    song = tmp_path / "song.wav"
    make_song(song, 2.0, seed=4)
    outs = [tmp_path / "d30.bvh", tmp_path / "d120.bvh"]
    for out, fps in zip(outs, (30, 120)):
        sampling.sample(model, [song], [out], fps=fps, log=lambda s: None)
    script = tmp_path / "import_bvh.py"
    script.write_text(IMPORT_SCRIPT)
    r = subprocess.run(["blender", "-b", "--factory-startup", "--python-exit-code", "1",
                        "--python", str(script), "--", *map(str, outs)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    results = [json.loads(line.split(" ", 1)[1]) for line in r.stdout.splitlines()
               if line.startswith("DANCEJAX ")]
    assert len(results) == 2, r.stdout[-2000:]
    frames = stft.num_frames(32000)  # 2 s at 16 kHz -> 60 frames at 30 fps
    for result, fps, expected in zip(results, (30, 120), (frames, 4 * frames)):
        assert result["type"] == "ARMATURE"
        assert result["bones"] == list(skel.names)
        assert result["frames"] == expected
        assert result["fps"] == pytest.approx(fps)
    assert np.isfinite(bvh.read(outs[0]).values).all()
