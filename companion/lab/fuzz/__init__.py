"""``companion fuzz``: a seeded MAVLink fuzzer for the bundled vehicle and the companion.

By concern: :mod:`.frames` (the seeded frame generator), :mod:`.sender` (the UDP sender with back-pressure and
the /proc socket counters), :mod:`.report` (what is checked afterwards: ground truth, setpoints, counters) and
:mod:`.runner` (the processes, one run, and the command line beside it).
"""

from companion.lab.fuzz.frames import FLOOD_BURST, MALFORMED, WELL_FORMED, WELL_FORMED_SHARE, FuzzFrame, generate, hello_frame
from companion.lab.fuzz.report import check_truth, counter_checks
from companion.lab.fuzz.runner import AFTER_FUZZ_SETPOINTS, main, run
from companion.lab.fuzz.sender import FuzzSender, SendReport, UdpSocketStats, udp_sockets, udp_stats_for_port

__all__ = ["AFTER_FUZZ_SETPOINTS", "FLOOD_BURST", "MALFORMED", "WELL_FORMED", "WELL_FORMED_SHARE", "FuzzFrame", "FuzzSender", "SendReport",
           "UdpSocketStats", "check_truth", "counter_checks", "generate", "hello_frame", "main", "run", "udp_sockets",
           "udp_stats_for_port"]
