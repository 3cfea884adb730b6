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
"""

from __future__ import annotations

import dataclasses
import gzip
import os
import re
import secrets
import zlib
from pathlib import Path

import numpy as np

__all__ = ["BvhError", "Motion", "CHANNEL_NAMES", "parse", "format", "read", "write"]

CHANNEL_NAMES = ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")
_CANONICAL = {c.lower(): c for c in CHANNEL_NAMES}

_FRAMES_RE = re.compile(r"frames\s*:\s*(.*)", re.IGNORECASE)
_FRAME_TIME_RE = re.compile(r"frame\s*time\s*:\s*(.*)", re.IGNORECASE)
_INT_RE = re.compile(r"[0-9]+")
_TRAILING_ZERO_RE = re.compile(r"\.0(?= |\n|$)")


class BvhError(ValueError):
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
        names = tuple(self.names)
        num = len(names)
        if num == 0:
            raise ValueError("a Motion needs at least one joint")
        for n in names:
            if not isinstance(n, str) or not n or n != n.strip() or "\n" in n or "\r" in n:
                raise ValueError(f"bad joint name {n!r}: must be a non-empty one-line string "
                                 "without leading or trailing whitespace")
        if len(set(names)) != num:
            dup = sorted({n for n in names if names.count(n) > 1})
            raise ValueError(f"duplicate joint name(s): {', '.join(map(repr, dup))}")

        parents = np.asarray(self.parents)
        if parents.shape != (num,) or not np.issubdtype(parents.dtype, np.integer):
            raise ValueError(f"parents must be ({num},) integers, got {parents.dtype} "
                             f"{parents.shape}")
        parents = parents.astype(np.int64)
        _check_preorder(parents)

        offsets = np.asarray(self.offsets, dtype=np.float64)
        if offsets.shape != (num, 3) or not np.isfinite(offsets).all():
            raise ValueError(f"offsets must be finite ({num}, 3), got {offsets.shape}")

        channels = tuple(tuple(c) for c in self.channels)
        if len(channels) != num:
            raise ValueError(f"channels must have one entry per joint ({num}), "
                             f"got {len(channels)}")
        for name, chans in zip(names, channels):
            for c in chans:
                if c not in CHANNEL_NAMES:
                    raise ValueError(f"joint {name!r}: unknown channel {c!r}")
            if len(set(chans)) != len(chans):
                raise ValueError(f"joint {name!r}: repeated channel in {chans}")
        total = sum(len(c) for c in channels)
        if total == 0:
            raise ValueError("the hierarchy has no channels")

        sites = []
        for site in self.end_sites:
            joint, offset = site
            if isinstance(joint, bool) or not isinstance(joint, (int, np.integer)) or not (
                0 <= joint < num
            ):
                raise ValueError(f"end site joint {joint!r} is not a joint index in [0, {num})")
            off = tuple(float(x) for x in offset)
            if len(off) != 3 or not all(np.isfinite(off)):
                raise ValueError(f"end site offset {offset!r} must be 3 finite numbers")
            sites.append((int(joint), off))
        sites.sort(key=lambda s: s[0])  # stable: file order within a joint is kept

        frame_time = float(self.frame_time)
        if not (np.isfinite(frame_time) and frame_time > 0):
            raise ValueError(f"frame_time must be a positive number, got {self.frame_time!r}")

        values = np.asarray(self.values, dtype=np.float64)
        if values.ndim != 2 or values.shape[1] != total or values.shape[0] < 1:
            raise ValueError(f"values must be (frames >= 1, {total}), got {values.shape}")
        if not np.isfinite(values).all():
            raise ValueError("values must be finite")

        set_ = object.__setattr__
        set_(self, "names", names)
        set_(self, "parents", _readonly(parents))
        set_(self, "offsets", _readonly(offsets))
        set_(self, "channels", channels)
        set_(self, "end_sites", tuple(sites))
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
        out, start = [], 0
        for chans in self.channels:
            out.append(slice(start, start + len(chans)))
            start += len(chans)
        return tuple(out)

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


def _check_preorder(parents: np.ndarray) -> None:
    """Parents must describe a depth-first file order, so that writing keeps joint order."""
    stack: list[int] = []
    for j, p in enumerate(parents.tolist()):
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
    if parents.size and parents[0] != -1:  # pragma: no cover - caught by the range check
        raise ValueError("the first joint must be a root")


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


def _parse_hierarchy(lines: list[str], i: int, source: str, num_lines: int):
    joints: list[_Joint] = []
    sites: list[_Site] = []
    by_name: dict[str, int] = {}
    stack: list[_Joint | _Site] = []  # open blocks
    pending: tuple[_Joint | _Site, str] | None = None  # a block waiting for its '{'

    def describe(b: _Joint | _Site) -> str:
        if isinstance(b, _Joint):
            return f"joint {b.name!r} (line {b.line})"
        return f"End Site of joint {joints[b.joint].name!r} (line {b.line})"

    while i < len(lines):
        raw = lines[i]
        lineno = i + 1
        i += 1
        toks = raw.split()
        if not toks:
            continue
        kw = toks[0].upper()
        if pending is not None:
            if toks == ["{"]:
                stack.append(pending[0])
                pending = None
                continue
            raise BvhError(source, lineno, f"expected '{{' after {pending[1]}, "
                                           f"got {_short(raw)}")
        top = stack[-1] if stack else None
        if kw in ("ROOT", "JOINT"):
            name = raw.strip()[len(toks[0]):].strip()
            if not name:
                raise BvhError(source, lineno, f"{toks[0]} without a name")
            if kw == "ROOT" and stack:
                raise BvhError(source, lineno, f"ROOT {name!r} inside {describe(stack[-1])}; "
                                               "missing '}'?")
            if kw == "JOINT" and not isinstance(top, _Joint):
                where = "outside any ROOT" if top is None else f"inside {describe(top)}"
                raise BvhError(source, lineno, f"JOINT {name!r} {where}")
            if name in by_name:
                raise BvhError(source, lineno, f"duplicate joint name {name!r} (first at line "
                                               f"{joints[by_name[name]].line})")
            parent = -1 if kw == "ROOT" else joints.index(top)  # type: ignore[arg-type]
            joint = _Joint(name=name, parent=parent, line=lineno)
            by_name[name] = len(joints)
            joints.append(joint)
            pending = (joint, f"{kw} {name}")
        elif kw == "END":
            if not isinstance(top, _Joint):
                where = "outside any joint" if top is None else f"inside {describe(top)}"
                raise BvhError(source, lineno, f"End Site {where}")
            site = _Site(joint=joints.index(top), line=lineno)
            sites.append(site)
            pending = (site, "End Site")
        elif kw == "OFFSET":
            if top is None:
                raise BvhError(source, lineno, "OFFSET outside any joint")
            if top.offset is not None:
                raise BvhError(source, lineno, f"second OFFSET in {describe(top)}")
            if len(toks) != 4:
                raise BvhError(source, lineno, f"OFFSET needs 3 numbers, got {len(toks) - 1}")
            top.offset = tuple(_number(t, source, lineno, "OFFSET") for t in toks[1:])
        elif kw == "CHANNELS":
            if not isinstance(top, _Joint):
                where = "outside any joint" if top is None else f"inside {describe(top)}"
                raise BvhError(source, lineno, f"CHANNELS {where}")
            if top.channels is not None:
                raise BvhError(source, lineno, f"second CHANNELS in {describe(top)}")
            if len(toks) < 2 or not _INT_RE.fullmatch(toks[1]):
                raise BvhError(source, lineno, "CHANNELS needs a count, then channel names")
            count = int(toks[1])
            names = toks[2:]
            if len(names) != count:
                raise BvhError(source, lineno, f"CHANNELS {count} lists {len(names)} names")
            chans = []
            for c in names:
                canon = _CANONICAL.get(c.lower())
                if canon is None:
                    raise BvhError(source, lineno, f"unknown channel {c!r}; expected one of "
                                                   f"{', '.join(CHANNEL_NAMES)}")
                if canon in chans:
                    raise BvhError(source, lineno, f"channel {canon} listed twice")
                chans.append(canon)
            top.channels = tuple(chans)
        elif kw == "}":
            if len(toks) != 1:
                raise BvhError(source, lineno, f"unexpected text after '}}': {_short(raw)}")
            if top is None:
                raise BvhError(source, lineno, "unbalanced '}': no block is open")
            if top.offset is None:
                raise BvhError(source, lineno, f"{describe(top)} has no OFFSET")
            stack.pop()
        elif kw == "{":
            raise BvhError(source, lineno, "unexpected '{' (not after ROOT, JOINT or End Site)")
        elif kw == "MOTION":
            if len(toks) != 1:
                raise BvhError(source, lineno, f"unexpected text after MOTION: {_short(raw)}")
            if stack:
                raise BvhError(source, lineno, f"MOTION reached while {describe(stack[-1])} "
                                               "is still open: missing '}'")
            if not joints:
                raise BvhError(source, lineno, "HIERARCHY has no ROOT")
            return joints, sites, i
        else:
            raise BvhError(source, lineno, f"unexpected {_short(raw)} in HIERARCHY")

    last = max(num_lines, 1)
    if pending is not None:
        raise BvhError(source, last, f"unexpected end of file: {pending[1]} has no '{{'")
    if stack:
        raise BvhError(source, last, f"unexpected end of file: {describe(stack[-1])} "
                                     "is not closed (truncated file?)")
    raise BvhError(source, last, "missing MOTION section (truncated file?)")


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
    if not isinstance(motion, Motion):
        raise TypeError(f"expected a Motion, got {type(motion).__name__}")
    if precision is not None and not (isinstance(precision, int) and 1 <= precision <= 17):
        raise ValueError(f"precision must be None or an int in [1, 17], got {precision!r}")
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
    out += ["MOTION", f"Frames: {motion.num_frames}",
            f"Frame Time: {_fmt(motion.frame_time, None)}"]
    header = "\n".join(out) + "\n"

    rows = motion.values.tolist()
    if precision is None:
        body = "\n".join(" ".join(map(repr, r)) for r in rows)
    else:
        f = f"{{:.{precision}g}}".format
        body = "\n".join(" ".join(map(f, r)) for r in rows)
    body = _TRAILING_ZERO_RE.sub("", body)  # '20.0' -> '20': same float, shorter file
    return header + body + "\n"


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

    The text goes to a temporary file in the same folder first and is moved into place
    only when complete, so there is never a half-written file. Raises FileExistsError if
    ``path`` exists and ``overwrite`` is False; no temporary file is left on any failure.
    """
    data = format(motion, precision=precision).encode("utf-8")
    path = Path(os.fspath(path))
    if path.suffix.lower() == ".gz":
        data = gzip.compress(data, compresslevel=6, mtime=0)
    if not overwrite and path.exists():
        raise FileExistsError(17, "file exists; pass overwrite=True to replace it", str(path))
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
    # os.open with mode 0o666 lets the umask decide permissions, as open() would.
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        if overwrite:
            os.replace(tmp, path)
        else:
            _move_no_clobber(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return path


def _move_no_clobber(tmp: Path, path: Path) -> None:
    """Move ``tmp`` to ``path`` unless ``path`` exists (atomically where links work)."""
    try:
        os.link(tmp, path)  # fails if path exists, even if it appeared a moment ago
    except FileExistsError:
        raise FileExistsError(17, "file exists; pass overwrite=True to replace it",
                              str(path)) from None
    except OSError:  # no hard links on this file system: check, then move
        if path.exists():
            raise FileExistsError(17, "file exists; pass overwrite=True to replace it",
                                  str(path)) from None
        os.replace(tmp, path)
        return
    os.unlink(tmp)
