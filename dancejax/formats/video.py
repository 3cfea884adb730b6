"""A 3D video of a dance with its music: ``render_video(motion, "dance.mp4", audio_path=song)``.

The figure of :mod:`dancejax.formats.figure` (capsules and joint balls, left red, right blue) in
perspective, three-quarter front view, on a floor grid with soft shadows, 30 frames per
second; the camera follows the dancer horizontally once it travels (the leash of
:func:`dancejax.formats.figure.follow`) and keeps the whole body in frame; the same camera as the
page of :mod:`dancejax.apps.view`.

Frames are drawn by a small painter's-algorithm renderer (NumPy projection, Pillow
drawing at twice the size, then halved for smooth edges) and piped to ffmpeg (H.264
``superfast``, CRF 26, yuv420p, about 6 MB a minute; the song muxed in as AAC). That is
faster than matplotlib's mplot3d (on a 2-core machine busy with training: 27 ms a frame
for mplot3d's lines alone, 15-25 ms for this whole picture) and draws the nearer limb
over the farther one, which mplot3d does not within one collection.

No ffmpeg: :class:`VideoError` at once, before any work (:func:`available` says in
advance; the caller can fall back to :func:`dancejax.formats.viz.render_video`'s GIF).
"""

from __future__ import annotations

import contextlib
import errno
import math
import os
import shutil
import signal
import subprocess
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from dancejax.core import errors, io
from dancejax.core.errors import DancejaxError
from dancejax.motion import bvh, skeleton
from dancejax.formats import figure

if TYPE_CHECKING:
    from PIL import Image

__all__ = ["FPS", "VideoError", "available", "render_video"]

FPS = 30.0
_SS = 2  # supersampling: drawn at twice the size, then halved
_SKY, _FLOOR_FAR = np.array([233, 237, 242]), np.array([214, 214, 210])
_FLOOR_NEAR, _GRID = np.array([201, 200, 194]), np.array([150, 149, 143])
_SHADOW = (168, 167, 162)


class VideoError(DancejaxError, RuntimeError):
    """A video that cannot be made (no ffmpeg, a bad name or song). ``source: cause``."""

    def __init__(self, source, cause: str):
        super().__init__(f"{os.fspath(source)}: {cause}")


def available() -> bool:
    """Whether ffmpeg is installed (else :func:`render_video` raises VideoError)."""
    return shutil.which("ffmpeg") is not None


# ----------------------------------------------------------------------------- camera


class _Camera:
    """A pinhole camera at ``eye`` looking along ``forward`` (unit), Y up; pixels of an
    image ``width`` x ``height`` (y down)."""

    def __init__(self, forward: np.ndarray, width: int, height: int, near: float):
        self.f = forward / np.linalg.norm(forward)
        self.r = np.cross(self.f, [0.0, 1.0, 0.0])
        self.r /= np.linalg.norm(self.r)  # nonzero: the camera never looks straight down
        self.u = np.cross(self.r, self.f)
        self.w, self.h = width, height
        self.focal = (height / 2) / math.tan(math.radians(figure.FOV / 2))
        self.near = near

    def project(self, eye: np.ndarray, p: np.ndarray):
        """``p (..., 3)`` -> ``(xy (..., 2) pixels, depth (...))``; depth <= near is behind."""
        d = p - eye
        z = d @ self.f
        safe = np.maximum(z, self.near)  # points behind the camera are dropped by callers
        x = self.w / 2 + self.focal * (d @ self.r) / safe
        y = self.h / 2 - self.focal * (d @ self.u) / safe
        return np.stack([x, y], -1), z

    def horizon(self) -> float:
        """The image row of the floor's horizon (directions with no vertical part)."""
        rise = math.asin(max(-1.0, min(1.0, -float(self.f[1]))))
        return self.h / 2 - self.focal * math.tan(rise)


def _background(cam: _Camera) -> Image.Image:
    from PIL import Image

    rows = np.arange(cam.h, dtype=np.float64)
    horizon = cam.horizon()
    below = np.clip((rows - horizon) / max(cam.h - horizon, 1.0), 0.0, 1.0)[:, None]
    floor = _FLOOR_FAR + (_FLOOR_NEAR - _FLOOR_FAR) * np.sqrt(below)
    sky = _SKY + (rows[:, None] / cam.h) * 6.0  # a hint of gradient
    colour = np.where((rows >= horizon)[:, None], floor, sky)
    img = np.broadcast_to(colour[:, None, :], (cam.h, cam.w, 3))
    return Image.fromarray(np.clip(img, 0, 255).astype(np.uint8), "RGB")


# ----------------------------------------------------------------------------- drawing


def _shade(rgb, k: float) -> tuple[int, int, int]:
    return tuple(int(max(0, min(255, round(c * k)))) for c in rgb)


_SHADES = 16  # brightness levels of a bone (colours are looked up, not computed per bone)
_JOINT_COLOURS = {side: _shade(rgb, 0.62) for side, rgb in figure.COLOURS.items()}


def _palette() -> dict[str, list[tuple[tuple[int, int, int], tuple[int, int, int]]]]:
    """Per side and brightness level ``0 .. _SHADES``: (body colour, highlight colour)."""
    return {side: [(_shade(rgb, 0.72 + 0.28 * k / _SHADES), _shade(rgb, 1.0 + 0.28 * k / _SHADES))
                   for k in range(_SHADES + 1)] for side, rgb in figure.COLOURS.items()}


def _draw_grid(draw, cam: _Camera, eye, floor_y: float, target_xz, grid_step: float,
               height: float) -> None:
    """World-fixed floor lines within 5 heights of the target, fading with distance."""
    reach, pieces = 5.0 * height, 4
    lines = []
    for axis in (0, 2):  # lines of constant x, then of constant z
        centre = target_xz[0 if axis == 0 else 1]
        along = target_xz[1 if axis == 0 else 0]
        ks = np.arange(math.floor((centre - reach) / grid_step),
                       math.ceil((centre + reach) / grid_step) + 1)
        s = np.linspace(along - reach, along + reach, pieces + 1)
        seg = np.zeros((len(ks), pieces + 1, 3))
        seg[..., axis] = ks[:, None] * grid_step
        seg[..., 2 - axis] = s[None, :]
        lines.append(seg)
    seg = np.concatenate(lines)
    seg[..., 1] = floor_y
    xy, z = cam.project(eye, seg)
    mid = 0.5 * (seg[:, 1:] + seg[:, :-1])
    dist = np.hypot(mid[..., 0] - target_xz[0], mid[..., 2] - target_xz[1])
    fade = np.clip((dist - 2.0 * height) / (3.0 * height), 0.0, 1.0)
    colour = np.round(_GRID + (_FLOOR_FAR - _GRID) * fade[..., None]).astype(int)
    visible = (z[:, 1:] > cam.near) & (z[:, :-1] > cam.near) & (fade < 1.0)
    for li, pi in zip(*np.nonzero(visible)):
        draw.line([tuple(xy[li, pi]), tuple(xy[li, pi + 1])],
                  fill=tuple(colour[li, pi].tolist()), width=_SS)


def _disc(draw, xy, r: float, colour) -> None:
    x, y = xy
    if math.isfinite(x + y):
        draw.ellipse([x - r, y - r, x + r, y + r], fill=colour)


def _draw_frame(draw, cam: _Camera, eye, pts, fig: figure.Figure, floor_y: float,
                light: np.ndarray, palette) -> None:
    """One frame's shadows and figure onto ``draw`` (an ImageDraw); ``light``: the unit
    direction the sunlight travels (downwards). Bones are lines with round ends (a disc
    at an End Site; a joint has its ball); painted far to near."""
    num = len(fig.joint_radius)
    start, end = fig.start, fig.end

    # Shadows: the bones and balls pressed onto the floor along the light.
    lift = (pts[:, 1] - floor_y) / -light[1]
    flat = pts + lift[:, None] * light
    flat[:, 1] = floor_y
    sxy, sz = cam.project(eye, flat)
    ok = (sz > cam.near) & np.isfinite(sxy).all(-1)
    widths = 2 * fig.radius * cam.focal / np.maximum(0.5 * (sz[start] + sz[end]), cam.near)
    ends = np.zeros(len(pts))
    for b in np.nonzero(ok[start] & ok[end])[0]:
        draw.line([tuple(sxy[start[b]]), tuple(sxy[end[b]])], fill=_SHADOW,
                  width=max(1, round(widths[b])))
        ends[start[b]] = max(ends[start[b]], widths[b])
        ends[end[b]] = max(ends[end[b]], widths[b])
    for p in np.nonzero(ends)[0]:
        _disc(draw, sxy[p], ends[p] / 2, _SHADOW)

    # The figure, far to near.
    xy, z = cam.project(eye, pts)
    axis = pts[end] - pts[start]
    n = np.linalg.norm(axis, axis=-1)  # > 0: zero-length bones are not in the figure
    # Lambert on a tube: brighter where the light falls across it, not along it.
    lit = np.sqrt(np.maximum(0.0, 1.0 - (axis @ light / np.maximum(n, 1e-30)) ** 2))
    level = np.round(lit * _SHADES).astype(int)
    bone_depth = 0.5 * (z[start] + z[end])
    balls = np.nonzero(fig.joint_radius > 0)[0]
    depth = np.concatenate([bone_depth, z[balls] - fig.joint_radius[balls]])
    for k in np.argsort(-depth, kind="stable"):
        if k < len(start):
            if z[start[k]] <= cam.near or z[end[k]] <= cam.near:
                continue
            body, shine = palette[fig.sides[k]][level[k]]
            w = max(1.0, 2 * fig.radius[k] * cam.focal / bone_depth[k])
            a, b = xy[start[k]], xy[end[k]]
            if not np.isfinite(a).all() or not np.isfinite(b).all():
                continue
            draw.line([tuple(a), tuple(b)], fill=body, width=max(1, round(w)))
            if end[k] >= num:  # an End Site: round the tip
                _disc(draw, b, w / 2, body)
            off = -0.18 * w
            draw.line([(a[0] + off, a[1] + off), (b[0] + off, b[1] + off)], fill=shine,
                      width=max(1, round(0.35 * w)))  # a highlight
        else:
            j = balls[k - len(start)]
            if z[j] <= cam.near:
                continue
            r = fig.joint_radius[j] * cam.focal / z[j]
            _disc(draw, xy[j], r, _JOINT_COLOURS[fig.joint_sides[j]])


def _frames(motion: bvh.Motion, width: int, height: int):
    """``(frame count, iterator of RGB images width x height)`` at :data:`FPS`."""
    from PIL import ImageDraw

    skel = skeleton.Skeleton.from_motion(motion)
    root, quats = skeleton.motion_to_pose(motion)
    if abs(motion.fps - FPS) > 1e-6 * FPS:
        root, quats = skeleton.resample(root, quats, motion.fps, FPS)
    fig = figure.make(skel)
    pts_all = skeleton.points(skel, root, quats).astype(np.float64)
    floor_y = figure.floor_height(fig, pts_all)
    leash = figure.LEASH * fig.height
    target = figure.follow(root[:, [0, 2]] + np.asarray(skel.offsets[0])[[0, 2]], leash)
    fx, fz = figure.facing(fig, pts_all[0])
    turn, rise = math.radians(figure.AZIMUTH), math.radians(figure.ELEVATION)
    out = np.array([fx * math.cos(turn) - fz * math.sin(turn), 0.0,
                    fx * math.sin(turn) + fz * math.cos(turn)])
    dist = figure.camera_distance(fig.height, leash)
    offset = dist * np.array([math.cos(rise) * out[0], math.sin(rise), math.cos(rise) * out[2]])
    look_y = floor_y + figure.LOOK * fig.height
    # Sunlight from above, behind the camera and a little to its left: shadows fall
    # behind the dancer, as in the page.
    light = np.array([-0.5 * out[0] - 0.3 * out[2], -1.0, -0.5 * out[2] + 0.3 * out[0]])
    light /= np.linalg.norm(light)
    cam = _Camera(-offset, width * _SS, height * _SS, near=0.02 * fig.height)
    background = _background(cam)
    grid_step = fig.height / 3.4
    palette = _palette()

    def frames():
        floor, floor_at = None, None  # the floor image of the last camera target
        for f in range(len(pts_all)):
            eye = np.array([target[f, 0], look_y, target[f, 1]]) + offset
            if floor_at is None or not np.array_equal(floor_at, target[f]):
                floor, floor_at = background.copy(), target[f]
                _draw_grid(ImageDraw.Draw(floor), cam, eye, floor_y, target[f], grid_step,
                           fig.height)
            img = floor.copy()
            _draw_frame(ImageDraw.Draw(img), cam, eye, pts_all[f], fig, floor_y, light,
                        palette)
            yield img.reduce(_SS)

    return len(pts_all), frames()


# ----------------------------------------------------------------------------- ffmpeg


def render_video(motion: bvh.Motion, path: str | os.PathLike, *,
                 audio_path: str | os.PathLike | None = None, overwrite: bool = False,
                 width: int = 640, height: int = 480) -> Path:
    """An ``.mp4`` of ``motion`` at 30 fps, ``width`` x ``height`` (made even), H.264,
    with ``audio_path`` muxed in as AAC (cut to the dance's length). Returns the path.

    Whole or not at all (:func:`dancejax.core.io.atomic_path`); FileExistsError if ``path``
    exists and ``overwrite`` is False. VideoError, before any work, where ffmpeg is
    missing, ``path`` does not end in .mp4 or the song cannot be read; OSError if ffmpeg
    fails (:class:`dancejax.core.io.DiskFullError`, naming ``path``, where it found the disk
    full).
    """
    path = Path(os.fspath(path))
    if not isinstance(motion, bvh.Motion):
        raise TypeError(f"expected a bvh.Motion, got {type(motion).__name__}")
    if path.suffix.lower() != ".mp4":
        raise VideoError(path, "a video must end in .mp4")
    for name, v in (("width", width), ("height", height)):
        if not (isinstance(v, (int, np.integer)) and 16 <= v <= 8192):
            raise ValueError(f"{name} must be an int in [16, 8192], got {v!r}")
    ffmpeg = shutil.which("ffmpeg")
    if ffmpeg is None:
        raise VideoError(path, "ffmpeg is not installed (apt-get install ffmpeg); cannot "
                               "write an mp4")
    if audio_path is not None and not os.access(audio_path, os.R_OK):
        raise VideoError(audio_path, "cannot read the song")
    if not overwrite and (path.exists() or path.is_symlink()):  # before any work
        raise FileExistsError(17, "file exists; pass overwrite=True (--overwrite) to "
                                  "replace it", str(path))
    width, height = int(width) + int(width) % 2, int(height) + int(height) % 2
    count, frames = _frames(motion, width, height)
    with io.atomic_path(path, overwrite=overwrite) as tmp:
        _pipe(ffmpeg, frames, tmp, width, height, count / FPS, audio_path, name=path)
    return path


def _pipe(ffmpeg: str, frames, path: Path, width: int, height: int, seconds: float,
          audio_path, *, name: Path) -> None:
    """ffmpeg encodes ``frames`` into ``path``; its failures name ``name`` (the user's)."""
    cmd = [ffmpeg, "-loglevel", "error", "-y", "-f", "rawvideo", "-pix_fmt", "rgb24",
           "-s", f"{width}x{height}", "-r", f"{FPS:g}", "-i", "-"]
    if audio_path is not None:
        cmd += ["-i", os.fspath(audio_path), "-map", "0:v:0", "-map", "1:a:0",
                "-c:a", "aac", "-b:a", "128k"]
    cmd += ["-t", f"{seconds:.6f}", "-c:v", "libx264", "-preset", "superfast", "-crf", "26",
            "-pix_fmt", "yuv420p", "-r", f"{FPS:g}", "-movflags", "+faststart",
            "-f", "mp4", os.fspath(path)]
    proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        for im in frames:
            proc.stdin.write(im.tobytes())
    except BrokenPipeError:  # ffmpeg stopped early: its message says why
        pass
    finally:  # also on an error while drawing, so that ffmpeg is never left waiting
        with contextlib.suppress(OSError):
            proc.stdin.close()
        err = proc.stderr.read().decode(errors="replace")
        proc.wait()
    if proc.returncode == -signal.SIGXFSZ:  # past the file-size limit (ulimit -f)
        raise io.DiskFullError(name, errno.EFBIG)
    died = errors.signal_message(proc.returncode)
    if died is not None:
        raise OSError(f"{name}: ffmpeg died by {died}; run the command again, and if it dies "
                      "again, reinstall ffmpeg")
    if proc.returncode != 0:
        full = io.full_disk_errno(err)  # ffmpeg's own "No space left on device"
        if full is not None:
            raise io.DiskFullError(name, full)
        raise OSError(f"{name}: ffmpeg failed ({' '.join(err.split())[:300] or proc.returncode})")
