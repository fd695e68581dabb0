"""The "scene2nerf" tab of the 3D view's sidebar (N panel): the three buttons and their options.

It only draws: the options live in `scene.scene2nerf` (properties.py) and the work in the
operators. Headless Blender registers panels but never draws them.
"""

import bpy

from . import operators


class VIEW3D_PT_scene2nerf(bpy.types.Panel):
    bl_label = "scene2nerf"
    bl_idname = "VIEW3D_PT_scene2nerf"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "scene2nerf"

    def draw(self, context):
        layout = self.layout
        settings = context.scene.scene2nerf

        box = layout.box()
        box.label(text="Poses", icon="CAMERA_DATA")
        row = box.row(align=True)
        row.operator("scene2nerf.export_poses", icon="EXPORT")
        row.operator("scene2nerf.import_poses", icon="IMPORT")

        box = layout.box()
        box.label(text="Sweep", icon="CON_CAMERASOLVER")
        sweep = settings.sweep
        col = box.column(align=True)
        col.prop(sweep, "target")
        col.prop(sweep, "count")
        col.prop(sweep, "pattern")
        col.prop(sweep, "start_angle")
        col.prop(sweep, "end_angle")
        col.prop(sweep, "elevation")
        if sweep.pattern in {"SPIRAL", "HEMISPHERE", "RANDOM"}:
            col.prop(sweep, "elevation_end")
        if sweep.pattern == "RANDOM":
            col.prop(sweep, "seed")
        col.prop(sweep, "margin")
        col.prop(sweep, "fov")
        col.prop(sweep, "collection_name")
        col.prop(sweep, "replace")
        box.operator("scene2nerf.sweep", icon="OUTLINER_OB_CAMERA")

        box = layout.box()
        box.label(text="Dataset", icon="RENDER_RESULT")
        ds = settings.dataset
        col = box.column(align=True)
        col.prop(ds, "output_dir")
        col.prop(ds, "mesh_format")
        col.prop(ds, "target")
        col.prop(ds, "mode")
        if ds.mode == "RUN":
            col.prop(ds, "quick")
        else:
            col.prop(ds, "cameras")
            col.prop(ds, "spp")
            col.prop(ds, "export_format")
        col.prop(ds, "extra_args")
        job = operators._running["job"]
        if job is None:
            box.operator("scene2nerf.build_dataset", icon="PLAY")
        else:
            box.label(text=job.status())
            box.operator("scene2nerf.cancel_build", icon="CANCEL")


CLASSES = (VIEW3D_PT_scene2nerf,)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)


def unregister():
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
