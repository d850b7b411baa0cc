# Run by scripts/blender-screenshot.sh inside Blender:
#   blender -b --factory-startup --python scripts/blender-screenshot.py -- URL ZIP OUT.png
# Keys the seed's Fig. 1 (examples/fig1-tension.json: a gripper-like body
# through 5 poses, closed) on a mesh whose vertex group `motion_design`
# carries the example's point weights, runs the add-on's compare operator
# against the server at URL, and renders the three motions (E1, E2 + 0.05
# E1, E2) side by side with Workbench: the body every few frames along each
# motion, darker at the keys.
import json
import math
import os
import sys

import bpy
from mathutils import Vector

url, zip_path, out_path = sys.argv[sys.argv.index("--") + 1 :][:3]
root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
with open(os.path.join(root, "examples", "fig1-tension.json")) as f:
    example = json.load(f)

bpy.ops.preferences.addon_install(filepath=zip_path, overwrite=True)
bpy.ops.preferences.addon_enable(module="motion_design")
for obj in list(bpy.data.objects):
    bpy.data.objects.remove(obj)
scene = bpy.context.scene
scene.render.fps, scene.render.fps_base = 24, 1.0

# The example's feature points as a tetrahedron's vertices; group weights
# lie in [0, 1], so they are the example's weights halved (the same motion).
points = example["body"]["points"]
mesh = bpy.data.meshes.new("Gripper")
mesh.from_pydata(points, [], [(0, 1, 2), (0, 1, 3), (0, 2, 3), (1, 2, 3)])
body = bpy.data.objects.new("Gripper", mesh)
scene.collection.objects.link(body)
group = body.vertex_groups.new(name="motion_design")
for index, weight in enumerate(example["body"]["weights"]):
    group.add([index], weight / 2, "REPLACE")
body.rotation_mode = "AXIS_ANGLE"
for key in example["keys"]:
    frame = key["time"] * 24
    body.location = key["translation"]
    body.rotation_axis_angle = (key["rotation"]["angle"], *key["rotation"]["axis"])
    body.keyframe_insert("location", frame=frame)
    body.keyframe_insert("rotation_axis_angle", frame=frame)

settings = scene.motion_design
settings.server_url = url
settings.closed = True
settings.period = example["period"] * 24
settings.tension_weight = example["energy"]["e1"]
for other in bpy.context.selected_objects:
    other.select_set(False)
body.select_set(True)
bpy.context.view_layer.objects.active = body
if bpy.ops.motion_design.compare() != {"FINISHED"}:
    sys.exit(1)
body.hide_render = True

# Each motion drawn as static copies of its body (sharing its mesh).
colors = {"E1": (0.85, 0.35, 0.2), "tension": (0.25, 0.55, 0.3), "E2": (0.2, 0.4, 0.85)}
key_frames = {round(key["time"] * 24) for key in example["keys"]}
for suffix, color in colors.items():
    moving = bpy.data.objects[f"Gripper_{suffix}"]
    for frame in range(0, 120, 6):
        scene.frame_set(frame)
        ghost = bpy.data.objects.new(f"{moving.name}@{frame}", mesh)
        ghost.matrix_world = moving.matrix_world.copy()
        shade = 0.55 if frame in key_frames else 1.0
        ghost.color = (*(c * shade for c in color), 1.0)
        scene.collection.objects.link(ghost)
    moving.hide_render = True
    label = bpy.data.curves.new(f"{suffix} label", "FONT")
    label.body = {"E1": "E1", "tension": "E2 + 0.05 E1", "E2": "E2"}[suffix]
    label.align_x = "CENTER"
    label.size = 0.6
    text = bpy.data.objects.new(label.name, label)
    xs = [k["translation"][0] for k in json.loads(moving.animation_data.action["motion_design_job"])["keys"]]
    text.location = ((min(xs) + max(xs)) / 2, -2.9, 0.0)
    text.color = (0.1, 0.1, 0.1, 1.0)
    scene.collection.objects.link(text)

# An orthographic camera from above and in front, framing all three.
ghosts = [o for o in scene.objects if "@" in o.name]
xs = [o.location.x for o in ghosts]
center = Vector(((min(xs) + max(xs)) / 2, -0.4, 0.0))
camera = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
camera.data.type = "ORTHO"
camera.data.ortho_scale = (max(xs) - min(xs)) + 3.0
camera.location = center + Vector((0.0, -20.0, 24.0))
camera.rotation_euler = (math.atan2(20.0, 24.0), 0.0, 0.0)
scene.collection.objects.link(camera)
scene.camera = camera

scene.render.engine = "BLENDER_WORKBENCH"
scene.world.color = (0.92, 0.92, 0.92)
shading = scene.display.shading
shading.light = "STUDIO"
shading.color_type = "OBJECT"
shading.show_shadows = False
shading.show_cavity = True
scene.render.resolution_x, scene.render.resolution_y = 960, 340
scene.render.resolution_percentage = 100
scene.render.image_settings.file_format = "PNG"
scene.render.image_settings.color_mode = "RGB"
scene.render.image_settings.compression = 100
scene.render.filepath = out_path
bpy.ops.render.render(write_still=True)
print(f"blender-screenshot: {out_path}")
