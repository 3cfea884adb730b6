"""End to end: a tiny training run, checkpoints, resume bit for bit, workdir rules, CLI."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dancejax.motion import bvh
from dancejax.nn import checkpoint, losses
from dancejax.training import checkpointer
from dancejax.training import loop, step
from dancejax.core.config import get_config

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def corpus(tiny_run):
    return tiny_run.corpus


@pytest.fixture(scope="module")
def cache(tiny_run):
    return tiny_run.cache


@pytest.fixture(scope="module")
def baseline(tiny_run):
    """An uninterrupted 4-epoch tiny run (save and export every 2 epochs): conftest's."""
    return tiny_run.workdir, tiny_run.history


def test_run_writes_everything(baseline):
    workdir, history = baseline
    assert [h["epoch"] for h in history] == [1, 2, 3, 4]
    assert checkpointer.Checkpointer(workdir).epochs() == [2, 4]
    lines = (workdir / "history.jsonl").read_text().splitlines()
    assert [json.loads(x) for x in lines] == history
    for key in ("epoch", "step", "train_loss", "train_mse", "train_laban", "val_loss",
                "val_mse", "val_laban", "lr", "seconds", "params_digest"):
        assert key in history[-1]
    assert history[-1]["step"] == 4 * 2
    assert all(np.isfinite(h["train_loss"]) for h in history)
    assert list((workdir / "tb").iterdir()), "no TensorBoard event file"
    samples = sorted((workdir / "samples").glob("*.bvh"))
    # a validation clip's dance and, beside it, a training clip's (thesis 5.4)
    assert [p.name for p in samples] == ["epoch_0002.bvh", "epoch_0002_train.bvh",
                                         "epoch_0004.bvh", "epoch_0004_train.bvh"]
    motion = bvh.read(samples[-2])
    assert motion.num_joints == 4 and motion.frame_time == pytest.approx(1 / 30)
    val, train = (bvh.read(p) for p in samples[2:])
    assert not np.array_equal(val.channels, train.channels)  # two clips, two dances
    pairing = json.loads((workdir / "pairing.json").read_text())
    assert {row["split"] for row in pairing} == {"train", "val"}
    # the music-genre recognizer, fitted on the training songs only, rides in the checkpoint
    rec = checkpoint.Bundle.load(workdir).recognizer
    train_songs = {(row["genre"], row["song"]) for row in pairing if row["split"] == "train"}
    assert rec.genres == ("indian", "salsa") and rec.info["songs"] == len(train_songs)


def test_laban_every_4th_epoch_in_history(baseline):
    _, history = baseline
    # mse+laban-every-4: the total equals mse except on epoch 4
    for h in history[:3]:
        assert h["train_loss"] == pytest.approx(h["train_mse"], rel=1e-6)
    assert history[3]["train_loss"] > history[3]["train_mse"]


def test_resume_from_middle_epoch_is_bit_identical(baseline, corpus, cache, tmp_path):
    base, history = baseline
    workdir = tmp_path / "resumed"
    shutil.copytree(base, workdir)
    resumed = loop.resume(workdir, corpus, epoch=2, cache_dir=cache, progress=False,
                               log=lambda s: None)
    assert [h["epoch"] for h in resumed] == [1, 2, 3, 4]
    assert resumed[-1]["params_digest"] == history[-1]["params_digest"]
    assert resumed[2]["params_digest"] == history[2]["params_digest"]
    # the later timeline was set aside, not deleted
    assert list((workdir / "discarded").glob("*/checkpoints/4"))


def test_resume_latest_with_more_epochs_and_new_lr(baseline, corpus, cache, tmp_path):
    base, history = baseline
    workdir = tmp_path / "more"
    shutil.copytree(base, workdir)
    out = loop.resume(workdir, corpus, epochs=6, lr=5e-4, cache_dir=cache,
                           progress=False, log=lambda s: None)
    assert [h["epoch"] for h in out] == [1, 2, 3, 4, 5, 6]
    assert out[3]["params_digest"] == history[3]["params_digest"]
    stored = json.loads((workdir / "config.json").read_text())
    assert stored["lr"] == 5e-4 and stored["epochs"] == 6
    assert checkpointer.Checkpointer(workdir).epochs() == [2, 4, 6]


def test_stop_after_then_resume_is_the_whole_run(baseline, corpus, cache, tmp_path):
    _, history = baseline
    workdir = tmp_path / "pieces"
    first = loop.train(get_config("tiny"), workdir, corpus, cache_dir=cache,
                            progress=False, stop_after=3, log=lambda s: None)
    assert [h["epoch"] for h in first] == [1, 2, 3]
    # saved where it stopped, though save_every is 2; the schedule still spans 4 epochs
    assert checkpointer.Checkpointer(workdir).epochs() == [2, 3]
    assert first[2]["lr"] == history[2]["lr"]
    with pytest.raises(loop.TrainError, match="already has epoch 3"):
        loop.resume(workdir, corpus, cache_dir=cache, progress=False, stop_after=3)
    rest = loop.resume(workdir, corpus, cache_dir=cache, progress=False,
                            log=lambda s: None)
    assert [h["epoch"] for h in rest] == [1, 2, 3, 4]
    assert rest[-1]["params_digest"] == history[-1]["params_digest"]


def test_one_genre_run_holds_out_and_pairs_as_the_whole_corpus(baseline, corpus, cache,
                                                              tmp_path):
    from dancejax.corpus import dataset, files

    both = dataset.load_dataset(corpus, get_config("tiny"), cache_dir=cache, progress=False)
    for genre in ("salsa", "indian"):
        one = dataset.load_dataset(corpus, get_config("tiny", genres=(genre,)), cache_dir=cache,
                                progress=False)
        assert one.genres == (genre,) and set(one.val_songs) == {genre}
        for mine, whole in ((one.train, both.train), (one.val, both.val)):
            same = [e for e in whole if e.genre == genre]
            assert [(e.clip, e.song, e.offset) for e in mine] == [
                (e.clip, e.song, e.offset) for e in same]
            assert {e.genre_id for e in mine} == {0}
        assert one.stats.seed_poses.shape[0] == 1
    with pytest.raises(files.DataError, match="no genre 'tango'"):
        dataset.load_dataset(corpus, get_config("tiny", genres=("tango",)), cache_dir=cache,
                          progress=False)
    r = subprocess.run([sys.executable, str(REPO / "train.py"), "--data", str(corpus),
                        "--workdir", str(tmp_path / "w"), "--config", "tiny",
                        "--genres", "salsa,tango", "--cache", str(cache)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "no genre 'tango'" in r.stderr
    assert r.stderr.strip().count("\n") == 0 and not (tmp_path / "w").exists()


def test_workdir_of_another_run_is_refused(baseline, corpus, cache, tmp_path):
    base, _ = baseline
    workdir = tmp_path / "other"
    shutil.copytree(base, workdir)
    with pytest.raises(loop.TrainError, match="holds another run"):
        loop.train(get_config("tiny", seed=3), workdir, corpus, cache_dir=cache,
                        progress=False, log=lambda s: None)
    # untouched
    assert checkpointer.Checkpointer(workdir).epochs() == [2, 4]
    out = loop.train(get_config("tiny", seed=3, epochs=2), workdir, corpus, force=True,
                          cache_dir=cache, progress=False, log=lambda s: None)
    assert len(out) == 2 and checkpointer.Checkpointer(workdir).epochs() == [2]


def test_resume_errors(tmp_path, corpus, cache, baseline):
    with pytest.raises(loop.TrainError, match="nothing to resume"):
        loop.resume(tmp_path / "empty", corpus, cache_dir=cache, progress=False)
    base, _ = baseline
    with pytest.raises(loop.TrainError, match="no checkpoint of epoch 3; saved epochs: 2, 4"):
        loop.resume(base, corpus, epoch=3, cache_dir=cache, progress=False)


def test_non_finite_loss_stops_and_keeps_last_good_checkpoint(corpus, cache, tmp_path,
                                                              monkeypatch):
    real = losses.total_loss

    def poisoned(pred, target, weights, fps, **kw):
        total, terms = real(pred, target, weights, fps, **kw)
        bad = jnp.where(weights["laban"] > 0, jnp.nan, 0.0)  # epoch 4 of mse+laban-every-4
        return total + bad, terms

    monkeypatch.setattr(losses, "total_loss", poisoned)
    workdir = tmp_path / "nan"
    with pytest.raises(loop.TrainError, match="non-finite loss at epoch 4.*epoch 2"):
        loop.train(get_config("tiny"), workdir, corpus, cache_dir=cache, progress=False,
                        log=lambda s: None)
    assert checkpointer.Checkpointer(workdir).epochs() == [2]


def test_state_pieces():
    cfg = get_config("tiny", num_joints=3, audio_dim=8)
    keys = step.root_keys(0)
    graphdef, state = step.create_state(cfg, keys["init"])
    _, abstract = step.abstract_state(cfg)
    assert jax.tree.structure(state) == jax.tree.structure(abstract)
    again = step.create_state(cfg, keys["init"])[1]
    assert loop.params_digest(state["params"]) == loop.params_digest(again["params"])
    # keys are named and distinct; per-step keys differ
    assert not np.array_equal(jax.random.key_data(keys["init"]),
                              jax.random.key_data(keys["train"]))
    k1, k2 = (step.step_key(keys["train"], s) for s in (1, 2))
    assert not np.array_equal(jax.random.key_data(k1), jax.random.key_data(k2))


def test_train_cli_bad_corpus_is_one_line(tmp_path):
    r = subprocess.run([sys.executable, str(REPO / "train.py"), "--data", str(tmp_path / "nope"),
                        "--workdir", str(tmp_path / "w"), "--config", "tiny"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "nope" in r.stderr
    assert "Traceback" not in r.stderr


def test_train_cli_bad_preset_is_one_line(tmp_path, corpus):
    r = subprocess.run([sys.executable, str(REPO / "train.py"), "--data", str(corpus),
                        "--workdir", str(tmp_path / "w"), "--config", "huge"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "unknown preset 'huge'" in r.stderr
    assert not (tmp_path / "w").exists()


def _one_step(config):
    """Params before and after one train step on a fixed random batch."""
    rng = np.random.default_rng(0)
    b, t, j = config.batch_size, config.seq_len + 1, config.num_joints
    q = rng.normal(size=(b, t, j, 4)).astype(np.float32)
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    batch = {"audio": rng.normal(size=(b, t, config.audio_dim)).astype(np.float32),
             "poses": q, "root": rng.normal(size=(b, t, 3)).astype(np.float32),
             "genre": np.arange(b, dtype=np.int32) % 2,
             "loss_weights": step.weights_for(config, 1)}
    keys = step.root_keys(0)
    graphdef, state = step.create_state(config, keys["init"])
    train_step, _ = step.make_steps(config, graphdef)
    after, metrics = train_step(state, batch, step.step_key(keys["train"], 0))
    return state["params"], after["params"], metrics


@pytest.mark.parametrize("rate", [0.0, 0.5, 1.0])
def test_audio_dropout_hides_the_music_of_whole_windows(rate):
    """audio_dropout=1 hides every window's music: the first encoder layer gets no
    gradient (plain Adam leaves it exactly as it was) while the rest still learns; 0 and
    0.5 train it."""
    config = get_config("tiny", num_joints=3, audio_dim=8, batch_size=4, seq_len=6,
                        audio_dropout=rate, genre_embedding=2, warmup_steps=0)
    before, after, metrics = _one_step(config)
    first = lambda p: np.asarray(p["encoder"][0]["kernel"])
    moved = np.abs(first(after) - first(before)).max()
    assert np.isfinite(float(metrics["loss"]))
    if rate == 1.0:
        assert moved == 0.0
    else:
        assert moved > 0.0
    assert np.abs(np.asarray(after["genre_embed"]["embedding"])
                  - np.asarray(before["genre_embed"]["embedding"])).max() > 0.0



def test_a_run_that_travels_and_pairs_by_beat(corpus, cache, tmp_path):
    config = get_config("tiny", epochs=2, predict_root=True, beat_pairing=True,
                        genre_embedding=4, cross_genre=0.5, genre_conditioning="film")
    history = loop.train(config, tmp_path / "w", corpus, cache_dir=cache,
                              progress=False, log=lambda s: None)
    for h in history:
        for key in ("train_root", "train_contact", "val_root", "val_contact"):
            assert np.isfinite(h[key]) and h[key] >= 0.0
    bundle = checkpoint.Bundle.load(tmp_path / "w")
    assert bundle.config.predict_root and bundle.config.beat_pairing
    assert bundle.params["head"]["kernel"].shape[1] == 4 * 4 + 5  # poses + root + contacts
    # a clip's prediction carries a root output for every frame, the seed frame's too
    from dancejax.corpus import dataset
    from dancejax.dancing import generate

    example = dataset.load_dataset(corpus, bundle.config, cache_dir=cache, progress=False).val[0]
    dance = generate.predict_clip(bundle.graphdef, bundle.params, bundle.stats, example, 40)
    assert dance.poses.shape[0] == 40 and dance.root.shape == (40, 5)
    np.testing.assert_array_equal(dance.root[0], dance.root[1])
