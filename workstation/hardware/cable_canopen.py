"""The cable motor over CANopen CiA 402 (python-canopen over python-can): the runtime driver.

:class:`CanopenCable` is the :class:`~workstation.hardware.base.CableDriver` of a Maxon
EPOS-class drive. ``connect()`` runs the bring-up of :mod:`workstation.hardware.cable_bringup`
(settings and scaling: :mod:`workstation.hardware.cable_config`), then two threads run beside
the python-can notifier (status frames, heartbeats, EMCY): a sender (``command()`` only leaves
the latest target in a one-slot mailbox that the sender polls every 1 ms while streaming, so
it never waits for the bus nor makes a system call; a halt leaves from the caller at once) and
a supervisor (every 10 ms: latches link faults, reads the error code 0x603F over SDO after a
drive fault). A third thread produces
the workstation's heartbeat, which the drive watches (0x1016): when this process dies or
freezes, the drive quick-stops by itself (0x6007). ``latch_estop()`` quick-stops it on purpose.

``state()``, ``command()`` and ``hold()`` may be called from the loop's thread while the
others run; ``connect()``, ``reset()`` and ``close()`` block and belong to one control thread.
Range, zero, modes and faults: docs/cable-drive.md.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
from typing import Any

import canopen
from canopen.profiles.p402 import BaseNode402

from workstation.hardware import cable_bringup as bringup
from workstation.hardware import cia402 as c
from workstation.hardware.base import CableState, GapMeter, LinkState
from workstation.hardware.cable_bringup import CableError, DriveIO
from workstation.hardware.cable_config import CableConfig

log = logging.getLogger(__name__)

_HALT = object()  # mailbox item: halt the drive where it is
_QUICK_STOP = object()  # mailbox item: quick stop (the e-stop latched robot-side)
_HALTED = object()  # mailbox item: the halt went out from hold()'s thread; nothing to send


class CanopenCable:
    """The cable drive as a :class:`~workstation.hardware.base.CableDriver` (see the module docstring).

    Args:
        config: the drive settings.
    """

    def __init__(self, config: CableConfig) -> None:
        self.config = config
        self._cpm = config.counts_per_m
        self._max_counts = round(config.max_position_m * self._cpm)
        self._max_m = config.max_position_m
        self._lock = threading.Lock()  # guards the fields below; never held across I/O
        self._tx_lock = threading.Lock()  # serialises use of RPDO1 (sender thread vs reset)
        self._stop = threading.Event()
        # The mailbox from command()/hold() to the sender: one slot, written and read atomically.
        self._slot: int | object | None = None  # a target [counts], _HALT, _QUICK_STOP, or None (nothing)
        self._quick_stop = False  # latched by latch_estop(): nothing but the quick stop goes out until reset
        self._threads: list[threading.Thread] = []
        self._hb_stop = threading.Event()
        self._hb_thread: threading.Thread | None = None
        self.heartbeats_sent = 0  # the workstation's heartbeats on the bus (0x700 + master_node_id)
        self._network: canopen.Network | None = None
        self._node: BaseNode402 | None = None
        self._rpdo: Any = None
        self._link = LinkState.DISCONNECTED  # never MOVING: that is READY + _streaming
        self._streaming = False
        self._fault = ""
        self._drive_fault = False
        self._code_read = False
        self._error_code = 0
        self._emcy_code = 0
        self._sw = 0
        self._pos_counts = 0
        self._stamp = 0.0
        self._hb_stamp = 0.0
        self._nmt_state: int | None = None
        self._nmt_grace_until = 0.0
        self._booted = False
        self._offset: int | None = None
        self._offset_c = 0  # the offset for the hot path [counts]
        self._mode = 0
        self.clamped_commands = 0  # finite targets clamped into [0, max]
        self.sent_targets = 0  # targets handed to the bus
        #: Late status frames and drive heartbeats (episodes older than 2 of their periods), the largest status age.
        self.status_gaps = GapMeter(2e-3 * config.tpdo_event_timer_ms)
        self.heartbeat_gaps = GapMeter(2e-3 * config.heartbeat_ms)
        self._io = DriveIO(self._statusword, self._measured, self._send, self._enable)

    # ------------------------------------------------------------------------ the protocol
    def connect(self) -> None:
        """Bring the drive up (blocks; the steps in :mod:`~workstation.hardware.cable_bringup`): READY or FAULT."""
        self.close()
        self._bring_up(initial=True)

    def state(self) -> CableState:
        """Latest measurement: position [m] from the last status TPDO and its arrival time."""
        now = time.monotonic()
        with self._lock:
            self._check_locked(now)
            offset = self._offset or 0
            link = LinkState.MOVING if self._link is LinkState.READY and self._streaming else self._link
            return CableState(
                (self._pos_counts - offset) / self._cpm,
                self._stamp,
                link,
                self._fault_text_locked(),
                late=self.status_gaps.late + self.heartbeat_gaps.late,
                gap_max_s=self.status_gaps.gap_max_s,
            )

    def command(self, position_m: float) -> None:
        """Post the next target [m]: clamped into [0, max]; NaN/inf latches FAULT and halts. Never blocks.

        Only reads and writes attributes (no lock, no system call, no I/O): the target [counts]
        goes into a one-slot mailbox that the sender thread polls every millisecond while
        streaming (so a target leaves ≤ ~1 ms later; the latest one wins). Ignored unless the link
        is READY or MOVING.
        """
        if self._link is not LinkState.READY:
            return
        if not math.isfinite(position_m):
            with self._lock:
                if self._link is LinkState.READY:
                    self._link = LinkState.FAULT
                    self._fault = f"non-finite cable target refused ({position_m}); drive halted"
                    self._streaming = False
            self._slot = _HALT
            self._halt_now()
            return
        if position_m < 0.0:
            self.clamped_commands += 1
            position_m = 0.0
        elif position_m > self._max_m:
            self.clamped_commands += 1
            position_m = self._max_m
        self._streaming = True
        self._slot = self._offset_c + round(position_m * self._cpm)

    def hold(self) -> None:
        """Stop commanding and halt the drive where it is (controlword bit 8, target = measured).

        A halt is sent only to a drive in OPERATION ENABLED, and never after ``latch_estop()``: its
        controlword is "enable operation", which would take a quick-stopped drive out of its stop.
        """
        self._streaming = False
        if self._node is not None and not self._quick_stop:
            self._slot = _HALT
            self._halt_now()

    def _halt_now(self) -> None:
        """Send the posted halt from the calling thread (a fault's path may pay the system call that
        streaming avoids), so a starved sender cannot delay it; if the RPDO is busy for more than
        1 ms (a reset), the sender sends it instead. Marks it sent so the sender does not repeat it."""
        if self._rpdo is None or not self._tx_lock.acquire(timeout=0.001):
            return
        try:
            with self._lock:
                enabled = c.state_name(self._sw) == "OPERATION ENABLED"
                hold_at = self._pos_counts
            if self._slot is _HALT and enabled and not self._quick_stop:
                self._send_locked(c.CMD_ENABLE_OPERATION | c.CW_CHANGE_IMMEDIATELY | c.CW_HALT, hold_at)
                self._slot = _HALTED
        except Exception as exc:  # a failed send is a FAULT, never an exception
            self._set_fault(f"CAN send failed: {type(exc).__name__}: {exc}")
        finally:
            self._tx_lock.release()

    def latch_estop(self) -> str:
        """Quick-stop the drive (controlword 0x0002) and latch FAULT until ``reset()``. Never blocks.

        The sender thread sends it within ~1 ms (10 ms when idle); from then on nothing else goes
        out (no target, no halt) until ``reset()`` enables the drive again. Returns what was latched.
        """
        if self._node is None:
            return "nothing latched (the drive is not connected)"
        self._quick_stop = True
        self._slot = _QUICK_STOP
        with self._lock:
            self._streaming = False
            latched = "e-stop latched robot-side: drive quick stop"
            prior = self._fault_text_locked() if self._link is LinkState.FAULT else ""
            self._link = LinkState.FAULT
            self._fault = f"{prior}; {latched}" if prior else latched  # the first cause stays first
            self._drive_fault = False
        return "drive quick stop (controlword 0x0002)"

    def reset(self) -> None:
        """Clear a fault: fault reset on the drive, or reconnect after a lost link. Blocks.

        With a live link: controlword 0x00 then 0x80 (rising edge of bit 7), then back to
        OPERATION ENABLED (a few status periods, ≤ ~3 s). After a lost link (stale status or
        heartbeat, a reboot, a failed send): a full reconnect, ≤ ``connect_timeout_s`` plus a few
        SDO timeouts when the drive is still away. Call it where ``connect()`` is called, not
        on the loop's thread; not concurrently with ``connect()``/``close()``.
        """
        now = time.monotonic()
        with self._lock:
            self._check_locked(now)
            link = self._link
            if link is LinkState.READY or link is LinkState.CONNECTING:
                return
            lost = (
                self._node is None
                or now - self._stamp > self.config.status_timeout_s
                or self._heartbeat_lost_locked(now)
                or self._booted
                or self._nmt_state not in (None, c.NMT_OPERATIONAL)
                or self._fault.startswith("CAN send failed")
            )
            self._link = LinkState.CONNECTING
            self._streaming = False
        self._drain()
        if link is LinkState.DISCONNECTED or lost:
            self._teardown()
            self._bring_up(initial=link is LinkState.DISCONNECTED or self._offset is None)
            return
        try:
            self._recover_drive()
        except Exception as exc:  # any failure is a FAULT with its reason
            self._set_fault(f"reset failed: {exc}")

    def close(self) -> None:
        """Halt the drive (it stays enabled, holding position), switch its consumer heartbeat off, and
        release the bus. Safe in any state.

        A quick-stopped drive (``latch_estop()``) gets its quick stop again instead of a halt. The
        consumer heartbeat goes off only on a live link: a deliberate close is no lost workstation.
        """
        if self._rpdo is not None:
            now = time.monotonic()
            with self._lock:
                hold_at = self._pos_counts
                enabled = c.state_name(self._sw) == "OPERATION ENABLED"
                live = now - self._stamp <= self.config.status_timeout_s and not self._heartbeat_lost_locked(now)
            with contextlib.suppress(Exception):  # closing a lost link
                if self._quick_stop:
                    self._send(c.CMD_QUICK_STOP, hold_at)
                elif enabled:
                    self._send(c.CMD_ENABLE_OPERATION | c.CW_CHANGE_IMMEDIATELY | c.CW_HALT, hold_at)
            if live and self._node is not None:
                try:
                    bringup.release_master(self._node)
                except Exception as exc:  # the drive will quick-stop once our heartbeat ends
                    log.warning("cable drive: consumer heartbeat not switched off (%s)", exc)
        self._teardown()
        with self._lock:
            self._link = LinkState.DISCONNECTED
            self._fault = ""
            self._drive_fault = False

    # --------------------------------------------------------------------------- extras
    @property
    def mode(self) -> str:
        """The position mode in use: "csp", "pp" or "" before connect."""
        return {c.MODE_CYCLIC_SYNC_POSITION: "csp", c.MODE_PROFILE_POSITION: "pp"}.get(self._mode, "")

    @property
    def offset_counts(self) -> int | None:
        """Drive position [counts] that is 0 m (straight snake); None before zeroing."""
        return self._offset

    def to_counts(self, position_m: float) -> int:
        """The drive target for a cable position [m] (no clamping): offset + round(q × counts_per_m)."""
        return (self._offset or 0) + round(position_m * self._cpm)

    # ------------------------------------------------------------------------ bring-up
    def _bring_up(self, initial: bool) -> None:
        self._quick_stop = False
        with self._lock:
            self._link = LinkState.CONNECTING
            self._fault = ""
            self._drive_fault = self._code_read = self._booted = False
            self._error_code = self._emcy_code = 0
            self._nmt_state = None
            self._nmt_grace_until = 0.0
            self._streaming = False
        self._drain()
        try:
            self._open(initial)
        except Exception as exc:  # connect never raises: FAULT with the reason
            reason = str(exc) if isinstance(exc, CableError) else f"{type(exc).__name__}: {exc}"
            log.warning("cable drive: connect failed: %s", reason)
            self._teardown()
            with self._lock:
                self._link = LinkState.FAULT
                self._fault = f"connect failed: {reason}"
            return
        self._stop.clear()
        self._threads = [
            threading.Thread(target=self._sender, name="cable-tx", daemon=True),
            threading.Thread(target=self._supervisor, name="cable-supervisor", daemon=True),
        ]
        for t in self._threads:
            t.start()
        with self._lock:
            self._link = LinkState.READY
            self.status_gaps.settle()
            self.heartbeat_gaps.settle()

    def _open(self, initial: bool) -> None:
        """The bring-up sequence (see :mod:`~workstation.hardware.cable_bringup`), then the zero."""
        cfg = self.config
        network = canopen.Network()
        self._network = network
        bringup.connect_bus(network, cfg)
        node = bringup.add_drive(network, cfg, self._on_heartbeat, self._on_emcy)
        self._node = node
        self._start_heartbeat_producer(network)

        deadline = time.monotonic() + cfg.connect_timeout_s
        bringup.find_drive(node, cfg, deadline)
        bringup.start_heartbeat(node, cfg, deadline)
        bringup.supervise_master(node, cfg)
        with self._lock:
            was_operational = self._nmt_state == c.NMT_OPERATIONAL and not self._booted
            self._booted = False
        node.nmt.state = "PRE-OPERATIONAL"

        self._mode = bringup.position_mode(node, cfg)
        self._rpdo = bringup.configure_pdos(node, cfg, self._on_status)
        bringup.write_profile(node, cfg)
        with self._lock:
            self._stamp = 0.0
        node.nmt.state = "OPERATIONAL"
        if cfg.status_trigger == "sync":
            network.sync.start(cfg.tpdo_event_timer_ms / 1000.0)
        with self._lock:
            # A heartbeat already on its way may still say PRE-OPERATIONAL: trust them again later.
            self._nmt_state = c.NMT_OPERATIONAL
            self._nmt_grace_until = time.monotonic() + 0.05 + cfg.heartbeat_ms / 1000.0
        bringup.wait_for(lambda: self._stamp > 0.0, cfg.connect_timeout_s, "no status TPDO from the drive")

        if self._statusword() & c.SW_FAULT:
            self._fault_reset()

        if not initial and was_operational and self._offset is not None:
            pass  # the drive kept running: its counter, and the zero, are still valid
        elif cfg.zero == "homing":
            bringup.home(node, cfg, self._io)
            self._offset = 0
        elif not initial:
            raise CableError(
                "the drive restarted, so the zero taken at enable is lost: straighten the snake and connect() again"
            )
        bringup.set_mode(node, self._mode)
        self._enable()
        if cfg.zero == "current" and (initial or self._offset is None):
            with self._lock:
                self._offset = self._pos_counts
        assert self._offset is not None
        self._offset_c = self._offset
        bringup.write_position_limits(node, self._offset, self._offset + self._max_counts)

    def _enable(self) -> None:
        """CiA 402 state machine to OPERATION ENABLED, the RPDO's target copy = measured position."""
        assert self._node is not None
        with self._tx_lock:
            self._rpdo_copy(self._measured())
            bringup.enable_operation(self._node)
        self._drain()
        with self._lock:
            self._streaming = False

    def _fault_reset(self) -> None:
        """Fault reset on the drive (controlword bit 7), then forget the drive fault and its codes."""
        bringup.fault_reset(self._io)
        with self._lock:
            self._drive_fault = self._code_read = False
            self._error_code = self._emcy_code = 0

    def _recover_drive(self) -> None:
        """Reset path for a live link: fault reset if faulted, then enable again (keeps the zero);
        a quick-stopped drive (``latch_estop()``, a missed heartbeat) is enabled again too."""
        assert self._node is not None
        self._quick_stop = False
        self._drain()
        if self._statusword() & c.SW_FAULT:
            self._fault_reset()
        if bringup.mode_display(self._node) != self._mode:
            bringup.set_mode(self._node, self._mode)
        self._enable()
        with self._lock:
            self._fault = ""
            self._drive_fault = self._code_read = False
            self._error_code = self._emcy_code = 0
            self._link = LinkState.READY

    # --------------------------------------------------------------------------- helpers
    def _statusword(self) -> int:
        with self._lock:
            return self._sw

    def _measured(self) -> int:
        with self._lock:
            return self._pos_counts

    def _rpdo_copy(self, target: int) -> None:
        self._rpdo[c.TARGET_POSITION].raw = target

    def _send(self, cw: int, target: int) -> None:
        """One RPDO1 frame (controlword, target); the PDO's copy keeps both."""
        with self._tx_lock:
            self._send_locked(cw, target)

    def _send_locked(self, cw: int, target: int) -> None:
        assert self._rpdo is not None
        self._rpdo[c.CONTROLWORD].raw = cw
        self._rpdo[c.TARGET_POSITION].raw = target
        self._rpdo.transmit()

    def _set_fault(self, reason: str) -> None:
        with self._lock:
            self._link = LinkState.FAULT
            self._fault = reason

    def _heartbeat_lost_locked(self, now: float) -> bool:
        return bool(self.config.heartbeat_ms) and now - self._hb_stamp > self.config.heartbeat_timeout_s

    def _check_locked(self, now: float) -> None:
        """Latch FAULT when the link is up but the status is stale, the heartbeat lost or the drive faulted."""
        if self._link is not LinkState.READY:
            return
        cfg = self.config
        reason = ""
        age = now - self._stamp
        self.status_gaps.observe(age)
        if cfg.heartbeat_ms:
            self.heartbeat_gaps.observe(now - self._hb_stamp)
        if age > cfg.status_timeout_s:
            reason = (
                f"cable drive silent: no status for {age * 1e3:.0f} ms (timeout {cfg.status_timeout_s * 1e3:.0f} ms)"
            )
        elif self._heartbeat_lost_locked(now):
            hb_age = now - self._hb_stamp
            reason = f"no heartbeat from node {cfg.node_id} for {hb_age * 1e3:.0f} ms"
        elif self._booted:
            reason = "the drive restarted (boot-up message)"
        elif self._nmt_state is not None and self._nmt_state != c.NMT_OPERATIONAL:
            reason = f"the drive left NMT OPERATIONAL (state {self._nmt_state})"
        elif self._sw & c.SW_FAULT:
            self._drive_fault = True
            reason = "drive fault"
        elif c.state_name(self._sw) != "OPERATION ENABLED":
            reason = f"the drive left OPERATION ENABLED ({c.state_name(self._sw)})"
            if self._emcy_code == c.EMCY_HEARTBEAT:
                reason += f": it missed the workstation's heartbeat (EMCY {c.error_text(c.EMCY_HEARTBEAT)})"
        if reason:
            self._link = LinkState.FAULT
            self._fault = reason
            self._streaming = False

    def _fault_text_locked(self) -> str:
        if self._drive_fault and self._link is LinkState.FAULT:
            code = self._error_code or self._emcy_code
            return f"drive fault {c.error_text(code)}" if code else "drive fault (error code not read yet)"
        if self._quick_stop and self._emcy_code and c.error_text(self._emcy_code) not in self._fault:
            # latched by the e-stop, the drive says what it had done itself meanwhile (e.g. a missed heartbeat)
            return f"{self._fault}; the drive reported EMCY {c.error_text(self._emcy_code)}"
        return self._fault

    # ------------------------------------------------------------- callbacks and threads
    def _on_status(self, pdo_map: Any) -> None:
        """Status TPDO (notifier thread): statusword, position actual, mode display."""
        mapped = pdo_map.map
        sw, pos = int(mapped[0].raw), int(mapped[1].raw)
        now = time.monotonic()
        with self._lock:
            self._sw, self._pos_counts, self._stamp = sw, pos, now

    def _on_heartbeat(self, state: int) -> None:
        now = time.monotonic()
        with self._lock:
            self._hb_stamp = now
            if state == c.NMT_BOOT_UP:
                self._booted = True
            if now >= self._nmt_grace_until:
                self._nmt_state = state

    def _on_emcy(self, err: Any) -> None:
        if err.code:
            with self._lock:
                self._emcy_code = int(err.code)

    def _drain(self) -> None:
        """Empty the mailbox (before enabling: nothing old may go out afterwards)."""
        self._slot = None

    def _sender(self) -> None:
        """Polls the mailbox and sends a new target (or a halt); with ``_halt_now`` the only RPDO user
        while the link is up. A target goes out only if still posted once the RPDO is ours.

        Polling (every 1 ms while active, every 10 ms after 0.2 s without a new item) keeps
        ``command()`` free of the system call a wake-up would cost on the loop's thread.
        """
        pp = self._mode == c.MODE_PROFILE_POSITION
        last: int | object | None = None
        last_change = 0.0
        tick = 0.01
        while not self._stop.wait(tick):
            item = self._slot
            now = time.monotonic()
            if item is None or item == last:
                last = item
                tick = 0.001 if now - last_change < 0.2 else 0.01
                continue
            last, last_change, tick = item, now, 0.001
            with self._lock:
                self._check_locked(now)
                live = self._link is LinkState.READY
                enabled = c.state_name(self._sw) == "OPERATION ENABLED"
                hold_at = self._pos_counts
            try:
                if item is _QUICK_STOP:
                    self._send(c.CMD_QUICK_STOP, hold_at)
                elif self._quick_stop:
                    continue  # latched: nothing but the quick stop until reset()
                elif item is _HALT:
                    if enabled:  # a halt's controlword would enable a drive in any other state
                        self._send(c.CMD_ENABLE_OPERATION | c.CW_CHANGE_IMMEDIATELY | c.CW_HALT, hold_at)
                elif live and isinstance(item, int):
                    with self._tx_lock:
                        if self._slot is not item:
                            continue  # superseded meanwhile (a halt sent from hold()): never after it
                        if pp:
                            self._send_locked(c.CMD_ENABLE_OPERATION | c.CW_CHANGE_IMMEDIATELY, item)
                            self._send_locked(
                                c.CMD_ENABLE_OPERATION | c.CW_CHANGE_IMMEDIATELY | c.CW_NEW_SETPOINT, item
                            )
                        else:
                            self._send_locked(c.CMD_ENABLE_OPERATION, item)
                    self.sent_targets += 1
            except Exception as exc:  # a failed send is a FAULT, never an exception
                with self._lock:
                    if self._link is LinkState.READY:
                        self._link = LinkState.FAULT
                        self._fault = f"CAN send failed: {type(exc).__name__}: {exc}"
                        self._streaming = False

    def _supervisor(self) -> None:
        """Latches link faults every 10 ms; reads 0x603F once after a drive fault."""
        while not self._stop.wait(0.01):
            with self._lock:
                self._check_locked(time.monotonic())
                need_code = self._drive_fault and not self._code_read and self._link is LinkState.FAULT
            if need_code and self._node is not None:
                try:
                    code = int(self._node.sdo[c.ERROR_CODE].raw)
                except Exception:  # the EMCY code (if any) stays in the text
                    code = 0
                with self._lock:
                    self._code_read = True
                    if code:
                        self._error_code = code

    def _start_heartbeat_producer(self, network: canopen.Network) -> None:
        self._hb_stop.clear()
        self._hb_thread = threading.Thread(
            target=self._produce_heartbeat, args=(network,), name="cable-heartbeat", daemon=True
        )
        self._hb_thread.start()

    def _produce_heartbeat(self, network: canopen.Network) -> None:
        """The workstation's heartbeat (COB-ID 0x700 + ``master_node_id``, NMT OPERATIONAL) every
        ``master_heartbeat_ms``, from this thread only: a frozen or killed process stops it (a
        kernel-side periodic send, as socketcan's broadcast manager offers, would go on)."""
        period = self.config.master_heartbeat_ms / 1000.0
        cob_id = c.HEARTBEAT_COB_BASE + self.config.master_node_id
        frame = bytes([c.NMT_OPERATIONAL])
        next_t = time.monotonic()
        while True:
            try:
                network.send_message(cob_id, frame)
                self.heartbeats_sent += 1
            except Exception as exc:  # a broken bus: the sender and the status timeout report it
                log.debug("cable drive: heartbeat not sent: %s", exc)
            next_t += period
            now = time.monotonic()
            if next_t < now:  # fell behind (a stall): send at once, then resume the period from now
                next_t = now
            if self._hb_stop.wait(next_t - now):
                return

    def _teardown(self) -> None:
        self._stop.set()
        self._hb_stop.set()
        for t in [*self._threads, self._hb_thread]:
            if t is not None and t is not threading.current_thread():
                t.join(timeout=2.0)
        self._threads = []
        self._hb_thread = None
        network, self._network, self._node, self._rpdo = self._network, None, None, None
        if network is not None:
            try:
                network.sync.stop()
                network.disconnect()
            except Exception as exc:  # releasing a broken bus
                log.warning("cable drive: disconnect: %s", exc)
