"""The panel: the scene's settings and the two operators, in the 3D
viewport's sidebar."""

import bpy


class MotionDesignPanel(bpy.types.Panel):
    bl_label = "Motion design"
    bl_idname = "VIEW3D_PT_motion_design"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Motion design"

    def draw(self, context):
        settings = context.scene.motion_design
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False

        server = layout.column(heading="Server")
        server.prop(settings, "server_url", text="URL")
        server.prop(settings, "token")

        energy = layout.column()
        energy.prop(settings, "energy")
        if settings.energy == "TENSION":
            energy.prop(settings, "tension_weight")

        loop = layout.column()
        loop.prop(settings, "closed")
        if settings.closed:
            loop.prop(settings, "period")

        keys = layout.column()
        keys.prop(settings, "fit")
        if settings.fit == "APPROXIMATE":
            keys.prop(settings, "key_weight")

        grid = layout.column()
        grid.prop(settings, "discretization")
        if settings.discretization == "STEPS":
            grid.prop(settings, "steps")
        elif settings.discretization == "ACCURACY":
            grid.prop(settings, "accuracy")
        grid.prop(settings, "samples_per_frame")

        layout.separator()
        layout.operator("motion_design.design", icon="IPO_EASE_IN_OUT")
        layout.operator("motion_design.compare", icon="MOD_ARRAY")
