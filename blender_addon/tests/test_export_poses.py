"""Export poses in real Blender: what the JSON holds is what Blender itself has.

Oracles: Blender's own `matrix_world` (read after the depsgraph update the test does itself),
its camera data and render settings; Blender's own projection (`calc_matrix_camera`,
`world_to_camera_view`) of cameras rebuilt from nothing but the exported record; the golden
object boxes of fixtures/bpy/objects.json (exported by Blender 5.3.1); and the CLI's
`convert`, whose intrinsics must reproduce Blender's projection of probe points.
"""

import json
import math
import os
import subprocess
import unittest

import numpy as np

import harness
from harness import bpy, Matrix, Vector

FIXTURES = os.path.join(harness.REPO_DIR, "fixtures", "bpy")


def export(tmp, name="poses.json", **kwargs):
    path = os.path.join(tmp, name)
    result = bpy.ops.scene2nerf.export_poses(filepath=path, **kwargs)
    assert result == {"FINISHED"}, result
    with open(path, encoding="utf-8") as f:
        return json.load(f)


def rows(matrix):
    return [[float(v) for v in row] for row in matrix]


def camera_scene():
    """Cameras covering every intrinsic the format carries, plus a panoramic one to skip.

    Nothing here updates the view layer: the operator must, or the parented and tracked
    cameras would be exported with stale matrices.
    """
    target = harness.add_primitive("cube", "Target", location=(0.5, 1.0, 0.25), size=1.0)
    cams = {
        "Persp": harness.add_camera("Persp", (4, -3, 2), (1.1, 0.0, 0.9), lens=35.0),
        "ShiftVertical": harness.add_camera(
            "ShiftVertical", (-3, -4, 1.5), (1.3, 0.1, -0.6), lens=80.0, sensor_fit="VERTICAL",
            sensor_height=20.0, shift_x=0.12, shift_y=-0.07, clip_start=0.05, clip_end=250.0),
        "Horizontal": harness.add_camera(
            "Horizontal", (0, -6, 3), (1.0, 0, 0), lens=24.0, sensor_fit="HORIZONTAL", sensor_width=23.5),
        "Ortho": harness.add_camera("Ortho", (0, 0, 10), (0, 0, 0.3), type="ORTHO", ortho_scale=4.5),
        "Child": harness.add_camera("Child", (1, 0, 0), (math.pi / 2, 0, 0), lens=50.0),
        "Tracked": harness.add_camera("Tracked", (5, 5, 4), (0, 0, 0), lens=60.0),
        "Pano": harness.add_camera("Pano", (0, 2, 1), (1.4, 0, 0), type="PANO"),
    }
    holder = bpy.data.objects.new("Holder", None)
    bpy.context.scene.collection.objects.link(holder)
    holder.location = (2.0, -1.0, 0.5)
    holder.rotation_euler = (0.2, 0.0, math.pi / 4)
    holder.scale = (1.5, 1.5, 1.5)
    cams["Child"].parent = holder
    track = cams["Tracked"].constraints.new("TRACK_TO")
    track.target = target
    track.track_axis = "TRACK_NEGATIVE_Z"
    track.up_axis = "UP_Y"
    return cams, target


class ExportPosesTest(unittest.TestCase):
    def setUp(self):
        self.scene = harness.clean_scene((1280, 720))
        self.tmp = harness.temp_dir(self)

    def test_matrices_and_intrinsics_are_blenders_own(self):
        cams, target = camera_scene()
        doc = export(self.tmp)
        bpy.context.view_layer.update()
        by_name = {c["name"]: c for c in doc["cameras"]}
        self.assertEqual(set(by_name), set(cams) - {"Pano"}, "every pinhole camera, and the panoramic one skipped")
        for name, record in by_name.items():
            obj = cams[name]
            # Exact: both are Blender's float32 values widened to double.
            self.assertEqual(record["matrix_world"], rows(obj.matrix_world), name)
            cam = obj.data
            for field in ("type", "sensor_fit"):
                self.assertEqual(record["data"][field], getattr(cam, field), f"{name}.{field}")
            for field in ("lens", "sensor_width", "sensor_height", "shift_x", "shift_y", "clip_start",
                          "clip_end", "ortho_scale", "angle_x", "angle_y", "angle"):
                self.assertEqual(record["data"][field], float(getattr(cam, field)), f"{name}.{field}")
            self.assertEqual(record["render"], {
                "resolution_x": 1280, "resolution_y": 720, "resolution_percentage": 100,
                "pixel_aspect_x": 1.0, "pixel_aspect_y": 1.0,
            })
        # The tracked camera really was exported evaluated: it looks at the cube's origin.
        m = Matrix(by_name["Tracked"]["matrix_world"])
        forward = -(m.to_3x3() @ Vector((0, 0, 1))).normalized()
        to_target = (target.matrix_world.translation - m.translation).normalized()
        self.assertGreater(forward.dot(to_target), 1 - 1e-6)
        # And the parented one carries its parent's scale, as Blender stores it.
        self.assertAlmostEqual(Matrix(by_name["Child"]["matrix_world"]).to_scale().x, 1.5, places=5)

    def test_record_alone_rebuilds_blenders_projection(self):
        """A camera rebuilt from the JSON alone projects exactly as the original does.

        Run under landscape, portrait-at-50 % and non-square-pixel render settings, this shows
        the record carries every intrinsic Blender's projection depends on.
        """
        cams, _ = camera_scene()
        cams["Child"].parent.scale = (2.0, 2.0, 2.0)  # uniform: a sheared pose cannot be rebuilt
        probes = [(0.5, 1.0, 0.25), (1.2, 0.3, -0.4), (-0.8, 1.9, 1.1), (2.0, -1.5, 0.7), (0.0, 0.0, 0.0)]
        settings = [((1280, 720), 100, (1.0, 1.0)), ((600, 900), 50, (1.0, 1.0)), ((800, 600), 100, (2.0, 1.0))]
        for (w, h), percentage, aspect in settings:
            r = self.scene.render
            r.resolution_x, r.resolution_y, r.resolution_percentage = w, h, percentage
            r.pixel_aspect_x, r.pixel_aspect_y = aspect
            doc = export(self.tmp)
            rebuilt_collection = bpy.data.collections.new(f"rebuilt_{w}x{h}")
            self.scene.collection.children.link(rebuilt_collection)
            rebuilt = harness.addon.poses.create_cameras(doc["cameras"], rebuilt_collection, prefix="re_")
            bpy.context.view_layer.update()
            depsgraph = bpy.context.evaluated_depsgraph_get()
            for record, copy in zip(doc["cameras"], rebuilt):
                original = cams[record["name"]]
                label = f"{record['name']} at {w}x{h} {percentage}% aspect {aspect}"
                args = dict(x=w * percentage // 100, y=h * percentage // 100, scale_x=aspect[0], scale_y=aspect[1])
                self.assertEqual(rows(copy.calc_matrix_camera(depsgraph, **args)),
                                 rows(original.calc_matrix_camera(depsgraph, **args)), label)
                for p in probes:
                    a = harness.pixel_of(self.scene, original, p)
                    b = harness.pixel_of(self.scene, copy, p)
                    # Setting matrix_world decomposes it into float32 location, Euler angles and
                    # scale and recomposes it: the pose comes back ~1e-6 off (measured up to
                    # 1.1e-6 of the frame), while the intrinsics were compared exactly above;
                    # 1e-5 of the image size (or of the coordinate, or the depth) bounds that.
                    size = max(w, h) * percentage / 100
                    for r_a, r_b in zip(rows(copy.matrix_world), record["matrix_world"]):
                        for u, v in zip(r_a, r_b):
                            self.assertAlmostEqual(u, v, delta=1e-5 * max(1.0, abs(v)), msg=f"{label}: matrix_world")
                    # Probes near a camera's plane project far outside the frame: relative there.
                    self.assertAlmostEqual(a[0], b[0], delta=1e-5 * max(size, abs(a[0])), msg=f"{label}, probe {p}")
                    self.assertAlmostEqual(a[1], b[1], delta=1e-5 * max(size, abs(a[1])), msg=f"{label}, probe {p}")
                    self.assertAlmostEqual(a[2], b[2], delta=1e-5 * max(1.0, abs(a[2])), msg=f"{label}, probe {p}")
            for obj in rebuilt:
                bpy.data.objects.remove(obj)

    def test_cli_convert_reproduces_blenders_projection(self):
        """Blender -> add-on -> `scene2nerf convert --to nerfstudio` -> pixels equal Blender's.

        The end-to-end promise: poses exported here and converted by the Rust library project
        every probe where Blender's own `world_to_camera_view` does, for every sensor fit,
        lens shift, resolution percentage and pixel aspect.
        """
        harness.add_primitive("cube", "Target", location=(0.5, 1.0, 0.25), size=1.0)
        cams = [
            harness.add_camera("Auto", (4, -3, 2), (1.1, 0.0, 0.9), lens=35.0),
            harness.add_camera("Vertical", (-3, -4, 1.5), (1.3, 0.1, -0.6), lens=80.0, sensor_fit="VERTICAL",
                               sensor_height=20.0, shift_x=0.12, shift_y=-0.07),
            harness.add_camera("Horizontal", (0, -6, 3), (1.0, 0, 0), lens=24.0, sensor_fit="HORIZONTAL",
                               sensor_width=23.5, shift_y=0.2),
        ]
        probes = [(0.5, 1.0, 0.25), (1.2, 0.3, -0.4), (-0.8, 1.9, 1.1), (0.9, 0.6, 0.7)]
        for (w, h), percentage, aspect in [((1280, 720), 100, (1.0, 1.0)), ((600, 900), 50, (1.0, 1.0)),
                                           ((800, 600), 100, (2.0, 1.0)), ((640, 640), 100, (1.0, 1.5))]:
            r = self.scene.render
            r.resolution_x, r.resolution_y, r.resolution_percentage = w, h, percentage
            r.pixel_aspect_x, r.pixel_aspect_y = aspect
            export(self.tmp)
            out = os.path.join(self.tmp, "transforms.json")
            subprocess.run([harness.binary(), "convert", os.path.join(self.tmp, "poses.json"), "--to", "nerfstudio",
                            "-o", out], check=True, capture_output=True)
            with open(out, encoding="utf-8") as f:
                transforms = json.load(f)
            frames = transforms["frames"]
            self.assertEqual(len(frames), len(cams))
            bpy.context.view_layer.update()
            for cam, frame in zip(cams, frames):
                # Frames keep the cameras' order, and their images are named after them.
                self.assertIn(cam.name, frame["file_path"])
                k = {key: frame.get(key, transforms.get(key)) for key in ("fl_x", "fl_y", "cx", "cy", "w", "h")}
                label = f"{cam.name} at {w}x{h} {percentage}% aspect {aspect}"
                self.assertEqual((k["w"], k["h"]), (w * percentage // 100, h * percentage // 100), label)
                camera_from_world = np.linalg.inv(np.array(frame["transform_matrix"], dtype=np.float64))
                for p in probes:
                    x, y, z = (camera_from_world @ np.array([*p, 1.0]))[:3]
                    # OpenGL camera: looks along -z, y up; pixels: top-left origin, v down.
                    u = k["cx"] + k["fl_x"] * x / -z
                    v = k["cy"] - k["fl_y"] * y / -z
                    bu, bv, _ = harness.pixel_of(self.scene, cam, p)
                    # Blender projects in float32 (mathutils): ~1e-6 of the frame.
                    tol = 2e-6 * max(w, h)
                    self.assertAlmostEqual(u, bu, delta=tol, msg=f"{label}, probe {p}: u")
                    self.assertAlmostEqual(v, bv, delta=tol, msg=f"{label}, probe {p}: v")

    def test_selected_only(self):
        cams, target = camera_scene()
        harness.select_only([cams["Ortho"], cams["Persp"]])
        doc = export(self.tmp, selection="SELECTED")
        self.assertEqual(sorted(c["name"] for c in doc["cameras"]), ["Ortho", "Persp"])
        self.assertEqual(doc["objects"], [], "the target cube is not selected")
        harness.select_only([target])
        doc = export(self.tmp, selection="SELECTED")
        self.assertEqual(doc["cameras"], [])
        self.assertEqual([o["name"] for o in doc["objects"]], ["Target"])

    def test_frame_range_samples_an_animated_camera(self):
        cam = harness.add_camera("Orbit", (3, 0, 1), (1.2, 0, 1.57))
        for frame, location in ((1, (3, 0, 1)), (10, (0, 3, 2))):
            cam.location = location
            cam.keyframe_insert("location", frame=frame)
        self.scene.frame_end, self.scene.frame_step = 10, 3
        self.scene.frame_set(5)
        doc = export(self.tmp, frame_range=True, include_objects=False)
        self.assertEqual(self.scene.frame_current, 5, "the current frame is restored")
        self.assertEqual([c["name"] for c in doc["cameras"]], ["Orbit_f0001", "Orbit_f0004", "Orbit_f0007", "Orbit_f0010"])
        for record in doc["cameras"]:
            self.scene.frame_set(record["frame"])
            self.assertEqual(record["matrix_world"], rows(cam.matrix_world), record["name"])
        self.assertNotEqual(doc["cameras"][0]["matrix_world"], doc["cameras"][-1]["matrix_world"])

    def test_object_boxes_match_the_golden_fixture(self):
        """The fixture's meshes, rebuilt here, get the boxes Blender 5.3.1 exported for them."""
        with open(os.path.join(FIXTURES, "objects.json"), encoding="utf-8") as f:
            golden = {o["name"]: o for o in json.load(f)["objects"]}
        cube = harness.add_primitive("cube", "CubeScaledRotated", location=(1, 2, 0.5))
        cube.rotation_euler, cube.scale = (0.3, 0.2, 0.9), (2, 1, 0.5)
        harness.add_primitive("uv_sphere", "UVSphere", location=(-2, 1, 1.5), radius=1.5)
        suzanne = harness.add_primitive("monkey", "Suzanne", location=(0.5, -1.5, 1.0))
        suzanne.rotation_euler, suzanne.scale = (math.pi / 2, 0, math.pi / 6), (1.3, 1.3, 1.3)
        array = harness.add_primitive("cube", "CubeArray", location=(3, -1, 0.5), size=1.0)
        array.modifiers.new("Array", "ARRAY").count = 3
        doc = export(self.tmp)
        ours = {o["name"]: o for o in doc["objects"]}
        self.assertEqual(set(ours), {"CubeScaledRotated", "UVSphere", "Suzanne", "CubeArray"})
        for name, record in ours.items():
            expected = golden[name]
            # 2e-6: four float32 ulps at coordinates up to 5, the fixture having been computed
            # in float32 (mathutils) and ours in float64 from the same float32 inputs.
            for key in ("world_min", "world_max", "world_center", "dimensions", "vertices_world_min", "vertices_world_max"):
                for a, b in zip(record[key], expected[key]):
                    self.assertAlmostEqual(a, b, delta=2e-6, msg=f"{name}.{key}")
            for corner, expected_corner in zip(record["bound_box_world"], expected["bound_box_world"]):
                for a, b in zip(corner, expected_corner):
                    self.assertAlmostEqual(a, b, delta=2e-6, msg=f"{name}.bound_box_world")
            self.assertAlmostEqual(record["world_half_diagonal"], expected["world_half_diagonal"], delta=2e-6)
            self.assertEqual(record["vertex_count"], expected["vertex_count_evaluated"], name)
        # Suzanne is rotated: her exact vertex box is strictly inside the transformed corners' box.
        # (Rotated about z by 30 degrees, her x and y extents shrink by 0.4 or more.)
        for axis in (0, 1):
            self.assertLess(ours["Suzanne"]["vertices_world_max"][axis], ours["Suzanne"]["world_max"][axis] - 0.4)
            self.assertGreater(ours["Suzanne"]["vertices_world_min"][axis], ours["Suzanne"]["world_min"][axis] + 0.4)

    def test_nothing_to_export_is_an_error(self):
        with self.assertRaisesRegex(RuntimeError, "nothing to export"):
            bpy.ops.scene2nerf.export_poses(filepath=os.path.join(self.tmp, "p.json"))
        self.assertFalse(os.path.exists(os.path.join(self.tmp, "p.json")))

    def test_unwritable_path_is_an_error_and_leaves_nothing(self):
        harness.add_camera("Cam")
        blocker = os.path.join(self.tmp, "file")
        open(blocker, "w").close()
        with self.assertRaisesRegex(RuntimeError, "cannot write"):
            bpy.ops.scene2nerf.export_poses(filepath=os.path.join(blocker, "p.json"))
        self.assertEqual(os.listdir(self.tmp), ["file"])


if __name__ == "__main__":
    unittest.main()
