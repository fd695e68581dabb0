"""The folder Build dataset hands to the CLI: the scene's meshes, its poses, and a manifest.

Layout of an export folder (what `scene2nerf run FOLDER` reads; keep it stable):

    FOLDER/scene2nerf_export.json   the manifest below
    FOLDER/scene.obj (+ scene.mtl)  or FOLDER/scene.glb: the meshes, written by Blender's own
                                    OBJ or glTF exporter, modifiers applied
    FOLDER/poses.json               the `blender` pose JSON: cameras and object boxes, in
                                    Blender's world frame (Z up), exactly as Blender stores them

The manifest says which files those are and which axis change the mesh exporter applied, so
the CLI can bring poses and meshes into one frame. `mesh_axes` holds the exporter's options
`forward_axis`/`up_axis` in lower case with a sign: the file axis that Blender's forward (+Y)
and up (+Z) were written to. Blender's defaults, forward -z and up y, map a Blender point
(x, y, z) to (x, z, -y) in the file; glTF always does that. Stage before: the Blender scene.
Stage after: `scene2nerf run` / `render`.
"""

import os

import bpy

from . import poses

MANIFEST_NAME = "scene2nerf_export.json"
MANIFEST_FORMAT = "scene2nerf-blender-export"
MANIFEST_VERSION = 1

MESH_FILES = {"OBJ": "scene.obj", "GLTF": "scene.glb"}

# Blender's exporter axis enums ('NEGATIVE_Z', 'Y', ...) as the CLI's --forward/--up spell them.
_AXIS_NAMES = {"X": "x", "Y": "y", "Z": "z", "NEGATIVE_X": "-x", "NEGATIVE_Y": "-y", "NEGATIVE_Z": "-z"}


def export_meshes(context, folder, mesh_format, objects, forward_axis="NEGATIVE_Z", up_axis="Y"):
    """Writes `objects` with Blender's own exporter into `folder`; returns (file name, axes).

    Only `objects` are written (the exporters' "selected only" mode on a temporary selection,
    restored afterwards). OBJ honours `forward_axis`/`up_axis`; glTF is always +Y up.
    """
    name = MESH_FILES[mesh_format]
    path = os.path.join(folder, name)
    view_layer = context.view_layer
    previous_selection = [o for o in view_layer.objects if o.select_get()]
    previous_active = view_layer.objects.active
    try:
        for o in previous_selection:
            o.select_set(False)
        for o in objects:
            o.select_set(True)
        if mesh_format == "OBJ":
            result = bpy.ops.wm.obj_export(
                filepath=path, export_selected_objects=True, apply_modifiers=True,
                export_materials=True, export_triangulated_mesh=True,
                forward_axis=forward_axis, up_axis=up_axis,
                export_animation=False,
            )
            axes = {"forward": _AXIS_NAMES[forward_axis], "up": _AXIS_NAMES[up_axis]}
        elif mesh_format == "GLTF":
            result = bpy.ops.export_scene.gltf(
                filepath=path, export_format="GLB", use_selection=True, export_apply=True,
                export_cameras=False, export_lights=False, export_animations=False,
                export_yup=True,
            )
            axes = {"forward": "-z", "up": "y"}
        else:
            raise ValueError(f"unknown mesh format {mesh_format!r}; expected OBJ or GLTF")
    finally:
        for o in objects:
            o.select_set(False)
        for o in previous_selection:
            o.select_set(True)
        view_layer.objects.active = previous_active
    if "FINISHED" not in result or not os.path.isfile(path):
        raise RuntimeError(f"Blender's {mesh_format} exporter did not write {path}")
    return name, axes


def export_folder(context, folder, mesh_format, cameras, geometry, target_name, target_objects,
                  forward_axis="NEGATIVE_Z", up_axis="Y"):
    """Exports meshes, poses and the manifest into `folder`; returns the manifest dict.

    `geometry` are the objects written as meshes and as boxes; `target_objects` (a subset) is
    the object the pipeline fits its cameras to, recorded as one box named `target_name` (the
    union of its parts when it has several) so `sweep --fit poses.json --object NAME` finds it.
    """
    os.makedirs(folder, exist_ok=True)
    if not geometry:
        raise RuntimeError("the scene has no mesh objects to export")
    mesh_name, axes = export_meshes(context, folder, mesh_format, geometry, forward_axis, up_axis)
    doc, skipped = poses.document(context, cameras, geometry)
    depsgraph = context.evaluated_depsgraph_get()
    names = {o["name"] for o in doc["objects"]}
    single = len(target_objects) == 1 and target_objects[0].name == target_name
    if not (single and target_name in names):
        # A union (an object with children, the selection, the scene) gets its own record,
        # under a name no object of the file has.
        name, n = target_name, 1
        while name in names:
            name, n = f"{target_name}.union{'' if n == 1 else n}", n + 1
        target = poses.union_record(name, target_objects, depsgraph)
        if target is None:
            raise RuntimeError(f"the object to fit, {target_name}, has no vertices")
        doc["objects"].append(target)
        target_name = name
    poses.write_json(os.path.join(folder, "poses.json"), doc)
    manifest = {
        "format": MANIFEST_FORMAT,
        "version": MANIFEST_VERSION,
        "scene": context.scene.name,
        "blender_version": bpy.app.version_string,
        "mesh": mesh_name,
        "mesh_format": mesh_format.lower(),
        "mesh_axes": axes,
        "poses": "poses.json",
        "object": target_name,
        "camera_count": len(doc["cameras"]),
        "skipped": skipped,
    }
    poses.write_json(os.path.join(folder, MANIFEST_NAME), manifest)
    return manifest
