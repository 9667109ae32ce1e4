"""Process-group helpers for the tests (tests/conftest.py makes them fixtures). ``ProcessGroups``: start test processes each in its own process group and always kill
every group at teardown, also when the test fails or times out (pytest-timeout's signal method raises in
the test, so teardown runs), so that no vehicle or companion outlives its test and loads the rest of a run."""

from __future__ import annotations

import os
import signal
import subprocess
import time

class ProcessGroups:
    def __init__(self) -> None:
        self.procs: list[subprocess.Popen] = []

    def start(self, cmd: list[str], **kwargs) -> subprocess.Popen:
        """``subprocess.Popen(cmd, **kwargs)`` as the leader of a new process group (session)."""
        kwargs["start_new_session"] = True
        p = subprocess.Popen(cmd, **kwargs)
        self.procs.append(p)
        return p

    @staticmethod
    def signal_group(p: subprocess.Popen, sig: int) -> None:
        try:
            os.killpg(p.pid, sig)
        except (ProcessLookupError, PermissionError):
            pass

    def kill_all(self, grace_s: float = 5.0) -> None:
        """SIGTERM every group (a companion holds and stops streaming, a vehicle writes its truth), then
        SIGKILL every group after ``grace_s``, and reap."""
        for p in self.procs:
            if p.poll() is None:
                self.signal_group(p, signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        for p in self.procs:
            try:
                p.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
        for p in self.procs:
            self.signal_group(p, signal.SIGKILL)  # the leader, and anything it left in its group
            try:
                p.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                pass


ACTIVE: list[ProcessGroups] = []  # the running test's groups (helpers such as test_session.Run start in it)


def wait_for_text(path, text: str, timeout_s: float, proc: subprocess.Popen | None = None) -> bool:
    """Readiness, not a sleep: poll ``path`` until it contains ``text`` (False after ``timeout_s`` or when
    ``proc`` has exited without writing it)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            if text in open(path, errors="replace").read():
                return True
        except OSError:
            pass
        if proc is not None and proc.poll() is not None:
            try:
                return text in open(path, errors="replace").read()
            except OSError:
                return False
        time.sleep(0.02)
    return False


def udp_port_bound(port: int, host_hex: str = "0100007F") -> bool:
    """Whether a UDP socket is bound to 127.0.0.1:``port`` (Linux: /proc/net/udp; no bind of our own, which
    could race the process that is about to bind it)."""
    want = f"{host_hex}:{port:04X}"
    try:
        with open("/proc/net/udp") as fh:
            return any(ln.split()[1] == want for ln in fh.readlines()[1:] if len(ln.split()) > 1)
    except OSError:
        return False


def wait_for_udp_port(port: int, timeout_s: float, proc: subprocess.Popen | None = None) -> bool:
    """Readiness, not a sleep: poll until ``port`` is bound on 127.0.0.1 (False after ``timeout_s`` or when
    ``proc`` has exited)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if udp_port_bound(port):
            return True
        if proc is not None and proc.poll() is not None:
            return False
        time.sleep(0.02)
    return False
