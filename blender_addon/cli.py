"""The add-on's bridge to the `scene2nerf` command line; plain Python, no `bpy`.

Blender never computes a pose or a projection itself: it calls the same binary a user runs in a
terminal (`sweep`, `convert`, `run`, `render`, `separate`, `export`), so Blender and the CLI can
never disagree. This module finds that binary, builds each command line from plain option
structs (so tests can assert the exact argv), and runs a sequence of commands in a background
process that a timer polls, so Blender's UI never freezes. Stage before: the operators that
exported the scene. Stage after: the files the CLI writes.
"""

import collections
import dataclasses
import os
import shlex
import shutil
import subprocess
import threading
import time

BINARY_NAME = "scene2nerf"

# The sweep patterns and up axes `scene2nerf sweep` accepts (its --pattern and --up).
SWEEP_PATTERNS = ("ring", "arc", "spiral", "hemisphere", "random")
UP_AXES = ("z", "y")
# The pose formats `scene2nerf convert --from` reads.
POSE_FORMATS = ("blender", "mitsuba-xml", "mitsuba-vec", "nerf-synthetic", "instant-ngp", "nerfstudio")
# `convert --axes` presets that bring a Y-up world (Blender's OBJ/glTF exports) back to Blender's.
AXES_PRESETS = ("y-up-to-blender", "blender-to-y-up")
# The dataset layouts `scene2nerf export --format` writes.
EXPORT_FORMATS = ("nerf-synthetic", "instant-ngp", "nerfstudio")


class CliError(RuntimeError):
    """The binary could not be found or run, or a command failed; the message says which."""


def find_binary(configured=""):
    """The path of the `scene2nerf` binary: `configured` if set, else the one on PATH.

    Raises CliError saying where it looked, so the user knows what to fix.
    """
    if configured:
        path = os.path.abspath(os.path.expanduser(configured))
        if os.path.isdir(path):
            path = os.path.join(path, BINARY_NAME)
        if not (os.path.isfile(path) and os.access(path, os.X_OK)):
            raise CliError(
                f"the scene2nerf binary set in the add-on preferences is not an executable file: {path}"
            )
        return path
    found = shutil.which(BINARY_NAME)
    if not found:
        raise CliError(
            "the scene2nerf binary is not on PATH; install it (cargo install --path .) or set its "
            "path in Preferences > Add-ons > scene2nerf"
        )
    return found


def _number(value):
    """A number as the CLI reads it: integers without a decimal point, floats by repr."""
    if isinstance(value, bool):
        raise TypeError("a flag value cannot be a bool")
    if isinstance(value, int) or (isinstance(value, float) and value.is_integer() and abs(value) < 1e15):
        return str(int(value))
    return repr(float(value))


@dataclasses.dataclass
class SweepOptions:
    """The options of `scene2nerf sweep --fit`, as the Sweep operator sets them.

    Angles in degrees; `fov_deg` is the field of view the CLI fits the object to; `margin` is
    how much room the object leaves in the frame (1.1 = 10 % around it).
    """

    count: int = 100
    pattern: str = "ring"
    start_angle_deg: float = 0.0
    end_angle_deg: float = 360.0
    elevation_deg: float = 30.0
    elevation_end_deg: float = None
    margin: float = 1.1
    fov_deg: float = None
    width: int = None
    height: int = None
    up: str = "z"
    seed: int = None


def sweep_command(binary, scene_json, object_name, output_json, options):
    """The argv of `scene2nerf sweep` fitting `object_name` of `scene_json`, writing blender JSON."""
    if options.pattern not in SWEEP_PATTERNS:
        raise ValueError(f"unknown sweep pattern {options.pattern!r}; expected one of {SWEEP_PATTERNS}")
    if options.up not in UP_AXES:
        raise ValueError(f"unknown up axis {options.up!r}; expected one of {UP_AXES}")
    argv = [
        binary, "sweep",
        "--fit", str(scene_json),
        "--object", object_name,
        "--count", _number(options.count),
        "--pattern", options.pattern,
        "--start-angle", _number(options.start_angle_deg),
        "--end-angle", _number(options.end_angle_deg),
        "--elevation", _number(options.elevation_deg),
        "--margin", _number(options.margin),
        "--up", options.up,
    ]
    if options.elevation_end_deg is not None:
        argv += ["--elevation-end", _number(options.elevation_end_deg)]
    if options.fov_deg is not None:
        argv += ["--fov", _number(options.fov_deg)]
    if options.width is not None:
        argv += ["--width", _number(options.width)]
    if options.height is not None:
        argv += ["--height", _number(options.height)]
    if options.seed is not None:
        argv += ["--seed", _number(options.seed)]
    argv += ["--to", "blender", "-o", str(output_json)]
    return argv


def import_command(binary, input_path, output_json, from_format=None, axes=None, width=None, height=None):
    """The argv of `scene2nerf convert` turning any pose file into blender JSON for import.

    `width`/`height` are the image size a NeRF-synthetic file does not store; ORTHO cameras
    cannot come from the pinhole formats, so none are skipped here.
    """
    if from_format is not None and from_format not in POSE_FORMATS:
        raise ValueError(f"unknown pose format {from_format!r}; expected one of {POSE_FORMATS}")
    if axes is not None and axes not in AXES_PRESETS:
        raise ValueError(f"unknown axes preset {axes!r}; expected one of {AXES_PRESETS}")
    argv = [binary, "convert", str(input_path), "--to", "blender", "-o", str(output_json)]
    if from_format is not None:
        argv += ["--from", from_format]
    if axes is not None:
        argv += ["--axes", axes]
    if width is not None:
        argv += ["--width", _number(width)]
    if height is not None:
        argv += ["--height", _number(height)]
    return argv


@dataclasses.dataclass
class DatasetOptions:
    """How Build dataset runs the pipeline on an exported folder.

    `mode` "run" hands the whole folder to `scene2nerf run`; "stages" renders the exported
    cameras with `render`, then `separate`s and `export`s them. `extra_args` are appended to
    every command verbatim (split like a shell would), for flags the panel does not show.
    """

    mode: str = "run"
    quick: bool = False
    export_format: str = "nerf-synthetic"
    width: int = None
    height: int = None
    spp: int = None
    extra_args: str = ""


def dataset_commands(binary, export_dir, layout, options):
    """The argv list of every command Build dataset runs, in order, with a short label each.

    `layout` is the export manifest (dataset.py): it names the mesh and pose files inside
    `export_dir` and the axes the mesh exporter wrote. Outputs go to subfolders of
    `export_dir`: `run/` for the whole pipeline; for the stages, `poses_mesh_frame.json` (the
    poses converted into the mesh file's axes, so meshes and cameras share one world),
    `render/`, `separate/` and `dataset/`. `extra_args` go to the pipeline commands, not to
    that conversion.
    """
    extra = shlex.split(options.extra_args) if options.extra_args else []
    d = os.path.abspath(export_dir)
    if options.mode == "run":
        argv = [binary, "run", d, "-o", os.path.join(d, "run")]
        if options.quick:
            argv.append("--quick")
        return [("run", argv + extra)]
    if options.mode != "stages":
        raise ValueError(f"unknown pipeline mode {options.mode!r}; expected run or stages")
    if options.export_format not in EXPORT_FORMATS:
        raise ValueError(f"unknown export format {options.export_format!r}; expected one of {EXPORT_FORMATS}")
    axes = layout["mesh_axes"]
    poses_mesh_frame = os.path.join(d, "poses_mesh_frame.json")
    convert = [binary, "convert", os.path.join(d, layout["poses"]), "--to", "blender", "-o", poses_mesh_frame,
               "--forward", axes["forward"].upper(), "--up", axes["up"].upper()]
    render = [binary, "render", os.path.join(d, layout["mesh"]), "--poses", poses_mesh_frame,
              "-o", os.path.join(d, "render")]
    if options.width is not None:
        render += ["--width", _number(options.width)]
    if options.height is not None:
        render += ["--height", _number(options.height)]
    if options.spp is not None:
        render += ["--spp", _number(options.spp)]
    separate = [binary, "separate", os.path.join(d, "render"), "-o", os.path.join(d, "separate")]
    export = [binary, "export", d, "--format", options.export_format, "-o", os.path.join(d, "dataset")]
    return [("poses", convert), ("render", render + extra), ("separate", separate + extra),
            ("export", export + extra)]


def run_checked(argv, cwd=None, timeout=None):
    """Runs one short command to completion; returns its stdout or raises CliError with stderr.

    For quick calls (`sweep`, `convert`) where blocking for a fraction of a second is fine.
    """
    try:
        proc = subprocess.run(argv, cwd=cwd, capture_output=True, text=True, timeout=timeout)
    except FileNotFoundError:
        raise CliError(f"cannot run {argv[0]}: no such file") from None
    except PermissionError:
        raise CliError(f"cannot run {argv[0]}: not executable") from None
    except subprocess.TimeoutExpired:
        raise CliError(f"{shlex.join(argv)} did not finish within {timeout} s") from None
    if proc.returncode != 0:
        raise CliError(failure_message(argv, proc.returncode, proc.stderr.splitlines() or proc.stdout.splitlines()))
    return proc.stdout


def failure_message(argv, returncode, lines, keep=8):
    """What a failed command tells the user: the CLI's own error lines first, then the command.

    The CLI prints `error: <context chain>` as its last words, which is the part worth reading;
    the command line is there so the user can re-run it in a terminal.
    """
    tail = [l for l in lines if l.strip()][-keep:]
    errors = [l for l in tail if l.startswith("error")]
    shown = errors or tail
    detail = "\n".join(shown) if shown else "(no output)"
    return f"{detail}\n(scene2nerf exited with status {returncode}: {shlex.join(argv)})"


class Job:
    """A sequence of commands run one after another in the background.

    `poll()` never blocks: a Blender timer calls it and shows `status()` in the status bar.
    Output lines of every command go to `log_path` (if given) and the last ones are kept for
    error messages. States: "pending", "running", "done", "failed", "cancelled".
    """

    def __init__(self, commands, cwd=None, log_path=None, keep_lines=200):
        self.commands = list(commands)
        self.cwd = cwd
        self.log_path = log_path
        self.state = "pending"
        self.error = None
        self.index = -1
        self.lines = collections.deque(maxlen=keep_lines)
        self.started = None
        self.finished = None
        self._proc = None
        self._reader = None
        self._log = None
        self._lock = threading.Lock()

    @property
    def total(self):
        return len(self.commands)

    def start(self):
        """Starts the first command; a failure to start is a failed job, not an exception."""
        self.started = time.monotonic()
        if self.log_path:
            self._log = open(self.log_path, "w", encoding="utf-8")
        self.state = "running"
        self._start_next()
        return self

    def _start_next(self):
        self.index += 1
        if self.index >= len(self.commands):
            self._finish("done")
            return
        label, argv = self.commands[self.index]
        self._write_log(f"$ {shlex.join(argv)}")
        try:
            self._proc = subprocess.Popen(
                argv, cwd=self.cwd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL, text=True, bufsize=1, errors="replace",
            )
        except OSError as e:
            self.error = f"cannot run {argv[0]} for the {label} step: {e.strerror or e}"
            self._finish("failed")
            return
        self._reader = threading.Thread(target=self._read, args=(self._proc,), daemon=True)
        self._reader.start()

    def _read(self, proc):
        for line in proc.stdout:
            line = line.rstrip("\n")
            with self._lock:
                self.lines.append(line)
            self._write_log(line)
        proc.stdout.close()

    def _write_log(self, line):
        if self._log:
            with self._lock:
                self._log.write(line + "\n")
                self._log.flush()

    def _finish(self, state):
        self.state = state
        self.finished = time.monotonic()
        self._proc = None
        if self._log:
            self._log.close()
            self._log = None

    def poll(self):
        """Advances the job if its current command ended; returns the state."""
        if self.state != "running":
            return self.state
        code = self._proc.poll()
        if code is None:
            return self.state
        self._reader.join()
        label, argv = self.commands[self.index]
        if code != 0:
            with self._lock:
                lines = list(self.lines)
            self.error = failure_message(argv, code, lines)
            self._finish("failed")
            return self.state
        self._start_next()
        return self.state

    def wait(self, interval=0.05):
        """Polls until the job ends (for scripts and background Blender); returns the state."""
        while self.poll() == "running":
            time.sleep(interval)
        return self.state

    def cancel(self):
        """Stops the running command (terminate, then kill after 5 s) and ends the job."""
        proc = self._proc
        if proc is not None and proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        if self._reader is not None:
            self._reader.join(timeout=5)
        if self.state == "running":
            self._finish("cancelled")

    def last_line(self):
        with self._lock:
            for line in reversed(self.lines):
                if line.strip():
                    return line.strip()
        return ""

    def status(self):
        """One line for Blender's status bar: step k of n, its label, the latest output."""
        if self.index < 0 or self.index >= len(self.commands):
            return f"scene2nerf: {self.state}"
        label = self.commands[self.index][0]
        text = f"scene2nerf {label} (step {self.index + 1}/{len(self.commands)})"
        last = self.last_line()
        if last:
            text += f": {last[:120]}"
        return text

    def progress(self):
        """Fraction of the commands finished, in [0, 1]."""
        if not self.commands:
            return 1.0
        done = len(self.commands) if self.state == "done" else max(self.index, 0)
        return done / len(self.commands)
