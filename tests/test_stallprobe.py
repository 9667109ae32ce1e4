"""companion.lab.stallprobe: a wake-up later than the threshold is recorded with its length; on time ones are
not (a fake clock: no wall-clock dependence)."""

import json

from companion.lab import stallprobe


class FakeTime:
    def __init__(self, late_at):
        self.t = 0.0
        self.n = 0
        self.late_at = late_at

    def monotonic(self):
        return self.t

    def time(self):
        return 1.0e9 + self.t

    def sleep(self, s):
        self.n += 1
        self.t += 0.050 if self.n == self.late_at else s  # the 7th sleep lasts 50 ms


def test_a_late_wakeup_is_recorded_and_on_time_ones_are_not(monkeypatch, tmp_path):
    fake = FakeTime(late_at=7)
    monkeypatch.setattr(stallprobe, "time", fake)
    monkeypatch.setattr(stallprobe.os, "sched_setaffinity", lambda pid, cpus: None)
    asked = []
    monkeypatch.setattr(stallprobe.os, "sched_setscheduler", lambda pid, policy, param: asked.append(policy))
    lines = tmp_path / "late.jsonl"
    res = stallprobe.probe(0, duration_s=0.1, sleep_s=0.002, threshold_s=0.015, lines=lines)
    assert asked == [stallprobe.os.SCHED_FIFO]  # asked for (the test process itself stays as it is)
    assert res["cpu"] == 0 and res["wakeups"] > 20
    assert len(res["late"]) == 1
    assert abs(res["late"][0]["gap_ms"] - 50.0) < 1e-6
    assert res["max_gap_ms"] == 50.0
    assert [json.loads(x)["gap_ms"] for x in lines.read_text().splitlines()] == [50.0]
