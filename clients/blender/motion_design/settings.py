"""The settings of a motion-design job, stored on the scene (and so saved
with the .blend file, the bearer token too)."""

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, StringProperty

ENERGIES = [
    ("E2", "E2", "Smoothest: the analogue of the C2 cubic spline (least squared acceleration of the body)"),
    ("E1", "E1", "Free rigid-body motions between the keys (least squared velocity)"),
    ("TENSION", "Tension", "E2 plus a weight of E1: a spline in tension, between the two"),
    # E3: the service has no E3 term yet. Once its job takes an "e3" weight,
    # add ("E3", "E3", "..."), here and its weights in job.energy_weights().
]


class MotionDesignSettings(bpy.types.PropertyGroup):
    server_url: StringProperty(
        name="Server",
        description="URL of the motion-design server",
        default="http://127.0.0.1:8080",
    )
    token: StringProperty(
        name="Token",
        description="Bearer token, if the server asks for one (--api-token); saved with the file",
        subtype="PASSWORD",
    )
    energy: EnumProperty(name="Energy", items=ENERGIES, default="E2")
    tension_weight: FloatProperty(
        name="E1 weight",
        description="Weight of E1 beside E2 (weight 1); times are in seconds",
        default=1.0,
        min=0.0,
        soft_max=100.0,
    )
    closed: BoolProperty(
        name="Closed",
        description="A cyclic motion: it returns to the first key one period after it",
        default=False,
    )
    period: FloatProperty(
        name="Period",
        description="Frames from the first key until the motion returns to it; "
        "0: the keys' span plus their mean spacing",
        default=0.0,
        min=0.0,
    )
    fit: EnumProperty(
        name="Keys",
        items=[
            ("INTERPOLATE", "Interpolate", "The motion passes through every key"),
            ("APPROXIMATE", "Approximate", "The motion passes near the keys, pulled by a weight"),
        ],
        default="INTERPOLATE",
    )
    key_weight: FloatProperty(
        name="Weight",
        description="How strongly the approximated keys pull (larger: closer to the keys)",
        default=100.0,
        min=1e-6,
    )
    discretization: EnumProperty(
        name="Discretization",
        items=[
            ("DEFAULT", "Service default", "The service's own grid (32 steps between keys)"),
            ("STEPS", "Steps", "Grid steps between consecutive keys"),
            ("ACCURACY", "Accuracy", "The relative accuracy of the energy; the service picks the grid"),
        ],
        default="DEFAULT",
    )
    steps: IntProperty(name="Steps", description="Grid steps between consecutive keys", default=32, min=1)
    accuracy: FloatProperty(
        name="Accuracy",
        description="Relative accuracy of the energy (1e-14 to 1)",
        default=1e-6,
        min=1e-14,
        max=1.0,
        precision=8,
    )
    samples_per_frame: IntProperty(
        name="Samples per frame",
        description="Baked keys per frame (more than one keys subframes, for motion blur)",
        default=1,
        min=1,
        max=100,
    )
