"""Import poses in real Blender: cameras from any pose file, through `scene2nerf convert`.

Oracles: the original Blender cameras, exported, converted to another format by the real CLI
and imported back, project every probe where the originals do (Blender's own
`world_to_camera_view`); the NeRF-synthetic fixture written by the original NeRF script for
Blender cameras (fixtures/bpy/nerf_ring*.json), imported, has those cameras' `matrix_world`
and puts the fixture's probe points at the pixels Blender reported.
"""

import json
import math
import os
import subprocess
import unittest

import numpy as np

import harness
from harness import bpy

FIXTURES = os.path.join(harness.REPO_DIR, "fixtures", "bpy")


def imported(collection_name):
    return [o for o in bpy.data.collections[collection_name].objects if o.type == "CAMERA"]


class ImportPosesTest(unittest.TestCase):
    def setUp(self):
        self.scene = harness.clean_scene((960, 540))
        self.tmp = harness.temp_dir(self)

    def originals(self):
        return [
            harness.add_camera("Auto", (4, -3, 2), (1.1, 0.0, 0.9), lens=35.0),
            harness.add_camera("Vertical", (-3, -4, 1.5), (1.3, 0.1, -0.6), lens=80.0, sensor_fit="VERTICAL",
                               sensor_height=20.0, shift_x=0.12, shift_y=-0.07),
            harness.add_camera("Horizontal", (0, -6, 3), (1.0, 0, 0), lens=24.0, sensor_fit="HORIZONTAL",
                               sensor_width=23.5, shift_y=0.2),
        ]

    def convert(self, source, fmt, *extra):
        out = os.path.join(self.tmp, f"{fmt}.json")
        subprocess.run([harness.binary(), "convert", source, "--to", fmt, "-o", out, *extra], check=True,
                       capture_output=True)
        return out

    def assert_same_views(self, originals, copies, probes, label):
        size = max(self.scene.render.resolution_x, self.scene.render.resolution_y)
        for original, copy in zip(originals, copies):
            for p in probes:
                a = harness.pixel_of(self.scene, original, p)
                b = harness.pixel_of(self.scene, copy, p)
                # Two float32 projections of poses that went through float64 conversions and a
                # float32 Euler decomposition: ~1e-6 of the frame each; 1e-5 bounds them.
                for u, v in zip(a[:2], b[:2]):
                    self.assertAlmostEqual(u, v, delta=1e-5 * size, msg=f"{label}: {original.name} vs {copy.name}, probe {p}")

    def test_round_trip_through_nerfstudio(self):
        probes = [(0.5, 1.0, 0.25), (1.2, 0.3, -0.4), (-0.8, 1.9, 1.1)]
        for aspect in ((1.0, 1.0), (2.0, 1.0)):
            harness.clean_scene((960, 540))
            self.scene.render.pixel_aspect_x, self.scene.render.pixel_aspect_y = aspect
            originals = self.originals()
            poses_json = os.path.join(self.tmp, "poses.json")
            bpy.ops.scene2nerf.export_poses(filepath=poses_json)
            transforms = self.convert(poses_json, "nerfstudio")
            # Import into a scene whose render settings differ: the file's must be taken.
            self.scene.render.resolution_x, self.scene.render.resolution_y = 320, 320
            self.scene.render.pixel_aspect_x = self.scene.render.pixel_aspect_y = 1.0
            self.assertEqual(bpy.ops.scene2nerf.import_poses(filepath=transforms, collection_name="back"), {"FINISHED"})
            r = self.scene.render
            # Non-square pixels come back as the equivalent pixel aspect (normalised by the CLI).
            self.assertEqual((r.resolution_x, r.resolution_y), (960, 540))
            self.assertAlmostEqual(r.pixel_aspect_x / r.pixel_aspect_y, aspect[0] / aspect[1], places=6)
            bpy.context.view_layer.update()
            copies = imported("back")
            self.assertEqual(len(copies), 3)
            # Named after the cameras (Blender adds .001 while the originals still exist).
            self.assertEqual([c.name for c in copies], ["Auto.001", "Vertical.001", "Horizontal.001"])
            self.assert_same_views(originals, copies, probes, f"pixel aspect {aspect}")
            self.assertIn(" convert ", bpy.data.collections["back"]["scene2nerf_command"])

    def test_nerf_synthetic_fixture(self):
        """The original NeRF script's transforms.json of 200 Blender cameras, imported."""
        with open(os.path.join(FIXTURES, "nerf_ring.json"), encoding="utf-8") as f:
            ring = [c for c in json.load(f)["cameras"] if c["name"].startswith("ring_track_")]
        harness.clean_scene((800, 800))
        path = os.path.join(FIXTURES, "nerf_ring_transforms.json")
        self.assertEqual(bpy.ops.scene2nerf.import_poses(filepath=path), {"FINISHED"})
        bpy.context.view_layer.update()
        cams = imported("nerf_ring_transforms")
        self.assertEqual(len(cams), len(ring))
        for cam, record in zip(cams, ring):
            # The fixture is float32; the import recomposes the pose in float32: 1e-5 at a
            # camera distance of ~4.5.
            np.testing.assert_allclose(np.array(cam.matrix_world), np.array(record["matrix_world"]), atol=1e-5)
            for probe in record["probes"]:
                u, v, _ = harness.pixel_of(self.scene, cam, probe["world"])
                # Blender's own pixels for these points, to 1e-5 of the 800 px frame.
                self.assertAlmostEqual(u, probe["pixel_top_left"][0], delta=8e-3, msg=cam.name)
                self.assertAlmostEqual(v, probe["pixel_top_left"][1], delta=8e-3, msg=cam.name)

    def test_y_up_world(self):
        originals = self.originals()
        poses_json = os.path.join(self.tmp, "poses.json")
        bpy.ops.scene2nerf.export_poses(filepath=poses_json)
        y_up = self.convert(poses_json, "instant-ngp", "--axes", "blender-to-y-up")
        with open(y_up) as f:
            first = json.load(f)["frames"][0]["transform_matrix"]
        self.assertAlmostEqual(first[1][3], originals[0].location.z, places=5, msg="stored Y up")
        bpy.ops.scene2nerf.import_poses(filepath=y_up, axes="Y_UP_TO_BLENDER", collection_name="yup")
        bpy.context.view_layer.update()
        copies = imported("yup")
        for original, copy in zip(originals, copies):
            np.testing.assert_allclose(np.array(copy.matrix_world), np.array(original.matrix_world), atol=1e-5)

    def test_bad_file_is_a_report_naming_it(self):
        bad = os.path.join(self.tmp, "broken.json")
        with open(bad, "w") as f:
            f.write('{"frames": [ {"transform_matrix": 3} ]}')
        with self.assertRaises(RuntimeError) as caught:
            bpy.ops.scene2nerf.import_poses(filepath=bad)
        message = str(caught.exception)
        self.assertIn("error:", message)
        self.assertIn("broken.json", message)
        self.assertEqual([c.name for c in bpy.data.collections], [], "nothing half-imported")


if __name__ == "__main__":
    unittest.main()
