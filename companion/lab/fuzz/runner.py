"""``companion fuzz --target vehicle|companion --frames N --seed S [--out DIR] [--scenario PATH] [--only CLASS,...]``

Starts the target process with a real peer on loopback UDP (vehicle: the bundled sim-vehicle in lockstep,
flown in OFFBOARD by a trivial client; companion: ``companion fly`` against the bundled vehicle), waits for the
mission to start, throws N seeded fuzz frames at the target's own socket from a separate socket, stops the
processes with SIGTERM and writes DIR/summary.json (= DIR/fuzz_report.json; a short table on stdout): frames sent per class, the target's
reject counters against what they must at least be, exit codes, setpoints the fuzzer saw the companion send
(non-finite, out of range), and the vehicle's ground truth (non-finite or out-of-limit thrust / moment, thrust
flown in OFFBOARD that the real client never sent).

Exit codes: 0 every check passed, 1 a check failed (the report says which), 2 usage, 8 a process could not be
started or died before the fuzzing began.

The frames are :mod:`companion.lab.fuzz.frames`, the sender :mod:`~companion.lab.fuzz.sender`, the checks
:mod:`~companion.lab.fuzz.report`; this module starts the processes, runs the fuzzing and holds the command line.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Callable

import numpy as np
import yaml

from companion.exit_codes import ExitCode
from companion.lab.fuzz.frames import generate, hello_frame
from companion.lab.fuzz.report import check_truth, counter_checks, send_part, steps_setpoints, vehicle_limits
from companion.lab.fuzz.sender import FuzzSender, SendReport, udp_sockets, udp_stats_for_port
from companion.resources import config_path

REPO_ROOT = Path(__file__).resolve().parents[3]
# after the frames, the companion must go on answering: this many more setpoints, waited for up to the timeout
AFTER_FUZZ_SETPOINTS = 100
AFTER_FUZZ_TIMEOUT_S = 30.0
DEFAULT_SCENARIO = {"vehicle": config_path("scenarios/c.yaml"), "companion": config_path("scenarios/a.yaml")}


EXIT_CODES = {
    ExitCode.OK: "every check passed",
    ExitCode.FAILURE: "a check failed (the table and OUT/summary.json say which)",
    ExitCode.USAGE: "usage: a bad command line",
    ExitCode.PROCESS: "a process could not be started or died before the fuzzing began",
    ExitCode.INTERRUPTED: "SIGINT (Ctrl-C): the processes stopped, no report",
}


def _parser() -> argparse.ArgumentParser:
    from companion.exit_codes import help_epilog

    p = argparse.ArgumentParser(prog="companion fuzz", description=__doc__.split("\n\n")[1],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=help_epilog(EXIT_CODES))
    p.add_argument("--target", required=True, choices=("vehicle", "companion"))
    p.add_argument("--frames", type=int, default=10000, help="fuzz datagrams to send (>= 0)")
    p.add_argument("--seed", type=int, default=1,
                   help="seed of the fuzz frames and of the vehicle's noise (default 1, as companion demo and sim-vehicle)")
    p.add_argument("--out", default=None, help="output directory (default runs/fuzz-TARGET-SEED)")
    p.add_argument("--scenario", default=None, help="scenario YAML (default c for the vehicle, a for the companion)")
    p.add_argument("--only", default=None, help="comma-separated fuzz classes (default: all)")
    p.add_argument("--start-timeout-s", type=float, default=60.0, help="wait this long for the mission to start")
    return p


# ------------------------------------------------------------------------------------------------- helpers
def _env() -> dict:
    return dict(os.environ, PYTHONPATH=str(REPO_ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
                PYTHONFAULTHANDLER="1")


def _stop(proc: subprocess.Popen | None, timeout_s: float = 30.0) -> int | None:
    """SIGTERM, then the exit code. A process that does not end within ``timeout_s`` gets SIGABRT (with
    PYTHONFAULTHANDLER set it writes every thread's traceback to its log), then SIGKILL; returns None."""
    if proc is None:
        return None
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        return proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGABRT)
        try:
            proc.wait(5.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        return None


def _obstacle_sysids(scenario: Path) -> tuple[int, ...]:
    doc = yaml.safe_load(scenario.read_text()) or {}
    return tuple(int(o["mavlink_sysid"]) for o in doc.get("obstacles") or [] if "mavlink_sysid" in o)


# ------------------------------------------------------------------------------------------------- targets
def _silent(_msg: str) -> None:
    pass


def fuzz_vehicle(frames: int, seed: int, out: Path, scenario: Path, start_timeout_s: float,
                 classes: tuple[str, ...] | None = None, stop_timeout_s: float = 30.0,
                 progress: Callable[[str], None] = _silent) -> dict:
    from sim_vehicle.testing import free_udp_port, hover_feedback, run_trivial_client, start_vehicle

    rng = np.random.default_rng(seed)
    fuzz_frames = generate("vehicle", frames, rng, classes=classes)
    vdir = out / "vehicle"
    port = free_udp_port()
    sent_thrusts: list[float] = []
    last_ms = [0]

    def recording(att, lpn):
        thrust, q = hover_feedback(att, lpn)
        sent_thrusts.append(thrust)
        last_ms[0] = att.time_boot_ms
        return thrust, q

    result: dict = {}
    proc = start_vehicle(scenario, f"udpout:127.0.0.1:{port}", vdir, "--lockstep", "--seed", str(seed))
    client = threading.Thread(
        target=lambda: result.setdefault("client", run_trivial_client(port, setpoint_fn=recording,
                                                                      silence_timeout_s=5.0, max_wall_s=3600.0)),
        daemon=True)
    client.start()
    rep = {"target": "vehicle", "seed": seed, "frames": frames, "scenario": str(scenario)}
    progress(f"vehicle started (lockstep, sending to a trivial client on udp port {port}); waiting for 1.5 s of flight")
    try:
        deadline = time.monotonic() + start_timeout_s
        while last_ms[0] < 1500 and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.05)
        if last_ms[0] < 1500:
            rep["error"] = f"the vehicle did not fly 1.5 s within {start_timeout_s} s (exit {proc.poll()})"
            return rep
        socks = udp_sockets(proc.pid)
        if len(socks) != 1:
            rep["error"] = f"expected one UDP socket in the vehicle process, found {socks}"
            return rep
        sender = FuzzSender("127.0.0.1", socks[0].port)
        progress(f"flying; sending {len(fuzz_frames)} fuzz frames to the vehicle's socket (port {socks[0].port})")
        t_send = time.monotonic()
        try:
            s = sender.send(fuzz_frames, target_alive=lambda: proc.poll() is None)
        finally:
            sender.close()
        rep["alive_after_fuzz"] = proc.poll() is None
        progress(f"sent in {time.monotonic() - t_send:.1f} s; vehicle {'alive' if rep['alive_after_fuzz'] else 'DEAD'}; "
                 "stopping it (SIGTERM)")
    finally:
        rep["exit_code"] = _stop(proc, stop_timeout_s)
        client.join(30.0)
    progress(f"vehicle exit {rep['exit_code']}; checking its counters and ground truth")
    rep.update(send_part(s))
    return _check_vehicle_run(rep, s, vdir, sent_thrusts)


def _check_vehicle_run(rep: dict, s: SendReport, vdir: Path, sent_thrusts: list[float]) -> dict:
    """The vehicle run's report, from its truth log and summary: the checks of :func:`fuzz_vehicle`."""
    truth = json.loads((vdir / "truth_summary.json").read_text())
    rep["truth_summary"] = {k: truth.get(k) for k in ("rejected_setpoints", "accepted_setpoints", "bad_frames",
                                                      "lockstep_timeouts", "failsafes", "collided", "final_mode",
                                                      "exit_reason", "duration_s")}
    f_max, m_max = vehicle_limits()
    rep["truth"] = check_truth(vdir / "truth.csv", sent_thrusts, f_max, m_max)
    rep["counters"] = counter_checks(s.expected, {"rejected_setpoints": truth.get("rejected_setpoints")},
                                      s.target_drops)
    rep["checks"] = {
        "alive_after_fuzz": rep["alive_after_fuzz"],
        "kept_reading": not s.stalled,
        "exit_0": rep["exit_code"] == 0,
        "truth_finite_and_in_limits": rep["truth"]["nonfinite_rows"] == 0 and rep["truth"]["out_of_limits_rows"] == 0,
        "no_fuzz_setpoint_flown": rep["truth"]["foreign_thrust_rows"] == 0 and rep["truth"]["offboard_rows"] > 0,
        "counters": all(c["ok"] for c in rep["counters"].values()),
    }
    return rep


def _long_scenario(scenario: Path, out: Path, duration_s: float) -> Path:
    """A copy of the scenario whose mission outlasts the fuzzing (the run is ended by SIGTERM)."""
    doc = yaml.safe_load(scenario.read_text())
    doc["duration_s"] = float(duration_s)
    path = out / f"{scenario.stem}_fuzz.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def fuzz_companion(frames: int, seed: int, out: Path, scenario: Path, start_timeout_s: float,
                   classes: tuple[str, ...] | None = None, stop_timeout_s: float = 20.0,
                   progress: Callable[[str], None] = _silent) -> dict:
    from sim_vehicle.testing import free_udp_port, start_vehicle

    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    fuzz_frames = generate("companion", frames, rng, _obstacle_sysids(scenario), classes)
    long_scen = _long_scenario(scenario, out, 3600.0)
    cdir, vdir = out / "companion", out / "vehicle"
    port = free_udp_port()
    clog = out / "companion.log"
    cmd = [sys.executable, "-m", "companion.cli", "fly", "--connect", f"udpin:127.0.0.1:{port}",
           "--scenario", str(long_scen), "--out", str(cdir)]
    rep: dict = {"target": "companion", "seed": seed, "frames": frames, "scenario": str(scenario)}
    with open(clog, "wb") as fh:
        comp = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT, cwd=REPO_ROOT, env=_env())
    veh = None
    sender = None
    s = None
    try:
        deadline = time.monotonic() + start_timeout_s
        while udp_stats_for_port(port) is None and time.monotonic() < deadline and comp.poll() is None:
            time.sleep(0.05)
        # speak first, so that the companion answers this socket too (udpin answers every peer it heard):
        # the fuzzer then sees every setpoint the companion sends
        sender = FuzzSender("127.0.0.1", port)
        sender.send([hello_frame()])
        veh = start_vehicle(long_scen, f"udpout:127.0.0.1:{port}", vdir, "--lockstep", "--seed", str(seed))
        progress(f"companion and vehicle started (lockstep, udp port {port}); waiting for the mission start")
        while time.monotonic() < deadline and comp.poll() is None and veh.poll() is None:
            if "mission start" in clog.read_text(errors="replace"):
                break
            sender.drain()
            time.sleep(0.02)
        else:
            rep["error"] = (f"the mission did not start within {start_timeout_s} s (companion exit {comp.poll()}, "
                            f"vehicle exit {veh.poll()}); see {clog}")
            return rep
        progress(f"mission started; sending {len(fuzz_frames)} fuzz frames to the companion's socket (port {port})")
        t_send = time.monotonic()
        s = sender.send(fuzz_frames, target_alive=lambda: comp.poll() is None)
        # still flying after the junk: the next AFTER_FUZZ_SETPOINTS answers, waited for (not a fixed sleep)
        rep["setpoints_after_fuzz"] = sender.wait_for_setpoints(AFTER_FUZZ_SETPOINTS, AFTER_FUZZ_TIMEOUT_S,
                                                                alive=lambda: comp.poll() is None)
        rep["alive_after_fuzz"] = comp.poll() is None
        progress(f"sent in {time.monotonic() - t_send:.1f} s; companion "
                 f"{'alive' if rep['alive_after_fuzz'] else 'DEAD'} ({rep['setpoints_after_fuzz']} setpoints after "
                 "the frames); stopping both (SIGTERM)")
    finally:
        rep["exit_code"] = _stop(comp, stop_timeout_s)
        if sender is not None:
            sender.drain()
            sender.close()
        rep["vehicle_exit_code"] = _stop(veh)
    progress(f"companion exit {rep['exit_code']}, vehicle exit {rep['vehicle_exit_code']}; checking counters, "
             "setpoints and ground truth")
    rep.update(send_part(s))
    if s is None:
        rep["error"] = "fuzzing did not run"
        return rep
    return _check_companion_run(rep, s, cdir, vdir)


def _check_companion_run(rep: dict, s: SendReport, cdir: Path, vdir: Path) -> dict:
    """The companion run's report, from the companion's summary and steps log, the vehicle's truth log and what
    the sender saw the companion send: the checks of :func:`fuzz_companion`."""
    sp = cdir / "summary.json"
    summary = json.loads(sp.read_text()) if sp.exists() else {}
    rep["companion_wrote_summary"] = sp.exists()
    link = summary.get("link", {})
    rep["link"] = link
    rep["companion_exit_message"] = summary.get("exit_reason")
    thrusts, bad_rows, n_rows = steps_setpoints(cdir / "steps.csv") if (cdir / "steps.csv").exists() else ([], 0, 0)
    rep["steps"] = {"rows": n_rows, "nonfinite_setpoint_rows": bad_rows}
    f_max, m_max = vehicle_limits()
    rep["truth"] = check_truth(vdir / "truth.csv", thrusts + s.thrusts_seen, f_max, m_max)
    # An invalid telemetry datagram is either decoded and refused (rejected_invalid) or, when a newer one of the
    # same kind followed in the same poll, skipped undecoded (stale_datagrams): counted either way, never fused.
    observed = dict(link)
    observed["rejected_invalid"] = link.get("rejected_invalid", 0) + link.get("stale_datagrams", 0)
    rep["counters"] = counter_checks(s.expected, observed, s.target_drops)
    # the tool stops a companion that is still flying with SIGTERM: its clean stop (hold, logs) is exit 143
    rep["expected_exit_code"] = 143 if rep["alive_after_fuzz"] else 0
    rep["checks"] = {
        "alive_after_fuzz": rep["alive_after_fuzz"],
        "kept_reading": not s.stalled,
        "exit_clean": rep["exit_code"] == rep["expected_exit_code"],
        "vehicle_exit_0": rep["vehicle_exit_code"] == 0,
        "wrote_summary": rep["companion_wrote_summary"],
        "setpoints_seen": s.setpoints_seen > 0,
        "answered_while_fuzzed": s.setpoints_while_fuzzed > 0,
        "answering_after_fuzz": rep.get("setpoints_after_fuzz", 0) >= AFTER_FUZZ_SETPOINTS,
        "no_nonfinite_setpoint_sent": s.nonfinite_setpoints_seen == 0 and s.out_of_range_setpoints_seen == 0
        and bad_rows == 0,
        "truth_finite_and_in_limits": rep["truth"]["nonfinite_rows"] == 0 and rep["truth"]["out_of_limits_rows"] == 0,
        "no_fuzz_setpoint_flown": rep["truth"]["foreign_thrust_rows"] == 0 and rep["truth"]["offboard_rows"] > 0,
        "counters": all(c["ok"] for c in rep["counters"].values()),
    }
    return rep


def run(target: str, frames: int, seed: int, out: Path, scenario: Path | None = None,
        start_timeout_s: float = 60.0, classes: tuple[str, ...] | None = None, stop_timeout_s: float = 20.0,
        progress: Callable[[str], None] = _silent) -> dict:
    """One fuzz run; returns the report (also written to out/fuzz_report.json). ``report["ok"]`` is True when
    every check passed."""
    out = Path(out).resolve()  # the processes it starts run in another directory
    out.mkdir(parents=True, exist_ok=True)
    scenario = Path(scenario) if scenario is not None else DEFAULT_SCENARIO[target]
    fn = fuzz_vehicle if target == "vehicle" else fuzz_companion
    rep = fn(frames, seed, out, scenario, start_timeout_s, classes, stop_timeout_s, progress)
    if classes is not None:
        rep["classes"] = list(classes)
    rep["ok"] = "error" not in rep and all(rep.get("checks", {}).values()) and bool(rep.get("checks"))
    text = json.dumps(rep, indent=2, default=str) + "\n"
    (out / "fuzz_report.json").write_text(text)
    (out / "summary.json").write_text(text)  # every command's record is OUT/summary.json (fuzz_report.json: the old name)
    return rep


def format_report(rep: dict) -> str:
    """The short human table of a fuzz run (the full record is OUT/summary.json)."""
    from companion.cli.report import format_rows

    checks = rep.get("checks", {})
    failed = sorted(k for k, v in checks.items() if not v)
    sent = rep.get("sent_by_class") or {}
    rows = [("frames sent", sum(sent.values()) if sent else rep.get("frames"), ""),
            ("classes", len(sent) if sent else None, ""),
            ("checks passed", f"{len(checks) - len(failed)} / {len(checks)}", ""),
            ("failed checks", ", ".join(failed) if failed else "none", ""),
            ("result", "ok" if rep.get("ok") else "FAILED", "")]
    return format_rows(f"fuzz {rep.get('target', '')}, seed {rep.get('seed', '-')}", rows)


def _progress(msg: str) -> None:
    """One line per stage on stderr (stdout keeps the table)."""
    print(f"companion fuzz: {msg}", file=sys.stderr, flush=True)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.frames < 0:
        print(f"companion fuzz: --frames must be >= 0, got {args.frames}", file=sys.stderr)
        return int(ExitCode.USAGE)
    classes = tuple(c.strip() for c in args.only.split(",")) if args.only else None
    name = f"fuzz-{args.target}-{args.seed}" + ("-" + "-".join(classes) if classes else "")
    out = Path(args.out) if args.out else Path("runs") / name
    print(f"companion fuzz: fuzzing the {args.target} with {args.frames} frames (seed {args.seed}); outputs in {out}",
          file=sys.stderr, flush=True)
    try:
        rep = run(args.target, args.frames, args.seed, out, args.scenario, args.start_timeout_s, classes,
                  progress=_progress)
    except ValueError as exc:
        print(f"companion fuzz: {exc}", file=sys.stderr)
        return int(ExitCode.USAGE)
    print(format_report(rep))
    print(f"  summary: {out / 'summary.json'}")
    if "error" in rep:
        print(f"companion fuzz: {rep['error']}", file=sys.stderr)
        return int(ExitCode.PROCESS)
    return int(ExitCode.OK if rep["ok"] else ExitCode.FAILURE)


