"""The service's samples written as an action: one key per sample on the
object's location and rotation channels (in its own rotation mode), set so
that its matrix_world at each sample's frame is the sample's pose; the keys'
other curves are copied unchanged.

The action that held the keys is kept, renamed `<object>_keys` (with a fake
user, so that saving the file keeps it without a user), and the baked one
records it and the job it came from, so that designing again starts from the
same keys.
"""

import json
import math

import bpy

from . import job as jobs
from . import transforms

JOB_PROPERTY = "motion_design_job"
KEYS_PROPERTY = "motion_design_keys"
COMPARE_PROPERTY = "motion_design_compare_of"


def keys_action(obj):
    """The action holding the object's keys: the assigned one, or, when
    that is an earlier bake, the keys it was baked from."""
    data = obj.animation_data
    action = data.action if data else None
    if action is not None and JOB_PROPERTY in action:
        source = bpy.data.actions.get(action.get(KEYS_PROPERTY, ""))
        if source is not None:
            return source
    return action


def sample_pose(sample):
    r = sample["rotation"]
    rotation = transforms.quaternion_to_matrix((r["w"], r["x"], r["y"], r["z"]))
    return rotation, tuple(float(c) for c in sample["translation"])


def _parents(scene, obj, frames):
    """The parent part of matrix_world at each frame (the parent may move),
    as (scale, pose)."""
    if obj.parent is None:
        return [(1.0, (transforms.IDENTITY, (0.0, 0.0, 0.0)))] * len(frames)
    current = scene.frame_current + scene.frame_subframe
    try:
        parents = []
        for frame in frames:
            jobs.set_frame(scene, frame)
            parents.append(jobs.parent_similarity(obj, frame))
        return parents
    finally:
        jobs.set_frame(scene, current)


def channel_values(scene, obj, frames, poses):
    """Per frame, (location, rotation values in the object's rotation mode),
    rotations kept continuous: quaternions in one hemisphere, Euler angles
    within half a turn of the frame before."""
    mode = obj.rotation_mode
    delta_location = tuple(obj.delta_location)
    if mode == "QUATERNION":
        delta = transforms.quaternion_to_matrix(tuple(obj.delta_rotation_quaternion))
        previous = tuple(obj.rotation_quaternion)
    elif mode == "AXIS_ANGLE":
        delta = transforms.IDENTITY
        angle, *axis = obj.rotation_axis_angle
        previous = transforms.axis_angle_to_quaternion(angle, axis)
        previous_axis = tuple(axis)
    else:
        delta = transforms.euler_to_matrix(tuple(obj.delta_rotation_euler), mode)
        previous = tuple(obj.rotation_euler)
    undo_delta = transforms.transpose(delta)

    values = []
    for (scale, parent), pose in zip(_parents(scene, obj, frames), poses):
        rotation, translation = transforms.compose(transforms.invert(parent), pose)
        location = tuple(t / scale - d for t, d in zip(translation, delta_location))
        rotation = transforms.matmul(undo_delta, rotation)
        if mode == "QUATERNION":
            previous = transforms.same_hemisphere(transforms.matrix_to_quaternion(rotation), previous)
            values.append((location, previous))
        elif mode == "AXIS_ANGLE":
            previous = transforms.same_hemisphere(transforms.matrix_to_quaternion(rotation), previous)
            angle, previous_axis = transforms.quaternion_to_axis_angle(previous, previous_axis)
            values.append((location, (angle, *previous_axis)))
        else:
            previous = transforms.matrix_to_euler(rotation, mode, near=previous)
            values.append((location, previous))
    return values


def _write_curves(action, path, frames, series, group):
    for index, column in enumerate(zip(*series)):
        fcurve = action.fcurves.new(path, index=index, action_group=group)
        points = fcurve.keyframe_points
        points.add(len(frames))
        points.foreach_set("co", [c for pair in zip(frames, column) for c in pair])
        # Straight between samples, as the glTF export is: no overshoot of
        # automatic Bezier handles between poses the service computed.
        for point in points:
            point.interpolation = "LINEAR"
        fcurve.update()


def _copy_other_curves(source, action, written):
    """The keys' other curves (scale, visibility, custom properties...),
    copied as they are, so that the bake changes only the motion."""
    for curve in source.fcurves:
        if curve.data_path in written:
            continue
        group = curve.group.name if curve.group else "Object Transforms"
        copy = action.fcurves.new(curve.data_path, index=curve.array_index, action_group=group)
        copy.extrapolation, copy.mute = curve.extrapolation, curve.mute
        copy.keyframe_points.add(len(curve.keyframe_points))
        for point, new in zip(curve.keyframe_points, copy.keyframe_points):
            for name in ("co", "handle_left", "handle_right"):
                setattr(new, name, getattr(point, name))
            for name in ("interpolation", "handle_left_type", "handle_right_type", "easing"):
                setattr(new, name, getattr(point, name))
        copy.update()


def bake(scene, obj, submission, samples, source):
    """Writes the samples onto obj as `<obj>_motion_design` and assigns it;
    `source` (the keys' action, or None) is kept as `<obj>_keys`."""
    frames = submission.frames
    if len(samples) != len(frames):
        raise jobs.JobError(f"the service answered {len(samples)} samples for {len(frames)} frames")
    for sample, frame in zip(samples, frames):
        if abs(sample["time"] * submission.fps - frame) > 1e-6:
            raise jobs.JobError(f"the service's sample at time {sample['time']} is not frame {frame}")
    values = channel_values(scene, obj, frames, [sample_pose(s) for s in samples])

    action = bpy.data.actions.new(f"{obj.name}_motion_design.new")
    group = "Object Transforms"
    _write_curves(action, "location", frames, [v[0] for v in values], group)
    _write_curves(action, jobs.rotation_path(obj), frames, [v[1] for v in values], group)
    if source is not None:
        _copy_other_curves(source, action, {"location", jobs.rotation_path(obj)})
    action[JOB_PROPERTY] = json.dumps(submission.job)

    data = obj.animation_data or obj.animation_data_create()
    replaced = data.action
    if source is not None:
        source.name = f"{obj.name}_keys"
        source.use_fake_user = True
        action[KEYS_PROPERTY] = source.name
    data.action = action
    # An earlier bake of the same keys is replaced, unless something else uses it.
    if replaced is not None and replaced != source and JOB_PROPERTY in replaced and replaced.users == 0:
        bpy.data.actions.remove(replaced)
    action.name = f"{obj.name}_motion_design"

    scene.frame_start = math.floor(frames[0])
    # A closed motion's last sample is its first pose again: playing the
    # range in a loop shows it once.
    end = math.ceil(frames[-1] - 1e-9) - (1 if submission.closed else 0)
    scene.frame_end = max(end, scene.frame_start)
    return action


def linked_duplicate(context, obj, suffix, world_scale):
    """A copy of obj sharing its data (a linked duplicate), without
    animation, parent or constraints, scaled as obj is in the world, in
    obj's collections; an earlier copy of the same name made by the compare
    operator is replaced."""
    name = f"{obj.name}_{suffix}"
    old = bpy.data.objects.get(name)
    if old is not None and old.get(COMPARE_PROPERTY) == obj.name:
        action = old.animation_data.action if old.animation_data else None
        bpy.data.objects.remove(old)
        if action is not None and action.users == 0:
            bpy.data.actions.remove(action)
    copy = obj.copy()
    copy.animation_data_clear()
    copy.parent = None
    copy.matrix_parent_inverse.identity()
    copy.scale = tuple(w / d for w, d in zip(world_scale, copy.delta_scale))
    for constraint in list(copy.constraints):
        copy.constraints.remove(constraint)
    copy.name = name
    copy[COMPARE_PROPERTY] = obj.name
    for collection in obj.users_collection:
        collection.objects.link(copy)
    if not obj.users_collection:
        context.scene.collection.objects.link(copy)
    return copy
