"""Shared fixtures. ``process_groups``: start test processes each in its own process group and always kill
every group at teardown, also when the test fails or times out (pytest-timeout's signal method raises in
the test, so teardown runs), so that no vehicle or companion outlives its test and loads the rest of a run.
The helpers live in tests/procgroups.py (a module of its own name: tests/sitl has a conftest too)."""

from __future__ import annotations

import pytest

from procgroups import ACTIVE, ProcessGroups, become_subreaper, leftover_processes, live_descendants, wait_for_text  # noqa: F401

SUBREAPER = become_subreaper()  # orphaned grandchildren come back to pytest, so the check below sees them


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
