"""Builds the add-on's installable zip: the package motion_design/ at the
zip's top level, as Blender's "Install..." (bpy.ops.preferences.addon_install)
expects it.

    python3 clients/blender/build.py [OUT.zip]   (default: target/blender/motion_design.zip)
"""

import pathlib
import sys
import zipfile

HERE = pathlib.Path(__file__).resolve().parent
PACKAGE = HERE / "motion_design"


def build(out):
    out.parent.mkdir(parents=True, exist_ok=True)
    sources = sorted(PACKAGE.glob("*.py"))
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as archive:
        for source in sources:
            archive.write(source, f"motion_design/{source.name}")
    return sources


if __name__ == "__main__":
    out = pathlib.Path(
        sys.argv[1] if len(sys.argv) > 1 else HERE.parent.parent / "target/blender/motion_design.zip"
    )
    sources = build(out)
    print(f"{out}: {len(sources)} files")
