"""Fuzzing the readers: mutated BVH files raise only BvhError; random or damaged audio
bytes raise only AudioError. Whatever still reads must be usable."""

from __future__ import annotations

import gzip
import re
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dancejax.motion import bvh
from dancejax.audio import decode, stft

DATA = Path(__file__).resolve().parent / "data"
# Real quirks to start from: CRLF lines, mixamorig: names, several End Sites, two roots.
SEEDS = tuple(gzip.decompress(p.read_bytes()) if p.suffix == ".gz" else p.read_bytes()
              for p in sorted(DATA.glob("*.bvh*")))
NUMBER = re.compile(rb"-?\d+(?:\.\d+)?(?:e-?\d+)?")
TOKENS = (b"nan", b"-inf", b"inf", b"1e999", b"1e-400", b"1.0abc", b"", b"1_0", b"0x10",
          b"--1", b"1,5", b"+", b".", b"\xd9\xa3", b"9" * 400, b"1 2", b"{", b"}", b"\x00")


@st.composite
def mutated_bvh(draw) -> bytes:
    """A real BVH file after 1-4 mutations: truncation, byte flips, deleted and duplicated
    lines, numbers replaced by other tokens."""
    data = draw(st.sampled_from(SEEDS))
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(st.sampled_from(("truncate", "flip", "delete", "duplicate", "number",
                                     "number")))  # numbers twice: they often still read
        if kind == "truncate":  # (an empty file is one case, not a fifth of them)
            data = data[:draw(st.integers(min(1, len(data)), len(data)))]
        elif kind == "flip" and data:
            i = draw(st.integers(0, len(data) - 1))
            data = data[:i] + bytes([data[i] ^ draw(st.integers(1, 255))]) + data[i + 1:]
        elif kind in ("delete", "duplicate"):
            lines = data.splitlines(keepends=True)
            if lines:
                i = draw(st.integers(0, len(lines) - 1))
                lines[i:i + 1] = [] if kind == "delete" else [lines[i], lines[i]]
                data = b"".join(lines)
        elif kind == "number":
            spans = [m.span() for m in NUMBER.finditer(data)]
            if spans:
                a, b = draw(st.sampled_from(spans))
                token = draw(st.one_of(st.sampled_from(TOKENS), st.floats().map(
                    lambda x: repr(x).encode()), st.integers().map(lambda x: b"%d" % x)))
                data = data[:a] + token + data[b:]
    return data


def check_bvh(data: bytes) -> None:
    try:
        motion = bvh.parse(data, source="fuzz.bvh")
    except bvh.BvhError as e:  # any other type fails the test
        msg = str(e)
        assert msg.startswith("fuzz.bvh") and "\n" not in msg and "\r" not in msg, msg
        # a real diagnosis, not parse()'s safety net catching a bug
        assert not e.cause.startswith("cannot parse ("), msg
        return
    again = bvh.parse(bvh.format(motion))  # what reads, writes and reads back the same
    assert again.allclose(motion, rtol=0, atol=0)


@settings(max_examples=1000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mutated_bvh())
def test_mutated_bvh_raises_only_bvh_error(data):
    check_bvh(data)


@settings(max_examples=100, deadline=None)
@given(mutated_bvh(), st.booleans())
def test_mutated_bvh_gz_files_raise_only_bvh_error(data, cut):
    packed = gzip.compress(data, mtime=0)
    if cut:  # a download cut short
        packed = packed[:len(packed) // 2]
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "clip.bvh.gz"
        path.write_bytes(packed)
        try:
            bvh.read(path)
        except bvh.BvhError as e:
            assert str(e).startswith(str(path)) and "\n" not in str(e)


def test_mutations_of_the_seeds_reach_both_outcomes():
    """The kinds of change the fuzzer makes are neither all fatal nor all harmless."""
    outcomes = set()
    rng = np.random.default_rng(0)
    for k in range(200):
        base = SEEDS[k % len(SEEDS)]
        i = int(rng.integers(len(base)))
        data = base[:i] + base[i + 1:] if k % 2 else base.replace(b"\n", b"\n\n", 1)
        try:
            bvh.parse(data)
            outcomes.add("read")
        except bvh.BvhError:
            outcomes.add("error")
    assert outcomes == {"read", "error"}


# --------------------------------------------------------------------------------------
# Audio
# --------------------------------------------------------------------------------------

MAGIC = (b"", b"RIFF\x24\x08\x00\x00WAVEfmt ", b"fLaC", b"OggS\x00\x02", b"ID3\x03\x00",
         b"\xff\xfb\x90\x64")


def _real_files() -> dict[str, bytes]:
    """0.2 s of a tone as wav, flac and ogg: real headers for the mutations to damage."""
    y = (0.3 * np.sin(2 * np.pi * 440 * np.arange(3200) / 16000)).astype(np.float32)
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for ext, fmt, sub in ((".wav", "WAV", "PCM_16"), (".flac", "FLAC", "PCM_16"),
                              (".ogg", "OGG", "VORBIS")):
            path = Path(tmp) / f"tone{ext}"
            sf.write(path, y, 16000, format=fmt, subtype=sub)
            out[ext] = path.read_bytes()
    return out


REAL = _real_files()


@st.composite
def audio_bytes(draw) -> tuple[str, bytes]:
    suffix = draw(st.sampled_from((".wav", ".mp3", ".ogg", ".flac")))
    if draw(st.booleans()):  # random bytes behind a plausible magic number
        data = draw(st.sampled_from(MAGIC)) + draw(st.binary(min_size=0, max_size=2048))
    else:  # a real file, damaged
        data = REAL[draw(st.sampled_from(sorted(REAL)))]
        for _ in range(draw(st.integers(1, 3))):
            if draw(st.booleans()):
                data = data[:draw(st.integers(0, len(data)))]
            elif data:
                i = draw(st.integers(0, len(data) - 1))
                data = data[:i] + bytes([data[i] ^ draw(st.integers(1, 255))]) + data[i + 1:]
    return suffix, data


@settings(max_examples=100, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(audio_bytes())
def test_random_audio_bytes_raise_only_audio_error(case):
    suffix, data = case
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"song{suffix}"
        path.write_bytes(data)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", decode.SilentAudioWarning)
            try:
                x = stft.features(path)
            except decode.AudioError as e:
                assert str(e).startswith(str(path)) and "\n" not in str(e)
            else:
                assert x.ndim == 2 and x.shape[1] == stft.FEATURE_DIM and len(x) >= 1
                assert np.isfinite(x).all()


@pytest.mark.parametrize("suffix", [".wav", ".mp3", ".ogg", ".flac"])
def test_random_bytes_of_each_kind(suffix, tmp_path):
    path = tmp_path / f"noise{suffix}"
    path.write_bytes(np.random.default_rng(7).bytes(4096))
    with pytest.raises(decode.AudioError, match=re.escape(str(path))):
        decode.load(path)
