"""``python3 -m companion.lab.stallprobe --duration S --out FILE``: is the machine itself pausing?

One process per CPU, pinned to it, under ``SCHED_FIFO`` 99 (above the flight's 50) when the OS allows: each
sleeps ``--sleep-ms`` (2 ms) in a loop and records every wake-up later than ``--threshold-ms`` (15 ms), with
the wall-clock time (UNIX s) and the CPU's steal time over that sleep (``/proc/stat``, in USER_HZ ticks: the
time a hypervisor ran something else on this virtual CPU). Such a process uses almost no CPU and nothing in
the guest but an interrupt or the kernel itself can delay it, so a late wake-up seen on every CPU at once is
a pause of the whole machine (a virtual machine's vCPUs not running), not starvation of a process. Used in
docs/realtime.md (session 6) to tell the bundled vehicle's long periods (``SIM_VEHICLE_PERIOD_TRACE``) apart.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path


def _steal_ticks(cpu: int) -> int:
    with open("/proc/stat") as f:
        for line in f:
            if line.startswith(f"cpu{cpu} "):
                return int(line.split()[8])
    return 0


def probe(cpu: int, duration_s: float, sleep_s: float, threshold_s: float, lines: Path | None = None) -> dict:
    os.sched_setaffinity(0, {cpu})
    policy = "SCHED_FIFO 99"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(99))
    except OSError as exc:
        policy = f"normal ({exc.strerror})"
    t_end = time.monotonic() + duration_s
    late: list[dict] = []
    n, worst = 0, 0.0
    s0 = _steal_ticks(cpu)
    while True:
        t0 = time.monotonic()
        if t0 >= t_end:
            break
        time.sleep(sleep_s)
        dt = time.monotonic() - t0
        s1 = _steal_ticks(cpu)
        n += 1
        worst = max(worst, dt)
        if dt > threshold_s:
            rec = {"cpu": cpu, "unix_s": round(time.time(), 4), "gap_ms": round(dt * 1e3, 2), "steal_ticks": s1 - s0}
            late.append(rec)
            if lines is not None:  # at once: a probe stopped early still leaves what it saw
                with open(lines, "a") as f:
                    f.write(json.dumps(rec) + "\n")
        s0 = s1
    return {"cpu": cpu, "policy": policy, "wakeups": n, "max_gap_ms": round(worst * 1e3, 2), "late": late}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python3 -m companion.lab.stallprobe", description=__doc__.split("\n\n")[0])
    p.add_argument("--duration", type=float, required=True, help="seconds to probe")
    p.add_argument("--out", type=Path, required=True, help="JSON file: one record per CPU")
    p.add_argument("--sleep-ms", type=float, default=2.0)
    p.add_argument("--threshold-ms", type=float, default=15.0)
    p.add_argument("--lines", type=Path, default=None, help="also append each late wake-up to this file at once")
    args = p.parse_args(argv)
    cpus = sorted(os.sched_getaffinity(0))
    pipes = []
    for cpu in cpus:
        r, w = os.pipe()
        pid = os.fork()
        if pid == 0:
            os.close(r)
            res = probe(cpu, args.duration, args.sleep_ms / 1e3, args.threshold_ms / 1e3, args.lines)
            with os.fdopen(w, "w") as f:
                json.dump(res, f)
            os._exit(0)
        os.close(w)
        pipes.append((pid, r))
    results = []
    for pid, r in pipes:
        with os.fdopen(r) as f:
            text = f.read()
        os.waitpid(pid, 0)
        results.append(json.loads(text) if text else {"error": "probe failed"})
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"cpus": results}, indent=1) + "\n")
    print(" ".join(f"cpu{r.get('cpu')}: {len(r.get('late', []))} late, max {r.get('max_gap_ms')} ms" for r in results),
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
