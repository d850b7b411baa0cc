"""The operators: design (the active object's keys to a motion) and compare
(E1, tension and E2 on three linked duplicates, side by side).

Both submit asynchronous jobs (POST /v1/jobs) and bake the answers. From the
UI (invoke) they are modal: a timer polls the jobs, the status bar shows
their progress, and Esc cancels them. From a script (execute, as
`bpy.ops.motion_design.design()` runs it) they wait for the jobs and return
when the bake is done. Nothing in the scene changes before every job has
succeeded, so a refusal, a failure or a cancel leaves it as it was, and the
bake is one undo step.
"""

import contextlib
import time

import bpy

from . import bake, client, job

POLL_SECONDS = 0.1
# A job the server keeps queued or running longer than this is given up
# (and cancelled): the server's own time limit (60 s by default) is far less.
GIVE_UP_SECONDS = 600.0


class _Run:
    """One job: its submission, its id once queued, its last status
    document, and how to bake its answer."""

    def __init__(self, label, submission, bake_answer):
        self.label = label
        self.submission = submission
        self.bake_answer = bake_answer
        self.job_id = None
        self.status = {"status": "queued"}

    @property
    def finished(self):
        return self.status.get("status") in client.FINISHED

    def progress(self):
        state = self.status.get("status")
        progress = self.status.get("progress")
        if state != "running" or not progress:
            return f"{self.label}: {state}"
        # Newer servers also name the phase (setup, coarse, newton), and
        # have no objective yet while setting a grid up.
        parts = [progress["phase"]] if "phase" in progress else []
        if "iteration" in progress:
            parts.append(f"iteration {progress['iteration']}")
        if "objective" in progress:
            parts.append(f"objective {progress['objective']:.6g}")
        return f"{self.label}: {', '.join(parts) or state}"

    def outcome(self):
        """The answer's samples and warnings, or a JobError saying why not."""
        state = self.status["status"]
        if state == "failed":
            problem = self.status.get("error") or {}
            raise job.JobError(_lines(self.label, self.submission.explain(problem)))
        if state == "cancelled":
            raise job.JobError(f"{self.label}: the job was cancelled")
        result = self.status["result"]
        warnings = [f"{self.label}: {line}" for line in self.submission.explain_warnings(result)]
        convergence = result.get("convergence", {})
        if not convergence.get("converged", True):
            # The server's time or iteration limit: its best motion so far.
            warnings.append(
                f"{self.label}: the solver stopped ({convergence.get('reason')}) before converging; "
                "baked its best motion so far"
            )
        return result["samples"], warnings


def _lines(label, lines):
    return f"{label}: " + "\n".join(lines)


class _ServiceOperator:
    """What design and compare share: submit, wait or poll, bake."""

    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        return context.active_object is not None and context.scene is not None

    def _runs(self, context):
        raise NotImplementedError

    def _start(self, context):
        settings = context.scene.motion_design
        self._client = client.Client(settings.server_url, settings.token)
        self._runs_list = self._runs(context)
        self._started = time.monotonic()
        for run in self._runs_list:
            try:
                run.status = self._client.submit(run.submission.job)
            except client.ServiceError as error:
                self._cancel()
                if error.problem and error.problem.get("errors"):
                    raise job.JobError(_lines(run.label, run.submission.explain(error.problem))) from None
                raise job.JobError(f"{run.label}: {error}") from None
            run.job_id = run.status["id"]

    def _poll(self):
        for run in self._runs_list:
            if not run.finished:
                run.status = self._client.status(run.job_id)
        if time.monotonic() - self._started > GIVE_UP_SECONDS:
            self._cancel()
            raise job.JobError(f"the jobs did not finish within {GIVE_UP_SECONDS:g} s; cancelled")
        return all(run.finished for run in self._runs_list)

    def _cancel(self):
        for run in self._runs_list:
            if run.job_id is not None and not run.finished:
                # A server that went away has nothing left to cancel.
                with contextlib.suppress(client.ServiceError):
                    run.status = self._client.cancel(run.job_id)

    def _finish(self, context):
        answers = [run.outcome() for run in self._runs_list]
        for warnings in (w for _, w in answers):
            for warning in warnings:
                self.report({"WARNING"}, warning)
        for run, (samples, _) in zip(self._runs_list, answers):
            run.bake_answer(context, samples)
        done = ", ".join(run.label for run in self._runs_list)
        self.report({"INFO"}, f"Motion design: baked {done}")
        return {"FINISHED"}

    def execute(self, context):
        try:
            self._start(context)
            while not self._poll():
                time.sleep(POLL_SECONDS / 2)
            return self._finish(context)
        except (job.JobError, client.ServiceError) as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}

    @staticmethod
    def _can_wait_in_ui(context):
        """A modal operator needs a window's event loop; background Blender
        (`blender -b`) runs none."""
        return not bpy.app.background and context.window is not None

    def invoke(self, context, event):
        if not self._can_wait_in_ui(context):
            return self.execute(context)
        try:
            self._start(context)
        except (job.JobError, client.ServiceError) as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        self._timer = context.window_manager.event_timer_add(POLL_SECONDS, window=context.window)
        context.window_manager.modal_handler_add(self)
        self._show(context)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        if event.type == "ESC" and event.value == "PRESS":
            self._cancel()
            self._end(context)
            self.report({"WARNING"}, "Motion design: cancelled")
            return {"CANCELLED"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        try:
            if not self._poll():
                self._show(context)
                return {"RUNNING_MODAL"}
            self._end(context)
            return self._finish(context)
        except (job.JobError, client.ServiceError) as error:
            self._end(context)
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        except ReferenceError:
            # The object was deleted while its job ran.
            self._end(context)
            self.report({"ERROR"}, "Motion design: the object is gone; nothing baked")
            return {"CANCELLED"}

    def _show(self, context):
        text = " | ".join(run.progress() for run in self._runs_list)
        context.workspace.status_text_set(f"Motion design: {text} (Esc cancels)")

    def _end(self, context):
        if self._timer is not None:
            context.window_manager.event_timer_remove(self._timer)
            self._timer = None
        context.workspace.status_text_set(None)


def _source(obj):
    action = bake.keys_action(obj)
    if action is None:
        raise job.JobError(f"{obj.name} has no action: key its location or rotation first")
    return action


def _build(context, obj, source, **options):
    """The job from the keys' action, assigned for the while (the object may
    show an earlier bake); the object is left as it was."""
    data = obj.animation_data
    shown = data.action
    try:
        data.action = source
        return job.build(context.scene, obj, source, context.scene.motion_design, **options)
    finally:
        data.action = shown


class DesignOperator(_ServiceOperator, bpy.types.Operator):
    """Replace the active object's keyed motion by the energy-minimizing one through its keys"""

    bl_idname = "motion_design.design"
    bl_label = "Design motion"

    def _runs(self, context):
        obj = context.active_object
        source = _source(obj)
        submission = _build(context, obj, source)

        def bake_answer(context, samples):
            bake.bake(context.scene, obj, submission, samples, source)

        return [_Run(obj.name, submission, bake_answer)]


# The seed's Fig. 1, left to right.
COMPARED = (("E1", "E1"), ("TENSION", "tension"), ("E2", "E2"))


class CompareOperator(_ServiceOperator, bpy.types.Operator):
    """Bake the E1, tension and E2 motions through the active object's keys onto three linked
    duplicates, side by side"""

    bl_idname = "motion_design.compare"
    bl_label = "Compare energies"

    def _runs(self, context):
        obj = context.active_object
        source = _source(obj)
        spacing = _spacing(_build(context, obj, source))
        runs = []
        for number, (energy, suffix) in enumerate(COMPARED, start=1):
            submission = _build(context, obj, source, energy=energy, offset=(number * spacing, 0.0, 0.0))

            def bake_answer(context, samples, submission=submission, suffix=suffix):
                copy = bake.linked_duplicate(context, obj, suffix, submission.body_scale)
                bake.bake(context.scene, copy, submission, samples, None)

            runs.append(_Run(f"{obj.name} {suffix}", submission, bake_answer))
        return runs


def _spacing(submission):
    """How far apart along x the copies go: the keys' extent in x and the
    body's size, with a margin, so that the motions do not overlap much."""
    xs = [key["translation"][0] for key in submission.job["keys"]]
    body = submission.job["body"]
    if "points" in body:
        radius = max(sum(c * c for c in p) ** 0.5 for p in body["points"])
    else:
        # A mass distribution: the barycenter's distance plus the radius of gyration.
        j = body["second_moment"]
        gyration = ((j[0][0] + j[1][1] + j[2][2]) / body["mass"]) ** 0.5
        radius = sum(c * c for c in body["barycenter"]) ** 0.5 + gyration
    return 1.3 * (max(xs) - min(xs) + 2.0 * radius)
