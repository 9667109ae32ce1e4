"""Shared fixtures. ``process_groups``: start test processes each in its own process group and always kill
every group at teardown, also when the test fails or times out (pytest-timeout's signal method raises in
the test, so teardown runs), so that no vehicle or companion outlives its test and loads the rest of a run.
The helpers live in tests/procgroups.py (a module of its own name: tests/sitl has a conftest too)."""

from __future__ import annotations

import pytest

from procgroups import ACTIVE, ProcessGroups, become_subreaper, leftover_processes, live_descendants, wait_for_text  # noqa: F401

SUBREAPER = become_subreaper()  # orphaned grandchildren come back to pytest, so the check below sees them

# multiprocessing's resource tracker is pytest's own helper process: Python starts it with the first process
# pool (the campaign's tests) and it lives exactly as long as this interpreter. Started here, before any test,
# so that the leftover check below counts it as pytest's, not as the first pool test's.
from multiprocessing import resource_tracker as _resource_tracker  # noqa: E402

_resource_tracker.ensure_running()


@pytest.fixture
def process_groups():
    """Every test has it (autouse below): its process groups are killed at teardown, and then any process
    the test started that is still running (outside those groups too: a Popen of its own, a grandchild) is
    killed and the test fails for leaving it behind."""
    before = set(live_descendants())
    groups = ProcessGroups()
    try:
        yield groups
    finally:
        groups.kill_all()
        left = leftover_processes(before)
        if left:
            pytest.fail("the test left processes running (killed now): "
                        + "; ".join(f"{pid}: {cmd[:160]}" for pid, cmd in sorted(left.items())), pytrace=False)


@pytest.fixture(autouse=True)
def _active_process_groups(process_groups):
    ACTIVE.append(process_groups)
    try:
        yield
    finally:
        ACTIVE.remove(process_groups)


class LockstepFlights:
    """Lockstep flights of scenario (a) that several tests compare (issue 18: run once, shared): seed 3, a 10 s
    lockstep timeout (on a loaded machine the start-up's pauses must not let the vehicle go on without the
    companion's answer), each kind flown once per session, on first use:

    - ``cli(1)``, ``cli(2)``: ``companion demo`` as a command (three fresh interpreters: the demo, the vehicle
      and the companion on UDP), tests/test_defects_19.py's repeatability pair;
    - ``fork()``: ``run_demo`` with the campaign's forked children (two processes on UDP);
    - ``inproc()``: ``run_inprocess`` (both sides in this process on the in-memory link).

    Each returns ``(out_dir, result)``: the run's folder and its DemoResult (for ``cli``, a namespace with the
    same ``summary``, ``companion_exit``, ``vehicle_exit``)."""

    SEED = 3

    def __init__(self, root):
        self.root = root
        self.vehicle_cfg = root / "vehicle.yaml"
        self.vehicle_cfg.write_text("timing:\n  lockstep_timeout_s: 10.0\n")
        self._done: dict = {}

    def _once(self, key, fly):
        if key not in self._done:
            self._done[key] = fly(self.root / str(key))
        return self._done[key]

    def cli(self, n: int):
        import json
        import subprocess
        import sys
        from pathlib import Path
        from types import SimpleNamespace

        repo = Path(__file__).resolve().parents[1]

        def fly(out):
            r = subprocess.run([sys.executable, "-m", "companion", "demo", "--scenario",
                                str(repo / "config/scenarios/a.yaml"), "--out", str(out), "--seed", str(self.SEED),
                                "--vehicle-config", str(self.vehicle_cfg), "--timeout", "600"],
                               capture_output=True, text=True, timeout=900, cwd=repo)
            assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
            s = json.loads((out / "summary.json").read_text())
            return out, SimpleNamespace(summary=s, companion_exit=s["companion_exit_code"], vehicle_exit=0,
                                        returncode=r.returncode, stderr=r.stderr)

        return self._once(f"cli{n}", fly)

    def _options(self, out):
        from pathlib import Path

        from companion.lab.demo import DemoOptions

        scen = Path(__file__).resolve().parents[1] / "config" / "scenarios" / "a.yaml"
        return DemoOptions(scenario_path=scen, out_dir=out, seed=self.SEED, vehicle_config=self.vehicle_cfg,
                           plots=False)

    def fork(self):
        from companion.config import load_scenario
        from companion.lab.demo import run_demo
        from companion.lab.spawn import fork_popen, preload

        def fly(out):
            preload()
            opts = self._options(out)
            opts.spawn = fork_popen
            return out, run_demo(opts, load_scenario(opts.scenario_path))

        return self._once("fork", fly)

    def inproc(self):
        from companion.config import load_scenario
        from companion.lab.inproc import run_inprocess

        def fly(out):
            opts = self._options(out)
            return out, run_inprocess(opts, load_scenario(opts.scenario_path))

        return self._once("inproc", fly)


@pytest.fixture(scope="session")
def lockstep_a(tmp_path_factory):
    return LockstepFlights(tmp_path_factory.mktemp("lockstep_a"))


@pytest.fixture(scope="session")
def ardupilot_readme(tmp_path_factory):
    """The README's ArduPilot demo command (``companion demo --vehicle-config config/vehicle_ardupilot.yaml --tcp``),
    flown once per session for the tests that assert on it: tests/test_ardupilot_demo.py's goal-and-thrust-map and
    GUID_TIMEOUT tests, and tests/test_tlog.py's tcp case (both sides' .tlog over ArduPilot's tcpin). Each of the
    three used to fly this same command (the tlog one with the default personality over --tcp). Returns
    ``(folder, CompletedProcess)``; the run is in ``folder / "run"``. Exit codes are asserted by the tests."""
    from demos import ardupilot_demo

    tmp = tmp_path_factory.mktemp("ardupilot_readme")
    return tmp, ardupilot_demo(tmp / "run")
