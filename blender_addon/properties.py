"""The options the panel shows and the operators take, and the add-on preferences.

Each option is declared once here and attached both to the scene (`scene.scene2nerf`, what the
sidebar panel edits and the .blend file keeps) and to the operator that uses it. An operator
called from a script with an explicit property uses that value; otherwise it takes the
scene's (see `option`), so the button and `bpy.ops.scene2nerf.*(...)` behave the same.
Angles are in degrees, as `scene2nerf sweep` takes them.
"""

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, StringProperty

from . import cli

TARGET_ITEMS = [
    ("ACTIVE", "Active object", "The active object and everything parented under it"),
    ("SELECTED", "Selected objects", "The union of the selected objects' geometry"),
    ("SCENE", "Whole scene", "Every object with geometry that renders"),
]


def sweep_properties():
    """Fresh property definitions for the Sweep options (Blender needs one set per class)."""
    return {
        "count": IntProperty(name="Cameras", description="How many cameras to place", default=100, min=1, max=100000),
        "pattern": EnumProperty(
            name="Pattern",
            items=[(p.upper(), p.capitalize(), f"scene2nerf sweep --pattern {p}") for p in cli.SWEEP_PATTERNS],
            default="RING",
        ),
        "start_angle": FloatProperty(name="Start angle", description="Azimuth of the first camera, degrees", default=0.0),
        "end_angle": FloatProperty(name="End angle", description="End of the azimuth range, degrees", default=360.0),
        "elevation": FloatProperty(
            name="Elevation", description="Camera elevation above the object's centre (the start of a spiral, the lowest of a hemisphere or random band), degrees",
            default=30.0, min=-90.0, max=90.0,
        ),
        "elevation_end": FloatProperty(
            name="Elevation end", description="Final elevation of a spiral, highest of a hemisphere or random band, degrees", default=60.0, min=-90.0, max=90.0,
        ),
        "margin": FloatProperty(
            name="Margin", description="Room around the object in the frame (1.1 leaves 10 %)",
            default=1.1, min=0.01, soft_min=1.0, soft_max=3.0,
        ),
        "fov": FloatProperty(
            name="Field of view", description="Field of view the object is fitted to, degrees (0: the CLI's default)",
            default=0.0, min=0.0, max=179.0,
        ),
        "seed": IntProperty(name="Seed", description="Seed of the random pattern", default=0, min=0),
        "target": EnumProperty(name="Fit", items=TARGET_ITEMS, default="ACTIVE"),
        "collection_name": StringProperty(
            name="Collection", description="Collection the cameras are created in", default="scene2nerf sweep",
        ),
        "replace": BoolProperty(
            name="Replace", description="Delete the cameras of an earlier sweep in the same collection", default=True,
        ),
    }


def dataset_properties():
    """Fresh property definitions for the Build dataset options."""
    return {
        "output_dir": StringProperty(
            name="Output folder", description="Folder of the dataset (empty: the preferences' output folder)",
            default="", subtype="DIR_PATH",
        ),
        "mesh_format": EnumProperty(
            name="Mesh format",
            items=[("OBJ", "OBJ", "Blender's OBJ exporter (with .mtl)"), ("GLTF", "glTF", "Blender's glTF exporter (.glb)")],
            default="OBJ",
        ),
        "mode": EnumProperty(
            name="Pipeline",
            items=[
                ("RUN", "Run everything", "scene2nerf run: sweep, render, separate, train, evaluate, report"),
                ("STAGES", "Render + separate + export", "Render the scene's cameras, separate, export a dataset"),
            ],
            default="RUN",
        ),
        "quick": BoolProperty(name="Quick", description="scene2nerf run --quick: a small preset", default=False),
        "export_format": EnumProperty(
            name="Dataset format",
            items=[(f, f, f"scene2nerf export --format {f}") for f in cli.EXPORT_FORMATS],
            default="nerf-synthetic",
        ),
        "cameras": EnumProperty(
            name="Cameras",
            items=[("ALL", "All cameras", "Every camera of the scene"), ("SELECTED", "Selected cameras", "")],
            default="ALL",
        ),
        "target": EnumProperty(name="Object", items=TARGET_ITEMS, default="ACTIVE"),
        "spp": IntProperty(name="Samples", description="Samples per pixel for render (0: the CLI's default)", default=0, min=0),
        "extra_args": StringProperty(
            name="Extra arguments", description="Appended to every scene2nerf command, as in a shell", default="",
        ),
    }


def option(operator, settings, name):
    """`name` from the operator if the caller set it, else from the scene settings."""
    if operator.properties.is_property_set(name):
        return getattr(operator, name)
    return getattr(settings, name)


def with_properties(cls, props):
    """Adds `props` to the class's annotations (how Blender declares properties)."""
    annotations = dict(getattr(cls, "__annotations__", {}))
    annotations.update(props)
    cls.__annotations__ = annotations
    return cls


class SweepSettings(bpy.types.PropertyGroup):
    pass


class DatasetSettings(bpy.types.PropertyGroup):
    pass


with_properties(SweepSettings, sweep_properties())
with_properties(DatasetSettings, dataset_properties())


class Settings(bpy.types.PropertyGroup):
    sweep: bpy.props.PointerProperty(type=SweepSettings)
    dataset: bpy.props.PointerProperty(type=DatasetSettings)


class Preferences(bpy.types.AddonPreferences):
    # The add-on's package name: `scene2nerf` as a legacy add-on, `bl_ext.<repo>.scene2nerf`
    # as an extension; Blender finds the preferences by it either way.
    bl_idname = __package__

    binary_path: StringProperty(
        name="scene2nerf binary",
        description="Path of the scene2nerf executable (empty: found on PATH)",
        default="",
        subtype="FILE_PATH",
    )
    output_dir: StringProperty(
        name="Output folder",
        description="Where datasets are built (empty: a scene2nerf folder next to the .blend file, "
        "or the temporary folder for unsaved files)",
        default="",
        subtype="DIR_PATH",
    )
    open_output: BoolProperty(
        name="Open the output folder when done", default=True,
    )

    def draw(self, context):
        layout = self.layout
        layout.prop(self, "binary_path")
        try:
            layout.label(text=f"Using: {cli.find_binary(bpy.path.abspath(self.binary_path))}", icon="CHECKMARK")
        except cli.CliError as e:
            layout.label(text=str(e), icon="ERROR")
        layout.prop(self, "output_dir")
        layout.prop(self, "open_output")


def preferences(context):
    """The add-on's preferences."""
    return context.preferences.addons[__package__].preferences


CLASSES = (SweepSettings, DatasetSettings, Settings, Preferences)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.Scene.scene2nerf = bpy.props.PointerProperty(type=Settings)


def unregister():
    del bpy.types.Scene.scene2nerf
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
