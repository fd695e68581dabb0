"""Shared set-up for the add-on's tests in real Blender (the `bpy` module from PyPI).

Importing this module isolates Blender from the real home (HOME and BLENDER_USER_RESOURCES
point at a temporary folder unless the caller set them) and installs the add-on the way a user
does. `SCENE2NERF_TEST_INSTALL` chooses how: `legacy` (the default) links the `blender_addon/`
folder as `scripts/addons/scene2nerf` of those user resources and enables it with
`addon_utils.enable`; `extension` builds the extension zip (build_extension.py) and installs it
with Blender's own "Install from Disk" operator into the `user_default` repository. Tests then build scenes and call the operators in
EXEC mode, as a button press does headless. `SCENE2NERF_BIN` is the real `scene2nerf` binary
that cargo built (tests/cli/blender.rs passes it); tests that need it fail without it.
"""

import os
import sys
import tempfile

ADDON_DIR = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
REPO_DIR = os.path.dirname(ADDON_DIR)
INSTALL = os.environ.get("SCENE2NERF_TEST_INSTALL", "legacy")
if INSTALL not in ("legacy", "extension"):
    raise RuntimeError(f"SCENE2NERF_TEST_INSTALL must be legacy or extension, not {INSTALL!r}")
# The add-on's module name, which is also its preferences' key.
MODULE = "scene2nerf" if INSTALL == "legacy" else "bl_ext.user_default.scene2nerf"


def _isolate_from_home():
    if not os.environ.get("BLENDER_USER_RESOURCES"):
        tmp = tempfile.mkdtemp(prefix="scene2nerf-blender-")
        os.environ["HOME"] = tmp
        os.environ["BLENDER_USER_RESOURCES"] = os.path.join(tmp, "resources")


def _link_addon():
    """Links the add-on folder into the user add-ons, as a user installing it by hand does.

    Done before `import bpy`: Blender puts the user add-on folder on `sys.path` at start-up
    only if it exists then.
    """
    addons = os.path.join(os.environ["BLENDER_USER_RESOURCES"], "scripts", "addons")
    os.makedirs(addons, exist_ok=True)
    link = os.path.join(addons, "scene2nerf")
    if os.path.islink(link) and os.path.realpath(link) != os.path.realpath(ADDON_DIR):
        os.unlink(link)
    if not os.path.exists(link):
        try:
            os.symlink(ADDON_DIR, link)
        except FileExistsError:
            pass
    return addons


_isolate_from_home()
_ADDONS = _link_addon() if INSTALL == "legacy" else None

import bpy  # noqa: E402  (first: it puts Blender's own modules, addon_utils among them, on sys.path)
import addon_utils  # noqa: E402
from bpy_extras.object_utils import world_to_camera_view  # noqa: E402,F401
from mathutils import Matrix, Vector  # noqa: E402,F401


def install_and_enable():
    """Installs and enables the add-on as INSTALL says; returns its module."""
    if MODULE in bpy.context.preferences.addons:
        return sys.modules[MODULE]
    if INSTALL == "extension":
        return _install_extension()
    if os.path.realpath(bpy.utils.user_resource("SCRIPTS", path="addons")) != os.path.realpath(_ADDONS):
        raise RuntimeError("Blender's user add-on folder is not the one the add-on was linked into")

    def fail(exc):
        raise exc

    module = addon_utils.enable(MODULE, default_set=True, handle_error=fail)
    if module is None:
        raise RuntimeError(f"addon_utils.enable({MODULE!r}) returned None")
    return module


def _install_extension():
    sys.path.insert(0, ADDON_DIR)
    import build_extension

    sys.path.remove(ADDON_DIR)
    out = tempfile.mkdtemp(prefix="scene2nerf-extension-")
    zip_path = build_extension.build(out)
    result = bpy.ops.extensions.package_install_files(
        filepath=zip_path, repo="user_default", enable_on_install=True)
    if result != {"FINISHED"} or MODULE not in bpy.context.preferences.addons:
        raise RuntimeError(f"installing {zip_path} as an extension failed: {result}")
    return sys.modules[MODULE]


addon = install_and_enable()


def binary():
    """The real scene2nerf binary under test."""
    path = os.environ.get("SCENE2NERF_BIN")
    if not path or not os.path.isfile(path):
        raise RuntimeError(
            "SCENE2NERF_BIN must name the scene2nerf binary (cargo nextest runs these tests with it; "
            f"by hand: python {os.path.join(ADDON_DIR, 'tests', 'run.py')} --bin target/debug/scene2nerf)"
        )
    return path


def preferences():
    return bpy.context.preferences.addons[MODULE].preferences


def clean_scene(resolution=(640, 480)):
    """An empty scene with known render settings; the add-on's preferences set to the binary."""
    for datablocks in (bpy.data.objects, bpy.data.cameras, bpy.data.meshes, bpy.data.collections,
                       bpy.data.actions, bpy.data.curves, bpy.data.lights):
        for item in list(datablocks):
            datablocks.remove(item)
    scene = bpy.context.scene
    scene.camera = None
    r = scene.render
    r.resolution_x, r.resolution_y = resolution
    r.resolution_percentage = 100
    r.pixel_aspect_x = r.pixel_aspect_y = 1.0
    scene.frame_start, scene.frame_end, scene.frame_step = 1, 250, 1
    scene.frame_set(1)
    settings = scene.scene2nerf
    for group in (settings.sweep, settings.dataset):
        for prop in group.bl_rna.properties:
            if prop.identifier != "rna_type" and not prop.is_readonly:
                group.property_unset(prop.identifier)
    prefs = preferences()
    prefs.binary_path = os.environ.get("SCENE2NERF_BIN", "")
    prefs.output_dir = ""
    prefs.open_output = False
    return scene


def add_camera(name, location=(0, 0, 0), rotation=(0, 0, 0), **data):
    cam = bpy.data.cameras.new(name)
    for key, value in data.items():
        setattr(cam, key, value)
    obj = bpy.data.objects.new(name, cam)
    bpy.context.scene.collection.objects.link(obj)
    obj.location = location
    obj.rotation_euler = rotation
    return obj


def add_primitive(kind, name, **kwargs):
    """A mesh primitive made by Blender's own operator (`cube`, `uv_sphere`, `monkey`, ...)."""
    getattr(bpy.ops.mesh, f"primitive_{kind}_add")(**kwargs)
    obj = bpy.context.view_layer.objects.active
    obj.name = name
    return obj


def pixel_of(scene, cam_obj, point):
    """Where Blender projects a world point, in pixels with a top-left origin and v down.

    `world_to_camera_view` gives normalised frame coordinates with a bottom-left origin; the
    image is the effective resolution (percentage applied).
    """
    r = scene.render
    w = r.resolution_x * r.resolution_percentage / 100
    h = r.resolution_y * r.resolution_percentage / 100
    p = world_to_camera_view(scene, cam_obj, Vector(point))
    return (p.x * w, (1.0 - p.y) * h, p.z)


def select_only(objects, active=None):
    for o in bpy.context.view_layer.objects:
        o.select_set(False)
    for o in objects:
        o.select_set(True)
    bpy.context.view_layer.objects.active = active if active is not None else (objects[0] if objects else None)


def temp_dir(test):
    """A temporary folder removed when `test` (a TestCase) ends."""
    tmp = tempfile.TemporaryDirectory(prefix="scene2nerf-test-")
    test.addCleanup(tmp.cleanup)
    return tmp.name
