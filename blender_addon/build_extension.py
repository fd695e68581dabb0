"""Builds the Blender extension zip: `python blender_addon/build_extension.py [-o DIR]`.

Writes DIR/scene2nerf-VERSION.zip (DIR defaults to the current folder) with the add-on's
files at the zip's root, as Blender 4.2+ installs extensions (Preferences > Get Extensions >
Install from Disk), leaving out what `[build] paths_exclude_pattern` in blender_manifest.toml
excludes. Needs only Python 3.11+ (tomllib), not Blender. Prints the zip's path.
"""

import argparse
import fnmatch
import os
import sys
import tomllib
import zipfile

HERE = os.path.dirname(os.path.abspath(__file__))


def excluded(rel, patterns):
    """Whether `rel` (a path relative to the add-on, '/'-separated) matches an exclude pattern.

    Patterns follow the manifest's gitignore-like rules as far as this add-on uses them: a
    leading '/' anchors at the add-on root, a trailing '/' names a folder at any depth.
    """
    parts = rel.split("/")
    for pattern in patterns:
        if pattern.endswith("/"):
            name = pattern.strip("/")
            folders = parts[:-1]
            if pattern.startswith("/"):
                if folders and fnmatch.fnmatch(folders[0], name):
                    return True
            elif any(fnmatch.fnmatch(p, name) for p in folders):
                return True
        elif pattern.startswith("/"):
            if fnmatch.fnmatch(rel, pattern[1:]):
                return True
        elif any(fnmatch.fnmatch(p, pattern) for p in parts):
            return True
    return False


def build(out_dir):
    with open(os.path.join(HERE, "blender_manifest.toml"), "rb") as f:
        manifest = tomllib.load(f)
    patterns = manifest.get("build", {}).get("paths_exclude_pattern", [])
    os.makedirs(out_dir, exist_ok=True)
    path = os.path.join(out_dir, f"{manifest['id']}-{manifest['version']}.zip")
    tmp = path + ".part"
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        for root, dirs, files in os.walk(HERE):
            dirs.sort()
            for name in sorted(files):
                full = os.path.join(root, name)
                rel = os.path.relpath(full, HERE).replace(os.sep, "/")
                if not excluded(rel, patterns) and not name.endswith((".pyc", ".zip", ".part")):
                    z.write(full, rel)
    os.replace(tmp, path)
    return path


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-o", "--output", default=".", help="folder the zip is written to")
    args = parser.parse_args()
    print(build(args.output))
    return 0


if __name__ == "__main__":
    sys.exit(main())
