"""Sampling: checkpoint loading, batched and chunked generation, the filter, frame counts,
output files and the one-line errors of sample.py.

The models here are freshly initialised tiny ones (exported or saved like a training run),
not trained: every property tested holds for any parameters, and this keeps the module
fast.
"""

from __future__ import annotations

import importlib.util
import json
import math
import re
import subprocess
import sys
from fractions import Fraction
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.signal
import soundfile as sf

from conftest import AGREEMENT, in_test_precision, make_bvh_text, make_song, precision_under_test
from dancejax import audio, bvh, checkpoint, data, post, quat, sample_lib, skeleton, train_lib
from dancejax import generate as generation
from dancejax import model as model_lib
from dancejax.checkpoint import Bundle
from dancejax.config import get_config
from dancejax.model import generate

REPO = Path(__file__).resolve().parents[1]
GENRES = ("indian", "salsa")


def tiny_skeleton() -> tuple[skeleton.Skeleton, np.ndarray, np.ndarray]:
    """The conftest corpus skeleton (4 joints, CRLF, ZYX root, ZXY others), a root
    position and a pose to seed from."""
    motion = bvh.parse(make_bvh_text(8, seed=3))
    root, quats = skeleton.motion_to_pose(motion)
    return skeleton.Skeleton.from_motion(motion), root[1], quats[1]


def make_bundle(skel, config, seed_pose, root_mean, genres=GENRES, params=None) -> Bundle:
    a = config.audio_dim
    stats = data.Stats(audio_mean=np.full(a, 1.0, np.float32),
                       audio_std=np.full(a, 2.0, np.float32),
                       root_mean=np.asarray(root_mean, np.float32),
                       root_std=np.ones(3, np.float32),
                       seed_poses=np.stack([seed_pose] * len(genres)).astype(np.float32))
    return Bundle(config=config, skeleton=skel, stats=stats, genres=tuple(genres),
                  info={"note": "test"}, params=params)


def export_random_model(path: Path, skel, seed_pose, root_mean, *, init_seed: int = 0,
                        params_config=None, genres=GENRES, **overrides) -> Path:
    """An exported tiny model of ``skel`` with random parameters (of ``params_config``, to
    make a checkpoint whose arrays disagree with its meta)."""
    config = get_config("tiny", num_joints=skel.num_joints, num_genres=len(genres),
                        audio_dim=audio.FEATURE_DIM, **overrides)
    _, params = model_lib.init(params_config or config, jax.random.key(init_seed))
    return make_bundle(skel, config, seed_pose, root_mean, genres, params).save(path)


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    """An exported model, the same saved as a training workdir, and one with a genre
    embedding."""
    root = tmp_path_factory.mktemp("models")
    skel, root_pos, pose = tiny_skeleton()
    plain = export_random_model(root / "plain", skel, pose, root_pos)
    config = get_config("tiny", num_joints=skel.num_joints, num_genres=2,
                        audio_dim=audio.FEATURE_DIM)
    _, state = train_lib.create_state(config, jax.random.key(0))
    with checkpoint.Checkpointer(root / "workdir") as ckpt:
        ckpt.save(3, state, make_bundle(skel, config, pose, root_pos).meta())
    genre = export_random_model(root / "genre", skel, pose, root_pos, init_seed=1,
                                genre_embedding=4)
    return {"plain": plain, "workdir": root / "workdir", "genre": genre}


@pytest.fixture(scope="module")
def loaded(models):
    return Bundle.load(models["plain"])


@pytest.fixture(scope="module")
def loaded_genre(models):
    return Bundle.load(models["genre"])


@pytest.fixture(scope="module")
def songs(tmp_path_factory):
    """wav songs of 1.0, 2.5 and 3.3 s (22.05 kHz, so resampled to 16 kHz)."""
    root = tmp_path_factory.mktemp("songs")
    out = {}
    for i, seconds in enumerate((1.0, 2.5, 3.3)):
        out[seconds] = root / f"song{i}.wav"
        make_song(out[seconds], seconds, seed=i)
    return out


def expected_frames(path: Path, fps: int = 30) -> int:
    """floor(duration * fps) in exact arithmetic (3.3 * 30 is 98.99999... in floats)."""
    info = sf.info(str(path))
    return math.floor(Fraction(info.frames, info.samplerate) * fps)


def random_features(rng, frames: int) -> np.ndarray:
    return rng.gamma(1.0, 3.0, size=(frames, audio.FEATURE_DIM)).astype(np.float16)


# ----------------------------------------------------------------------------------------
# Loading


def test_load_model_export_and_workdir(models, loaded):
    assert loaded.skeleton.names == ("Hips", "Spine", "Head", "LeftLeg")
    assert loaded.genres == GENRES and not loaded.has_genre_embedding
    _, fresh = model_lib.init(loaded.config, jax.random.key(0))
    assert jax.tree.structure(loaded.params) == jax.tree.structure(fresh)
    assert checkpoint.params_digest(jax.device_get(loaded.params)) == \
        checkpoint.params_digest(jax.device_get(fresh))
    from_run = Bundle.load(models["workdir"])  # full training state, latest epoch
    assert from_run.info == {"note": "test"}
    assert checkpoint.params_digest(jax.device_get(from_run.params)) == \
        checkpoint.params_digest(jax.device_get(fresh))
    # the step folder and the checkpoints folder mean the same checkpoint
    for p in (models["workdir"] / "checkpoints", models["workdir"] / "checkpoints" / "3"):
        assert Bundle.load(p).config == from_run.config


def test_load_model_rejects_another_skeleton(tmp_path):
    skel, root_pos, pose = tiny_skeleton()
    # meta of a 4-joint skeleton, arrays of a 3-joint model
    other = get_config("tiny", num_joints=3, num_genres=2, audio_dim=audio.FEATURE_DIM)
    path = export_random_model(tmp_path / "m", skel, pose, root_pos, params_config=other)
    with pytest.raises(checkpoint.CheckpointError,
                       match=r"m: parameter \S+ has shape .* another model or skeleton"):
        Bundle.load(path)
    # a skeleton that disagrees with the config's joint count (a meta edited by hand)
    five = export_random_model(tmp_path / "five", skel, pose, root_pos)
    meta_file = five / "meta" / "meta.json"
    meta = json.loads(meta_file.read_text())
    meta["config"]["num_joints"] = 5
    meta_file.write_text(json.dumps(meta))
    with pytest.raises(checkpoint.CheckpointError, match="skeleton has 4 joints but its model "
                                                         "was built for 5"):
        Bundle.load(five)
    with pytest.raises(checkpoint.CheckpointError, match="no such file"):
        Bundle.load(tmp_path / "missing")


# ----------------------------------------------------------------------------------------
# Generation


def test_batching_equals_each_song_alone(loaded, loaded_genre):
    rng = np.random.default_rng(0)
    feats = [random_features(rng, n) for n in (23, 40, 7)]
    tol = 2 * AGREEMENT[precision_under_test()]
    for model, genres in ((loaded, [0, 0, 0]), (loaded_genre, [1, 0, 1])):
        g16 = in_test_precision(model.graphdef, model.params)
        together = generation.generate_poses(model, feats, genre_ids=genres, chunk_size=16,
                                             graphdef=g16)
        for f, g, q in zip(feats, genres, together):
            alone = generation.generate_poses(model, [f], genre_ids=[g], chunk_size=16,
                                              graphdef=g16)[0]
            assert q.shape == (len(f), 4, 4)
            np.testing.assert_allclose(q, alone, atol=tol)
            np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-5)
    # the genre embedding changes the dance
    a, b = (generation.generate_poses(loaded_genre, feats[:1], genre_ids=[g])[0]
            for g in (0, 1))
    assert not np.allclose(a, b, atol=1e-3)


@pytest.mark.parametrize("which", ["plain", "genre"])
def test_chunked_generation_equals_one_scan(which, loaded, loaded_genre):
    model = loaded if which == "plain" else loaded_genre
    rng = np.random.default_rng(1)
    feats = random_features(rng, 150)
    genre = 1
    g16 = in_test_precision(model.graphdef, model.params)
    reference = generate(g16, model.params,
                         [data.normalize_audio(feats, model.stats)],
                         jnp.asarray(model.stats.seed_poses[genre][None]),
                         genre=jnp.asarray([genre], jnp.int32))[0].poses
    tol = 2 * AGREEMENT[precision_under_test()]
    for chunk in ((1, 7, 1024) if which == "plain" else (7,)):
        got = generation.generate_poses(model, [feats], genre_ids=[genre], chunk_size=chunk,
                                        graphdef=g16)[0]
        np.testing.assert_allclose(got, np.asarray(reference), atol=tol, err_msg=str(chunk))


def test_one_compiled_chunk_shape_for_every_length(loaded):
    rng = np.random.default_rng(2)
    generation.generate_poses(loaded, [random_features(rng, 5)], chunk_size=32)
    before = model_lib.unroll_chunk_jit._cache_size()
    for n in (1, 31, 33, 100):
        out = generation.generate_poses(loaded, [random_features(rng, n)], chunk_size=32)
        assert out[0].shape == (n, 4, 4)
    assert model_lib.unroll_chunk_jit._cache_size() == before


def test_seed_picks_the_seed_pose(loaded):
    stored = loaded.stats.seed_poses[1]
    np.testing.assert_array_equal(generation.seed_pose(loaded, 1, 0), stored)
    jittered = generation.seed_pose(loaded, 1, 7)
    np.testing.assert_array_equal(jittered, generation.seed_pose(loaded, 1, 7))
    angle = np.degrees(np.asarray(quat.geodesic_angle(jittered, stored)))
    assert np.all(angle > 0.01) and np.all(angle < 20)
    feats = [random_features(np.random.default_rng(3), 20)]
    a, b = (generation.generate_poses(loaded, feats, seed=s)[0] for s in (0, 7))
    assert not np.allclose(a, b)
    np.testing.assert_array_equal(a, generation.generate_poses(loaded, feats, seed=0)[0])


def test_generate_poses_bad_input(loaded):
    with pytest.raises(ValueError, match="expected"):
        generation.generate_poses(loaded, [np.zeros((4, 10))])
    with pytest.raises(ValueError, match="genre_ids"):
        generation.generate_poses(loaded, [np.zeros((4, audio.FEATURE_DIM))], genre_ids=[2])
    with pytest.raises(ValueError, match="chunk_size"):
        generation.generate_poses(loaded, [np.zeros((4, audio.FEATURE_DIM))], chunk_size=0)


def test_frozen_after():
    t = np.arange(300) / 30
    moving = np.asarray(quat.from_euler(np.stack([40 * np.sin(2 * t), 0 * t, 0 * t], -1),
                                        "ZXY"))[:, None]
    assert sample_lib.frozen_after(moving, 30) is None
    stops = moving.copy()
    stops[90:] = stops[90]  # still from 3 s on (the 1-s moving average blurs it a little)
    assert sample_lib.frozen_after(stops, 30) == pytest.approx(3.0, abs=0.6)


# ----------------------------------------------------------------------------------------
# The filter and Euler continuity


def test_lowpass_step_response_is_zero_phase_butterworth():
    x = np.zeros((90, 1))
    x[45:] = 1.0
    y = sample_lib.lowpass(x, 30.0, cutoff=6.0, order=2)[:, 0]
    # exactly scipy's zero-phase Butterworth of that order
    b, a = scipy.signal.butter(2, 6.0, fs=30.0)
    np.testing.assert_allclose(y, scipy.signal.filtfilt(b, a, x[:, 0], padlen=15), atol=1e-9)
    # zero phase: symmetric about the step, half way at the step
    np.testing.assert_allclose(y[45:] - 1.0, -y[:45][::-1], atol=1e-9)
    assert 0.0 < y[44] < 0.5 < y[45] < 1.0
    # smooth: no steps left, the overshoot of order 2 only, settled far from the step
    assert np.max(np.abs(np.diff(y))) < 0.45  # a 1.0 step spread over several frames
    overshoot = y.max() - 1.0
    assert 0.0 <= overshoot < 0.06
    np.testing.assert_allclose(y[:30], 0.0, atol=1e-3)
    np.testing.assert_allclose(y[-30:], 1.0, atol=1e-3)
    # a higher order cuts sharper and rings more; a lower cutoff smooths more
    y4 = sample_lib.lowpass(x, 30.0, cutoff=6.0, order=4)[:, 0]
    assert y4.max() - 1.0 > overshoot
    assert np.max(np.diff(sample_lib.lowpass(x, 30.0, cutoff=2.0)[:, 0])) < np.max(np.diff(y))


def test_lowpass_off_short_clips_and_bad_settings():
    x = np.random.default_rng(0).normal(size=(50, 3))
    np.testing.assert_array_equal(sample_lib.lowpass(x, 30.0, cutoff=0.0), x)
    np.testing.assert_array_equal(sample_lib.lowpass(x, 30.0, cutoff=6.0, order=0), x)
    for n in (1, 2, 3, 10):  # shorter than sosfiltfilt's default padding
        y = sample_lib.lowpass(x[:n], 30.0)
        assert y.shape == (n, 3) and np.all(np.isfinite(y))
    np.testing.assert_allclose(sample_lib.lowpass(np.full((5, 2), 7.0), 30.0), 7.0)
    with pytest.raises(sample_lib.SampleError, match="below half the frame rate"):
        sample_lib.lowpass(x, 30.0, cutoff=15.0)
    with pytest.raises(sample_lib.SampleError, match="cutoff"):
        sample_lib.check_filter(30.0, 2, -1.0)
    with pytest.raises(sample_lib.SampleError, match="order"):
        sample_lib.check_filter(30.0, -1, 6.0)


def _joint_quats(loaded, joint: int, angles: np.ndarray, order: str) -> np.ndarray:
    q = np.zeros((len(angles), loaded.skeleton.num_joints, 4), np.float32)
    q[..., 0] = 1.0
    q[:, joint] = np.asarray(quat.from_euler(angles.astype(np.float32), order))
    return q


@pytest.mark.parametrize("case", ["through 180 deg", "through gimbal lock"])
def test_no_jumps_in_euler_after_filtering(loaded, case):
    n = 60
    ramp = np.linspace(0.0, 1.0, n)
    if case == "through 180 deg":  # Hips (ZYX): its Z angle from 150 to 210 degrees
        joint, order = 0, "ZYX"
        angles = np.stack([150 + 60 * ramp, 10 + 0 * ramp, -20 + 0 * ramp], -1)
    else:  # Spine (ZXY): its middle (X) angle from 60 to 120 degrees, through 90
        joint, order = 1, "ZXY"
        angles = np.stack([20 + 0 * ramp, 60 + 60 * ramp, 30 + 0 * ramp], -1)
    q = _joint_quats(loaded, joint, angles, order)
    motion = sample_lib.to_motion(loaded, q)  # 6 Hz, order 2
    cols = [loaded.skeleton.channel_slices[joint].start + i
            for i, c in enumerate(loaded.skeleton.channels[joint]) if c.endswith("rotation")]
    got = motion.values[:, cols]
    assert np.max(np.abs(np.diff(got, axis=0))) < 1.5  # 1 degree per frame, no jumps
    # a linear ramp passes a zero-phase low-pass unchanged: the very same rotations
    back = np.asarray(quat.from_euler(got.astype(np.float32), order))
    angle = np.degrees(np.asarray(quat.geodesic_angle(back, q[:, joint])))
    assert angle.max() < 0.05
    # and the values are the ramp itself (up to whole turns)
    np.testing.assert_allclose(post._wrap(got - angles), 0.0, atol=0.05)


def test_to_motion_frames_root_and_fps(loaded):
    rng = np.random.default_rng(4)
    q = generation.generate_poses(loaded, [random_features(rng, 31)])[0]
    m30 = sample_lib.to_motion(loaded, q)
    assert m30.num_frames == 31 and m30.frame_time == pytest.approx(1 / 30)
    assert m30.names == loaded.skeleton.names and m30.channels == loaded.skeleton.channels
    root_cols = [m30.channels[0].index(c) for c in ("Xposition", "Yposition", "Zposition")]
    np.testing.assert_allclose(m30.values[:, root_cols],
                               np.repeat(loaded.stats.root_mean[None], 31, 0), atol=1e-6)
    m120 = sample_lib.to_motion(loaded, q, fps_out=120)
    assert m120.num_frames == 4 * 31 and m120.frame_time == pytest.approx(1 / 120)
    # every 4th frame of the 120 fps clip is (close to) the 30 fps clip
    _, q30 = skeleton.motion_to_pose(m30)
    _, q120 = skeleton.motion_to_pose(m120)
    angle = np.degrees(np.asarray(quat.geodesic_angle(q120[::4], q30)))
    assert np.median(angle) < 2.0
    raw = sample_lib.to_motion(loaded, q, cutoff=0)  # unfiltered: the model's own rotations
    _, qr = skeleton.motion_to_pose(raw)
    assert np.degrees(np.asarray(quat.geodesic_angle(qr, q))).max() < 0.05
    assert sample_lib.to_motion(loaded, q[:1]).num_frames == 1


# ----------------------------------------------------------------------------------------
# sample(): files


def test_sample_frame_counts_batched(models, songs, tmp_path):
    outs = sample_lib.out_paths_for(list(songs.values()), tmp_path / "out")
    lines = []
    written = sample_lib.sample(models["plain"], list(songs.values()), outs, log=lines.append)
    assert written == outs
    for (seconds, song), out in zip(songs.items(), outs):
        motion = bvh.read(out)
        assert motion.num_frames == expected_frames(song), seconds
        assert motion.num_frames == math.floor(seconds * 30 + 1e-9)
        assert motion.frame_time == pytest.approx(1 / 30)
        assert motion.names == ("Hips", "Spine", "Head", "LeftLeg")
    assert sum(line.startswith("wrote") for line in lines) == 3
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == [p.name for p in outs]
    # each song alone gives the same dance as in the batch
    alone = sample_lib.sample(models["plain"], [songs[2.5]], [tmp_path / "alone.bvh"],
                              log=lambda s: None)
    np.testing.assert_allclose(bvh.read(alone[0]).values, bvh.read(outs[1]).values, atol=1e-3)


def test_sample_120_fps_plot_video_and_page(models, songs, tmp_path):
    from dancejax import video

    out = tmp_path / "dance.bvh.gz"
    written = sample_lib.sample(models["plain"], [songs[1.0]], [out], fps=120, plot=True,
                                video=True, view=True, log=lambda s: None)
    suffix = ".mp4" if video.available() else ".gif"
    assert [p.name for p in written] == ["dance.bvh.gz", "dance.png", "dance" + suffix,
                                         "dance.html"]
    motion = bvh.read(out)
    assert motion.num_frames == 4 * 30 and motion.frame_time == pytest.approx(1 / 120)
    assert written[1].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert written[2].stat().st_size > 1000
    import base64

    html = written[3].read_text()  # the song inside, as it is: the page plays offline
    assert 'id="dance-audio" data-mime="audio/wav">' + base64.b64encode(
        songs[1.0].read_bytes()).decode("ascii") in html and "https://" not in html
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp files


def test_glb_out_and_an_unknown_type_is_refused_before_any_work(models, songs, tmp_path,
                                                                capsys):
    from dancejax import gltf

    main = _sample_main()
    out = tmp_path / "dance.glb"
    assert main(["--checkpoint", str(models["plain"]), "--audio", str(songs[1.0]), "--out",
                 str(out)]) == 0
    bvh_twin = tmp_path / "dance.bvh"
    assert main(["--checkpoint", str(models["plain"]), "--audio", str(songs[1.0]), "--out",
                 str(bvh_twin)]) == 0
    pos = gltf.read_positions(out)  # metres: the glb's top node scales by 0.01
    want = skeleton.motion_positions(bvh.read(bvh_twin)) * gltf.UNIT_SCALE
    assert pos.shape == want.shape == (30, 4, 3)
    np.testing.assert_allclose(pos, want, atol=1e-3 * np.ptp(want[..., 1]) + 1e-5)
    capsys.readouterr()
    for name in ("dance.mp4", "dance.txt"):
        assert main(["--checkpoint", str(models["plain"]), "--audio", str(songs[1.0]),
                     "--out", str(tmp_path / name)]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and name in err and "unknown output type" in err
        assert not (tmp_path / name).exists()


def test_existing_output_needs_overwrite(models, songs, tmp_path):
    out = tmp_path / "d.bvh"
    out.write_text("keep me")
    with pytest.raises(sample_lib.SampleError, match="exists; pass --overwrite"):
        sample_lib.sample(models["plain"], [songs[1.0]], [out], log=lambda s: None)
    assert out.read_text() == "keep me"
    sample_lib.sample(models["plain"], [songs[1.0]], [out], overwrite=True, log=lambda s: None)
    assert bvh.read(out).num_frames == 30


# ----------------------------------------------------------------------------------------
# sample.py


def _sample_main():
    spec = importlib.util.spec_from_file_location("sample_script", REPO / "sample.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.main


def test_cli_several_songs_to_out_dir(models, songs, tmp_path, capsys):
    out_dir = tmp_path / "dances"
    code = _sample_main()(["--checkpoint", str(models["workdir"]), "--audio", str(songs[1.0]),
                           str(songs[2.5]), "--out-dir", str(out_dir), "--seed", "3",
                           "--plot"])
    assert code == 0, capsys.readouterr().err
    assert sorted(p.name for p in out_dir.iterdir()) == ["song0.bvh", "song0.png",
                                                         "song1.bvh", "song1.png"]
    assert bvh.read(out_dir / "song1.bvh").num_frames == 75
    assert f"wrote {out_dir / 'song0.bvh'}" in capsys.readouterr().out


def _cli_error(argv, capsys) -> str:
    code = _sample_main()(argv)
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.count("\n") == 1 and err.startswith("error: "), err
    return err


def test_cli_errors_are_one_line_and_write_nothing(models, songs, tmp_path, capsys):
    skel, root_pos, pose = tiny_skeleton()
    other = get_config("tiny", num_joints=3, num_genres=2, audio_dim=audio.FEATURE_DIM)
    mismatched = export_random_model(tmp_path / "mismatched", skel, pose, root_pos,
                                     params_config=other)
    not_audio = tmp_path / "notes.wav"
    not_audio.write_text("this is not a song\n")
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    out_dir = tmp_path / "out"
    out = str(out_dir / "d.bvh")
    ok = ["--checkpoint", str(models["genre"]), "--audio", str(songs[1.0])]
    cases = {
        "unreadable audio": (["--checkpoint", str(models["plain"]), "--audio", str(not_audio),
                              "--out", out], "notes.wav"),
        "missing audio": (["--checkpoint", str(models["plain"]), "--audio",
                           str(tmp_path / "nope.mp3"), "--out", out], "nope.mp3"),
        "missing checkpoint": (["--checkpoint", str(tmp_path / "no_model"), "--audio",
                                str(songs[1.0]), "--out", out], "no_model"),
        "another skeleton": (["--checkpoint", str(mismatched), "--audio", str(songs[1.0]),
                              "--out", out], "another model or skeleton"),
        "unknown genre": (ok + ["--genre", "tango", "--out", out],
                          "unknown genre 'tango'; this model knows indian, salsa"),
        "unwritable output": (ok + ["--out", str(blocker / "d.bvh")], "is not a folder"),
        "output is a folder": (ok + ["--out", str(tmp_path)], "is a folder"),
        "bad cutoff": (ok + ["--cutoff", "20", "--out", out], "below half the frame rate"),
        "--out with two songs": (ok + [str(songs[2.5]), "--out", out], "--out-dir"),
    }
    for name, (argv, cause) in cases.items():
        err = _cli_error(argv, capsys)
        assert cause in err, (name, err)
        assert not out_dir.exists(), name
    # an existing output is kept
    out_dir.mkdir()
    Path(out).write_text("keep")
    err = _cli_error(ok + ["--out", out], capsys)
    assert "exists; pass --overwrite" in err and Path(out).read_text() == "keep"
    assert sorted(p.name for p in out_dir.iterdir()) == ["d.bvh"]


def test_cli_subprocess_error_exit_code(tmp_path, songs):
    r = subprocess.run([sys.executable, str(REPO / "sample.py"), "--checkpoint",
                        str(tmp_path / "none"), "--audio", str(songs[1.0]), "--out",
                        str(tmp_path / "x.bvh")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "none: no such file" in r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "x.bvh").exists()


def test_cli_genre_note_and_default_checkpoint(models, songs, tmp_path, capsys):
    main = _sample_main()
    code = main(["--checkpoint", str(models["genre"]), "--audio", str(songs[1.0]),
                 "--out", str(tmp_path / "g.bvh"), "--genre", "SALSA"])
    assert code == 0
    assert bvh.read(tmp_path / "g.bvh").num_frames == 30
    code = main(["--checkpoint", str(models["genre"]), "--audio", str(songs[1.0]),
                 "--out", str(tmp_path / "h.bvh")])
    assert code == 0 and ("note: no --genre given and this model has no music-genre recognizer; "
                          "dancing 'indian'") in capsys.readouterr().out
    # no --checkpoint: the bundled model, the package's own copy (not a path from the folder
    # the command runs in; tests/test_wheel.py runs it from an installed wheel)
    import argparse

    from dancejax import cli

    p = argparse.ArgumentParser()
    cli.add_sample_arguments(p)
    assert p.parse_args(["song.ogg"]).checkpoint is None
    assert checkpoint.bundled_model() == REPO / "dancejax" / "models" / "default"


def test_dancejax_sample_takes_songs_as_words_and_o(models, songs, tmp_path, capsys):
    """`dancejax sample SONG... -o OUT` (git-style), the same command as sample.py's
    `--audio SONG... --out OUT`: the same file, byte for byte."""
    from dancejax import cli

    words, flags = tmp_path / "words.bvh", tmp_path / "flags.bvh"
    assert cli.main(["sample", str(songs[1.0]), "-o", str(words), "--checkpoint",
                     str(models["genre"]), "--genre", "salsa", "--seed", "2"]) == 0
    assert _sample_main()(["--audio", str(songs[1.0]), "--out", str(flags), "--checkpoint",
                           str(models["genre"]), "--genre", "salsa", "--seed", "2"]) == 0
    assert words.read_bytes() == flags.read_bytes()
    out_dir = tmp_path / "both"  # words and --audio together: every song
    assert cli.main(["sample", str(songs[1.0]), "--audio", str(songs[2.5]), "--out-dir",
                     str(out_dir), "--checkpoint", str(models["plain"])]) == 0
    assert sorted(p.name for p in out_dir.iterdir()) == ["song0.bvh", "song1.bvh"]
    capsys.readouterr()
    assert cli.main(["sample", "-o", str(tmp_path / "none.bvh")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("error: no song given"), err
    assert not (tmp_path / "none.bvh").exists()


def test_dance_is_what_sample_writes(models, songs, tmp_path):
    """The API's `dancejax.dance(song, ...)` -> Motion is the dance `sample` writes for it
    (the same genre, seed and filter), in memory; a loaded Bundle or a path alike."""
    import dancejax

    out = tmp_path / "d.bvh"
    sample_lib.sample(models["genre"], [songs[2.5]], [out], genre="salsa", seed=4, log=print)
    written = bvh.read(out)
    for model in (models["genre"], Bundle.load(models["genre"])):
        motion = dancejax.dance(songs[2.5], model=model, genre="salsa", seed=4)
        assert isinstance(motion, dancejax.Motion)
        assert motion.names == written.names and motion.num_frames == written.num_frames
        np.testing.assert_allclose(motion.values, written.values, atol=1e-4)
    other = dancejax.dance(songs[2.5], model=models["genre"], genre="indian", seed=4)
    assert not np.allclose(other.values, written.values, atol=1e-3)
    with pytest.raises(post.SampleError, match="seed"):
        dancejax.dance(songs[2.5], model=models["genre"], seed=-1)


# ----------------------------------------------------------------------------------------
# The genre: heard in the music unless asked


@pytest.fixture(scope="module")
def heard_model(tmp_path_factory, models):
    """The genre model with a music-genre recognizer that knows the two synthetic
    genres of conftest: "slow" songs are indian here, "fast" ones salsa."""
    from conftest import make_genre_song
    from dancejax import recognizer

    root = tmp_path_factory.mktemp("heard")
    train = {"indian": [make_genre_song(root / f"i{i}.wav", 11.0, fast=False, seed=i)
                        for i in range(3)],
             "salsa": [make_genre_song(root / f"s{i}.wav", 11.0, fast=True, seed=10 + i)
                       for i in range(3)]}
    rec = recognizer.fit(train, GENRES, augment=0)
    bundle = Bundle.load(models["genre"]).replace(recognizer=rec)
    unknown = bundle.replace(config=bundle.config.replace(genre_dropout=0.2), params=None)
    _, params = model_lib.init(unknown.config, jax.random.key(2))
    songs = {"slow": make_genre_song(root / "slow.wav", 3.0, fast=False, seed=7),
             "fast": make_genre_song(root / "fast.wav", 3.0, fast=True, seed=17)}
    return {"path": bundle.save(root / "model"), "songs": songs,
            "unknown": unknown.replace(params=params).save(root / "unknown")}


def test_heard_line_and_genre_of_each_song(heard_model, tmp_path, capsys):
    main = _sample_main()
    songs = heard_model["songs"]
    assert main(["--checkpoint", str(heard_model["path"]), "--audio", str(songs["slow"]),
                 "--out", str(tmp_path / "a.bvh")]) == 0
    out = capsys.readouterr().out
    assert re.search(r"^heard: indian \((0\.[6-9]\d|1\.00)\); dancing indian$", out, re.M), out
    # several songs: one line each, naming the song; each danced in its own genre
    loaded = Bundle.load(heard_model["path"])
    choices = generation.choose_genres(loaded, [songs["slow"], songs["fast"]], None)
    assert [(loaded.genres[c.genre], c.how) for c in choices] == [("indian", "heard"),
                                                                ("salsa", "heard")]
    assert main(["--checkpoint", str(heard_model["path"]), "--audio", str(songs["slow"]),
                 str(songs["fast"]), "--out-dir", str(tmp_path / "d"), "--no-beat-sync"]) == 0
    out = capsys.readouterr().out
    assert "dancing indian (slow.wav)" in out and "dancing salsa (fast.wav)" in out
    feats = [data.song_features(songs[k], 30, None) for k in ("slow", "fast")]
    # sample.py danced them in the precision auto picks here: so are these, one at a time
    # (a song alone is the song in a batch, to AGREEMENT)
    g16 = in_test_precision(loaded.graphdef, loaded.params)
    want = [generation.generate_poses(loaded, [f], genre_ids=[g], graphdef=g16)[0]
            for f, g in zip(feats, (0, 1))]
    for name, q in zip(("slow", "fast"), want):
        got = skeleton.motion_to_pose(bvh.read(tmp_path / "d" / f"{name}.bvh"))[1]
        expect = skeleton.motion_to_pose(sample_lib.to_motion(loaded, q))[1]
        np.testing.assert_allclose(np.abs(np.sum(got * expect, -1)), 1.0, atol=1e-4)


def test_genre_flag_overrides_what_is_heard(heard_model, tmp_path, capsys):
    main = _sample_main()
    slow = heard_model["songs"]["slow"]
    assert main(["--checkpoint", str(heard_model["path"]), "--audio", str(slow), "--out",
                 str(tmp_path / "forced.bvh"), "--genre", "salsa"]) == 0
    assert main(["--checkpoint", str(heard_model["path"]), "--audio", str(slow), "--out",
                 str(tmp_path / "heard.bvh")]) == 0
    out = capsys.readouterr().out
    assert out.count("heard:") == 1  # asked: the recognizer is not consulted
    loaded = Bundle.load(heard_model["path"])
    assert [c.how for c in generation.choose_genres(loaded, [slow], "salsa")] == ["asked"]
    forced, heard = (bvh.read(tmp_path / f"{n}.bvh").values for n in ("forced", "heard"))
    assert not np.allclose(forced, heard, atol=1e-3)


def test_a_song_it_cannot_place_is_a_warning(heard_model, tmp_path, monkeypatch, capsys):
    from dancejax import recognizer

    def unsure(self, path):
        return recognizer.Heard("salsa", 0.52, {"indian": 0.48, "salsa": 0.52})

    monkeypatch.setattr(recognizer.Recognizer, "hear", unsure)
    main = _sample_main()
    slow = heard_model["songs"]["slow"]
    assert main(["--checkpoint", str(heard_model["path"]), "--audio", str(slow), "--out",
                 str(tmp_path / "a.bvh")]) == 0
    out = capsys.readouterr().out
    assert f"warning: {slow}: cannot place its genre (indian 0.48, salsa 0.52); dancing " \
           f"salsa" in out and "heard:" not in out
    # a model with the unknown-genre input dances that, from the heard genre's seed pose
    (choice,) = generation.choose_genres(Bundle.load(heard_model["unknown"]), [slow], None)
    assert (choice.genre, choice.seed_genre, choice.how) == (2, 1, "unsure")
    assert main(["--checkpoint", str(heard_model["unknown"]), "--audio", str(slow), "--out",
                 str(tmp_path / "u.bvh")]) == 0
    assert "dancing with no genre" in capsys.readouterr().out
    assert bvh.read(tmp_path / "u.bvh").num_frames == 90


# ----------------------------------------------------------------------------------------
# Travel


def test_a_travelling_model_moves_the_root_and_in_place_keeps_it(tmp_path, songs, capsys):
    skel, root_pos, pose = tiny_skeleton()
    path = export_random_model(tmp_path / "travel", skel, pose, root_pos, predict_root=True,
                               init_seed=3)
    loaded = Bundle.load(path)
    main = _sample_main()
    song = str(songs[2.5])
    # the model's own timing, to compare with its root output (the warp: below)
    assert main(["--checkpoint", str(path), "--audio", song, "--out",
                 str(tmp_path / "go.bvh"), "--no-beat-sync"]) == 0
    assert main(["--checkpoint", str(path), "--audio", song, "--out",
                 str(tmp_path / "still.bvh"), "--in-place", "--no-beat-sync"]) == 0
    go, still = (bvh.read(tmp_path / f"{n}.bvh") for n in ("go", "still"))
    r_go, q_go = skeleton.motion_to_pose(go)
    r_still, q_still = skeleton.motion_to_pose(still)
    np.testing.assert_allclose(r_still, np.repeat(loaded.stats.root_mean[None], len(r_still),
                                                  0), atol=1e-4)
    assert np.ptp(r_go[:, 0]) + np.ptp(r_go[:, 2]) > 1e-3  # it travels
    # the path is the model's root output integrated (then low-pass filtered)
    feats = data.song_features(song, 30, None)
    (dance,) = generation.generate_dances(loaded, [feats])
    want = sample_lib.root_path(loaded, dance.root, skeleton.make_continuous(dance.poses))
    np.testing.assert_allclose(r_go[:, [0, 2]], sample_lib.lowpass(want, 30.0)[:, [0, 2]],
                               atol=1e-2)
    np.testing.assert_allclose(np.abs(np.sum(q_go * q_still, -1)), 1.0, atol=1e-4)  # same poses


# ----------------------------------------------------------------------------------------
# On the beat


def test_beat_sync_is_on_by_default_and_no_beat_sync_gives_the_dance_as_generated(
        models, songs, tmp_path, capsys):
    """sample.py re-times each dance onto its song's beats (post.beat_sync of generate's
    dance, the song's librosa beats), says what it did under --debug, and writes the
    model's own timing with --no-beat-sync."""
    main = _sample_main()
    song = tmp_path / "eight.wav"  # long enough for the warp to reach a few beats
    make_song(song, 8.0, seed=0)
    base = ["--checkpoint", str(models["plain"]), "--audio", str(song)]
    assert main(base + ["--out", str(tmp_path / "synced.bvh"), "--debug"]) == 0
    assert re.search(r"^beat sync: eight\.wav: \d+ of \d+ music beats matched",
                     capsys.readouterr().out, re.M)
    assert main(base + ["--out", str(tmp_path / "plain.bvh"), "--no-beat-sync",
                        "--debug"]) == 0
    assert "beat sync" not in capsys.readouterr().out
    loaded = Bundle.load(models["plain"])
    (dance,) = generation.generate_dances(loaded, [data.song_features(song, 30, None)])
    beats = audio.beat_times(audio.load(song))
    warped, synced = post.beat_sync(loaded.skeleton, dance, beats, 30.0)
    for name, want in (("plain", dance), ("synced", warped)):
        got = skeleton.motion_to_pose(bvh.read(tmp_path / f"{name}.bvh"))[1]
        expect = skeleton.motion_to_pose(sample_lib.to_motion(loaded, want.poses))[1]
        assert len(got) == expected_frames(song)
        np.testing.assert_allclose(np.abs(np.sum(got * expect, -1)), 1.0, atol=1e-4)
    assert synced.matched > 0  # the warp did something, which --no-beat-sync leaves out
    assert np.abs(warped.poses - dance.poses).max() > 1e-3
