"""python -m dancejax convert: BVH <-> binary glTF, and BVH copies (de)compressed."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dancejax.motion import bvh, skeleton
from dancejax.formats import gltf
from dancejax.apps import convert

REPO = Path(__file__).resolve().parents[2]
CORPUS_CLIP = REPO / "data" / "salsa" / "motion" / "cmu60_01.bvh.gz"


@pytest.fixture(scope="module")
def src(tmp_path_factory) -> Path:
    if not CORPUS_CLIP.exists():
        pytest.skip("the bundled corpus (data/salsa) is not here")
    motion = bvh.read(CORPUS_CLIP)
    short = dataclasses.replace(motion, values=motion.values[:120])
    return bvh.write(short, tmp_path_factory.mktemp("src") / "clip.bvh.gz")


def test_bvh_to_glb_and_back(src, tmp_path, capsys):
    glb = tmp_path / "clip.glb"
    assert convert.main([str(src), str(glb)]) == 0
    assert f"wrote {glb}" in capsys.readouterr().out
    motion = bvh.read(src)
    np.testing.assert_allclose(gltf.read_positions(glb),
                               skeleton.motion_positions(motion) * gltf.UNIT_SCALE, atol=2e-3)
    back = tmp_path / "back.bvh"
    assert convert.main([str(glb), str(back)]) == 0
    again = bvh.read(back)
    assert again.names == motion.names and again.channels == motion.channels
    np.testing.assert_allclose(skeleton.motion_positions(again),
                               skeleton.motion_positions(motion), atol=0.02)


def test_bvh_copies_compress_as_named(src, tmp_path):
    plain, packed = tmp_path / "a.bvh", tmp_path / "b.BVH.GZ"
    convert.convert(src, plain)
    convert.convert(plain, packed)
    assert plain.read_bytes()[:9] == b"HIERARCHY" and packed.read_bytes()[:2] == b"\x1f\x8b"
    assert bvh.read(packed).allclose(bvh.read(src), rtol=0, atol=0)  # exact copies


def test_overwrite_and_unknown_types_are_one_line_before_any_work(src, tmp_path, capsys):
    out = tmp_path / "c.glb"
    assert convert.main([str(src), str(out)]) == 0
    assert convert.main([str(src), str(out)]) == 2
    assert "c.glb" in capsys.readouterr().err
    assert convert.main([str(src), str(out), "--overwrite"]) == 0
    capsys.readouterr()
    # The output's type is checked before the input is even read (it does not exist).
    for argv, word in (([str(tmp_path / "missing.bvh"), str(tmp_path / "x.fbx")], "x.fbx"),
                       ([str(tmp_path / "y.txt"), str(tmp_path / "y.glb")], "y.txt"),
                       ([str(tmp_path / "missing.bvh"), str(tmp_path / "z.glb")], "missing")):
        assert convert.main(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: ") and err.count("\n") == 1 and word in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.glb"]


def test_python_m_convert(src, tmp_path):
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    r = subprocess.run([sys.executable, "-m", "dancejax", "convert", str(src),
                        str(tmp_path / "d.obj")], capture_output=True, text=True,
                       check=False, timeout=120, cwd=REPO, env=env)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "d.obj" in r.stderr, r.stderr
    assert [p.name for p in tmp_path.iterdir()] in ([], ["default-cache"])  # its jax cache
