"""The job document built from the scene: the keys (an object's keyed
frames, as world poses), the body (its vertices) and the scene's settings;
and the way back, from the service's JSON pointers to frames.

Times are frame / fps, in seconds. Poses are world poses in Blender's own
z-up coordinates (the service has no preferred axis). The object's scale is
not part of a pose (nor an even scale of its parents): it scales the
body's points instead, so the pose stays rigid and the bake can keep the
object's scale channels as they are.
"""

import math

from . import transforms

JOB_ERRORS_SHOWN = 8
# Above this many points the body is sent as its mass distribution (mass,
# barycenter, second moment), which is all the energies depend on (the
# seed's eq. 4), so that a dense mesh makes no large request.
MAX_POINTS = 2000
VERTEX_GROUP = "motion_design"
# How far, relative to its translation, the pose built from an object's
# channels may be from the matrix_world Blender evaluates (both in single
# precision) before the object is refused as driven by something else.
CHANNEL_TOLERANCE = 1e-4


class JobError(Exception):
    """The scene cannot make a job; the message says why."""


def rotation_path(obj):
    if obj.rotation_mode == "QUATERNION":
        return "rotation_quaternion"
    if obj.rotation_mode == "AXIS_ANGLE":
        return "rotation_axis_angle"
    return "rotation_euler"


DELTA_PATHS = ("delta_location", "delta_rotation_euler", "delta_rotation_quaternion", "delta_scale")


def keyed_frames(action, obj):
    """The frames where the action keys the object's location or rotation
    (the rotation channels of its rotation mode: the others do not move it).
    Keyed delta transforms are refused: the bake writes location and
    rotation under constant deltas."""
    paths = {"location", rotation_path(obj)}
    frames = set()
    for fcurve in action.fcurves:
        if fcurve.mute:
            continue
        if fcurve.data_path in DELTA_PATHS and fcurve.keyframe_points:
            raise JobError(
                f"{obj.name}: its {fcurve.data_path} is keyed; key its location and rotation instead"
            )
        if fcurve.data_path in paths:
            frames.update(point.co[0] for point in fcurve.keyframe_points)
    return sorted(frames)


def local_rotation(obj):
    """The rotation of the object's channels (delta rotation included, as
    Blender applies it: before the delta, R = dR R), in doubles."""
    mode = obj.rotation_mode
    if mode == "QUATERNION":
        rotation = transforms.quaternion_to_matrix(tuple(obj.rotation_quaternion))
        delta = transforms.quaternion_to_matrix(tuple(obj.delta_rotation_quaternion))
    elif mode == "AXIS_ANGLE":
        angle, *axis = obj.rotation_axis_angle
        rotation = transforms.quaternion_to_matrix(transforms.axis_angle_to_quaternion(angle, axis))
        delta = transforms.IDENTITY
    else:
        rotation = transforms.euler_to_matrix(tuple(obj.rotation_euler), mode)
        delta = transforms.euler_to_matrix(tuple(obj.delta_rotation_euler), mode)
    return transforms.matmul(delta, rotation)


def body_scale(obj):
    return tuple(float(s) * float(d) for s, d in zip(obj.scale, obj.delta_scale))


def parent_matrix(obj):
    """What Blender puts between the object's channels and the world, as an
    affine matrix in doubles: matrix_world = P @ matrix_basis."""
    if obj.parent is None:
        return transforms.affine_of_pose((transforms.IDENTITY, (0.0, 0.0, 0.0)))
    if obj.parent_type == "OBJECT":
        return transforms.affine_mul(
            transforms.rows(obj.parent.matrix_world), transforms.rows(obj.matrix_parent_inverse)
        )
    # Bone, vertex and other parents: read it back from the evaluated matrices.
    return transforms.affine_mul(
        transforms.rows(obj.matrix_world), transforms.affine_inverse(transforms.rows(obj.matrix_basis))
    )


def parent_similarity(obj, frame):
    """The parent part as a uniform scale s and a pose (R, t), the matrix
    [s R | t]: a parent may scale its children evenly (a rig imported at
    0.01), which scales the body, not its motion. Refused when it scales
    unevenly, shears or mirrors: no rigid motion of the object's channels
    is then a rigid world motion."""
    matrix = parent_matrix(obj)
    m3 = [row[:3] for row in matrix[:3]]
    determinant = transforms.det(m3)
    scale = determinant ** (1.0 / 3.0) if determinant > 0.0 else 0.0
    rotation = tuple(tuple(c / scale for c in row) for row in m3) if scale > 0.0 else m3
    if scale == 0.0 or transforms.rigidity_error(rotation) > 1e-5:
        raise JobError(
            f"{obj.name}: its parent scales it unevenly, shears or mirrors it at frame {frame_label(frame)}; "
            "a rigid motion needs a parent chain with even scale (apply the parents' scale)"
        )
    return scale, (rotation, tuple(matrix[i][3] for i in range(3)))


def frame_label(frame):
    return str(int(frame)) if float(frame).is_integer() else f"{frame:g}"


def set_frame(scene, frame):
    whole = math.floor(frame)
    scene.frame_set(whole, subframe=frame - whole)


def world_key_poses(scene, obj, frames):
    """The object's world pose at each keyed frame, from its channels (in
    doubles) and its parent; checked against Blender's matrix_world."""
    if any(not c.mute and c.influence > 0.0 for c in obj.constraints):
        raise JobError(f"{obj.name} has constraints: mute them, or bake them first (Object > Animation)")
    poses = []
    scale = None
    for frame in frames:
        set_frame(scene, frame)
        location = tuple(float(a) + float(b) for a, b in zip(obj.location, obj.delta_location))
        parent_scale, parent = parent_similarity(obj, frame)
        pose = transforms.compose(parent, (local_rotation(obj), tuple(parent_scale * c for c in location)))
        here = tuple(parent_scale * c for c in body_scale(obj))
        if scale is None:
            scale = here
        elif any(abs(a - b) > 1e-6 * max(1.0, abs(a)) for a, b in zip(here, scale)):
            raise JobError(
                f"{obj.name}: its scale (or its parents') changes at frame {frame_label(frame)}; "
                "a rigid body keeps one"
            )
        _check_against_blender(obj, pose, scale, frame)
        poses.append(pose)
    return poses, scale


def _check_against_blender(obj, pose, scale, frame):
    """Refuses a pose that is not where Blender shows the object: what moves
    it besides its channels and its parent (physics, an exotic rig) would
    not move the baked action."""
    rotation, translation = pose
    expected = [[rotation[i][j] * scale[j] for j in range(3)] + [translation[i]] for i in range(3)]
    world = transforms.rows(obj.matrix_world)
    size = max(1.0, *(abs(c) for c in translation), *(abs(s) for s in scale))
    error = max(abs(world[i][j] - expected[i][j]) for i in range(3) for j in range(4))
    if error > CHANNEL_TOLERANCE * size:
        raise JobError(
            f"{obj.name}: at frame {frame_label(frame)} Blender places it elsewhere than its location and "
            "rotation say (a driver or another rig on its transform?)"
        )


# ---------------------------------------------------------------- the body


def body_points(obj, scale):
    """The feature points in the body frame (the object's local frame,
    scaled by its scale) with their weights, and what they are, for
    messages."""
    if obj.type == "MESH":
        mesh = obj.data
        group = obj.vertex_groups.get(VERTEX_GROUP)
        if group is None:
            points = [tuple(v.co) for v in mesh.vertices]
            weights = [1.0] * len(points)
            what = f"the vertices of {obj.name}"
        else:
            points, weights = [], []
            for vertex in mesh.vertices:
                for element in vertex.groups:
                    if element.group == group.index and element.weight > 0.0:
                        points.append(tuple(vertex.co))
                        weights.append(float(element.weight))
            what = f"the vertex group {VERTEX_GROUP!r} of {obj.name}"
    elif obj.type == "EMPTY":
        # An empty's bounding box is a point; its drawn size is what it shows.
        r = obj.empty_display_size
        points = [(x, y, z) for x in (-r, r) for y in (-r, r) for z in (-r, r)]
        weights = [1.0] * 8
        what = f"the corners of the display size of {obj.name}"
    else:
        points = [tuple(corner) for corner in obj.bound_box]
        weights = [1.0] * 8
        what = f"the bounding-box corners of {obj.name}"
    if not points:
        raise JobError(f"{obj.name}: no feature points ({what} are empty)")
    points = [tuple(float(c) * s for c, s in zip(p, scale)) for p in points]
    return points, weights, what


def body_document(points, weights):
    if len(points) <= MAX_POINTS:
        return {"points": [list(p) for p in points], "weights": weights}
    mass = math.fsum(weights)
    barycenter = [math.fsum(w * p[i] for p, w in zip(points, weights)) / mass for i in range(3)]
    moment = [
        [
            math.fsum(w * (p[i] - barycenter[i]) * (p[j] - barycenter[j]) for p, w in zip(points, weights))
            for j in range(3)
        ]
        for i in range(3)
    ]
    return {"mass": mass, "barycenter": barycenter, "second_moment": moment}


# ---------------------------------------------------------------- settings


def energy_weights(energy, tension_weight):
    if energy == "E2":
        return {"e2": 1.0, "e1": 0.0}
    if energy == "E1":
        return {"e2": 0.0, "e1": 1.0}
    if energy == "TENSION":
        return {"e2": 1.0, "e1": tension_weight}
    # E3: once the service has it, its weights go here (see settings.ENERGIES).
    raise JobError(f"unknown energy {energy!r}")


def period_frames(settings, frames):
    if not settings.closed:
        return None
    if settings.period > 0.0:
        return float(settings.period)
    span = frames[-1] - frames[0]
    return span + span / (len(frames) - 1)


def sample_frames(first, last, per_frame):
    """Frames first, first + 1/per_frame, ... up to last, and last itself."""
    count = math.floor((last - first) * per_frame + 1e-9)
    frames = [first + k / per_frame for k in range(count + 1)]
    if last - frames[-1] > 1e-9:
        frames.append(last)
    return frames


# ---------------------------------------------------------------- the job


class Submission:
    """A job for one object, with what is needed to read its answer in
    frames: the keyed frames, the sample frames, the frame rate."""

    def __init__(self, obj_name, job, key_frames, frames, fps, body_what, closed, body_scale=(1.0, 1.0, 1.0)):
        self.obj_name = obj_name
        # The scale in the world (the object's and its parents'), which the
        # body's points carry.
        self.body_scale = body_scale
        self.job = job
        self.key_frames = key_frames
        self.frames = frames
        self.fps = fps
        self.body_what = body_what
        self.closed = closed

    def explain(self, problem):
        """A refused job's findings, each with its place in frames."""
        errors = problem.get("errors") or [{"pointer": "", "message": problem.get("detail", "")}]
        lines = [f"{self._place(e.get('pointer', ''))}: {e.get('message', '')}" for e in errors]
        if len(lines) > JOB_ERRORS_SHOWN:
            lines = lines[:JOB_ERRORS_SHOWN] + [f"... and {len(lines) - JOB_ERRORS_SHOWN} more"]
        return lines

    def explain_warnings(self, result):
        """The result's warnings (what the service normalized), placed in frames."""
        return [
            f"{self._place(w.get('pointer', ''))}: {w.get('message', '')}" for w in result.get("warnings", [])
        ]

    def _place(self, pointer):
        parts = pointer.split("/")[1:]
        if not parts:
            return f"{self.obj_name}'s job"
        head = parts[0]
        if head == "keys" and len(parts) > 1 and parts[1].isdigit() and int(parts[1]) < len(self.key_frames):
            return f"key at frame {frame_label(self.key_frames[int(parts[1])])} ({pointer})"
        if head == "samples" and len(parts) > 2 and parts[2].isdigit() and int(parts[2]) < len(self.frames):
            return f"sample at frame {frame_label(self.frames[int(parts[2])])} ({pointer})"
        if head == "body":
            return f"body, {self.body_what} ({pointer})"
        if head == "period":
            return f"period of {self.job['period'] * self.fps:g} frames ({pointer})"
        return f"{head} ({pointer})"


def scene_fps(scene):
    return scene.render.fps / scene.render.fps_base


def build(scene, obj, action, settings, energy=None, offset=(0.0, 0.0, 0.0)):
    """The job for `obj` keyed by `action` (assigned to it), with the
    scene's settings; `energy` overrides the settings' energy and `offset`
    moves every key (the compare operator's side-by-side copies)."""
    frames = keyed_frames(action, obj)
    if len(frames) < 2:
        raise JobError(f"{obj.name}: its location or rotation must be keyed at two frames or more")
    fps = scene_fps(scene)
    current = scene.frame_current + scene.frame_subframe
    try:
        poses, scale = world_key_poses(scene, obj, frames)
    finally:
        set_frame(scene, current)
    points, weights, what = body_points(obj, scale)

    keys = []
    previous = (1.0, 0.0, 0.0, 0.0)
    for frame, (rotation, translation) in zip(frames, poses):
        # Consecutive keys in one hemisphere, as the bake will write them.
        q = transforms.same_hemisphere(transforms.matrix_to_quaternion(rotation), previous)
        previous = q
        key = {
            "time": frame / fps,
            "rotation": dict(zip("wxyz", q)),
            "translation": [t + o for t, o in zip(translation, offset)],
        }
        if settings.fit == "APPROXIMATE":
            key["weight"] = settings.key_weight
        keys.append(key)

    job = {
        "body": body_document(points, weights),
        "keys": keys,
        "energy": energy_weights(energy or settings.energy, settings.tension_weight),
        "closed": settings.closed,
    }
    period = period_frames(settings, frames)
    last = frames[-1]
    if period is not None:
        job["period"] = period / fps
        last = frames[0] + period
    if settings.discretization == "STEPS":
        job["discretization"] = {"steps_per_interval": settings.steps}
    elif settings.discretization == "ACCURACY":
        job["discretization"] = {"accuracy": settings.accuracy}
    sampled = sample_frames(frames[0], last, settings.samples_per_frame)
    times = [f / fps for f in sampled]
    if period is not None:
        # The loop's end is t_first + period as the service computes it;
        # (first + period) / fps may round one ulp beyond it.
        times[-1] = keys[0]["time"] + job["period"]
    job["samples"] = {"times": times}
    return Submission(obj.name, job, frames, sampled, fps, what, settings.closed, scale)
