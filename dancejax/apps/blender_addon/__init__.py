"""dancejax: Dance, a Blender add-on that makes the selected character dance to a song.

Built by ``python -m dancejax blender build OUT.zip`` (this folder, zipped as the add-on
``dancejax_blender`` with a ``defaults.json`` of its preferences); dancejax itself never
imports it. dancejax runs outside Blender's Python: the add-on describes the armature at
rest, runs ``PYTHON -m dancejax.apps.blender dance`` as a child process (``job.py``) and keys
the dance it returns (``scene.py``).

* The panel: 3D Viewport > Sidebar (N) > Dance.
* From a script, also in ``blender -b``: ``bpy.ops.dancejax.dance(song=PATH, genre="salsa",
  seed=0, temperature=1.0, in_place=False, bone_map="")`` dances the selected armature and
  returns ``{'FINISHED'}`` (``genre=""``: the genre heard in the song). Run from a script
  it waits for the dance; from the panel it runs in the background with its progress in
  the status bar, and Esc cancels it (the child is ended, nothing is changed).
* Errors are one line in Blender's report area, and the scene is left as it was.
* Undo removes the action and the sound strip together (one step).
"""

import atexit
import json
import os
import shutil
import tempfile

import bpy
from bpy.props import (BoolProperty, EnumProperty, FloatProperty, IntProperty,
                       PointerProperty, StringProperty)

from . import job as job_lib
from . import scene as scene_lib

bl_info = {
    "name": "dancejax: Dance",
    "author": "dancejax",
    "version": (0, 1, 0),
    "blender": (3, 4, 0),
    "location": "3D Viewport > Sidebar (N) > Dance",
    "description": "Make the selected character dance to a song (dancejax, run outside "
                   "Blender's Python)",
    "category": "Animation",
}


def _read_defaults():
    path = os.path.join(os.path.dirname(os.path.abspath(__file__)), "defaults.json")
    try:
        with open(path, encoding="utf-8") as f:
            found = json.load(f)
    except (OSError, ValueError):
        return {}
    return found if isinstance(found, dict) else {}


DEFAULTS = _read_defaults()
_STATUS = {"running": False, "fraction": 0.0, "text": ""}  # the dance being made, if any
_JOBS = set()  # running children, ended when Blender exits


def _prefs(context):
    return context.preferences.addons[__package__].preferences


# ----------------------------------------------------------------------------------------
# Preferences and settings


class DANCEJAX_OT_check(bpy.types.Operator):
    """Run the dancejax Python once: its version, its model and the model's genres"""

    bl_idname = "dancejax.check"
    bl_label = "Check dancejax"

    def execute(self, context):
        prefs = _prefs(context)
        folder = tempfile.mkdtemp(prefix="dancejax-blender-")
        args = ["info"] + (["--checkpoint", prefs.checkpoint] if prefs.checkpoint else [])
        try:
            child = job_lib.start(prefs.python, args, folder, prefs.pythonpath)
            _JOBS.add(child)
            child.wait()
            _JOBS.discard(child)
            failure = child.failure()
            if failure:
                self.report({'ERROR'}, failure)
                return {'CANCELLED'}
            info = json.loads(child.log()[-1])
        except job_lib.JobError as e:
            self.report({'ERROR'}, str(e))
            return {'CANCELLED'}
        except (ValueError, IndexError):
            self.report({'ERROR'}, f"the dancejax Python {prefs.python} gave no answer")
            return {'CANCELLED'}
        finally:
            shutil.rmtree(folder, ignore_errors=True)
        prefs.genres = ",".join(info.get("genres", []))
        self.report({'INFO'}, f"dancejax {info.get('dancejax')}: model {info.get('checkpoint')}"
                              f" (genres {', '.join(info.get('genres', []))})")
        return {'FINISHED'}


class DancejaxPreferences(bpy.types.AddonPreferences):
    bl_idname = __package__

    python: StringProperty(
        name="dancejax Python", subtype='FILE_PATH', default=DEFAULTS.get("python", ""),
        description="The Python interpreter that has dancejax (filled in by "
                    "'python -m dancejax blender build' with the one that built the add-on)")
    pythonpath: StringProperty(
        name="dancejax folder", subtype='DIR_PATH', default=DEFAULTS.get("pythonpath", ""),
        description="Put first on that Python's PYTHONPATH (a dancejax checkout that is not "
                    "installed); empty where dancejax is installed")
    checkpoint: StringProperty(
        name="Model", subtype='DIR_PATH', default=DEFAULTS.get("checkpoint", ""),
        description="The trained model (empty: dancejax's bundled model)")
    genres: StringProperty(
        name="Genres", default=",".join(DEFAULTS.get("genres", [])),
        description="The model's genres, comma-separated (Check fills them in)")

    def draw(self, context):
        layout = self.layout
        layout.prop(self, "python")
        layout.prop(self, "pythonpath")
        layout.prop(self, "checkpoint")
        row = layout.row()
        row.prop(self, "genres")
        row.operator("dancejax.check", icon='FILE_REFRESH')


_GENRE_ITEMS = []  # Blender needs the strings of dynamic enum items kept alive


def _genre_items(self, context):
    genres = [g.strip() for g in _prefs(context).genres.split(",") if g.strip()]
    _GENRE_ITEMS[:] = [("HEARD", "Heard in the song", "The genre the model hears in the song")]
    _GENRE_ITEMS.extend((g, g.title(), f"Dance {g}") for g in genres)
    return _GENRE_ITEMS


class DanceSettings(bpy.types.PropertyGroup):
    """What the panel dances with (kept in the scene)."""

    song: StringProperty(name="Song", subtype='FILE_PATH',
                         description="The song: wav, flac, ogg or mp3")
    genre: EnumProperty(name="Genre", items=_genre_items,
                        description="The genre to dance, or the one heard in the song")
    seed: IntProperty(name="Seed", default=0, min=0,
                      description="Another dance for each seed; the same for the same seed")
    temperature: FloatProperty(name="Temperature", default=1.0, min=0.0, soft_max=2.0,
                               description="The model's noise: 1 as trained, 0 its most "
                                           "likely dance, between: calmer")
    travel: EnumProperty(name="Travel", default='TRAVEL',
                         items=[('TRAVEL', "Travelling", "The dancer moves across the floor"),
                                ('IN_PLACE', "In place", "The dancer stays on the spot")])
    bone_map: StringProperty(name="Bone map", subtype='FILE_PATH',
                             description='Optional: bone map overrides, a JSON file of '
                                         '{"bone": "dance joint" or null}')


# ----------------------------------------------------------------------------------------
# The operator


def _bar(fraction, width=20):
    n = int(round(fraction * width))
    return "[" + "#" * n + "-" * (width - n) + f"] {int(round(fraction * 100))}%"


def _redraw(context):
    for window in context.window_manager.windows:
        for area in window.screen.areas:
            if area.type == 'VIEW_3D':
                area.tag_redraw()


class DANCEJAX_OT_dance(bpy.types.Operator):
    """Make the selected character dance to the song: a new action, the song in the sequencer"""

    bl_idname = "dancejax.dance"
    bl_label = "Dance"
    bl_options = {'REGISTER', 'UNDO'}

    song: StringProperty(name="Song", subtype='FILE_PATH', options={'SKIP_SAVE'})
    genre: StringProperty(name="Genre", default="", options={'SKIP_SAVE'},
                          description='One of the model\'s genres; "": the one heard')
    seed: IntProperty(name="Seed", default=0, min=0, options={'SKIP_SAVE'})
    temperature: FloatProperty(name="Temperature", default=1.0, min=0.0,
                               options={'SKIP_SAVE'})
    in_place: BoolProperty(name="In place", default=False, options={'SKIP_SAVE'})
    bone_map: StringProperty(name="Bone map", subtype='FILE_PATH', default="",
                             options={'SKIP_SAVE'})
    bvh: StringProperty(name="Also as BVH", subtype='FILE_PATH', default="",
                        options={'SKIP_SAVE'},
                        description="Also keep the dance on the rig as a BVH file here")

    # -- the steps

    def _start(self, context):
        """Check the request and start the child; returns an error line, or None."""
        prefs = _prefs(context)
        arm = scene_lib.find_armature(context)
        if arm is None:
            return "select the character's armature (or its mesh) first"
        if arm.mode == 'EDIT':
            return f"armature {arm.name!r} is in Edit Mode; leave it first"
        if not self.song:
            return "choose a song"
        song = os.path.abspath(bpy.path.abspath(self.song))
        if not os.path.isfile(song):
            return f"{song}: the song does not exist"
        bone_map = os.path.abspath(bpy.path.abspath(self.bone_map)) if self.bone_map else ""
        if bone_map and not os.path.isfile(bone_map):
            return f"{bone_map}: the bone map does not exist"
        folder = tempfile.mkdtemp(prefix="dancejax-blender-")
        armature = os.path.join(folder, "armature.json")
        with open(armature, "w", encoding="utf-8") as f:
            json.dump(scene_lib.describe(context.scene, arm), f)
        args = ["dance", "--armature", armature, "--song", song,
                "--out", os.path.join(folder, "keys.json"), "--seed", str(self.seed),
                "--temperature", repr(float(self.temperature))]
        if prefs.checkpoint:
            args += ["--checkpoint", bpy.path.abspath(prefs.checkpoint)]
        if self.genre:
            args += ["--genre", self.genre]
        if self.in_place:
            args.append("--in-place")
        if bone_map:
            args += ["--map", bone_map]
        if self.bvh:
            args += ["--bvh", os.path.abspath(bpy.path.abspath(self.bvh))]
        try:
            self._job = job_lib.start(prefs.python, args, folder, prefs.pythonpath)
        except job_lib.JobError as e:
            shutil.rmtree(folder, ignore_errors=True)
            return str(e)
        _JOBS.add(self._job)
        self._armature, self._song = arm.name, song
        return None

    def _finish(self, context):
        """The child is done: key its dance, or say why not."""
        child, self._job = self._job, None
        _JOBS.discard(child)
        try:
            failure = child.failure()
            if failure:
                self.report({'ERROR'}, failure)
                return {'CANCELLED'}
            try:
                with open(os.path.join(child.folder, "keys.json"), encoding="utf-8") as f:
                    keys = json.load(f)
            except (OSError, ValueError):
                self.report({'ERROR'}, f"the dancejax Python {child.python} gave no dance")
                return {'CANCELLED'}
            arm = context.scene.objects.get(self._armature)
            if arm is None or arm.type != 'ARMATURE':
                self.report({'ERROR'}, f"the armature {self._armature!r} is gone")
                return {'CANCELLED'}
            stem = os.path.splitext(os.path.basename(self._song))[0]
            name = f"{stem} {keys.get('genre') or 'dance'} seed{keys.get('seed', self.seed)}"
            try:
                action = scene_lib.apply_dance(context.scene, arm, keys, self._song, name)
            except scene_lib.ApplyError as e:
                self.report({'ERROR'}, str(e))
                return {'CANCELLED'}
            heard = [line for line in keys.get("log", []) if line.startswith("heard:")]
            self.report({'INFO'}, f"{arm.name} dances {action.name!r}: {keys['frames']} "
                                  f"frames at {keys.get('fps', 30):g} fps"
                                  + (f" ({heard[0]})" if heard else ""))
            return {'FINISHED'}
        finally:
            shutil.rmtree(child.folder, ignore_errors=True)

    # -- Blender's entry points

    def execute(self, context):
        error = self._start(context)
        if error:
            self.report({'ERROR'}, error)
            return {'CANCELLED'}
        self._job.wait()
        return self._finish(context)

    def invoke(self, context, event):
        if bpy.app.background or context.window is None:
            return self.execute(context)
        if _STATUS["running"]:
            self.report({'ERROR'}, "a dance is being made already (Esc cancels it)")
            return {'CANCELLED'}
        error = self._start(context)
        if error:
            self.report({'ERROR'}, error)
            return {'CANCELLED'}
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.25, window=context.window)
        wm.modal_handler_add(self)
        wm.progress_begin(0, 100)
        _STATUS.update(running=True, fraction=0.0, text="starting dancejax")
        self._show(context)
        return {'RUNNING_MODAL'}

    def modal(self, context, event):
        if event.type == 'ESC' and event.value == 'PRESS':
            self._stop(context)
            self.report({'INFO'}, "Dance cancelled: nothing was changed")
            return {'CANCELLED'}
        if event.type != 'TIMER':
            return {'PASS_THROUGH'}
        if self._job.poll() is None:
            _STATUS["fraction"], _STATUS["text"] = self._job.progress()
            self._show(context)
            return {'PASS_THROUGH'}
        self._end(context)
        return self._finish(context)

    def cancel(self, context):  # Blender ends the modal operator (a file loads, it quits)
        self._stop(context)

    # -- the modal run's helpers

    def _show(self, context):
        fraction = _STATUS["fraction"]
        context.window_manager.progress_update(int(fraction * 100))
        context.workspace.status_text_set(
            f"Dancing: {_STATUS['text']}  {_bar(fraction)}    Esc: cancel")
        _redraw(context)

    def _end(self, context):
        wm = context.window_manager
        if getattr(self, "_timer", None) is not None:
            wm.event_timer_remove(self._timer)
            self._timer = None
        wm.progress_end()
        context.workspace.status_text_set(None)
        _STATUS.update(running=False, fraction=0.0, text="")
        _redraw(context)

    def _stop(self, context):
        self._end(context)
        child, self._job = getattr(self, "_job", None), None
        if child is not None:
            child.stop()
            _JOBS.discard(child)
            shutil.rmtree(child.folder, ignore_errors=True)


# ----------------------------------------------------------------------------------------
# The panel


class VIEW3D_PT_dancejax(bpy.types.Panel):
    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = "Dance"
    bl_label = "Dance"

    def draw(self, context):
        layout = self.layout
        settings = context.scene.dancejax
        arm = scene_lib.find_armature(context)
        if arm is not None:
            layout.label(text=arm.name, icon='ARMATURE_DATA')
        else:
            layout.label(text="Select a character (its armature)", icon='ERROR')
        col = layout.column()
        col.enabled = not _STATUS["running"]
        col.prop(settings, "song")
        col.prop(settings, "genre")
        row = col.row(align=True)
        row.prop(settings, "seed")
        row.prop(settings, "temperature")
        col.row().prop(settings, "travel", expand=True)
        col.prop(settings, "bone_map")
        if _STATUS["running"]:
            fraction, text = _STATUS["fraction"], _STATUS["text"]
            if hasattr(layout, "progress"):  # Blender 4.0+
                layout.progress(factor=fraction, type='BAR', text=text)
            else:
                layout.label(text=f"{text}  {_bar(fraction, 10)}", icon='TIME')
            layout.label(text="Esc cancels")
            return
        op = layout.operator(DANCEJAX_OT_dance.bl_idname, icon='PLAY')
        op.song = settings.song
        op.genre = "" if settings.genre == "HEARD" else settings.genre
        op.seed = settings.seed
        op.temperature = settings.temperature
        op.in_place = settings.travel == 'IN_PLACE'
        op.bone_map = settings.bone_map


# ----------------------------------------------------------------------------------------
# Registration

_CLASSES = (DANCEJAX_OT_check, DancejaxPreferences, DanceSettings, DANCEJAX_OT_dance,
            VIEW3D_PT_dancejax)


def _stop_all():
    for child in list(_JOBS):
        child.stop(grace=1.0)


def register():
    for cls in _CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.Scene.dancejax = PointerProperty(type=DanceSettings)
    atexit.unregister(_stop_all)
    atexit.register(_stop_all)


def unregister():
    _stop_all()
    del bpy.types.Scene.dancejax
    for cls in reversed(_CLASSES):
        bpy.utils.unregister_class(cls)
