"""dancejax.corpus.files: a corpus's genres and files found, its takes, errors naming the path."""

from __future__ import annotations

from pathlib import Path

import pytest

from dancejax.corpus import files


def test_discover_finds_genres_and_files(tiny_corpus):
    corpus = files.discover(tiny_corpus)
    assert corpus.genres == ("indian", "salsa")
    assert [p.name for p in corpus.motion["salsa"]] == ["take0_01.bvh", "take0_02.bvh"]
    assert len(corpus.music["indian"]) == 2


@pytest.mark.parametrize("make", ["missing", "file", "empty"])
def test_discover_errors_name_the_path(tmp_path, make):
    path = tmp_path / "corpus"
    if make == "file":
        path.write_text("x")
    elif make == "empty":
        path.mkdir()
    with pytest.raises(files.DataError, match="corpus"):
        files.discover(path)


def test_take_of_groups_partners():
    assert files.take_of(Path("cmu60_01.bvh.gz")) == files.take_of(Path("cmu61_01.bvh.gz"))
    assert files.take_of(Path("cmu60_01.bvh.gz")) != files.take_of(Path("cmu60_02.bvh.gz"))
    assert files.take_of(Path("solo.bvh")) == "solo"
