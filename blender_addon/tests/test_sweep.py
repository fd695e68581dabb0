"""Sweep in real Blender: cameras made by the real `scene2nerf sweep --fit`, seen from Blender.

Oracles: Blender's own projection (`world_to_camera_view`) of the object's box corners -- all
inside the frame, and the box filling it up to the margin -- and of its centre (the middle of
the frame); the same CLI run by the test itself on a box computed here with mathutils, whose
poses the imported cameras must have.
"""

import json
import math
import os
import subprocess
import unittest

import numpy as np

import harness
from harness import bpy, Matrix, Vector, world_to_camera_view


def vertex_box(objects):
    """(min, max) of the evaluated objects' world vertices, by mathutils."""
    depsgraph = bpy.context.evaluated_depsgraph_get()
    points = []
    for obj in objects:
        evaluated = obj.evaluated_get(depsgraph)
        mesh = evaluated.to_mesh()
        points += [tuple(evaluated.matrix_world @ v.co) for v in mesh.vertices]
        evaluated.to_mesh_clear()
    points = np.array(points)
    return points.min(axis=0), points.max(axis=0)


def box_corners(lo, hi):
    return [Vector((x, y, z)) for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]


def sweep_cameras(collection_name):
    collection = bpy.data.collections[collection_name]
    return sorted((o for o in collection.objects if o.type == "CAMERA"), key=lambda o: o.name)


class SweepTest(unittest.TestCase):
    def setUp(self):
        self.scene = harness.clean_scene((640, 480))
        self.tmp = harness.temp_dir(self)
        self.floor = harness.add_primitive("plane", "Floor", size=8.0)
        self.suzanne = harness.add_primitive("monkey", "Suzanne", location=(1.0, -0.5, 0.7))
        self.suzanne.rotation_euler = (0.3, 0.0, 0.8)
        self.suzanne.scale = (0.8, 0.8, 0.8)
        harness.select_only([self.suzanne])

    def sweep(self, **kwargs):
        result = bpy.ops.scene2nerf.sweep(**kwargs)
        self.assertEqual(result, {"FINISHED"})
        bpy.context.view_layer.update()
        return sweep_cameras(kwargs.get("collection_name", "scene2nerf sweep"))

    def assert_frames_the_box(self, cams, lo, hi, margin):
        """Every camera sees the whole box, centred, and fills the frame up to the margin.

        The CLI's fit: the box's bounding sphere, enlarged by `margin`, just fits the smaller
        field of view. Seen from Blender: the point where that sphere's silhouette cone meets
        the camera's vertical plane (the shorter side, in these landscape frames) projects
        onto the frame's top edge, and its horizontal twin inside the frame. Returns each
        camera's fill: the largest normalised extent of the box corners (1 = edge to edge).
        """
        centre = Vector(((lo + hi) / 2).tolist())
        radius = float(np.linalg.norm(hi - lo) / 2)
        corners = box_corners(lo, hi)
        fills = []
        for cam in cams:
            m = cam.matrix_world.normalized()
            eye = m.translation
            forward = -(m.to_3x3() @ Vector((0, 0, 1))).normalized()
            up = (m.to_3x3() @ Vector((0, 1, 0))).normalized()
            right = (m.to_3x3() @ Vector((1, 0, 0))).normalized()
            distance = (centre - eye).length
            # The angle between the view axis and the centre, in float64 from the float32 pose
            # (a float32 dot product cannot resolve angles below ~3e-4 rad): 1e-6 rad is ~16 ulps.
            axis = -np.array(m.to_3x3().col[2], dtype=np.float64)
            to_centre = np.array(centre - eye, dtype=np.float64)
            sin_angle = np.linalg.norm(np.cross(axis / np.linalg.norm(axis), to_centre / np.linalg.norm(to_centre)))
            self.assertLess(sin_angle, 1e-6, f"{cam.name} looks at the centre")
            self.assertGreater(axis @ to_centre, 0, f"{cam.name} faces the centre")
            c = world_to_camera_view(self.scene, cam, centre)
            # Float32 poses: 1e-6 of the frame.
            self.assertAlmostEqual(c.x, 0.5, delta=1e-6, msg=cam.name)
            self.assertAlmostEqual(c.y, 0.5, delta=1e-6, msg=cam.name)
            alpha = math.asin(margin * radius / distance)
            top = eye + (forward * math.cos(alpha) + up * math.sin(alpha)) * distance
            side = eye + (forward * math.cos(alpha) + right * math.sin(alpha)) * distance
            self.assertAlmostEqual(world_to_camera_view(self.scene, cam, top).y, 1.0, delta=1e-5,
                                   msg=f"{cam.name}: the margin sphere touches the top edge")
            self.assertLess(world_to_camera_view(self.scene, cam, side).x, 1.0, f"{cam.name}: and is inside sideways")
            extent = 0.0
            for corner in corners:
                p = world_to_camera_view(self.scene, cam, corner)
                self.assertGreater(p.z, cam.data.clip_start, f"{cam.name}: corner behind the near plane")
                for v in (p.x, p.y):
                    self.assertGreaterEqual(v, -1e-6, f"{cam.name}: corner {tuple(corner)} outside the frame ({p})")
                    self.assertLessEqual(v, 1 + 1e-6, f"{cam.name}: corner {tuple(corner)} outside the frame ({p})")
                extent = max(extent, abs(p.x - 0.5) * 2, abs(p.y - 0.5) * 2)
            # Every corner lies inside the sphere, whose silhouette fills 1/margin at most.
            self.assertLessEqual(extent, 1 / margin + 1e-6, cam.name)
            fills.append(extent)
        return fills

    def test_ring_frames_the_active_object(self):
        margin = 1.2
        cams = self.sweep(count=12, pattern="RING", elevation=25.0, margin=margin, fov=40.0)
        self.assertEqual(len(cams), 12)
        lo, hi = vertex_box([self.suzanne])
        fills = self.assert_frames_the_box(cams, lo, hi, margin)
        print(f"ring fill of the frame by the box corners: {min(fills):.3f}..{max(fills):.3f} (margin {margin})")
        # A ring: one elevation, cameras evenly spaced in azimuth around the centre, up is +Z.
        centre = (lo + hi) / 2
        offsets = [np.array(c.matrix_world.translation) - centre for c in cams]
        radii = [np.linalg.norm(o) for o in offsets]
        for o, r in zip(offsets, radii):
            self.assertAlmostEqual(math.degrees(math.asin(o[2] / r)), 25.0, delta=1e-4)
            self.assertAlmostEqual(r, radii[0], delta=1e-5 * r)
        azimuths = sorted(math.degrees(math.atan2(o[1], o[0])) % 360 for o in offsets)
        gaps = np.diff(azimuths + [azimuths[0] + 360])
        np.testing.assert_allclose(gaps, 30.0, atol=1e-4)
        for c in cams:
            self.assertGreater((c.matrix_world.to_3x3() @ Vector((0, 1, 0))).z, 0, f"{c.name}: up is +Z")

    def test_the_cli_was_really_called(self):
        """The same sweep run here by hand gives the poses the add-on imported."""
        cams = self.sweep(count=6, pattern="ARC", start_angle=-30.0, end_angle=120.0, elevation=10.0, margin=1.3, fov=35.0)
        collection = bpy.data.collections["scene2nerf sweep"]
        command = collection["scene2nerf_command"]
        self.assertTrue(command.startswith(os.path.abspath(harness.binary()) + " sweep --fit "), command)
        lo, hi = vertex_box([self.suzanne])
        m = self.suzanne.matrix_world
        corners = np.array([tuple(m @ Vector(c)) for c in self.suzanne.bound_box])
        scene_json = os.path.join(self.tmp, "scene.json")
        with open(scene_json, "w") as f:
            json.dump({"cameras": [], "objects": [{
                "name": "Suzanne", "world_min": corners.min(axis=0).tolist(), "world_max": corners.max(axis=0).tolist(),
                "vertices_world_min": lo.tolist(), "vertices_world_max": hi.tolist()}]}, f)
        out_json = os.path.join(self.tmp, "out.json")
        subprocess.run([harness.binary(), "sweep", "--fit", scene_json, "--object", "Suzanne", "--count", "6",
                        "--pattern", "arc", "--start-angle", "-30", "--end-angle", "120", "--elevation", "10",
                        "--margin", "1.3", "--fov", "35", "--width", "640", "--height", "480", "--up", "z",
                        "--to", "blender", "-o", out_json], check=True, capture_output=True)
        with open(out_json) as f:
            expected = json.load(f)["cameras"]
        self.assertEqual(len(expected), len(cams))
        for record, cam in zip(sorted(expected, key=lambda r: r["name"]), cams):
            self.assertEqual(cam.name, "Suzanne_" + record["name"])
            # The imported matrix is float32 (Blender), the box here float64 from float32
            # vertices: 1e-5 relative to the camera distance covers both.
            scale = max(1.0, Vector(record["matrix_world"][i][3] for i in range(3)).length)
            for a, b in zip(np.array(cam.matrix_world).ravel(), np.array(record["matrix_world"]).ravel()):
                self.assertAlmostEqual(a, b, delta=1e-5 * scale)
            self.assertAlmostEqual(cam.data.lens, record["data"]["lens"], delta=1e-4)
            self.assertEqual(cam.data.sensor_fit, record["data"]["sensor_fit"])

    def test_patterns(self):
        lo, hi = vertex_box([self.suzanne])
        centre = (lo + hi) / 2
        cams = self.sweep(count=20, pattern="HEMISPHERE", margin=1.1, fov=50.0)
        self.assertEqual(len(cams), 20)
        self.assert_frames_the_box(cams, lo, hi, 1.1)
        self.assertTrue(all(c.matrix_world.translation.z >= centre[2] - 1e-6 for c in cams), "a hemisphere above the centre")
        cams = self.sweep(count=15, pattern="SPIRAL", elevation=0.0, elevation_end=60.0, margin=1.1)
        self.assertEqual(len(cams), 15, "Replace deletes the earlier sweep's cameras")
        self.assert_frames_the_box(cams, lo, hi, 1.1)
        elevations = [math.degrees(math.asin((c.matrix_world.translation.z - centre[2]) /
                                             (Vector(c.matrix_world.translation) - Vector(centre.tolist())).length)) for c in cams]
        self.assertAlmostEqual(min(elevations), 0.0, delta=1e-3)
        self.assertAlmostEqual(max(elevations), 60.0, delta=1e-3)
        a = self.sweep(count=7, pattern="RANDOM", seed=3, collection_name="random a")
        b = self.sweep(count=7, pattern="RANDOM", seed=3, collection_name="random b")
        self.assertEqual([list(map(tuple, x.matrix_world)) for x in a], [list(map(tuple, y.matrix_world)) for y in b])
        self.assertEqual(len(bpy.data.collections["scene2nerf sweep"].objects), 15)

    def test_replace_off_keeps_earlier_cameras_and_data_is_not_leaked(self):
        self.sweep(count=4)
        self.sweep(count=3, replace=False)
        self.assertEqual(len(sweep_cameras("scene2nerf sweep")), 7)
        self.sweep(count=2)
        self.assertEqual(len(sweep_cameras("scene2nerf sweep")), 2)
        self.assertEqual(len(bpy.data.cameras), 2, "replaced cameras' data blocks are removed")

    def test_children_are_part_of_the_active_object(self):
        holder = bpy.data.objects.new("Loader", None)
        self.scene.collection.objects.link(holder)
        self.suzanne.parent = holder
        harness.select_only([holder])
        bpy.context.view_layer.update()
        cams = self.sweep(count=4, margin=1.1, fov=40.0)
        self.assertTrue(all(c.name.startswith("Loader_") for c in cams))
        lo, hi = vertex_box([self.suzanne])
        self.assert_frames_the_box(cams, lo, hi, 1.1)

    def test_errors_are_reports(self):
        empty = bpy.data.objects.new("Nothing", None)
        self.scene.collection.objects.link(empty)
        harness.select_only([empty])
        with self.assertRaisesRegex(RuntimeError, "Nothing has no geometry"):
            bpy.ops.scene2nerf.sweep(count=3)
        hollow = bpy.data.objects.new("Hollow", bpy.data.meshes.new("Hollow"))
        self.scene.collection.objects.link(hollow)
        harness.select_only([hollow])
        with self.assertRaisesRegex(RuntimeError, "Hollow has no vertices"):
            bpy.ops.scene2nerf.sweep(count=3)
        harness.select_only([self.suzanne])
        harness.preferences().binary_path = os.path.join(self.tmp, "scene2nerf")
        with self.assertRaisesRegex(RuntimeError, "not an executable file"):
            bpy.ops.scene2nerf.sweep(count=3)
        self.assertNotIn("scene2nerf sweep", bpy.data.collections)


if __name__ == "__main__":
    unittest.main()
