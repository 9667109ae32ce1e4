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


# ---- no process left behind: every test's descendants are checked after its teardown (tests/conftest.py)

PR_SET_CHILD_SUBREAPER = 36


def become_subreaper() -> bool:
    """Make this (pytest) process the subreaper of its descendants (Linux prctl): a grandchild whose parent
    died (a vehicle whose demo was killed) is then re-parented here instead of to init, so that the check
    below still sees it. False where that is not available."""
    try:
        import ctypes
        import ctypes.util

        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        return libc.prctl(PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _proc_table() -> dict[int, tuple[int, str]]:
    """pid -> (ppid, state) of every process (Linux /proc)."""
    out: dict[int, tuple[int, str]] = {}
    for name in os.listdir("/proc"):
        if not name.isdigit():
            continue
        try:
            with open(f"/proc/{name}/stat", "rb") as fh:
                rest = fh.read().rsplit(b")", 1)[1].split()
        except (OSError, IndexError):
            continue
        out[int(name)] = (int(rest[1]), rest[0].decode())
    return out


def _cmdline(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as fh:
            return fh.read().replace(b"\0", b" ").decode(errors="replace").strip()
    except OSError:
        return "?"


def live_descendants(root: int | None = None) -> dict[int, str]:
    """The running (not zombie) descendants of ``root`` (default: this process): pid -> command line."""
    root = os.getpid() if root is None else root
    table = _proc_table()
    kids: dict[int, list[int]] = {}
    for pid, (ppid, _) in table.items():
        kids.setdefault(ppid, []).append(pid)
    out, todo = {}, list(kids.get(root, []))
    while todo:
        pid = todo.pop()
        if table[pid][1] != "Z":
            out[pid] = _cmdline(pid)
        todo += kids.get(pid, [])
    return out


def reap_zombie_children() -> None:
    """Reap this process's zombie children (orphans re-parented to the subreaper have no Popen to do it)."""
    me = os.getpid()
    for pid, (ppid, state) in _proc_table().items():
        if ppid == me and state == "Z":
            try:
                os.waitpid(pid, os.WNOHANG)
            except ChildProcessError:
                pass


# tests/test_procgroups.py's inner pytest sets this: its leaked processes are sleeps, which have no truth to write
LEFTOVER_GRACE_ENV = "SUITE_LEFTOVER_GRACE_S"


def leftover_processes(before: set[int], grace_s: float | None = None) -> dict[int, str]:
    """Descendants started since ``before`` that are still running ``grace_s`` after the test's teardown
    (default 10 s, or $SUITE_LEFTOVER_GRACE_S: a vehicle may take a few seconds to write its truth on SIGTERM);
    those are killed (SIGKILL, with their group) and returned, so that the test can be failed for leaving them."""
    if grace_s is None:
        grace_s = float(os.environ.get(LEFTOVER_GRACE_ENV, "10.0"))
    deadline = time.monotonic() + grace_s
    reap_zombie_children()
    left = {p: c for p, c in live_descendants().items() if p not in before}
    while left and time.monotonic() < deadline:
        time.sleep(0.1)
        reap_zombie_children()
        left = {p: c for p, c in live_descendants().items() if p not in before}
    own_group = os.getpgid(0)
    for pid in left:
        try:
            group = os.getpgid(pid)
            if group != own_group:  # a group of its own: it and whatever it started (never pytest's own group)
                os.killpg(group, signal.SIGKILL)
            os.kill(pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError, OSError):
            pass
    if left:
        time.sleep(0.2)
        reap_zombie_children()
    return left
