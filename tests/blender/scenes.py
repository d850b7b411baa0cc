"""The scenes the Blender tests key: small meshes in every rotation mode,
with a moving parent, a vertex group, scale and delta transforms, so that
each conversion between Blender's channels and world poses is exercised."""

import bpy
from mathutils import Matrix

# A box with unequal sides: its second moment has three distinct axes.
BOX = [(x, y, z) for x in (-0.6, 0.6) for y in (-0.35, 0.35) for z in (-0.2, 0.2)]
BOX_FACES = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]


def empty_scene():
    for obj in list(bpy.data.objects):
        bpy.data.objects.remove(obj)
    for action in list(bpy.data.actions):
        bpy.data.actions.remove(action)
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = 24, 1.0
    scene.frame_start, scene.frame_end = 1, 250
    return scene


def mesh_object(name, vertices, faces=()):
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(vertices, [], list(faces))
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def key(obj, frame, location=None, rotation=None):
    """Keys location and/or the rotation channel of obj's rotation mode."""
    if location is not None:
        obj.location = location
        obj.keyframe_insert("location", frame=frame)
    if rotation is not None:
        path = {"QUATERNION": "rotation_quaternion", "AXIS_ANGLE": "rotation_axis_angle"}.get(
            obj.rotation_mode, "rotation_euler"
        )
        setattr(obj, path, rotation)
        obj.keyframe_insert(path, frame=frame)


def activate(obj):
    for other in bpy.context.selected_objects:
        other.select_set(False)
    obj.select_set(True)
    bpy.context.view_layer.objects.active = obj


# The parent's even scale: the body's size in the world, not its motion.
RIG_SCALE = 1.5


def open_euler_with_parent():
    """Euler YXZ with a delta rotation, scaled, under a parent that moves,
    turns and scales, with a parent inverse (a Ctrl-P at another frame would
    leave one): keyed at 5 frames, location and rotation."""
    rig = bpy.data.objects.new("Rig", None)
    bpy.context.scene.collection.objects.link(rig)
    rig.rotation_euler = (0.2, 0.0, 0.7)
    rig.scale = (RIG_SCALE,) * 3
    rig.location = (0.5, -1.0, 0.2)
    rig.keyframe_insert("location", frame=1)
    rig.location = (1.5, -0.5, 0.2)
    rig.keyframe_insert("location", frame=60)
    bpy.context.scene.frame_set(1)

    obj = mesh_object("Open", BOX, BOX_FACES)
    obj.parent = rig
    # The inverse of the parent's turn and shift but not of its scale, so
    # that the parent's scale reaches the world matrix.
    obj.matrix_parent_inverse = (rig.matrix_world @ Matrix.Diagonal((1 / RIG_SCALE,) * 3 + (1.0,))).inverted()
    obj.rotation_mode = "YXZ"
    obj.delta_rotation_euler = (0.1, 0.0, -0.2)
    obj.scale = (1.0, 0.5, 2.0)
    for frame, location, rotation in [
        (1, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
        (13, (1.0, 0.5, 0.2), (0.3, -0.4, 1.2)),
        (30, (2.0, 1.5, -0.3), (1.0, 0.2, 2.6)),
        (41, (2.5, 0.5, 0.4), (0.4, 0.9, 3.9)),
        (60, (3.5, 0.0, 0.0), (-0.2, 0.3, 5.0)),
    ]:
        key(obj, frame, location, rotation)
    # Something else animated, which the bake must keep: a custom property.
    for frame, glow in [(1, 0.0), (25, 0.8), (60, 0.3)]:
        obj["glow"] = glow
        obj.keyframe_insert('["glow"]', frame=frame)
    return obj, [1, 13, 30, 41, 60]


def closed_quaternion_sphere():
    """Quaternion mode with a delta rotation, a dense mesh (sent as its mass
    distribution), location and rotation keyed at different frames."""
    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=5, radius=0.5)
    obj = bpy.context.active_object
    obj.name = "Closed"
    obj.scale = (1.5, 1.0, 0.6)
    obj.rotation_mode = "QUATERNION"
    obj.delta_rotation_quaternion = (0.98, 0.1, -0.1, 0.14)
    for frame, location in [(1, (0, 0, 0)), (20, (1, 1, 0)), (40, (0, 2, 0.5)), (60, (-1, 1, 0))]:
        key(obj, frame, location=location)
    for frame, rotation in [(1, (1, 0, 0, 0)), (30, (0.3, 0.1, -0.4, 0.86)), (60, (-0.5, 0.5, 0.5, 0.5))]:
        key(obj, frame, rotation=rotation)
    return obj, [1, 20, 30, 40, 60]


# Blender keeps vertex-group weights in [0, 1].
GROUP = {0: 0.25, 3: 1.0, 5: 0.5, 6: 0.75}


def axis_angle_with_group():
    """Axis-angle mode, a vertex group `motion_design` weighting four of the
    box's vertices, a delta location: keyed at 4 frames."""
    obj = mesh_object("Axis", BOX, BOX_FACES)
    group = obj.vertex_groups.new(name="motion_design")
    for index, weight in GROUP.items():
        group.add([index], weight, "REPLACE")
    obj.rotation_mode = "AXIS_ANGLE"
    obj.delta_location = (0.1, 0.2, 0.3)
    for frame, location, rotation in [
        (10, (0, 0, 0), (0.0, 0.0, 0.0, 1.0)),
        (22, (1, 0, 1), (1.2, 0.0, 1.0, 0.0)),
        (34, (2, 1, 1), (2.5, 1.0, 1.0, 0.0)),
        (46, (2, 2, 0), (0.5, 0.0, 0.0, 1.0)),
    ]:
        key(obj, frame, location, rotation)
    return obj, [10, 22, 34, 46]


def held_by_a_bone():
    """A prop parented to the bone of an armature whose pose turns between
    the keys (a prop in a hand), keyed in Euler XZY at 4 frames."""
    armature = bpy.data.armatures.new("Arm")
    rig = bpy.data.objects.new("Arm", armature)
    bpy.context.scene.collection.objects.link(rig)
    rig.location = (0.0, 1.0, 0.5)
    activate(rig)
    bpy.ops.object.mode_set(mode="EDIT")
    bone = armature.edit_bones.new("hand")
    bone.head, bone.tail = (0.0, 0.0, 0.0), (0.0, 0.0, 1.0)
    bpy.ops.object.mode_set(mode="OBJECT")
    hand = rig.pose.bones["hand"]
    hand.rotation_mode = "XYZ"
    for frame, angle in [(1, 0.0), (40, 0.8)]:
        hand.rotation_euler = (angle, 0.0, angle / 2)
        hand.keyframe_insert("rotation_euler", frame=frame)

    obj = mesh_object("Prop", BOX, BOX_FACES)
    obj.parent, obj.parent_type, obj.parent_bone = rig, "BONE", "hand"
    obj.rotation_mode = "XZY"
    for frame, location, rotation in [
        (1, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
        (12, (0.5, 0.2, 0.0), (0.4, 0.3, -0.2)),
        (25, (1.0, 0.0, 0.3), (1.1, -0.5, 0.4)),
        (40, (1.5, -0.4, 0.0), (1.6, 0.2, 1.0)),
    ]:
        key(obj, frame, location, rotation)
    return obj, [1, 12, 25, 40]
