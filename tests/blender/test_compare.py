"""bpy.ops.motion_design.compare() on the Euler object under a moving
parent: three linked duplicates, side by side, carry the E1, tension and E2
motions through its keys (the seed's Fig. 1), each checked against the
service's own samples of its job; the energies order as the seed says; the
original object is left alone; comparing again replaces the duplicates."""

import json
import os
import sys

import bpy

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import scenes  # noqa: E402
import support  # noqa: E402

url, checks, scene = support.start("compare")
settings = scene.motion_design
settings.tension_weight = 2.0
fps = 24.0

obj, frames = scenes.open_euler_with_parent()
scenes.activate(obj)
keyed = {}
for frame in frames:
    support.set_frame(frame)
    keyed[frame] = obj.matrix_world.copy()
scale = support.world_scale(obj)
original = obj.animation_data.action
before = [(c.data_path, c.array_index, [tuple(p.co) for p in c.keyframe_points]) for c in original.fcurves]

expected_energy = {
    "E1": {"e2": 0.0, "e1": 1.0},
    "tension": {"e2": 1.0, "e1": 2.0},
    "E2": {"e2": 1.0, "e1": 0.0},
}
for attempt in ("first", "again"):
    outcome = bpy.ops.motion_design.compare()
    checks.check(outcome == {"FINISHED"}, f"{attempt}: the operator finished ({outcome})")
    names = sorted(o.name for o in bpy.data.objects)
    checks.check(
        names == ["Open", "Open_E1", "Open_E2", "Open_tension", "Rig"], f"{attempt}: the objects are {names}"
    )

energies, offsets = {}, {}
for suffix, energy in expected_energy.items():
    copy = bpy.data.objects[f"Open_{suffix}"]
    action = copy.animation_data.action
    job = json.loads(action["motion_design_job"])
    checks.check(
        copy.data == obj.data and copy.parent is None and action.name == f"Open_{suffix}_motion_design",
        f"{suffix}: a linked duplicate without parent, baked as {action.name!r}",
    )
    checks.check(job["energy"] == energy, f"{suffix}: the energy is {job['energy']}")

    # Side by side: each key is the original's world pose moved along x.
    moves = []
    for frame, key in zip(frames, job["keys"]):
        moved = keyed[frame].copy()
        moved.translation.x += key["translation"][0] - keyed[frame].translation.x
        moves.append(key["translation"][0] - keyed[frame].translation.x)
        error = support.difference(support.sample_matrix(key, scale), moved)
        checks.check(error <= support.TOLERANCE, f"{suffix}: the key at frame {frame} is moved along x only")
    offsets[suffix] = moves[0]
    # The original poses are single precision (see support.TOLERANCE).
    checks.check(max(moves) - min(moves) < support.TOLERANCE, f"{suffix}: every key moved by {moves[0]:.4f}")

    answer = support.solve_now(url, job)
    energies[suffix] = answer["energy"]
    worst = 0.0
    for sample in answer["samples"]:
        support.set_frame(sample["time"] * fps)
        worst = max(worst, support.difference(copy.matrix_world, support.sample_matrix(sample, scale)))
    checks.check(
        worst <= support.TOLERANCE,
        f"{suffix}: matrix_world at every sample frame is POST /v1/motions' samples ({worst:.1e})",
    )

checks.check(
    0 < offsets["E1"] < offsets["tension"] < offsets["E2"],
    f"left to right: E1, tension, E2 ({offsets})",
)
e1 = [energies[s]["e1"] for s in ("E1", "tension", "E2")]
e2 = [energies[s]["e2"] for s in ("E1", "tension", "E2")]
checks.check(
    e1[0] <= e1[1] <= e1[2] and e2[2] <= e2[1] <= e2[0],
    f"E1 is least for the E1 motion and E2 for the E2 motion, tension between: E1 {e1}, E2 {e2}",
)
after = [(c.data_path, c.array_index, [tuple(p.co) for p in c.keyframe_points]) for c in original.fcurves]
checks.check(
    obj.animation_data.action == original and original.name == "OpenAction" and after == before,
    "the original object keeps its action unchanged",
)

checks.finish()
