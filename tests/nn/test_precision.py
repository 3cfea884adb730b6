"""Precision of generation (dancejax.nn.precision): what ``auto`` picks and why, bf16 products
that leave the parameters alone, and the quality guard on the bundled model."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest
from shared import export_random_model, tiny_skeleton

from dancejax.audio import stft as stft_lib, music_features
from dancejax.nn import checkpoint, precision
from dancejax.dance import generate

REPO = Path(__file__).resolve().parents[2]
MODEL = REPO / "dancejax" / "models" / "default"
SONG = REPO / "data" / "salsa" / "music" / "kmacleod_Cuban_Sandwich.ogg"  # 195 s


@pytest.mark.parametrize("detect, want", [
    (dict(platform="cpu", cpu_flags=frozenset({"avx512f", "amx_bf16", "amx_tile"})),
     ("bf16", "auto: AMX-BF16")),
    (dict(platform="cpu", cpu_flags=frozenset({"avx512f", "avx512_bf16"})),
     ("bf16", "auto: AVX512-BF16")),
    (dict(platform="cpu", cpu_flags=frozenset({"avx2", "avx512f"})),
     ("f32", "auto: no native bf16 matrix units here")),
    (dict(platform="gpu", compute_capability="9.0"),
     ("bf16", "auto: bf16 tensor cores (compute capability 9.0)")),
    (dict(platform="gpu", compute_capability="7.5"),
     ("f32", "auto: no native bf16 matrix units here")),
    (dict(platform="tpu"), ("bf16", "auto: TPU matrix units (bf16 native)")),
])
def test_auto_picks_bf16_only_on_native_bf16_hardware(detect, want):
    assert precision.resolve("auto", **detect) == want


def test_asked_precision_and_bad_names():
    assert precision.resolve("f32") == ("f32", "asked for")
    assert precision.resolve("bf16", platform="cpu", cpu_flags=frozenset()) == ("bf16",
                                                                                "asked for")
    with pytest.raises(ValueError, match="precision must be one of"):
        precision.resolve("fp8")
    assert precision.resolve("auto")[0] in ("f32", "bf16")  # this machine, detected


def test_bf16_products_keep_f32_parameters_and_a_close_dance(tmp_path):
    skel, root_pos, pose = tiny_skeleton()
    loaded = checkpoint.Bundle.load(export_random_model(tmp_path / "m", skel, pose, root_pos))
    feats = [np.random.default_rng(0).uniform(0, 5, (70, stft_lib.FEATURE_DIM))]
    before = jax.tree.map(np.array, loaded.params)
    g16 = precision.graphdef_for(loaded.graphdef, loaded.params, "bf16")
    assert precision.graphdef_for(loaded.graphdef, loaded.params, "f32") is loaded.graphdef
    ref = generate.generate_poses(loaded, feats)[0]
    got = generate.generate_poses(loaded, feats, graphdef=g16)[0]
    jax.tree.map(np.testing.assert_array_equal, before, jax.tree.map(np.array, loaded.params))
    assert all(x.dtype == np.float32 for x in jax.tree.leaves(loaded.params))
    assert got.dtype == np.float32 and not np.array_equal(got, ref)  # bf16 really ran
    np.testing.assert_allclose(np.linalg.norm(got, axis=-1), 1.0, atol=1e-5)
    with pytest.raises(ValueError, match="'f32' or 'bf16'"):
        precision.graphdef_for(loaded.graphdef, loaded.params, "auto")


def test_bf16_guard_on_the_bundled_model():
    """The issue's guard: over a 3-minute song the bundled model's bf16 dance stays within
    0.1 degrees mean and 1.5 degrees max of its f32 dance (every joint, every frame)."""
    loaded = checkpoint.Bundle.load(MODEL)
    feats = [music_features.feature_stream(SONG, loaded.fps, np.float16,
                                           loaded.config.audio_features)[0:180 * 30]]
    ref = generate.generate_poses(loaded, feats)[0]
    got = generate.generate_poses(
        loaded, feats, graphdef=precision.graphdef_for(loaded.graphdef, loaded.params,
                                                       "bf16"))[0]
    dot = np.abs(np.sum(ref.astype(np.float64) * got, axis=-1)).clip(0.0, 1.0)
    angle = np.degrees(2.0 * np.arccos(dot))  # (T, J)
    assert angle.shape == (5400, loaded.config.num_joints)
    assert angle.mean() < 0.1 and angle.max() < 1.5, (angle.mean(), angle.max())


def test_sample_precision_flag(tmp_path):
    skel, root_pos, pose = tiny_skeleton()
    model = export_random_model(tmp_path / "m", skel, pose, root_pos)
    from conftest import make_song

    song = tmp_path / "s.wav"
    make_song(song, 2.0, seed=0)
    out = tmp_path / "d.bvh"
    r = subprocess.run([sys.executable, str(REPO / "sample.py"), "--checkpoint", str(model),
                        "--audio", str(song), "--out", str(out), "--genre", "salsa",
                        "--precision", "bf16", "--debug"],
                       capture_output=True, text=True, cwd=str(REPO))
    assert r.returncode == 0, r.stderr
    assert "precision: bf16 (asked for)" in r.stdout and out.exists()
    r = subprocess.run([sys.executable, str(REPO / "sample.py"), "--checkpoint", str(model),
                        "--audio", str(song), "--out", str(tmp_path / "e.bvh"),
                        "--precision", "fp8"], capture_output=True, text=True, cwd=str(REPO))
    assert r.returncode == 2 and "fp8" in r.stderr and not (tmp_path / "e.bvh").exists()


def test_every_entry_point_keeps_compiled_programs(tmp_path):
    """``entry.program`` (the ``__main__`` of train.py, sample.py and every
    ``python -m dancejax COMMAND``) turns the persistent compilation cache on, in
    ``$DANCEJAX_CACHE/jax``, before running; ``main()`` alone does not."""
    code = ("import jax, sys; from dancejax.core import entry; "
            "print(jax.config.jax_compilation_cache_dir); "
            "entry.program(lambda: print(jax.config.jax_compilation_cache_dir) or 0)")
    env = {k: v for k, v in __import__("os").environ.items()
           if k != "JAX_COMPILATION_CACHE_DIR"}
    env["DANCEJAX_CACHE"] = str(tmp_path)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr
    before, after = r.stdout.split()
    assert before == "None" and after == str(tmp_path / "jax")
    for script in (REPO / "train.py", REPO / "sample.py"):
        assert "entry.program(main)" in script.read_text()
    for module in ("corpus/summary", "apps/convert", "training/export", "apps/view",
                   "apps/live", "apps/retarget", "evaluate/__main__"):
        assert "entry.program(main)" in (REPO / "dancejax" / f"{module}.py").read_text()
    assert "entry.program(" in (REPO / "dancejax" / "__main__.py").read_text()
