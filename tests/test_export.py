"""python -m dancejax.export: a training checkpoint -> a params-only inference model."""

from __future__ import annotations

import numpy as np
import pytest

from dancejax import checkpoint, export


@pytest.fixture(scope="module")
def run(tiny_run):
    return tiny_run.workdir


def test_export_matches_the_checkpoint_and_is_smaller(run, tmp_path):
    out = tmp_path / "model"
    assert export.main(["--checkpoint", str(run), "--out", str(out)]) == 0
    a, b = checkpoint.Bundle.load(run), checkpoint.Bundle.load(out)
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
