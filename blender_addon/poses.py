"""Blender data <-> the `blender` pose JSON (the format of fixtures/bpy/*.json).

This module owns the only place where the add-on reads or writes Blender cameras and object
boxes. It extracts raw values -- `matrix_world` as Blender stores it (float32, row-major,
camera looking along local -Z with +Y up), the camera data block's intrinsics and the scene's
render settings -- and never converts conventions: every projection, axis or fov rule lives
once, in the Rust `converters` crate (STYLE.md, the mitsuba-blender model). Stage before: a
Blender scene. Stage after: `scene2nerf convert/sweep/render`, which read this JSON.

Units are Blender's: scene units for positions, millimetres for lens and sensor, radians for
angles, pixels for resolutions. Matrices are read after `view_layer.update()`, because a
headless script otherwise sees stale (identity) matrices until the depsgraph is evaluated.
"""

import json
import math
import os
import tempfile

import bpy
import numpy as np

FORMAT_NAME = "blender"

# Camera types the converters understand; Blender's PANO cameras have no pinhole model.
SUPPORTED_CAMERA_TYPES = {"PERSP", "ORTHO"}

# Object types whose evaluated geometry gives a world box (curves, text and metaballs are
# turned into meshes by the depsgraph, exactly as the exporters see them).
GEOMETRY_TYPES = {"MESH", "CURVE", "SURFACE", "META", "FONT"}


class PoseFormatError(ValueError):
    """A pose file the add-on cannot import; the message names the file and camera."""


def matrix_rows(matrix):
    """A mathutils 4x4 matrix as a row-major list of lists of Python floats."""
    return [[float(v) for v in row] for row in matrix]


def camera_record(obj, scene):
    """The JSON record of one camera object, at the scene's current frame.

    The caller must have updated the view layer. Returns None for camera types the converters
    cannot represent (panoramic), so the caller can report them by name.
    """
    cam = obj.data
    if cam.type not in SUPPORTED_CAMERA_TYPES:
        return None
    render = scene.render
    return {
        "name": obj.name,
        "matrix_world": matrix_rows(obj.matrix_world),
        "data": {
            "type": cam.type,
            "lens": float(cam.lens),
            "sensor_width": float(cam.sensor_width),
            "sensor_height": float(cam.sensor_height),
            "sensor_fit": cam.sensor_fit,
            "shift_x": float(cam.shift_x),
            "shift_y": float(cam.shift_y),
            "clip_start": float(cam.clip_start),
            "clip_end": float(cam.clip_end),
            "ortho_scale": float(cam.ortho_scale),
            "angle_x": float(cam.angle_x),
            "angle_y": float(cam.angle_y),
            "angle": float(cam.angle),
        },
        "render": {
            "resolution_x": int(render.resolution_x),
            "resolution_y": int(render.resolution_y),
            "resolution_percentage": int(render.resolution_percentage),
            "pixel_aspect_x": float(render.pixel_aspect_x),
            "pixel_aspect_y": float(render.pixel_aspect_y),
        },
    }


def world_vertices(obj, depsgraph):
    """World positions (N x 3, float64) of the evaluated object's vertices (modifiers applied).

    Returns an empty array for geometry without vertices. The evaluated mesh is what Blender's
    OBJ and glTF exporters write, so boxes computed here match the exported meshes.
    """
    evaluated = obj.evaluated_get(depsgraph)
    mesh = evaluated.to_mesh()
    try:
        count = len(mesh.vertices)
        local = np.empty(count * 3, dtype=np.float32)
        mesh.vertices.foreach_get("co", local)
    finally:
        evaluated.to_mesh_clear()
    local = local.reshape(count, 3).astype(np.float64)
    m = np.array(matrix_rows(evaluated.matrix_world), dtype=np.float64)
    return local @ m[:3, :3].T + m[:3, 3]


def box_record(name, matrix_world, corners_world, vertices, dimensions):
    """The JSON record of a world bounding box.

    `corners_world` are the 8 transformed `bound_box` corners (what Blender draws as the
    object's bounds); `vertices` the exact world vertices, whose box is tighter for rotated
    meshes. Both boxes are kept because readers choose: `world_*` bounds what Blender shows,
    `vertices_world_*` bounds what the exported mesh contains.
    """
    corners = np.asarray(corners_world, dtype=np.float64)
    lo = corners.min(axis=0)
    hi = corners.max(axis=0)
    record = {
        "name": name,
        "matrix_world": matrix_rows(matrix_world),
        "bound_box_world": corners.tolist(),
        "world_min": lo.tolist(),
        "world_max": hi.tolist(),
        "world_center": ((lo + hi) / 2).tolist(),
        "world_half_diagonal": float(np.linalg.norm(hi - lo) / 2),
        "dimensions": [float(v) for v in dimensions],
    }
    if len(vertices):
        record["vertices_world_min"] = vertices.min(axis=0).tolist()
        record["vertices_world_max"] = vertices.max(axis=0).tolist()
        record["vertex_count"] = int(len(vertices))
    return record


def object_record(obj, depsgraph):
    """The JSON record of one geometry object, or None if it has no vertices."""
    return _object_record_and_vertices(obj, depsgraph)[0]


def _object_record_and_vertices(obj, depsgraph):
    vertices = world_vertices(obj, depsgraph)
    if not len(vertices):
        return None, vertices
    evaluated = obj.evaluated_get(depsgraph)
    m = evaluated.matrix_world
    corners = [list(m @ _vector(c)) for c in evaluated.bound_box]
    return box_record(obj.name, m, corners, vertices, obj.dimensions), vertices


def union_record(name, objects, depsgraph):
    """One box record covering several objects' geometry (a model made of parts).

    Its `matrix_world` is the identity and its corners are those of the axis-aligned union,
    so `world_*` and `vertices_world_*` are the unions of the parts' boxes. Returns None when
    none of the objects has vertices.
    """
    corners, vertices = [], []
    for obj in objects:
        record, points = _object_record_and_vertices(obj, depsgraph)
        if record is None:
            continue
        corners.extend(record["bound_box_world"])
        vertices.append(points)
    if not corners:
        return None
    lo = np.min(corners, axis=0)
    hi = np.max(corners, axis=0)
    box = [[(lo, hi)[i][0], (lo, hi)[j][1], (lo, hi)[k][2]] for i in (0, 1) for j in (0, 1) for k in (0, 1)]
    identity = [[1.0 if r == c else 0.0 for c in range(4)] for r in range(4)]
    return box_record(name, identity, box, np.concatenate(vertices), hi - lo)


def _vector(values):
    from mathutils import Vector

    return Vector(values)


def geometry_objects(objects):
    """The objects among `objects` that can carry vertices, visible in the viewport or render."""
    return [o for o in objects if o.type in GEOMETRY_TYPES and not o.hide_render]


def descendants_with_geometry(obj):
    """`obj` and all objects parented under it (recursively) that carry geometry."""
    return geometry_objects([obj, *obj.children_recursive])


def document(context, cameras, objects, frames=None):
    """The `blender` JSON document for `cameras` and `objects` (lists of bpy objects).

    With `frames` (an iterable of frame numbers), every camera is recorded once a frame and
    named `NAME_fNNNN`, as for an animated camera path; the scene's current frame is restored
    afterwards. Returns (document, skipped) where `skipped` lists "name: reason" strings.
    """
    scene = context.scene
    view_layer = context.view_layer
    skipped = []
    records = []
    original_frame = scene.frame_current
    try:
        frame_list = list(frames) if frames is not None else [None]
        for frame in frame_list:
            if frame is not None:
                scene.frame_set(frame)
            view_layer.update()
            for obj in cameras:
                record = camera_record(obj, scene)
                if record is None:
                    if frame is None or frame == frame_list[0]:
                        skipped.append(f"{obj.name}: camera type {obj.data.type} has no pinhole model")
                    continue
                if frame is not None:
                    record["name"] = f"{obj.name}_f{frame:04d}"
                    record["frame"] = frame
                records.append(record)
    finally:
        if scene.frame_current != original_frame:
            scene.frame_set(original_frame)
        view_layer.update()

    depsgraph = context.evaluated_depsgraph_get()
    object_records = []
    for obj in objects:
        record = object_record(obj, depsgraph)
        if record is None:
            skipped.append(f"{obj.name}: no vertices")
            continue
        object_records.append(record)

    doc = {
        "format": FORMAT_NAME,
        "generator": {
            "name": "scene2nerf Blender add-on",
            "blender_version": bpy.app.version_string,
        },
        "scene": scene.name,
        "frame": scene.frame_current,
        # Scene units: positions are in Blender units; `scale_length` says how many metres one is.
        "unit_scale_length": float(scene.unit_settings.scale_length),
        "cameras": records,
        "objects": object_records,
    }
    return doc, skipped


def write_json(path, doc):
    """Writes `doc` to `path` atomically: readers never see a half-written file."""
    path = os.path.abspath(path)
    folder = os.path.dirname(path)
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".scene2nerf-", suffix=".json", dir=folder)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            json.dump(doc, f, indent=1)
            f.write("\n")
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def read_cameras(path):
    """The camera records of a `blender` pose file, checked enough to build Blender cameras.

    Raises PoseFormatError naming the file and camera for anything a camera cannot be made of.
    """
    try:
        with open(path, encoding="utf-8") as f:
            doc = json.load(f)
    except json.JSONDecodeError as e:
        raise PoseFormatError(f"{path}: not JSON: {e}") from None
    cameras = doc.get("cameras") if isinstance(doc, dict) else None
    if not isinstance(cameras, list):
        raise PoseFormatError(f"{path}: expected a JSON object with a `cameras` array")
    for i, cam in enumerate(cameras):
        label = f"{path}: camera {i}" + (f" ({cam.get('name')})" if isinstance(cam, dict) and cam.get("name") else "")
        if not isinstance(cam, dict):
            raise PoseFormatError(f"{label}: expected an object")
        m = cam.get("matrix_world")
        if not (isinstance(m, list) and len(m) == 4 and all(isinstance(r, list) and len(r) == 4 for r in m)):
            raise PoseFormatError(f"{label}: `matrix_world` must be a 4x4 array of rows")
        if not all(isinstance(v, (int, float)) and math.isfinite(v) for r in m for v in r):
            raise PoseFormatError(f"{label}: `matrix_world` has a non-finite or non-numeric entry")
    return cameras


# Camera data fields copied from a record onto a new Blender camera, with their Python types.
_DATA_FIELDS = {
    "type": str,
    "sensor_fit": str,
    "lens": float,
    "sensor_width": float,
    "sensor_height": float,
    "shift_x": float,
    "shift_y": float,
    "clip_start": float,
    "clip_end": float,
    "ortho_scale": float,
}


def create_cameras(records, collection, prefix=""):
    """Creates one Blender camera a record, linked into `collection`; returns the objects.

    `matrix_world` is set as written (the CLI already aimed it); intrinsics present in the
    record's `data` are copied, absent ones keep Blender's defaults.
    """
    from mathutils import Matrix

    created = []
    for i, record in enumerate(records):
        name = prefix + str(record.get("name") or f"camera_{i:04d}")
        cam = bpy.data.cameras.new(name)
        data = record.get("data") or {}
        for field, kind in _DATA_FIELDS.items():
            if field in data and data[field] is not None:
                setattr(cam, field, kind(data[field]))
        obj = bpy.data.objects.new(name, cam)
        collection.objects.link(obj)
        obj.matrix_world = Matrix(record["matrix_world"])
        created.append(obj)
    return created
