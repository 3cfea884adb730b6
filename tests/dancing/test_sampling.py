"""Sampling: checkpoint loading, batched and chunked generation, the filter, frame counts,
output files and the one-line errors of sample.py.

The models here are freshly initialised tiny ones (exported or saved like a training run),
not trained: every property tested holds for any parameters, and this keeps the module
fast.
"""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from dancejax.core.config import get_config
from dancejax.motion import bvh, skeleton
from dancejax.audio import stft
from dancejax.nn import cell, checkpoint
from dancejax.nn.checkpoint import Bundle
from dancejax.corpus import clips
from dancejax.dancing import generate as generation, post as post_lib, sampling, settings
from dancejax.training import checkpointer

from conftest import in_test_precision, make_song
from shared import GENRES, expected_frames, export_random_model, sample_main, tiny_skeleton
from dancejax.audio import decode, rhythm
from dancejax.dancing import beat_sync

REPO = Path(__file__).resolve().parents[2]


# ----------------------------------------------------------------------------------------
# Loading


def test_load_model_export_and_workdir(models, loaded):
    assert loaded.skeleton.names == ("Hips", "Spine", "Head", "LeftLeg")
    assert loaded.genres == GENRES and not loaded.has_genre_embedding
    _, fresh = cell.init(loaded.config, jax.random.key(0))
    assert jax.tree.structure(loaded.params) == jax.tree.structure(fresh)
    assert checkpointer.params_digest(jax.device_get(loaded.params)) == \
        checkpointer.params_digest(jax.device_get(fresh))
    from_run = Bundle.load(models["workdir"])  # full training state, latest epoch
    assert from_run.info == {"note": "test"}
    assert checkpointer.params_digest(jax.device_get(from_run.params)) == \
        checkpointer.params_digest(jax.device_get(fresh))
    # the step folder and the checkpoints folder mean the same checkpoint
    for p in (models["workdir"] / "checkpoints", models["workdir"] / "checkpoints" / "3"):
        assert Bundle.load(p).config == from_run.config


def test_load_model_rejects_another_skeleton(tmp_path):
    skel, root_pos, pose = tiny_skeleton()
    # meta of a 4-joint skeleton, arrays of a 3-joint model
    other = get_config("tiny", num_joints=3, num_genres=2, audio_dim=stft.FEATURE_DIM)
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


# ----------------------------------------------------------------------------------------
# The filter and Euler continuity


# ----------------------------------------------------------------------------------------
# sample(): files


def test_sample_frame_counts_batched(models, songs, tmp_path):
    outs = sampling.out_paths_for(list(songs.values()), tmp_path / "out")
    lines = []
    written = sampling.sample(models["plain"], list(songs.values()), outs, log=lines.append)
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
    alone = sampling.sample(models["plain"], [songs[2.5]], [tmp_path / "alone.bvh"],
                              log=lambda s: None)
    np.testing.assert_allclose(bvh.read(alone[0]).values, bvh.read(outs[1]).values, atol=1e-3)


def test_sample_120_fps_plot_video_and_page(models, songs, tmp_path):
    from dancejax.formats import video

    out = tmp_path / "dance.bvh.gz"
    written = sampling.sample(models["plain"], [songs[1.0]], [out], fps=120, plot=True,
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
    from dancejax.formats import gltf

    main = sample_main()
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
    with pytest.raises(settings.SampleError, match="exists; pass --overwrite"):
        sampling.sample(models["plain"], [songs[1.0]], [out], log=lambda s: None)
    assert out.read_text() == "keep me"
    sampling.sample(models["plain"], [songs[1.0]], [out], overwrite=True, log=lambda s: None)
    assert bvh.read(out).num_frames == 30


# ----------------------------------------------------------------------------------------
# sample.py


def test_cli_several_songs_to_out_dir(models, songs, tmp_path, capsys):
    out_dir = tmp_path / "dances"
    code = sample_main()(["--checkpoint", str(models["workdir"]), "--audio", str(songs[1.0]),
                           str(songs[2.5]), "--out-dir", str(out_dir), "--seed", "3",
                           "--plot"])
    assert code == 0, capsys.readouterr().err
    assert sorted(p.name for p in out_dir.iterdir()) == ["song0.bvh", "song0.png",
                                                         "song1.bvh", "song1.png"]
    assert bvh.read(out_dir / "song1.bvh").num_frames == 75
    assert f"wrote {out_dir / 'song0.bvh'}" in capsys.readouterr().out


def _cli_error(argv, capsys) -> str:
    code = sample_main()(argv)
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.count("\n") == 1 and err.startswith("error: "), err
    return err


def test_cli_errors_are_one_line_and_write_nothing(models, songs, tmp_path, capsys):
    skel, root_pos, pose = tiny_skeleton()
    other = get_config("tiny", num_joints=3, num_genres=2, audio_dim=stft.FEATURE_DIM)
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
    main = sample_main()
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

    from dancejax.apps import cli

    p = argparse.ArgumentParser()
    cli.add_sample_arguments(p)
    assert p.parse_args(["song.ogg"]).checkpoint is None
    assert checkpoint.bundled_model() == REPO / "dancejax" / "models" / "default"


def test_dancejax_sample_takes_songs_as_words_and_o(models, songs, tmp_path, capsys):
    """`dancejax sample SONG... -o OUT` (git-style), the same command as sample.py's
    `--audio SONG... --out OUT`: the same file, byte for byte."""
    from dancejax.apps import cli

    words, flags = tmp_path / "words.bvh", tmp_path / "flags.bvh"
    assert cli.main(["sample", str(songs[1.0]), "-o", str(words), "--checkpoint",
                     str(models["genre"]), "--genre", "salsa", "--seed", "2"]) == 0
    assert sample_main()(["--audio", str(songs[1.0]), "--out", str(flags), "--checkpoint",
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
    sampling.sample(models["genre"], [songs[2.5]], [out], genre="salsa", seed=4, log=print)
    written = bvh.read(out)
    for model in (models["genre"], Bundle.load(models["genre"])):
        motion = dancejax.dance(songs[2.5], model=model, genre="salsa", seed=4)
        assert isinstance(motion, dancejax.Motion)
        assert motion.names == written.names and motion.num_frames == written.num_frames
        np.testing.assert_allclose(motion.values, written.values, atol=1e-4)
    other = dancejax.dance(songs[2.5], model=models["genre"], genre="indian", seed=4)
    assert not np.allclose(other.values, written.values, atol=1e-3)
    with pytest.raises(settings.SampleError, match="seed"):
        dancejax.dance(songs[2.5], model=models["genre"], seed=-1)


# ----------------------------------------------------------------------------------------
# The genre: heard in the music unless asked


@pytest.fixture(scope="module")
def heard_model(tmp_path_factory, models):
    """The genre model with a music-genre recognizer that knows the two synthetic
    genres of conftest: "slow" songs are indian here, "fast" ones salsa."""
    from conftest import make_genre_song
    from dancejax.audio import recognizer

    root = tmp_path_factory.mktemp("heard")
    train = {"indian": [make_genre_song(root / f"i{i}.wav", 11.0, fast=False, seed=i)
                        for i in range(3)],
             "salsa": [make_genre_song(root / f"s{i}.wav", 11.0, fast=True, seed=10 + i)
                       for i in range(3)]}
    rec = recognizer.fit(train, GENRES, augment=0)
    bundle = Bundle.load(models["genre"]).replace(recognizer=rec)
    unknown = bundle.replace(config=bundle.config.replace(genre_dropout=0.2), params=None)
    _, params = cell.init(unknown.config, jax.random.key(2))
    songs = {"slow": make_genre_song(root / "slow.wav", 3.0, fast=False, seed=7),
             "fast": make_genre_song(root / "fast.wav", 3.0, fast=True, seed=17)}
    return {"path": bundle.save(root / "model"), "songs": songs,
            "unknown": unknown.replace(params=params).save(root / "unknown")}


def test_heard_line_and_genre_of_each_song(heard_model, tmp_path, capsys):
    main = sample_main()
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
    feats = [clips.song_features(songs[k], 30, None) for k in ("slow", "fast")]
    # sample.py danced them in the precision auto picks here: so are these, one at a time
    # (a song alone is the song in a batch, to AGREEMENT)
    g16 = in_test_precision(loaded.graphdef, loaded.params)
    want = [generation.generate_poses(loaded, [f], genre_ids=[g], graphdef=g16)[0]
            for f, g in zip(feats, (0, 1))]
    for name, q in zip(("slow", "fast"), want):
        got = skeleton.motion_to_pose(bvh.read(tmp_path / "d" / f"{name}.bvh"))[1]
        expect = skeleton.motion_to_pose(post_lib.to_motion(loaded.skeleton, loaded.stats,
                                                            loaded.fps, q))[1]
        np.testing.assert_allclose(np.abs(np.sum(got * expect, -1)), 1.0, atol=1e-4)


def test_genre_flag_overrides_what_is_heard(heard_model, tmp_path, capsys):
    main = sample_main()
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
    from dancejax.audio import recognizer

    def unsure(self, path):
        return recognizer.Heard("salsa", 0.52, {"indian": 0.48, "salsa": 0.52})

    monkeypatch.setattr(recognizer.Recognizer, "hear", unsure)
    main = sample_main()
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
    main = sample_main()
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
    feats = clips.song_features(song, 30, None)
    (dance,) = generation.generate_dances(loaded, [feats])
    want = post_lib.root_path(loaded.stats, loaded.fps, dance.root,
                              skeleton.make_continuous(dance.poses))
    np.testing.assert_allclose(r_go[:, [0, 2]], post_lib.lowpass(want, 30.0)[:, [0, 2]],
                               atol=1e-2)
    np.testing.assert_allclose(np.abs(np.sum(q_go * q_still, -1)), 1.0, atol=1e-4)  # same poses


# ----------------------------------------------------------------------------------------
# On the beat


def test_beat_sync_is_on_by_default_and_no_beat_sync_gives_the_dance_as_generated(
        models, songs, tmp_path, capsys):
    """sample.py re-times each dance onto its song's beats (post.beat_sync of generate's
    dance, the song's librosa beats), says what it did under --debug, and writes the
    model's own timing with --no-beat-sync."""
    main = sample_main()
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
    (dance,) = generation.generate_dances(loaded, [clips.song_features(song, 30, None)])
    beats = rhythm.beat_times(decode.load(song))
    warped, synced = beat_sync.beat_sync(loaded.skeleton, dance, beats, 30.0)
    for name, want in (("plain", dance), ("synced", warped)):
        got = skeleton.motion_to_pose(bvh.read(tmp_path / f"{name}.bvh"))[1]
        expect = skeleton.motion_to_pose(post_lib.to_motion(
            loaded.skeleton, loaded.stats, loaded.fps, want.poses))[1]
        assert len(got) == expected_frames(song)
        np.testing.assert_allclose(np.abs(np.sum(got * expect, -1)), 1.0, atol=1e-4)
    assert synced.matched > 0  # the warp did something, which --no-beat-sync leaves out
    assert np.abs(warped.poses - dance.poses).max() > 1e-3
