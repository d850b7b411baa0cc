# Run by scripts/blender-check.sh inside Blender:
#   blender -b --factory-startup --python scripts/blender-check.py -- RESULT.json MOTION.gltf
# Imports the glTF with Blender's own importer and checks, at every sample of
# the result document, that the object `body` has no parent and that its
# matrix_world is the sample's pose [R | p] in the job's frame: Blender's z-up
# world is the job's frame, so the importer's y-up -> z-up turn must undo the
# export's z-up -> y-up one on the body itself. Exits 1 on any mismatch.
import json
import math
import sys

import bpy
import numpy
from mathutils import Matrix, Quaternion, Vector

# Debian's Blender 3.4 importer still says numpy.bool, which numpy 1.24 (the
# same release's python3-numpy) removed; it meant the builtin.
if "bool" not in numpy.__dict__:
    numpy.bool = bool

TOLERANCE = 1e-5

result_path, gltf_path = sys.argv[sys.argv.index("--") + 1 :][:2]
with open(result_path) as f:
    samples = json.load(f)["samples"]
with open(gltf_path) as f:
    extras = json.load(f)["asset"].get("extras", {})
time_offset = extras.get("time_offset", 0.0)

bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.gltf(filepath=gltf_path)
scene = bpy.context.scene
body = bpy.data.objects["body"]
failures = []
if body.parent is not None:
    failures.append(f"body has a parent, {body.parent.name!r}: its own channels are not the job's")

# Blender places glTF time a (seconds) at frame a * fps.
fps = scene.render.fps / scene.render.fps_base
worst = 0.0
for i, sample in enumerate(samples):
    frame = (sample["time"] - time_offset) * fps
    whole = math.floor(frame)
    scene.frame_set(whole, subframe=frame - whole)
    r = sample["rotation"]
    expected = (
        Matrix.Translation(Vector(sample["translation"]))
        @ Quaternion((r["w"], r["x"], r["y"], r["z"])).to_matrix().to_4x4()
    )
    actual = body.matrix_world
    scale = max(1.0, max(abs(c) for c in sample["translation"]))
    error = max(abs(actual[row][col] - expected[row][col]) for row in range(4) for col in range(4)) / scale
    worst = max(worst, error)
    if error > TOLERANCE:
        failures.append(
            f"sample {i} (time {sample['time']}, frame {frame:.4f}): matrix_world\n{actual}\n"
            f"is not the sample's pose\n{expected}"
        )

print(
    f"blender-check: {gltf_path}: {len(samples)} samples at {fps:g} fps, frames "
    f"{(samples[0]['time'] - time_offset) * fps:.3f} to {(samples[-1]['time'] - time_offset) * fps:.3f}; "
    f"largest difference {worst:.2e} (tolerance {TOLERANCE:g}); Blender {bpy.app.version_string}"
)
for failure in failures[:5]:
    print("blender-check: " + failure)
sys.stdout.flush()
# Blender's exit status is 0 after a script error unless told otherwise.
sys.exit(1 if failures else 0)
