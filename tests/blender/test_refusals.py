"""What the operator says when it cannot design a motion, and that it then
leaves the object as it was: a body the service refuses (three vertices on
a line), a period the service refuses, a server that is not there, a
missing bearer token, a constraint, a parent that scales unevenly, keyed delta transforms, an object keyed
at one frame; and how the service's JSON pointers are put back
into frames."""

import os
import socket
import sys

import bpy

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import scenes  # noqa: E402
import support  # noqa: E402

url, checks, scene = support.start("refusals")
settings = scene.motion_design


def state(obj):
    """Everything the operator could change."""
    action = obj.animation_data.action
    curves = [(c.data_path, c.array_index, [tuple(p.co) for p in c.keyframe_points]) for c in action.fcurves]
    return (
        action.name,
        curves,
        sorted(a.name for a in bpy.data.actions),
        sorted(o.name for o in bpy.data.objects),
        (scene.frame_start, scene.frame_end),
        [tuple(row) for row in obj.matrix_world],
    )


def refused(obj, name, *expected):
    """Runs the operator, which must fail with every `expected` text in its
    report and change nothing."""
    scenes.activate(obj)
    scene.frame_set(3)
    before = state(obj)
    try:
        outcome = bpy.ops.motion_design.design()
        message = f"finished: {outcome}"
    except RuntimeError as error:
        # bpy.ops raises the operator's error report.
        message = str(error)
    missing = [text for text in expected if text not in message]
    checks.check(
        not missing, f"{name}: the report says {message!r}" + (f", not {missing}" if missing else "")
    )
    checks.check(state(obj) == before, f"{name}: the object, its action and the scene are unchanged")


# Three vertices on one line do not determine rotations about it: the
# service refuses the body, and the report carries its message.
line = scenes.mesh_object("Line", [(0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (2.0, 0.0, 0.0)])
scenes.key(line, 1, location=(0, 0, 0))
scenes.key(line, 24, location=(1, 1, 0))
scenes.key(line, 48, location=(2, 0, 1))
refused(line, "collinear body", "body, the vertices of Line (/body/points)", "lie on one line")

box = scenes.mesh_object("Box", scenes.BOX, scenes.BOX_FACES)
scenes.key(box, 1, location=(0, 0, 0))
scenes.key(box, 41, location=(2, 1, 0))

settings.closed, settings.period = True, 30.0
refused(
    box, "period shorter than the keys", "period of 30 frames (/period)", "longer than the keys' time span"
)
settings.closed = False

with socket.socket() as probe:
    probe.bind(("127.0.0.1", 0))
    closed_port = probe.getsockname()[1]
settings.server_url = f"http://127.0.0.1:{closed_port}"
refused(box, "no server", f"cannot reach the motion-design server at http://127.0.0.1:{closed_port}")
settings.server_url = url

settings.token = ""
refused(box, "no token", "the server wants a valid bearer token", "401")
settings.token = support.token

# What the bake could not reproduce: a constraint, a parent that scales.
held = scenes.mesh_object("Held", scenes.BOX, scenes.BOX_FACES)
scenes.key(held, 1, location=(0, 0, 0))
scenes.key(held, 30, location=(1, 0, 0))
held.constraints.new("LIMIT_LOCATION")
refused(held, "a constraint", "Held has constraints")
held.constraints.remove(held.constraints[0])
big = bpy.data.objects.new("Big", None)
scene.collection.objects.link(big)
big.scale = (2.0, 1.0, 1.0)
held.parent = big
refused(held, "an unevenly scaling parent", "its parent scales it unevenly, shears or mirrors it at frame 1")

drifting = scenes.mesh_object("Drifting", scenes.BOX, scenes.BOX_FACES)
scenes.key(drifting, 1, location=(0, 0, 0))
scenes.key(drifting, 30, location=(1, 0, 0))
drifting.keyframe_insert("delta_location", frame=1)
refused(drifting, "keyed delta transforms", "its delta_location is keyed")

single = scenes.mesh_object("Single", scenes.BOX, scenes.BOX_FACES)
scenes.key(single, 5, location=(0, 0, 0))
refused(single, "one key", "keyed at two frames or more")

# The pointers of a problem document, as frames: keys and samples by index.
from motion_design import job  # noqa: E402

submission = job.Submission(
    "Box", {"period": 2.0}, [1, 13, 48], [1, 2, 3, 4.5], 24.0, "the vertices of Box", True
)
problem = {
    "detail": "the job has 4 problems",
    "errors": [
        {"pointer": "/keys/2/rotation", "message": "not a rotation"},
        {"pointer": "/samples/times/3", "message": "outside the motion"},
        {"pointer": "/period", "message": "too short"},
        {"pointer": "", "message": "too large"},
    ],
}
lines = submission.explain(problem)
checks.check(
    lines
    == [
        "key at frame 48 (/keys/2/rotation): not a rotation",
        "sample at frame 4.5 (/samples/times/3): outside the motion",
        "period of 48 frames (/period): too short",
        "Box's job: too large",
    ],
    f"pointers become frames: {lines}",
)

checks.finish()
