"""The add-on's bridge to the CLI: exact command lines, finding the binary, the background job.

The job runs the real scene2nerf binary (cargo's build): `--version` to succeed, an unknown
flag to fail the way the CLI really fails (clap's `error:` line, exit status 2).
"""

import os
import shlex
import stat
import sys
import time
import unittest

import harness

cli = harness.addon.cli


class CommandLineTest(unittest.TestCase):
    def test_sweep_command_names_every_option(self):
        options = cli.SweepOptions(count=24, pattern="spiral", start_angle_deg=-90.0, end_angle_deg=270.0,
                                   elevation_deg=10.0, elevation_end_deg=70.5, margin=1.25, fov_deg=40.0,
                                   width=320, height=240, up="z", seed=7)
        argv = cli.sweep_command("/bin/s2n", "/t/scene.json", "Suzanne 2", "/t/out.json", options)
        self.assertEqual(argv, [
            "/bin/s2n", "sweep", "--fit", "/t/scene.json", "--object", "Suzanne 2", "--count", "24",
            "--pattern", "spiral", "--start-angle", "-90", "--end-angle", "270", "--elevation", "10",
            "--margin", "1.25", "--up", "z", "--elevation-end", "70.5", "--fov", "40",
            "--width", "320", "--height", "240", "--seed", "7", "--to", "blender", "-o", "/t/out.json",
        ])

    def test_sweep_command_leaves_out_unset_options(self):
        argv = cli.sweep_command("s", "in.json", "Cube", "out.json", cli.SweepOptions(count=3))
        for flag in ("--elevation-end", "--fov", "--width", "--height", "--seed"):
            self.assertNotIn(flag, argv)
        self.assertEqual(argv[-4:], ["--to", "blender", "-o", "out.json"])

    def test_sweep_command_rejects_unknown_choices(self):
        with self.assertRaisesRegex(ValueError, "unknown sweep pattern 'zigzag'"):
            cli.sweep_command("s", "a", "b", "c", cli.SweepOptions(pattern="zigzag"))
        with self.assertRaisesRegex(ValueError, "unknown up axis 'x'"):
            cli.sweep_command("s", "a", "b", "c", cli.SweepOptions(up="x"))

    def test_dataset_commands(self):
        layout = {"mesh": "scene.obj", "poses": "poses.json", "mesh_axes": {"forward": "-z", "up": "y"}}
        run = cli.dataset_commands("/b/s", "/d/out", layout, cli.DatasetOptions(mode="run", quick=True))
        self.assertEqual(run, [("run", ["/b/s", "run", "/d/out", "-o", "/d/out/run", "--quick"])])
        stages = cli.dataset_commands("/b/s", "/d/out", layout, cli.DatasetOptions(
            mode="stages", export_format="nerfstudio", width=64, height=48, spp=16, extra_args="--seed 3 --name 'a b'"))
        extra = ["--seed", "3", "--name", "a b"]
        self.assertEqual(stages, [
            ("poses", ["/b/s", "convert", "/d/out/poses.json", "--to", "blender", "-o", "/d/out/poses_mesh_frame.json",
                       "--forward", "-Z", "--up", "Y"]),
            ("render", ["/b/s", "render", "/d/out/scene.obj", "--poses", "/d/out/poses_mesh_frame.json",
                        "-o", "/d/out/render", "--width", "64", "--height", "48", "--spp", "16", *extra]),
            ("separate", ["/b/s", "separate", "/d/out/render", "-o", "/d/out/separate", *extra]),
            ("export", ["/b/s", "export", "/d/out", "--format", "nerfstudio", "-o", "/d/out/dataset", *extra]),
        ])
        with self.assertRaisesRegex(ValueError, "unknown export format"):
            cli.dataset_commands("s", "d", layout, cli.DatasetOptions(mode="stages", export_format="colmap"))

    def test_import_command(self):
        self.assertEqual(cli.import_command("s", "/d/t.json", "/o/c.json"),
                         ["s", "convert", "/d/t.json", "--to", "blender", "-o", "/o/c.json"])
        self.assertEqual(
            cli.import_command("s", "t.json", "c.json", from_format="nerf-synthetic", axes="y-up-to-blender",
                               width=800, height=600),
            ["s", "convert", "t.json", "--to", "blender", "-o", "c.json", "--from", "nerf-synthetic",
             "--axes", "y-up-to-blender", "--width", "800", "--height", "600"])
        with self.assertRaisesRegex(ValueError, "unknown pose format 'colmap'"):
            cli.import_command("s", "a", "b", from_format="colmap")

    def test_numbers_are_written_as_the_cli_reads_them(self):
        self.assertEqual(cli._number(3), "3")
        self.assertEqual(cli._number(3.0), "3")
        self.assertEqual(cli._number(-0.125), "-0.125")
        self.assertEqual(cli._number(1e-7), "1e-07")
        with self.assertRaises(TypeError):
            cli._number(True)


class FindBinaryTest(unittest.TestCase):
    def test_configured_path(self):
        real = harness.binary()
        self.assertEqual(cli.find_binary(real), os.path.abspath(real))
        self.assertEqual(cli.find_binary(os.path.dirname(real)), os.path.abspath(real), "a folder holding it")

    def test_configured_path_that_is_not_executable(self):
        tmp = harness.temp_dir(self)
        path = os.path.join(tmp, "scene2nerf")
        with open(path, "w") as f:
            f.write("not a program")
        os.chmod(path, stat.S_IRUSR | stat.S_IWUSR)
        with self.assertRaisesRegex(cli.CliError, "not an executable file: " + path):
            cli.find_binary(path)
        with self.assertRaisesRegex(cli.CliError, "not an executable file"):
            cli.find_binary(os.path.join(tmp, "missing"))

    def test_path_lookup(self):
        old = os.environ.get("PATH", "")
        try:
            os.environ["PATH"] = harness.temp_dir(self)
            with self.assertRaisesRegex(cli.CliError, "not on PATH"):
                cli.find_binary("")
            os.environ["PATH"] = os.path.dirname(harness.binary())
            self.assertEqual(os.path.realpath(cli.find_binary("")), os.path.realpath(harness.binary()))
        finally:
            os.environ["PATH"] = old


class JobTest(unittest.TestCase):
    def setUp(self):
        self.tmp = harness.temp_dir(self)
        self.bin = harness.binary()

    def test_success_is_logged(self):
        log = os.path.join(self.tmp, "build.log")
        job = cli.Job([("version", [self.bin, "--version"])], cwd=self.tmp, log_path=log).start()
        self.assertEqual(job.wait(), "done")
        self.assertEqual(job.progress(), 1.0)
        self.assertIsNone(job.error)
        self.assertRegex(job.last_line(), r"^scene2nerf \d+\.\d+\.\d+")
        with open(log) as f:
            lines = f.read().splitlines()
        self.assertEqual(lines[0], "$ " + shlex.join([self.bin, "--version"]))
        self.assertRegex(lines[1], r"^scene2nerf ")

    def test_failure_reports_the_cli_error_and_stops_the_chain(self):
        marker = os.path.join(self.tmp, "third-ran")
        commands = [
            ("first", [self.bin, "--version"]),
            ("second", [self.bin, "convert", "--definitely-not-a-flag"]),
            ("third", [sys.executable, "-c", f"open({marker!r}, 'w')"]),
        ]
        log = os.path.join(self.tmp, "build.log")
        job = cli.Job(commands, cwd=self.tmp, log_path=log).start()
        self.assertEqual(job.wait(), "failed")
        self.assertEqual(job.index, 1)
        self.assertIn("error: unexpected argument '--definitely-not-a-flag'", job.error)
        self.assertIn("exited with status 2", job.error)
        self.assertIn(shlex.join(commands[1][1]), job.error)
        self.assertFalse(os.path.exists(marker), "nothing runs after a failed step")
        self.assertAlmostEqual(job.progress(), 1 / 3)

    def test_missing_program_is_a_failed_job(self):
        job = cli.Job([("render", [os.path.join(self.tmp, "no-such-binary"), "render"])]).start()
        self.assertEqual(job.poll(), "failed")
        self.assertIn("cannot run", job.error)
        self.assertIn("render step", job.error)

    def test_cancel_stops_a_running_command_and_poll_never_blocks(self):
        job = cli.Job([("sleep", [sys.executable, "-u", "-c", "print('working', flush=True); import time; time.sleep(60)"])]).start()
        deadline = time.monotonic() + 10
        while job.last_line() != "working" and time.monotonic() < deadline:
            time.sleep(0.01)
        t0 = time.monotonic()
        self.assertEqual(job.poll(), "running")
        # A Blender timer calls poll() in the UI thread: it must return at once (10 ms is
        # generous for a non-blocking check; a blocked poll would take the full 60 s).
        self.assertLess(time.monotonic() - t0, 0.01)
        self.assertEqual(job.status(), "scene2nerf sleep (step 1/1): working")
        job.cancel()
        self.assertEqual(job.state, "cancelled")
        self.assertLess(time.monotonic() - t0, 6)

    def test_run_checked(self):
        self.assertRegex(cli.run_checked([self.bin, "--version"]), r"^scene2nerf ")
        with self.assertRaisesRegex(cli.CliError, "(?s)unrecognized subcommand 'frobnicate'.*exited with status 2"):
            cli.run_checked([self.bin, "frobnicate"])
        with self.assertRaisesRegex(cli.CliError, "no such file"):
            cli.run_checked([os.path.join(self.tmp, "missing")])


if __name__ == "__main__":
    unittest.main()
