"""scene2nerf for Blender: export poses, sweep cameras around an object, build a dataset.

The add-on extracts and the `scene2nerf` binary converts (STYLE.md, the mitsuba-blender
model): Blender code writes raw `matrix_world`, camera intrinsics and render settings to the
`blender` pose JSON, and every convention -- projection, axes, fitting a sweep to an object --
is computed by the CLI, which this add-on calls. Installs as a Blender 4.2+ extension
(blender_manifest.toml) or as a legacy add-on (bl_info). Modules: `poses` (Blender <-> JSON),
`cli` (finding and running the binary), `dataset` (the export folder), `properties`
(options and preferences), `operators`, `panel`.
"""

bl_info = {
    "name": "scene2nerf",
    "author": "scene2nerf developers",
    "version": (0, 1, 0),
    "blender": (4, 2, 0),
    "location": "3D Viewport > Sidebar > scene2nerf",
    "description": "Camera sweeps and transient NeRF datasets from a Blender scene, through the scene2nerf CLI",
    "category": "Import-Export",
}

if "bpy" in locals():
    # Blender's "Reload Scripts": re-import the submodules so edits take effect.
    import importlib

    for _module in (cli, poses, dataset, properties, operators, panel):  # noqa: F821
        importlib.reload(_module)

import bpy  # noqa: E402,F401

from . import cli, dataset, operators, panel, poses, properties  # noqa: E402,F401

_MODULES = (properties, operators, panel)


def register():
    for module in _MODULES:
        module.register()


def unregister():
    for module in reversed(_MODULES):
        module.unregister()
