"""The UR5 arm over RTDE with ur_rtde 1.6.5 (pinned: the control script's register protocol is internal to it).

``UrRtdeArm`` implements ``ArmDriver``: ``RTDEReceiveInterface`` for the measured state,
``RTDEControlInterface`` for servoJ streaming (one target per control period) and a
``DashboardClient`` for the version check and for unlocking a protective stop. ``latch_estop()``
puts the robot into a protective stop (the software e-stop, latched robot-side). Joint space only:
``q`` [rad], shape (6,), in the UR's own joint order and zero (base, shoulder, elbow, wrist 1–3).

Construct it in the control process, never on a thread that serves the UI: ur_rtde's
constructors and blocking calls hold the GIL while they wait on the network. ``command()`` and
``state()`` never raise: a lost link, a stale stream, a refused servoJ or a robot that is not
running latches FAULT with the reason, which ``reset()`` tries to clear. Why it polls ur_rtde's
sockets for a hang-up, sets TCP_NODELAY, never kicks the watchdog while streaming, and how it
dates the state: docs/ur-driver.md.
"""

from __future__ import annotations

import contextlib
import os
import threading
import time
from typing import Any

import numpy as np

from workstation.core import FloatArray, scheduled
from workstation.hardware.base import ArmState, GapMeter, LinkState
from workstation.hardware.ur_arm_config import UrArmConfig
from workstation.hardware.ur_link import HangupWatch, probe, set_tcp_nodelay
from workstation.hardware.ur_protocol import (
    DASHBOARD_PORT,
    RTDE_PORT,
    RUNTIME_STATES,
    SCRIPT_PORT,
    robot_mode_name,
    safety_mode_name,
)

OFFSET_DRIFT = 1e-4
"""How fast the estimated clock offset may grow [s/s] (covers 100 ppm of controller clock drift)."""

#: How long ``close`` waits for servoStop + stopScript to be answered [s].
CLOSE_TIMEOUT_S = 2.0

RECEIVE_VARIABLES = ["timestamp", "actual_q", "robot_mode", "safety_mode", "runtime_state"]
"""The fields the receive interface asks for (a short recipe: less to parse at 500 Hz)."""

#: How a fault caused by a refused servoJ starts (its cause may be named later: ``state``).
_REFUSED = "the robot refused servoJ"


def enable_refusal(state: ArmState, q_model_rad: FloatArray, tol: float) -> str | None:
    """The operator-facing reason motion must not be enabled, or None if the arm may be enabled.

    Args:
        state: the latest arm state.
        q_model_rad: the joint angles the controller's model holds [rad]. Shape (6,).
        tol: the largest allowed |actual_q − q_model| per joint [rad].
    """
    if state.link in (LinkState.DISCONNECTED, LinkState.CONNECTING):
        return f"arm not connected ({state.link.value})"
    if state.link == LinkState.FAULT:
        return f"arm fault: {state.fault or 'unknown'}"
    if state.robot_mode != "running":
        return f"robot not running (robot mode {state.robot_mode})"
    if state.safety_mode != "normal":
        return f"robot safety mode is {state.safety_mode.replace('_', ' ')}, not normal"
    q_model = np.asarray(q_model_rad, dtype=float)
    q = np.asarray(state.q_rad, dtype=float)
    if q_model.shape != (6,) or q.shape != (6,):
        return f"joint vectors must have shape (6,), got model {q_model.shape}, actual {q.shape}"
    if not np.all(np.isfinite(q_model)) or not np.all(np.isfinite(q)):
        return "joint angles are not finite"
    err = np.abs(q - q_model)
    j = int(np.argmax(err))
    if err[j] > tol:
        return f"actual joint angles differ from the model by {err[j]:.4f} rad at joint {j} (tolerance {tol:.4f} rad)"
    return None


def _major_version(polyscope: str) -> int | None:
    """Major software version from a dashboard ``PolyscopeVersion`` reply ("URSoftware 5.11.0…")."""
    for word in polyscope.split():
        head = word.split(".")[0]
        if "." in word and head.isdigit():
            return int(head)
    return None


class UrRtdeArm:
    """``ArmDriver`` for a UR arm through ur_rtde (flags and link health rules: docs/ur-driver.md).

    Args:
        config: the driver settings (validated).
        rtde_control_module, rtde_receive_module, dashboard_module: the ur_rtde modules (injectable
            for tests; imported on first connect by default).
    """

    def __init__(
        self,
        config: UrArmConfig,
        rtde_control_module: Any = None,
        rtde_receive_module: Any = None,
        dashboard_module: Any = None,
    ) -> None:
        self.config = config
        self._mods = (rtde_control_module, rtde_receive_module, dashboard_module)
        self._lock = threading.Lock()
        self._rtde_c: Any = None
        self._rtde_r: Any = None
        self._dash: Any = None
        self._link = LinkState.DISCONNECTED
        self._fault = ""  # latched fault (lost link, refused command); cleared by reset()
        self._link_lost = False  # the latched fault is a lost link: reset() reconnects
        self._q = np.zeros(6)
        self._q.flags.writeable = False
        self._robot_mode = "disconnected"
        self._safety_mode = "normal"
        self._runtime = "stopped"
        self._stamp_s = time.monotonic()
        self._last_ts: float | None = None
        self._offset_s: float | None = None
        self._offset_at_s = 0.0
        self._first_target = True
        self._keepalive: threading.Thread | None = None
        self._keepalive_stop = threading.Event()
        self.commands_sent = 0
        """servoJ commands handed to ur_rtde since construction."""
        self.keepalive_kicks = 0
        """Watchdog kicks the keep-alive thread sent while READY."""
        self.rt_active = False
        """Whether ur_rtde's receive threads got SCHED_FIFO at the last connect."""
        self.nodelay_sockets = 0
        """How many of ur_rtde's RTDE sockets got TCP_NODELAY at the last connect (2 expected)."""
        self._hangup = HangupWatch([])  # ur_rtde's RTDE sockets, polled for a hang-up (connect sets it)
        self.gaps = GapMeter(config.late_after_s)
        """Late RTDE packages (episodes) and the largest age of the newest one, while the link was up."""
        self.controller_version = ""
        """The PolyScope version the dashboard reports (e.g. "5.11.0.108249"), once connected."""

    # ---- connection -------------------------------------------------------------------------
    def connect(self) -> None:
        """Open the three connections, start ur_rtde's control script, set the watchdog. Blocks (seconds).

        Leaves the link READY, or FAULT with ``fault`` saying why. Never raises for network errors.
        """
        with self._lock:
            self._link = LinkState.CONNECTING
            self._fault = ""
            self._link_lost = False
        fault = self._open()
        if not fault:
            self._start_keepalive()  # the watchdog is set: kick it from now on (while READY)
            fault = self._await_receive_stream()
        with self._lock:
            self._first_target = True
            self._link_lost = False
            self.gaps.settle()
            if fault:
                self._fault = fault
                self._link = LinkState.FAULT
            else:
                self._fault = ""  # a concurrent state() may have latched one while connecting
                self._link = LinkState.READY

    def _await_receive_stream(self) -> str:
        """Wait (≤ connect_timeout_s) until the receive stream is fresh and shows the script playing.

        The control interface saw the script start on its own RTDE connection; the receive
        interface's thread may be a package or two behind. "" when ready, else the last reason.
        """
        deadline = time.monotonic() + self.config.connect_timeout_s
        while True:
            with self._lock:
                self._link = LinkState.READY  # lets the keep-alive kick meanwhile
                why = self._refresh_locked(time.monotonic())
                if why:
                    self._link = LinkState.CONNECTING
            if not why or time.monotonic() > deadline:
                return why
            time.sleep(0.001)

    def _start_keepalive(self) -> None:
        self._keepalive_stop.clear()
        if self._keepalive is None or not self._keepalive.is_alive():
            self._keepalive = threading.Thread(target=self._keepalive_loop, name="ur-watchdog-keepalive", daemon=True)
            self._keepalive.start()

    def _keepalive_loop(self) -> None:
        """Kick the robot-side watchdog every two periods while the link is READY (connected, idle)."""
        interval = 2.0 * self.config.period_s
        while not self._keepalive_stop.wait(interval):
            with self._lock:  # no local reference to the interface: see _teardown
                if self._link != LinkState.READY or self._rtde_c is None:
                    continue
                with contextlib.suppress(RuntimeError, OSError):
                    if self._rtde_c.isConnected() and self._rtde_c.kickWatchdog():
                        self.keepalive_kicks += 1

    def _open(self) -> str:
        """Create the interfaces; "" on success, else the reason (everything opened is closed again)."""
        cfg = self.config
        for port in (DASHBOARD_PORT, RTDE_PORT, SCRIPT_PORT):
            why = probe(cfg.host, port, cfg.connect_timeout_s)
            if why:
                return why
        ctrl_mod, recv_mod, dash_mod = self._modules()
        try:
            dash = dash_mod.DashboardClient(cfg.host)
            dash.connect(int(cfg.connect_timeout_s * 1000))
            self._dash = dash
            version = str(dash.polyscopeVersion())
            self.controller_version = version
            major = _major_version(version)
            if major is None:
                self._teardown()
                return f"cannot read the controller version (dashboard said {version!r})"
            if cfg.rate_hz == 500 and major < 5:
                self._teardown()
                return f"rate 500 Hz needs an e-Series controller (software ≥ 5); the controller runs {version}"
            # upload and await the control script; no external F/T recipe (docs/ur-driver.md)
            flags = ctrl_mod.RTDEControlInterface.FLAG_UPLOAD_SCRIPT | ctrl_mod.RTDEControlInterface.FLAG_NO_EXT_FT
            prio = self.config.rt_priority if self.config.rt_priority > 0 else None
            with scheduled(os.SCHED_FIFO, prio) as self.rt_active:  # ur_rtde's threads inherit it
                self._rtde_r = recv_mod.RTDEReceiveInterface(cfg.host, float(cfg.rate_hz), RECEIVE_VARIABLES)
                self._rtde_c = ctrl_mod.RTDEControlInterface(cfg.host, float(cfg.rate_hz), flags)
            if not self._rtde_c.setWatchdog(float(cfg.watchdog_min_hz)):
                self._teardown()
                return "the robot refused setWatchdog (control script not running?)"
        except (RuntimeError, OSError, ValueError) as exc:
            self._teardown()
            return f"connect failed: {exc}"
        fds = set_tcp_nodelay(cfg.host, RTDE_PORT)
        self.nodelay_sockets = len(fds)
        with self._lock:
            self._hangup = HangupWatch(fds)
            self._last_ts = None
            self._offset_s = None
        return ""

    def _modules(self) -> tuple[Any, Any, Any]:
        ctrl, recv, dash = self._mods
        if ctrl is None:
            import rtde_control

            ctrl = rtde_control
        if recv is None:
            import rtde_receive

            recv = rtde_receive
        if dash is None:
            import dashboard_client

            dash = dashboard_client
        return ctrl, recv, dash

    def _teardown(self) -> None:
        """Disconnect whatever is open, swallowing errors. Blocks while ur_rtde disconnects.

        The two RTDE interfaces are only dropped: their destructors disconnect (each sleeps,
        GIL held); an explicit ``disconnect()`` first would pay that twice. Whoever drops
        the last reference pays it, so the references are swapped out under the lock and dropped
        here — and no other method keeps a local reference to an interface beyond the lock.
        """
        self._keepalive_stop.set()
        if self._keepalive is not None and self._keepalive is not threading.current_thread():
            self._keepalive.join(timeout=1.0)
        self._keepalive = None
        with self._lock:
            rtde_c, rtde_r, dash = self._rtde_c, self._rtde_r, self._dash
            self._rtde_c = self._rtde_r = self._dash = None
            self._hangup = HangupWatch([])
        if dash is not None:
            with contextlib.suppress(RuntimeError, OSError):
                dash.disconnect()
        del rtde_c, rtde_r, dash  # destructors: disconnect

    # ---- state ------------------------------------------------------------------------------
    def state(self) -> ArmState:
        """The latest measured state (short lock; a few ur_rtde getter calls)."""
        with self._lock:
            now = time.monotonic()
            if self._rtde_r is not None and self._link != LinkState.CONNECTING:
                up = self._link in (LinkState.READY, LinkState.MOVING)
                why = self._refresh_locked(now)
                if up:
                    self.gaps.observe(now - self._stamp_s)
                if why and self._link in (LinkState.READY, LinkState.MOVING):
                    self._set_fault(why, link_lost=why.startswith(("link", "no data", "reading")))
                elif why.startswith("robot safety mode") and self._fault.startswith(_REFUSED):
                    # A protective stop also stops the control script, and ur_rtde's control
                    # connection may report that before the receive stream shows the safety
                    # mode: name the cause once it is known.
                    self._fault = f"{why} ({_REFUSED})"
            return ArmState(
                q_rad=self._q,
                stamp_s=self._stamp_s,
                link=self._link,
                fault=self._fault,
                robot_mode=self._robot_mode,
                safety_mode=self._safety_mode,
                late=self.gaps.late,
                gap_max_s=self.gaps.gap_max_s,
            )

    def _refresh_locked(self, now: float) -> str:
        """Read ur_rtde's latest values (lock held); the reason commanding cannot work, or ""."""
        r, c = self._rtde_r, self._rtde_c
        if r is None or c is None:
            return "not connected"
        try:
            if not r.isConnected() or not c.isConnected() or self._hangup.hung_up():
                return "link to the robot lost (connection closed)"
            ts = float(r.getTimestamp())
            if ts != self._last_ts:
                self._last_ts = ts
                sample = now - ts
                if self._offset_s is None:
                    self._offset_s = sample
                else:
                    self._offset_s = min(self._offset_s + OFFSET_DRIFT * (now - self._offset_at_s), sample)
                self._offset_at_s = now
                q = np.array(r.getActualQ(), dtype=float)
                q.flags.writeable = False
                if q.shape == (6,):
                    self._q = q
                self._robot_mode = robot_mode_name(r.getRobotMode())
                self._safety_mode = safety_mode_name(r.getSafetyMode())
                self._runtime = RUNTIME_STATES.get(int(r.getRuntimeState()), "unknown")
            if self._offset_s is not None and self._last_ts is not None:
                self._stamp_s = self._last_ts + self._offset_s
            age = now - self._stamp_s
            if age > self.config.lost_after_s:
                return (
                    f"no data from the robot for {age * 1e3:.1f} ms (lost after {self.config.lost_after_s * 1e3:g} ms)"
                )
        except (RuntimeError, OSError) as exc:
            return f"reading the robot state failed: {exc}"
        if self._safety_mode != "normal":
            return f"robot safety mode: {self._safety_mode.replace('_', ' ')}"
        if self._robot_mode != "running":
            return f"robot not running (robot mode {self._robot_mode})"
        if self._runtime != "playing":
            return f"control script not running (runtime state {self._runtime}; robot watchdog or stop?)"
        return ""

    def _refusal_locked(self) -> str:
        """Why the robot refused servoJ, from its latest state (lock held)."""
        try:
            safety = safety_mode_name(self._rtde_r.getSafetyMode()) if self._rtde_r is not None else "normal"
        except (RuntimeError, OSError):
            safety = "normal"
        if safety != "normal":
            return f"robot safety mode: {safety.replace('_', ' ')} ({_REFUSED})"
        return f"{_REFUSED} (control script not running)"

    def _set_fault(self, why: str, link_lost: bool = False) -> None:
        self._link_lost = self._link_lost or link_lost
        if self._link != LinkState.FAULT:
            self._fault = why
            self._link = LinkState.FAULT

    # ---- commands ---------------------------------------------------------------------------
    def command(self, q_rad: FloatArray) -> None:
        """servoJ(q, 0, 0, dt = period, lookahead, gain); never raises.

        No ``kickWatchdog`` per command: each servoJ package writes ``input_int_register_0`` (= 11),
        which is the register the robot's RTDE watchdog watches. A kick right after it would
        overwrite that register with 0 within the same controller cycle, and ur_rtde's script reads
        the servo registers only when it sees 11 — so most servoJ targets would never be applied
        (the peer counts these as ``servoj_unseen``).

        Refused (link FAULT, nothing sent) when ``q_rad`` is not 6 finite numbers, or when it is
        the first target after connect / hold / reset and differs from ``actual_q`` by more than
        ``q_tolerance_rad`` (seed the stream with ``actual_q``). Ignored while the link is not
        READY or MOVING.

        Args:
            q_rad: joint target [rad], shape (6,), to be reached within one period.
        """
        with self._lock:
            try:
                q = np.asarray(q_rad, dtype=float)
            except (TypeError, ValueError):
                self._set_fault(f"refused command: not a numeric joint vector ({type(q_rad).__name__})")
                return
            if q.shape != (6,):
                self._set_fault(f"refused command: joint target must have shape (6,), got {q.shape}")
                return
            if not np.all(np.isfinite(q)):
                self._set_fault(f"refused command: joint target is not finite ({q.tolist()})")
                return
            if self._link not in (LinkState.READY, LinkState.MOVING):
                return
            try:  # no local reference to the interfaces: see _teardown
                if (
                    self._rtde_c is None
                    or not self._rtde_c.isConnected()
                    or not self._rtde_r.isConnected()
                    or self._hangup.hung_up()  # before ur_rtde notices: its servoJ would reconnect, blocking
                ):
                    self._set_fault("link to the robot lost (connection closed)", link_lost=True)
                    return
                if self._first_target:
                    err = np.abs(q - self._q)
                    j = int(np.argmax(err))
                    if err[j] > self.config.q_tolerance_rad:
                        self._set_fault(
                            f"refused command: first target differs from actual_q by {err[j]:.4f} rad at joint {j}"
                            " (seed the stream with actual_q)"
                        )
                        return
                ok = self._rtde_c.servoJ(
                    q.tolist(), 0.0, 0.0, self.config.period_s, self.config.lookahead_time_s, self.config.gain
                )
            except (RuntimeError, OSError, ValueError) as exc:
                self._set_fault(f"link to the robot lost (servoJ failed: {exc})", link_lost=True)
                return
            if not ok:
                self._set_fault(self._refusal_locked())
                return
            self.commands_sent += 1
            self._first_target = False
            self._link = LinkState.MOVING

    def hold(self) -> None:
        """Stop streaming: servoStop (the arm decelerates and stays where it is). Blocks a few periods."""
        with self._lock:
            self._first_target = True
            if self._rtde_c is None or self._link not in (LinkState.READY, LinkState.MOVING):
                return
            try:
                if self._rtde_c.isConnected():
                    self._rtde_c.servoStop()
            except (RuntimeError, OSError) as exc:
                self._set_fault(f"servoStop failed: {exc}")
                return
            self._link = LinkState.READY

    def latch_estop(self) -> str:
        """Latch a stop on the robot itself, then FAULT until ``reset()``; returns what was latched.

        A protective stop (ur_rtde ``triggerProtectiveStop``: the control script calls
        ``protective_stop()``; the robot's safety system holds it until unlocked, which the real
        controller allows 5 s after the stop), or, when the script is not running, the dashboard's
        ``stop``. On a lost link nothing can be sent: the robot's RTDE watchdog stops the arm.
        Blocks about a controller cycle (≈ 1 ms on the peer).
        """
        with self._lock:
            self._first_target = True
            c, dash = self._rtde_c, self._dash
            if c is None:
                return "nothing latched (the arm is not connected)"
            try:
                up = not self._link_lost and c.isConnected() and not self._hangup.hung_up()
                if up and c.isProgramRunning():
                    c.triggerProtectiveStop()  # returns False: the stop ends the script before it says done
                    what = "UR protective stop"
                elif up and dash is not None:
                    dash.stop()
                    what = "UR program stopped (dashboard stop)"
                else:
                    what = "nothing latched (link to the robot lost; its RTDE watchdog stops the arm)"
            except (RuntimeError, OSError) as exc:
                what = f"nothing latched (the stop request failed: {exc})"
            self._set_fault(f"e-stop latched robot-side: {what}")
            return what

    def reset(self) -> None:
        """Try to clear a fault. Blocks (up to a reconnect: seconds).

        Lost link → reconnect the same interfaces (``_reconnect``; new ones if it never
        connected). Connected → unlock a protective stop (dashboard
        ``unlock protective stop``; the real controller accepts it only 5 s after the stop), close
        the safety popup, restart the control script if it is not running (ur_rtde
        ``reuploadScript``), set the watchdog again. Leaves READY or FAULT with the reason.
        """
        with self._lock:
            r, c, dash = self._rtde_r, self._rtde_c, self._dash
            alive = not self._link_lost
            try:
                alive = alive and r is not None and c is not None and r.isConnected() and c.isConnected()
            except (RuntimeError, OSError):
                alive = False
        if not alive and r is not None and c is not None and dash is not None:
            self._reconnect(r, c, dash)  # the same interfaces: their reconnect() releases the GIL
            return
        if not alive:  # never connected: new interfaces (their constructors hold the GIL)
            # Drop our references first: ur_rtde's destructors disconnect (sleeping with the
            # GIL held); that must happen inside the teardown, not later when these locals go.
            del r, c, dash
            self._teardown()
            self.connect()
            return
        fault = self._recover(r, c, dash)
        self._start_keepalive()
        with self._lock:
            self._fault = ""
            self._link = LinkState.READY
            self._first_target = True
            why = fault or self._refresh_locked(time.monotonic())
            if why:
                self._set_fault(why)

    def _reconnect(self, r: Any, c: Any, dash: Any) -> None:
        """A lost link back on the same interfaces: ``reconnect()`` of both (ur_rtde's methods release
        the GIL; its constructors hold it for 20–130 ms and its destructors for 0.5 s each, which
        would stall the control loop), the dashboard again, the watchdog, fresh socket watches.
        Leaves READY or FAULT with the reason, like ``connect()``."""
        cfg = self.config
        with self._lock:
            self._link = LinkState.CONNECTING
            self._fault = ""
            self._link_lost = False
        fault = ""
        for port in (DASHBOARD_PORT, RTDE_PORT, SCRIPT_PORT):
            fault = fault or probe(cfg.host, port, cfg.connect_timeout_s) or ""
        if not fault:
            try:
                with contextlib.suppress(RuntimeError, OSError):
                    dash.disconnect()
                _stop_receive_threads(r, c)
                dash.connect(int(cfg.connect_timeout_s * 1000))
                if not (r.reconnect() and c.reconnect()):
                    fault = "reconnect failed (ur_rtde reconnect() returned False)"
                elif not c.setWatchdog(float(cfg.watchdog_min_hz)):
                    fault = "the robot refused setWatchdog (control script not running?)"
            except (RuntimeError, OSError, ValueError) as exc:
                fault = f"reconnect failed: {exc}"
        if not fault:
            fds = set_tcp_nodelay(cfg.host, RTDE_PORT)
            self.nodelay_sockets = len(fds)
            with self._lock:
                self._hangup = HangupWatch(fds)
                self._last_ts = None
                self._offset_s = None
            self._start_keepalive()
            fault = self._await_receive_stream()
        with self._lock:
            self._first_target = True
            self.gaps.settle()
            if fault:
                self._link = LinkState.READY  # so that _set_fault latches it
                self._set_fault(fault, link_lost=True)
            else:
                self._fault = ""
                self._link = LinkState.READY

    def _recover(self, r: Any, c: Any, dash: Any) -> str:
        deadline = time.monotonic() + self.config.connect_timeout_s
        try:
            if safety_mode_name(r.getSafetyMode()) == "protective_stop":
                try:
                    dash.unlockProtectiveStop()
                except RuntimeError as exc:
                    return f"cannot unlock the protective stop yet ({exc})"
                dash.closeSafetyPopup()
                while safety_mode_name(r.getSafetyMode()) != "normal":
                    if time.monotonic() > deadline:
                        return "protective stop not cleared (the controller allows unlocking 5 s after the stop)"
                    time.sleep(0.005)
            if not c.isProgramRunning():
                c.reuploadScript()
                while not c.isProgramRunning():
                    if time.monotonic() > deadline:
                        return "the control script did not start again"
                    time.sleep(0.005)
            if not c.setWatchdog(float(self.config.watchdog_min_hz)):
                return "the robot refused setWatchdog"
        except (RuntimeError, OSError) as exc:
            return f"reset failed: {exc}"
        return ""

    def close(self) -> None:
        """servoStop + stopScript, then disconnect everything (safe in any state; blocks while ur_rtde
        disconnects). The two calls wait for the robot's answer, which a controller that stopped
        answering on an open socket never gives: they get ``CLOSE_TIMEOUT_S`` on a helper thread,
        then the links are dropped anyway (the robot's RTDE watchdog stops the arm)."""

        def stop_program(c: Any) -> None:
            with contextlib.suppress(RuntimeError, OSError):
                if c is not None and c.isConnected() and c.isProgramRunning():  # else nothing would answer
                    c.servoStop()
                    c.stopScript()

        with self._lock:
            helper = threading.Thread(target=stop_program, args=(self._rtde_c,), name="ur-close", daemon=True)
        helper.start()
        helper.join(CLOSE_TIMEOUT_S)  # a stuck helper keeps its reference to the interface
        del helper
        self._teardown()
        with self._lock:
            self._link = LinkState.DISCONNECTED
            self._fault = ""


def _stop_receive_threads(*interfaces: Any) -> None:
    """``disconnect()`` each ur_rtde interface, in parallel (each joins its receive thread, then
    sleeps 0.5 s; the GIL is released). Their ``reconnect()`` starts a new receive thread without
    stopping the old one, which may still be reading the socket that reconnect replaces (a crash)."""

    def stop(i: Any) -> None:
        with contextlib.suppress(RuntimeError, OSError):
            i.disconnect()

    threads = [threading.Thread(target=stop, args=(i,), name="ur_rtde-disconnect") for i in interfaces]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
