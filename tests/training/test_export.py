"""python -m dancejax export: a training checkpoint -> a params-only inference model."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import build_corpus

from dancejax.nn import checkpoint
from dancejax.training import checkpointer
from dancejax.dancing import generate
from dancejax.training import export


@pytest.fixture(scope="module")
def run(tiny_run):
    return tiny_run.workdir


def test_export_matches_the_checkpoint_and_is_smaller(run, tmp_path):
    out = tmp_path / "model"
    assert export.main(["--checkpoint", str(run), "--out", str(out)]) == 0
    a, b = checkpoint.Bundle.load(run), checkpoint.Bundle.load(out)
    assert checkpointer.params_digest(a.params) == checkpointer.params_digest(b.params)
    assert a.config == b.config and a.genres == b.genres
    np.testing.assert_array_equal(a.stats.audio_mean, b.stats.audio_mean)
    size = lambda p: sum(f.stat().st_size for f in p.rglob("*") if f.is_file())
    assert size(out) < size(run / "checkpoints" / "2")  # no optimizer state


def test_export_refuses_to_overwrite(run, tmp_path, capsys):
    out = tmp_path / "model"
    assert export.main(["--checkpoint", str(run), "--out", str(out)]) == 0
    assert export.main(["--checkpoint", str(run), "--out", str(out)]) == 2
    assert "model" in capsys.readouterr().err
    assert export.main(["--checkpoint", str(run), "--out", str(out), "--overwrite"]) == 0


def test_export_of_a_missing_epoch_is_one_line(run, tmp_path, capsys):
    assert export.main(["--checkpoint", str(run), "--epoch", "7", "--out",
                        str(tmp_path / "m")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "7" in err
    assert not (tmp_path / "m").exists()


def test_export_fits_a_recognizer_for_a_model_without_one(tiny_run, tmp_path, capsys):
    """A model saved before the recognizer existed gets the one its training would have
    fitted (same songs, same augmentation: the same classifier), and the config records the
    augmentation used; a corpus that is not the model's is a one-line error."""
    trained = checkpoint.Bundle.load(tiny_run.workdir)
    old = dataclasses.replace(trained, recognizer=None,
                              config=trained.config.replace(recognizer_augment=0))
    old.export(tmp_path / "old")
    out = tmp_path / "new"
    assert export.main(["--checkpoint", str(tmp_path / "old"), "--out", str(out),
                        "--recognizer-data", str(tiny_run.corpus),
                        "--recognizer-augment", str(trained.config.recognizer_augment)]) == 0
    new = checkpoint.Bundle.load(out)
    assert new.recognizer is not None
    assert new.recognizer.to_dict() == trained.recognizer.to_dict()
    assert new.config == trained.config
    assert checkpointer.params_digest(new.params) == checkpointer.params_digest(trained.params)

    other = build_corpus(tmp_path / "other")
    capsys.readouterr()
    assert export.main(["--checkpoint", str(tmp_path / "old"), "--out", str(tmp_path / "x"),
                        "--recognizer-data", str(other)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "other" in err and "not the corpus" in err
    assert not (tmp_path / "x").exists()


def test_bfloat16_export_is_smaller_and_loads_as_float32(run, tmp_path, capsys):
    """``--dtype bfloat16`` stores the rounded weights (about half the bytes of the
    arrays); loading gives float32 arrays equal to the trained ones rounded to bfloat16,
    the model runs on them, and exporting that again changes nothing."""
    full, half = tmp_path / "f32", tmp_path / "bf16"
    assert export.main(["--checkpoint", str(run), "--out", str(full)]) == 0
    assert export.main(["--checkpoint", str(run), "--out", str(half), "--dtype", "bfloat16"]) == 0
    assert "MB)" in capsys.readouterr().out
    size = lambda p: sum(f.stat().st_size for f in p.rglob("*") if f.is_file())
    assert size(half / "params") < 0.7 * size(full / "params")

    trained, back = checkpoint.Bundle.load(run), checkpoint.Bundle.load(half)
    assert back.info["params_dtype"] == "bfloat16" and back.config == trained.config
    leaves = jax.tree.leaves(back.params)
    assert leaves and all(np.asarray(x).dtype == np.float32 for x in leaves)
    rounded = jax.tree.map(lambda x: np.asarray(x).astype(jnp.bfloat16).astype(np.float32),
                           trained.params)
    assert checkpointer.params_digest(back.params) == checkpointer.params_digest(rounded)
    assert checkpointer.params_digest(back.params) != checkpointer.params_digest(trained.params)

    again = back.export(tmp_path / "again", dtype="bfloat16")
    assert (checkpointer.params_digest(checkpoint.Bundle.load(again).params)
            == checkpointer.params_digest(back.params))

    feats = np.random.default_rng(0).normal(size=(40, trained.config.audio_dim))
    (a,), (b,) = (generate.generate_poses(m, [feats.astype(np.float32)], genre_ids=[0])
                  for m in (trained, back))
    assert np.all(np.isfinite(b)) and np.abs(a - b).max() < 0.1


def test_unknown_storage_dtype_is_refused(run, tmp_path):
    with pytest.raises(checkpoint.CheckpointError, match="float16"):
        checkpoint.Bundle.load(run).export(tmp_path / "m", dtype="float16")
    assert not (tmp_path / "m").exists()
