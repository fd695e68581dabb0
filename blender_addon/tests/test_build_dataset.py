"""Build dataset in real Blender: the export folder and the CLI run on it.

Oracles: Blender's evaluated meshes (world vertex positions) against what Blender's own OBJ and
glTF exporters wrote, read back here by small independent parsers; the command lines the
add-on logged against the exact argv the pipeline must run; and the real scene2nerf binary,
made to fail by an unknown flag, whose `error:` line must come back as the operator's report.
"""

import json
import math
import os
import re
import shlex
import struct
import unittest

import numpy as np

import harness
from harness import bpy

BOGUS = "--definitely-not-a-flag"


def blender_world_vertices(objects):
    """World vertex positions of the evaluated objects, by mathutils (not the add-on's code)."""
    depsgraph = bpy.context.evaluated_depsgraph_get()
    points = []
    for obj in objects:
        evaluated = obj.evaluated_get(depsgraph)
        mesh = evaluated.to_mesh()
        points += [tuple(evaluated.matrix_world @ v.co) for v in mesh.vertices]
        evaluated.to_mesh_clear()
    return np.array(points)


def blender_to_y_up(points):
    """Blender's exporters' default axes (forward -Z, up Y): (x, y, z) -> (x, z, -y)."""
    return np.stack([points[:, 0], points[:, 2], -points[:, 1]], axis=1)


def obj_vertices(path):
    with open(path, encoding="utf-8") as f:
        return np.array([[float(v) for v in line.split()[1:4]] for line in f if line.startswith("v ")])


def glb_world_positions(path):
    """Every mesh vertex position of a GLB in its world frame (each node's TRS applied; the
    exported objects are unparented, so there is no hierarchy to walk)."""
    with open(path, "rb") as f:
        data = f.read()
    magic, version, length = struct.unpack_from("<4sII", data, 0)
    assert (magic, version, length) == (b"glTF", 2, len(data)), (magic, version, length)
    json_length, json_type = struct.unpack_from("<I4s", data, 12)
    assert json_type == b"JSON"
    gltf = json.loads(data[20:20 + json_length])
    bin_offset = 20 + json_length
    bin_length, bin_type = struct.unpack_from("<I4s", data, bin_offset)
    assert bin_type == b"BIN\0"
    blob = data[bin_offset + 8:bin_offset + 8 + bin_length]
    points = []
    for node in gltf["nodes"]:
        if "mesh" not in node:
            continue
        x, y, z, w = node.get("rotation", [0, 0, 0, 1])
        rotation = np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ])
        scale = np.array(node.get("scale", [1, 1, 1]))
        translation = np.array(node.get("translation", [0, 0, 0]))
        for primitive in gltf["meshes"][node["mesh"]]["primitives"]:
            accessor = gltf["accessors"][primitive["attributes"]["POSITION"]]
            assert (accessor["componentType"], accessor["type"]) == (5126, "VEC3")  # float32 xyz
            view = gltf["bufferViews"][accessor["bufferView"]]
            start = view.get("byteOffset", 0) + accessor.get("byteOffset", 0)
            stride = view.get("byteStride", 12)
            local = np.array([struct.unpack_from("<3f", blob, start + i * stride) for i in range(accessor["count"])])
            points.append((local * scale) @ rotation.T + translation)
    return np.concatenate(points)


def build_scene():
    floor = harness.add_primitive("plane", "Floor", size=6.0)
    suzanne = harness.add_primitive("monkey", "Suzanne", location=(0.3, -0.2, 0.8))
    suzanne.rotation_euler = (0.2, 0.0, 0.7)
    suzanne.modifiers.new("Subdivision", "SUBSURF").levels = 1
    cams = [harness.add_camera(f"Cam{i}", (4 * (-1) ** i, -4, 2.5), (1.1, 0, 0.8 * (-1) ** i)) for i in range(2)]
    harness.select_only([suzanne])
    return floor, suzanne, cams


class BuildDatasetTest(unittest.TestCase):
    def setUp(self):
        harness.clean_scene((96, 64))
        self.tmp = harness.temp_dir(self)
        self.floor, self.suzanne, self.cams = build_scene()

    def build(self, **kwargs):
        kwargs.setdefault("output_dir", self.tmp)
        return bpy.ops.scene2nerf.build_dataset(**kwargs)

    def folder(self):
        return os.path.join(self.tmp, bpy.path.clean_name(bpy.context.scene.name))

    def assert_cli_failure_reported(self, expected_argv, **kwargs):
        """Runs the operator with an unknown flag and checks the CLI's own error came back."""
        with self.assertRaises(RuntimeError) as caught:
            self.build(extra_args=BOGUS, **kwargs)
        message = str(caught.exception)
        # clap's own words for the first argument the command does not take: the unknown flag,
        # or, while a subcommand is still a placeholder without arguments, its first argument.
        rejected = re.search(r"error: unexpected argument '([^']+)' found", message)
        self.assertIsNotNone(rejected, message)
        self.assertIn(rejected.group(1), expected_argv)
        self.assertIn("exited with status 2", message)
        with open(os.path.join(self.folder(), "scene2nerf_build.log"), encoding="utf-8") as f:
            log = f.read().splitlines()
        # The exact command the add-on ran, its last, followed by the CLI's own words.
        ran = [i for i, line in enumerate(log) if line.startswith("$ ")]
        self.assertEqual(log[ran[-1]], "$ " + shlex.join(expected_argv))
        self.assertIn(rejected.group(0), log[ran[-1] + 1:], "the CLI's own output is in the log")
        return log, ran

    def test_obj_export_and_run(self):
        folder = self.folder()
        binary = os.path.abspath(harness.binary())
        self.assert_cli_failure_reported(
            [binary, "run", folder, "-o", os.path.join(folder, "run"), BOGUS], mesh_format="OBJ", mode="RUN")
        self.assertTrue({"scene.obj", "scene.mtl", "poses.json", "scene2nerf_export.json"} <= set(os.listdir(folder)))

        with open(os.path.join(folder, "scene2nerf_export.json"), encoding="utf-8") as f:
            manifest = json.load(f)
        self.assertEqual(manifest["format"], "scene2nerf-blender-export")
        self.assertEqual((manifest["mesh"], manifest["mesh_format"], manifest["poses"]), ("scene.obj", "obj", "poses.json"))
        self.assertEqual(manifest["mesh_axes"], {"forward": "-z", "up": "y"})
        self.assertEqual((manifest["object"], manifest["camera_count"]), ("Suzanne", 2))

        # The OBJ holds exactly Blender's evaluated vertices (subdivision applied), in the
        # exporter's Y-up axes. OBJ text keeps 6 decimals: 1e-6 covers that rounding.
        expected = blender_to_y_up(blender_world_vertices([self.floor, self.suzanne]))
        written = obj_vertices(os.path.join(folder, "scene.obj"))
        self.assertEqual(len(written), len(expected))
        np.testing.assert_allclose(np.sort(written, axis=0), np.sort(expected, axis=0), atol=1e-6)

        with open(os.path.join(folder, "poses.json"), encoding="utf-8") as f:
            doc = json.load(f)
        self.assertEqual(sorted(c["name"] for c in doc["cameras"]), ["Cam0", "Cam1"])
        boxes = {o["name"]: o for o in doc["objects"]}
        self.assertEqual(set(boxes), {"Floor", "Suzanne"})
        suzanne = blender_world_vertices([self.suzanne])
        # The box the pipeline fits to, in Blender's Z-up world: float32 vertices (1e-6).
        np.testing.assert_allclose(boxes["Suzanne"]["vertices_world_min"], suzanne.min(axis=0), atol=1e-6)
        np.testing.assert_allclose(boxes["Suzanne"]["vertices_world_max"], suzanne.max(axis=0), atol=1e-6)

    def test_gltf_export(self):
        folder = self.folder()
        binary = os.path.abspath(harness.binary())
        self.assert_cli_failure_reported(
            [binary, "run", folder, "-o", os.path.join(folder, "run"), "--quick", BOGUS],
            mesh_format="GLTF", mode="RUN", quick=True)
        with open(os.path.join(folder, "scene2nerf_export.json"), encoding="utf-8") as f:
            manifest = json.load(f)
        self.assertEqual((manifest["mesh"], manifest["mesh_format"]), ("scene.glb", "gltf"))
        expected = blender_to_y_up(blender_world_vertices([self.floor, self.suzanne]))
        written = glb_world_positions(os.path.join(folder, "scene.glb"))
        # glTF splits vertices along seams, so compare the sets through their boxes and by
        # nearest neighbours. Float32 positions and a float32 TRS: 1e-5 at coordinates up to 3.
        np.testing.assert_allclose(written.min(axis=0), expected.min(axis=0), atol=1e-5)
        np.testing.assert_allclose(written.max(axis=0), expected.max(axis=0), atol=1e-5)
        for sample in expected[:: max(1, len(expected) // 200)]:
            self.assertLess(np.min(np.linalg.norm(written - sample, axis=1)), 1e-5)

    def test_stages_render_the_exported_cameras(self):
        folder = self.folder()
        binary = os.path.abspath(harness.binary())
        bpy.context.scene.render.resolution_percentage = 50
        poses_mesh_frame = os.path.join(folder, "poses_mesh_frame.json")
        log, ran = self.assert_cli_failure_reported(
            [binary, "render", os.path.join(folder, "scene.obj"), "--poses", poses_mesh_frame,
             "-o", os.path.join(folder, "render"), "--width", "48", "--height", "32", "--spp", "8", BOGUS],
            mesh_format="OBJ", mode="STAGES", spp=8)
        self.assertEqual(len(ran), 2, "the pose conversion ran first, then render failed")
        # The poses render gets are in the OBJ's Y-up frame: Blender's matrix_world with the
        # exporter's axis change (x, y, z) -> (x, z, -y) applied on the left, so each camera
        # sees the exported mesh exactly as Blender's camera sees the scene. Float32 input
        # matrices, converted in float64: 1e-6.
        with open(poses_mesh_frame, encoding="utf-8") as f:
            converted = {c["name"]: c for c in json.load(f)["cameras"]}
        y_up_from_blender = np.array([[1, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1]], dtype=np.float64)
        bpy.context.view_layer.update()
        for cam in self.cams:
            expected = y_up_from_blender @ np.array(cam.matrix_world, dtype=np.float64)
            np.testing.assert_allclose(np.array(converted[cam.name]["matrix_world"]), expected, atol=1e-6)

    def test_selected_cameras_and_the_selection_as_target(self):
        harness.select_only([self.cams[1], self.suzanne, self.floor], active=self.suzanne)
        with self.assertRaises(RuntimeError):
            self.build(extra_args=BOGUS, cameras="SELECTED", target="SELECTED")
        with open(os.path.join(self.folder(), "poses.json"), encoding="utf-8") as f:
            doc = json.load(f)
        self.assertEqual([c["name"] for c in doc["cameras"]], ["Cam1"])
        target = {o["name"]: o for o in doc["objects"]}["selection"]
        both = blender_world_vertices([self.floor, self.suzanne])
        np.testing.assert_allclose(target["vertices_world_min"], both.min(axis=0), atol=1e-6)
        np.testing.assert_allclose(target["vertices_world_max"], both.max(axis=0), atol=1e-6)
        with open(os.path.join(self.folder(), "scene2nerf_export.json"), encoding="utf-8") as f:
            self.assertEqual(json.load(f)["object"], "selection")
        # The selection restored after the exporter ran on its own selection.
        self.assertEqual({o.name for o in bpy.context.selected_objects}, {"Cam1", "Suzanne", "Floor"})

    def test_a_union_never_takes_an_object_name(self):
        """Suzanne with a child: the fit record covers both and does not shadow her own box."""
        child = harness.add_primitive("cube", "Hat", location=(0.3, -0.2, 2.0), size=0.5)
        child.parent = self.suzanne
        harness.select_only([self.suzanne])
        with self.assertRaises(RuntimeError):
            self.build(extra_args=BOGUS)
        with open(os.path.join(self.folder(), "scene2nerf_export.json"), encoding="utf-8") as f:
            self.assertEqual(json.load(f)["object"], "Suzanne.union")
        with open(os.path.join(self.folder(), "poses.json"), encoding="utf-8") as f:
            boxes = {o["name"]: o for o in json.load(f)["objects"]}
        self.assertEqual(set(boxes), {"Floor", "Suzanne", "Hat", "Suzanne.union"})
        both = blender_world_vertices([self.suzanne, child])
        np.testing.assert_allclose(boxes["Suzanne.union"]["vertices_world_max"], both.max(axis=0), atol=1e-6)
        self.assertLess(boxes["Suzanne"]["vertices_world_max"][2], boxes["Suzanne.union"]["vertices_world_max"][2])

    def test_stages_without_cameras_is_a_clear_error(self):
        for cam in self.cams:
            bpy.data.objects.remove(cam)
        with self.assertRaisesRegex(RuntimeError, "needs cameras"):
            self.build(mode="STAGES")

    def test_run_mode_builds_a_real_dataset_and_report(self):
        """The button's whole path with the real pipeline: Blender's glTF export and poses, then
        `scene2nerf run FOLDER` (tiny settings) to a finished report with finite numbers."""
        self.build(mesh_format="GLTF", mode="RUN", quick=True, extra_args="--spp 8 --steps 20")
        run = os.path.join(self.folder(), "run")
        with open(os.path.join(run, "metrics.json"), encoding="utf-8") as f:
            metrics = json.load(f)
        # The scene's two cameras are the views (one train, one test), rendered at its 96×64.
        self.assertEqual((metrics["views"], metrics["width"], metrics["height"]), (2, 96, 64))
        for row in metrics["components"]:
            self.assertTrue(math.isfinite(row["psnr_exact"]) and math.isfinite(row["ssim_exact"]), row)
        self.assertTrue(os.path.isfile(os.path.join(run, "report.html")))
        with open(os.path.join(run, "cameras.json"), encoding="utf-8") as f:
            frames = json.load(f)["frames"]
        # The cameras reach the CLI in the glTF's Y-up frame: Blender (x, y, z) is (x, z, -y).
        for frame, cam in zip(frames, self.cams):
            t = cam.matrix_world.translation
            got = [row[3] for row in frame["transform_matrix"][:3]]
            for a, b in zip(got, (t.x, t.z, -t.y)):
                self.assertAlmostEqual(a, b, delta=1e-5)

    def test_missing_binary_and_missing_target_are_clear_errors(self):
        harness.preferences().binary_path = os.path.join(self.tmp, "nowhere", "scene2nerf")
        with self.assertRaisesRegex(RuntimeError, "not an executable file"):
            self.build()
        harness.preferences().binary_path = harness.binary()
        bpy.context.view_layer.objects.active = None
        with self.assertRaisesRegex(RuntimeError, "no active object"):
            self.build()

    def test_output_folder_from_preferences(self):
        harness.preferences().output_dir = os.path.join(self.tmp, "prefs-out")
        with self.assertRaises(RuntimeError):
            self.build(output_dir="", extra_args=BOGUS)
        expected = os.path.join(self.tmp, "prefs-out", bpy.path.clean_name(bpy.context.scene.name))
        self.assertTrue(os.path.isfile(os.path.join(expected, "scene2nerf_export.json")))

    def test_panel_settings_are_used_when_no_property_is_given(self):
        settings = bpy.context.scene.scene2nerf.dataset
        settings.output_dir = self.tmp
        settings.mesh_format = "GLTF"
        settings.extra_args = BOGUS
        with self.assertRaises(RuntimeError):
            bpy.ops.scene2nerf.build_dataset()
        self.assertTrue(os.path.isfile(os.path.join(self.folder(), "scene.glb")))


if __name__ == "__main__":
    unittest.main()
