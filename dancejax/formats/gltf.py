"""Binary glTF 2.0 (``.glb``) of a dance: a skinned figure that any glTF viewer plays.

:func:`write_glb` writes, with `pygltflib <https://pypi.org/project/pygltflib/>`_:

* one node per joint, named as the joint, its rest translation the joint's OFFSET and its
  rest rotation the identity (the BVH rest pose), children in file order;
* above the joints one top node (named after the file) with the uniform scale
  ``unit_scale`` (default :data:`UNIT_SCALE` = 0.01: BVH's centimetre-like units become
  glTF's metres, so a 170-unit figure is 1.7 m tall in Blender, which imports glTF in
  metres). BVH and glTF are both +Y up and right-handed: no axis change;
* one animation, LINEAR, keys at ``frame / fps``: every joint's rotation (glTF order
  ``xyzw``; dancejax's quaternions are ``wxyz``) and the first root's translation
  (OFFSET + root position, as a BVH root's position channels add to its OFFSET);
* a skin (joints = the joint nodes, inverse bind matrices of the rest pose) and a body
  mesh, one primitive per side (left, right, centre; :mod:`dancejax.formats.figure`) each with its
  material: a tapered box per bone, rigidly skinned to the joint that carries it
  (``JOINTS_0``/``WEIGHTS_0`` = (owner, 1.0)), and a small box at a joint with no bone.
  The mesh node is a root of the scene without a transform, as the glTF spec asks of
  skinned meshes; its vertices are in file units, like the joints' inverse bind
  matrices, so that skinning scales them with the top node (and Blender imports them
  at the right size).
* in ``extras``, what BVH has and glTF does not: each joint's channel names
  (``bvh_channels``), its End Sites (``bvh_end_sites``) and the frame time
  (``bvh_frame_time`` on the animation), so that :func:`read_motion` gives the BVH back.

:func:`read_positions` reads a ``.glb`` back and computes the world position of every
skin joint at every key time from the nodes' TRS and the animation's samplers (NumPy,
independent of :mod:`dancejax.motion.skeleton`'s forward kinematics: the tests compare the two).
:func:`read_motion` turns a ``.glb`` (ours; others with one skin, TRS joint nodes and
rotation keys) back into a :class:`dancejax.motion.bvh.Motion`, the same pose to float32
precision (Euler angles are recomputed, so the numbers need not be the file's).

Every problem with a file raises :class:`GltfError`, one line naming the file.

A dance file is read or written by its name (``.bvh``, ``.bvh.gz`` or ``.glb``) in
:mod:`dancejax.formats.files`.

One concept, the glTF 2.0 format in and out (the body, nodes, skin, animation and binary
chunk written; the same read back), so one module despite its length.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from dancejax.core import io, paths
from dancejax.core.errors import DancejaxError
from dancejax.motion import bvh, npquat, skeleton
from dancejax.formats import figure

__all__ = ["UNIT_SCALE", "GltfError", "read_motion", "read_positions", "read_rig", "write_glb",
           "write_onto"]

UNIT_SCALE = 0.01  # the top node's scale: file units (cm) -> glTF metres

_FLOAT, _UBYTE, _USHORT, _UINT = 5126, 5121, 5123, 5125
_COMPONENTS = {np.dtype(np.float32): _FLOAT, np.dtype(np.uint8): _UBYTE,
               np.dtype(np.uint16): _USHORT, np.dtype(np.uint32): _UINT}
_DTYPES = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32,
           5126: np.float32}
_TYPES = {1: "SCALAR", 2: "VEC2", 3: "VEC3", 4: "VEC4", 16: "MAT4"}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963
_DEFAULT_CHANNELS = (("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation",
                      "Yrotation"), ("Zrotation", "Xrotation", "Yrotation"))


class GltfError(DancejaxError, ValueError):
    """A glTF file that cannot be written or read. The message is ``source: cause``."""

    def __init__(self, source, cause: str):
        self.source = os.fspath(source)
        self.cause = cause
        super().__init__(f"{self.source}: {cause}")


# ------------------------------------------------------------------------------ writing


class _Packer:
    """The binary chunk: arrays appended at 4-byte boundaries, one buffer view and one
    accessor each."""

    def __init__(self, gltf_module, blob: bytes = b"", views=(), accessors=()):
        """Empty, or continuing a file's own ``blob`` and its ``views`` and ``accessors``."""
        self.g = gltf_module
        blob = blob + b"\0" * (-len(blob) % 4)
        self.chunks: list[bytes] = [blob] if blob else []
        self.size = len(blob)
        self.views: list = list(views)
        self.accessors: list = list(accessors)

    def add(self, array: np.ndarray, *, target: int | None = None,
            bounds: bool = False) -> int:
        """Accessor index of ``array (count,)`` or ``(count, n)`` (n in 2, 3, 4, 16)."""
        a = np.ascontiguousarray(array)
        width = 1 if a.ndim == 1 else a.shape[1]
        data = a.tobytes()
        self.views.append(self.g.BufferView(buffer=0, byteOffset=self.size,
                                            byteLength=len(data), target=target))
        pad = -len(data) % 4
        self.chunks.append(data + b"\0" * pad)
        self.size += len(data) + pad
        flat = a.reshape(len(a), width)
        kw = {}
        if bounds:  # required on POSITION and on animation inputs
            kw = {"min": [float(x) for x in flat.min(0)], "max": [float(x) for x in flat.max(0)]}
        self.accessors.append(self.g.Accessor(
            bufferView=len(self.views) - 1, componentType=_COMPONENTS[a.dtype],
            count=len(a), type=_TYPES[width], **kw))
        return len(self.accessors) - 1

    def blob(self) -> bytes:
        return b"".join(self.chunks)


def _srgb_to_linear(rgb) -> list[float]:
    c = np.asarray(rgb, np.float64) / 255.0
    lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    return [float(x) for x in lin] + [1.0]


def _box(a, b, r0: float, r1: float):
    """A closed frustum from ``a (3,)`` (half-width ``r0``) to ``b (3,)`` (``r1``):
    ``(positions (24, 3), normals (24, 3), triangles (12, 3))``, faces flat, wound
    counter-clockwise seen from outside. ``a == b`` gives an axis-aligned cube."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    d = b - a
    n = float(np.linalg.norm(d))
    if n > 0:
        axis = d / n
    else:  # a marker: a cube of side 2 * r0 around a
        axis, r1 = np.array([0.0, 1.0, 0.0]), r0
        a, b = a - axis * r0, a + axis * r0
    helper = np.eye(3)[int(np.argmin(np.abs(axis)))]  # the axis least along the bone
    u = np.cross(axis, helper)
    u /= np.linalg.norm(u)  # nonzero: helper is never parallel to axis
    v = np.cross(axis, u)
    signs = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], np.float64)
    ring0 = a + r0 * (signs[:, :1] * u + signs[:, 1:] * v)
    ring1 = b + r1 * (signs[:, :1] * u + signs[:, 1:] * v)
    corners = np.concatenate([ring0, ring1])  # 0-3 at a, 4-7 at b
    faces = [(0, 3, 2, 1), (4, 5, 6, 7)] + [(i, (i + 1) % 4, 4 + (i + 1) % 4, 4 + i)
                                             for i in range(4)]
    centre = corners.mean(0)
    pos, nor, tri = [], [], []
    for f in faces:
        q = corners[list(f)]
        normal = np.cross(q[2] - q[0], q[3] - q[1])
        if np.dot(normal, q.mean(0) - centre) < 0:  # make it face outwards
            q, normal = q[::-1], -normal
        normal /= max(float(np.linalg.norm(normal)), 1e-30)  # a degenerate face: any unit-ish
        k = len(pos) * 4
        pos.append(q), nor.append(np.repeat(normal[None], 4, 0))
        tri += [(k, k + 1, k + 2), (k, k + 2, k + 3)]
    return np.concatenate(pos), np.concatenate(nor), np.asarray(tri)


def _body(skel: skeleton.Skeleton):
    """Per side: ``(positions (V, 3), normals (V, 3), owners (V,), triangles (T, 3))`` of
    the body in the rest pose, in file units (:func:`write_glb`'s mesh)."""
    fig = figure.make(skel)
    rest = figure.rest_points(skel)
    parts: dict[str, list] = {}
    for b in range(len(fig.start)):
        r = float(fig.radius[b])
        part = _box(rest[fig.start[b]], rest[fig.end[b]], r, 0.7 * r)
        parts.setdefault(fig.sides[b], []).append((part, int(fig.owner[b])))
    boned = set(fig.start.tolist()) | set(fig.end.tolist())
    for j in range(skel.num_joints):
        if j not in boned:
            r = float(fig.joint_radius[j])
            parts.setdefault(fig.joint_sides[j], []).append((_box(rest[j], rest[j], r, r), j))
    out = {}
    for side in ("left", "right", "centre"):
        if side not in parts:
            continue
        pos, nor, own, tri, base = [], [], [], [], 0
        for (p, n, t), owner in parts[side]:
            pos.append(p), nor.append(n), own.append(np.full(len(p), owner)), tri.append(t + base)
            base += len(p)
        out[side] = (np.concatenate(pos), np.concatenate(nor), np.concatenate(own),
                     np.concatenate(tri))
    return out


def _check_scale(unit_scale) -> float:
    if not (isinstance(unit_scale, (int, float, np.number)) and math.isfinite(unit_scale)
            and unit_scale > 0):
        raise ValueError(f"unit_scale must be a positive number, got {unit_scale!r}")
    return float(unit_scale)


def _glb_bytes(motion: bvh.Motion, name: str, unit_scale: float,
               meta: dict | None = None) -> bytes:
    import pygltflib as g

    skel = skeleton.Skeleton.from_motion(motion)
    packer = _Packer(g)
    nodes = _nodes(g, skel, name, unit_scale)
    top, body = skel.num_joints, skel.num_joints + 1
    skin = _skin(g, packer, skel, name, top)
    materials, primitives = _body_primitives(g, packer, skel)
    nodes.append(g.Node(name=f"{name}_body", mesh=0, skin=0))
    samplers, channels = _animation(g, packer, motion, skel)
    blob = packer.blob()
    doc = g.GLTF2(
        asset=(g.Asset(generator="dancejax", version="2.0", extras={"dancejax": meta})
               if meta else g.Asset(generator="dancejax", version="2.0")),
        scene=0, scenes=[g.Scene(name=name, nodes=[top, body])], nodes=nodes,
        meshes=[g.Mesh(name=f"{name}_body", primitives=primitives)], materials=materials,
        skins=[skin],
        animations=[g.Animation(name=name, samplers=samplers, channels=channels,
                                extras={"bvh_frame_time": float(motion.frame_time)})],
        accessors=packer.accessors, bufferViews=packer.views,
        buffers=[g.Buffer(byteLength=len(blob))])
    doc.set_binary_blob(blob)
    return b"".join(doc.save_to_bytes())


def _nodes(g, skel: skeleton.Skeleton, name: str, unit_scale: float) -> list:
    """Joints 0..J-1 (their rest translations, children, BVH channels and End Sites in
    ``extras``), then the scaled top node above the roots."""
    num = skel.num_joints
    offsets = np.asarray(skel.offsets, np.float64).reshape(-1, 3)
    sites: dict[int, list] = {}
    for j, off in skel.end_sites:
        sites.setdefault(j, []).append([float(x) for x in off])
    nodes = []
    for j in range(num):
        extras = {"bvh_channels": list(skel.channels[j])}
        if j in sites:
            extras["bvh_end_sites"] = sites[j]
        nodes.append(g.Node(name=skel.names[j], translation=[float(x) for x in offsets[j]],
                            children=[c for c, p in enumerate(skel.parents) if p == j],
                            extras=extras))
    nodes.append(g.Node(name=name, scale=[unit_scale] * 3,
                        children=[j for j, p in enumerate(skel.parents) if p < 0]))
    return nodes


def _skin(g, packer, skel: skeleton.Skeleton, name: str, top: int):
    """Inverse bind matrices from the top node's space (file units) to each joint's rest
    frame, translate(-rest position). The mesh's vertices are in that space too; skinning
    (joint world matrix @ inverse bind matrix) then applies the top node's scale to them.
    (Inverse bind matrices that undo the scale too, with vertices in metres, are also valid
    glTF, but Blender 3.4 imports that body 100 times too big.)"""
    num = skel.num_joints
    rest = figure.rest_points(skel)[:num]
    inverse_bind = np.tile(np.eye(4), (num, 1, 1))
    inverse_bind[:, :3, 3] = -rest
    ibm = packer.add(inverse_bind.transpose(0, 2, 1).reshape(num, 16).astype(np.float32))
    return g.Skin(name=name, inverseBindMatrices=ibm, joints=list(range(num)), skeleton=top)


def _body_primitives(g, packer, skel: skeleton.Skeleton) -> tuple[list, list]:
    """The body mesh: one primitive and material per side, rigidly skinned."""
    materials, primitives = [], []
    joint_type = np.uint8 if skel.num_joints <= 256 else np.uint16
    for side, (pos, nor, owners, tri) in _body(skel).items():
        joints4 = np.zeros((len(pos), 4), joint_type)
        joints4[:, 0] = owners
        weights4 = np.zeros((len(pos), 4), np.float32)
        weights4[:, 0] = 1.0
        attributes = g.Attributes(
            POSITION=packer.add(pos.astype(np.float32), target=_ARRAY_BUFFER, bounds=True),
            NORMAL=packer.add(nor.astype(np.float32), target=_ARRAY_BUFFER),
            JOINTS_0=packer.add(joints4, target=_ARRAY_BUFFER),
            WEIGHTS_0=packer.add(weights4, target=_ARRAY_BUFFER))
        index_type = np.uint16 if len(pos) < 65536 else np.uint32
        indices = packer.add(tri.reshape(-1).astype(index_type), target=_ELEMENT_ARRAY_BUFFER)
        materials.append(g.Material(name=side, pbrMetallicRoughness=g.PbrMetallicRoughness(
            baseColorFactor=_srgb_to_linear(figure.COLOURS[side]), metallicFactor=0.0,
            roughnessFactor=0.7)))
        primitives.append(g.Primitive(attributes=attributes, indices=indices,
                                      material=len(materials) - 1))
    return materials, primitives


def _animation(g, packer, motion: bvh.Motion, skel: skeleton.Skeleton,
               nodes: Sequence[int] | None = None) -> tuple[list, list]:
    """Every joint's rotation (xyzw) and the first root's translation, LINEAR, keyed at
    ``frame * frame_time``; joint ``j`` is node ``nodes[j]`` (default ``j``)."""
    nodes = list(range(skel.num_joints)) if nodes is None else list(nodes)
    root_pos, quats = skeleton.motion_to_pose(motion)
    offsets = np.asarray(skel.offsets, np.float64).reshape(-1, 3)
    times = packer.add((np.arange(motion.num_frames) * motion.frame_time).astype(np.float32),
                       bounds=True)
    q = np.asarray(quats, np.float64)
    q /= np.linalg.norm(q, axis=-1, keepdims=True)  # unit to float32 precision; never 0
    xyzw = q[..., [1, 2, 3, 0]].astype(np.float32)
    samplers, channels = [], []
    for j in range(skel.num_joints):
        samplers.append(g.AnimationSampler(input=times, output=packer.add(xyzw[:, j]),
                                           interpolation="LINEAR"))
        channels.append(g.AnimationChannel(
            sampler=len(samplers) - 1,
            target=g.AnimationChannelTarget(node=nodes[j], path="rotation")))
    translation = (offsets[0] + np.asarray(root_pos, np.float64)).astype(np.float32)
    samplers.append(g.AnimationSampler(input=times, output=packer.add(translation),
                                       interpolation="LINEAR"))
    channels.append(g.AnimationChannel(
        sampler=len(samplers) - 1,
        target=g.AnimationChannelTarget(node=nodes[0], path="translation")))
    return samplers, channels


def _stem(path: Path) -> str:
    """The name the glb gives its scene and animation: the file's, without ``.glb``."""
    return paths.stem(path, (".glb",)) or "dance"


def write_glb(motion: bvh.Motion, path: str | os.PathLike, *, overwrite: bool = False,
              unit_scale: float = UNIT_SCALE, meta: dict | None = None) -> Path:
    """Write ``motion`` (F frames, J joints) as binary glTF to ``path``; returns the path.

    See the module docstring for what is in the file. ``unit_scale``: the top node's
    scale (0.01 for centimetre BVH, 1.0 for a file in metres). Whole or not at all
    (:func:`dancejax.core.io.write_bytes`); FileExistsError if ``path`` exists and
    ``overwrite`` is False. ``path`` must end in ``.glb`` (GltfError otherwise).
    ``meta``: JSON values kept as ``asset.extras["dancejax"]`` (how the dance was made).
    """
    path = Path(os.fspath(path))
    if not isinstance(motion, bvh.Motion):
        raise TypeError(f"expected a bvh.Motion, got {type(motion).__name__}")
    if path.suffix.lower() != ".glb":
        raise GltfError(path, "a binary glTF file must end in .glb")
    data = _glb_bytes(motion, _stem(path), _check_scale(unit_scale), meta)
    return io.write_bytes(path, data, overwrite=overwrite)


def write_onto(rig: str | os.PathLike, motion: bvh.Motion, path: str | os.PathLike, *,
               overwrite: bool = False, meta: dict | None = None) -> Path:
    """``motion`` as the animation of the character ``rig`` (a skinned ``.glb``): the
    rig's nodes, meshes, skins, materials and images kept, its animations replaced by
    this one. ``motion``'s joints are the rig's skin joints by name (as :func:`read_rig`
    gives them). Whole or not at all, like :func:`write_glb`."""
    import pygltflib as g

    path = Path(os.fspath(path))
    if path.suffix.lower() != ".glb":
        raise GltfError(path, "a binary glTF file must end in .glb")
    doc = _Doc(rig)
    d = doc.doc
    if len(d.buffers or []) != 1 or d.buffers[0].uri:
        raise doc.error("expected one buffer, the binary chunk (a .glb that packs its data)")
    by_name = {d.nodes[n].name: n for n in _skin_joints(doc)}
    try:
        nodes = [by_name[name] for name in motion.names]
    except KeyError as e:
        raise doc.error(f"the dance has a joint {e.args[0]!r} the rig's skin has not") from None
    packer = _Packer(g, doc.blob, d.bufferViews or [], d.accessors or [])
    samplers, channels = _animation(g, packer, motion, skeleton.Skeleton.from_motion(motion),
                                    nodes)
    d.bufferViews, d.accessors = packer.views, packer.accessors
    d.animations = [g.Animation(name=_stem(path), samplers=samplers, channels=channels,
                                extras={"bvh_frame_time": float(motion.frame_time)})]
    if meta:
        d.asset.extras = {**(d.asset.extras or {}), "dancejax": meta}
    out = packer.blob()
    d.buffers[0].byteLength = len(out)
    d.set_binary_blob(out)
    return io.write_bytes(path, b"".join(d.save_to_bytes()), overwrite=overwrite)


# ------------------------------------------------------------------------------ reading


class _Doc:
    """A loaded ``.glb``: the pygltflib document, its binary chunk, and accessors as
    NumPy arrays (float64, normalised integers scaled to [-1, 1] / [0, 1])."""

    def __init__(self, path: str | os.PathLike):
        import pygltflib as g

        self.source = os.fspath(path)
        try:
            data = Path(self.source).read_bytes()
        except OSError as e:
            raise GltfError(self.source, f"cannot read: {e.strerror or e}") from None
        if data[:4] != b"glTF":
            raise GltfError(self.source, "not a binary glTF file (no 'glTF' magic at the start)")
        try:
            self.doc = g.GLTF2.load_from_bytes(data)
        except Exception as e:  # noqa: BLE001 - pygltflib raises many kinds on a broken file
            raise GltfError(self.source, f"cannot parse ({type(e).__name__}: {e})") from None
        if self.doc is None:
            raise GltfError(self.source, "no JSON chunk")
        self.blob = self.doc.binary_blob() or b""

    def error(self, cause: str) -> GltfError:
        return GltfError(self.source, cause)

    def accessor(self, index: int) -> np.ndarray:
        """``(count, n)`` float64 (``(count,)`` for SCALAR)."""
        try:
            acc = self.doc.accessors[index]
        except (IndexError, TypeError):
            raise self.error(f"no accessor {index}") from None
        if acc.sparse is not None:
            raise self.error(f"accessor {index} is sparse (not supported)")
        if acc.bufferView is None or acc.componentType not in _DTYPES or acc.type not in _WIDTH:
            raise self.error(f"accessor {index}: unsupported layout")
        view = self.doc.bufferViews[acc.bufferView]
        if self.doc.buffers[view.buffer].uri is not None:
            raise self.error("external buffers are not supported (only .glb's own chunk)")
        dtype = np.dtype(_DTYPES[acc.componentType]).newbyteorder("<")
        width = _WIDTH[acc.type]
        item = dtype.itemsize * width
        stride = view.byteStride or item
        start = (view.byteOffset or 0) + (acc.byteOffset or 0)
        need = start + stride * (acc.count - 1) + item if acc.count else start
        if need > len(self.blob) or need > (view.byteOffset or 0) + view.byteLength:
            raise self.error(f"accessor {index} runs past the end of its data")
        raw = np.frombuffer(self.blob, np.uint8, count=stride * max(acc.count - 1, 0) + item,
                            offset=start) if acc.count else np.zeros(0, np.uint8)
        rows = np.lib.stride_tricks.as_strided(raw, (acc.count, item), (stride, 1))
        values = np.ascontiguousarray(rows).view(dtype).reshape(acc.count, width)
        out = values.astype(np.float64)
        if acc.normalized and dtype.kind in "iu":
            top = float(np.iinfo(dtype).max)
            out = np.maximum(out / top, -1.0)
        return out[:, 0] if width == 1 else out

    # -------------------------------------------------------------------- hierarchy

    def parents(self) -> np.ndarray:
        """``(N,)`` each node's parent, -1 for none; raises on a node with two parents."""
        num = len(self.doc.nodes)
        parent = np.full(num, -1, np.int64)
        for i, node in enumerate(self.doc.nodes):
            for c in node.children or []:
                if not 0 <= c < num or parent[c] >= 0 or c == i:
                    raise self.error(f"node {i} has a bad child {c}")
                parent[c] = i
        return parent

    def order(self, parent: np.ndarray) -> list[int]:
        """Every node, parents before children (raises on a cycle)."""
        children: dict[int, list[int]] = {}
        for i, p in enumerate(parent):
            children.setdefault(int(p), []).append(i)
        out, stack = [], list(reversed(children.get(-1, [])))
        while stack:
            n = stack.pop()
            out.append(n)
            stack += reversed(children.get(n, []))
        if len(out) != len(parent):
            raise self.error("the node hierarchy has a cycle")
        return out

    # -------------------------------------------------------------------- animation

    def sampled(self, times: np.ndarray | None = None):
        """``(times (T,), trs)``: per node and path (``translation``, ``rotation`` xyzw,
        ``scale``) its animated values ``(T, n)`` at ``times`` (default: every key time of
        the first animation; one time 0 without one)."""
        anims = self.doc.animations or []
        channels = []
        if anims:
            anim = anims[0]
            for ch in anim.channels:
                if ch.target is None or ch.target.node is None:
                    continue
                if ch.target.path not in ("translation", "rotation", "scale"):
                    continue  # morph weights: not a pose
                try:
                    s = anim.samplers[ch.sampler]
                except (IndexError, TypeError):
                    raise self.error(f"animation channel names no sampler {ch.sampler}") from None
                key_t, values = self.accessor(s.input), self.accessor(s.output)
                channels.append((ch.target.node, ch.target.path, s.interpolation or "LINEAR",
                                 key_t, values))
        if times is None:
            keys = [c[3] for c in channels]
            times = np.unique(np.concatenate(keys)) if keys else np.zeros(1)
        times = np.asarray(times, np.float64)
        trs = {}
        for node, path, interp, key_t, values in channels:
            trs[(node, path)] = self._sample(key_t, values, interp, path, times)
        return times, trs

    def _sample(self, key_t, values, interp, path, times):
        if interp == "CUBICSPLINE":  # (in-tangent, value, out-tangent) per key
            values = values.reshape(len(key_t), 3, -1)[:, 1]  # tangents ignored
        if len(values) != len(key_t) or not len(key_t):
            raise self.error(f"a {path} sampler has {len(key_t)} times and {len(values)} values")
        if np.any(np.diff(key_t) <= 0):
            raise self.error(f"a {path} sampler's times do not increase")
        i1 = np.clip(np.searchsorted(key_t, times, side="right"), 1, max(len(key_t) - 1, 1))
        i0 = i1 - 1
        if len(key_t) == 1:
            return np.repeat(values[:1], len(times), 0)
        span = key_t[i1] - key_t[i0]  # > 0: times increase strictly
        u = np.clip((times - key_t[i0]) / span, 0.0, 1.0)[:, None]
        if interp == "STEP":
            u = (u >= 1.0).astype(np.float64)
        a, b = values[i0], values[i1]
        if path != "rotation":
            return a + u * (b - a)
        return npquat.slerp(a, b, u[:, 0])


def _matrices(t, r, s) -> np.ndarray:
    """``(T, 4, 4)`` from translation ``(T, 3)``, rotation xyzw ``(T, 4)``, scale ``(T, 3)``."""
    r = r / np.maximum(np.linalg.norm(r, axis=-1, keepdims=True), 1e-30)
    x, y, z, w = np.moveaxis(r, -1, 0)
    rot = np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], -2)
    m = np.zeros((len(t), 4, 4))
    m[:, :3, :3] = rot * s[:, None, :]
    m[:, :3, 3] = t
    m[:, 3, 3] = 1.0
    return m


def _node_trs(doc: _Doc, i: int, times: np.ndarray, trs: dict):
    """A node's ``(T, 3)``, ``(T, 4)``, ``(T, 3)`` translation, rotation, scale (its
    animation where it has one, else its constant TRS)."""
    node = doc.doc.nodes[i]
    n = len(times)
    rest = {"translation": node.translation or [0.0, 0.0, 0.0],
            "rotation": node.rotation or [0.0, 0.0, 0.0, 1.0],
            "scale": node.scale or [1.0, 1.0, 1.0]}
    out = []
    for path in ("translation", "rotation", "scale"):
        v = trs.get((i, path))
        if v is None:
            v = np.tile(np.asarray(rest[path], np.float64), (n, 1))
        out.append(v)
    return out


def _world(doc: _Doc, times: np.ndarray, trs: dict) -> np.ndarray:
    """``(T, N, 4, 4)`` world matrix of every node at ``times``."""
    parent = doc.parents()
    n = len(times)
    world = np.zeros((n, len(parent), 4, 4))
    for i in doc.order(parent):
        node = doc.doc.nodes[i]
        if node.matrix:
            if any((i, p) in trs for p in ("translation", "rotation", "scale")):
                raise doc.error(f"node {i} has a matrix and is animated (glTF forbids it)")
            local = np.broadcast_to(np.asarray(node.matrix, np.float64).reshape(4, 4).T,
                                    (n, 4, 4))
        else:
            local = _matrices(*_node_trs(doc, i, times, trs))
        world[:, i] = local if parent[i] < 0 else world[:, parent[i]] @ local
    return world


def _skin_joints(doc: _Doc) -> list[int]:
    if not doc.doc.skins:
        raise doc.error("no skin: cannot tell the skeleton's joints")
    joints = list(doc.doc.skins[0].joints or [])
    if not joints or any(not 0 <= j < len(doc.doc.nodes) for j in joints):
        raise doc.error("the skin has no joints or names a node that is not there")
    return joints


def read_positions(path: str | os.PathLike) -> np.ndarray:
    """World position of every joint of the first skin at every key time of the first
    animation: ``(T, J, 3)`` float64, in the scene's units (metres for
    :func:`write_glb`'s files: the top node's scale applies), joints in skin order (for
    our files the BVH's joint order). Raises :class:`GltfError`."""
    doc = _Doc(path)
    joints = _skin_joints(doc)
    times, trs = doc.sampled()
    world = _world(doc, times, trs)
    pos = world[:, joints][..., :3, 3]
    if not np.isfinite(pos).all():
        raise doc.error("joint positions are not finite")
    return pos


def read_rig(path: str | os.PathLike) -> tuple[bvh.Motion, np.ndarray]:
    """A character's skeleton at rest: its skin joints as a one-frame
    :class:`dancejax.motion.bvh.Motion` of the nodes' own TRS (animations ignored), and the
    world's up ``(3,)`` in the joints' space (+Y turned back by the nodes above the root
    joint, such as an armature that turns Z-up into Y-up)."""
    motion = read_motion(path, animated=False)
    doc = _Doc(path)
    parent = doc.parents()
    joints = set(_skin_joints(doc))
    top = next(i for i in doc.order(parent) if i in joints)
    up = np.array([0.0, 1.0, 0.0])
    if parent[top] >= 0:
        m = _world(doc, np.zeros(1), {})[0, parent[top], :3, :3]
        up = np.linalg.solve(m, up)
        up /= np.linalg.norm(up)
    return motion, up


def read_motion(path: str | os.PathLike, *, animated: bool = True) -> bvh.Motion:
    """A ``.glb`` as a BVH :class:`dancejax.motion.bvh.Motion` (the inverse of :func:`write_glb`,
    to float32 precision; offsets in the joints' own units, without the top node's scale).

    Joints: the first skin's, in depth-first order; a joint's OFFSET is its node's
    translation, its rotation per frame the animated (or constant) node rotation; the
    first root's position is its animated translation minus its OFFSET. Frames: uniform,
    at the ``bvh_frame_time`` we store, else the keys' median spacing. Channels and End
    Sites come from ``extras`` where :func:`write_glb` put them, else a CMU-like layout
    (root ``Xposition Yposition Zposition Zrotation Xrotation Yrotation``, others ZXY).
    Raises :class:`GltfError` for what BVH cannot hold (scaled joints, a non-root joint
    that moves, names that repeat).
    """
    doc = _Doc(path)
    nodes = doc.doc.nodes
    joint_set = set(_skin_joints(doc))
    parent = doc.parents()
    order = [i for i in doc.order(parent) if i in joint_set]  # depth-first, parents first
    index = {n: k for k, n in enumerate(order)}

    def joint_parent(n: int) -> int:
        p = int(parent[n])
        while p >= 0 and p not in index:
            p = int(parent[p])
        return index.get(p, -1)

    names = tuple((nodes[n].name or f"joint{k}") for k, n in enumerate(order))
    if len(set(names)) != len(names):
        raise doc.error("joint names repeat; BVH needs unique names")
    parents = [joint_parent(n) for n in order]
    if any(nodes[n].matrix for n in order):
        raise doc.error("a joint node has a matrix, not TRS (not supported)")

    times, trs = doc.sampled() if animated else (np.zeros(1), {})
    anim = (doc.doc.animations or [None])[0] if animated else None
    extras = (anim.extras or {}) if anim is not None else {}
    frame_time = extras.get("bvh_frame_time")
    if not (isinstance(frame_time, (int, float)) and math.isfinite(frame_time)
            and frame_time > 0):
        steps = np.diff(times)
        frame_time = float(np.median(steps)) if len(steps) else 1 / 30
    count = round((times[-1] - times[0]) / frame_time) + 1 if len(times) > 1 else 1
    if animated:
        times, trs = doc.sampled(times[0] + np.arange(count) * frame_time)

    num = len(order)
    offsets = np.zeros((num, 3))
    quats = np.zeros((count, num, 4))
    root_pos = np.zeros((count, 3))
    for k, n in enumerate(order):
        t, r, s = _node_trs(doc, n, times, trs)
        if not np.allclose(s, 1.0, atol=1e-6):
            raise doc.error(f"joint {names[k]!r} is scaled; BVH has no scale")
        offsets[k] = nodes[n].translation or [0.0, 0.0, 0.0]
        if k == 0:
            root_pos = t - offsets[0]
        elif np.ptp(t, axis=0).max() > 1e-6 * max(1.0, float(np.abs(offsets).max())):
            raise doc.error(f"joint {names[k]!r} moves (translation keys); only the first "
                            "root may move in BVH")
        r = r / np.maximum(np.linalg.norm(r, axis=-1, keepdims=True), 1e-30)
        quats[:, k] = r[:, [3, 0, 1, 2]]  # xyzw -> wxyz

    channels, end_sites = _bvh_channels(nodes, order, root_pos)
    try:
        skel = skeleton.Skeleton(names=names, parents=tuple(parents),
                                 offsets=tuple(tuple(float(x) for x in o) for o in offsets),
                                 channels=tuple(channels), end_sites=tuple(end_sites))
        quats = skeleton.make_continuous(quats.astype(np.float32))
        return skeleton.pose_to_motion(skel, root_pos, quats, frame_time)
    except ValueError as e:
        raise doc.error(f"not a BVH skeleton: {e}") from None


def _bvh_channels(nodes, order: list[int], root_pos: np.ndarray) -> tuple[list, list]:
    """Per joint its BVH channels and End Sites: from ``extras`` where :func:`write_glb`
    put them, else a CMU-like layout (a moving root gets position channels)."""
    channels, end_sites = [], []
    for k, n in enumerate(order):
        ex = nodes[n].extras or {}
        chans = ex.get("bvh_channels")
        if not (isinstance(chans, list) and all(c in bvh.CHANNEL_NAMES for c in chans)):
            chans = _DEFAULT_CHANNELS[0 if k == 0 else 1]
        if k == 0 and not any(c.endswith("position") for c in chans) and np.abs(root_pos).max() > 0:
            chans = list(_DEFAULT_CHANNELS[0])  # the root moves: it needs position channels
        channels.append(tuple(chans))
        for off in ex.get("bvh_end_sites") or []:
            end_sites.append((k, tuple(float(x) for x in off)))
    return channels, end_sites


# ----------------------------------------------------------------------------- by name


