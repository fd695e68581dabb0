"""Registration in real Blender: the add-on enables, exposes its operators, panel and
preferences, draws without error, and disables cleanly. Run under both install modes
(legacy add-on folder and extension zip; see harness.py).
"""

import ast
import os
import sys
import tomllib
import unittest
import zipfile

import harness
from harness import bpy

import addon_utils


class RecordingLayout:
    """A stand-in for `UILayout` (panels are never drawn headless) that checks every call:
    each `prop` names a real property of its data, each `operator` a registered operator."""

    def __init__(self, test, calls=None):
        self.test = test
        self.calls = calls if calls is not None else []

    def _child(self, *args, **kwargs):
        return RecordingLayout(self.test, self.calls)

    box = column = row = split = _child

    def label(self, text="", icon="NONE"):
        self.calls.append(("label", text))

    def prop(self, data, name, **kwargs):
        self.test.assertIn(name, data.bl_rna.properties.keys(), f"{type(data).__name__} has no property {name}")
        self.calls.append(("prop", name))

    def operator(self, idname, **kwargs):
        group, name = idname.split(".")
        self.test.assertIn(name, dir(getattr(bpy.ops, group)), f"no operator {idname}")
        self.calls.append(("operator", idname))


class PanelStub:
    def __init__(self, layout):
        self.layout = layout


class RegisterTest(unittest.TestCase):
    def setUp(self):
        harness.clean_scene()

    def test_enabled_with_operators_panel_and_preferences(self):
        self.assertIn(harness.MODULE, bpy.context.preferences.addons)
        for name in ("export_poses", "import_poses", "sweep", "build_dataset", "cancel_build"):
            self.assertIn(name, dir(bpy.ops.scene2nerf))
        panel = bpy.types.VIEW3D_PT_scene2nerf
        self.assertEqual((panel.bl_space_type, panel.bl_region_type, panel.bl_category), ("VIEW_3D", "UI", "scene2nerf"))
        prefs = harness.preferences()
        for name in ("binary_path", "output_dir", "open_output"):
            self.assertIn(name, prefs.bl_rna.properties.keys())

    def test_defaults_match_the_cli_defaults(self):
        sweep = bpy.context.scene.scene2nerf.sweep
        defaults = harness.addon.cli.SweepOptions()
        self.assertEqual(sweep.count, defaults.count)
        self.assertEqual(sweep.pattern.lower(), defaults.pattern)
        self.assertAlmostEqual(sweep.margin, defaults.margin, places=6)
        self.assertEqual((sweep.start_angle, sweep.end_angle), (defaults.start_angle_deg, defaults.end_angle_deg))
        self.assertEqual(sweep.elevation, defaults.elevation_deg)

    def test_panel_draws_every_state(self):
        settings = bpy.context.scene.scene2nerf
        panel_cls = bpy.types.VIEW3D_PT_scene2nerf
        seen = set()
        for pattern in ("RING", "SPIRAL", "RANDOM"):
            for mode in ("RUN", "STAGES"):
                settings.sweep.pattern = pattern
                settings.dataset.mode = mode
                layout = RecordingLayout(self)
                panel_cls.draw(PanelStub(layout), bpy.context)
                seen.update(layout.calls)
        for expected in (("prop", "elevation_end"), ("prop", "seed"), ("prop", "quick"), ("prop", "spp"),
                         ("operator", "scene2nerf.sweep"), ("operator", "scene2nerf.build_dataset"),
                         ("operator", "scene2nerf.export_poses"), ("operator", "scene2nerf.import_poses")):
            self.assertIn(expected, seen)
        # While a build runs the panel shows its status and a Cancel button instead.
        operators = harness.addon.operators
        job = harness.addon.cli.Job([("run", ["true"])])
        operators._running["job"] = job
        try:
            layout = RecordingLayout(self)
            panel_cls.draw(PanelStub(layout), bpy.context)
        finally:
            operators._running["job"] = None
        self.assertIn(("operator", "scene2nerf.cancel_build"), layout.calls)
        self.assertNotIn(("operator", "scene2nerf.build_dataset"), layout.calls)

    def test_preferences_show_which_binary_is_used(self):
        # AddonPreferences.draw only reads its properties and `self.layout`: call it on a plain
        # object holding both, since the real preferences' layout exists only in a window.
        prefs_cls = type(harness.preferences())

        class Prefs:
            bl_rna = prefs_cls.bl_rna
            output_dir = ""
            open_output = True

        stub = Prefs()
        stub.layout = RecordingLayout(self)
        stub.binary_path = harness.binary()
        prefs_cls.draw(stub, bpy.context)
        self.assertIn(("label", f"Using: {os.path.abspath(harness.binary())}"), stub.layout.calls)
        stub.binary_path = "/nonexistent/scene2nerf"
        stub.layout.calls.clear()
        prefs_cls.draw(stub, bpy.context)
        self.assertTrue(any(kind == "label" and "not an executable file" in text for kind, text in stub.layout.calls))

    def test_manifest_and_bl_info_agree(self):
        with open(os.path.join(harness.ADDON_DIR, "blender_manifest.toml"), "rb") as f:
            manifest = tomllib.load(f)
        for key in ("schema_version", "id", "version", "name", "tagline", "maintainer", "type",
                    "blender_version_min", "license"):
            self.assertIn(key, manifest)
        self.assertEqual(manifest["type"], "add-on")
        # Blender rejects taglines over 64 characters or ending in punctuation.
        self.assertLessEqual(len(manifest["tagline"]), 64)
        self.assertNotIn(manifest["tagline"][-1], ".!?")
        self.assertTrue(all(lic.startswith("SPDX:") for lic in manifest["license"]))
        # Read from the source: Blender drops `bl_info` from a module it loads as an extension.
        with open(os.path.join(harness.ADDON_DIR, "__init__.py"), encoding="utf-8") as f:
            tree = ast.parse(f.read())
        bl_info = next(ast.literal_eval(node.value) for node in tree.body
                       if isinstance(node, ast.Assign) and getattr(node.targets[0], "id", None) == "bl_info")
        self.assertEqual(".".join(map(str, bl_info["version"])), manifest["version"])
        self.assertEqual(".".join(map(str, bl_info["blender"])), manifest["blender_version_min"])

    def test_extension_zip_holds_the_add_on_only(self):
        sys.path.insert(0, harness.ADDON_DIR)
        try:
            import build_extension
        finally:
            sys.path.remove(harness.ADDON_DIR)
        path = build_extension.build(harness.temp_dir(self))
        self.assertTrue(path.endswith("scene2nerf-0.1.0.zip"), path)
        with zipfile.ZipFile(path) as z:
            names = set(z.namelist())
        self.assertEqual(names, {"__init__.py", "blender_manifest.toml", "cli.py", "dataset.py", "operators.py",
                                 "panel.py", "poses.py", "properties.py"})

    def test_disable_and_enable_again(self):
        bpy.context.scene.scene2nerf.sweep.count = 17
        addon_utils.disable(harness.MODULE, default_set=True)
        try:
            self.assertNotIn(harness.MODULE, bpy.context.preferences.addons)
            self.assertFalse(hasattr(bpy.types.Scene, "scene2nerf"))
            self.assertFalse(hasattr(bpy.types, "VIEW3D_PT_scene2nerf"))
        finally:
            addon_utils.enable(harness.MODULE, default_set=True)
        self.assertIn(harness.MODULE, bpy.context.preferences.addons)
        # The options live in the scene (the .blend file), so they survive a disable.
        self.assertEqual(bpy.context.scene.scene2nerf.sweep.count, 17)
        harness.addon = sys.modules[harness.MODULE]


if __name__ == "__main__":
    unittest.main()
