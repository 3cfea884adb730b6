"""Run inside Blender by tests/apps/test_blender_addon.py: ``blender -b --python THIS -- CONFIG``.

Installs the built add-on, then tries it as a user would and prints what it finds, one
``DANCEJAX {"case": ..., ...}`` line per case (the test asserts on them). CONFIG (JSON):
zip, song, bad_song, broken_python, glb, rig_bvh, legless_bvh, out (a folder).
"""

import builtins
import json
import os
import py_compile
import sys
import zipfile

_open = builtins.open


def _open_without_U(file, mode="r", *args, **kwargs):
    # Blender 3.4's import_bvh opens files with mode "rU", removed in Python 3.11.
    if isinstance(mode, str):
        mode = mode.replace("U", "")
    return _open(file, mode, *args, **kwargs)


builtins.open = _open_without_U

import numpy  # noqa: E402

if "bool" not in vars(numpy):  # Blender 3.4's glTF importer uses it (gone in NumPy 1.24)
    numpy.bool = bool

import bpy  # noqa: E402

CONFIG = json.loads(_open(sys.argv[sys.argv.index("--") + 1]).read())
ADDON = "dancejax_blender"
# Limbs by part, per rig: the test names them, the check is the same.
LIMBS = ("hips", "thigh.l", "thigh.r", "shin.l", "shin.r", "upper_arm.l", "upper_arm.r",
         "forearm.l", "forearm.r")


def emit(case, **fields):
    print("DANCEJAX " + json.dumps({"case": case, **fields}), flush=True)


def state(arm_name=None):
    """What a dance changes: the actions, the sound strips, fps, range, the armature's action."""
    scene = bpy.context.scene
    sed = scene.sequence_editor
    strips = [] if sed is None else [s for s in sed.sequences_all if s.type == 'SOUND']
    arm = bpy.data.objects.get(arm_name) if arm_name else None
    return {"actions": sorted(a.name for a in bpy.data.actions),
            "strips": [[s.name, bpy.path.abspath(s.sound.filepath), int(s.frame_start),
                        int(s.frame_final_duration)] for s in strips],
            "fps": scene.render.fps / scene.render.fps_base,
            "range": [scene.frame_start, scene.frame_end],
            "action": (arm.animation_data.action.name
                       if arm is not None and arm.animation_data and arm.animation_data.action
                       else None)}


def select_only(obj):
    for o in bpy.context.view_layer.objects:
        o.select_set(False)
    bpy.context.view_layer.objects.active = obj
    if obj is not None:
        obj.select_set(True)


def dance(undo=False, **kwargs):
    """bpy.ops.dancejax.dance(...): ``(result, error line or None)``; ``undo``: push an undo
    step after it, as a click in a window does (a script's bpy.ops call does not)."""
    try:
        return sorted(bpy.ops.dancejax.dance('EXEC_DEFAULT', undo, **kwargs)), None
    except RuntimeError as e:  # an operator's ERROR report, raised by bpy.ops
        return ["CANCELLED"], str(e)


def _turn(pb):
    """The bone's turn from its rest (radians): relative to its parent's pose (the parent's
    turn taken out), or, for a root, in the armature."""
    rest, pose = pb.bone.matrix_local.to_quaternion(), pb.matrix.to_quaternion()
    if pb.parent is not None:
        rest = pb.parent.bone.matrix_local.to_quaternion().inverted() @ rest
        pose = pb.parent.matrix.to_quaternion().inverted() @ pose
    return rest.rotation_difference(pose).angle


def measure(arm, bones):
    """Per frame of the scene: each named bone's angle (degrees) from its rest, against its
    parent (``local_deg``) and in the armature (``world_deg``, the whole body's turn
    included); and every bone's head in the world at a few frames."""
    scene = bpy.context.scene
    local = {b: [] for b in bones}
    world = {b: [] for b in bones}
    heads = {}
    probe = sorted({scene.frame_start, (scene.frame_start + scene.frame_end) // 2,
                    scene.frame_end})
    for f in range(scene.frame_start, scene.frame_end + 1):
        scene.frame_set(f)
        for b in bones:
            pb = arm.pose.bones[b]
            local[b].append(_turn(pb))
            world[b].append(pb.bone.matrix_local.to_quaternion().rotation_difference(
                pb.matrix.to_quaternion()).angle)
        if f in probe:
            heads[f] = {pb.name: list(arm.matrix_world @ pb.head) for pb in arm.pose.bones}
    action = arm.animation_data.action
    keys = sorted({len(fc.keyframe_points) for fc in action.fcurves})
    ranges = sorted({tuple(fc.range()) for fc in action.fcurves})

    def mean_deg(d):
        return {b: sum(v) / len(v) * 57.29577951308232 for b, v in d.items()}

    return {"local_deg": mean_deg(local), "world_deg": mean_deg(world), "heads": heads,
            "keys_per_curve": keys, "curve_ranges": [list(r) for r in ranges],
            "curves": len(action.fcurves), "fake_user": action.use_fake_user,
            "matrix_world": [list(r) for r in arm.matrix_world]}


def main():
    out = CONFIG["out"]
    # The add-on's own Python, compiled by Blender's.
    with zipfile.ZipFile(CONFIG["zip"]) as z:
        sources = [n for n in z.namelist() if n.endswith(".py")]
        z.extractall(os.path.join(out, "unzipped"))
    for n in sources:
        py_compile.compile(os.path.join(out, "unzipped", n), doraise=True,
                           cfile=os.path.join(out, "pyc", n + "c"))
    emit("compiled", files=sources, python=sys.version.split()[0],
         blender=bpy.app.version_string)

    bpy.ops.preferences.addon_install(filepath=CONFIG["zip"], overwrite=True)
    bpy.ops.preferences.addon_enable(module=ADDON)
    prefs = bpy.context.preferences.addons[ADDON].preferences
    emit("installed", python=prefs.python, genres=prefs.genres,
         panel=hasattr(bpy.types, "VIEW3D_PT_dancejax"))

    for obj in list(bpy.data.objects):  # the factory scene's cube, camera and light
        bpy.data.objects.remove(obj)
    bpy.ops.import_scene.gltf(filepath=CONFIG["glb"])
    glb = next(o for o in bpy.context.scene.objects if o.type == 'ARMATURE')
    blend = os.path.join(out, "character.blend")  # for the modal run in a window
    bpy.ops.wm.save_as_mainfile(filepath=blend, copy=True)
    emit("saved", blend=blend, armature=glb.name)
    with _open(os.path.join(out, "glb_armature.json"), "w") as f:  # what the add-on sends
        json.dump(sys.modules[ADDON].scene.describe(bpy.context.scene, glb), f)
    bpy.ops.import_anim.bvh(filepath=CONFIG["legless_bvh"])
    legless = bpy.context.active_object
    bpy.ops.mesh.primitive_cube_add()
    cube = bpy.context.active_object
    song = CONFIG["song"]

    # Errors: one line each, and nothing changes.
    cases = [("no_selection", None, {}), ("cube_selected", cube, {}),
             ("missing_python", glb, {"python": "/nonexistent/bin/python3"}),
             ("broken_python", glb, {"python": CONFIG["broken_python"]}),
             ("bad_song", glb, {"song": CONFIG["bad_song"]}),
             ("legless", legless, {})]
    for case, selected, change in cases:
        select_only(selected)
        python = prefs.python
        prefs.python = change.get("python", python)
        before = state(glb.name)
        result, error = dance(song=change.get("song", song), genre="salsa", seed=0)
        prefs.python = python
        emit(case, result=result, error=error, unchanged=state(glb.name) == before,
             state=state(glb.name))

    # The glb character: a dance, undone and redone, then another seed beside it.
    select_only(glb)
    glb_name = glb.name
    before = state(glb_name)
    bpy.ops.ed.undo_push(message="before the dance")
    result, error = dance(undo=True, song=song, genre="salsa", seed=0,
                          bvh=os.path.join(out, "glb_seed0.bvh"))
    after = state(glb_name)
    emit("glb_seed0", result=result, error=error, before=before, after=after,
         **measure(bpy.data.objects[glb_name], [CONFIG["glb_bones"][p] for p in LIMBS]))
    bpy.ops.ed.undo()  # Python's references to the scene's data are stale after it
    undone = state(glb_name)
    bpy.ops.ed.redo()
    redone = state(glb_name)
    emit("undo", undone=undone, redone=redone)

    select_only(bpy.data.objects[glb_name])
    result, error = dance(song=song, genre="salsa", seed=1)
    emit("glb_seed1", result=result, error=error, after=state(glb_name))

    # A second rig, other bone names: a BVH rig through Blender's own BVH importer.
    bpy.ops.import_anim.bvh(filepath=CONFIG["rig_bvh"])
    rig_name = bpy.context.active_object.name
    select_only(bpy.data.objects[rig_name])
    result, error = dance(song=song, genre="salsa", seed=0,
                          bvh=os.path.join(out, "rig_seed0.bvh"))
    emit("rig_seed0", result=result, error=error, after=state(rig_name),
         **measure(bpy.data.objects[rig_name], [CONFIG["rig_bones"][p] for p in LIMBS]))


main()
