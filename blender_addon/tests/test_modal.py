"""Build dataset's UI path: the modal operator that polls the background job on a timer.

Headless Blender runs no modal operators or timers, so these tests drive the operator's own
`modal()` and `_finish()` with stand-ins for the window manager and workspace (which record
the status bar, progress and timer calls) and a real Job running the real binary. They check
what a user sees: status text while running, Esc cancels, the timer and progress bar are
removed, and the outcome is a report.
"""

import sys
import time
import types
import unittest

import harness
from harness import bpy

operators = harness.addon.operators
cli = harness.addon.cli


class Recorder:
    def __init__(self):
        self.calls = []

    def __getattr__(self, name):
        return lambda *args, **kwargs: self.calls.append((name, args))


class FakeOperator:
    modal = operators.SCENE2NERF_OT_build_dataset.modal
    _finish = operators.SCENE2NERF_OT_build_dataset._finish

    def __init__(self, folder):
        self._timer = "timer"
        self.folder = folder
        self.reports = []

    def report(self, kind, message):
        self.reports.append((set(kind), message))


def event(kind, value="NOTHING"):
    return types.SimpleNamespace(type=kind, value=value)


class ModalTest(unittest.TestCase):
    def setUp(self):
        harness.clean_scene()
        self.tmp = harness.temp_dir(self)
        self.wm, self.workspace = Recorder(), Recorder()
        self.context = types.SimpleNamespace(window_manager=self.wm, workspace=self.workspace,
                                             preferences=bpy.context.preferences)
        self.op = FakeOperator(self.tmp)
        self.addCleanup(self._stop)

    def _stop(self):
        job = operators._running["job"]
        if job is not None:
            job.cancel()
            operators._running["job"] = None

    def drive(self, job, events=(), timeout=30):
        """Feeds timer events (and `events` once) until the operator stops running."""
        operators._running["job"] = job
        job.start()
        pending = list(events)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            result = self.op.modal(self.context, pending.pop(0) if pending else event("TIMER"))
            if result != {"PASS_THROUGH"}:
                return result
            time.sleep(0.02)
        self.fail("the modal operator never finished")

    def assert_cleaned_up(self):
        self.assertIn(("event_timer_remove", ("timer",)), self.wm.calls)
        self.assertIn(("progress_end", ()), self.wm.calls)
        self.assertEqual(self.workspace.calls[-1], ("status_text_set", (None,)))
        self.assertIsNone(operators._running["job"])

    def test_success(self):
        job = cli.Job([("version", [harness.binary(), "--version"]), ("again", [harness.binary(), "--version"])])
        self.assertEqual(self.drive(job), {"FINISHED"})
        self.assert_cleaned_up()
        self.assertEqual(self.op.reports[-1][0], {"INFO"})
        self.assertIn("scene2nerf finished", self.op.reports[-1][1])

    def test_failure_is_an_error_report(self):
        job = cli.Job([("run", [harness.binary(), "run", "--definitely-not-a-flag"])])
        self.assertEqual(self.drive(job), {"CANCELLED"})
        self.assert_cleaned_up()
        kind, message = self.op.reports[-1]
        self.assertEqual(kind, {"ERROR"})
        self.assertIn("error: unexpected argument", message)

    def test_status_while_running_and_escape_cancels(self):
        job = cli.Job([("render", [sys.executable, "-u", "-c", "print('view 1/8', flush=True); import time; time.sleep(60)"])])
        operators._running["job"] = job
        job.start()
        deadline = time.monotonic() + 10
        while job.last_line() != "view 1/8" and time.monotonic() < deadline:
            time.sleep(0.01)
        self.assertEqual(self.op.modal(self.context, event("TIMER")), {"PASS_THROUGH"})
        self.assertEqual(self.workspace.calls[-1], ("status_text_set", ("scene2nerf render (step 1/1): view 1/8  (Esc: cancel)",)))
        self.assertEqual(self.wm.calls[-1], ("progress_update", (0,)))
        self.assertEqual(self.op.modal(self.context, event("MOUSEMOVE")), {"PASS_THROUGH"}, "the UI keeps its events")
        t0 = time.monotonic()
        result = self.op.modal(self.context, event("ESC", "PRESS"))
        self.assertLess(time.monotonic() - t0, 6)
        self.assertEqual(result, {"CANCELLED"})
        self.assert_cleaned_up()
        self.assertEqual(self.op.reports[-1], ({"WARNING"}, "scene2nerf build cancelled"))

    def test_a_second_build_is_refused_while_one_runs(self):
        operators._running["job"] = cli.Job([])
        with self.assertRaisesRegex(RuntimeError, "already running"):
            bpy.ops.scene2nerf.build_dataset(output_dir=self.tmp)
        operators._running["job"] = None

    def test_cancel_operator(self):
        job = cli.Job([("sleep", [sys.executable, "-c", "import time; time.sleep(60)"])])
        operators._running["job"] = job
        job.start()
        self.assertEqual(bpy.ops.scene2nerf.cancel_build(), {"FINISHED"})
        self.assertEqual(job.state, "cancelled")
        operators._running["job"] = None
        with self.assertRaises(RuntimeError):  # poll() fails: nothing to cancel
            bpy.ops.scene2nerf.cancel_build()


if __name__ == "__main__":
    unittest.main()
