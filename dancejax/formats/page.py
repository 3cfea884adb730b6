"""One HTML file that plays a dance in 3D in any browser, offline (:func:`write_page`;
from the command line ``python -m dancejax view``, :mod:`dancejax.apps.view`). The page holds
everything it needs, and names nothing on the network:

* three.js (npm ``three`` at :data:`THREE_VERSION`, MIT, vendored unmodified in
  ``dancejax/formats/vendor/three/``): ``three.module.min.js`` and OrbitControls, each as a
  base64 ``data:`` URL in an import map (OrbitControls imports the bare name ``three``,
  which the map resolves), then the player (``dancejax/formats/player.js``) inline;
* the dance, compactly (:func:`encode_pose`): per frame the root position and the
  camera target as int16, and each joint's local rotation as the "smallest three" of its
  quaternion (6 bytes, error < 0.01°), base64; at most ``max_fps`` (30) frames per second;
* the song, its original file bytes in base64, played by an ``<audio>`` element whose
  ``currentTime`` drives the dance while it plays.

The page shows the figure of :mod:`dancejax.formats.figure` (capsules and joint balls, left red,
right blue) on a floor grid under a hemisphere and a shadow-casting directional light; an
orbit camera that follows the dancer; play/pause, a time slider and the time.
``dance.html#t=4.5`` opens paused at 4.5 s; without it the page starts playing (muted, with
an unmute button, where the browser blocks sound before a click).

A 10-minute dance at 30 fps (43 joints) takes 6.3 MB of the page, three.js 0.9 MB; the
song takes 4/3 of its file size (a 64 kbit/s song: 6.4 MB for 10 minutes).
"""

from __future__ import annotations

import base64
import html
import json
import math
import os
from importlib import resources
from pathlib import Path

import numpy as np

from dancejax.core import io
from dancejax.core.errors import DancejaxError
from dancejax.motion import bvh, skeleton
from dancejax.formats import figure

__all__ = ["AUDIO_TYPES", "MAX_FPS", "PAGE_SUFFIXES", "THREE_VERSION", "ViewError",
           "audio_type", "check_page_path", "decode_pose", "encode_pose", "page_html",
           "write_page"]

THREE_VERSION = "0.160.0"
MAX_FPS = 30.0
AUDIO_TYPES = {".ogg": "audio/ogg", ".oga": "audio/ogg", ".opus": "audio/ogg",
               ".mp3": "audio/mpeg", ".wav": "audio/wav", ".flac": "audio/flac",
               ".m4a": "audio/mp4"}
PAGE_SUFFIXES = (".html", ".htm")
_SCALE = 16383  # smallest-three components: 15 bits each (the 16th carries the index)
_COLOURS = {"sky": "#e9edf2", "floor": "#c9c8c2", "grid": "#9c9b95"}


class ViewError(DancejaxError, ValueError):
    """A page that cannot be made: a bad output name or song. ``source: cause``."""

    def __init__(self, source, cause: str):
        self.source = os.fspath(source)
        super().__init__(f"{self.source}: {cause}")


# ----------------------------------------------------------------------------- frames


def _quantize(x, lo, step) -> np.ndarray:
    """``x (..., n)`` -> int16 codes of ``lo + (code + 32768) * step`` (step 0: all lo)."""
    safe = np.where(step > 0, step, 1.0)  # a constant axis: every code is -32768
    codes = np.round((np.asarray(x, np.float64) - lo) / safe) - 32768
    return np.clip(np.where(step > 0, codes, -32768), -32768, 32767).astype("<i2")


def encode_pose(root_pos, quats, target_xz) -> tuple[bytes, dict]:
    """The frames as the page reads them: ``(data, {"lo": [3], "step": [3]})``.

    Per frame ``5 + 3 J`` little-endian int16: root x, y, z and camera target x, z (each
    ``lo[axis] + (code + 32768) * step[axis]``, the target with the root's x and z
    scales), then per joint the smallest three of its quaternion: with ``i`` the index
    (wxyz) of the largest magnitude component, made positive by flipping the sign of the
    whole quaternion, the other three in order, times ``sqrt(2) * 16383``, rounded,
    doubled, plus bit 0 / bit 1 of ``i`` in the first / second of them.

    Args:
      root_pos: ``(F, 3)``; quats: ``(F, J, 4)`` wxyz unit; target_xz: ``(F, 2)``.
    """
    root_pos = np.asarray(root_pos, np.float64)
    target_xz = np.asarray(target_xz, np.float64)
    q = np.asarray(quats, np.float64)
    frames = q.shape[0]
    if q.ndim != 3 or q.shape[-1] != 4 or root_pos.shape != (frames, 3) \
            or target_xz.shape != (frames, 2):
        raise ValueError(f"expected root_pos (F, 3), quats (F, J, 4), target_xz (F, 2); got "
                         f"{root_pos.shape}, {q.shape}, {target_xz.shape}")
    points = np.concatenate([root_pos, np.stack([target_xz[:, 0], root_pos[:, 1],
                                                 target_xz[:, 1]], -1)])
    lo, hi = points.min(0), points.max(0)
    step = (hi - lo) / 65535.0
    head = np.concatenate([_quantize(root_pos, lo, step),
                           _quantize(target_xz, lo[[0, 2]], step[[0, 2]])], axis=1)

    # A guard: a zero quaternion (never from motion_to_pose) would become the identity.
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    q = np.where(n > 0, q / np.where(n > 0, n, 1.0), np.array([1.0, 0, 0, 0]))
    big = np.argmax(np.abs(q), axis=-1)
    q = q * np.where(np.take_along_axis(q, big[..., None], -1) < 0, -1.0, 1.0)
    rest = np.array([[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]])[big]
    small = np.take_along_axis(q, rest, -1)  # |each| <= 1/sqrt(2)
    codes = np.clip(np.round(small * math.sqrt(2) * _SCALE), -_SCALE, _SCALE).astype(np.int32)
    codes = codes * 2
    codes[..., 0] += big & 1
    codes[..., 1] += big >> 1
    body = codes.astype("<i2").reshape(frames, -1)
    data = np.concatenate([head, body], axis=1).astype("<i2").tobytes()
    return data, {"lo": [float(x) for x in lo], "step": [float(x) for x in step]}


def decode_pose(data: bytes, scale: dict, num_joints: int):
    """Inverse of :func:`encode_pose` (the page's decoder, in NumPy): ``(root_pos (F, 3),
    quats (F, J, 4) wxyz, target_xz (F, 2))`` float64."""
    codes = np.frombuffer(data, "<i2").reshape(-1, 5 + 3 * num_joints).astype(np.int64)
    lo, step = np.asarray(scale["lo"]), np.asarray(scale["step"])
    root = lo + (codes[:, :3] + 32768) * step
    target = lo[[0, 2]] + (codes[:, 3:5] + 32768) * step[[0, 2]]
    c = codes[:, 5:].reshape(len(codes), num_joints, 3)
    big = (c[..., 0] & 1) | ((c[..., 1] & 1) << 1)
    small = (c >> 1) / (math.sqrt(2) * _SCALE)
    w = np.sqrt(np.maximum(0.0, 1.0 - np.sum(small ** 2, -1)))
    quats = np.zeros((*c.shape[:2], 4))
    rest = np.array([[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]])[big]
    np.put_along_axis(quats, rest, small, -1)
    np.put_along_axis(quats, big[..., None], w[..., None], -1)
    return root, quats, target


# ----------------------------------------------------------------------------- the page


def _vendor(name: str) -> bytes:
    return (resources.files("dancejax.formats") / "vendor" / "three" / name).read_bytes()


def _data_url(source: bytes) -> str:
    return "data:text/javascript;base64," + base64.b64encode(source).decode("ascii")


def _script_json(value) -> str:
    """JSON safe inside <script>: no ``</`` can end the element early."""
    return json.dumps(value, separators=(",", ":")).replace("</", "<\\/")


def _hex(rgb) -> str:
    return "#" + "".join(f"{int(c):02x}" for c in rgb)


def _round(a, digits: int = 6):
    return np.round(np.asarray(a, np.float64), digits).tolist()


def _scene(motion: bvh.Motion, max_fps: float):
    """What the page shows: ``(meta dict, frame bytes)``."""
    skel = skeleton.Skeleton.from_motion(motion)
    root, quats = skeleton.motion_to_pose(motion)
    fps = motion.fps
    ratio = fps / max_fps
    if ratio > 1 + 1e-4:  # an integer ratio, so frames are picked, not blended
        k = round(ratio)  # CMU's 1 / 0.00833333 / 30 = 4.0000016 counts as 4
        fps = fps / (k if abs(ratio - k) <= 1e-4 * k else math.ceil(ratio))
        root, quats = skeleton.resample(root, quats, motion.fps, fps)
    fig = figure.make(skel)
    pts = skeleton.points(skel, root, quats)
    height = fig.height
    floor = figure.floor_height(fig, pts)
    leash = figure.LEASH * height
    target = figure.follow(root[:, [0, 2]] + np.asarray(skel.offsets[0])[[0, 2]], leash)
    data, scale = encode_pose(root, quats, target)

    xz = pts[..., [0, 2]].reshape(-1, 2)
    lo, hi = xz.min(0), xz.max(0)
    grid_step = height / 3.4  # ~50 cm squares under a 170-cm figure
    floor_size = grid_step * 2 * math.ceil((float(np.max(hi - lo)) / 2 + 5 * height)
                                           / (2 * grid_step))
    centre = np.round((lo + hi) / 2 / grid_step) * grid_step  # lines stay on the grid
    bones = [[int(fig.owner[b]), *_round(fig.local_end[b]), round(float(fig.radius[b]), 6),
              fig.sides[b]] for b in range(len(fig.start))]
    meta = {
        "format": 1,
        "fps": fps, "frames": len(quats), "names": list(skel.names),
        "parents": list(skel.parents), "offsets": _round(skel.offsets),
        "jointSides": list(fig.joint_sides), "jointRadius": _round(fig.joint_radius),
        "bones": bones, "height": height, "floor": floor,
        "floorSize": floor_size, "floorCentre": _round(centre), "gridStep": grid_step,
        "facing": _round(figure.facing(fig, pts[0])),
        "cameraDistance": figure.camera_distance(height, leash),
        "camera": {"fov": figure.FOV, "azimuth": figure.AZIMUTH,
                   "elevation": figure.ELEVATION, "look": figure.LOOK},
        "colours": {**{k: _hex(v) for k, v in figure.COLOURS.items()}, **_COLOURS},
        "root": scale,
    }
    return meta, data


_STYLE = """
html, body { margin: 0; height: 100%; background: #e9edf2; overflow: hidden;
  font: 14px system-ui, -apple-system, "Segoe UI", sans-serif; color: #222; }
#stage { position: absolute; inset: 0; }
#title { position: absolute; left: 12px; top: 10px; opacity: 0.75; pointer-events: none; }
#bar { position: absolute; left: 0; right: 0; bottom: 0; display: flex; gap: 10px;
  align-items: center; padding: 8px 12px; background: rgba(255, 255, 255, 0.8); }
#bar button { min-width: 40px; height: 30px; font-size: 15px; border: 1px solid #999;
  border-radius: 5px; background: #fff; cursor: pointer; }
#slider { flex: 1; }
#clock { font-variant-numeric: tabular-nums; min-width: 110px; text-align: right; }
#message { position: absolute; left: 50%; top: 40%; transform: translate(-50%, -50%);
  background: #fff; padding: 16px 20px; border-radius: 6px; box-shadow: 0 2px 8px #0003; }
"""


def page_html(motion: bvh.Motion, *, title: str = "dance", audio: bytes | None = None,
              audio_mime: str | None = None, max_fps: float = MAX_FPS,
              live: str | None = None) -> str:
    """The whole page for ``motion`` (and ``audio``, a song file's bytes of type
    ``audio_mime``) as text. See the module docstring.

    ``live``: a WebSocket path on the page's own host (``"/ws"``): the page then shows
    ``motion``'s first frame until frames arrive there, and draws each as it comes
    (:mod:`dancejax.apps.live`: JSON ``{"frame", "time", "root": [3], "quats": [4 J] wxyz}``),
    with no time slider; it reconnects when the stream closes."""
    if not isinstance(motion, bvh.Motion):
        raise TypeError(f"expected a bvh.Motion, got {type(motion).__name__}")
    if not (isinstance(max_fps, (int, float)) and math.isfinite(max_fps) and max_fps > 0):
        raise ValueError(f"max_fps must be a positive number, got {max_fps!r}")
    if (audio is None) != (audio_mime is None):
        raise ValueError("give audio and audio_mime together")
    meta, data = _scene(motion, float(max_fps))
    if live is not None:
        if not (isinstance(live, str) and live.startswith("/")):
            raise ValueError(f"live must be a path such as '/ws', got {live!r}")
        meta["live"] = live
    imports = {"three": _data_url(_vendor("three.module.min.js")),
               "three/addons/controls/OrbitControls.js": _data_url(_vendor("OrbitControls.js"))}
    player = (resources.files("dancejax.formats") / "player.js").read_text("utf-8")
    if "</script" in player.lower():
        raise AssertionError("player.js must not contain '</script'")
    parts = [
        "<!doctype html>", '<html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{html.escape(title)} · dancejax</title>",
        f'<meta name="generator" content="dancejax, three.js {THREE_VERSION} (MIT)">',
        f"<style>{_STYLE}</style>",
        f'<script type="importmap">{_script_json({"imports": imports})}</script>',
        '</head><body data-state="loading">',
        '<div id="stage"></div>',
        f'<div id="title">{html.escape(title)}</div>',
        '<div id="message" hidden></div>',
        '<div id="bar"><button id="play" title="play">▶</button>',
        ('<input id="slider" type="range" min="0" max="1" step="any" value="0" '
         'aria-label="time">'),
        '<span id="clock">0:00.0</span>',
        ('<button id="unmute" hidden title="the browser started the dance without sound">'
         '♪ sound on</button></div>'),
        '<audio id="song" preload="auto"></audio>',
        f'<script type="application/json" id="dance-meta">{_script_json(meta)}</script>',
        '<script type="text/plain" id="dance-pose">'
        + base64.b64encode(data).decode("ascii") + "</script>",
    ]
    if audio is not None:
        parts.append(f'<script type="text/plain" id="dance-audio" '
                     f'data-mime="{html.escape(audio_mime)}">'
                     + base64.b64encode(audio).decode("ascii") + "</script>")
    parts += [
        "<noscript>This page needs JavaScript to play the dance.</noscript>",
        f'<script type="module">\n{player}\n</script>',
        "</body></html>", "",
    ]
    return "\n".join(parts)


def audio_type(path: str | os.PathLike) -> str:
    """The MIME type of a song file from its extension; ViewError for others."""
    suffix = Path(path).suffix.lower()
    if suffix not in AUDIO_TYPES:
        raise ViewError(path, f"unknown song type {suffix or '(none)'!r}; use one of "
                              f"{', '.join(sorted(AUDIO_TYPES))}")
    return AUDIO_TYPES[suffix]


def check_page_path(path: str | os.PathLike) -> Path:
    """``path`` if it ends in .html or .htm, else ViewError."""
    path = Path(os.fspath(path))
    if path.suffix.lower() not in PAGE_SUFFIXES:
        raise ViewError(path, "a page must end in .html or .htm")
    return path


def write_page(motion: bvh.Motion, path: str | os.PathLike, *,
               audio_path: str | os.PathLike | None = None, overwrite: bool = False,
               max_fps: float = MAX_FPS) -> Path:
    """Write the player page of ``motion`` (with the song at ``audio_path``, embedded as
    its original bytes) to ``path`` (.html/.htm); returns the path.

    Whole or not at all (:func:`dancejax.core.io.write_text`); FileExistsError if ``path``
    exists and ``overwrite`` is False. ViewError for a bad page name or song.
    """
    path = check_page_path(path)
    audio = mime = None
    if audio_path is not None:
        mime = audio_type(audio_path)
        try:
            audio = Path(audio_path).read_bytes()
        except OSError as e:
            raise ViewError(audio_path, f"cannot read: {e.strerror or e}") from None
        if not audio:
            raise ViewError(audio_path, "the song file is empty")
    if not overwrite and (path.exists() or path.is_symlink()):  # before any work
        raise FileExistsError(17, "file exists; pass overwrite=True (--overwrite) to "
                                  "replace it", str(path))
    name = path.name[: -len(path.suffix)] or "dance"
    text = page_html(motion, title=name, audio=audio, audio_mime=mime, max_fps=max_fps)
    return io.write_text(path, text, overwrite=overwrite)


# ----------------------------------------------------------------------------- CLI
