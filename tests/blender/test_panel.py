"""The add-on as installed from its zip: bl_info, the sidebar panel (drawn
through a stand-in layout, since background Blender draws nothing), the
settings' defaults, and the operators it offers."""

import os
import sys

import addon_utils
import bpy

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import support  # noqa: E402

url, checks, scene = support.start("panel")

module = next(m for m in addon_utils.modules() if m.__name__ == "motion_design")
info = addon_utils.module_bl_info(module)
checks.check(
    info["name"] == "Motion design"
    and tuple(info["blender"]) >= (3, 4, 0)
    and info["category"] == "Animation",
    f"bl_info: {info['name']!r}, Blender {info['blender']}, {info['category']}",
)

panel = bpy.types.VIEW3D_PT_motion_design
checks.check(
    (panel.bl_space_type, panel.bl_region_type, panel.bl_category) == ("VIEW_3D", "UI", "Motion design"),
    "the panel is in the 3D viewport's sidebar, tab Motion design",
)


class Layout:
    """Records what the panel draws; any layout call returns a layout."""

    def __init__(self, drawn):
        self.drawn = drawn

    def prop(self, data, name, **_):
        self.drawn.append(("prop", data, name))

    def operator(self, name, **_):
        self.drawn.append(("operator", None, name))

    def __getattr__(self, name):
        return lambda *args, **kwargs: Layout(self.drawn)


settings = scene.motion_design
defaults = {
    "server_url": "http://127.0.0.1:8080",
    "token": "",
    "energy": "E2",
    "closed": False,
    "fit": "INTERPOLATE",
    "discretization": "DEFAULT",
    "samples_per_frame": 1,
}
fresh = bpy.data.scenes.new("fresh").motion_design
checks.check(
    all(getattr(fresh, k) == v for k, v in defaults.items()),
    f"defaults: { ({k: getattr(fresh, k) for k in defaults}) }",
)

# Every branch of the panel: each choice that shows more settings.
shown = set()
operators = set()
for energy, closed, fit, grid in [
    ("E2", False, "INTERPOLATE", "DEFAULT"),
    ("TENSION", True, "APPROXIMATE", "STEPS"),
]:
    for grid_choice in (grid, "ACCURACY"):
        settings.energy, settings.closed, settings.fit, settings.discretization = (
            energy,
            closed,
            fit,
            grid_choice,
        )
        drawn = []
        context = type("Context", (), {"scene": scene})()
        panel.draw(type("Panel", (), {"layout": Layout(drawn)})(), context)
        shown.update(name for kind, data, name in drawn if kind == "prop")
        operators.update(name for kind, _, name in drawn if kind == "operator")
properties = set(settings.bl_rna.properties.keys()) - {"rna_type", "name"}
checks.check(shown == properties, f"the panel shows every setting: missing {properties - shown}")
checks.check(
    operators == {"motion_design.design", "motion_design.compare"}
    and all(hasattr(bpy.ops.motion_design, name.split(".")[1]) for name in operators),
    f"the panel offers the operators {sorted(operators)}",
)
checks.check(
    {"REGISTER", "UNDO"} <= set(bpy.types.MOTION_DESIGN_OT_design.bl_options),
    "design registers an undo step",
)

checks.finish()
