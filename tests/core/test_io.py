"""dancejax.core.io: whole files or nothing, never a silent overwrite; dancejax.core.errors:
one line."""

from __future__ import annotations

import argparse
import os
import re

import numpy as np
import pytest

from dancejax.core import errors, io


def test_write_bytes_whole_and_no_clobber(tmp_path):
    p = tmp_path / "a.bin"
    assert io.write_bytes(p, b"one") == p and p.read_bytes() == b"one"
    with pytest.raises(FileExistsError, match="overwrite"):
        io.write_bytes(p, b"two")
    assert p.read_bytes() == b"one"
    io.write_text(p, "zwei ü", overwrite=True)
    assert p.read_text(encoding="utf-8") == "zwei ü"
    assert sorted(x.name for x in tmp_path.iterdir()) == ["a.bin"]  # no temporary left


def test_atomic_path_keeps_the_suffix_and_removes_a_failed_write(tmp_path):
    entry = tmp_path / "features.npz"
    with io.atomic_path(entry) as tmp:
        assert tmp.parent == tmp_path and tmp.name.endswith(".npz") and not tmp.exists()
        np.savez(tmp, x=np.arange(3))  # np.savez would append .npz to another name
    with np.load(entry) as z:
        np.testing.assert_array_equal(z["x"], np.arange(3))
    with pytest.raises(RuntimeError, match="boom"):
        with io.atomic_path(tmp_path / "half.txt") as tmp:
            tmp.write_text("half")
            raise RuntimeError("boom")
    assert sorted(x.name for x in tmp_path.iterdir()) == ["features.npz"]


def test_a_file_that_appears_while_writing_is_kept(tmp_path):
    p = tmp_path / "late.txt"
    with pytest.raises(FileExistsError):
        with io.atomic_path(p) as tmp:
            tmp.write_text("mine")
            p.write_text("theirs")  # another program got there first
    assert p.read_text() == "theirs" and sorted(x.name for x in tmp_path.iterdir()) == [
        "late.txt"]


def test_folders_move_into_place_and_replace_only_with_overwrite(tmp_path):
    out = tmp_path / "model"
    with io.atomic_path(out) as tmp:
        tmp.mkdir()
        (tmp / "a").write_text("1")
    assert (out / "a").read_text() == "1"
    with pytest.raises(FileExistsError):
        with io.atomic_path(out) as tmp:
            tmp.mkdir()
    with io.atomic_path(out, overwrite=True) as tmp:
        tmp.mkdir()
        (tmp / "b").write_text("2")
    assert sorted(x.name for x in out.iterdir()) == ["b"]
    assert sorted(x.name for x in tmp_path.iterdir()) == ["model"]


def test_write_failure_leaves_nothing(tmp_path, monkeypatch):
    def no_space(fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "fsync", no_space)
    with pytest.raises(io.DiskFullError) as e:
        io.write_text(tmp_path / "x.txt", "text")
    # one line: the file, the cause, the room left once the temporary file is gone
    assert re.fullmatch(rf"{re.escape(str(tmp_path / 'x.txt'))}: no space left on device "
                        rf"\(\d+(\.\d)? [kMG]B free on that disk\)", str(e.value)), str(e.value)
    assert isinstance(e.value, OSError) and e.value.errno == 28
    assert list(tmp_path.iterdir()) == []


def test_a_cache_folder_that_cannot_be_written_warns_once(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    with pytest.warns(io.CacheWarning) as caught:
        for k in range(3):  # three entries, one warning: the folder is named once
            got = io.cached_array(blocker / "cache" / f"e{k}.npz", lambda: np.arange(k))
            np.testing.assert_array_equal(got, np.arange(k))
    assert len(caught) == 1
    assert str(caught[0].message) == (f"{blocker / 'cache'}: cannot write the cache: not a "
                                      f"directory; going on without it")


@pytest.mark.parametrize("error, code", [(errors.DancejaxError("x.bvh: bad"), 2),
                                         (OSError(2, "No such file", "y.wav"), 2),
                                         (KeyboardInterrupt(), 130)])
def test_run_answers_expected_errors_in_one_line(error, code, capsys):
    def command(args):
        raise error

    assert errors.run(command, argparse.Namespace(debug=False)) == code
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err


def test_run_lets_bugs_and_debug_through():
    def bug(args):
        raise ZeroDivisionError("a bug")

    with pytest.raises(ZeroDivisionError):
        errors.run(bug, argparse.Namespace(debug=False))

    def bad(args):
        raise errors.DancejaxError("x")

    with pytest.raises(errors.DancejaxError):
        errors.run(bad, argparse.Namespace(debug=True))
