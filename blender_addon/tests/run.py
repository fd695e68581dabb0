"""Runs the add-on's tests in real Blender: `python run.py --bin PATH [MODULE ...]`.

PATH is the scene2nerf binary the tests call (cargo's `CARGO_BIN_EXE_scene2nerf`); MODULEs are
test module names in this folder (default: all `test_*.py`). Exits non-zero when a test fails,
and with status 3 when `bpy` cannot be imported, so a caller can tell "skipped" from "failed".
"""

import argparse
import importlib.util
import os
import sys
import tempfile
import unittest

HERE = os.path.dirname(os.path.abspath(__file__))


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--bin", help="the scene2nerf binary (default: $SCENE2NERF_BIN)")
    parser.add_argument("modules", nargs="*")
    args = parser.parse_args()
    if args.bin:
        os.environ["SCENE2NERF_BIN"] = os.path.abspath(args.bin)
    if not os.environ.get("BLENDER_USER_RESOURCES"):
        # Blender reads and writes its user folders at import: never the real home's.
        tmp = tempfile.mkdtemp(prefix="scene2nerf-blender-")
        os.environ["HOME"] = tmp
        os.environ["BLENDER_USER_RESOURCES"] = os.path.join(tmp, "resources")
    # Only looked up, not imported: harness.py must set up the user folders before Blender starts.
    if importlib.util.find_spec("bpy") is None:
        print(f"SKIPPED: no bpy module for {sys.executable} (pip install bpy)", file=sys.stderr)
        return 3
    sys.path.insert(0, HERE)
    loader = unittest.defaultTestLoader
    if args.modules:
        suite = unittest.TestSuite(loader.loadTestsFromName(m) for m in args.modules)
    else:
        suite = loader.discover(HERE, pattern="test_*.py", top_level_dir=HERE)
    result = unittest.TextTestRunner(verbosity=2, stream=sys.stderr).run(suite)
    if result.testsRun == 0:
        print("no test ran", file=sys.stderr)
        return 1
    return 0 if result.wasSuccessful() else 1


if __name__ == "__main__":
    sys.exit(main())
