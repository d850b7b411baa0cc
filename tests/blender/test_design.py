"""bpy.ops.motion_design.design() on four keyed meshes (Euler under a
moving parent, open; quaternion, closed, a dense mesh; Euler under a
turning bone; axis-angle with a vertex group, approximated), each checked against what Blender and the
service say independently of the add-on:

- the job's keys are the keyed frames (time = frame / fps) at the world
  poses Blender's own matrix_world had there before the bake;
- the baked object's matrix_world at every sample's frame is the sample of
  the same job answered by POST /v1/motions;
- interpolated keys are hit: at each keyed frame the baked matrix_world is
  the original one;
- the original action survives, unchanged, as `<object>_keys`; rotations
  are continuous; the scene's frame range is the motion's;
- undo restores the object as it was.
"""

import json
import os
import sys

import bpy
from mathutils import Vector

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import scenes  # noqa: E402
import support  # noqa: E402

url, checks, scene = support.start("design")
settings = scene.motion_design
fps = 24.0


def snapshot(action):
    return {(c.data_path, c.array_index): [tuple(p.co) for p in c.keyframe_points] for c in action.fcurves}


def worlds(obj, frames):
    out = {}
    for frame in frames:
        support.set_frame(frame)
        out[frame] = obj.matrix_world.copy()
    return out


def design(obj, frames, configure, name, undo=False):
    """Runs the operator on obj with the settings `configure` makes, and
    checks everything above but undo; returns the job it sent."""
    for key, value in configure.items():
        setattr(settings, key, value)
    original = obj.animation_data.action
    original_name, before = original.name, snapshot(original)
    keyed = worlds(obj, frames)
    scale = support.world_scale(obj)
    scene.frame_set(7)

    # From a script an operator pushes no undo step unless asked to (the
    # third argument of an operator call); from the UI it always does.
    outcome = bpy.ops.motion_design.design("EXEC_DEFAULT", undo)
    checks.check(outcome == {"FINISHED"}, f"{name}: the operator finished ({outcome})")
    baked = obj.animation_data.action
    checks.check(baked.name == f"{obj.name}_motion_design", f"{name}: the baked action is {baked.name!r}")
    kept = bpy.data.actions.get(f"{obj.name}_keys")
    checks.check(
        kept is not None and kept.use_fake_user and snapshot(kept) == before,
        f"{name}: the original action {original_name!r} is kept unchanged as {obj.name}_keys",
    )
    job = json.loads(baked["motion_design_job"])

    times = [key["time"] for key in job["keys"]]
    checks.check(times == [f / fps for f in frames], f"{name}: key times are the keyed frames / fps: {times}")
    worst = max(
        support.difference(keyed[f], support.sample_matrix(key, scale)) for f, key in zip(frames, job["keys"])
    )
    checks.check(
        worst <= support.TOLERANCE, f"{name}: the keys are the world poses Blender had there ({worst:.1e})"
    )

    answer = support.solve_now(url, job)
    worst, where = 0.0, None
    for sample in answer["samples"]:
        frame = sample["time"] * fps
        support.set_frame(frame)
        error = support.difference(obj.matrix_world, support.sample_matrix(sample, scale))
        if error > worst:
            worst, where = error, frame
    checks.check(
        worst <= support.TOLERANCE,
        f"{name}: matrix_world at all {len(answer['samples'])} sample frames is POST /v1/motions' samples "
        f"(largest difference {worst:.1e}{f' at frame {where:g}' if where else ''})",
    )

    if "weight" not in job["keys"][0]:
        worst = 0.0
        for frame in frames:
            support.set_frame(frame)
            worst = max(worst, support.difference(obj.matrix_world, keyed[frame]))
        checks.check(
            worst <= support.TOLERANCE, f"{name}: the baked motion passes through every key ({worst:.1e})"
        )

    first = answer["samples"][0]["time"] * fps
    last = answer["samples"][-1]["time"] * fps
    end = round(last) - (1 if job["closed"] else 0)
    checks.check(
        (scene.frame_start, scene.frame_end) == (round(first), end),
        f"{name}: the frame range is {scene.frame_start}-{scene.frame_end}",
    )
    return job, baked


# ---------------------------------------------------------------- open, Euler, moving parent

obj, frames = scenes.open_euler_with_parent()
scenes.activate(obj)
job, baked = design(obj, frames, {}, "open Euler YXZ under a moving parent")
checks.check(
    job["energy"] == {"e2": 1.0, "e1": 0.0} and not job["closed"] and "discretization" not in job,
    f"defaults: E2, open, the service's discretization: {job['energy']}, closed {job['closed']}",
)
sample_frames = [t * fps for t in job["samples"]["times"]]
checks.check(
    len(sample_frames) == 60 and all(abs(f - k) < 1e-9 for f, k in zip(sample_frames, range(1, 61))),
    f"defaults: one sample per frame from 1 to 60 ({len(sample_frames)} samples)",
)
# The parent's scale comes from its single-precision world matrix.
expected = [(x * k, y * 0.5 * k, z * 2.0 * k) for x, y, z in scenes.BOX for k in [scenes.RIG_SCALE]]
worst = max(abs(a - b) for p, q in zip(job["body"]["points"], expected) for a, b in zip(p, q))
checks.check(
    len(job["body"]["points"]) == len(expected) and worst < 1e-6,
    f"the body is the mesh's vertices in its local frame, scaled by its and its parent's scale ({worst:.1e})",
)
glow = [c for c in baked.fcurves if c.data_path == '["glow"]']
kept_glow = [c for c in bpy.data.actions["Open_keys"].fcurves if c.data_path == '["glow"]']
checks.check(
    len(glow) == 1
    and [tuple(p.co) for p in glow[0].keyframe_points] == [tuple(p.co) for p in kept_glow[0].keyframe_points]
    and abs(glow[0].evaluate(40) - kept_glow[0].evaluate(40)) < 1e-7,
    "the keys' other curves (a custom property) are in the bake, as they were",
)
euler = [[p.co[1] for p in c.keyframe_points] for c in baked.fcurves if c.data_path == "rotation_euler"]
jump = max(abs(a - b) for curve in euler for a, b in zip(curve, curve[1:]))
checks.check(len(euler) == 3 and jump < 0.5, f"Euler curves are continuous (largest step {jump:.3f} rad)")

# Designing again starts from the kept keys, not from the baked frames, and
# replaces the earlier bake.
settings.energy = "E1"
outcome = bpy.ops.motion_design.design()
again = json.loads(obj.animation_data.action["motion_design_job"])
checks.check(
    outcome == {"FINISHED"}
    and [k["time"] for k in again["keys"]] == [k["time"] for k in job["keys"]]
    and again["energy"] == {"e2": 0.0, "e1": 1.0},
    f"designing again takes the keys of Open_keys: {len(again['keys'])} keys, energy {again['energy']}",
)
names = sorted(a.name for a in bpy.data.actions if a.name.startswith("Open"))
checks.check(names == ["Open_keys", "Open_motion_design"], f"and replaces the earlier bake: {names}")
settings.energy = "E2"

# ---------------------------------------------------------------- closed, quaternion, dense mesh

obj, frames = scenes.closed_quaternion_sphere()
scenes.activate(obj)
configure = {
    "closed": True,
    "period": 80.0,
    "energy": "TENSION",
    "tension_weight": 0.5,
    "discretization": "STEPS",
    "steps": 16,
    "samples_per_frame": 2,
}
job, baked = design(obj, frames, configure, "closed quaternion, 2 samples per frame")
checks.check(
    job["closed"] and abs(job["period"] - 80 / fps) < 1e-12 and job["energy"] == {"e2": 1.0, "e1": 0.5},
    f"closed, period 80 frames, tension: period {job['period']}, energy {job['energy']}",
)
checks.check(
    len(job["samples"]["times"]) == 161, f"two samples a frame, 1 to 81: {len(job['samples']['times'])}"
)
vertices = [Vector(v.co) * 1.0 for v in obj.data.vertices]
scaled = [Vector((v.x * 1.5, v.y, v.z * 0.6)) for v in vertices]
mass = len(scaled)
center = sum(scaled, Vector()) / mass
moment = [[sum((p[i] - center[i]) * (p[j] - center[j]) for p in scaled) for j in range(3)] for i in range(3)]
body = job["body"]
worst = max(abs(body["second_moment"][i][j] - moment[i][j]) for i in range(3) for j in range(3))
checks.check(
    body.get("mass") == mass and worst < 1e-4 * moment[0][0],
    f"a {mass}-vertex mesh goes as its mass distribution (second moment within {worst:.1e})",
)
quaternions = list(
    zip(
        *[[p.co[1] for p in c.keyframe_points] for c in baked.fcurves if c.data_path == "rotation_quaternion"]
    )
)
flips = sum(1 for a, b in zip(quaternions, quaternions[1:]) if sum(x * y for x, y in zip(a, b)) < 0.9)
checks.check(len(quaternions) == 161 and flips == 0, f"baked quaternions keep their sign ({flips} jumps)")

# ---------------------------------------------------------------- Euler XZY, parented to a moving bone

obj, frames = scenes.held_by_a_bone()
scenes.activate(obj)
settings.closed, settings.energy, settings.discretization, settings.samples_per_frame = (
    False,
    "E2",
    "DEFAULT",
    1,
)
design(obj, frames, {}, "Euler XZY held by a turning bone")

# ---------------------------------------------------------------- axis-angle, vertex group, approximated

obj, frames = scenes.axis_angle_with_group()
scenes.activate(obj)
configure = {
    "closed": False,
    "energy": "E2",
    "fit": "APPROXIMATE",
    "key_weight": 1000.0,
    "discretization": "ACCURACY",
    "accuracy": 1e-4,
    "samples_per_frame": 1,
}
bpy.ops.ed.undo_push(message="before the axis-angle design")
before_range = (scene.frame_start, scene.frame_end)
job, baked = design(obj, frames, configure, "approximated axis-angle with a vertex group", undo=True)
# The accuracy is a float property, kept in single precision.
accuracy = job["discretization"]["accuracy"]
checks.check(
    all(key["weight"] == 1000.0 for key in job["keys"]) and abs(accuracy - 1e-4) < 1e-11,
    f"approximation weight 1000 on every key, accuracy {accuracy}",
)
expected = sorted((scenes.BOX[i], w) for i, w in scenes.GROUP.items())
sent = sorted((tuple(p), w) for p, w in zip(job["body"]["points"], job["body"]["weights"]))
worst = max(abs(a - b) for (p, _), (q, _) in zip(sent, expected) for a, b in zip(p, q))
checks.check(
    len(sent) == 4 and [w for _, w in sent] == [w for _, w in expected] and worst < 1e-7,
    f"the body is the vertex group's vertices with its weights: {sent}",
)

# Undo: one step back is the scene before the operator.
bpy.ops.ed.undo()
# Undo reloads the file's data: references from before it are gone.
obj, scene = bpy.data.objects["Axis"], bpy.context.scene
checks.check(
    obj.animation_data.action.name == "AxisAction"
    and "Axis_motion_design" not in bpy.data.actions
    and "Axis_keys" not in bpy.data.actions
    and (scene.frame_start, scene.frame_end) == before_range,
    f"undo restores the object: action {obj.animation_data.action.name!r}, frames {scene.frame_start}-"
    f"{scene.frame_end}",
)
support.set_frame(22)
checks.check(abs(obj.rotation_axis_angle[0] - 1.2) < 1e-6, "undo restores the keyed channels")

checks.finish()
