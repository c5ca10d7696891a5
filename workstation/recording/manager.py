"""Recording sessions of a running workstation: telemetry (+ scene), one at a time, kept on disk.

``RecordingManager(source, root, scene_server)``: ``start()`` begins a recording
``root/<id>/`` with ``telemetry.mcap`` (a ``TelemetryRecorder`` polling the snapshot source)
and, when a viser server is given, ``scene.viser`` (a ``SceneRecorder``); ``stop(id)`` finishes
both and writes ``recording.json``. The GUI's record button and the REST API share one
manager. Recordings already on disk (earlier runs) are listed too. Derived files are made on
first request and kept: ``frames.csv`` (``export.export_csv``) and ``replay.html``
(``export.export_html``).

Ids are the UTC start time ``YYYYmmdd-HHMMSS`` (``-2``, ``-3``, ... if taken): stable, sortable,
safe in URLs and file names.
"""

from __future__ import annotations

import json
import os
import re
import threading
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from workstation.recording.files import FRAMES_NAME, INFO_NAME, MCAP_NAME, REPLAY_NAME, VISER_NAME
from workstation.recording.scene import SceneRecorder
from workstation.recording.telemetry import SnapshotSource, TelemetryRecorder

#: Environment variable naming the folder of the workstation's recordings.
ENV_RECORDINGS = "WORKSTATION_RECORDINGS"
DEFAULT_RECORDINGS = Path("~/.local/share/sdm-workstation/recordings")


def default_recordings_dir() -> Path:
    """``$WORKSTATION_RECORDINGS``, else ``~/.local/share/sdm-workstation/recordings``."""
    env = os.environ.get(ENV_RECORDINGS)
    return Path(env).expanduser() if env else DEFAULT_RECORDINGS.expanduser()


ID_PATTERN = r"^[0-9]{8}-[0-9]{6}(-[0-9]{1,4})?$"
_ID_RE = re.compile(ID_PATTERN)

MCAP, VISER, CSV, HTML, INFO = MCAP_NAME, VISER_NAME, FRAMES_NAME, REPLAY_NAME, INFO_NAME
#: Files a recording can be downloaded as.
FILES = (MCAP, CSV, VISER, HTML)


class RecordingBusyError(RuntimeError):
    """A request the manager refuses in the current state (the message says why)."""


@dataclass
class RecordingInfo:
    """One recording (running or done).

    Attributes:
        id: ``YYYYmmdd-HHMMSS[-n]`` (UTC start).
        state: ``recording``, ``done`` or ``failed``.
        started_unix_s: start [s since the epoch].
        duration_s: elapsed (running) or recorded (done) wall time [s].
        frames: control periods written to the MCAP.
        gaps: periods the recorder missed (the source's history overran).
        mcap_bytes / viser_bytes: file sizes [bytes] (the ``.viser`` exists only once stopped).
        scene: a scene recording is (being) made.
        recorder_cpu_s: CPU time of the telemetry recorder's thread [s] (known once stopped).
        started_by: who pressed record (a GUI client or an API client id).
        error: why it failed ("" if it did not).
    """

    id: str
    state: str
    started_unix_s: float
    duration_s: float = 0.0
    frames: int = 0
    gaps: int = 0
    mcap_bytes: int = 0
    viser_bytes: int = 0
    scene: bool = False
    started_by: str | None = None
    error: str = ""
    recorder_cpu_s: float = 0.0
    files: list[str] = field(default_factory=list)

    @property
    def size_bytes(self) -> int:
        return self.mcap_bytes + self.viser_bytes


@dataclass
class _Session:
    info: RecordingInfo
    telemetry: TelemetryRecorder
    scene: SceneRecorder | None
    t0: float


class RecordingManager:
    """Recording sessions for one snapshot source (see the module docstring).

    Args:
        source: ``snapshot()`` / ``snapshots_since(seq)``.
        root: folder holding one sub-folder per recording (created if missing).
        scene_server: the ``viser.ViserServer`` whose scene is recorded too (None: telemetry only).
        metadata: extra metadata for every MCAP (string values).
    """

    def __init__(
        self,
        source: SnapshotSource,
        root: str | Path,
        scene_server: Any = None,
        metadata: dict[str, str] | None = None,
    ) -> None:
        self.source = source
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self.scene_server = scene_server
        self.metadata = dict(metadata or {})
        self._lock = threading.Lock()
        self._active: _Session | None = None
        #: Recordings being finished by ``stop()`` (files still being written), by id: still
        #: "recording" to every reader until ``recording.json`` is on disk.
        self._stopping: dict[str, RecordingInfo] = {}
        self._derive_lock = threading.Lock()

    # ---------------------------------------------------------------- sessions ----------------
    def _new_id(self) -> str:
        base = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
        rid, n = base, 1
        while (self.root / rid).exists():
            n += 1
            rid = f"{base}-{n}"
        return rid

    def start(self, started_by: str | None = None) -> RecordingInfo:
        """Start a recording; ``RecordingBusyError`` if one is running."""
        with self._lock:
            if self._active is not None:
                raise RecordingBusyError(f"recording {self._active.info.id} is running: stop it first")
            rid = self._new_id()
            folder = self.root / rid
            folder.mkdir(parents=True)
            info = RecordingInfo(
                id=rid, state="recording", started_unix_s=time.time(), scene=self.scene_server is not None
            )
            info.started_by = started_by
            tel = TelemetryRecorder(self.source, folder / MCAP, metadata={"id": rid, **self.metadata})
            tel.start()
            scene = None
            if self.scene_server is not None:
                scene = SceneRecorder(self.scene_server, folder / VISER)
                scene.start()
            self._active = _Session(info, tel, scene, time.monotonic())
            return self._refresh(self._active)

    def stop(self, rid: str) -> RecordingInfo:
        """Stop the running recording ``rid`` (a finished one is returned as it is). Returns once
        its files and ``recording.json`` are written; meanwhile readers see it as ``recording``.

        ``KeyError`` for an unknown id."""
        with self._lock:
            sess = self._active
            if sess is not None and sess.info.id == rid:
                self._stopping[rid] = replace(sess.info, files=[])  # first: get() always sees one of the two
                self._active = None
            else:
                sess = None
        if sess is None:
            while rid in self._stopping:  # another caller is finishing it: its result, once written
                time.sleep(0.02)
            info = self.get(rid)
            if info is None:
                raise KeyError(rid)
            return info
        try:
            return self._finish(sess)
        finally:
            with self._lock:
                self._stopping.pop(rid, None)

    def _finish(self, sess: _Session) -> RecordingInfo:
        """Stop the recorders, write ``recording.json``; the info as written."""
        rid = sess.info.id
        info = sess.info
        info.duration_s = time.monotonic() - sess.t0
        stats = sess.telemetry.stop()
        info.frames = stats.frames
        info.gaps = sum(b - a - 1 for a, b in stats.gaps)
        info.mcap_bytes = sess.telemetry.size_bytes
        info.recorder_cpu_s = sess.telemetry.cpu_s
        errors = [sess.telemetry.error] if sess.telemetry.error else []
        if sess.scene is not None:
            try:
                info.viser_bytes = sess.scene.stop()
            except Exception as exc:  # noqa: BLE001 - the telemetry is still good
                errors.append(f"scene: {type(exc).__name__}: {exc}")
        info.error = "; ".join(errors)
        info.state = "failed" if sess.telemetry.error else "done"
        info.files = self._files(rid)
        (self.root / rid / INFO).write_text(json.dumps(asdict(info), indent=2) + "\n")
        return info

    def stop_active(self) -> RecordingInfo | None:
        """Stop whatever runs (None if nothing does)."""
        sess = self._active
        return None if sess is None else self.stop(sess.info.id)

    def close(self) -> None:
        """Stop a running recording (server shutdown)."""
        self.stop_active()

    def note_path(self, path_id: int, points_m: Any, speed_m_s: float, closed: bool) -> None:
        """A path was posted: put its waypoints into the running recording (if any)."""
        sess = self._active
        if sess is not None:
            sess.telemetry.note_path(path_id, points_m, speed_m_s, closed)

    # ---------------------------------------------------------------- queries -----------------
    @property
    def active(self) -> RecordingInfo | None:
        sess = self._active
        return None if sess is None else self._refresh(sess)

    def _refresh(self, sess: _Session) -> RecordingInfo:
        info = sess.info
        info.duration_s = time.monotonic() - sess.t0
        w = sess.telemetry.writer
        if w is not None:
            info.frames = w.stats.frames
            info.gaps = sum(b - a - 1 for a, b in w.stats.gaps)
        info.mcap_bytes = sess.telemetry.size_bytes
        info.files = []
        return info

    def _files(self, rid: str) -> list[str]:
        folder = self.root / rid
        have = [f for f in (MCAP, VISER) if (folder / f).is_file()]
        derivable = [CSV] if MCAP in have else []
        derivable += [HTML] if VISER in have else []
        return sorted(set(have + derivable), key=FILES.index)

    def get(self, rid: str) -> RecordingInfo | None:
        """A recording by id (running or on disk); None if there is none."""
        if not _ID_RE.match(rid):
            return None
        sess = self._active
        if sess is not None and sess.info.id == rid:
            return self._refresh(sess)
        stopping = self._stopping.get(rid)
        if stopping is not None:  # its files are being finished: not yet done, and not a dead run
            return replace(stopping, files=[])
        folder = self.root / rid
        path = folder / INFO
        if path.is_file():
            try:
                data = json.loads(path.read_text())
                info = RecordingInfo(**{k: v for k, v in data.items() if k in RecordingInfo.__dataclass_fields__})
            except (ValueError, TypeError):
                mtime = path.stat().st_mtime
                info = RecordingInfo(id=rid, state="failed", started_unix_s=mtime, error="bad recording.json")
            info.files = self._files(rid)
            return info
        if (folder / MCAP).is_file():  # a run that never stopped (the process was killed)
            mcap = folder / MCAP
            return RecordingInfo(
                id=rid,
                state="failed",
                started_unix_s=mcap.stat().st_mtime,
                mcap_bytes=mcap.stat().st_size,
                error="not stopped (the process ended while recording); readable up to its last flush",
                files=self._files(rid),
            )
        return None

    def list(self) -> list[RecordingInfo]:
        """All recordings, newest first."""
        out = []
        for d in sorted(self.root.iterdir(), reverse=True) if self.root.is_dir() else []:
            if d.is_dir():
                info = self.get(d.name)
                if info is not None:
                    out.append(info)
        return out

    def file(self, rid: str, name: str) -> Path:
        """The path of one of ``FILES`` for a finished recording, derived on first request.

        ``KeyError``: unknown id or not available; ``RecordingBusyError``: still recording."""
        from workstation.recording.export import export_csv, export_html

        if name not in FILES:
            raise KeyError(name)
        info = self.get(rid)
        if info is None:
            raise KeyError(rid)
        if info.state == "recording":
            raise RecordingBusyError(f"recording {rid} is still running: stop it first")
        folder = self.root / rid
        path = folder / name
        if path.is_file():
            return path
        with self._derive_lock:
            if path.is_file():
                return path
            tmp = folder / (name + ".part")
            if name == CSV and (folder / MCAP).is_file():
                export_csv(folder / MCAP, tmp)
            elif name == HTML and (folder / VISER).is_file():
                export_html(folder / VISER, tmp, title=f"SDM workstation recording {rid}")
            else:
                raise KeyError(name)
            tmp.replace(path)
        return path
