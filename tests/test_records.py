"""The experiment records kept in the repo (`experiments/RUN/`) and EXPERIMENTS.md, which
cites them: each run the report names has its record, every file the report links to
exists, and the report's figures are the ones its runs' `results.json` hold.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
RECORDS = REPO / "experiments"
REPORT = REPO / "EXPERIMENTS.md"

# runs trained for section 7, with their history: record -> the epoch evaluated
TRAINED = {"thesis": 40, "tf0": 10, "salsa-only": 10, "indian-only": 10}
# sections 7's and 10's evaluations of a checkpoint whose history is another record's (or none)
EVALUATED = ("tf30-step500", "bundled", "filter-order1", "filter-none", "beat-sync")


def _results(run: str) -> dict:
    return json.loads((RECORDS / run / "results.json").read_text())


def _history(run: str) -> list[dict]:
    lines = (RECORDS / run / "history.jsonl").read_text().splitlines()
    return [json.loads(line) for line in lines if line.strip()]


@pytest.mark.parametrize("run", sorted(TRAINED))
def test_trained_run_has_its_whole_record(run):
    names = {p.name for p in (RECORDS / run).iterdir()}
    assert {"config.json", "history.jsonl", "results.json"} <= names
    assert any(n.startswith("prediction-") and n.endswith(".png") for n in names)
    history = _history(run)
    assert [h["epoch"] for h in history] == list(range(1, len(history) + 1))
    assert history[-1]["epoch"] == TRAINED[run] == _results(run)["epoch"]


def test_every_file_the_report_names_exists():
    text = REPORT.read_text()
    paths = set(re.findall(r"experiments/[\w.*-]+(?:/[\w.*-]+)?", text))
    paths = {p.rstrip(".") for p in paths if "RUN" not in p}  # RUN: a placeholder
    assert len(paths) > 10, "the report names almost no record"
    missing = sorted(p for p in paths if not any(REPO.glob(p)))  # prediction-*.png: a glob
    assert missing == []


@pytest.mark.parametrize("run", sorted(TRAINED) + list(EVALUATED))
def test_report_quotes_the_runs_figures(run):
    """Each genre's FID_k, rounded as the tables print it, is in the report: a table typed
    from another run, or left behind by a re-evaluation, fails here."""
    text = REPORT.read_text()
    genres = _results(run)["genres"]
    assert genres, f"{run}: no genre measured"
    for genre, entry in genres.items():
        fid = entry["rows"]["model"]["fid_k"]
        assert f"{fid:.1f}" in text, f"{run} {genre}: FID_k {fid:.1f} not in EXPERIMENTS.md"
