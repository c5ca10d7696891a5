"""The cable drive watches the workstation: a killed (SIGKILL) or frozen (SIGSTOP) control process
quick-stops the drive within 3 of the workstation's heartbeat periods.

The real control process (``ControlProcess`` with a hardware config) drives both protocol-level
peers (the UR peer over loopback sockets, the cable peer process over python-can's
udp_multicast bus) and is tracking a target when it is killed or frozen. This test listens on
the same bus and times the drive's own frames: its statusword turning to QUICK STOP ACTIVE and
its EMCY 0x8130 (heartbeat error), against the kill and the last heartbeat the workstation sent.
"""

from __future__ import annotations

import os
import signal
import struct
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.safety.rig import EMCY, STATUS, A, Rig, position, statusword
from tests.support.wait import wait_until
from workstation.hardware import cia402 as c


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[Rig]:
    r = Rig(tmp_path)
    try:
        yield r
    finally:
        r.close()


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGSTOP], ids=["killed", "frozen"])
def test_a_dead_or_frozen_control_process_quick_stops_the_drive(rig: Rig, sig: signal.Signals) -> None:
    assert rig.svc is not None and rig.log is not None and rig.cable is not None
    cfg = rig.hw.cable
    period_s = cfg.master_heartbeat_ms / 1000.0
    heartbeat = c.HEARTBEAT_COB_BASE + cfg.master_node_id
    status, emcy = STATUS, EMCY
    rig.track()
    pid = rig.svc.pid
    assert pid is not None
    t0 = time.time()
    wait_until(lambda: len(rig.log.since(t0, heartbeat)) >= 3, 2, "the workstation's heartbeat on the bus")

    t_sig = time.time()
    os.kill(pid, sig)

    def quick_stopped() -> tuple[float, bytes] | None:
        frames = rig.log.since(t_sig, status)
        return next((f for f in frames if c.state_name(statusword(f[1])) == "QUICK STOP ACTIVE"), None)

    t_qs, _ = wait_until(quick_stopped, 3 * period_s + 2.0, "the drive's quick stop", state=lambda: len(rig.log.frames))
    t_hb = rig.log.last_before(t_qs, heartbeat)
    assert t_hb is not None
    errors = [struct.unpack_from("<H", d)[0] for _, d in rig.log.since(t_sig, emcy)]
    print(
        f"\n{sig.name}: drive quick-stopped {(t_qs - t_sig) * 1e3:.0f} ms after the signal, "
        f"{(t_qs - t_hb) * 1e3:.0f} ms after the last heartbeat (period {period_s * 1e3:.0f} ms, "
        f"consumer time {cfg.drive_heartbeat_timeout_ms} ms); EMCY {[hex(e) for e in errors]}"
    )
    assert t_qs - t_sig <= 3 * period_s, "the drive must stop within 3 heartbeat periods"
    assert c.EMCY_HEARTBEAT in errors  # the drive says why
    # ... and it stays stopped where it stopped: its status frames keep saying so
    wait_until(lambda: len(rig.log.since(t_qs + 0.2, status)) >= 2, 2, "more status frames")
    after = rig.log.since(t_qs, status)
    assert {c.state_name(statusword(d)) for _, d in after} == {"QUICK STOP ACTIVE"}
    assert len({position(d) for _, d in after}) == 1, "the drive moved after its quick stop"
    if sig is signal.SIGSTOP:  # thawed, the workstation shows why the drive stopped, and reset recovers
        os.kill(pid, signal.SIGCONT)
        svc = rig.svc
        seen = wait_until(
            lambda: "heartbeat" in (f := svc.snapshot().fault) and f,
            5,
            "the cause shown",
            state=lambda: svc.snapshot().fault,
        )
        # The cable's fault names the drive's own cause, whether the driver saw the drive's quick stop
        # first or the e-stop (latched after the thaw: the loop had stalled while enabled) came first.
        drive_said = f"EMCY {c.error_text(c.EMCY_HEARTBEAT)}"
        assert "cable link fault:" in seen and drive_said in seen, seen
        assert not svc.snapshot().enabled
        svc.reset_estop(A)
        wait_until(lambda: rig.links_ready(), 15, "both links ready again", state=lambda: svc.snapshot().fault)
        svc.enable(A)
