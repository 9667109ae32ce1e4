"""Shared fixtures. ``process_groups``: start test processes each in its own process group and always kill
every group at teardown, also when the test fails or times out (pytest-timeout's signal method raises in
the test, so teardown runs), so that no vehicle or companion outlives its test and loads the rest of a run.
The helpers live in tests/procgroups.py (a module of its own name: tests/sitl has a conftest too)."""

from __future__ import annotations

import pytest

from procgroups import ACTIVE, ProcessGroups, wait_for_text  # noqa: F401  (wait_for_text: re-exported)


@pytest.fixture
def process_groups():
    groups = ProcessGroups()
    try:
        yield groups
    finally:
        groups.kill_all()


@pytest.fixture(autouse=True)
def _active_process_groups(process_groups):
    ACTIVE.append(process_groups)
    try:
        yield
    finally:
        ACTIVE.remove(process_groups)
