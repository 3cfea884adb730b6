"""Dance inside Blender: the add-on, built from the package, and the dance it asks for.

    python -m dancejax blender build dancejax_blender.zip   # Blender: Preferences > Add-ons
    python -m dancejax blender info                         # what the add-on's "Check" button runs
    python -m dancejax blender dance --armature ARM.json --song SONG --out KEYS.json
                                                            # what its "Dance" button runs

Blender ships its own Python, and JAX does not belong inside it. The add-on (its source is
``dancejax/apps/blender_addon/``: plain files that :func:`build` zips and dancejax never
imports) describes the selected armature's rest pose in a small JSON file, runs this
module's ``dance`` as a child process with the interpreter in its preferences (the one
that ran ``build``, unless changed), and keys what comes back.

``dance`` puts the dance on the armature as ``sample.py --rig`` does (the same
:func:`dancejax.dancing.sampling.sample`, the bone map found by name or shape): the armature
becomes a BVH rig at rest, and the retargeted dance is turned into each pose bone's own
terms, what Blender keys:

* **Frames.** Blender's world is Z-up, BVH's Y-up: a point ``(x, y, z)`` in Blender is
  ``(x, z, -y)`` in the rig (``_Z_UP_TO_Y_UP``), after the armature object's rotation
  and scale (its translation is left out: the rig stands at the object's origin). Every
  joint of the rig is at rest with a zero rotation, so a joint's BVH rotation is its turn
  away from the rest in the rig's world.
* **Pose bones.** With ``c`` the object's rotation into the rig's world and ``b`` a
  bone's rest rotation in armature space (``bone.matrix_local``), a rig joint's local
  rotation ``l`` is the pose bone's ``rotation_quaternion = (c b)^-1 l (c b)``: Blender
  evaluates a bone as its parent's pose, then its rest relative to the parent's rest, then
  its own rotation, so the parent's turn comes first, as in BVH. The first root bone's
  ``location`` is its head's travel in its rest frame.
* **The floor.** Importers guess the tails of leaf bones (glTF has none), so tails are not
  used, and a rig whose feet end at the ankles would stand on its ankles; where the add-on
  sends the lowest point of the armature's meshes at rest (below the feet), the dance's
  floor is put there instead.

Quaternions are wxyz, ``(..., 4)``, as everywhere in dancejax (Blender's are wxyz too).

One concept, the add-on's dancejax side (built, and the dance it asks for), so one module
of about 500 lines.
"""

from __future__ import annotations

import argparse
import dataclasses
import io as _io
import json
import math
import os
import subprocess
import sys
import tempfile
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import numpy as np

import dancejax
from dancejax.core import io
from dancejax.core.errors import DancejaxError
from dancejax.motion import body_parts, bvh, skeleton

__all__ = ["ADDON_MODULE", "Armature", "BlenderError", "DEFAULT_CHECKPOINT", "PoseKeys",
           "add_arguments", "armature_rig", "build", "dance", "floor_lift", "lifted", "main",
           "model_info", "pose_keys", "read_armature", "rig_motion", "run"]

ADDON_MODULE = "dancejax_blender"  # the add-on's folder in the zip and its module in Blender
ADDON_SOURCE = Path(__file__).resolve().parent / "blender_addon"
ADDON_FILES = ("__init__.py", "job.py", "scene.py")
# The bundled model, where the package keeps it (dancejax.nn.checkpoint.bundled_model())
DEFAULT_CHECKPOINT = Path(__file__).resolve().parents[1] / "models" / "default"  # the bundled
ARMATURE_FORMAT = "dancejax-armature/1"
KEYS_FORMAT = "dancejax-keys/1"
PROGRESS = "progress"  # a child's progress line: "progress 0.35 what it is doing"

# Blender (x, y, z), Z up and -Y forward -> BVH (x, z, -y), Y up and +Z forward: what
# Blender's own BVH importer undoes (axis_forward="-Z", axis_up="Y").
_Z_UP_TO_Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
_ROOT_CHANNELS = ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")
_CHANNELS = ("Zrotation", "Xrotation", "Yrotation")


class BlenderError(DancejaxError, ValueError):
    """A file from the add-on (an armature, a request) that cannot be used; names it."""


# ----------------------------------------------------------------------------------------
# Small rotation algebra (NumPy, float64; wxyz)


def _mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, ax, ay, az = np.moveaxis(np.asarray(a, np.float64), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b, np.float64), -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz,
                     aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw], axis=-1)


def _conj(q: np.ndarray) -> np.ndarray:
    return np.asarray(q, np.float64) * np.array([1.0, -1.0, -1.0, -1.0])


def _rotation_part(m: np.ndarray) -> np.ndarray:
    """The nearest rotation to a ``(3, 3)`` matrix (its polar factor; a reflection, which
    no armature has, is refused)."""
    u, _, vt = np.linalg.svd(np.asarray(m, np.float64))
    r = u @ vt
    if np.linalg.det(r) < 0:
        raise ValueError("a mirrored matrix (negative scale) is not a rotation")
    return r


def _matrix_to_quat(m: np.ndarray) -> np.ndarray:
    """A rotation matrix ``(3, 3)`` -> a unit quaternion ``(4,)`` wxyz, w >= 0 (Shepperd's
    method: the largest of the four squares is the one divided by, never a small one)."""
    m = np.asarray(m, np.float64)
    tr = np.trace(m)
    squares = np.array([1 + tr, 1 + 2 * m[0, 0] - tr, 1 + 2 * m[1, 1] - tr,
                        1 + 2 * m[2, 2] - tr])
    k = int(np.argmax(squares))
    s = math.sqrt(max(squares[k], 1e-300))  # >= 1 for a rotation: the guard never bites
    if k == 0:
        q = [s / 2, (m[2, 1] - m[1, 2]) / (2 * s), (m[0, 2] - m[2, 0]) / (2 * s),
             (m[1, 0] - m[0, 1]) / (2 * s)]
    elif k == 1:
        q = [(m[2, 1] - m[1, 2]) / (2 * s), s / 2, (m[0, 1] + m[1, 0]) / (2 * s),
             (m[0, 2] + m[2, 0]) / (2 * s)]
    elif k == 2:
        q = [(m[0, 2] - m[2, 0]) / (2 * s), (m[0, 1] + m[1, 0]) / (2 * s), s / 2,
             (m[1, 2] + m[2, 1]) / (2 * s)]
    else:
        q = [(m[1, 0] - m[0, 1]) / (2 * s), (m[0, 2] + m[2, 0]) / (2 * s),
             (m[1, 2] + m[2, 1]) / (2 * s), s / 2]
    q = np.asarray(q)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


# ----------------------------------------------------------------------------------------
# The armature, as the add-on describes it


class Armature(NamedTuple):
    """An armature at rest, as the add-on describes it (:data:`ARMATURE_FORMAT`), its bones
    in depth-first order (parents first; the root with the most bones below it first).

    ``names (J,)``; ``parents (J,)`` (-1 for a root); ``heads (J, 3)`` each bone's head in
    armature space (``bone.head_local``); ``rests (J, 4)`` each bone's rest rotation in
    armature space (``bone.matrix_local``), wxyz; ``world (3, 3)`` the object's rotation
    and scale; ``floor`` the height (world Z, from the object's origin) of the lowest point
    of the armature's meshes at rest, or None; ``name`` the object's name.
    """

    name: str
    names: tuple[str, ...]
    parents: tuple[int, ...]
    heads: np.ndarray
    rests: np.ndarray
    world: np.ndarray
    floor: float | None


def _finite(value, shape: tuple[int, ...], what: str, path: str) -> np.ndarray:
    try:
        a = np.asarray(value, np.float64)
    except (TypeError, ValueError):
        a = None
    if a is None or a.shape != shape or not np.isfinite(a).all():
        raise BlenderError(f"{path}: {what} must be {shape} finite numbers")
    return a


def read_armature(path: str | os.PathLike) -> Armature:
    """The add-on's description of an armature (JSON); BlenderError naming the file when it
    is not one, with bones that repeat a name or whose parents form no tree."""
    where = os.fspath(path)
    try:
        raw = json.loads(Path(where).read_text("utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise BlenderError(f"{where}: not an armature description ({e})") from None
    if not isinstance(raw, dict) or raw.get("format") != ARMATURE_FORMAT:
        raise BlenderError(f"{where}: not an armature description (format "
                           f"{ARMATURE_FORMAT!r} expected)")
    bones = raw.get("bones")
    if not isinstance(bones, list) or not bones:
        raise BlenderError(f"{where}: the armature has no bones")
    names = [b.get("name") if isinstance(b, dict) else None for b in bones]
    if not all(isinstance(n, str) and n and "\n" not in n for n in names):
        raise BlenderError(f"{where}: every bone needs a one-line name")
    if len(set(names)) != len(names):
        raise BlenderError(f"{where}: bone names repeat")
    parents = []
    for b in bones:
        p = b.get("parent", -1)
        if isinstance(p, bool) or not isinstance(p, int) or not -1 <= p < len(bones):
            raise BlenderError(f"{where}: bone {b['name']!r}: parent must be a bone index or -1")
        parents.append(p)
    heads = np.stack([_finite(b.get("head"), (3,), f"bone {b['name']!r} head", where)
                      for b in bones])
    rests = np.stack([_matrix_to_quat(_rotation_part(
        _finite(b.get("matrix"), (3, 3), f"bone {b['name']!r} matrix", where)))
        for b in bones])
    world = _finite(raw.get("matrix_world", np.eye(3).tolist()), (3, 3), "matrix_world",
                    where)
    if abs(np.linalg.det(world)) < 1e-12:
        raise BlenderError(f"{where}: the armature object is scaled to nothing")
    floor_ = raw.get("floor")
    if floor_ is not None:
        floor_ = float(_finite(floor_, (), "floor", where))
    order = _depth_first(parents, where)
    index = {old: new for new, old in enumerate(order)}
    return Armature(str(raw.get("name") or "armature"), tuple(names[i] for i in order),
                    tuple(-1 if parents[i] < 0 else index[parents[i]] for i in order),
                    heads[order], rests[order], world, floor_)


def _depth_first(parents: list[int], where: str) -> list[int]:
    kids: list[list[int]] = [[] for _ in parents]
    roots = []
    for j, p in enumerate(parents):
        (roots if p < 0 else kids[p]).append(j)

    def size(j: int) -> int:
        return 1 + sum(size(k) for k in kids[j])

    order: list[int] = []
    stack = sorted(roots, key=lambda r: -size(r))[::-1]
    while stack:
        j = stack.pop()
        order.append(j)
        stack.extend(reversed(kids[j]))
    if len(order) != len(parents):
        raise BlenderError(f"{where}: the bones' parents form a loop")
    return order


def _to_rig_space(arm: Armature) -> np.ndarray:
    """Armature space -> the rig's world, ``(3, 3)`` (points: rotation and scale)."""
    return _Z_UP_TO_Y_UP @ arm.world


def armature_rig(arm: Armature) -> body_parts.Rig:
    """The armature as a :class:`dancejax.motion.body_parts.Rig`: one joint per bone, at its head,
    every rest rotation zero (so the rig's world is Y-up, in the world's units); the first
    root moves (``Xposition Yposition Zposition`` then ZXY), every other joint turns
    (ZXY); no End Sites (tails are not used). Other roots stand where they are."""
    pos = arm.heads @ _to_rig_space(arm).T
    first = True
    offsets, channels = [], []
    for j, p in enumerate(arm.parents):
        if p >= 0:
            offsets.append(tuple(pos[j] - pos[p]))
            channels.append(_CHANNELS)
        elif first:
            offsets.append((0.0, 0.0, 0.0))
            channels.append(_ROOT_CHANNELS)
            first = False
        else:
            offsets.append(tuple(pos[j]))
            channels.append(_CHANNELS)
    skel = skeleton.Skeleton(names=arm.names, parents=arm.parents, offsets=tuple(offsets),
                             channels=tuple(channels), end_sites=())
    rest = np.tile([1.0, 0.0, 0.0, 0.0], (len(arm.names), 1))
    return body_parts.Rig(skel, rest, pos[0].copy(), body_parts.UP.copy(),
                        f"armature {arm.name!r}")


def rig_motion(rig: body_parts.Rig) -> bvh.Motion:
    """The rig at rest as a one-frame BVH motion (what ``--rig`` reads)."""
    return skeleton.pose_to_motion(rig.skeleton, rig.root[None].astype(np.float32),
                                   rig.rest[None].astype(np.float32), 1 / 30)


def floor_lift(arm: Armature, rig: body_parts.Rig) -> float:
    """How far to move a dance on ``rig`` up (negative: down) so that its floor is the
    armature's mesh floor rather than the rig's lowest foot joint: 0 without a mesh floor,
    or where the meshes do not reach below the feet."""
    if arm.floor is None:
        return 0.0
    roles = body_parts.find_roles(rig)
    feet = [roles.one[k] for k in ("foot.l", "foot.r", "toe.l", "toe.r") if k in roles.one]
    pos = arm.heads @ _to_rig_space(arm).T
    lowest = float(pos[feet, 1].min())
    return arm.floor - lowest if arm.floor < lowest else 0.0


class PoseKeys(NamedTuple):
    """What the add-on keys, per frame: ``rotations (T, J, 4)`` each pose bone's
    ``rotation_quaternion`` (wxyz, in the armature's bone order as :class:`Armature` has
    it), ``location (T, 3)`` the first root bone's ``location``, and ``moving`` the bones
    that turn at all (the others keep what they have)."""

    rotations: np.ndarray
    location: np.ndarray
    moving: tuple[int, ...]


def lifted(motion: bvh.Motion, lift: float) -> bvh.Motion:
    """``motion`` with its first root ``lift`` higher (its ``Yposition``)."""
    if not lift:
        return motion
    col = motion.channel_slices[0].start + motion.channels[0].index("Yposition")
    values = np.array(motion.values)
    values[:, col] += lift
    return dataclasses.replace(motion, values=values)


def pose_keys(arm: Armature, motion: bvh.Motion) -> PoseKeys:
    """The dance ``motion`` on :func:`armature_rig`'s rig (its joints, names and order) in
    the pose bones' terms (see the module's notes)."""
    if tuple(motion.names) != arm.names:
        raise BlenderError(f"the dance's joints are not the armature {arm.name!r}'s bones")
    root, local = skeleton.motion_to_pose(motion)
    local = np.asarray(local, np.float64)
    m = _to_rig_space(arm)
    c = _matrix_to_quat(_rotation_part(m))
    k = _mul(c, arm.rests)  # (J, 4): bone frame -> rig world
    rotations = _mul(_mul(_conj(k)[None], local), k[None])  # (T, J, 4)
    rotations /= np.linalg.norm(rotations, axis=-1, keepdims=True)
    head_arm = np.linalg.solve(m, np.asarray(root, np.float64).T).T  # (T, 3), armature space
    rest0 = _quat_matrix(arm.rests[0])
    location = (head_arm - arm.heads[0]) @ rest0  # into the bone's rest frame: R^T (h - h0)
    turn = np.abs(rotations[..., 0]).min(axis=0)
    moving = tuple(int(j) for j in np.nonzero(turn < math.cos(math.radians(0.01) / 2))[0])
    return PoseKeys(rotations, location, moving)


def _quat_matrix(q: np.ndarray) -> np.ndarray:
    w, x, y, z = np.asarray(q, np.float64)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


# ----------------------------------------------------------------------------------------
# The commands


def _progress(fraction: float, text: str) -> None:
    """A progress line for the add-on (stdout, at once)."""
    print(f"{PROGRESS} {fraction:.2f} {text}", flush=True)


def dance(armature_path: str | os.PathLike, song: str | os.PathLike,
          out: str | os.PathLike, *, checkpoint_path: str | os.PathLike = DEFAULT_CHECKPOINT,
          genre: str | None = None, seed: int = 0, temperature: float = 1.0,
          in_place: bool = False, map_path: str | os.PathLike | None = None,
          bvh_path: str | os.PathLike | None = None, overwrite: bool = False,
          progress: Callable[[float, str], None] = _progress,
          log: Callable[[str], None] = print) -> Path:
    """Dance to ``song`` on the armature described at ``armature_path`` and write its keys
    to ``out`` (JSON, :data:`KEYS_FORMAT`: fps, frames, song, genre, seed, temperature, the
    floor lift, the log, per moving bone its rotations, the first root's location).
    ``bvh_path``: also keep the dance on the rig as BVH (what Blender shows, the lift
    included). Everything is checked before the model runs (the song opens, the rig has
    two legs and two arms, the outputs are not there) and nothing is written when anything
    fails; an error about the rig names the armature."""
    arm = read_armature(armature_path)
    rig = armature_rig(arm)
    try:
        lift = floor_lift(arm, rig)
    except body_parts.RetargetError:
        lift = 0.0  # a rig without limbs: sample() below says what is missing
    outs = [Path(out)] + ([Path(bvh_path)] if bvh_path is not None else [])
    for path in outs:
        if not overwrite and (path.exists() or path.is_symlink()):
            raise FileExistsError(17, "file exists; pass --overwrite to replace it", str(path))
    progress(0.1, "starting dancejax")
    from dancejax.dancing import sampling

    progress(0.25, f"dancing {genre} (the model runs)" if genre else "listening to the song")

    made: dict = {}
    lines: list[str] = []

    def note(line: str) -> None:
        lines.append(line)
        log(line)
        if line.startswith("heard:") or "cannot place its genre" in line:
            progress(0.5, "dancing " + line.split("dancing ", 1)[-1] + " (the model runs)")

    def done(path: Path, meta: dict) -> None:
        made.update(meta)
        progress(0.9, "keying")

    with tempfile.TemporaryDirectory(prefix="dancejax-rig-") as tmp:
        rig_path, dance_path = Path(tmp) / "rig.bvh", Path(tmp) / "dance.bvh"
        bvh.write(rig_motion(rig), rig_path)
        try:
            sampling.sample(checkpoint_path, [song], [dance_path], seed=seed,
                              temperature=temperature, genre=genre or None,
                              in_place=in_place, rig=rig_path, map_path=map_path, log=note,
                              on_dance=done)
        except DancejaxError as e:
            raise type(e)(str(e).replace(str(rig_path), rig.path)) from None
        motion = lifted(bvh.read(dance_path), lift)
    keys = pose_keys(arm, motion)
    payload = {
        "format": KEYS_FORMAT, "fps": round(motion.fps, 6), "frames": motion.num_frames,
        "song": made.get("song", Path(song).name), "genre": made.get("genre", genre or ""),
        "seed": seed, "temperature": made.get("temperature"), "lift": lift, "log": lines,
        "root": {"name": arm.names[0], "location": _rounded(keys.location)},
        "bones": [{"name": arm.names[j], "rotation": _rounded(keys.rotations[:, j])}
                  for j in keys.moving],
    }
    if bvh_path is not None:
        bvh.write(motion, bvh_path, overwrite=overwrite)
    io.write_text(out, json.dumps(payload, separators=(",", ":")), overwrite=overwrite)
    progress(1.0, "done")
    return Path(out)


def _rounded(a: np.ndarray) -> list[float]:
    """Flat, row by row, to 7 significant digits (float32's; the JSON stays small)."""
    return [float(f"{x:.7g}") for x in np.asarray(a, np.float64).ravel()]


def model_info(checkpoint_path: str | os.PathLike = DEFAULT_CHECKPOINT) -> dict:
    """What the add-on shows of this Python and its model: dancejax's version, the Python,
    the model's absolute path and genres (CheckpointError when it does not load)."""
    from dancejax.nn import checkpoint

    bundle = checkpoint.Bundle.load(checkpoint_path)
    return {"dancejax": dancejax.__version__, "python": sys.executable,
            "checkpoint": os.path.abspath(checkpoint_path), "genres": list(bundle.genres)}


def _pythonpath_for(python: str) -> str:
    """The folder to put on the child's PYTHONPATH so that ``python`` imports this
    dancejax: "" where it does already (an installed package), else this checkout's.
    BlenderError when ``python`` does not run."""
    mine = Path(dancejax.__file__).resolve()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    probe = "import dancejax; print(dancejax.__file__)"
    try:
        r = subprocess.run([python, "-c", probe], capture_output=True, text=True, env=env,
                           cwd=tempfile.gettempdir(), timeout=120)
    except (OSError, subprocess.TimeoutExpired) as e:
        raise BlenderError(f"{python}: cannot run it ({e})") from None
    found = r.stdout.strip().splitlines()[-1] if r.returncode == 0 and r.stdout.strip() else ""
    if found and Path(found).resolve() == mine:
        return ""
    return str(mine.parents[1])


def build(out: str | os.PathLike, *, python: str | None = None,
          checkpoint_path: str | os.PathLike = DEFAULT_CHECKPOINT,
          overwrite: bool = False) -> Path:
    """The add-on as a zip at ``out`` (``ADDON_MODULE/`` with the add-on's files and
    ``defaults.json``: its default preferences, the interpreter ``python`` (default: this
    one), the folder it needs on its path, the model and its genres). Written whole or not
    at all; an existing ``out`` only with ``overwrite``."""
    out = Path(out)
    if out.suffix.lower() != ".zip":
        raise BlenderError(f"{out}: the add-on is a .zip file")
    if not overwrite and (out.exists() or out.is_symlink()):
        raise FileExistsError(17, "file exists; pass --overwrite to replace it", str(out))
    python = os.path.abspath(python or sys.executable)
    info = model_info(checkpoint_path)
    defaults = {"python": python, "pythonpath": _pythonpath_for(python),
                "checkpoint": info["checkpoint"], "genres": info["genres"],
                "dancejax": dancejax.__version__}
    files = {name: (ADDON_SOURCE / name).read_bytes() for name in ADDON_FILES}
    files["defaults.json"] = (json.dumps(defaults, indent=1) + "\n").encode("utf-8")
    buf = _io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for name, data in files.items():  # fixed times: the same files make the same zip
            entry = zipfile.ZipInfo(f"{ADDON_MODULE}/{name}", date_time=(1980, 1, 1, 0, 0, 0))
            entry.compress_type = zipfile.ZIP_DEFLATED
            entry.external_attr = 0o644 << 16
            z.writestr(entry, data)
    out.parent.mkdir(parents=True, exist_ok=True)
    return io.write_bytes(out, buf.getvalue(), overwrite=overwrite)


# ----------------------------------------------------------------------------------------
# Command line


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``build``, ``info`` and ``dance`` subcommands, on ``parser`` (``python -m
    dancejax.apps.blender``'s, or a ``dancejax blender`` subparser); :func:`run` runs them."""
    sub = parser.add_subparsers(dest="blender_command", required=True, metavar="COMMAND")
    b = sub.add_parser("build", help="write the Blender add-on (a zip to install in Blender)")
    b.add_argument("out", metavar="OUT.zip", help="the add-on file to write")
    b.add_argument("--python", help="the interpreter the add-on runs dancejax with "
                                    "(default: this one)")
    b.add_argument("--checkpoint", default=str(DEFAULT_CHECKPOINT),
                   help="the model the add-on dances with (default: the bundled model)")
    b.add_argument("--overwrite", action="store_true", help="replace an existing OUT.zip")
    i = sub.add_parser("info", help="this dancejax, its Python and the model's genres (JSON)")
    i.add_argument("--checkpoint", default=str(DEFAULT_CHECKPOINT))
    d = sub.add_parser("dance", help="what the add-on runs: a dance on an armature, as keys")
    d.add_argument("--armature", required=True, metavar="ARM.json",
                   help="the armature at rest, as the add-on describes it")
    d.add_argument("--song", required=True, help="the song: wav, flac, ogg or mp3")
    d.add_argument("--out", required=True, metavar="KEYS.json", help="the keys to write")
    d.add_argument("--checkpoint", default=str(DEFAULT_CHECKPOINT))
    d.add_argument("--genre", default="", help="the genre to dance (default: the one heard)")
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--temperature", type=float, default=1.0)
    d.add_argument("--in-place", action="store_true", help="dance on the spot")
    d.add_argument("--map", metavar="FILE.json", help="bone map overrides")
    d.add_argument("--bvh", metavar="OUT.bvh", help="also keep the dance on the rig as BVH")
    d.add_argument("--overwrite", action="store_true")
    for p in (b, i, d):
        p.add_argument("--debug", action="store_true", help="show tracebacks")


def run(args: argparse.Namespace) -> int:
    """Run the subcommand :func:`add_arguments` parsed (errors: one line, exit 2, through
    :func:`dancejax.core.errors.run`)."""
    from dancejax.core import errors

    def command(a: argparse.Namespace) -> int:
        if a.blender_command == "build":
            path = build(a.out, python=a.python, checkpoint_path=a.checkpoint,
                         overwrite=a.overwrite)
            print(f"wrote {path} (Blender: Edit > Preferences > Add-ons > Install..., then "
                  f"enable 'dancejax: Dance')")
        elif a.blender_command == "info":
            print(json.dumps(model_info(a.checkpoint)))
        else:
            dance(a.armature, a.song, a.out, checkpoint_path=a.checkpoint, genre=a.genre,
                  seed=a.seed, temperature=a.temperature, in_place=a.in_place,
                  map_path=a.map, bvh_path=a.bvh, overwrite=a.overwrite)
        return 0

    return errors.run(command, args)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m dancejax blender",
                                description="The Blender add-on: build it; what it runs.")
    add_arguments(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    from dancejax.core import entry

    sys.exit(entry.program(main))
