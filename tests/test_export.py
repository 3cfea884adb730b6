"""python -m dancejax.export: a training checkpoint -> a params-only inference model."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import build_corpus
from dancejax import checkpoint, export, sample_lib, train_lib
from dancejax.config import get_config


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    root = tmp_path_factory.mktemp("export")
    corpus = build_corpus(root / "corpus")
    workdir = root / "run"
    train_lib.train(get_config("tiny", epochs=2), workdir, corpus, cache_dir=root / "cache",
                    progress=False, log=lambda s: None)
    return workdir


def test_export_matches_the_checkpoint_and_is_smaller(run, tmp_path):
    out = tmp_path / "model"
    assert export.main(["--checkpoint", str(run), "--out", str(out)]) == 0
    a, b = sample_lib.load_model(run), sample_lib.load_model(out)
    assert checkpoint.params_digest(a.params) == checkpoint.params_digest(b.params)
    assert a.config == b.config and a.genres == b.genres
    np.testing.assert_array_equal(a.stats.audio_mean, b.stats.audio_mean)
    size = lambda p: sum(f.stat().st_size for f in p.rglob("*") if f.is_file())  # noqa: E731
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
