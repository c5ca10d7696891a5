"""Scene recordings (``.viser``), streamed to disk while they are made.

A ``SceneSpool`` registers with a live viser server as viser's own ``StateSerializer`` does
(the current scene first, then every scene message the server sends; GUI messages filtered
out), but appends each message to a zstd-compressed spool file instead of keeping it in
memory; identical binary buffers (meshes) are stored once. Its records (kind, u32 length,
payload): ``V`` viser version, ``B`` a binary buffer, ``M`` one message ``(t_s, dict)`` as
msgpack (its buffers come before it), ``T`` the recording clock [s]. The spool is flushed every
``flush_s``, so a killed process leaves a spool readable up to its last flush.

``assemble_viser`` turns a spool into the ``.viser`` file viser's serializer would have
written for the same messages (the same decompressed bytes: msgpack header and messages, then
the aligned buffers) without holding it in memory. ``SceneRecorder`` runs the recording clock
(``insert_sleep`` every ``1 / clock_hz`` s), ends the scene part at its caps (duration, spool
size, free disk) with a message, and assembles the file at ``stop`` (``.part``, then renamed).
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
import struct
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import msgspec
import zstandard

#: Suffix of a scene recording's spool (next to the ``.viser`` it becomes).
SPOOL_SUFFIX = ".spool"
#: Suffix of a file being written (renamed to its own name once complete).
PART_SUFFIX = ".part"
#: Default caps of one scene recording: duration [s], spool size [bytes], free disk kept [bytes].
MAX_S = 4 * 3600.0
MAX_BYTES = 2_000_000_000
RESERVE_BYTES = 200_000_000

_VERSION, _BUFFER, _MESSAGE, _TIME = b"V", b"B", b"M", b"T"
_HEAD = struct.Struct("<cI")  # kind, payload length [bytes]
_READ_CHUNK = 1 << 20


class SceneRecordingError(RuntimeError):
    """A scene recording cannot start, or its ``.viser`` cannot be written (the message says why)."""


@dataclass
class SpoolStats:
    """What a spool holds: enough to lay out the ``.viser`` before copying the messages."""

    version: str = ""
    messages: int = 0
    message_bytes: int = 0
    buffer_lengths: list[int] = field(default_factory=list)
    duration_s: float = 0.0


def _remap(obj: Any, index: list[int]) -> None:
    """Rewrite the ``__binary_index`` of every binary placeholder in ``obj`` through ``index``."""
    if isinstance(obj, dict):
        if "__binary_index" in obj and "dtype" in obj:
            obj["__binary_index"] = index[obj["__binary_index"]]
        else:
            for v in obj.values():
                _remap(v, index)
    elif isinstance(obj, (list, tuple)):
        for v in obj:
            _remap(v, index)


class SceneSpool:
    """Appends a viser server's scene messages to ``path`` (see the module docstring).

    viser calls ``_insert_message`` under its record lock from whichever thread sends a message;
    nothing here may raise into it: a write error ends the spool and is kept in ``error``.
    """

    def __init__(self, server: Any, path: str | Path, flush_s: float = 0.5) -> None:
        self.server = server
        self.path = Path(path)
        self.flush_s = flush_s
        self.stats = SpoolStats()
        #: Why the spool stopped taking messages early ("" while it takes them).
        self.error = ""
        self._digests: dict[bytes, int] = {}
        self._time = 0.0
        self._file: IO[bytes] | None = None
        self._z: Any = None
        self._last_flush = 0.0
        self._handler: Any = None
        self._lock: Any = threading.RLock()

    def open(self) -> None:
        """Create the spool and register with the server, the current scene first (as viser's
        ``get_scene_serializer``); ``SceneRecordingError`` if this viser has no such hook."""
        import viser

        try:
            handler = self.server._websock_server
            lock, handles, buffer = handler._record_lock, handler._record_handles, handler._broadcast_buffer
        except AttributeError as exc:
            raise SceneRecordingError(f"viser {viser.__version__} lacks the scene serializer's hooks ({exc})") from None
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")  # noqa: SIM115 - closed by close()
        self._z = zstandard.ZstdCompressor(level=3).stream_writer(self._file, closefd=False)
        self.stats.version = viser.__version__
        self._put(_VERSION, viser.__version__.encode())
        self._handler, self._lock = handler, lock
        with lock:  # register + snapshot atomically, as get_scene_serializer does
            handles.append(self)
            with buffer.buffer_lock:
                current = list(buffer.message_from_id.values())
            for message in current:
                self._insert_message(message)
        self.flush()

    # ------------------------------------------------------------ called by viser ----------------
    def _insert_message(self, message: Any) -> None:
        if self._z is None or self.error or not message.include_in_scene_serialization:
            return
        try:
            local: list[memoryview] = []
            d = message.as_serializable_dict(local)
            if local:
                index = []
                for buf in local:
                    digest = hashlib.sha256(buf).digest()
                    k = self._digests.get(digest)
                    if k is None:
                        k = self._digests[digest] = len(self.stats.buffer_lengths)
                        self._put(_BUFFER, buf)
                        self.stats.buffer_lengths.append(buf.nbytes)
                    index.append(k)
                _remap(d, index)
            data = msgspec.msgpack.encode((self._time, d))
            self._put(_MESSAGE, data)
            self.stats.messages += 1
            self.stats.message_bytes += len(data)
        except Exception as exc:  # noqa: BLE001 - never into viser's send path
            self.error = f"{type(exc).__name__}: {exc}"

    def _put(self, kind: bytes, payload: bytes | memoryview) -> None:
        self._z.write(_HEAD.pack(kind, memoryview(payload).nbytes))
        self._z.write(payload)

    # ------------------------------------------------------------ the recording clock ------------
    def insert_sleep(self, dt_s: float) -> None:
        """Advance the recording's clock by ``dt_s`` [s] (≥ 0); flush when ``flush_s`` has passed."""
        if dt_s < 0:
            raise ValueError(f"a scene recording's clock cannot go back ({dt_s} s)")
        with self._lock:
            self._time += dt_s
            if self._z is None or self.error:
                return
            try:
                self._put(_TIME, struct.pack("<d", self._time))
            except Exception as exc:  # noqa: BLE001
                self.error = f"{type(exc).__name__}: {exc}"
        if time.monotonic() - self._last_flush >= self.flush_s:
            self.flush()

    @property
    def duration_s(self) -> float:
        return self._time

    def flush(self) -> None:
        """Write what is buffered to the file (a zstd block boundary: readable up to here)."""
        with self._lock:
            self._last_flush = time.monotonic()
            if self._z is None or self.error:
                return
            try:
                self._z.flush(zstandard.FLUSH_BLOCK)
                assert self._file is not None
                self._file.flush()
            except Exception as exc:  # noqa: BLE001
                self.error = f"{type(exc).__name__}: {exc}"

    @property
    def size_bytes(self) -> int:
        """Bytes written to the spool so far (compressed)."""
        f = self._file
        try:
            return f.tell() if f is not None and not f.closed else self.path.stat().st_size
        except (OSError, ValueError):
            return 0

    def close(self) -> None:
        """Unregister from the server and finish the spool (idempotent; errors go to ``error``)."""
        with self._lock:
            if self._handler is not None:
                with contextlib.suppress(ValueError):
                    self._handler._record_handles.remove(self)
                self._handler = None
            z, f, self._z, self._file = self._z, self._file, None, None
            self.stats.duration_s = self._time
            if z is None:
                return
            try:
                if not self.error:
                    z.write(_HEAD.pack(_TIME, 8) + struct.pack("<d", self._time))
                    z.flush(zstandard.FLUSH_FRAME)
            except Exception as exc:  # noqa: BLE001
                self.error = self.error or f"{type(exc).__name__}: {exc}"
            finally:
                assert f is not None
                try:
                    f.close()
                except OSError as exc:
                    self.error = self.error or f"{type(exc).__name__}: {exc}"


# ---------------------------------------------------------------- reading a spool ------------------
def _records(path: Path) -> Iterator[tuple[bytes, memoryview]]:
    """The complete records of a spool, in order; stops at its end or where it is cut or damaged
    (a killed writer, a full disk). Each payload is valid until the next record is taken."""
    with open(path, "rb") as f:
        reader = zstandard.ZstdDecompressor().stream_reader(f, read_across_frames=True)
        buf = bytearray()
        pos = 0
        eof = False

        def fill(need: int) -> bool:
            nonlocal buf, pos, eof
            while len(buf) - pos < need and not eof:
                try:
                    chunk = reader.read(max(_READ_CHUNK, need))
                except zstandard.ZstdError:
                    chunk = b""
                if not chunk:
                    eof = True
                    break
                if pos:
                    del buf[:pos]
                    pos = 0
                buf += chunk
            return len(buf) - pos >= need

        while fill(_HEAD.size):
            kind, n = _HEAD.unpack_from(buf, pos)
            if not fill(_HEAD.size + n):
                return
            start = pos + _HEAD.size
            view = memoryview(buf)[start : start + n]
            pos = start + n
            try:
                yield kind, view
            finally:
                view.release()


def scan_spool(path: str | Path) -> SpoolStats:
    """The stats of the complete records of a spool (one pass)."""
    st = SpoolStats()
    for kind, payload in _records(Path(path)):
        if kind == _MESSAGE:
            st.messages += 1
            st.message_bytes += len(payload)
        elif kind == _BUFFER:
            st.buffer_lengths.append(len(payload))
        elif kind == _TIME:
            st.duration_s = struct.unpack("<d", payload)[0]
        elif kind == _VERSION:
            st.version = bytes(payload).decode()
    return st


def _array_header(n: int) -> bytes:
    if n < 16:
        return bytes([0x90 | n])
    if n < 1 << 16:
        return b"\xdc" + n.to_bytes(2, "big")
    return b"\xdd" + n.to_bytes(4, "big")


def assemble_viser(spool: str | Path, out: str | Path, stats: SpoolStats | None = None, level: int = 3) -> int:
    """Write the ``.viser`` file of ``spool`` to ``out`` (streamed: two more passes over the
    spool); returns its size [bytes]. ``stats``: the spool's (else it is scanned first).

    Layout (viser's ``StateSerializer.serialize``): u64 inner size, then zstd of [u64 msgpack
    length, msgpack {durationSeconds, messages, viserVersion, binaryBufferLengths}, the buffers
    each 8-byte aligned]."""
    spool, out = Path(spool), Path(out)
    st = stats if stats is not None else scan_spool(spool)
    enc = msgspec.msgpack.encode
    head = b"\x84" + enc("durationSeconds") + enc(float(st.duration_s)) + enc("messages")
    head += _array_header(st.messages)
    tail = enc("viserVersion") + enc(st.version) + enc("binaryBufferLengths") + enc(tuple(st.buffer_lengths))
    payload_len = len(head) + st.message_bytes + len(tail)
    offset = 8 + payload_len
    for n in st.buffer_lengths:
        offset += (8 - offset % 8) % 8 + n
    inner_size = offset
    with open(out, "wb") as f:
        f.write(inner_size.to_bytes(8, "little"))
        z = zstandard.ZstdCompressor(level=level).stream_writer(f, size=inner_size, closefd=False)
        z.write(payload_len.to_bytes(8, "little"))
        z.write(head)
        written = 0
        for kind, payload in _records(spool):
            if kind == _MESSAGE and written < st.messages:
                z.write(payload)
                written += 1
        if written != st.messages:
            raise SceneRecordingError(f"{spool.name}: {written} messages, {st.messages} expected")
        z.write(tail)
        pos, k = 8 + payload_len, 0
        for kind, payload in _records(spool):
            if kind == _BUFFER and k < len(st.buffer_lengths):
                pad = (8 - pos % 8) % 8
                z.write(b"\x00" * pad)
                z.write(payload)
                pos += pad + len(payload)
                k += 1
        z.flush(zstandard.FLUSH_FRAME)
        size = f.tell()
    return size


def finish_spool(spool: str | Path, out: str | Path, stats: SpoolStats | None = None) -> int:
    """Assemble ``spool`` into ``out`` through ``out.part`` (renamed once complete) and delete the
    spool; returns the size [bytes]. On failure the spool is kept and the error raised."""
    spool, out = Path(spool), Path(out)
    part = out.with_name(out.name + PART_SUFFIX)
    try:
        size = assemble_viser(spool, part, stats)
        os.replace(part, out)
    except BaseException:
        with contextlib.suppress(OSError):
            part.unlink()
        raise
    with contextlib.suppress(OSError):
        spool.unlink()
    return size


# ---------------------------------------------------------------- the recorder ---------------------
class SceneRecorder:
    """Records a live viser server's scene to a ``.viser`` file, streamed through a spool.

    Args:
        server: the ``viser.ViserServer``.
        path: the ``.viser`` file; the spool is ``path + ".spool"`` until ``stop``.
        clock_hz: rate of the recording clock's ticks [Hz] (the scene updates at ≤ 60 Hz).
        max_s, max_bytes: the scene part ends (with a message in ``ended``) after this long or
            once its spool is this large [bytes]; the telemetry goes on.
        reserve_bytes: it ends too once the disk has less free space than this [bytes], so the
            telemetry keeps room.
    """

    def __init__(
        self,
        server: Any,
        path: str | Path,
        clock_hz: float = 30.0,
        max_s: float = MAX_S,
        max_bytes: int = MAX_BYTES,
        reserve_bytes: int = RESERVE_BYTES,
        flush_s: float = 0.5,
    ) -> None:
        self.server = server
        self.path = Path(path)
        self.spool_path = self.path.with_name(self.path.name + SPOOL_SUFFIX)
        self.clock_s = 1.0 / clock_hz
        self.max_s, self.max_bytes, self.reserve_bytes = max_s, max_bytes, reserve_bytes
        self._spool = SceneSpool(server, self.spool_path, flush_s=flush_s)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        #: Why the scene part ended before ``stop`` ("" if it did not).
        self.ended = ""
        self.size_bytes = 0

    def start(self) -> None:
        """Open the spool (raises ``OSError``, ``SceneRecordingError``) and start the clock."""
        if self._thread is not None:
            return
        self._spool.open()
        self._stop.clear()
        self._thread = threading.Thread(target=self._clock, name="scene-recorder-clock", daemon=True)
        self._thread.start()

    @property
    def error(self) -> str:
        """The spool's write error ("" if none)."""
        return self._spool.error

    @property
    def duration_s(self) -> float:
        return self._spool.duration_s

    @property
    def spool_bytes(self) -> int:
        return self._spool.size_bytes

    def _clock(self) -> None:
        sp = self._spool
        last = last_disk = time.monotonic()
        while not self._stop.wait(self.clock_s):
            now = time.monotonic()
            sp.insert_sleep(now - last)
            last = now
            if sp.error:
                self.ended = f"the scene recording stopped at {sp.duration_s:.1f} s: {sp.error}"
            elif sp.duration_s >= self.max_s:
                self.ended = f"the scene recording stopped at its cap of {self.max_s:.0f} s (the telemetry goes on)"
            elif sp.size_bytes >= self.max_bytes:
                self.ended = (
                    f"the scene recording stopped at its cap of {self.max_bytes / 1e6:.0f} MB "
                    f"after {sp.duration_s:.1f} s (the telemetry goes on)"
                )
            elif now - last_disk >= 0.5:
                last_disk = now
                free = _free_bytes(self.spool_path.parent)
                if free is not None and free < self.reserve_bytes:
                    self.ended = (
                        f"the scene recording stopped after {sp.duration_s:.1f} s: {free / 1e6:.0f} MB left on "
                        f"the disk (keeps {self.reserve_bytes / 1e6:.0f} MB for the telemetry)"
                    )
            if self.ended:
                sp.close()
                return

    def stop(self) -> int:
        """Stop, assemble and write the ``.viser`` file; returns its size [bytes].
        ``SceneRecordingError`` if it cannot be written (the spool is kept)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
            self._thread = None
        sp = self._spool
        sp.close()
        if not sp.path.exists():
            return self.size_bytes  # done before, or never started
        try:
            # The in-memory stats describe the spool only if every write reached it.
            self.size_bytes = finish_spool(sp.path, self.path, None if sp.error else sp.stats)
        except (OSError, SceneRecordingError, zstandard.ZstdError) as exc:
            raise SceneRecordingError(
                f"cannot write {self.path.name} ({type(exc).__name__}: {exc}), its data kept in "
                f"{sp.path.name} and made into {self.path.name} when the workstation next starts"
            ) from None
        return self.size_bytes


def _free_bytes(folder: Path) -> int | None:
    try:
        return shutil.disk_usage(folder).free
    except OSError:
        return None


def read_viser(path: str | Path) -> dict[str, Any]:
    """Read a ``.viser`` file back and check it whole: its sizes, every message's buffer index;
    returns the msgpack header (``durationSeconds``, ``messages``, ``viserVersion``,
    ``binaryBufferLengths``). ``SceneRecordingError`` if it is not a complete ``.viser`` file."""
    p = Path(path)
    try:
        raw = p.read_bytes()
        size = int.from_bytes(raw[:8], "little")
        inner = zstandard.ZstdDecompressor().decompress(raw[8:], max_output_size=size)
        n = int.from_bytes(inner[:8], "little")
        meta = msgspec.msgpack.decode(inner[8 : 8 + n])
    except (OSError, zstandard.ZstdError, msgspec.DecodeError) as exc:
        raise SceneRecordingError(f"{p.name}: not a readable .viser file ({type(exc).__name__}: {exc})") from None
    lengths = meta.get("binaryBufferLengths", []) if isinstance(meta, dict) else None
    if len(inner) != size or lengths is None or not isinstance(meta.get("messages"), list):
        raise SceneRecordingError(f"{p.name}: a truncated or malformed .viser file")
    end = 8 + n
    for k in lengths:
        end += (8 - end % 8) % 8 + k
    if end != size:
        raise SceneRecordingError(f"{p.name}: its buffers take {end} bytes, the file holds {size}")
    refs: list[int] = []

    def collect(obj: Any) -> None:
        if isinstance(obj, dict):
            if "__binary_index" in obj and "dtype" in obj:
                refs.append(int(obj["__binary_index"]))
            else:
                for v in obj.values():
                    collect(v)
        elif isinstance(obj, list):
            for v in obj:
                collect(v)

    collect(meta["messages"])
    if refs and not (min(refs) >= 0 and max(refs) < len(lengths)):
        raise SceneRecordingError(f"{p.name}: a message refers to a buffer it does not hold")
    return meta
