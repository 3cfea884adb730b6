"""BVH motion files: ``parse(text) -> Motion``, ``format(Motion) -> text``, ``read``/``write``.

NumPy only. ``write`` is the exact inverse of ``read``: numbers are written with Python's
shortest round-trip ``repr``, so ``read(write(m))`` reproduces every value bit for bit
(pass ``precision=`` to trade that for smaller files).

What is read (what real files contain):

* ``CRLF``, ``LF``, lone ``CR`` or a mix of them; tabs or spaces; blank lines anywhere;
  keywords in any letter case; a UTF-8 byte-order mark.
* Any number of channels in any order on any joint (position channels on non-root
  joints too), joints without a ``CHANNELS`` line, several ``ROOT`` s, many End Sites.
* Joint names are the whole rest of the ``ROOT``/``JOINT`` line, stripped, so
  ``mixamorig:Hips`` and ``Left Arm`` survive.
* ``Frames:`` and ``Frame Time:`` with any whitespace, in either order; one frame per
  line with exactly as many values as there are channels.

Every problem raises :class:`BvhError` naming the file, the 1-based line (where there is
one) and the cause, e.g. ``clip.bvh:57: expected 132 values, got 131``.

Not detectable: a file cut inside the very last number of the last frame still has the
right number of values on every line, and is read with that last number shortened.

One concept, the BVH format (read, and its exact inverse written), so one module despite
its length.
"""

from __future__ import annotations

import dataclasses
import gzip
import itertools
import os
import re
import zlib
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np

from dancejax.core import io
from dancejax.core.errors import DancejaxError

__all__ = ["BvhError", "CHANNEL_NAMES", "Hierarchy", "Motion", "channel_slices",
           "check_hierarchy", "format", "frame_lines", "header", "parse", "read", "write",
           "write_frames"]

CHANNEL_NAMES = ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")
_CANONICAL = {c.lower(): c for c in CHANNEL_NAMES}

_FRAMES_RE = re.compile(r"frames\s*:\s*(.*)", re.IGNORECASE)
_FRAME_TIME_RE = re.compile(r"frame\s*time\s*:\s*(.*)", re.IGNORECASE)
_INT_RE = re.compile(r"[0-9]+")
_TRAILING_ZERO_RE = re.compile(r"\.0(?= |\n|$)")


class BvhError(DancejaxError, ValueError):
    """A BVH file that cannot be read. The message is ``source[:line]: cause``."""

    def __init__(self, source: str, line: int | None, cause: str):
        self.source = source
        self.line = line
        self.cause = cause
        where = source if line is None else f"{source}:{line}"
        super().__init__(f"{where}: {cause}")


# --------------------------------------------------------------------------------------
# Motion
# --------------------------------------------------------------------------------------


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, copy=True)
    a.setflags(write=False)
    return a


@dataclasses.dataclass(frozen=True, eq=False)
class Motion:
    """One BVH file: a joint hierarchy and its channel values per frame.

    Fields (validated on construction; arrays are copied and made read-only):
      names:      (J,) joint names in file order (depth-first, parents before children).
      parents:    (J,) int64, index of each joint's parent, -1 for a root.
      offsets:    (J, 3) float64, each joint's OFFSET from its parent.
      channels:   (J,) per joint its channel names in file order, e.g.
                  ``("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation",
                  "Xrotation")``; ``()`` for a joint without channels.
      end_sites:  ((joint, (x, y, z)), ...) sorted by joint, file order within a joint.
      frame_time: seconds per frame (``1 / fps``).
      values:     (F, C) float64, C = total channel count, columns in joint/channel order.

    ``eq=False``: NumPy fields make ``==`` ambiguous; compare with :meth:`allclose`.
    """

    names: tuple[str, ...]
    parents: np.ndarray
    offsets: np.ndarray
    channels: tuple[tuple[str, ...], ...]
    end_sites: tuple[tuple[int, tuple[float, float, float]], ...]
    frame_time: float
    values: np.ndarray

    def __post_init__(self) -> None:
        h = check_hierarchy(self.names, self.parents, self.offsets, self.channels,
                            self.end_sites)
        total = sum(len(c) for c in h.channels)
        if total == 0:
            raise ValueError("the hierarchy has no channels")

        frame_time = float(self.frame_time)
        if not (np.isfinite(frame_time) and frame_time > 0):
            raise ValueError(f"frame_time must be a positive number, got {self.frame_time!r}")

        values = np.asarray(self.values, dtype=np.float64)
        if values.ndim != 2 or values.shape[1] != total or values.shape[0] < 1:
            raise ValueError(f"values must be (frames >= 1, {total}), got {values.shape}")
        if not np.isfinite(values).all():
            raise ValueError("values must be finite")

        set_ = object.__setattr__
        set_(self, "names", h.names)
        set_(self, "parents", _readonly(np.asarray(h.parents, np.int64)))
        set_(self, "offsets", _readonly(np.asarray(h.offsets, np.float64)))
        set_(self, "channels", h.channels)
        set_(self, "end_sites", h.end_sites)
        set_(self, "frame_time", frame_time)
        set_(self, "values", _readonly(values))

    @property
    def num_joints(self) -> int:
        return len(self.names)

    @property
    def num_frames(self) -> int:
        return int(self.values.shape[0])

    @property
    def num_channels(self) -> int:
        return int(self.values.shape[1])

    @property
    def fps(self) -> float:
        """Frames per second, ``1 / frame_time`` (CMU's 0.00833333 gives 120.0000048)."""
        return 1.0 / self.frame_time

    @property
    def channel_slices(self) -> tuple[slice, ...]:
        """Per joint, the column slice of its channels in ``values``."""
        return channel_slices(self.channels)

    def allclose(self, other: "Motion", *, rtol: float = 1e-6, atol: float = 1e-9) -> bool:
        """Same hierarchy, channels and end sites; offsets, frame time, values all close."""
        if not isinstance(other, Motion):
            return False
        if (self.names != other.names or self.channels != other.channels
                or not np.array_equal(self.parents, other.parents)
                or self.values.shape != other.values.shape
                or len(self.end_sites) != len(other.end_sites)):
            return False
        for (ja, oa), (jb, ob) in zip(self.end_sites, other.end_sites):
            if ja != jb or not np.allclose(oa, ob, rtol=rtol, atol=atol):
                return False
        return bool(
            np.allclose(self.offsets, other.offsets, rtol=rtol, atol=atol)
            and np.isclose(self.frame_time, other.frame_time, rtol=rtol, atol=0)
            and np.allclose(self.values, other.values, rtol=rtol, atol=atol)
        )

    def __repr__(self) -> str:
        return (f"Motion({self.num_joints} joints, {self.num_channels} channels, "
                f"{self.num_frames} frames at {self.fps:.6g} fps, root {self.names[0]!r})")


Vec3 = tuple[float, float, float]


class Hierarchy(NamedTuple):
    """A validated joint hierarchy, as plain tuples (see :func:`check_hierarchy`)."""

    names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: tuple[Vec3, ...]
    channels: tuple[tuple[str, ...], ...]
    end_sites: tuple[tuple[int, Vec3], ...]


def channel_slices(channels) -> tuple[slice, ...]:
    """Per joint, the columns of its channels in a frame of values (joints in order)."""
    out, start = [], 0
    for chans in channels:
        out.append(slice(start, start + len(chans)))
        start += len(chans)
    return tuple(out)


def _is_list(v) -> bool:
    return not isinstance(v, (str, bytes)) and isinstance(v, (Sequence, np.ndarray))


def _vec3(v, what: str) -> Vec3:
    if not _is_list(v) or len(v) != 3:
        raise ValueError(f"{what} must be 3 numbers, got {v!r}")
    out = []
    for x in v:
        if isinstance(x, (bool, np.bool_)) or not isinstance(x, (int, float, np.number)):
            raise ValueError(f"{what} must be 3 numbers, got {v!r}")
        if not np.isfinite(float(x)):
            raise ValueError(f"{what} must be finite, got {v!r}")
        out.append(float(x))
    return (out[0], out[1], out[2])


def _index(x, what: str) -> int:
    if isinstance(x, (bool, np.bool_)) or not isinstance(x, (int, np.integer)):
        raise ValueError(f"{what} must be an integer, got {x!r}")
    return int(x)


def _check_names(names) -> tuple[str, ...]:
    if not _is_list(names) or not len(names):
        raise ValueError(f"names must be a non-empty list of strings, got {names!r}"[:200])
    names = tuple(names)
    for n in names:
        if not isinstance(n, str) or not n or n != n.strip() or "\n" in n or "\r" in n:
            raise ValueError(f"bad joint name {n!r}: must be a non-empty one-line string "
                             "without leading or trailing whitespace")
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise ValueError(f"duplicate joint name(s): {', '.join(map(repr, dup))}")
    return names


def _check_preorder(parents: Sequence[int]) -> None:
    """Parents must describe a depth-first file order, so that writing keeps joint order."""
    stack: list[int] = []
    for j, p in enumerate(parents):
        if p == -1:
            stack = [j]
            continue
        if not 0 <= p < j:
            raise ValueError(f"joint {j}: parent {p} must be -1 or an earlier joint")
        while stack and stack[-1] != p:
            stack.pop()
        if not stack:
            raise ValueError(f"joint {j}: parent {p} is not on the open path of joint {j - 1}; "
                             "joints must be in depth-first order")
        stack.append(j)


def check_hierarchy(names, parents, offsets, channels, end_sites) -> Hierarchy:
    """Validate a joint hierarchy, as :class:`Motion` and ``skeleton.Skeleton`` hold it.

    Per joint in file order: a unique one-line name, its parent (-1 for a root; parents
    come before children, depth-first, so that the file order is kept on writing), a
    finite (x, y, z) offset and its channel names (each of :data:`CHANNEL_NAMES` at most
    once); end sites are (joint, (x, y, z)) pairs, returned sorted by joint (stable, so
    the file order within a joint is kept). Raises ValueError naming what is wrong.
    """
    names = _check_names(names)
    num = len(names)

    def per_joint(field: str, value) -> tuple:
        if not _is_list(value):
            raise ValueError(f"{field} must be a list, got {type(value).__name__}")
        if len(value) != num:
            raise ValueError(f"{field} must have one entry per joint ({num}), got {len(value)}")
        return tuple(value)

    parent_idx = tuple(_index(p, "a parent") for p in per_joint("parents", parents))
    _check_preorder(parent_idx)
    offs = tuple(_vec3(o, f"offset of joint {names[j]!r}")
                 for j, o in enumerate(per_joint("offsets", offsets)))
    chans_out = []
    for name, chans in zip(names, per_joint("channels", channels)):
        if not _is_list(chans):
            raise ValueError(f"channels of joint {name!r} must be a list of names")
        chans = tuple(chans)
        for c in chans:
            if c not in CHANNEL_NAMES:
                raise ValueError(f"joint {name!r}: unknown channel {c!r}")
        if len(set(chans)) != len(chans):
            raise ValueError(f"joint {name!r}: repeated channel in {chans}")
        chans_out.append(chans)
    if not _is_list(end_sites):
        raise ValueError("end_sites must be a list of (joint, offset) pairs")
    sites = []
    for site in end_sites:
        if not _is_list(site) or len(site) != 2:
            raise ValueError(f"an end site must be (joint, (x, y, z)), got {site!r}")
        joint = _index(site[0], "an end site joint")
        if not 0 <= joint < num:
            raise ValueError(f"end site joint {joint!r} is not a joint index in [0, {num})")
        sites.append((joint, _vec3(site[1], f"end site offset of joint {names[joint]!r}")))
    sites.sort(key=lambda s: s[0])
    return Hierarchy(names, parent_idx, offs, tuple(chans_out), tuple(sites))


# --------------------------------------------------------------------------------------
# parse
# --------------------------------------------------------------------------------------


@dataclasses.dataclass
class _Joint:
    name: str
    parent: int
    line: int
    offset: tuple[float, float, float] | None = None
    channels: tuple[str, ...] | None = None


@dataclasses.dataclass
class _Site:
    joint: int
    line: int
    offset: tuple[float, float, float] | None = None


def _number(tok: str, source: str, line: int, what: str) -> float:
    try:
        if not tok.isascii() or "_" in tok:
            raise ValueError
        x = float(tok)
    except ValueError:
        raise BvhError(source, line, f"{what}: {tok!r} is not a number") from None
    if not np.isfinite(x):
        raise BvhError(source, line, f"{what}: {tok!r} is not finite")
    return x


def parse(text: str | bytes, source: str = "<string>") -> Motion:
    """Parse BVH text. Raises :class:`BvhError` (``source:line: cause``) on any problem."""
    source = str(source)
    try:
        if isinstance(text, (bytes, bytearray, memoryview)):
            text = _decode(bytes(text), source)
        if not isinstance(text, str):
            raise BvhError(source, None, f"expected text, got {type(text).__name__}")
        try:
            return _parse(text, source)
        except BvhError as e:
            raise _with_truncation_hint(e, text) from None
    except BvhError:
        raise
    except Exception as e:  # safety net: never let another type escape a parse
        raise BvhError(source, None, f"cannot parse ({type(e).__name__}: {e})") from e


def _with_truncation_hint(e: BvhError, text: str) -> BvhError:
    """``e``, saying so when it is on the last line and the file ends inside that line."""
    if e.line is None or "truncated" in e.cause or not text or text.endswith(("\n", "\r")):
        return e
    if e.line != text.replace("\r\n", "\n").replace("\r", "\n").count("\n") + 1:
        return e
    return BvhError(e.source, e.line, f"{e.cause} (the file ends inside this line: "
                                      "truncated?)")


def _decode(data: bytes, source: str) -> str:
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        line = data.count(b"\n", 0, e.start) + 1
        raise BvhError(source, line, f"not UTF-8 text (byte 0x{data[e.start]:02x}); "
                                     "binary or corrupt file?") from None


def _parse(text: str, source: str) -> Motion:
    if text.startswith("\ufeff"):
        text = text[1:]
    text = text.replace("\r\n", "\n").replace("\r", "\n")
    nul = text.find("\x00")
    if nul >= 0:
        raise BvhError(source, text.count("\n", 0, nul) + 1,
                       "contains NUL bytes; binary or corrupt file?")
    lines = text.split("\n")
    num_lines = len(lines)
    if num_lines and lines[-1] == "":
        num_lines -= 1  # a final newline does not start another line

    i = 0
    while i < len(lines) and not lines[i].strip():
        i += 1
    if i == len(lines):
        raise BvhError(source, None, "empty file")
    if lines[i].split()[0].upper() != "HIERARCHY" or len(lines[i].split()) != 1:
        raise BvhError(source, i + 1, f"expected 'HIERARCHY', got {_short(lines[i])}")
    i += 1

    joints, sites, i = _parse_hierarchy(lines, i, source, num_lines)
    frame_time, num_frames, frames_line, i = _parse_motion_header(lines, i, source, num_lines)
    num_channels = sum(len(j.channels or ()) for j in joints)
    if num_channels == 0:
        raise BvhError(source, None, "the hierarchy has no channels")
    values = _parse_frames(lines, i, source, num_channels, num_frames, frames_line)

    try:
        return Motion(
            names=tuple(j.name for j in joints),
            parents=np.array([j.parent for j in joints], dtype=np.int64),
            offsets=np.array([j.offset for j in joints], dtype=np.float64),
            channels=tuple(j.channels or () for j in joints),
            end_sites=tuple((s.joint, s.offset) for s in sites),
            frame_time=frame_time,
            values=values,
        )
    except ValueError as e:  # pragma: no cover - every check above comes first
        raise BvhError(source, None, str(e)) from None


def _short(line: str, n: int = 40) -> str:
    s = line.strip()
    return repr(s if len(s) <= n else s[:n] + "...")


class _HierarchyParser:
    """The HIERARCHY section, one line at a time: ROOT/JOINT, End Site, OFFSET, CHANNELS,
    braces, up to MOTION. Every problem is a BvhError naming the line."""

    def __init__(self, source: str):
        self.source = source
        self.joints: list[_Joint] = []
        self.sites: list[_Site] = []
        self.by_name: dict[str, int] = {}
        self.stack: list[_Joint | _Site] = []  # open blocks
        self.pending: tuple[_Joint | _Site, str] | None = None  # a block waiting for '{'
        self.lineno = 0

    def error(self, cause: str) -> BvhError:
        return BvhError(self.source, self.lineno, cause)

    def describe(self, b: _Joint | _Site) -> str:
        if isinstance(b, _Joint):
            return f"joint {b.name!r} (line {b.line})"
        return f"End Site of joint {self.joints[b.joint].name!r} (line {b.line})"

    def where(self, top: _Joint | _Site | None, outside: str) -> str:
        return outside if top is None else f"inside {self.describe(top)}"

    def line(self, raw: str, toks: list[str]) -> bool:
        """Take one non-empty line; True once MOTION is reached."""
        kw = toks[0].upper()
        if self.pending is not None:
            if toks != ["{"]:
                raise self.error(f"expected '{{' after {self.pending[1]}, got {_short(raw)}")
            self.stack.append(self.pending[0])
            self.pending = None
            return False
        top = self.stack[-1] if self.stack else None
        handler = {"ROOT": self.joint, "JOINT": self.joint, "END": self.end_site,
                   "OFFSET": self.offset, "CHANNELS": self.channels, "}": self.close,
                   "MOTION": self.motion}.get(kw)
        if handler is None:
            if kw == "{":
                raise self.error("unexpected '{' (not after ROOT, JOINT or End Site)")
            raise self.error(f"unexpected {_short(raw)} in HIERARCHY")
        return bool(handler(raw, toks, kw, top))

    def joint(self, raw, toks, kw, top) -> None:
        name = raw.strip()[len(toks[0]):].strip()
        if not name:
            raise self.error(f"{toks[0]} without a name")
        if kw == "ROOT" and self.stack:
            raise self.error(f"ROOT {name!r} inside {self.describe(self.stack[-1])}; "
                             "missing '}'?")
        if kw == "JOINT" and not isinstance(top, _Joint):
            raise self.error(f"JOINT {name!r} {self.where(top, 'outside any ROOT')}")
        if name in self.by_name:
            raise self.error(f"duplicate joint name {name!r} (first at line "
                             f"{self.joints[self.by_name[name]].line})")
        parent = -1 if kw == "ROOT" else self.joints.index(top)  # type: ignore[arg-type]
        joint = _Joint(name=name, parent=parent, line=self.lineno)
        self.by_name[name] = len(self.joints)
        self.joints.append(joint)
        self.pending = (joint, f"{kw} {name}")

    def end_site(self, raw, toks, kw, top) -> None:
        if not isinstance(top, _Joint):
            raise self.error(f"End Site {self.where(top, 'outside any joint')}")
        site = _Site(joint=self.joints.index(top), line=self.lineno)
        self.sites.append(site)
        self.pending = (site, "End Site")

    def offset(self, raw, toks, kw, top) -> None:
        if top is None:
            raise self.error("OFFSET outside any joint")
        if top.offset is not None:
            raise self.error(f"second OFFSET in {self.describe(top)}")
        if len(toks) != 4:
            raise self.error(f"OFFSET needs 3 numbers, got {len(toks) - 1}")
        top.offset = tuple(_number(t, self.source, self.lineno, "OFFSET") for t in toks[1:])

    def channels(self, raw, toks, kw, top) -> None:
        if not isinstance(top, _Joint):
            raise self.error(f"CHANNELS {self.where(top, 'outside any joint')}")
        if top.channels is not None:
            raise self.error(f"second CHANNELS in {self.describe(top)}")
        if len(toks) < 2 or not _INT_RE.fullmatch(toks[1]):
            raise self.error("CHANNELS needs a count, then channel names")
        count, names = int(toks[1]), toks[2:]
        if len(names) != count:
            raise self.error(f"CHANNELS {count} lists {len(names)} names")
        chans = []
        for c in names:
            canon = _CANONICAL.get(c.lower())
            if canon is None:
                raise self.error(f"unknown channel {c!r}; expected one of "
                                 f"{', '.join(CHANNEL_NAMES)}")
            if canon in chans:
                raise self.error(f"channel {canon} listed twice")
            chans.append(canon)
        top.channels = tuple(chans)

    def close(self, raw, toks, kw, top) -> None:
        if len(toks) != 1:
            raise self.error(f"unexpected text after '}}': {_short(raw)}")
        if top is None:
            raise self.error("unbalanced '}': no block is open")
        if top.offset is None:
            raise self.error(f"{self.describe(top)} has no OFFSET")
        self.stack.pop()

    def motion(self, raw, toks, kw, top) -> bool:
        if len(toks) != 1:
            raise self.error(f"unexpected text after MOTION: {_short(raw)}")
        if self.stack:
            raise self.error(f"MOTION reached while {self.describe(self.stack[-1])} is "
                             "still open: missing '}'")
        if not self.joints:
            raise self.error("HIERARCHY has no ROOT")
        return True

    def end_of_file(self, num_lines: int) -> BvhError:
        self.lineno = max(num_lines, 1)
        if self.pending is not None:
            return self.error(f"unexpected end of file: {self.pending[1]} has no '{{'")
        if self.stack:
            return self.error(f"unexpected end of file: {self.describe(self.stack[-1])} "
                              "is not closed (truncated file?)")
        return self.error("missing MOTION section (truncated file?)")


def _parse_hierarchy(lines: list[str], i: int, source: str, num_lines: int):
    """``(joints, sites, index of the line after MOTION)``."""
    parser = _HierarchyParser(source)
    while i < len(lines):
        raw = lines[i]
        parser.lineno = i + 1
        i += 1
        toks = raw.split()
        if toks and parser.line(raw, toks):
            return parser.joints, parser.sites, i
    raise parser.end_of_file(num_lines)


def _parse_motion_header(lines: list[str], i: int, source: str, num_lines: int):
    frame_time = num_frames = frames_line = None
    while i < len(lines) and (frame_time is None or num_frames is None):
        raw = lines[i].strip()
        lineno = i + 1
        i += 1
        if not raw:
            continue
        m = _FRAMES_RE.fullmatch(raw)
        t = _FRAME_TIME_RE.fullmatch(raw)
        if m and num_frames is None:
            if not _INT_RE.fullmatch(m.group(1).strip()):
                raise BvhError(source, lineno, f"Frames: {m.group(1).strip()!r} is not a "
                                               "whole number")
            num_frames, frames_line = int(m.group(1).strip()), lineno
        elif t and frame_time is None:
            frame_time = _number(t.group(1).strip(), source, lineno, "Frame Time")
            if frame_time <= 0:
                raise BvhError(source, lineno, f"Frame Time must be positive, got {frame_time}")
        else:
            want = "'Frames:'" if num_frames is None else "'Frame Time:'"
            raise BvhError(source, lineno, f"expected {want} after MOTION, got {_short(raw)}")
    if frame_time is None or num_frames is None:
        want = "'Frames:'" if num_frames is None else "'Frame Time:'"
        raise BvhError(source, max(num_lines, 1), f"unexpected end of file: missing {want} "
                                                  "(truncated file?)")
    if num_frames == 0:
        raise BvhError(source, frames_line, "no frames (Frames: 0)")
    return frame_time, num_frames, frames_line, i


def _parse_frames(lines: list[str], i: int, source: str, num_channels: int, num_frames: int,
                  frames_line: int) -> np.ndarray:
    rows: list[list[str]] = []
    linenos: list[int] = []
    strict = False  # float() also takes '1_0' and non-ASCII digits; BVH numbers are ASCII
    for k in range(i, len(lines)):
        line = lines[k]
        toks = line.split()
        if not toks:
            continue
        if len(toks) != num_channels:
            raise BvhError(source, k + 1, f"expected {num_channels} values, got {len(toks)}")
        if not strict and ("_" in line or not line.isascii()):
            strict = True
        rows.append(toks)
        linenos.append(k + 1)

    def first_bad() -> BvhError:
        for toks, lineno in zip(rows, linenos):
            for c, tok in enumerate(toks):
                try:
                    _number(tok, source, lineno, f"value {c + 1}")
                except BvhError as e:
                    return e
        return BvhError(source, None, "cannot parse frames")  # pragma: no cover

    if strict:
        for toks, lineno in zip(rows, linenos):
            for c, tok in enumerate(toks):
                if "_" in tok or not tok.isascii():
                    raise BvhError(source, lineno, f"value {c + 1}: {tok!r} is not a number")
    try:
        values = np.array([t for r in rows for t in r], dtype=np.float64)
    except ValueError:
        raise first_bad() from None
    values = values.reshape(len(rows), num_channels)
    if not np.isfinite(values).all():
        raise first_bad()
    if len(rows) != num_frames:
        raise BvhError(source, frames_line, f"Frames: {num_frames} but {len(rows)} frame lines "
                                            "follow")
    return values


# --------------------------------------------------------------------------------------
# format
# --------------------------------------------------------------------------------------


def _fmt(x: float, precision: int | None) -> str:
    s = repr(float(x)) if precision is None else f"{float(x):.{precision}g}"
    return s[:-2] if s.endswith(".0") else s


def format(motion: Motion, *, precision: int | None = None) -> str:  # noqa: A001 - the API
    """BVH text of ``motion`` (LF lines, tab indentation).

    ``precision=None`` writes the shortest text that reads back to the identical float64;
    an int writes ``%.{precision}g`` (``precision=9`` is within 1e-9 relative).
    """
    _check_text_args(motion, precision)
    return "".join(_text_blocks(motion, precision))


def _check_text_args(motion: Motion, precision: int | None) -> None:
    """What :func:`format` and :func:`write` refuse, checked before any text is made."""
    if not isinstance(motion, Motion):
        raise TypeError(f"expected a Motion, got {type(motion).__name__}")
    if precision is not None and not (isinstance(precision, int) and 1 <= precision <= 17):
        raise ValueError(f"precision must be None or an int in [1, 17], got {precision!r}")


def _text_blocks(motion: Motion, precision: int | None) -> Iterator[str]:
    """:func:`format`'s text: the hierarchy, then the frames a block at a time (a
    generator: its caller checks the arguments first, :func:`_check_text_args`)."""
    yield _header(motion, motion.num_frames, precision)
    yield from _frame_lines(motion.values, precision)


def _header(motion: Motion, num_frames: int, precision: int | None) -> str:
    """The text before the frames: HIERARCHY, MOTION, ``Frames: num_frames``, Frame Time."""
    sites: dict[int, list[tuple[float, float, float]]] = {}
    for j, off in motion.end_sites:
        sites.setdefault(j, []).append(off)

    def vec(v) -> str:
        return " ".join(_fmt(x, precision) for x in v)

    out = ["HIERARCHY"]
    stack: list[int] = []
    for j, name in enumerate(motion.names):
        p = int(motion.parents[j])
        while stack and stack[-1] != p:
            stack.pop()
            out.append("\t" * len(stack) + "}")
        ind = "\t" * len(stack)
        out.append(f"{ind}{'ROOT' if p == -1 else 'JOINT'} {name}")
        out.append(ind + "{")
        out.append(f"{ind}\tOFFSET {vec(motion.offsets[j])}")
        chans = motion.channels[j]
        if chans:
            out.append(f"{ind}\tCHANNELS {len(chans)} {' '.join(chans)}")
        for off in sites.get(j, ()):
            out += [f"{ind}\tEnd Site", f"{ind}\t{{", f"{ind}\t\tOFFSET {vec(off)}", f"{ind}\t}}"]
        stack.append(j)
    while stack:
        stack.pop()
        out.append("\t" * len(stack) + "}")
    out += ["MOTION", f"Frames: {num_frames}", f"Frame Time: {_fmt(motion.frame_time, None)}"]
    return "\n".join(out) + "\n"


_ROWS_PER_BLOCK = 2048  # frames formatted at a time by _frame_lines


def _frame_lines(values: np.ndarray, precision: int | None) -> Iterator[str]:
    """The MOTION lines of ``values (F, C)``, ``_ROWS_PER_BLOCK`` frames per string (each
    line ends in LF), so a long dance is never one string."""
    f = repr if precision is None else f"{{:.{precision}g}}".format
    if len(values) == 0:
        yield "\n"  # an empty MOTION body is one empty line, as it always was
    for start in range(0, len(values), _ROWS_PER_BLOCK):
        rows = values[start:start + _ROWS_PER_BLOCK].tolist()
        block = "".join(" ".join(map(f, r)) + "\n" for r in rows)
        yield _TRAILING_ZERO_RE.sub("", block)  # '20.0' -> '20': same float, shorter file


def frame_lines(values, precision: int | None = None) -> str:
    """The MOTION lines of ``values (F, C)`` as :func:`write` writes them (each line ends in
    LF; none for F = 0): what :func:`write_frames` joins."""
    values = np.asarray(values, np.float64)
    return "".join(_frame_lines(values, precision)) if len(values) else ""


def header(hierarchy: Motion, num_frames: int, *, count_width: int = 0) -> str:
    """The text of a BVH before its frames, as :func:`write` writes it: the hierarchy and
    frame time of ``hierarchy`` (its own frames ignored), then ``Frames: num_frames``, the
    count left-aligned in ``count_width`` characters (spaces after it, which readers
    ignore: room for a recording to write its final count over a provisional one, in
    place)."""
    if not isinstance(hierarchy, Motion):
        raise TypeError(f"expected a Motion, got {type(hierarchy).__name__}")
    before, count, after = _header(hierarchy, int(num_frames), None).rpartition(
        f"\nFrames: {int(num_frames)}\n")  # the last: MOTION comes after the hierarchy
    return f"{before}\nFrames: {int(num_frames):<{count_width}d}\n{after}"


def write_frames(path: str | os.PathLike[str], hierarchy: Motion, num_frames: int,
                 lines: Iterable[bytes], *, overwrite: bool = False) -> Path:
    """Write a BVH whose frames come as text: the hierarchy and frame time of
    ``hierarchy`` (its own frames ignored), ``Frames: num_frames``, then ``lines``
    (UTF-8 chunks of :func:`frame_lines`, ``num_frames`` lines in all), so that a recording
    of any length is written from a spool without holding its frames. Whole or not at
    all, as :func:`write`."""
    if not isinstance(hierarchy, Motion):
        raise TypeError(f"expected a Motion, got {type(hierarchy).__name__}")
    path = Path(os.fspath(path))
    head = _header(hierarchy, int(num_frames), None).encode("utf-8")
    body = lines if num_frames else iter([b"\n"])  # an empty body is one empty line
    level = 6 if path.suffix.lower() == ".gz" else None
    return io.write_chunks(path, itertools.chain([head], body), overwrite=overwrite,
                           gzip_level=level)


# --------------------------------------------------------------------------------------
# read / write
# --------------------------------------------------------------------------------------


def read(path: str | os.PathLike[str]) -> Motion:
    """Read a ``.bvh`` or ``.bvh.gz`` file (gzip is also recognised by its magic bytes)."""
    source = os.fspath(path)
    p = Path(source)
    try:
        data = p.read_bytes()
    except OSError as e:
        raise BvhError(source, None, f"cannot read: {e.strerror or e}") from None
    if p.suffix.lower() == ".gz" or data[:2] == b"\x1f\x8b":
        try:
            data = gzip.decompress(data)
        except (OSError, EOFError, zlib.error) as e:
            raise BvhError(source, None, f"corrupt gzip data: {e}") from None
    return parse(_decode(data, source), source=source)


def write(motion: Motion, path: str | os.PathLike[str], *, overwrite: bool = False,
          precision: int | None = None) -> Path:
    """Write ``motion`` to ``path`` (gzip if it ends in ``.gz``) and return the path.

    Whole or not at all (:func:`dancejax.core.io.write_bytes`): there is never a half-written
    file. Raises FileExistsError if ``path`` exists and ``overwrite`` is False; no
    temporary file is left on any failure.
    """
    _check_text_args(motion, precision)
    path = Path(os.fspath(path))
    chunks = (block.encode("utf-8") for block in _text_blocks(motion, precision))
    level = 6 if path.suffix.lower() == ".gz" else None
    return io.write_chunks(path, chunks, overwrite=overwrite, gzip_level=level)
