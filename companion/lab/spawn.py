"""Start the demo's processes by forking a process that has already imported everything (the lab only).

A lockstep flight of scenario (a) takes about 1.3 s, but starting its two processes costs more: each new
interpreter imports numpy, scipy (under filterpy), pymavlink, osqp and daqp again. A campaign worker pays
that once: :func:`preload` imports the modules both programs use, and :class:`ForkedProcess` then starts
each side of a run with ``os.fork()``. The child is still a separate process with its own sockets, pid and
process group, that runs exactly the entry point the exec'd command would (``main(argv)`` of
``companion.cli`` or ``sim_vehicle.cli``) and meets the other side only over MAVLink on loopback. What it
skips is only the interpreter start and the imports; ``tests/test_campaign.py`` checks that a forked
lockstep flight gives the same ground truth as the exec'd one for the same seed.

:class:`ForkedProcess` has the part of :class:`subprocess.Popen`'s interface that ``run_demo`` uses
(``pid``, ``returncode``, ``poll``, ``wait``, ``send_signal``, ``terminate``, ``kill``). Commands that are
not a ``python -c "... from ENTRY import main ..."`` line are exec'd as usual by :func:`fork_popen`.

Forking a process that runs other threads is only safe if the child touches no lock those threads held;
the child here calls one ``main`` and leaves with ``os._exit``. The campaign's local pool workers are
single-threaded. Dask workers are not (their event loop runs in a thread): ``--spawn exec`` is there for a
cluster where that matters.
"""

from __future__ import annotations

import importlib
import logging
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import IO, Any, NoReturn, Sequence

# what the two programs import before they open a link (the heavy part of their start-up)
PRELOAD = (
    "numpy", "scipy.linalg", "filterpy.kalman", "osqp", "daqp", "yaml",
    "pymavlink.mavutil", "pymavlink.dialects.v20.common", "pymavlink.dialects.v20.ardupilotmega",
    "companion.cli", "companion.cli.fly", "companion.runtime.flight",
    "sim_vehicle.cli", "sim_vehicle.server",
)

_ENTRY = re.compile(r"from ([A-Za-z_][\w.]*) import main; sys\.exit\(main\(sys\.argv\[1:\]\)\)")
_MODULE = re.compile(r"^[A-Za-z_][\w.]*$")


def preload(modules: Sequence[str] = PRELOAD) -> list[str]:
    """Import ``modules`` now (missing optional ones are skipped); return the names that imported."""
    done = []
    for name in modules:
        try:
            importlib.import_module(name)
        except ImportError:
            continue
        done.append(name)
    return done


def entry_of(cmd: Sequence[str]) -> tuple[str, list[str]] | None:
    """``(module, argv)`` for ``[python, -c, "... from M import main ..."] + argv`` or ``[python, -m, M] + argv``."""
    if len(cmd) >= 3 and cmd[0] == sys.executable:
        if cmd[1] == "-c":
            m = _ENTRY.search(cmd[2])
            if m:
                return m.group(1), list(cmd[3:])
        if cmd[1] == "-m" and _MODULE.match(cmd[2]):
            mod = cmd[2]
            try:
                importlib.import_module(mod + ".__main__")
                mod = mod + ".__main__"
            except ImportError:
                pass
            return mod, list(cmd[3:])
    return None


class ForkedProcess:
    """A child started with ``os.fork()`` that runs ``module.main(argv)`` and exits with its code."""

    def __init__(self, module: str, argv: list[str], *, stdout: IO[bytes] | int | None = None,
                 stderr: int | IO[bytes] | None = None, env: dict[str, str] | None = None,
                 cwd: str | os.PathLike | None = None, start_new_session: bool = False,
                 preexec_fn: Any = None) -> None:
        self.args = [module, *argv]
        self.returncode: int | None = None
        out_fd = stdout.fileno() if hasattr(stdout, "fileno") else stdout
        err_fd = out_fd if stderr == subprocess.STDOUT else (stderr.fileno() if hasattr(stderr, "fileno") else stderr)
        for s in (sys.stdout, sys.stderr):
            s.flush()
        pid = os.fork()
        if pid == 0:  # the child: never returns
            _run_child(module, argv, out_fd, err_fd, env, cwd, start_new_session, preexec_fn)
        self.pid = pid

    def _reap(self, flags: int) -> int | None:
        if self.returncode is not None:
            return self.returncode
        try:
            pid, status = os.waitpid(self.pid, flags)
        except ChildProcessError:
            self.returncode = self.returncode if self.returncode is not None else 1
            return self.returncode
        if pid == 0:
            return None
        self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def poll(self) -> int | None:
        return self._reap(os.WNOHANG)

    def wait(self, timeout: float | None = None) -> int:
        if timeout is None:
            rc = self._reap(0)
            assert rc is not None
            return rc
        end = time.monotonic() + timeout
        while True:
            rc = self._reap(os.WNOHANG)
            if rc is not None:
                return rc
            if time.monotonic() >= end:
                raise subprocess.TimeoutExpired(self.args, timeout)
            time.sleep(0.005)

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            try:
                os.kill(self.pid, sig)
            except ProcessLookupError:
                pass

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        # the whole group: a child that started its own children takes them with it
        if self.poll() is None:
            try:
                os.killpg(self.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                self.send_signal(signal.SIGKILL)


def _run_child(module: str, argv: list[str], out_fd: int | None, err_fd: int | None, env: dict[str, str] | None,
               cwd: str | os.PathLike | None, start_new_session: bool, preexec_fn: Any) -> NoReturn:
    """The forked child of :class:`ForkedProcess`: its own process group, the given streams, environment and
    directory, a fresh interpreter's signal handlers and logging, then ``module.main(argv)``; it leaves with
    ``os._exit`` and that code, whatever happened."""
    code = 1
    try:
        if start_new_session:
            os.setsid()  # as subprocess.Popen(start_new_session=True)
        else:
            os.setpgid(0, 0)  # at least its own process group, for the kill paths
        if preexec_fn is not None:
            preexec_fn()
        for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGCHLD, signal.SIGPIPE):
            signal.signal(sig, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        if isinstance(out_fd, int):
            os.dup2(out_fd, 1)
        if isinstance(err_fd, int):
            os.dup2(err_fd, 2)
        # the parent's sys.stdout may be a wrapper that is not fd 1 (a test runner's capture, say)
        sys.stdout = open(1, "w", encoding="utf-8", errors="backslashreplace", closefd=False)
        sys.stderr = open(2, "w", encoding="utf-8", errors="backslashreplace", closefd=False)
        # a fresh interpreter's logging, as the exec'd command has: the parent's handlers write to its
        # own streams (a test runner's capture, a campaign's log) and its root level may hide the
        # child's INFO lines (its start-up stages, one of which companion demo waits for)
        root = logging.getLogger()
        for h in list(root.handlers):
            root.removeHandler(h)
        root.setLevel(logging.WARNING)
        if env is not None:
            os.environ.clear()
            os.environ.update(env)
        if cwd is not None:
            os.chdir(cwd)
        sys.argv = [module, *argv]
        main = importlib.import_module(module).main
        code = int(main(list(argv)) or 0)
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    except KeyboardInterrupt:
        code = 128 + signal.SIGINT
    except BaseException:  # noqa: BLE001 - the child reports and exits, whatever happened
        import traceback

        traceback.print_exc()
        code = 1
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(code)


def fork_popen(cmd: Sequence[str], **kw: Any) -> ForkedProcess | subprocess.Popen:
    """``subprocess.Popen``'s signature: fork for a Python entry point, exec anything else."""
    ent = entry_of(cmd)
    if ent is None or os.name != "posix":
        return subprocess.Popen(list(cmd), **kw)
    cwd = kw.get("cwd")
    return ForkedProcess(ent[0], ent[1], stdout=kw.get("stdout"), stderr=kw.get("stderr"), env=kw.get("env"),
                         cwd=str(cwd) if isinstance(cwd, Path) else cwd,
                         start_new_session=bool(kw.get("start_new_session", False)), preexec_fn=kw.get("preexec_fn"))
