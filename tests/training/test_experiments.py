"""A run's record in the repo (experiments/NAME) and the curves of several runs."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from PIL import Image

from dancejax.training import experiments


def _run(folder: Path, losses: list[float], *, results: bool = True) -> Path:
    folder.mkdir(parents=True)
    (folder / "config.json").write_text(json.dumps({"teacher_forcing": 0.3}) + "\n")
    (folder / "history.jsonl").write_text("".join(
        json.dumps({"epoch": i + 1, "step": 50 * (i + 1), "val_loss": v}) + "\n"
        for i, v in enumerate(losses)))
    if results:
        (folder / "results.json").write_text("{}\n")
    (folder / "checkpoints").mkdir()
    (folder / "checkpoints" / "big").write_bytes(b"x" * 1000)
    return folder


def test_record_copies_the_small_files_only(tmp_path):
    run = _run(tmp_path / "run", [1.0, 0.8])
    dest = tmp_path / "experiments" / "tf30"
    written = experiments.record(run, dest)
    assert sorted(p.name for p in written) == ["config.json", "history.jsonl", "results.json"]
    assert sorted(p.name for p in dest.iterdir()) == ["config.json", "history.jsonl",
                                                      "results.json"]
    assert experiments.record(run, dest) == []  # the same bytes: nothing to write
    # the run went on: a different history is refused unless --overwrite
    with open(run / "history.jsonl", "a") as f:
        f.write(json.dumps({"epoch": 3, "step": 150, "val_loss": 0.7}) + "\n")
    with pytest.raises(experiments.ExperimentError, match="history.jsonl already there"):
        experiments.record(run, dest)
    assert len((dest / "history.jsonl").read_text().splitlines()) == 2
    assert [p.name for p in experiments.record(run, dest, overwrite=True)] == ["history.jsonl"]
    assert len((dest / "history.jsonl").read_text().splitlines()) == 3


def test_record_of_a_folder_that_is_not_a_run(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    with pytest.raises(experiments.ExperimentError, match="no config.json, history.jsonl"):
        experiments.record(tmp_path / "empty", tmp_path / "dest")
    assert not (tmp_path / "dest").exists()
    code = experiments.main(["record", str(tmp_path / "empty"), str(tmp_path / "dest")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "not a training run" in err


def test_curves_png_one_line_per_run(tmp_path, capsys):
    a = _run(tmp_path / "tf0", [1.2, 1.0, 0.9], results=False)
    b = _run(tmp_path / "tf30", [1.1, 0.8, 0.7, 0.6])
    out = tmp_path / "val.png"
    assert experiments.main(["curves", "--out", str(out), f"0%={a}", f"30%={b}",
                             "--until-step", "150"]) == 0
    assert f"wrote {out}" in capsys.readouterr().out
    with Image.open(out) as im:
        assert im.format == "PNG" and im.size == (700, 400)
    assert experiments.main(["curves", "--out", str(out), f"a={a}"]) == 2  # exists
    assert "exists" in capsys.readouterr().err
    with pytest.raises(experiments.ExperimentError, match="no record with 'val_fk'"):
        experiments.curves({"a": a}, tmp_path / "k.png", key="val_fk")
    with pytest.raises(experiments.ExperimentError, match="expected NAME=FOLDER"):
        experiments._named(["tf0"])
    with pytest.raises(experiments.ExperimentError, match="no history.jsonl"):
        experiments.curves({"x": tmp_path}, tmp_path / "x.png")
    assert sorted(p.name for p in tmp_path.glob("*.png")) == ["val.png"]
