"""Recording sessions of a running workstation: telemetry (+ scene), one at a time, kept on disk.

``RecordingManager(source, root, scene_server)``: ``start()`` begins a recording ``root/<id>/``
with ``telemetry.mcap`` (a ``TelemetryRecorder`` polling the snapshot source) and, with a viser
server, ``scene.viser`` (a ``SceneRecorder``, streamed to a spool); ``stop(id)`` finishes both and
writes ``recording.json``. Every file is written under a temporary name and renamed once
complete; the folder's lock file is held meanwhile. A dead writer shows as ``failed`` with its
reason; a disk that cannot take the files raises ``RecordingStorageError`` (the API's 507).
On start-up, folders left by a killed process (unlocked, unfinished) are finished as ``failed``
(``recover``). The GUI and the REST API share one manager. Derived files (``frames.csv``,
``replay.html``) are made on first request and kept.

Ids are the UTC start time ``YYYYmmdd-HHMMSS`` (``-2``, ``-3``, ... if taken): stable, sortable,
safe in URLs and file names.
"""

from __future__ import annotations

import calendar
import contextlib
import fcntl
import json
import os
import re
import shutil
import threading
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from workstation.recording.files import (
    FRAMES_NAME,
    INFO_NAME,
    LOCK_NAME,
    MCAP_NAME,
    PART_SUFFIX,
    REPLAY_NAME,
    SPOOL_NAME,
    VISER_NAME,
)
from workstation.recording.scene import SceneRecorder, SceneRecordingError, finish_spool
from workstation.recording.telemetry import SnapshotSource, TelemetryRecorder

#: Environment variable naming the folder of the workstation's recordings.
ENV_RECORDINGS = "WORKSTATION_RECORDINGS"
DEFAULT_RECORDINGS = Path("~/.local/share/sdm-workstation/recordings")
#: Free space a recording needs to start [bytes]; the scene part also ends below it (the
#: telemetry keeps that room).
MIN_FREE_BYTES = 64_000_000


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


class RecordingStorageError(RuntimeError):
    """The disk cannot take a recording's files: full, too little free space, not writable
    (the message says which file and why; the API answers 507)."""


def _storage_error(what: str, exc: OSError) -> RecordingStorageError:
    return RecordingStorageError(f"{what}: {exc.strerror or exc} ({exc.filename or 'the recordings disk'})")


@dataclass
class RecordingInfo:
    """One recording (running or done).

    Attributes:
        id: ``YYYYmmdd-HHMMSS[-n]`` (UTC start).
        state: ``recording``, ``done`` or ``failed`` (the telemetry writer died, or the process
            ended while recording).
        started_unix_s: start [s since the epoch].
        duration_s: elapsed (running) or recorded (done) wall time [s].
        frames: control periods written to the MCAP.
        gaps: periods the recorder missed (the source's history overran).
        mcap_bytes / viser_bytes: file sizes [bytes] (while recording: the scene's spool).
        scene: a scene recording is (being) made.
        recorder_cpu_s: CPU time of the telemetry recorder's thread [s] (known once stopped).
        started_by: who pressed record (a GUI client or an API client id).
        error: what went wrong ("" if nothing): a dead writer, the scene part ended early, a
            file that could not be written.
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
    lock: int  # the folder's lock file (flock held while recording)
    scene_error: str = ""


def _lock_folder(folder: Path) -> int | None:
    """Take the folder's lock (``LOCK_NAME``, flock; held until the fd closes, e.g. when the
    process dies); the fd, or None if another process holds it."""
    fd = os.open(folder / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        return None
    except BaseException:
        os.close(fd)
        raise
    return fd


def _unlock(fd: int) -> None:
    with contextlib.suppress(OSError):
        os.close(fd)


def _drop_lock_file(folder: Path) -> None:
    """Remove a finished recording's lock file (a process that opened it meanwhile finds
    ``recording.json`` and leaves the folder alone)."""
    with contextlib.suppress(OSError):
        (folder / LOCK_NAME).unlink()


def _part(path: Path) -> Path:
    return path.with_name(path.name + PART_SUFFIX)


def _write_info(folder: Path, info: RecordingInfo) -> None:
    """``recording.json`` through ``recording.json.part`` (renamed once written; raises ``OSError``)."""
    path = folder / INFO
    tmp = _part(path)
    try:
        with open(tmp, "w") as f:
            f.write(json.dumps(asdict(info), indent=2) + "\n")
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


class RecordingManager:
    """Recording sessions for one snapshot source (see the module docstring).

    Args:
        source: ``snapshot()`` / ``snapshots_since(seq)``.
        root: folder holding one sub-folder per recording (created if missing).
        scene_server: the ``viser.ViserServer`` whose scene is recorded too (None: telemetry only).
        metadata: extra metadata for every MCAP (string values).
        min_free_bytes: free space a recording needs to start [bytes] (``MIN_FREE_BYTES``).
        recover: finish folders a killed process left (``recover``) on a background thread.
        coverage: the lesion's coverage (``service.CoverageTracker``), recorded on ``/coverage`` (None: not).
    """

    def __init__(
        self,
        source: SnapshotSource,
        root: str | Path,
        scene_server: Any = None,
        metadata: dict[str, str] | None = None,
        min_free_bytes: int = MIN_FREE_BYTES,
        recover: bool = True,
        coverage: Any = None,
    ) -> None:
        self.source = source
        self.coverage = coverage
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self.scene_server = scene_server
        self.metadata = dict(metadata or {})
        self.min_free_bytes = int(min_free_bytes)
        self._lock = threading.Lock()
        self._active: _Session | None = None
        #: Recordings being finished by ``stop()`` (files still being written), by id: still
        #: "recording" to every reader until ``recording.json`` is on disk.
        self._stopping: dict[str, RecordingInfo] = {}
        #: Finished recordings whose ``recording.json`` could not be written (the disk is full):
        #: shown from here; ``stop`` and ``close`` try again.
        self._unsaved: dict[str, tuple[RecordingInfo, str]] = {}
        self._derive_lock = threading.Lock()
        self._closed = False
        self._recovery: threading.Thread | None = None
        if recover:  # the folders there now (a recording started meanwhile is newer)
            names = [d.name for d in self.root.iterdir()]
            self._recovery = threading.Thread(
                target=self.recover, args=(names,), name="recording-recovery", daemon=True
            )
            self._recovery.start()

    # ---------------------------------------------------------------- sessions ----------------
    def _new_id(self) -> str:
        base = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
        rid, n = base, 1
        while (self.root / rid).exists():
            n += 1
            rid = f"{base}-{n}"
        return rid

    def start(self, started_by: str | None = None) -> RecordingInfo:
        """Start a recording; ``RecordingBusyError`` if one is running, ``RecordingStorageError``
        if the disk cannot take it."""
        with self._lock:
            if self._closed:
                raise RecordingBusyError("the workstation is shutting down: no new recording")
            if self._active is not None:
                info = self._refresh(self._active)
                why = f" ({info.error})" if info.state == "failed" else ""
                raise RecordingBusyError(f"recording {info.id} {'failed' if why else 'is running'}{why}: stop it first")
            try:
                free = shutil.disk_usage(self.root).free
            except OSError as exc:
                raise _storage_error("cannot start a recording", exc) from None
            if free < self.min_free_bytes:
                raise RecordingStorageError(
                    f"cannot start a recording: {free / 1e6:.1f} MB free on the recordings disk ({self.root}), "
                    f"{self.min_free_bytes / 1e6:.0f} MB needed"
                )
            rid = self._new_id()
            folder = self.root / rid
            lock: int | None = None
            tel: TelemetryRecorder | None = None
            try:
                folder.mkdir(parents=True)
                lock = _lock_folder(folder)
                if lock is None:
                    raise RecordingBusyError(f"recording {rid}: its folder is locked by another process")
                tel = TelemetryRecorder(
                    self.source, _part(folder / MCAP), metadata={"id": rid, **self.metadata}, coverage=self.coverage
                )
                tel.start()
            except OSError as exc:
                if lock is not None:
                    _unlock(lock)
                shutil.rmtree(folder, ignore_errors=True)
                raise _storage_error("cannot start a recording", exc) from None
            info = RecordingInfo(
                id=rid, state="recording", started_unix_s=time.time(), scene=self.scene_server is not None
            )
            info.started_by = started_by
            scene, scene_error = None, ""
            if self.scene_server is not None:
                scene = SceneRecorder(self.scene_server, folder / VISER, reserve_bytes=self.min_free_bytes)
                try:
                    scene.start()
                except (OSError, SceneRecordingError) as exc:  # the telemetry is recorded all the same
                    scene, scene_error = None, f"scene: not recorded ({exc})"
            self._active = _Session(info, tel, scene, time.monotonic(), lock, scene_error)
            return self._refresh(self._active)

    def stop(self, rid: str) -> RecordingInfo:
        """Stop the running recording ``rid`` (a finished one is returned as it is). Returns once
        its files and ``recording.json`` are written; meanwhile readers see it as ``recording``.

        ``KeyError`` for an unknown id; ``RecordingStorageError`` if ``recording.json`` cannot be
        written (the recording is kept, shown as failed; stopping it again tries again)."""
        with self._lock:
            sess = self._active
            if sess is not None and sess.info.id == rid:
                self._stopping[rid] = replace(self._refresh(sess), files=[])  # first: get() sees one of the two
                self._active = None
            else:
                sess = None
        if sess is None:
            while rid in self._stopping:  # another caller is finishing it: its result, once written
                time.sleep(0.02)
            if rid in self._unsaved:
                return self._save_unsaved(rid)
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
        """Stop the recorders, give the files their names, write ``recording.json``; the info."""
        rid = sess.info.id
        folder = self.root / rid
        info = sess.info
        try:
            info.duration_s = time.monotonic() - sess.t0
            tel = sess.telemetry
            stats = tel.stop()
            info.frames = stats.frames
            info.gaps = sum(b - a - 1 for a, b in stats.gaps)
            info.recorder_cpu_s = tel.cpu_s
            errors = [f"telemetry: {tel.error} (readable up to its last flush)"] if tel.error else []
            try:
                if tel.path.exists():
                    os.replace(tel.path, folder / MCAP)
            except OSError as exc:
                errors.append(f"telemetry: cannot rename {tel.path.name}: {exc}")
            info.mcap_bytes = _size(folder / MCAP)
            if sess.scene_error:
                errors.append(sess.scene_error)
            if sess.scene is not None:
                if sess.scene.ended:
                    errors.append(sess.scene.ended)
                try:
                    info.viser_bytes = sess.scene.stop()
                except SceneRecordingError as exc:  # the telemetry is still good
                    errors.append(f"scene: {exc}")
            info.error = "; ".join(errors)
            info.state = "failed" if tel.error else "done"
            info.files = self._files(rid)
            try:
                _write_info(folder, info)
            except OSError as exc:
                with self._lock:
                    self._unsaved[rid] = (info, str(exc.strerror or exc))
                raise _storage_error(f"recording {rid}: cannot write {INFO}", exc) from None
            _drop_lock_file(folder)
            return info
        finally:
            _unlock(sess.lock)

    def _save_unsaved(self, rid: str) -> RecordingInfo:
        """Try again to write the ``recording.json`` of a recording that stopped on a full disk."""
        info, _ = self._unsaved[rid]
        info.files = self._files(rid)
        try:
            _write_info(self.root / rid, info)
        except OSError as exc:
            with self._lock:
                self._unsaved[rid] = (info, str(exc.strerror or exc))
            raise _storage_error(f"recording {rid}: cannot write {INFO}", exc) from None
        with self._lock:
            self._unsaved.pop(rid, None)
        _drop_lock_file(self.root / rid)
        return info

    def stop_active(self) -> RecordingInfo | None:
        """Stop whatever runs (None if nothing does)."""
        sess = self._active
        return None if sess is None else self.stop(sess.info.id)

    def close(self) -> None:
        """Stop a running recording and write what is unsaved, as far as the disk allows (server
        shutdown: never raises for a full disk); no recording starts after it."""
        with self._lock:
            self._closed = True
        with contextlib.suppress(RecordingStorageError):
            self.stop_active()
        for rid in list(self._unsaved):
            with contextlib.suppress(RecordingStorageError):
                self._save_unsaved(rid)

    def note_path(self, path_id: int, points_m: Any, speed_m_s: float, closed: bool) -> None:
        """A path was posted: put its waypoints into the running recording (if any)."""
        sess = self._active
        if sess is not None:
            sess.telemetry.note_path(path_id, points_m, speed_m_s, closed)

    # ---------------------------------------------------------------- recovery ----------------
    def recover(self, names: list[str] | None = None) -> list[str]:
        """Finish what a killed process left in the folders nobody holds (``names``, default
        all): give the MCAP its name, make the scene's spool into ``scene.viser``, write
        ``recording.json`` (``failed``, saying why). Returns the ids it finished; a folder it
        cannot finish (e.g. still no space) is left as it is."""
        done: list[str] = []
        for name in sorted(names if names is not None else [d.name for d in self.root.iterdir()]):
            folder = self.root / name
            if not (_ID_RE.match(name) and folder.is_dir()):
                continue
            unfinished = not (folder / INFO).exists() and ((folder / MCAP).exists() or _part(folder / MCAP).exists())
            if not (unfinished or (folder / SPOOL_NAME).exists()):
                continue
            if self._is_ours(folder.name):
                continue
            try:
                lock = _lock_folder(folder)
            except OSError:
                continue
            if lock is None:
                continue  # another process records into it
            try:
                if self._recover_folder(folder):
                    done.append(folder.name)
                    _drop_lock_file(folder)
            except OSError:
                pass  # e.g. still no space: left as it is, tried again at the next start
            finally:
                _unlock(lock)
        return done

    def _is_ours(self, rid: str) -> bool:
        sess = self._active
        return (sess is not None and sess.info.id == rid) or rid in self._stopping or rid in self._unsaved

    def _recover_folder(self, folder: Path) -> bool:
        from workstation.recording.reader import RecordingError, read_recording

        rid = folder.name
        part = _part(folder / MCAP)
        if part.exists():
            os.replace(part, folder / MCAP)
        notes = []
        if (folder / SPOOL_NAME).exists():
            try:
                finish_spool(folder / SPOOL_NAME, folder / VISER)
                notes.append("scene up to its last flush")
            except (SceneRecordingError, ValueError) as exc:
                notes.append(f"scene: unreadable spool ({exc})")
        if (folder / INFO).exists():  # stopped, but its scene could not be written then
            try:
                info = RecordingInfo(**_info_fields(json.loads((folder / INFO).read_text())))
            except (ValueError, TypeError):
                return False
            info.viser_bytes = _size(folder / VISER)
            if info.viser_bytes:
                info.error = "; ".join(e for e in info.error.split("; ") if not e.startswith("scene: cannot write"))
        else:
            mcap = folder / MCAP
            frames, rate = 0, 0.0
            if mcap.exists():
                try:
                    rec = read_recording(mcap, topics=set())
                    frames = rec.messages.get("/state", 0)
                    rate = float(rec.metadata.get("sdm.recording", {}).get("rate_hz") or 0.0)
                except (RecordingError, ValueError):
                    pass
            started = mcap.stat().st_mtime if mcap.exists() else folder.stat().st_mtime
            with contextlib.suppress(ValueError):
                started = calendar.timegm(time.strptime(rid[:15], "%Y%m%d-%H%M%S"))
            info = RecordingInfo(
                id=rid,
                state="failed",
                started_unix_s=started,
                duration_s=frames / rate if rate > 0 else 0.0,
                frames=frames,
                mcap_bytes=_size(mcap),
                viser_bytes=_size(folder / VISER),
                scene=(folder / VISER).exists(),
                started_by=None,
                error="not stopped (the workstation ended while recording): telemetry readable up to its last "
                "flush" + "".join(f"; {n}" for n in notes),
            )
        info.files = self._files(rid)
        _write_info(folder, info)
        return True

    # ---------------------------------------------------------------- queries -----------------
    @property
    def active(self) -> RecordingInfo | None:
        sess = self._active
        return None if sess is None else self._refresh(sess)

    def _refresh(self, sess: _Session) -> RecordingInfo:
        info = sess.info
        info.duration_s = time.monotonic() - sess.t0
        tel = sess.telemetry
        w = tel.writer
        if w is not None:
            info.frames = w.stats.frames
            info.gaps = sum(b - a - 1 for a, b in w.stats.gaps)
        info.mcap_bytes = tel.size_bytes
        errors = [f"telemetry: {tel.error} (readable up to its last flush)"] if tel.error else []
        if sess.scene_error:
            errors.append(sess.scene_error)
        if sess.scene is not None:
            info.viser_bytes = sess.scene.spool_bytes
            if sess.scene.ended:
                errors.append(sess.scene.ended)
        info.error = "; ".join(errors)
        info.state = "failed" if tel.error else "recording"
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
        unsaved = self._unsaved.get(rid)
        if unsaved is not None:
            info, why = unsaved
            note = f"{INFO} not written ({why}): stop it again once the disk has room"
            return replace(info, state="failed", error="; ".join(e for e in (info.error, note) if e), files=[])
        folder = self.root / rid
        path = folder / INFO
        if path.is_file():
            try:
                info = RecordingInfo(**_info_fields(json.loads(path.read_text())))
            except (ValueError, TypeError):
                mtime = path.stat().st_mtime
                info = RecordingInfo(id=rid, state="failed", started_unix_s=mtime, error="bad recording.json")
            info.files = self._files(rid)
            return info
        if not folder.is_dir():
            return None
        mcap = next((p for p in (folder / MCAP, _part(folder / MCAP)) if p.is_file()), None)
        if mcap is None:
            return None
        if _held_elsewhere(folder):
            return RecordingInfo(
                id=rid,
                state="recording",
                started_unix_s=mcap.stat().st_ctime,
                mcap_bytes=_size(mcap),
                error="recorded by another workstation process",
            )
        return RecordingInfo(  # a run that never stopped (the process was killed): finished at the next start
            id=rid,
            state="failed",
            started_unix_s=mcap.stat().st_mtime,
            mcap_bytes=_size(mcap),
            error="not stopped (the process ended while recording); readable up to its last flush",
            files=self._files(rid),
        )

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

        ``KeyError``: unknown id or not available; ``RecordingBusyError``: still recording;
        ``RecordingStorageError``: a derived file cannot be written."""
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
            tmp = _part(path)
            try:
                if name == CSV and (folder / MCAP).is_file():
                    export_csv(folder / MCAP, tmp)
                elif name == HTML and (folder / VISER).is_file():
                    export_html(folder / VISER, tmp, title=f"SDM workstation recording {rid}")
                else:
                    raise KeyError(name)
                tmp.replace(path)
            except OSError as exc:
                with contextlib.suppress(OSError):
                    tmp.unlink()
                raise _storage_error(f"recording {rid}: cannot write {name}", exc) from None
        return path


def _info_fields(data: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in data.items() if k in RecordingInfo.__dataclass_fields__}


def _size(path: Path) -> int:
    try:
        return path.stat().st_size
    except OSError:
        return 0


def _held_elsewhere(folder: Path) -> bool:
    """True if another process holds the folder's lock (it is recording into it)."""
    try:
        fd = os.open(folder / LOCK_NAME, os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    except OSError:
        return False
    finally:
        os.close(fd)
    return False
