"""End to end: a tiny trained checkpoint, evaluated on its validation songs."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dancejax import evaluate
from dancejax.nn import checkpoint
from dancejax.corpus import dataset as dataset_lib, files
from dancejax.evaluate.__main__ import main as evaluate_main

LONG = 150  # frames of the frozen test (13000 in real use)


@pytest.fixture(scope="module")
def corpus(tiny_run):
    # 10-s clips (300 frames at 30 fps: a few 4-s windows each) and 7- and 8-s songs
    return tiny_run.corpus


@pytest.fixture(scope="module")
def cache(tiny_run):
    return tiny_run.cache


@pytest.fixture(scope="module")
def workdir(tiny_run):
    return tiny_run.workdir


@pytest.fixture(scope="module")
def results(workdir, corpus, cache, tmp_path_factory):
    out = tmp_path_factory.mktemp("eval") / "results.json"
    argv = ["--checkpoint", str(workdir), "--data", str(corpus), "--out", str(out),
            "--long-frames", str(LONG), "--cache", str(cache), "--quiet",
            "--baseline-checkpoint", str(workdir)]
    return out, argv


def test_cli_prints_table_and_writes_json(results, capsys):
    out, argv = results
    assert evaluate_main(argv) == 0
    printed = capsys.readouterr().out
    header = printed.splitlines()[0].split()
    assert header == list(evaluate.COLUMNS)
    for word in ("salsa", "indian", "model (epoch 4)", "replica (plain MSE)", "mean pose",
                 "real clip", "real clips", "model, asked salsa, other genres' songs",
                 "model, no genre asked (heard)", "model, no beat sync (as generated)",
                 "beat sync (the model's dances re-timed onto their songs' beats)"):
        assert word in printed
    res = json.loads(out.read_text())
    assert set(res["genres"]) == {"salsa", "indian"}
    for g, genre in res["genres"].items():
        model = genre["rows"]["model"]
        for key in ("genre_accuracy", "fid_k", "div_k", "speed_ratio", "jerk_ratio",
                    "hip_flips", "frozen", "novelty", "beat_align"):
            assert key in model
        assert 0.0 <= model["genre_accuracy"] <= 1.0
        assert model["frozen_frames"] == LONG  # the long generation, not the song
        # re-timed onto the songs' beats as sample.py writes it, and beside it as generated
        plain = genre["rows"]["no beat sync"]
        assert plain["frames"] == model["frames"] and plain["frozen_frames"] == LONG
        assert "beat_align_gain" in plain and "beat_align_gain" in model
        sync = model["beat_sync"]
        assert 0 <= sync["matched"] + sync["matched_half"] <= sync["dance_beats"]
        assert 0.8 - 1e-6 <= sync["min_speedup"] <= sync["max_speedup"] <= 1.25 + 1e-6
        assert model["frozen_windows"] == (LONG - 1) // 30
        mean = genre["rows"]["mean pose"]
        assert mean["speed_ratio"] == 0.0 and mean["frozen"] == mean["frozen_windows"]
        assert 0 <= model["frozen_in_music"] <= model["frozen"]
        # the tiny corpus's songs are tones, never silent: every still second is in music
        assert mean["frozen_in_music"] == mean["frozen"]
        assert mean["beat_align"] in (0.0, None)
        real = genre["rows"]["real clip"]
        assert real["novelty"] == pytest.approx(1.0)  # held out: not a copy of training
        assert genre["rows"]["replica"]["fid_k"] == pytest.approx(model["fid_k"])
        assert genre["real clips"]["clips"] >= 1
        # asked this genre on the other genre's songs; no genre asked (the recognizer)
        other = genre["rows"]["other songs"]
        assert other["songs"] == [s for h, r in res["genres"].items() if h != g
                                  for s in r["songs"]]
        assert 0.0 <= other["genre_accuracy"] <= 1.0
        heard = genre["rows"]["heard"]
        assert set(heard["heard"]) == set(genre["songs"])
        for choice in heard["heard"].values():
            assert choice["genre"] in ("salsa", "indian") and choice["how"] in ("heard",
                                                                                "unsure")
        assert genre["genre_effect_deg"] > 0.0
    rec = res["recognizer"]
    assert rec["songs"] == 4 and set(rec["per_genre"]) == {"salsa", "indian"}
    assert all(0.0 <= v <= 1.0 for v in rec["per_genre"].values())
    for line in ("genre effect (mean angle", "music-genre recognizer, leave-one-song-out"):
        assert line in printed
    assert 0.0 <= res["classifier"]["leave_one_take_out_accuracy"] <= 1.0


def test_cli_refuses_to_overwrite(results, capsys):
    out, argv = results
    if not out.exists():
        out.write_text("{}")
    code = evaluate_main(argv)
    assert code == 2
    assert "exists; pass --overwrite" in capsys.readouterr().err


def test_cli_bad_checkpoint_is_one_line(tmp_path, corpus, capsys):
    code = evaluate_main(["--checkpoint", str(tmp_path / "nope"), "--data", str(corpus),
                          "--out", str(tmp_path / "r.json")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "nope" in err
    assert not (tmp_path / "r.json").exists()


def test_songs_genre_from_folder_and_unknown_genre(workdir, corpus, cache, tmp_path, capsys):
    parts = dataset_lib.split(files.discover(corpus), checkpoint.Bundle.load(workdir).config)
    (trained,), (held_out,) = parts["salsa"]["train_songs"], parts["salsa"]["val_songs"]
    res = evaluate.evaluate(workdir, corpus, songs=[trained, held_out], long_frames=0,
                            cache_dir=cache)
    assert list(res["genres"]) == ["salsa"]
    assert res["genres"]["salsa"]["songs"] == [trained.name, held_out.name]
    assert res["genres"]["salsa"]["rows"]["replica"] == "not given"
    assert [n for n in res["notes"] if "training songs" in n] == [
        f"{trained.name} is one of the training songs"]
    song = held_out
    code = evaluate_main(["--checkpoint", str(workdir), "--data", str(corpus), "--songs",
                          str(song), "--song-genre", "tango", "--out", str(tmp_path / "r.json"),
                          "--quiet", "--cache", str(cache)])
    assert code == 2 and "tango" in capsys.readouterr().err


def test_plot_clip_of_a_validation_clip(workdir, corpus, cache, tmp_path, capsys):
    dataset = dataset_lib.load_dataset(corpus, checkpoint.Bundle.load(workdir).config,
                                cache_dir=cache, progress=False)
    clip = dataset.val[0].clip
    out = tmp_path / "plots" / "p.png"
    argv = ["--checkpoint", str(workdir), "--data", str(corpus), "--cache", str(cache),
            "--quiet", "--plot-clip", clip, "--out", str(out)]
    assert evaluate_main(argv) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert f"wrote {out}" in capsys.readouterr().out
    assert evaluate_main(argv) == 2 and "exists; pass --overwrite" in capsys.readouterr().err
    code = evaluate_main(argv[:-3] + ["nope", "--out", str(tmp_path / "n.png")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and f"validation clips: {clip}" in err
    assert evaluate_main(argv[:-1] + [str(tmp_path / "p.json")]) == 2
    assert not (tmp_path / "n.png").exists() and not (tmp_path / "p.json").exists()


def test_prediction_starts_from_the_clip_and_is_as_long(workdir, corpus, cache):
    from dancejax.dancing import generate

    loaded = checkpoint.Bundle.load(workdir)
    dataset = dataset_lib.load_dataset(corpus, loaded.config, cache_dir=cache, progress=False)
    ex = dataset.train[0]
    dance = generate.predict_clip(loaded.graphdef, loaded.params, loaded.stats, ex, 50)
    assert dance.poses.shape == (50, ex.quats.shape[1], 4)
    np.testing.assert_array_equal(dance.poses[0], ex.quats[0])
    np.testing.assert_allclose(np.linalg.norm(dance.poses, axis=-1), 1.0, atol=1e-5)
    whole = generate.predict_clip(loaded.graphdef, loaded.params, loaded.stats, ex)
    assert whole.root is None and whole.poses.shape[0] == ex.num_frames
    np.testing.assert_allclose(whole.poses[:50], dance.poses, atol=1e-5)  # causal


def test_table_formats_missing_values():
    row = {"genre_accuracy": float("nan"), "fid_k": 1.0, "div_k": None, "speed_ratio": 0.5,
           "jerk_ratio": 0.5, "hip_flips": 0, "hip_flips_raw": 2, "frozen": 1,
           "frozen_windows": 3, "novelty": None, "beat_align": None}
    spread = {"median": 1.0, "min": 0.5, "max": 2.0}
    res = {"epoch": None, "genres": {"g": {"rows": {"model": row, "replica": "not given"},
                                           "real clips": {"clips": 2,
                                                          "genre_accuracy_loto": 0.9,
                                                          "fid_k": spread, "div_k": 1.0,
                                                          "speed_ratio": spread,
                                                          "jerk_ratio": spread,
                                                          "hip_flips": 0, "frozen": 0}}}}
    text = evaluate.format_table(res)
    lines = text.splitlines()
    assert len({len(line) for line in lines[:2]}) == 1  # header and rule align
    assert "0 (raw 2)" in text and "1/3" in text and "not given" in text
    assert "in music" not in text  # no frozen_in_music figure: nothing to add
    row["frozen_in_music"] = 0
    assert "1/3 (0 in music)" in evaluate.format_table(res)
    assert "1.0 (0.5-2.0)" in text
    assert json.dumps(evaluate.json_ready({"a": np.float32(np.nan), "b": [np.int64(3)]}),
                      allow_nan=False) == '{"a": null, "b": [3]}'


def test_a_one_genre_model_is_evaluated_on_its_genre(corpus, cache, tmp_path):
    """A ``--genres salsa`` run (thesis 6.4) is evaluated like any other, on its genre's
    validation songs against that genre's real clips."""
    from dancejax.training import loop
    from dancejax.core.config import get_config

    run = tmp_path / "salsa-only"
    loop.train(get_config("tiny", genres=("salsa",), epochs=2), run, corpus,
                    cache_dir=cache, progress=False, log=lambda s: None)
    out = tmp_path / "results.json"
    assert evaluate_main(["--checkpoint", str(run), "--data", str(corpus), "--out", str(out),
                          "--long-frames", str(LONG), "--cache", str(cache), "--quiet",
                          "--no-beat-sync"]) == 0
    res = json.loads(out.read_text())
    assert list(res["genres"]) == ["salsa"]
    assert res["beat_sync"] is False  # measured as generated: no second row
    assert "no beat sync" not in res["genres"]["salsa"]["rows"]
    model = res["genres"]["salsa"]["rows"]["model"]
    assert "beat_sync" not in model
    assert model["frames"] > 0 and model["frozen_frames"] == LONG
    assert np.isfinite(model["speed_ratio"]) and np.isfinite(model["jerk_ratio"])
    assert model["genre_accuracy"] is None  # one class: nothing to tell apart
    assert any("one genre" in n for n in res["notes"])
