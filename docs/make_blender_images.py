"""Make the README's Blender pictures: docs/blender_panel.png (Blender's window, the Dance
panel open, the character dancing) and docs/blender_dance.png (a Workbench render of it).

    python docs/make_blender_images.py     # blender and xvfb-run: apt-get install blender xvfb

Builds the add-on, opens Blender 3.4 in a virtual X display (Xvfb), dances
examples/character.glb to examples/samba_isobel_30s.ogg from the panel's settings with the
add-on's own operator, takes a screenshot of the window and renders one frame.
"""

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from dancejax.apps import blender  # noqa: E402

BLENDER_SCRIPT = r'''
import json, sys
import numpy
if "bool" not in vars(numpy):
    numpy.bool = bool  # Blender 3.4's glTF importer
import bpy

cfg = json.loads(open(sys.argv[sys.argv.index("--") + 1]).read())


def view3d():
    win = bpy.context.window_manager.windows[0]
    area = next(a for a in win.screen.areas if a.type == 'VIEW_3D')
    return win, area, next(r for r in area.regions if r.type == 'WINDOW'), \
        next(r for r in area.regions if r.type == 'UI')


def steps():
    yield 1.0
    win = bpy.context.window_manager.windows[0]
    win.event_simulate(type='ESC', value='PRESS')  # the splash screen
    win.event_simulate(type='ESC', value='RELEASE')
    yield 0.5
    bpy.ops.preferences.addon_install(filepath=cfg["zip"], overwrite=True)
    bpy.ops.preferences.addon_enable(module="dancejax_blender")
    for o in list(bpy.data.objects):
        bpy.data.objects.remove(o)
    bpy.ops.import_scene.gltf(filepath=cfg["glb"])
    arm = next(o for o in bpy.data.objects if o.type == 'ARMATURE')
    for o in bpy.context.view_layer.objects:
        o.select_set(False)
    bpy.context.view_layer.objects.active = arm
    arm.select_set(True)
    s = bpy.context.scene.dancejax
    s.song, s.genre, s.seed = cfg["song"], "salsa", 0
    win, area, region, ui = view3d()
    area.spaces[0].show_region_ui = True
    yield 0.5
    win, area, region, ui = view3d()
    # A click on the sidebar's "Dance" tab (Item, Tool, View, Dance, from the top at the
    # region's right edge; Blender 3.4 has no Python for the active tab). Where it is in
    # a 1280 x 800 window, as Blender 3.4 draws it at scale 1.
    x, y = ui.x + ui.width - 10, ui.y + ui.height - 160
    win.event_simulate(type='MOUSEMOVE', value='NOTHING', x=x, y=y)
    win.event_simulate(type='LEFTMOUSE', value='PRESS', x=x, y=y)
    win.event_simulate(type='LEFTMOUSE', value='RELEASE', x=x, y=y)
    win.event_simulate(type='MOUSEMOVE', value='NOTHING', x=region.x + 50, y=region.y + 50)
    yield 0.5
    with bpy.context.temp_override(window=win, area=area, region=region):
        bpy.ops.dancejax.dance(song=cfg["song"], genre="salsa", seed=0)
    # The frame where the arms and legs are furthest from their rest.
    limbs = [b for b in arm.pose.bones if any(k in b.name for k in ("Arm", "Leg"))]
    scene = bpy.context.scene
    best, best_frame = -1.0, scene.frame_start
    for f in range(scene.frame_start, scene.frame_end + 1, 2):
        scene.frame_set(f)
        turn = sum(b.bone.matrix_local.to_quaternion().rotation_difference(
            b.matrix.to_quaternion()).angle for b in limbs)
        if turn > best:
            best, best_frame = turn, f
    scene.frame_set(best_frame)
    print("frame", best_frame)
    import mathutils
    # Seen from the front, a little from the side and above: the front from the shoulders.
    at = arm.matrix_world

    def head(name):
        return at @ next(b for b in arm.pose.bones if b.name.endswith(name)).head

    left = head("LeftArm") - head("RightArm")
    left.z = 0
    forward = left.normalized().cross(mathutils.Vector((0, 0, 1)))
    side = left.normalized()
    hips = at @ arm.pose.bones[0].head
    eye = hips + forward * 3.2 - side * 1.0 + mathutils.Vector((0, 0, 0.5))
    look = (hips - eye).to_track_quat('-Z', 'Y')
    r3d = area.spaces[0].region_3d
    r3d.view_perspective = 'PERSP'
    r3d.view_rotation = look
    r3d.view_location = hips
    r3d.view_distance = (hips - eye).length
    shading = area.spaces[0].shading
    shading.type = 'SOLID'
    shading.color_type = 'OBJECT'
    area.spaces[0].overlay.show_bones = True
    yield 1.0
    with bpy.context.temp_override(window=win):
        bpy.ops.screen.screenshot(filepath=cfg["panel"])
    # A render of the same frame: Workbench, a floor, a camera in front.
    scene = bpy.context.scene
    body = next(o for o in bpy.data.objects if o.type == 'MESH')
    floor = min((body.matrix_world @ v.co).z for v in body.data.vertices)
    bpy.ops.mesh.primitive_plane_add(size=8, location=(0, 0, floor))
    cam = bpy.data.objects.new("camera", bpy.data.cameras.new("camera"))
    scene.collection.objects.link(cam)
    scene.camera = cam
    cam.location = hips + forward * 3.4 - side * 0.9 + mathutils.Vector((0, 0, 0.45))
    cam.rotation_euler = (hips + mathutils.Vector((0, 0, 0.05)) -
                          cam.location).to_track_quat('-Z', 'Y').to_euler()
    cam.data.lens = 50
    scene.render.engine = 'BLENDER_WORKBENCH'
    scene.display.shading.light = 'STUDIO'
    scene.display.shading.show_shadows = True
    scene.display.shading.show_cavity = True
    scene.render.resolution_x, scene.render.resolution_y = 720, 720
    scene.render.filepath = cfg["render"]
    bpy.ops.render.render(write_still=True)
    bpy.ops.wm.quit_blender()


_steps = steps()


def tick():
    try:
        return next(_steps)
    except StopIteration:
        return None


bpy.app.timers.register(tick, first_interval=1.0)
'''


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        zip_path = blender.build(tmp / "dancejax_blender.zip")
        script = tmp / "images.py"
        script.write_text(BLENDER_SCRIPT)
        cfg = {"zip": str(zip_path), "glb": str(REPO / "examples" / "character.glb"),
               "song": str(REPO / "examples" / "samba_isobel_30s.ogg"),
               "panel": str(REPO / "docs" / "blender_panel.png"),
               "render": str(REPO / "docs" / "blender_dance.png")}
        (tmp / "cfg.json").write_text(json.dumps(cfg))
        env = {**os.environ, "BLENDER_USER_SCRIPTS": str(tmp / "scripts"),
               "BLENDER_USER_CONFIG": str(tmp / "config")}
        subprocess.run(["xvfb-run", "-a", "-s", "-screen 0 1280x800x24", "blender",
                        "--factory-startup", "--enable-event-simulate", "--python",
                        str(script), "--", str(tmp / "cfg.json")], check=True, env=env)
    from PIL import Image  # (matplotlib's): 128 colours, a third of the bytes

    for path in (cfg["panel"], cfg["render"]):
        Image.open(path).convert("RGB").quantize(
            colors=128, method=Image.Quantize.MEDIANCUT,
            dither=Image.Dither.NONE).save(path, optimize=True)
    print(f"wrote {cfg['panel']} and {cfg['render']}")


if __name__ == "__main__":
    main()
