"""Precision of generation (dancejax.nn.precision): what ``auto`` picks per path and why, the
DANCEJAX_PRECISION switch, bf16 products that leave the parameters alone and touch only the
audio encoder's first layer, and the quality guard on the bundled model."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest
from shared import export_random_model, sample_main, tiny_skeleton

from dancejax.audio import stft as stft_lib, music_features
from dancejax.nn import checkpoint, precision
from dancejax.dancing import generate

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
    assert precision.resolve("auto", environ={}, **detect) == want
    assert precision.resolve("auto", path="batch", environ={}, **detect) == want
    # one frame per call: f32 on every device, bf16 units or not
    assert precision.resolve("auto", path="live", environ={}, **detect) == (
        "f32", "auto, live: one frame per call, where bf16 is slower")


def test_asked_precision_and_bad_names():
    assert precision.resolve("f32") == ("f32", "asked for")
    assert precision.resolve("bf16", platform="cpu", cpu_flags=frozenset()) == ("bf16",
                                                                                "asked for")
    with pytest.raises(ValueError, match="precision must be one of"):
        precision.resolve("fp8")
    with pytest.raises(ValueError, match="path must be one of batch, live"):
        precision.resolve("auto", path="offline")
    assert precision.resolve("auto")[0] in ("f32", "bf16")  # this machine, detected


@pytest.mark.parametrize("path", precision.PATHS)
def test_the_environment_decides_what_auto_means(path):
    native = dict(platform="cpu", cpu_flags=frozenset({"avx512_bf16"}))
    none = dict(platform="cpu", cpu_flags=frozenset({"avx2"}))
    for value in ("f32", "bf16", " bf16 "):
        env = {precision.ENV: value}
        want = (value.strip(), f"auto: DANCEJAX_PRECISION={value.strip()}")
        assert precision.forced(env) == value.strip()
        assert precision.resolve("auto", path=path, environ=env, **native) == want
        assert precision.resolve("auto", path=path, environ=env, **none) == want
        # a precision asked for by name is never overridden
        assert precision.resolve("f32", path=path, environ=env) == ("f32", "asked for")
    for value in ("", "auto"):  # unset: detection
        assert precision.forced({precision.ENV: value}) is None
        assert precision.resolve("auto", path=path, environ={precision.ENV: value},
                                 **none)[0] == "f32"
    with pytest.raises(ValueError, match="DANCEJAX_PRECISION must be one of auto, f32, "
                                         "bf16, got 'fp8'"):
        precision.resolve("auto", path=path, environ={precision.ENV: "fp8"})
    assert precision.resolve("bf16", environ={precision.ENV: "fp8"}) == ("bf16", "asked for")


def test_bf16_products_keep_f32_parameters_and_a_close_dance(tmp_path):
    skel, root_pos, pose = tiny_skeleton()
    loaded = checkpoint.Bundle.load(export_random_model(tmp_path / "m", skel, pose, root_pos))
    feats = [np.random.default_rng(0).uniform(0, 5, (70, stft_lib.FEATURE_DIM))]
    before = jax.tree.map(np.array, loaded.params)
    g16 = precision.graphdef_for(loaded.graphdef, loaded.params, "bf16")
    assert precision.graphdef_for(loaded.graphdef, loaded.params, "f32") is loaded.graphdef
    # bf16 goes to the audio encoder's first product only (dancejax/nn/precision.py: why)
    from flax import nnx

    from dancejax.nn import cell

    net = cell.merge(g16, loaded.params)
    bf16 = [path for path, node in nnx.iter_graph(net)
            if isinstance(node, nnx.Linear) and node.dtype is not None]
    assert bf16 == [("encoder", 0)] and net.encoder[0].preferred_element_type == np.float32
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


def test_the_environment_switch_in_sample(tmp_path, monkeypatch, capsys):
    """DANCEJAX_PRECISION decides what sample.py's default (auto) means; a bad value is one
    line and exit 2, before any work."""
    skel, root_pos, pose = tiny_skeleton()
    model = export_random_model(tmp_path / "m", skel, pose, root_pos)
    from conftest import make_song

    song = tmp_path / "s.wav"
    make_song(song, 2.0, seed=0)
    main = sample_main()
    for value, want in (("f32", "precision: f32 (auto: DANCEJAX_PRECISION=f32)"),
                        ("fp16", "error: DANCEJAX_PRECISION must be one of auto, f32, bf16, "
                                 "got 'fp16'")):
        monkeypatch.setenv(precision.ENV, value)
        out = tmp_path / f"{value}.bvh"
        code = main(["--checkpoint", str(model), "--audio", str(song), "--out", str(out),
                     "--genre", "salsa"] + ["--debug"] * (value == "f32"))
        got = capsys.readouterr()
        assert want in got.out + got.err, got
        assert (code == 0) == out.exists() == (value == "f32") and code in (0, 2)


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
    assert "cli.console()" in (REPO / "dancejax" / "__main__.py").read_text()
    assert "program(" in (REPO / "dancejax" / "apps" / "cli.py").read_text()  # console()
