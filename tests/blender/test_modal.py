"""The operator's modal path (invoke, then timer events, Esc) as the UI runs
it. Background Blender has no event loop, so the test is the event loop:
it calls invoke and modal with the events a window would send, through a
stand-in for the window manager and workspace that records the timer and
the status-bar text; scene, object, server and bake are real.

- a job large enough to run for a while shows its iteration and objective
  in the status bar, and its bake is the samples POST /v1/motions answers;
- Esc cancels the running job on the server and leaves the object as it was.
"""

import json
import os
import sys
import time

import bpy

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import scenes  # noqa: E402
import support  # noqa: E402

url, checks, scene = support.start("modal")
from motion_design import operators  # noqa: E402

settings = scene.motion_design
# About 80 000 grid nodes: a second or two of solving here, a few Newton
# iterations that the 0.1-s polls see running.
settings.discretization, settings.steps = "STEPS", 20000
fps = 24.0


class WindowManager:
    def __init__(self):
        self.timers = []

    def event_timer_add(self, step, window=None):
        self.timers.append(step)
        return step

    def event_timer_remove(self, timer):
        self.timers.remove(timer)

    def modal_handler_add(self, operator):
        pass


class Workspace:
    def __init__(self):
        self.texts = []

    def status_text_set(self, text):
        self.texts.append(text)


class Context:
    def __init__(self, obj):
        self.scene = bpy.context.scene
        self.active_object = obj
        self.window = "a window"
        self.window_manager = WindowManager()
        self.workspace = Workspace()


class Event:
    def __init__(self, kind, value="NOTHING"):
        self.type, self.value = kind, value


class Design(operators._ServiceOperator):
    """The design operator's own methods, outside Blender's operator
    registry (which instantiates only the operators it calls)."""

    _runs = operators.DesignOperator._runs

    @staticmethod
    def _can_wait_in_ui(context):
        # What background Blender lacks, this test provides.
        return True

    def __init__(self):
        self.reports = []

    def report(self, kind, message):
        self.reports.append((kind, message))


def run(operator, context, escape_when=None):
    """Drives invoke and modal as a window does: timer events until the
    operator ends (Esc once `escape_when(status text)` holds)."""
    outcome = operator.invoke(context, Event("NONE"))
    deadline = time.monotonic() + 60
    while outcome == {"RUNNING_MODAL"} and time.monotonic() < deadline:
        time.sleep(context.window_manager.timers[0] if context.window_manager.timers else 0.1)
        last = context.workspace.texts[-1] or ""
        if escape_when and escape_when(last):
            outcome = operator.modal(context, Event("ESC", "PRESS"))
        else:
            outcome = operator.modal(context, Event("MOUSEMOVE"))
            outcome = outcome if outcome != {"PASS_THROUGH"} else {"RUNNING_MODAL"}
            outcome = operator.modal(context, Event("TIMER"))
    return outcome


obj, frames = scenes.open_euler_with_parent()
scenes.activate(obj)
context = Context(obj)
operator = Design()
outcome = run(operator, context)
texts = [t for t in context.workspace.texts if t]
checks.check(outcome == {"FINISHED"}, f"invoked, the operator runs modal to the end ({outcome})")
checks.check(
    any("iteration" in t and "objective" in t and "Esc cancels" in t for t in texts),
    f"the status bar showed the progress: {texts[-1] if texts else None!r}",
)
checks.check(
    context.workspace.texts[-1] is None and not context.window_manager.timers,
    "the status bar is cleared and the timer removed",
)
action = obj.animation_data.action
job = json.loads(action["motion_design_job"])
answer = support.solve_now(url, job)
worst = 0.0
for sample in answer["samples"]:
    support.set_frame(sample["time"] * fps)
    worst = max(
        worst, support.difference(obj.matrix_world, support.sample_matrix(sample, support.world_scale(obj)))
    )
checks.check(
    action.name == "Open_motion_design" and worst <= support.TOLERANCE,
    f"the bake is the service's samples ({worst:.1e})",
)

# Esc while the job runs: the server's job is cancelled, the object unchanged.
before = (obj.animation_data.action.name, sorted(a.name for a in bpy.data.actions))
# Twice the nodes, so that the job is surely still running at Esc.
settings.steps = 40000
context = Context(obj)
operator = Design()
outcome = run(operator, context, escape_when=lambda text: "running" in text or "iteration" in text)
checks.check(outcome == {"CANCELLED"}, f"Esc ends the operator ({outcome}, {operator.reports})")
job_id = operator._runs_list[0].job_id
# A running solver stops at its next iteration: the job reads cancelled then.
for _ in range(100):
    status = support.service(url, f"/v1/jobs/{job_id}")["status"]
    if status != "running":
        break
    time.sleep(0.05)
checks.check(status == "cancelled", f"the server's job {job_id} reads {status!r}")
after = (obj.animation_data.action.name, sorted(a.name for a in bpy.data.actions))
checks.check(after == before, f"the object is as it was: {after}")
checks.check(
    context.workspace.texts[-1] is None and not context.window_manager.timers,
    "the status bar is cleared and the timer removed",
)

# The status-bar text for both shapes of a running job's progress: this
# server's, and newer servers' (with a phase, and no objective in setup).
shown = []
for progress in [
    {"iteration": 3, "objective": 12.5, "gradient_norm": 0.1},
    {"phase": "setup", "grid_nodes": 80001, "iteration": 0},
    {"phase": "newton", "grid_nodes": 80001, "iteration": 4, "objective": 12.25, "gradient_norm": 0.01},
]:
    run = operators._Run("Open", None, None)
    run.status = {"status": "running", "progress": progress}
    shown.append(run.progress())
checks.check(
    shown
    == [
        "Open: iteration 3, objective 12.5",
        "Open: setup, iteration 0",
        "Open: newton, iteration 4, objective 12.25",
    ],
    f"progress as the status bar shows it: {shown}",
)

checks.finish()
