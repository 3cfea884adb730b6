"""What people look at: dynamics plots and a stick-figure video of a dance.

* :func:`angular_dynamics`: per joint the magnitude of angular velocity (deg/s),
  acceleration (deg/s²) and jerk (deg/s³) of its local rotation, by finite differences.
* :func:`plot_dynamics`: those three as rows of one PNG, for chosen joints (default the
  hip and the left forearm, as in the thesis's figures). matplotlib, Agg backend.
* :func:`plot_prediction`: the same three for a predicted and a real clip side by side,
  every 5th frame, one column per joint (default the left forearm and the abdomen: the
  thesis's prediction-against-ground-truth figures).
* :func:`render_video`: a stick figure, front view turned 30° about the vertical axis, as a
  ``.gif`` with Pillow alone: the video where there is no ffmpeg (with ffmpeg,
  :mod:`dancejax.formats.video` renders the mp4 with the music in 3D).

Every file is written whole or not at all (:func:`dancejax.core.io.atomic_path`).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import jax
import numpy as np

from dancejax.core import io, shapes
from dancejax.motion import bvh, quat, skeleton
from dancejax.formats import figure

__all__ = ["DEFAULT_JOINTS", "GIF_FPS", "GIF_MAX_SECONDS", "PREDICTION_JOINTS",
           "angular_dynamics", "find_joints", "plot_dynamics", "plot_prediction",
           "render_video", "save_png"]

DEFAULT_JOINTS = ("hip", "lForeArm")  # the thesis's figures (CMU names)
PREDICTION_JOINTS = ("lForeArm", "abdomen")  # the thesis's prediction figures
# Other skeletons' names for the default joints (matched case-insensitively).
_ALIASES = {"hip": ("hips", "pelvis", "root", "mixamorig:hips"),
            "lforearm": ("leftforearm", "l_forearm", "leftlowerarm", "mixamorig:leftforearm",
                         "lelbow", "leftelbow"),
            "abdomen": ("spine", "spine1", "mixamorig:spine", "lowerback")}
GIF_FPS = 10.0  # a GIF holds every frame in memory: fewer frames per second ...
GIF_MAX_SECONDS = 60.0  # ... and at most the first minute

_angular_velocity = jax.jit(quat.angular_velocity, static_argnames=("axis", "exact"))


# ----------------------------------------------------------------------------------------
# Dynamics


def angular_dynamics(quats, fps: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Magnitudes of angular velocity, acceleration and jerk of each joint's local rotation.

    Args:
      quats: ``(F, J, 4)`` unit quaternions (wxyz), F >= 2.
      fps: frames per second.

    Returns:
      ``speed (F-1, J)`` deg/s, ``accel (F-2, J)`` deg/s², ``jerk (F-3, J)`` deg/s³ (empty
      where the clip is too short): norms of ω = :func:`dancejax.motion.quat.angular_velocity`
      (exact form) and of its first and second finite differences.
    """
    q = np.asarray(quats, np.float32)
    if q.ndim != 3 or q.shape[-1] != 4 or q.shape[0] < 2:
        raise ValueError(f"quats: expected (F >= 2, J, 4), got {q.shape}")
    # Padded to a power of two (repeating the last frame) so that clips of every length
    # share a few compiled programs; the padding only adds zero rates at the end.
    omega = shapes.bucketed(
        lambda x: _angular_velocity(x, 1.0 / fps, axis=0, exact=True), q)
    omega = np.degrees(omega.astype(np.float64))  # (F-1, J, 3)
    alpha = np.diff(omega, axis=0) * fps
    jerk = np.diff(alpha, axis=0) * fps
    return (np.linalg.norm(omega, axis=-1), np.linalg.norm(alpha, axis=-1),
            np.linalg.norm(jerk, axis=-1))


def find_joints(names: Sequence[str], wanted: Sequence[str]) -> list[int]:
    """Indices of ``wanted`` joints: exact name, else case-insensitive, else a known alias
    (``hip`` = ``Hips``, ``lForeArm`` = ``LeftForeArm``, ...). Raises ValueError naming
    the joints that are not there."""
    lower = [n.lower() for n in names]
    out, missing = [], []
    for w in wanted:
        if w in names:
            out.append(list(names).index(w))
            continue
        candidates = (w.lower(), *_ALIASES.get(w.lower(), ()))
        hit = next((lower.index(c) for c in candidates if c in lower), None)
        if hit is None:
            missing.append(w)
        else:
            out.append(hit)
    if missing:
        shown = ", ".join(names[:12]) + (", ..." if len(names) > 12 else "")
        raise ValueError(f"no joint named {', '.join(map(repr, missing))} in this skeleton "
                         f"({shown})")
    return out


def plot_dynamics(motion: bvh.Motion, path: str | os.PathLike, *,
                  joints: Sequence[str] | None = None, title: str | None = None,
                  overwrite: bool = False) -> Path:
    """PNG of angular velocity, acceleration and jerk over time (rows) for ``joints``.

    ``joints=None`` means :data:`DEFAULT_JOINTS`, and where the skeleton has neither of
    them, the root and the joint that moves most. Returns the path written.
    """
    import matplotlib

    matplotlib.use("Agg")  # no display; must come before pyplot is imported
    import matplotlib.pyplot as plt

    path = Path(path)
    _, quats = skeleton.motion_to_pose(motion)
    fps = motion.fps
    speed, accel, jerk = angular_dynamics(quats, fps)
    names = list(motion.names)
    if joints is None:
        try:
            idx = find_joints(names, DEFAULT_JOINTS)
        except ValueError:
            rest = speed[:, 1:].mean(0) if speed.size else np.zeros(0)
            idx = [0] + ([1 + int(np.argmax(rest))] if rest.size else [])
    else:
        idx = find_joints(names, joints)

    fig, axes = plt.subplots(3, 1, figsize=(9, 6.5), sharex=True, dpi=100)
    rows = ((speed, "angular velocity\n(deg/s)"), (accel, "angular acceleration\n(deg/s²)"),
            (jerk, "jerk\n(deg/s³)"))
    for k, (ax, (values, label)) in enumerate(zip(axes, rows)):
        t = (np.arange(values.shape[0]) + 1 + k / 2) / fps  # centred differences
        for j in idx:
            ax.plot(t, values[:, j], lw=0.8, label=names[j])
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize="small")
    axes[-1].set_xlabel("time (s)")
    fig.suptitle(title or f"{motion.num_frames} frames at {fps:g} fps")
    return save_png(fig, path, overwrite=overwrite)


def save_png(fig, path: str | os.PathLike, *, overwrite: bool = False) -> Path:
    """Lay out and write a matplotlib figure as PNG, whole or not at all, then close it
    (also when writing fails); returns the path."""
    import matplotlib.pyplot as plt

    path = Path(path)
    try:
        fig.tight_layout()
        with io.atomic_path(path, overwrite=overwrite) as tmp:
            fig.savefig(tmp, format="png")
    finally:
        plt.close(fig)
    return path


def plot_prediction(real, predicted, names: Sequence[str], fps: float,
                    path: str | os.PathLike, *, joints: Sequence[str] | None = None,
                    every: int = 5, title: str | None = None,
                    overwrite: bool = False) -> Path:
    """PNG of a prediction against the ground truth: rows angular velocity, acceleration
    and jerk (:func:`angular_dynamics`), one column per joint, the predicted and the real
    clip as two lines, plotted at every ``every``-th frame (the thesis plotted every 5th).

    Args:
      real, predicted: ``(F, J, 4)`` unit quaternions (wxyz) at ``fps``; the longer one is
        cut to the shorter (F >= 4 after the cut).
      names: the J joint names (``joints`` are looked up with :func:`find_joints`).
      joints: default :data:`PREDICTION_JOINTS`, and where the skeleton has neither of
        them, the two joints that move most in the real clip.

    Returns the path written (whole or not at all).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if every < 1:
        raise ValueError(f"every must be a positive int, got {every!r}")
    real, predicted = np.asarray(real, np.float32), np.asarray(predicted, np.float32)
    n = min(len(real), len(predicted))
    if n < 4:
        raise ValueError(f"need at least 4 frames of each clip, got {len(real)} and "
                         f"{len(predicted)}")
    dyn = {"predicted": angular_dynamics(predicted[:n], fps),
           "real": angular_dynamics(real[:n], fps)}
    if joints is None:
        try:
            idx = find_joints(list(names), PREDICTION_JOINTS)
        except ValueError:
            idx = sorted(np.argsort(-dyn["real"][0].mean(0))[:2].tolist())
    else:
        idx = find_joints(list(names), joints)
    labels = ("angular velocity\n(deg/s)", "angular acceleration\n(deg/s²)",
              "jerk\n(deg/s³)")
    fig, axes = plt.subplots(3, len(idx), figsize=(5.5 * len(idx), 6.5), sharex=True,
                             dpi=100, squeeze=False)
    for col, j in enumerate(idx):
        for row in range(3):
            ax = axes[row, col]
            shown = []
            for name, style in (("real", {"color": "0.35", "lw": 1.0}),
                                ("predicted", {"color": "tab:red", "lw": 1.0})):
                values = dyn[name][row][::every, j]
                t = (np.arange(len(values)) * every + 1 + row / 2) / fps
                ax.plot(t, values, label=name, **style)
                shown.append(values)
            _cut_outliers(ax, np.concatenate(shown))
            ax.grid(alpha=0.3)
            if col == 0:
                ax.set_ylabel(labels[row])
        axes[0, col].set_title(names[j])
        axes[-1, col].set_xlabel("time (s)")
    axes[0, 0].legend(loc="upper right", fontsize="small")
    fig.suptitle(title or f"predicted against real, {n} frames at {fps:g} fps, "
                          f"every {every}th frame plotted")
    return save_png(fig, path, overwrite=overwrite)


def _cut_outliers(ax, values: np.ndarray) -> None:
    """A few frames far above the rest (a capture glitch: the CMU clips' first frames jump
    up to 85 deg in one frame) would flatten every other line: cut the axis at 1.2 times
    the 99th percentile and say, in the plot, what went off it."""
    if values.size < 20:
        return
    top = 1.2 * float(np.percentile(values, 99))
    peak = float(values.max())
    if top > 0 and peak > 1.5 * top:
        ax.set_ylim(0, top)
        ax.text(1.0, 1.01, f"off scale: {int((values > top).sum())} point(s), max {peak:,.0f}",
                transform=ax.transAxes, ha="right", va="bottom", fontsize="x-small",
                color="0.3")


# ----------------------------------------------------------------------------------------
# Video


def _projector(positions: np.ndarray, size: int, up_axis: int):
    """Orthographic view turned 30° about the vertical axis, fitted to every frame."""
    horiz = [a for a in range(3) if a != up_axis]
    c, s = np.cos(np.radians(30)), np.sin(np.radians(30))
    u = positions[..., horiz[0]] * c + positions[..., horiz[1]] * s
    v = positions[..., up_axis]
    lo = np.array([np.nanmin(u), np.nanmin(v)])
    hi = np.array([np.nanmax(u), np.nanmax(v)])
    centre, extent = (lo + hi) / 2, max(float(np.max(hi - lo)), 1e-6)
    scale = 0.85 * size / extent

    def project(p: np.ndarray) -> np.ndarray:  # (J, 3) -> (J, 2) pixels, y down
        pu = p[:, horiz[0]] * c + p[:, horiz[1]] * s
        x = size / 2 + (pu - centre[0]) * scale
        y = size / 2 - (p[:, up_axis] - centre[1]) * scale
        return np.stack([x, y], axis=-1)

    return project


def _frames(skel: skeleton.Skeleton, positions: np.ndarray, size: int, stride: int):
    from PIL import Image, ImageDraw

    project = _projector(positions, size, up_axis=1)  # BVH: Y up
    bones = [(j, p) for j, p in enumerate(skel.parents) if p >= 0]
    ground = float(project(positions[:1, :1].reshape(1, 3)).reshape(2)[1])
    floor_y = min(size - 4, ground + 0.42 * size)
    width = max(2, size // 120)
    for f in range(0, positions.shape[0], stride):
        img = Image.new("RGB", (size, size), (250, 250, 247))
        draw = ImageDraw.Draw(img)
        draw.line([(0, floor_y), (size, floor_y)], fill=(200, 200, 200), width=1)
        xy = project(positions[f])
        for j, p in bones:
            colour = (200, 60, 50) if figure.side(skel.names[j]) == "left" else (40, 80, 160)
            draw.line([tuple(xy[p]), tuple(xy[j])], fill=colour, width=width)
        r = width + 1
        x0, y0 = xy[0]
        draw.ellipse([x0 - r, y0 - r, x0 + r, y0 + r], fill=(30, 30, 30))
        yield img


def render_video(skel: skeleton.Skeleton, positions, path: str | os.PathLike, fps: float, *,
                 size: int = 320, stride: int | None = None, max_frames: int | None = None,
                 overwrite: bool = False) -> Path:
    """Stick-figure animation of ``positions (F, J, 3)`` (world units, Y up) at ``fps`` as a
    ``.gif``: Pillow only (no ffmpeg, no sound: the mp4 with the music in 3D is
    :func:`dancejax.formats.video.render_video`), at about :data:`GIF_FPS` frames per second and at
    most :data:`GIF_MAX_SECONDS` seconds (a GIF keeps every frame in memory). ``stride``
    (every n-th frame; overrides that rate) and ``max_frames`` (of the input) make it
    faster, e.g. for tests. ``size``: width and height in pixels. Returns the path.
    """
    path = Path(path)
    positions = np.asarray(positions, np.float32)
    if positions.ndim != 3 or positions.shape[1:] != (skel.num_joints, 3) or not len(positions):
        raise ValueError(f"positions: expected (F >= 1, {skel.num_joints}, 3), "
                         f"got {positions.shape}")
    if path.suffix.lower() != ".gif":
        raise ValueError(f"{path}: a stick-figure video must end in .gif")
    if stride is None:
        stride = max(1, round(fps / GIF_FPS))
    if max_frames is None:
        max_frames = int(GIF_MAX_SECONDS * fps)
    positions = positions[:max_frames]
    with io.atomic_path(path, overwrite=overwrite) as tmp:
        _write_gif(_frames(skel, positions, size, stride), tmp, fps / stride)
    return path


def _write_gif(frames, path: Path, fps: float) -> None:
    from PIL import Image

    # Palette images keep each frame at 1 byte per pixel in memory.
    images = [im.convert("P", palette=Image.Palette.ADAPTIVE, colors=16) for im in frames]
    images[0].save(path, format="GIF", save_all=True, append_images=images[1:],
                   duration=round(1000 / fps), loop=0)
