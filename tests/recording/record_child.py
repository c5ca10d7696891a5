"""Child process for the kill -9 test: a 500 Hz loop with motion enabled, recorded to ``argv[1]``.

Prints ``recording`` once started and ``flushed <seq> <unix time>`` after each flush, then runs
until it is killed. Run as ``python -m tests.recording.record_child OUT.mcap`` from the checkout.
"""

from __future__ import annotations

import sys
import time
from typing import Any

from workstation.recording.telemetry import TelemetryRecorder
from workstation.service.control_service import ControlService


def main() -> None:
    svc = ControlService(rate_hz=500.0, deadman_s=None)  # moves until killed: no holder heartbeats
    svc.start()
    svc.take_control("child")
    svc.enable("child")
    svc.set_target("child", svc.snapshot().tip_m + [0.0, 0.0, -0.003])

    def on_flush(stats: Any) -> None:
        print(f"flushed {stats.flushed_seq} {time.time():.6f}", flush=True)

    rec = TelemetryRecorder(svc, sys.argv[1], flush_s=0.5, on_flush=on_flush)
    rec.start()
    print("recording", flush=True)
    while True:
        time.sleep(1.0)


if __name__ == "__main__":
    main()
