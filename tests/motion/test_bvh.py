"""Tests for dancejax.motion.bvh: fixtures with real quirks, round trips, every error path."""

from __future__ import annotations

import gzip
import os
import re
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dancejax.motion import bvh

DATA = Path(__file__).resolve().parents[1] / "data"
FIXTURES = sorted(DATA.glob("*.bvh*"))
SHARED = Path(__file__).resolve().parents[2] / "data"  # the bundled corpus


def real_clip() -> Path:
    clips = sorted(SHARED.glob("*/motion/*.bvh.gz"))
    if not clips:
        pytest.skip(f"no CMU clips under {SHARED} (the bundled corpus is missing)")
    return clips[0]


# A small clip whose line numbers the error tests below refer to.
BASE = """HIERARCHY
ROOT Hips
{
\tOFFSET 0 0 0
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
\tJOINT mixamorig:Spine
\t{
\t\tOFFSET 0 10 0
\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\tEnd Site
\t\t{
\t\t\tOFFSET 0 5 0
\t\t}
\t}
}
MOTION
Frames: 3
Frame Time: 0.0333333
0 90 0 0 0 0 0 0 0
1 90 0 10 0 0 5 0 0
2 90 0 20 0 0 10 0 0
"""
BASE_LINES = BASE.splitlines()


def text_with(edits: dict[int, str | None] | None = None, *, upto: int | None = None,
              insert: dict[int, str] | None = None) -> str:
    """BASE with 1-based line ``edits`` (None deletes), cut after line ``upto``."""
    lines = list(BASE_LINES[:upto] if upto else BASE_LINES)
    for n, new in sorted((edits or {}).items(), reverse=True):
        if new is None:
            del lines[n - 1]
        else:
            lines[n - 1] = new
    for n, new in sorted((insert or {}).items(), reverse=True):
        lines.insert(n, new)
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------------------
# fixtures and round trips
# --------------------------------------------------------------------------------------


def test_base_parses():
    m = bvh.parse(BASE)
    assert m.names == ("Hips", "mixamorig:Spine")
    assert m.parents.tolist() == [-1, 0]
    assert m.values.shape == (3, 9) and m.num_frames == 3 and m.num_joints == 2
    assert m.channel_slices == (slice(0, 6), slice(6, 9))
    assert m.end_sites == ((1, (0.0, 5.0, 0.0)),)
    assert m.fps == pytest.approx(30.0, rel=1e-5)


def test_mixamo_fixture_quirks():
    raw = (DATA / "mixamo_crlf.bvh").read_bytes()
    assert raw.count(b"\r\n") == raw.count(b"\n") and b"\t" in raw  # really CRLF + tabs
    m = bvh.read(DATA / "mixamo_crlf.bvh")
    assert m.names == ("mixamorig:Hips", "mixamorig:Spine", "mixamorig:Head",
                       "mixamorig:Left Arm", "mixamorig:LeftUpLeg")
    assert m.parents.tolist() == [-1, 0, 1, 1, 0]
    assert m.channels[1] == ("Xrotation", "Yrotation", "Zrotation")
    assert m.channels[2] == ("Yrotation", "Xrotation", "Zrotation")
    # a non-root joint with rotation channels before its position channels
    assert m.channels[3] == ("Zrotation", "Xrotation", "Yrotation",
                             "Xposition", "Yposition", "Zposition")
    assert [j for j, _ in m.end_sites] == [2, 3, 4]
    np.testing.assert_array_equal(m.offsets[0], [0, 98.5, 0])
    assert m.values.shape == (4, 21)
    np.testing.assert_array_equal(m.values[:, m.channel_slices[3]][:, 3:], [[15, 20, 0]] * 4)
    assert m.frame_time == 0.0333333


def test_cmu_style_gz_fixture():
    raw = gzip.decompress((DATA / "cmu_style.bvh.gz").read_bytes())
    assert b"\r\n" in raw and b"ROOT hip\n" in raw  # mixed line endings, as in CMU files
    m = bvh.read(str(DATA / "cmu_style.bvh.gz"))
    assert m.names == ("hip", "abdomen", "chest", "rShldr", "rThigh")
    assert m.channels[0] == ("Xposition", "Yposition", "Zposition",
                             "Zrotation", "Yrotation", "Xrotation")
    assert m.values.shape == (3, 18) and m.values[2, 5] == -854.612
    assert len(m.end_sites) == 3


def test_two_roots_fixture():
    m = bvh.read(DATA / "two_roots.bvh")
    assert m.names == ("base", "arm", "hand", "prop")
    assert m.parents.tolist() == [-1, 0, 1, -1]
    assert m.channels[1] == ("Zrotation", "Xrotation", "Yrotation")  # was lower case
    assert m.channels[2] == ()  # no CHANNELS line
    assert m.end_sites == ((2, (0.5, 0.0, 0.0)), (2, (0.0, 0.5, 0.0)))
    assert m.frame_time == 0.04 and m.values.shape == (2, 9)


@pytest.mark.parametrize("path", FIXTURES, ids=lambda p: p.name)
@pytest.mark.parametrize("suffix", [".bvh", ".bvh.gz"])
def test_fixture_round_trip(path, suffix, tmp_path):
    m = bvh.read(path)
    out = bvh.write(m, tmp_path / ("copy" + suffix))
    m2 = bvh.read(out)
    assert m2.allclose(m, rtol=0, atol=0)  # exact: shortest repr round-trips bit for bit
    np.testing.assert_array_equal(m2.values, m.values)
    assert m2.end_sites == m.end_sites and m2.channels == m.channels
    text = bvh.format(m)
    assert bvh.format(bvh.parse(text)) == text  # formatting is stable
    assert "\r" not in text and "\n\tJOINT" in text


def test_format_precision_round_trip():
    rng = np.random.default_rng(0)
    m = bvh.parse(BASE)
    m = bvh.Motion(m.names, m.parents, m.offsets, m.channels, m.end_sites, m.frame_time,
                   rng.normal(size=(5, 9)) * 100)
    exact = bvh.parse(bvh.format(m))
    np.testing.assert_array_equal(exact.values, m.values)
    short = bvh.parse(bvh.format(m, precision=9))
    assert short.allclose(m, rtol=1e-6)
    assert not np.array_equal(short.values, m.values)
    with pytest.raises(ValueError):
        bvh.format(m, precision=0)


def test_real_clip_round_trip(tmp_path):
    path = real_clip()
    t0 = time.perf_counter()
    m = bvh.read(path)
    elapsed = time.perf_counter() - t0
    assert elapsed < 2.0, f"read took {elapsed:.2f} s"  # ~0.1 s alone; CPUs are shared
    assert m.num_joints == 43 and m.values.shape[1] == 132 and len(m.end_sites) == 14
    assert m.names[0] == "hip" and m.parents[0] == -1
    assert m.channels[0] == ("Xposition", "Yposition", "Zposition",
                             "Zrotation", "Yrotation", "Xrotation")
    assert all(c == ("Zrotation", "Xrotation", "Yrotation") for c in m.channels[1:])
    assert m.fps == pytest.approx(120.0, rel=1e-6)
    np.testing.assert_array_equal(m.values[0, 3:6], 0.0)  # root unrotated in frame 1
    out = bvh.write(m, tmp_path / path.name)
    m2 = bvh.read(out)
    assert m2.allclose(m, rtol=0, atol=0)
    text = bvh.format(m2)
    assert bvh.format(bvh.parse(text)) == text
    # and with 9 significant digits: within 1e-6 relative
    assert bvh.read(bvh.write(m, tmp_path / "p9.bvh", precision=9)).allclose(m, rtol=1e-6)


# --------------------------------------------------------------------------------------
# errors: file, line, cause
# --------------------------------------------------------------------------------------

ERRORS = {
    # name: (text, line or None, words in the cause)
    "too few values": (text_with({20: "1 90 0 10 0 0 5 0"}), 20, "expected 9 values, got 8"),
    "too many values": (text_with({21: "2 90 0 20 0 0 10 0 0 0"}), 21, "expected 9 values"),
    "non-numeric": (text_with({19: "0 90 0 1.0abc 0 0 0 0 0"}), 19, "'1.0abc' is not a number"),
    "underscore": (text_with({19: "0 90 0 1_0 0 0 0 0 0"}), 19, "not a number"),
    "nan": (text_with({20: "1 90 0 nan 0 0 5 0 0"}), 20, "not finite"),
    "inf": (text_with({21: "2 90 0 20 0 0 10 0 inf"}), 21, "not finite"),
    "-infinity": (text_with({19: "-infinity 90 0 0 0 0 0 0 0"}), 19, "not finite"),
    "nan offset": (text_with({8: "\t\tOFFSET 0 nan 0"}), 8, "not finite"),
    "bad offset": (text_with({8: "\t\tOFFSET 0 x 0"}), 8, "not a number"),
    "short offset": (text_with({8: "\t\tOFFSET 0 10"}), 8, "OFFSET needs 3 numbers"),
    "missing HIERARCHY": (text_with({1: None}), 1, "expected 'HIERARCHY'"),
    "missing MOTION": (text_with(upto=15), 15, "missing MOTION"),
    "MOTION line deleted": (text_with({16: None}), 16, "unexpected 'Frames: 3'"),
    "missing close brace": (text_with({14: None}), 15, "missing '}'"),
    "extra close brace": (text_with(insert={15: "}"}), 16, "unbalanced '}'"),
    "missing open brace": (text_with({7: None}), 7, "expected '{' after JOINT mixamorig:Spine"),
    "stray open brace": (text_with(insert={5: "{"}), 6, "unexpected '{'"),
    "no OFFSET": (text_with({12: None}), 12, "has no OFFSET"),
    "hierarchy cut in a joint": (text_with(upto=9), 9, "is not closed"),
    "hierarchy cut at End Site": (text_with(upto=10), 10, "End Site has no '{'"),
    "motion cut mid-line": (BASE[: BASE.index("1 90 0 10") + 9], 20, "expected 9 values, got 4"),
    "motion cut at a line end": (text_with(upto=19), 17, "Frames: 3 but 1 frame lines"),
    "Frames too many": (text_with({17: "Frames: 4"}), 17, "Frames: 4 but 3 frame lines"),
    "Frames too few": (text_with({17: "Frames: 2"}), 17, "Frames: 2 but 3 frame lines"),
    "zero frames": (text_with({17: "Frames: 0"}, upto=18), 17, "no frames"),
    "Frames not whole": (text_with({17: "Frames: 3.5"}), 17, "not a whole number"),
    "missing Frame Time": (text_with({18: None}), 18, "expected 'Frame Time:'"),
    "zero Frame Time": (text_with({18: "Frame Time: 0"}), 18, "must be positive"),
    "cut before Frames": (text_with(upto=16), 16, "missing 'Frames:'"),
    "unknown channel": (text_with({9: "\t\tCHANNELS 3 Zrotation Wrotation Yrotation"}), 9,
                        "unknown channel 'Wrotation'"),
    "repeated channel": (text_with({9: "\t\tCHANNELS 3 Zrotation Zrotation Yrotation"}), 9,
                         "listed twice"),
    "channel count": (text_with({9: "\t\tCHANNELS 2 Zrotation Xrotation Yrotation"}), 9,
                      "CHANNELS 2 lists 3 names"),
    "duplicate joint": (text_with({6: "\tJOINT Hips"}), 6, "duplicate joint name 'Hips'"),
    "nameless joint": (text_with({6: "\tJOINT   "}), 6, "JOINT without a name"),
    "junk keyword": (text_with(insert={8: "\t\tSCALE 1 1 1"}), 9, "unexpected 'SCALE 1 1 1'"),
    "JOINT in End Site": (text_with(insert={11: "JOINT x"}), 12, "inside End Site"),
    "NUL byte": (text_with({20: "1 90 0 10\x00 0 0 5 0 0"}), 20, "NUL"),
    "empty file": ("", None, "empty file"),
    "blank file": ("\n \r\n\t\n", None, "empty file"),
    "no channels": ("HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\n}\nMOTION\nFrames: 1\n"
                    "Frame Time: 1\n1\n", None, "no channels"),
}


@pytest.mark.parametrize("newline", ["\n", "\r\n"], ids=["LF", "CRLF"])
@pytest.mark.parametrize("name", list(ERRORS))
def test_parse_errors(name, newline):
    text, line, cause = ERRORS[name]
    text = text.replace("\n", newline)
    with pytest.raises(bvh.BvhError) as info:
        bvh.parse(text, source="clip.bvh")
    where = "clip.bvh" if line is None else f"clip.bvh:{line}"
    assert str(info.value).startswith(where + ": "), str(info.value)
    assert cause in str(info.value)
    assert info.value.line == line and info.value.source == "clip.bvh"


def test_default_source_name():
    with pytest.raises(bvh.BvhError, match=r"^<string>:20: expected 9 values"):
        bvh.parse(ERRORS["too few values"][0])


@pytest.mark.parametrize("name", ["too few values", "nan", "missing MOTION", "zero frames"])
@pytest.mark.parametrize("suffix", [".bvh", ".bvh.gz"])
def test_read_errors_name_the_file(name, suffix, tmp_path):
    text, line, cause = ERRORS[name]
    path = tmp_path / ("broken" + suffix)
    data = text.encode()
    path.write_bytes(gzip.compress(data) if suffix.endswith(".gz") else data)
    with pytest.raises(bvh.BvhError, match="^" + re.escape(f"{path}:{line}: ")) as info:
        bvh.read(path)
    assert cause in str(info.value)


def test_read_bad_paths(tmp_path):
    for path, cause in [(tmp_path / "missing.bvh", "No such file"),
                        (tmp_path, "Is a directory")]:
        with pytest.raises(bvh.BvhError, match=cause) as info:
            bvh.read(path)
        assert str(path) in str(info.value)
    gz = gzip.compress(BASE.encode())
    (tmp_path / "notgzip.bvh.gz").write_bytes(b"this is not gzip data")
    (tmp_path / "cut.bvh.gz").write_bytes(gz[: len(gz) // 2])
    flipped = bytearray(gz)
    flipped[len(gz) // 2] ^= 0xFF
    (tmp_path / "flipped.bvh.gz").write_bytes(bytes(flipped))
    for name in ("notgzip.bvh.gz", "cut.bvh.gz", "flipped.bvh.gz"):
        with pytest.raises(bvh.BvhError, match=name):
            bvh.read(tmp_path / name)


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="root reads anything")
def test_read_unreadable(tmp_path):
    path = tmp_path / "secret.bvh"
    path.write_text(BASE)
    path.chmod(0)
    with pytest.raises(bvh.BvhError, match="secret.bvh: cannot read"):
        bvh.read(path)


def test_random_and_undecodable_bytes(tmp_path):
    rng = np.random.default_rng(0)
    junk = rng.integers(0, 256, size=2000, dtype=np.uint8).tobytes()
    path = tmp_path / "junk.bvh"
    path.write_bytes(junk)
    with pytest.raises(bvh.BvhError, match="junk.bvh"):
        bvh.read(path)
    latin1 = BASE.replace("mixamorig:Spine", "Rücken").encode("latin-1")
    with pytest.raises(bvh.BvhError, match=r"^<string>:6: not UTF-8"):
        bvh.parse(latin1)
    assert bvh.parse(BASE.encode("utf-8-sig")).names[0] == "Hips"  # a BOM is fine


# --------------------------------------------------------------------------------------
# fuzzing: only BvhError ever escapes
# --------------------------------------------------------------------------------------

FUZZ_BASE = (DATA / "mixamo_crlf.bvh").read_bytes()


@st.composite
def mutated(draw) -> bytes:
    data = FUZZ_BASE
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.sampled_from(["truncate", "delete_line", "flip", "insert", "dup_line"]))
        if kind == "truncate":
            data = data[: draw(st.integers(0, len(data)))]
        elif kind in ("delete_line", "dup_line"):
            lines = data.split(b"\n")
            k = draw(st.integers(0, len(lines) - 1))
            lines[k:k + 1] = [] if kind == "delete_line" else [lines[k], lines[k]]
            data = b"\n".join(lines)
        elif data:
            i = draw(st.integers(0, len(data) - 1))
            b = draw(st.sampled_from(list(b"0123456789.-e \t\r\n{}:_nif")) | st.integers(0, 255))
            data = data[:i] + bytes([b]) + data[i + (kind == "flip"):]
    return data


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mutated())
def test_fuzz_only_bvh_error(data):
    try:
        m = bvh.parse(data, source="fuzz.bvh")
    except bvh.BvhError as e:
        assert str(e).startswith("fuzz.bvh")
    else:  # whatever was accepted must round-trip
        assert bvh.parse(bvh.format(m)).allclose(m, rtol=0, atol=0)


def test_fuzz_gzip_only_bvh_error(tmp_path):
    gz = (DATA / "cmu_style.bvh.gz").read_bytes()
    rng = np.random.default_rng(1)
    for k in range(60):
        data = bytearray(gz)
        if k % 3 == 0:
            data = data[: rng.integers(0, len(data))]
        else:
            data[rng.integers(0, len(data))] = rng.integers(0, 256)
        path = tmp_path / f"f{k}.bvh.gz"
        path.write_bytes(bytes(data))
        try:
            bvh.read(path)
        except bvh.BvhError as e:
            assert f"f{k}.bvh.gz" in str(e)


# --------------------------------------------------------------------------------------
# write: atomic, never overwrites silently
# --------------------------------------------------------------------------------------


def test_write_refuses_to_overwrite(tmp_path):
    m = bvh.parse(BASE)
    path = tmp_path / "clip.bvh"
    path.write_text("precious")
    with pytest.raises(FileExistsError):
        bvh.write(m, path)
    assert path.read_text() == "precious"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clip.bvh"]
    bvh.write(m, path, overwrite=True)
    assert bvh.read(path).allclose(m, rtol=0, atol=0)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clip.bvh"]


def test_write_gz_is_gzip_and_deterministic(tmp_path):
    m = bvh.read(DATA / "mixamo_crlf.bvh")
    a = bvh.write(m, tmp_path / "a.bvh.gz").read_bytes()
    b = bvh.write(m, tmp_path / "b.bvh.gz").read_bytes()
    assert a[:2] == b"\x1f\x8b" and a == b
    assert gzip.decompress(a).decode() == bvh.format(m)


def test_write_failure_leaves_nothing(tmp_path, monkeypatch):
    m = bvh.parse(BASE)

    def broken_fsync(fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "fsync", broken_fsync)
    for name in ("clip.bvh", "clip.bvh.gz"):  # one line naming the file (dancejax.core.io)
        with pytest.raises(OSError, match=rf"{re.escape(str(tmp_path / name))}: no space "
                                          r"left on device \("):
            bvh.write(m, tmp_path / name, overwrite=name.endswith(".gz"))
    assert list(tmp_path.iterdir()) == []
    monkeypatch.undo()
    with pytest.raises(FileNotFoundError):
        bvh.write(m, tmp_path / "no" / "such" / "dir.bvh")
    assert list(tmp_path.iterdir()) == []


def test_write_keeps_umask_permissions(tmp_path):
    old = os.umask(0o022)
    try:
        path = bvh.write(bvh.parse(BASE), tmp_path / "clip.bvh")
    finally:
        os.umask(old)
    assert path.stat().st_mode & 0o777 == 0o644


# --------------------------------------------------------------------------------------
# Motion construction
# --------------------------------------------------------------------------------------


def test_motion_is_frozen_and_read_only():
    m = bvh.parse(BASE)
    with pytest.raises(Exception):
        m.frame_time = 1.0
    with pytest.raises(ValueError):
        m.values[0, 0] = 1.0


@pytest.mark.parametrize("change", [
    dict(names=("Hips", "Hips")),
    dict(names=("Hips", " Spine")),
    dict(names=("Hips", "a\nb")),
    dict(parents=np.array([-1, 1])),
    dict(parents=np.array([0, -1])),
    dict(parents=np.array([-1.0, 0.0])),
    dict(offsets=np.zeros((2, 2))),
    dict(offsets=np.full((2, 3), np.nan)),
    dict(channels=(("Xposition",), ("Wrotation",))),
    dict(channels=(("Xposition", "Xposition"), ())),
    dict(end_sites=((5, (0.0, 0.0, 0.0)),)),
    dict(end_sites=((0, (0.0, 0.0)),)),
    dict(frame_time=0.0),
    dict(frame_time=float("nan")),
    dict(values=np.zeros((0, 9))),
    dict(values=np.zeros((3, 8))),
    dict(values=np.full((3, 9), np.inf)),
])
def test_motion_validation(change):
    import dataclasses

    with pytest.raises(ValueError):
        dataclasses.replace(bvh.parse(BASE), **change)


def test_motion_not_depth_first_is_rejected():
    # joints 0 -> 1, 0 -> 2, then 3 under 1: not the order a file can be written in
    with pytest.raises(ValueError, match="depth-first"):
        bvh.Motion(("a", "b", "c", "d"), np.array([-1, 0, 0, 1]), np.zeros((4, 3)),
                   (("Xrotation",),) * 4, (), 0.1, np.zeros((1, 4)))
