"""Telemetry recording to MCAP: every period's snapshot, visual channels, events and paths.

``TelemetryWriter`` encodes snapshots (anything with the ``Snapshot`` attributes) into the
channels of ``workstation.recording.channels`` and writes them with the ``mcap`` writer, zstd
chunks. ``flush()`` ends the chunk in progress and writes it to the file (the ``mcap`` writer
otherwise ends a chunk only when it exceeds ``chunk_size``); the writer does that at least
every ``flush_s`` seconds of wall time, so a killed process loses at most that much. A write
that fails (a full disk) cuts the file back to its last flush: readable up to there.

``TelemetryRecorder`` runs a writer on its own thread against a *snapshot source*: any object
with ``snapshot()`` and ``snapshots_since(seq)`` (the ``ControlService``, or its replacement in
another process). It polls every ``poll_s``; the loop is never blocked or called back. A jump
in ``seq`` (the source keeps a bounded history) is recorded as a ``gap`` event and counted.
"""

from __future__ import annotations

import base64
import contextlib
import json
import math
import os
import threading
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Protocol

import numpy as np
from mcap.writer import CompressionType, Writer

from workstation.core import state_dict
from workstation.kinematics import SnakeModel, ToolGeometry, load_default, ur5
from workstation.recording import channels as ch
from workstation.recording.events import Event, derive_events

#: Default largest wall time between two flushes [s] (what a kill -9 may lose, plus ``poll_s``).
FLUSH_S = 0.5
#: Default rate of the visual channels (tf, tip, target, reference) [Hz].
VISUAL_HZ = 50.0
#: Default polling period of the recorder thread [s].
POLL_S = 0.02
#: ``/coverage`` carries the covered mask at most this often [s] (and at the recording's end).
COVERAGE_MASK_S = 1.0


class CoverageSource(Protocol):
    """The lesion's coverage as ``service.CoverageTracker`` gives it."""

    @property
    def version(self) -> int: ...

    def status(self, mask: bool = False, points: bool = False) -> dict[str, Any]: ...


class SnapshotSource(Protocol):
    """What a recorder needs from the control service."""

    def snapshot(self) -> Any: ...

    def snapshots_since(self, seq: int) -> Sequence[Any]: ...


@dataclass
class WriterStats:
    """What has been written so far."""

    frames: int = 0
    first_seq: int | None = None
    last_seq: int | None = None
    first_t_s: float | None = None
    last_t_s: float | None = None
    gaps: list[tuple[int, int]] = field(default_factory=list)  # (last seq before, first seq after)
    events: int = 0
    flushes: int = 0
    flushed_seq: int | None = None  # last seq known to be on disk


class TelemetryWriter:
    """Encodes snapshots into an MCAP file (not thread-safe: one thread writes).

    Args:
        out: file path or a binary stream.
        epoch_ns: wall time of the loop's ``t_s = 0`` [ns since the Unix epoch] (log times are
            ``epoch_ns + t_s``).
        visual_hz: rate of the visual channels (every period if ≥ the loop rate).
        flush_s: flush at least this often (wall time) [s].
        metadata: written as the ``sdm.recording`` metadata record (string values).
        snake: the fitted snake model for the tip frame in ``/tf`` (default: the project's).
        tool: the tool geometry for ``/tf``.
    """

    def __init__(
        self,
        out: str | Path | IO[bytes],
        epoch_ns: int,
        visual_hz: float = VISUAL_HZ,
        flush_s: float = FLUSH_S,
        metadata: dict[str, str] | None = None,
        snake: SnakeModel | None = None,
        tool: ToolGeometry | None = None,
    ) -> None:
        if not (math.isfinite(visual_hz) and visual_hz > 0):
            raise ValueError(f"visual_hz must be positive, got {visual_hz}")
        if not (math.isfinite(flush_s) and 0 < flush_s <= 1.0):
            raise ValueError(f"flush_s must be in (0, 1] s, got {flush_s}")
        self._own = not hasattr(out, "write")
        self._stream: IO[bytes] = open(out, "wb") if self._own else out  # type: ignore[arg-type,assignment]  # noqa: SIM115
        self.epoch_ns = int(epoch_ns)
        self.visual_period_s = 1.0 / visual_hz
        self.flush_s = flush_s
        self.snake = snake or load_default()
        self.tool = tool or ToolGeometry()
        self.stats = WriterStats()
        self._w = Writer(self._stream, compression=CompressionType.ZSTD)
        self._w.start(profile=ch.PROFILE, library="sdm-workstation")
        schema_ids = {name: self._w.register_schema(name, "jsonschema", ch.schema_bytes(name)) for name in ch.SCHEMAS}
        self._chan = {
            topic: self._w.register_channel(topic, "json", schema_ids[schema]) for topic, schema in ch.TOPICS.items()
        }
        if metadata:
            self._w.add_metadata(ch.METADATA_NAME, {k: str(v) for k, v in metadata.items()})
        self._prev: Any | None = None
        self._next_visual_t = -math.inf
        self._last_flush = time.monotonic()
        self._closed = False
        #: File size at the last flush [bytes]: a readable MCAP up to there.
        self.flushed_bytes = 0
        try:
            self.flush()  # header, schemas, channels and metadata on disk before the first frame
        except BaseException:
            self.abort()
            raise

    # ---------------------------------------------------------------- writing -----------------
    def _put(self, topic: str, t_ns: int, msg: dict[str, Any], sequence: int = 0) -> None:
        self._w.add_message(self._chan[topic], t_ns, json.dumps(msg).encode(), t_ns, sequence)

    def t_ns(self, t_s: float) -> int:
        return self.epoch_ns + int(round(t_s * 1e9))

    def write(self, snap: Any) -> None:
        """Write one snapshot: ``/state``, ``/joint_states``, events, and the visual channels when due."""
        st = self.stats
        t_ns = self.t_ns(snap.t_s)
        seq = int(snap.seq)
        prev = self._prev
        if prev is not None and seq > prev.seq + 1:
            st.gaps.append((int(prev.seq), seq))
        for ev in derive_events(prev, snap):
            self.write_event(ev)
        self._put(ch.STATE, t_ns, state_dict(snap), seq & 0xFFFFFFFF)
        q = snap.q.tolist()
        self._put(ch.JOINT_STATES, t_ns, {"timestamp": ch.stamp(t_ns), "name": ch.JOINT_NAMES, "position": q})
        if snap.t_s >= self._next_visual_t:
            self._write_visual(t_ns, snap, q)
            self._next_visual_t = snap.t_s + self.visual_period_s * 0.999
        self._prev = snap
        st.frames += 1
        if st.first_seq is None:
            st.first_seq, st.first_t_s = seq, float(snap.t_s)
        st.last_seq, st.last_t_s = seq, float(snap.t_s)

    def _write_visual(self, t_ns: int, snap: Any, q: list[float]) -> None:
        _, _, R9, fp = ur5.fk_scalar(np.asarray(q))
        R = (R9[0:3], R9[3:6], R9[6:9])
        px, pz, _, _ = self.snake.tip(float(q[6]))
        axis = snap.entry_axis
        tfs = [
            ch.transform(t_ns, "world", "flange", fp, R),
            ch.transform(t_ns, "flange", "snakebase", (0.0, 0.0, self.tool.flange_to_snakebase_m)),
            ch.transform(t_ns, "snakebase", "tip", (px, 0.0, pz)),
            ch.transform(t_ns, "world", "rcm", snap.rcm_m, _frame_from_z(axis)),
        ]
        self._put(ch.TF, t_ns, {"transforms": tfs})
        self._put(ch.TIP, t_ns, ch.pose_in_world(t_ns, snap.tip_m))
        self._put(ch.TARGET, t_ns, ch.pose_in_world(t_ns, snap.target_m))
        self._put(ch.REFERENCE, t_ns, ch.pose_in_world(t_ns, snap.reference_m))

    def write_event(self, ev: Event) -> None:
        t_ns = self.t_ns(ev.t_s)
        msg = {
            "timestamp": ch.stamp(t_ns),
            "level": ev.level,
            "message": ev.message,
            "name": "workstation",
            "file": "",
            "line": 0,
            "kind": ev.kind,
            "seq": ev.seq,
            "t_s": ev.t_s,
        }
        self._put(ch.EVENTS, t_ns, msg)
        self.stats.events += 1

    def write_path(
        self, t_s: float, path_id: int, points_m: Iterable[Sequence[float]], speed_m_s: float, closed: bool
    ) -> None:
        """Write a posted path (its waypoints [m], world) on ``/paths``."""
        t_ns = self.t_ns(t_s)
        poses = [ch.pose_in_world(t_ns, p)["pose"] for p in points_m]
        msg = {
            "timestamp": ch.stamp(t_ns),
            "frame_id": "world",
            "poses": poses,
            "path_id": int(path_id),
            "speed_m_s": float(speed_m_s),
            "closed": bool(closed),
        }
        self._put(ch.PATHS, t_ns, msg)

    def write_coverage(self, t_s: float, status: dict[str, Any]) -> None:
        """Write the lesion's coverage (``CoverageTracker.status``; its masks, if there, as base64) on ``/coverage``."""
        t_ns = self.t_ns(t_s)
        keys = ("seq", "fraction", "n_covered", "n_voxels", "voxel_m", "radius_m", "hole_index", "shape", "origin_m")
        msg: dict[str, Any] = {"timestamp": ch.stamp(t_ns), "t_s": float(t_s), **{k: status[k] for k in keys}}
        for k in ("covered_mask", "inside_mask"):
            mask = status.get(k)
            msg[k] = base64.b64encode(mask).decode("ascii") if mask is not None else None
        self._put(ch.COVERAGE, t_ns, msg)

    def maybe_flush(self) -> bool:
        """Flush if ``flush_s`` has passed since the last flush; True if it did."""
        if time.monotonic() - self._last_flush >= self.flush_s:
            self.flush()
            return True
        return False

    def flush(self) -> None:
        """End the chunk in progress and write it to the file (a chunk boundary)."""
        self._w.flush()
        self._last_flush = time.monotonic()
        self.stats.flushes += 1
        self.stats.flushed_seq = self.stats.last_seq
        self.flushed_bytes = self.bytes_written

    def close(self) -> None:
        """Write the summary section and close the file (idempotent). If that fails the file is
        cut back to its last flush (``abort``) and the error raised."""
        if self._closed:
            return
        try:
            self._w.finish()
        except BaseException:
            self.abort()
            raise
        self._closed = True
        self.stats.flushed_seq = self.stats.last_seq
        if self._own:
            self._stream.close()
        else:
            self._stream.flush()

    def abort(self) -> None:
        """After a failed write: close the file without its summary and cut it back to its last
        flush, so what is left reads as a recording that ends there (idempotent)."""
        if self._closed:
            return
        self._closed = True
        if not self._own:
            return
        name = getattr(self._stream, "name", None)
        with contextlib.suppress(OSError, ValueError):
            self._stream.close()  # its buffered tail may fail to write: cut off below anyway
        if isinstance(name, str):
            with contextlib.suppress(OSError):
                os.truncate(name, self.flushed_bytes)

    @property
    def bytes_written(self) -> int:
        try:
            return int(self._stream.tell())
        except (OSError, ValueError):
            return 0


def _frame_from_z(axis: Any) -> tuple[tuple[float, ...], ...]:
    """A rotation matrix (rows) whose z column is the unit vector ``axis``."""
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    ref = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = ref - (ref @ a) * a
    x /= np.linalg.norm(x)
    y = np.array([a[1] * x[2] - a[2] * x[1], a[2] * x[0] - a[0] * x[2], a[0] * x[1] - a[1] * x[0]])
    M = np.column_stack([x, y, a])
    return tuple(tuple(float(v) for v in row) for row in M)


class RecorderError(RuntimeError):
    """The recorder cannot start or failed while writing (the message says why)."""


class TelemetryRecorder:
    """Records a snapshot source to an MCAP file on its own thread.

    Args:
        source: ``snapshot()`` and ``snapshots_since(seq)`` (never anything else).
        path: the ``.mcap`` file to write.
        poll_s: polling period [s]; each poll writes every new snapshot.
        flush_s, visual_hz, metadata: as for ``TelemetryWriter``.
        on_flush: called on the recorder thread after each flush with the writer's stats
            (tests and the kill -9 check print the flushed seq from it).
        coverage: the lesion's coverage (``service.CoverageTracker``): written on ``/coverage`` when it
            changed, with its mask at most every ``COVERAGE_MASK_S`` and at the end (None: not recorded).
    """

    def __init__(
        self,
        source: SnapshotSource,
        path: str | Path,
        poll_s: float = POLL_S,
        flush_s: float = FLUSH_S,
        visual_hz: float = VISUAL_HZ,
        metadata: dict[str, str] | None = None,
        on_flush: Any = None,
        coverage: CoverageSource | None = None,
    ) -> None:
        self.source = source
        self.coverage = coverage
        self._cov_version = -1  # the coverage last written, and the last with its mask
        self._cov_mask_version = -1
        self._cov_mask_t = -math.inf
        self.path = Path(path)
        self.poll_s = poll_s
        self.flush_s = flush_s
        self.visual_hz = visual_hz
        self.metadata = dict(metadata or {})
        self.on_flush = on_flush
        self.writer: TelemetryWriter | None = None
        self.error: str | None = None
        self._pending_paths: list[tuple[int, list[list[float]], float, bool]] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.started_wall_s = 0.0
        #: CPU time the recorder thread used [s] (``time.thread_time``; the benchmark reports it).
        self.cpu_s = 0.0

    def start(self) -> None:
        """Open the file and start recording from the source's latest snapshot (raises ``OSError``)."""
        if self._thread is not None:
            return
        snap = self.source.snapshot()
        now_ns = time.time_ns()
        epoch_ns = now_ns - int(round(float(snap.t_s) * 1e9))
        meta = {"rate_hz": str(getattr(snap, "rate_hz", "")), "started_unix_ns": str(now_ns), **self.metadata}
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.writer = TelemetryWriter(
            self.path, epoch_ns, visual_hz=self.visual_hz, flush_s=self.flush_s, metadata=meta
        )
        self._seq = int(snap.seq) - 1  # include the latest published snapshot
        self.started_wall_s = time.monotonic()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="telemetry-recorder", daemon=True)
        self._thread.start()

    def note_path(self, path_id: int, points_m: Any, speed_m_s: float, closed: bool) -> None:
        """A path was posted (by the API or the GUI): write its waypoints with the next poll (thread-safe)."""
        pts = np.asarray(points_m, dtype=float).tolist()
        with self._lock:
            self._pending_paths.append((int(path_id), pts, float(speed_m_s), bool(closed)))

    def _drain(self, final: bool = False) -> None:
        w = self.writer
        assert w is not None
        snaps = self.source.snapshots_since(self._seq)
        with self._lock:
            paths, self._pending_paths = self._pending_paths, []
        for path_id, pts, speed, closed in paths:
            t_s = w.stats.last_t_s if w.stats.last_t_s is not None else 0.0
            w.write_path(t_s, path_id, pts, speed, closed)
        for s in snaps:
            w.write(s)
            # Give the GIL up after every snapshot (~0.1 ms of work): a loop thread waking for its
            # next period then waits at most that long, not the interpreter's 5 ms switch interval.
            time.sleep(0)
        if snaps:
            self._seq = int(snaps[-1].seq)
        if self.coverage is not None:
            self._write_coverage(final)

    def _write_coverage(self, final: bool) -> None:
        """``/coverage`` if it changed; its mask too if that is due (or at the end) and not written yet."""
        w, cov = self.writer, self.coverage
        assert w is not None and cov is not None
        version, now = cov.version, time.monotonic()
        mask_due = self._cov_mask_version != version and (final or now - self._cov_mask_t >= COVERAGE_MASK_S)
        if version == self._cov_version and not mask_due:
            return
        status = cov.status(mask=mask_due)
        w.write_coverage(w.stats.last_t_s if w.stats.last_t_s is not None else 0.0, status)
        self._cov_version = int(status["version"])
        if mask_due:
            self._cov_mask_version, self._cov_mask_t = self._cov_version, now

    def _run(self) -> None:
        w = self.writer
        assert w is not None
        cpu0 = time.thread_time()
        try:
            while not self._stop.wait(self.poll_s):
                self._drain()
                if w.maybe_flush() and self.on_flush is not None:
                    self.on_flush(w.stats)
            self._drain(final=True)
        except Exception as exc:  # noqa: BLE001 - reported by stop() / status, never kills the process
            self.error = f"{type(exc).__name__}: {exc}"
            w.abort()  # readable up to its last flush
        finally:
            self.cpu_s = time.thread_time() - cpu0

    def stop(self, timeout_s: float = 5.0) -> WriterStats:
        """Write what is left, finish the file (summary section) and return the stats (idempotent)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None
        w = self.writer
        if w is None:
            raise RecorderError("the recorder was not started")
        try:
            w.close()
        except Exception as exc:  # noqa: BLE001
            self.error = self.error or f"{type(exc).__name__}: {exc}"
        return w.stats

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    @property
    def size_bytes(self) -> int:
        try:
            return self.path.stat().st_size
        except OSError:
            return 0
