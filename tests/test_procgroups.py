"""The suite's own guard (tests/conftest.py, tests/procgroups.py): a test that leaves a process running, a
child of its own or an orphaned grandchild, fails at teardown and the process is killed; a clean test passes."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from procgroups import live_descendants

TESTS = Path(__file__).resolve().parent


@pytest.mark.timeout(180)
def test_a_process_left_behind_fails_its_test_and_is_killed(tmp_path):
    (tmp_path / "conftest.py").write_text(textwrap.dedent(f"""
        import importlib.util, sys
        sys.path.insert(0, {str(TESTS)!r})
        spec = importlib.util.spec_from_file_location("suite_conftest", {str(TESTS / "conftest.py")!r})
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        process_groups, _active_process_groups = mod.process_groups, mod._active_process_groups
    """))
    marker = f"leak-probe-{tmp_path.name}"
    (tmp_path / "test_probe.py").write_text(textwrap.dedent(f"""
        import subprocess, sys
        SLEEP = [sys.executable, "-c", "import time; time.sleep(300)", {marker!r}]
        def test_leaks_a_child():
            subprocess.Popen(SLEEP)
        def test_leaks_an_orphaned_grandchild():
            subprocess.run([sys.executable, "-c", "import subprocess, sys; "
                            "subprocess.Popen(%r, start_new_session=True)" % (SLEEP,)])
        def test_clean(process_groups):
            process_groups.start(SLEEP)  # killed with its group at teardown: not left behind
    """))
    # the inner suite's leftover grace is 1 s instead of 10 s (its leaks are sleeps, with no truth to write on
    # SIGTERM): the two leaking tests still fail only after the grace, and the clean one's group is killed first
    env = dict(os.environ, SUITE_LEFTOVER_GRACE_S="1.0")
    out = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "no:xdist",
                          str(tmp_path)], capture_output=True, text=True, timeout=150, cwd=tmp_path, env=env)
    text = out.stdout + out.stderr
    assert out.returncode == 1, text
    assert "ERROR at teardown of test_leaks_a_child" in text
    assert "ERROR at teardown of test_leaks_an_orphaned_grandchild" in text
    assert "test_clean" not in "".join(ln for ln in text.splitlines() if ln.startswith("ERROR"))
    assert "3 passed, 2 errors" in text
    assert not any(marker in cmd for cmd in live_descendants(1).values())  # all of them killed
