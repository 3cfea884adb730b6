"""Run inside Blender with a window (under Xvfb) by tests/apps/test_blender_addon.py:
``blender --enable-event-simulate SCENE.blend --python THIS -- CONFIG``.

The add-on's operator as the panel's button starts it (``INVOKE_DEFAULT`` in the 3D view):
modal, its progress while the child works, the dance at the end, Ctrl-Z; then a second
dance cancelled with Esc (a simulated key press). One ``DANCEJAX {...}`` line per step.
"""

import json
import os
import sys
import time
import traceback

import bpy

CONFIG = json.loads(open(sys.argv[sys.argv.index("--") + 1]).read())
ADDON = "dancejax_blender"


def emit(case, **fields):
    print("DANCEJAX " + json.dumps({"case": case, **fields}), flush=True)


def state():
    scene = bpy.context.window_manager.windows[0].scene
    sed = scene.sequence_editor
    arm = bpy.data.objects.get(CONFIG["armature"])
    return {"actions": sorted(a.name for a in bpy.data.actions),
            "strips": 0 if sed is None else len([s for s in sed.sequences_all
                                                 if s.type == 'SOUND']),
            "range": [scene.frame_start, scene.frame_end],
            "action": (arm.animation_data.action.name
                       if arm.animation_data and arm.animation_data.action else None)}


def in_view3d():
    win = bpy.context.window_manager.windows[0]
    area = next(a for a in win.screen.areas if a.type == 'VIEW_3D')
    region = next(r for r in area.regions if r.type == 'WINDOW')
    return bpy.context.temp_override(window=win, screen=win.screen, area=area, region=region)


def select_armature():
    layer = bpy.context.window_manager.windows[0].view_layer
    for o in layer.objects:
        o.select_set(False)
    arm = bpy.data.objects[CONFIG["armature"]]
    layer.objects.active = arm
    arm.select_set(True)


def steps():
    yield 1.0
    bpy.ops.preferences.addon_install(filepath=CONFIG["zip"], overwrite=True)
    bpy.ops.preferences.addon_enable(module=ADDON)
    status = sys.modules[ADDON]._STATUS
    jobs = sys.modules[ADDON]._JOBS
    select_armature()
    before = state()
    with in_view3d():
        result = bpy.ops.dancejax.dance('INVOKE_DEFAULT', song=CONFIG["song"], genre="salsa",
                                        seed=2)
    emit("invoked", result=sorted(result), running=status["running"])
    seen, during, started = [], [], time.monotonic()
    while status["running"]:
        seen.append([round(time.monotonic() - started, 1), status["fraction"], status["text"]])
        during.append(state())
        if time.monotonic() - started > 600:
            raise RuntimeError("the modal dance did not finish in 600 s")
        yield 0.25
    after = state()
    emit("finished", progress=seen, before=before, during=during[-1] if during else None,
         after=after)
    with in_view3d():
        bpy.ops.ed.undo()
    yield 0.5
    emit("undone", state=state())

    select_armature()
    before = state()
    with in_view3d():
        result = bpy.ops.dancejax.dance('INVOKE_DEFAULT', song=CONFIG["song"], genre="salsa",
                                        seed=3)
    started = time.monotonic()
    while status["running"] and status["fraction"] < 0.1 and time.monotonic() - started < 300:
        yield 0.25  # until the child's Python has started dancejax
    (child,) = list(jobs)
    pid, folder = child.proc.pid, child.folder
    win = bpy.context.window_manager.windows[0]
    pressed = time.monotonic()
    win.event_simulate(type='ESC', value='PRESS')
    win.event_simulate(type='ESC', value='RELEASE')
    while status["running"] and time.monotonic() - pressed < 30:
        yield 0.1
    ended = time.monotonic() - pressed
    try:
        os.kill(pid, 0)
        alive = True
    except ProcessLookupError:
        alive = False
    emit("cancelled", result=sorted(result), fraction=status["fraction"],
         running=status["running"], seconds=round(ended, 2), child_alive=alive,
         stopped_in=None if child.stopped_in is None else round(child.stopped_in, 2),
         folder_left=os.path.exists(folder), before=before, after=state())
    bpy.ops.wm.quit_blender()


_steps = steps()


def tick():
    try:
        return next(_steps)
    except StopIteration:
        return None
    except Exception:
        traceback.print_exc()
        sys.stdout.flush()
        os._exit(1)


bpy.app.timers.register(tick, first_interval=1.0)
