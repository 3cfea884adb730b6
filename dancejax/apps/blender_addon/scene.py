"""The add-on's work in the scene: find the armature, describe it, key the dance it gets.

Part of the Blender add-on (see ``__init__.py``). Blender 3.4 is what it is tried on; the
few places where Blender 4.x changed the API are branched on ``bpy.app.version``: actions
with slots (4.4, where ``Action.fcurves`` went away in 5.0) and the sequencer's
``strips`` (4.4, ``sequences`` gone in 5.0).
"""

import bpy
import mathutils

ARMATURE_FORMAT = "dancejax-armature/1"
KEYS_FORMAT = "dancejax-keys/1"
_SLOTTED = bpy.app.version >= (4, 4, 0)


class ApplyError(Exception):
    """The dance could not be put in the scene: one line; the scene is as it was."""


# ----------------------------------------------------------------------------------------
# The armature


def _armature_of(obj):
    """The armature that deforms (or parents) a mesh object, else None."""
    if obj is None:
        return None
    if obj.type == 'ARMATURE':
        return obj
    if obj.type != 'MESH':
        return None
    if obj.parent is not None and obj.parent.type == 'ARMATURE':
        return obj.parent
    for mod in obj.modifiers:
        if mod.type == 'ARMATURE' and mod.object is not None:
            return mod.object
    return None


def find_armature(context):
    """The selected character's armature: the active object if it is a selected armature
    (or a selected mesh it deforms), else the one armature among the selected objects;
    None where there is none, or several."""
    active = context.active_object
    if active is not None and active.select_get():
        arm = _armature_of(active)
        if arm is not None:
            return arm
    found = {a.name: a for a in map(_armature_of, context.selected_objects) if a is not None}
    return next(iter(found.values())) if len(found) == 1 else None


def _floor(scene, arm):
    """The height (world Z, from the armature object's origin) of the lowest vertex of the
    meshes the armature deforms, at rest (their own vertices, not the posed ones); None
    without such a mesh."""
    lowest = None
    for obj in scene.objects:
        if obj.type != 'MESH' or obj is arm or _armature_of(obj) is not arm:
            continue
        verts = obj.data.vertices
        if not len(verts):
            continue
        co = [0.0] * (3 * len(verts))
        verts.foreach_get("co", co)
        r = obj.matrix_world.row[2]
        z = min(r[0] * co[i] + r[1] * co[i + 1] + r[2] * co[i + 2] for i in range(0, len(co), 3))
        z += r[3]
        lowest = z if lowest is None else min(lowest, z)
    return None if lowest is None else lowest - arm.matrix_world.translation.z


def describe(scene, arm):
    """The armature at rest, as ``dancejax.apps.blender.read_armature`` reads it: each bone's
    name, parent, head and rest rotation in armature space, the object's rotation and
    scale, the floor of its meshes."""
    bones = list(arm.data.bones)
    index = {b.name: i for i, b in enumerate(bones)}
    return {
        "format": ARMATURE_FORMAT, "name": arm.name,
        "matrix_world": [list(row) for row in arm.matrix_world.to_3x3()],
        "floor": _floor(scene, arm),
        "bones": [{"name": b.name, "parent": index[b.parent.name] if b.parent else -1,
                   "head": list(b.head_local),
                   "matrix": [list(row) for row in b.matrix_local.to_3x3()]}
                  for b in bones],
    }


# ----------------------------------------------------------------------------------------
# Keys


def _channels(action, arm):
    """``new(data_path, index, group) -> FCurve`` for ``action``, on the object's slot where
    actions have slots (Blender 4.4+); and the slot (None before 4.4)."""
    if not _SLOTTED:
        def new(path, index, group):
            return action.fcurves.new(path, index=index, action_group=group)
        return new, None
    slot = action.slots.new(id_type='OBJECT', name=arm.name)
    strip = action.layers.new("Layer").strips.new(type='KEYFRAME')
    bag = strip.channelbag(slot, ensure=True)
    groups = {}

    def new(path, index, group):
        fc = bag.fcurves.new(path, index=index)
        if group not in groups:
            groups[group] = bag.groups.new(group)
        fc.group = groups[group]
        return fc
    return new, slot


def _key(new, path, index, group, values):
    """One F-curve with a key per frame (frame 1, 2, ...) at ``values``."""
    fc = new(path, index, group)
    fc.keyframe_points.add(len(values))
    co = [0.0] * (2 * len(values))
    co[0::2] = [float(f) for f in range(1, len(values) + 1)]
    co[1::2] = values
    fc.keyframe_points.foreach_set("co", co)
    fc.update()


def _rotation_channels(pose_bone, quats):
    """The bone's rotation keys in its own rotation mode: ``(property, [values per
    component])`` from quaternions (wxyz, one per frame); Euler angles kept continuous."""
    mode = pose_bone.rotation_mode
    if mode == 'QUATERNION':
        return "rotation_quaternion", [[q[i] for q in quats] for i in range(4)]
    if mode == 'AXIS_ANGLE':
        rows = []
        for q in quats:
            axis, angle = mathutils.Quaternion(q).to_axis_angle()
            rows.append((angle, axis[0], axis[1], axis[2]))
        return "rotation_axis_angle", [list(c) for c in zip(*rows)]
    rows, prev = [], None
    for q in quats:
        e = mathutils.Quaternion(q).to_euler(mode) if prev is None else \
            mathutils.Quaternion(q).to_euler(mode, prev)
        rows.append(tuple(e))
        prev = e
    return "rotation_euler", [list(c) for c in zip(*rows)]


def _frames_of(entry, frames, size, what="rotation"):
    """``entry[what]``, a flat list, as ``frames`` rows of ``size``."""
    values = entry.get(what)
    if not isinstance(values, list) or len(values) != frames * size:
        raise ApplyError(f"the dance's {what} of {entry.get('name')!r} has the wrong length")
    return [values[i:i + size] for i in range(0, len(values), size)]


def _strips(sed):
    return sed.strips if hasattr(sed, "strips") else sed.sequences


def _sound_strip(scene, song, frames):
    """The song as a sound strip at frame 1: an existing strip of that file at frame 1 is
    used again, else one is added on a free channel. Returns ``(strip, added)``."""
    sed = scene.sequence_editor
    if sed is not None:
        everything = sed.strips_all if hasattr(sed, "strips_all") else sed.sequences_all
        for s in everything:
            if (s.type == 'SOUND' and s.sound is not None and int(s.frame_start) == 1
                    and bpy.path.abspath(s.sound.filepath) == song):
                return s, False
    if sed is None:
        sed = scene.sequence_editor_create()
    taken = {s.channel for s in _strips(sed)
             if s.frame_final_start <= frames and s.frame_final_end > 1}
    channel = next(c for c in range(1, 129) if c not in taken)
    name = bpy.path.basename(song)
    try:
        return _strips(sed).new_sound(name, song, channel, 1), True
    except RuntimeError as e:
        raise ApplyError(f"{song}: Blender cannot open the song "
                         f"({str(e).strip().splitlines()[-1]})") from None


def apply_dance(scene, arm, keys, song, name):
    """Put the dance ``keys`` (``dancejax.apps.blender``'s JSON) on the armature object ``arm``:
    a new action ``name`` (Blender adds ``.001`` where the name is taken; never an existing
    action), kept with a fake user so that later dances do not lose it; the song ``song``
    as a sound strip at frame 1; the scene's fps and frame range the dance's. Returns the
    action. ApplyError leaves the scene as it was."""
    if not isinstance(keys, dict) or keys.get("format") != KEYS_FORMAT:
        raise ApplyError("the dancejax Python sent something that is not a dance (another "
                         "dancejax version?)")
    frames = keys.get("frames")
    if not isinstance(frames, int) or frames < 1:
        raise ApplyError("the dance has no frames")
    missing = [b["name"] for b in keys["bones"] if b["name"] not in arm.pose.bones]
    root = keys["root"]["name"]
    if missing or root not in arm.pose.bones:
        raise ApplyError(f"the armature {arm.name!r} changed while it danced (no bone "
                         f"{(missing or [root])[0]!r})")
    anim_before = arm.animation_data.action if arm.animation_data else None
    render = scene.render
    settings = (render.fps, render.fps_base, scene.frame_start, scene.frame_end,
                scene.frame_current)
    had_editor = scene.sequence_editor is not None
    action, strip, added = None, None, False
    try:
        action = bpy.data.actions.new(name)
        action.use_fake_user = True
        if not _SLOTTED:
            action.id_root = 'OBJECT'
        new, slot = _channels(action, arm)
        for bone in keys["bones"]:
            pb = arm.pose.bones[bone["name"]]
            prop, columns = _rotation_channels(pb, _frames_of(bone, frames, 4))
            path = f'pose.bones["{bpy.utils.escape_identifier(pb.name)}"].{prop}'
            for i, column in enumerate(columns):
                _key(new, path, i, pb.name, column)
        location = _frames_of(keys["root"], frames, 3, "location")
        path = f'pose.bones["{bpy.utils.escape_identifier(root)}"].location'
        for i in range(3):
            _key(new, path, i, root, [v[i] for v in location])
        strip, added = _sound_strip(scene, song, frames)
        anim = arm.animation_data or arm.animation_data_create()
        anim.action = action
        if slot is not None:
            anim.action_slot = slot
        render.fps, render.fps_base = int(round(keys.get("fps", 30))), 1.0
        scene.frame_start, scene.frame_end = 1, frames
        scene.frame_set(1)
        return action
    except Exception:
        if added and strip is not None:
            _strips(scene.sequence_editor).remove(strip)
        if not had_editor and scene.sequence_editor is not None:
            scene.sequence_editor_clear()
        if arm.animation_data is not None:
            arm.animation_data.action = anim_before
        render.fps, render.fps_base, scene.frame_start, scene.frame_end = settings[:4]
        scene.frame_current = settings[4]
        if action is not None:
            bpy.data.actions.remove(action)
        raise
