"""The add-on's operators: Export poses, Import poses, Sweep, Build dataset (and its Cancel).

Each button runs one operator. From a script (or headless Blender) they run in EXEC mode and
block until done; from the UI, Build dataset runs its commands in a background process polled
by a window timer, so Blender never freezes. Errors -- from Blender's exporters or from the
CLI's `error: ...` line -- become operator reports (in scripts, a RuntimeError). Stage before:
the scene. Stage after: the files `poses` and `cli` write.
"""

import json
import os
import shlex
import tempfile

import bpy
import numpy as np
from bpy.props import BoolProperty, EnumProperty, StringProperty
from bpy_extras.io_utils import ExportHelper, ImportHelper

from . import cli, dataset, poses, properties


def _binary(context):
    prefs = properties.preferences(context)
    return cli.find_binary(bpy.path.abspath(prefs.binary_path) if prefs.binary_path else "")


def _target_objects(context, target):
    """(name, objects) of what a sweep or dataset fits its cameras to; raises ValueError."""
    if target == "ACTIVE":
        obj = context.view_layer.objects.active
        if obj is None:
            raise ValueError("no active object: select the object to fit the cameras to")
        objects = poses.descendants_with_geometry(obj)
        if not objects:
            raise ValueError(f"the active object {obj.name} has no geometry (nor any child with some)")
        return obj.name, objects
    if target == "SELECTED":
        objects = poses.geometry_objects(context.selected_objects)
        if not objects:
            raise ValueError("no selected object has geometry")
        return "selection", objects
    objects = poses.geometry_objects(context.scene.objects)
    if not objects:
        raise ValueError("the scene has no object with geometry")
    return "scene", objects


def _f32(value):
    """A float property's value as the decimal the user typed: Blender stores float32, and the
    shortest decimal that round-trips float32 (1.1, not 1.100000023841858) is what they meant."""
    return float(str(np.float32(value)))


def _effective_resolution(scene):
    """The rendered image size in pixels (resolution times percentage), as Blender renders it."""
    r = scene.render
    return (max(1, r.resolution_x * r.resolution_percentage // 100),
            max(1, r.resolution_y * r.resolution_percentage // 100))


def _aspect_mismatch(scene, records):
    """A warning if the CLI's cameras were framed for another image shape than the scene's.

    Render settings are the scene's, not the camera's, in Blender: cameras framed for another
    aspect ratio (or pixel aspect) would not frame the object as the CLI computed.
    """
    r = scene.render
    scene_aspect = (r.resolution_x * r.pixel_aspect_x) / (r.resolution_y * r.pixel_aspect_y)
    for record in records:
        rr = record.get("render") or {}
        try:
            aspect = (rr["resolution_x"] * rr.get("pixel_aspect_x", 1.0)) / (rr["resolution_y"] * rr.get("pixel_aspect_y", 1.0))
        except (KeyError, TypeError, ZeroDivisionError):
            continue
        if abs(aspect / scene_aspect - 1) > 1e-6:
            return (f"camera {record.get('name')} was framed for an image aspect of {aspect:.6g}, the scene "
                    f"renders {scene_aspect:.6g}: the object will not be framed as computed")
    return None



def _cameras_from_cli(operator, argv, cwd, out_json):
    """Runs a CLI command that writes blender pose JSON to `out_json` and reads its cameras;
    on failure reports the CLI's error on `operator` and returns None."""
    try:
        cli.run_checked(argv, cwd=cwd, timeout=600)
        return poses.read_cameras(out_json)
    except (cli.CliError, poses.PoseFormatError) as e:
        operator.report({"ERROR"}, str(e))
        return None

class SCENE2NERF_OT_export_poses(bpy.types.Operator, ExportHelper):
    """Write the scene's cameras and the world boxes of its objects as scene2nerf's blender JSON"""

    bl_idname = "scene2nerf.export_poses"
    bl_label = "Export poses"
    bl_options = {"REGISTER"}

    filename_ext = ".json"
    filter_glob: StringProperty(default="*.json", options={"HIDDEN"})
    selection: EnumProperty(
        name="Cameras",
        items=[("ALL", "All cameras", "Every camera of the scene"),
               ("SELECTED", "Selected", "Only the selected cameras and objects")],
        default="ALL",
    )
    include_objects: BoolProperty(
        name="Object boxes", description="Also write the world bounding boxes of mesh objects", default=True,
    )
    frame_range: BoolProperty(
        name="Frame range", description="One camera record a frame of the scene's frame range (animated cameras)",
        default=False,
    )

    def execute(self, context):
        scene = context.scene
        pool = context.selected_objects if self.selection == "SELECTED" else scene.objects
        cameras = [o for o in pool if o.type == "CAMERA"]
        objects = poses.geometry_objects(pool) if self.include_objects else []
        if not cameras and not objects:
            self.report({"ERROR"}, "nothing to export: no camera and no mesh object"
                        + (" selected" if self.selection == "SELECTED" else ""))
            return {"CANCELLED"}
        frames = range(scene.frame_start, scene.frame_end + 1, scene.frame_step) if self.frame_range else None
        doc, skipped = poses.document(context, cameras, objects, frames)
        try:
            poses.write_json(self.filepath, doc)
        except OSError as e:
            self.report({"ERROR"}, f"cannot write {self.filepath}: {e.strerror or e}")
            return {"CANCELLED"}
        for s in skipped:
            self.report({"WARNING"}, f"skipped {s}")
        self.report({"INFO"}, f"wrote {len(doc['cameras'])} cameras and {len(doc['objects'])} objects to {self.filepath}")
        return {"FINISHED"}


class SCENE2NERF_OT_import_poses(bpy.types.Operator, ImportHelper):
    """Create cameras from any pose file (blender JSON, Mitsuba, transforms.json) via `scene2nerf convert`"""

    bl_idname = "scene2nerf.import_poses"
    bl_label = "Import poses"
    bl_options = {"REGISTER", "UNDO"}

    filter_glob: StringProperty(default="*.json;*.xml;*.txt;*.csv", options={"HIDDEN"})
    from_format: EnumProperty(
        name="Format",
        items=[("AUTO", "Detect", "From the extension and content")]
        + [(f.upper().replace("-", "_"), f, f"scene2nerf convert --from {f}") for f in cli.POSE_FORMATS],
        default="AUTO",
    )
    axes: EnumProperty(
        name="World axes",
        items=[("NONE", "As stored", "The file's world is Blender's (Z up)"),
               ("Y_UP_TO_BLENDER", "Y up", "The file's world is Y up, as Blender's OBJ/glTF exports and most "
                "NeRF and Mitsuba scenes: (x, y, z) -> (x, -z, y)")],
        default="NONE",
    )
    use_file_resolution: BoolProperty(
        name="Use the file's resolution",
        description="Set the scene's render size and pixel aspect to the cameras' (Blender's render "
        "settings are per scene), so every camera frames exactly what the file says",
        default=True,
    )
    collection_name: StringProperty(name="Collection", description="Empty: the file's name", default="")

    def execute(self, context):
        scene = context.scene
        try:
            binary = _binary(context)
        except cli.CliError as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        from_format = None if self.from_format == "AUTO" else self.from_format.lower().replace("_", "-")
        axes = "y-up-to-blender" if self.axes == "Y_UP_TO_BLENDER" else None
        width, height = _effective_resolution(scene)
        with tempfile.TemporaryDirectory(prefix="scene2nerf-import-") as tmp:
            out_json = os.path.join(tmp, "cameras.json")
            # NeRF-synthetic files store no image size: the scene's is the only one there is.
            sized = from_format == "nerf-synthetic" or (from_format is None and _looks_nerf_synthetic(self.filepath))
            argv = cli.import_command(binary, self.filepath, out_json, from_format, axes,
                                      width if sized else None, height if sized else None)
            records = _cameras_from_cli(self, argv, tmp, out_json)
            if records is None:
                return {"CANCELLED"}
        if not records:
            self.report({"ERROR"}, f"{self.filepath} has no camera")
            return {"CANCELLED"}
        if self.use_file_resolution:
            _set_resolution(scene, records[0])
        mismatch = _aspect_mismatch(scene, records)
        if mismatch:
            self.report({"WARNING"}, mismatch)
        name = self.collection_name or os.path.splitext(os.path.basename(self.filepath))[0]
        collection = bpy.data.collections.new(name)
        scene.collection.children.link(collection)
        created = poses.create_cameras(records, collection)
        collection["scene2nerf_command"] = shlex.join(argv)
        context.view_layer.update()
        self.report({"INFO"}, f"imported {len(created)} cameras into collection {collection.name}")
        return {"FINISHED"}


def _looks_nerf_synthetic(path):
    """A transforms.json with `camera_angle_x` and no pixel size: the NeRF-synthetic layout."""
    try:
        with open(path, encoding="utf-8") as f:
            doc = json.load(f)
    except (OSError, ValueError):
        return False
    return isinstance(doc, dict) and "camera_angle_x" in doc and "w" not in doc and "fl_x" not in doc


def _set_resolution(scene, record):
    """The scene's render size and pixel aspect from a camera record's `render`."""
    r = record.get("render") or {}
    if "resolution_x" in r and "resolution_y" in r:
        scene.render.resolution_x = int(r["resolution_x"])
        scene.render.resolution_y = int(r["resolution_y"])
        scene.render.resolution_percentage = int(r.get("resolution_percentage", 100))
        scene.render.pixel_aspect_x = float(r.get("pixel_aspect_x", 1.0))
        scene.render.pixel_aspect_y = float(r.get("pixel_aspect_y", 1.0))


class SCENE2NERF_OT_sweep(bpy.types.Operator):
    """Place cameras around the active object by calling `scene2nerf sweep --fit`"""

    bl_idname = "scene2nerf.sweep"
    bl_label = "Sweep"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        settings = context.scene.scene2nerf.sweep
        opt = lambda name: properties.option(self, settings, name)  # noqa: E731
        try:
            binary = _binary(context)
            name, objects = _target_objects(context, opt("target"))
        except (cli.CliError, ValueError) as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}

        width, height = _effective_resolution(context.scene)
        pattern = opt("pattern").lower()
        options = cli.SweepOptions(
            count=opt("count"), pattern=pattern,
            start_angle_deg=_f32(opt("start_angle")), end_angle_deg=_f32(opt("end_angle")),
            elevation_deg=_f32(opt("elevation")),
            elevation_end_deg=_f32(opt("elevation_end")) if pattern in ("spiral", "hemisphere", "random") else None,
            margin=_f32(opt("margin")), fov_deg=_f32(opt("fov")) or None,
            width=width, height=height, up="z",
            seed=opt("seed") if pattern == "random" else None,
        )
        record = poses.union_record(name, objects, context.evaluated_depsgraph_get())
        if record is None:
            self.report({"ERROR"}, f"{name} has no vertices to fit the cameras to")
            return {"CANCELLED"}
        with tempfile.TemporaryDirectory(prefix="scene2nerf-sweep-") as tmp:
            scene_json = os.path.join(tmp, "scene.json")
            out_json = os.path.join(tmp, "sweep.json")
            doc = {"format": poses.FORMAT_NAME, "scene": context.scene.name, "cameras": [], "objects": [record]}
            poses.write_json(scene_json, doc)
            argv = cli.sweep_command(binary, scene_json, name, out_json, options)
            records = _cameras_from_cli(self, argv, tmp, out_json)
            if records is None:
                return {"CANCELLED"}
        if not records:
            self.report({"ERROR"}, f"scene2nerf sweep wrote no camera ({shlex.join(argv)})")
            return {"CANCELLED"}

        mismatch = _aspect_mismatch(context.scene, records)
        if mismatch:
            self.report({"WARNING"}, mismatch)
        collection = self._collection(context, opt("collection_name"), opt("replace"))
        created = poses.create_cameras(records, collection, prefix=f"{name}_")
        # Remembered so a user (and the tests) can see and re-run exactly what made the cameras.
        collection["scene2nerf_command"] = shlex.join(argv)
        collection["scene2nerf_object"] = name
        context.view_layer.update()
        if context.scene.camera is None and created:
            context.scene.camera = created[0]
        self.report({"INFO"}, f"created {len(created)} cameras in collection {collection.name}")
        return {"FINISHED"}

    @staticmethod
    def _collection(context, name, replace):
        collection = bpy.data.collections.get(name)
        if collection is None:
            collection = bpy.data.collections.new(name)
        if collection.name not in context.scene.collection.children:
            context.scene.collection.children.link(collection)
        if replace:
            for obj in list(collection.objects):
                if obj.type == "CAMERA":
                    data = obj.data
                    bpy.data.objects.remove(obj, do_unlink=True)
                    if data.users == 0:
                        bpy.data.cameras.remove(data)
        return collection


# The one background build that may run at a time (its modal operator owns it).
_running = {"job": None}


class SCENE2NERF_OT_build_dataset(bpy.types.Operator):
    """Export the scene (meshes and poses) and run the scene2nerf pipeline on it"""

    bl_idname = "scene2nerf.build_dataset"
    bl_label = "Build dataset"
    bl_options = {"REGISTER"}

    def _prepare(self, context):
        """Exports the folder and returns (folder, job) or raises ValueError/CliError/RuntimeError."""
        settings = context.scene.scene2nerf.dataset
        opt = lambda name: properties.option(self, settings, name)  # noqa: E731
        binary = _binary(context)
        folder = self.output_folder(context, opt("output_dir"))
        name, target_objects = _target_objects(context, opt("target"))
        pool = context.selected_objects if opt("cameras") == "SELECTED" else context.scene.objects
        cameras = [o for o in pool if o.type == "CAMERA"]
        geometry = poses.geometry_objects(context.scene.objects)
        layout = dataset.export_folder(context, folder, opt("mesh_format"), cameras, geometry, name, target_objects)
        spp = opt("spp")
        width, height = _effective_resolution(context.scene)
        options = cli.DatasetOptions(
            mode=opt("mode").lower(), quick=opt("quick"), export_format=opt("export_format"),
            width=width if opt("mode") == "STAGES" else None,
            height=height if opt("mode") == "STAGES" else None,
            spp=spp or None, extra_args=opt("extra_args"),
        )
        if options.mode == "stages" and not layout["camera_count"]:
            raise ValueError("render + separate + export needs cameras: add some (Sweep) or choose Run everything")
        commands = cli.dataset_commands(binary, folder, layout, options)
        job = cli.Job(commands, cwd=folder, log_path=os.path.join(folder, "scene2nerf_build.log"))
        return folder, job

    @staticmethod
    def output_folder(context, configured):
        """The dataset folder: the option, else the preferences', else next to the .blend file."""
        prefs = properties.preferences(context)
        base = configured or prefs.output_dir
        if base:
            base = bpy.path.abspath(base)
        elif bpy.data.filepath:
            base = bpy.path.abspath("//scene2nerf")
        else:
            base = os.path.join(tempfile.gettempdir(), "scene2nerf")
        return os.path.join(os.path.abspath(base), bpy.path.clean_name(context.scene.name))

    def _start(self, context):
        if _running["job"] is not None:
            self.report({"ERROR"}, "a scene2nerf build is already running (Cancel it first)")
            return None
        try:
            self.folder, job = self._prepare(context)
        except (ValueError, cli.CliError, RuntimeError, OSError) as e:
            self.report({"ERROR"}, str(e))
            return None
        return job

    def execute(self, context):
        # Scripts and background Blender: run to the end, blocking, with the same reports.
        job = self._start(context)
        if job is None:
            return {"CANCELLED"}
        job.start()
        job.wait()
        return self._finish(context, job)

    def invoke(self, context, event):
        if context.window is None:
            return self.execute(context)
        job = self._start(context)
        if job is None:
            return {"CANCELLED"}
        _running["job"] = job
        job.start()
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.25, window=context.window)
        wm.progress_begin(0, 1000)
        wm.modal_handler_add(self)
        self.report({"INFO"}, f"building the dataset in {self.folder}")
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        job = _running["job"]
        if event.type == "ESC" and event.value == "PRESS" and job is not None:
            job.cancel()
        if event.type != "TIMER" and (job is None or job.state == "running"):
            return {"PASS_THROUGH"}
        state = job.poll() if job is not None else "cancelled"
        if state == "running":
            context.workspace.status_text_set(job.status() + "  (Esc: cancel)")
            context.window_manager.progress_update(int(1000 * job.progress()))
            return {"PASS_THROUGH"}
        wm = context.window_manager
        wm.event_timer_remove(self._timer)
        wm.progress_end()
        context.workspace.status_text_set(None)
        _running["job"] = None
        result = self._finish(context, job)
        return result

    def _finish(self, context, job):
        seconds = (job.finished or 0) - (job.started or 0)
        if job.state == "done":
            self.report({"INFO"}, f"scene2nerf finished in {seconds:.1f} s: {self.folder}")
            prefs = properties.preferences(context)
            if prefs.open_output and not bpy.app.background:
                bpy.ops.wm.path_open(filepath=self.folder)
            return {"FINISHED"}
        if job.state == "cancelled":
            self.report({"WARNING"}, "scene2nerf build cancelled")
            return {"CANCELLED"}
        self.report({"ERROR"}, job.error or "scene2nerf failed")
        return {"CANCELLED"}


class SCENE2NERF_OT_cancel_build(bpy.types.Operator):
    """Stop the running scene2nerf build"""

    bl_idname = "scene2nerf.cancel_build"
    bl_label = "Cancel build"

    @classmethod
    def poll(cls, context):
        return _running["job"] is not None

    def execute(self, context):
        _running["job"].cancel()
        return {"FINISHED"}


properties.with_properties(SCENE2NERF_OT_sweep, properties.sweep_properties())
properties.with_properties(SCENE2NERF_OT_build_dataset, properties.dataset_properties())

CLASSES = (SCENE2NERF_OT_export_poses, SCENE2NERF_OT_import_poses, SCENE2NERF_OT_sweep, SCENE2NERF_OT_build_dataset, SCENE2NERF_OT_cancel_build)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)


def unregister():
    job = _running["job"]
    if job is not None:
        job.cancel()
        _running["job"] = None
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
