"""What the Blender tests share: their arguments, the add-on's installation
from its zip, the service's own answer to a job (POST /v1/motions, not the
add-on's client), pose comparisons and the checks' report.

Run inside Blender by tests/blender/run.sh:
    blender -b --factory-startup --python-exit-code 1 --python tests/blender/TEST.py -- URL ZIP TOKEN
(the server's bearer token)
"""

import json
import math
import sys
import urllib.request

import bpy
import scenes
from mathutils import Matrix, Quaternion, Vector

# Blender keeps fcurve values and matrix_world in single precision (float32,
# 24-bit mantissa, 6e-8 relative). A pose read back through them is off by a
# few units of that, scaled by the translation's size and by the products
# Blender forms (parent @ parent inverse @ basis): measured below 1e-6 here.
# 1e-5 of the pose's size leaves room for that and still fails any real
# mismatch (one frame of the motion off moves it by 1e-2 or more).
TOLERANCE = 1e-5
# The server's bearer token (start() reads it).
token = ""


def arguments():
    url, zip_path, token = sys.argv[sys.argv.index("--") + 1 :][:3]
    return url, zip_path, token


def start(name):
    """The test's server URL, its checks, and an empty scene whose add-on
    settings point at the server (the add-on installed from the zip)."""
    global token
    url, zip_path, token = arguments()
    install_addon(zip_path)
    scene = scenes.empty_scene()
    scene.motion_design.server_url = url
    scene.motion_design.token = token
    return url, Checks(name), scene


def install_addon(zip_path):
    bpy.ops.preferences.addon_install(filepath=zip_path, overwrite=True)
    bpy.ops.preferences.addon_enable(module="motion_design")


def service(url, path, document=None):
    """The server's JSON answer at path (POST when there is a document)."""
    headers = {"Authorization": f"Bearer {token}"}
    data = None
    if document is not None:
        headers["Content-Type"] = "application/json"
        data = json.dumps(document).encode()
    request = urllib.request.Request(url + path, data=data, headers=headers)
    with urllib.request.urlopen(request, timeout=60) as response:
        return json.load(response)


def solve_now(url, job):
    """The service's answer to the job, straight from POST /v1/motions."""
    return service(url, "/v1/motions", job)


def set_frame(frame):
    whole = math.floor(frame)
    bpy.context.scene.frame_set(whole, subframe=frame - whole)


def world_scale(obj):
    """The object's scale in the world (its own and its parents'), from the
    matrix Blender evaluates."""
    return tuple(obj.matrix_world.to_scale())


def sample_matrix(sample, scale):
    """The world matrix an object of this scale has at the sample's pose."""
    r = sample["rotation"]
    rotation = Quaternion((r["w"], r["x"], r["y"], r["z"])).to_matrix().to_4x4()
    return Matrix.Translation(Vector(sample["translation"])) @ rotation @ Matrix.Diagonal((*scale, 1.0))


def difference(actual, expected):
    """The largest entry of actual - expected, relative to the translation's size."""
    size = max(1.0, *(abs(expected[i][3]) for i in range(3)))
    return max(abs(actual[i][j] - expected[i][j]) for i in range(4) for j in range(4)) / size


class Checks:
    """Every check prints one line; the script's exit status is 1 if any failed."""

    def __init__(self, name):
        self.name = name
        self.failed = 0
        self.passed = 0

    def check(self, ok, message):
        if ok:
            self.passed += 1
        else:
            self.failed += 1
        print(f"blender-test: {self.name}: {'ok' if ok else 'FAILED'}: {message}")
        sys.stdout.flush()

    def finish(self):
        print(
            f"blender-test: {self.name}: {self.passed} passed, {self.failed} failed "
            f"(Blender {bpy.app.version_string})"
        )
        sys.stdout.flush()
        # Blender's exit status is 0 after a script ends unless told otherwise.
        sys.exit(1 if self.failed else 0)
