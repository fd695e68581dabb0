"""Times the add-on's operators in real Blender: `python bench_addon.py --bin PATH`.

Not a test (speed never goes in tests): prints a table of each operator's wall time on
scenes of growing size -- Export poses (cameras), Sweep (the CLI call plus creating the
cameras), Import poses and Build dataset's export step (OBJ and glTF of a subdivided mesh).
"""

import argparse
import os
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--bin", required=True)
    args = parser.parse_args()
    os.environ["SCENE2NERF_BIN"] = os.path.abspath(args.bin)
    sys.path.insert(0, HERE)
    import harness
    from harness import bpy

    tmp = tempfile.mkdtemp(prefix="scene2nerf-bench-")
    rows = []

    def timed(label, n, fn, repeat=3):
        best = float("inf")
        for _ in range(repeat):
            t0 = time.perf_counter()
            fn()
            best = min(best, time.perf_counter() - t0)
        rows.append((label, n, best))
        print(f"ROW {label:40s} {n:8d} {best:9.3f}", file=sys.stderr, flush=True)

    for count in (10, 200, 1000):
        harness.clean_scene((800, 800))
        suzanne = harness.add_primitive("monkey", "Suzanne")
        harness.select_only([suzanne])
        timed("sweep (CLI + create cameras)", count,
              lambda: bpy.ops.scene2nerf.sweep(count=count, pattern="RING"))
        path = os.path.join(tmp, f"poses_{count}.json")
        timed("export poses", count, lambda: bpy.ops.scene2nerf.export_poses(filepath=path))
        timed("import poses (CLI convert + create)", count,
              lambda: bpy.ops.scene2nerf.import_poses(filepath=path, collection_name="imported"))
    for levels in (0, 2, 4):
        harness.clean_scene((800, 800))
        suzanne = harness.add_primitive("monkey", "Suzanne")
        suzanne.modifiers.new("Subdivision", "SUBSURF").levels = levels
        harness.select_only([suzanne])
        depsgraph = bpy.context.evaluated_depsgraph_get()
        vertices = len(suzanne.evaluated_get(depsgraph).data.vertices)
        for fmt in ("OBJ", "GLTF"):
            folder = os.path.join(tmp, f"ds_{levels}_{fmt}")
            timed(f"dataset export {fmt}", vertices,
                  lambda: harness.addon.dataset.export_folder(
                      bpy.context, folder, fmt, [], [suzanne], "Suzanne", [suzanne]), repeat=1)
    print(f"\nBlender {bpy.app.version_string}, best of 3 (export: 1 run), wall time on a shared 2-core machine")
    print(f"{'operation':40s} {'n':>8s} {'seconds':>9s}")
    for label, n, seconds in rows:
        print(f"{label:40s} {n:8d} {seconds:9.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
