"""Motion design: Blender's keys turned into energy-minimizing rigid-body
motions by a motion-design server (its HTTP/JSON API), baked as an action.

Registration only; see settings (the scene's settings), ui (the panel),
operators (design and compare), job (the job built from the scene), client
(HTTP), bake (the action written from the answer), transforms (rotations in
double precision).
"""

import bpy

from . import operators, settings, ui

bl_info = {
    "name": "Motion design",
    "author": "motion-design contributors",
    "version": (0, 1, 0),
    "blender": (3, 4, 0),
    "location": "3D Viewport > Sidebar > Motion design",
    "description": "Smooth energy-minimizing motions through an object's keys, from a motion-design server",
    "category": "Animation",
}

_classes = (
    settings.MotionDesignSettings,
    operators.DesignOperator,
    operators.CompareOperator,
    ui.MotionDesignPanel,
)


def register():
    for cls in _classes:
        bpy.utils.register_class(cls)
    bpy.types.Scene.motion_design = bpy.props.PointerProperty(type=settings.MotionDesignSettings)


def unregister():
    del bpy.types.Scene.motion_design
    for cls in reversed(_classes):
        bpy.utils.unregister_class(cls)
