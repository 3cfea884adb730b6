"""python -m dancejax data (dancejax.corpus.summary): the summary of a corpus, bad corpora in
one line, and the bundled corpus against its manifest."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from dancejax.corpus import summary

from conftest import build_corpus, shared_data_or_skip


def test_summary_cli(tiny_corpus, capsys):
    assert summary.main(["--data", str(tiny_corpus), "--summary"]) == 0
    out = capsys.readouterr().out
    assert "salsa" in out and "indian" in out and "total" in out
    assert summary.main(["--data", str(tiny_corpus), "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    salsa = next(r for r in rows if r["genre"] == "salsa")
    assert salsa["clips"] == 2
    assert salsa["motion_frames"] == 399 + 439  # reference frames excluded
    assert salsa["songs"] == 2 and salsa["music_minutes"] == pytest.approx(9 / 60, rel=1e-3)


def test_summary_cli_bad_corpus_one_line(tmp_path, capsys):
    assert summary.main(["--data", str(tmp_path / "nope")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "nope" in err


def test_summary_cli_bad_bvh_one_line(tmp_path, capsys):
    root = build_corpus(tmp_path / "c")
    (root / "salsa" / "motion" / "take0_01.bvh").write_text("HIERARCHY\nROOT x\n{\n")
    assert summary.main(["--data", str(root)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "take0_01.bvh" in err


def manifest_motion(root: Path) -> dict[str, list[int]]:
    """Per genre the frame count of each clip, as the corpus's MANIFEST.md table lists it
    (``| <genre>/motion/<clip>.bvh.gz | source | trial | joints | channels | frames | ...``)."""
    out: dict[str, list[int]] = {}
    for line in (root / "MANIFEST.md").read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) > 5 and "/motion/" in cells[0] and cells[5].isdigit():
            out.setdefault(cells[0].split("/")[0], []).append(int(cells[5]))
    return out


def test_real_corpus_summary():
    root = shared_data_or_skip()
    rows = {r["genre"]: r for r in summary.summary(root)}
    listed = manifest_motion(root)
    assert set(listed) == set(rows) == {"salsa", "indian"}
    for genre, frames in listed.items():
        assert rows[genre]["clips"] == len(frames)
        # every file starts with one reference frame, which the summary leaves out
        assert rows[genre]["motion_frames"] == sum(frames) - len(frames)
    assert rows["salsa"]["takes"] == len(listed["salsa"]) // 2  # two partners per take
