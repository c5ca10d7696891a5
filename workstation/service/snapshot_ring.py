"""Snapshots across processes: a ring of fixed-size records in shared memory, plus the e-stop flag.

The control process (the only writer) appends one record per period; readers in the workstation
process copy records out, never blocking the writer. The shared buffer (``RingMemory``: a
``multiprocessing`` ``RawArray`` and, where needed, a lock, handed to the child at spawn)::

    header  int64[4]:  [0] count of records written   [1] e-stop request flag   [2..3] spare
    seqs    int64[N]:  seq of the record in each slot (−1 while it is being written)
    records N × RECORD (a numpy structured dtype built from ``Snapshot``'s fields)

Record ``k`` lives in slot ``k mod N``. The writer marks the slot −1, writes it, stores ``k`` in
``seqs``, then raises ``count`` to ``k + 1``; a reader takes the slot's seq, copies the record and
takes the seq again: the copy is good iff both equal ``k`` (a seqlock per slot). That needs stores
seen in program order and atomic aligned 8-byte stores: x86-64's memory model (TSO) gives both,
and numpy's writes are plain stores (``LOCK_FREE_MACHINES``; stress-tested across processes).
Elsewhere (ARM, POWER: weakly ordered) writer and readers take a lock around each record; the
writer only ever tries it (a reader holding it makes the writer keep the record and publish it
the next period), so it never waits.
"""

from __future__ import annotations

import dataclasses
import os
import platform
import types
from collections.abc import Sequence
from multiprocessing.sharedctypes import SynchronizedBase
from typing import Any, NamedTuple, Union, get_args, get_origin, get_type_hints

import numpy as np

from workstation.core import Snapshot

#: The e-stop flag's values (``request_estop``): a press, an orderly shutdown's.
ESTOP_PRESSED, ESTOP_SHUTDOWN = 2, 1

#: Records kept (8 s at 500 Hz): a reader may fall this far behind before it loses records.
RING_LEN = 4096
#: ``platform.machine()`` names of the CPUs the lock-free seqlock is proven on (x86-64: TSO).
LOCK_FREE_MACHINES = frozenset({"x86_64", "AMD64", "amd64"})
#: Environment variable forcing the ring's mode: ``1`` the lock, ``0`` lock-free (tests).
ENV_RING_LOCK = "WORKSTATION_RING_LOCK"
#: Records a locked writer keeps while readers hold the lock (then the oldest go: a gap).
_PENDING_MAX = 64
#: Records a locked reader copies per lock hold (``columns_since``).
_LOCKED_BATCH = 256

_VEC_LEN = {"q": 7}  # other array fields are 3-vectors
_STR_BYTES = {
    "message": 400,
    "fault": 400,
    "holder": 120,
    "stop_reason": 200,
    "fixtures": 160,
    "fixture_binding": 160,
    "feedback": 120,
}
_DEFAULT_STR_BYTES = 24


def _record_dtype() -> np.dtype[Any]:
    hints = get_type_hints(Snapshot)
    fields: list[tuple[Any, ...]] = []
    for f in dataclasses.fields(Snapshot):
        tp = hints[f.name]
        if get_origin(tp) in (Union, types.UnionType):  # ``str | None``: None is stored as ""
            tp = next(a for a in get_args(tp) if a is not type(None))
        if tp is bool:
            fields.append((f.name, np.bool_))
        elif tp is int:
            fields.append((f.name, np.int64))
        elif tp is float:
            fields.append((f.name, np.float64))
        elif tp is str:
            fields.append((f.name, f"S{_STR_BYTES.get(f.name, _DEFAULT_STR_BYTES)}"))
        else:  # FloatArray
            fields.append((f.name, np.float64, (_VEC_LEN.get(f.name, 3),)))
    return np.dtype(fields)


RECORD = _record_dtype()
_FIELDS = [(f.name, RECORD.fields[f.name][0]) for f in dataclasses.fields(Snapshot)]  # type: ignore[index]
_OPTIONAL_STR = {"holder"}
_HEADER = 4


def buffer_bytes(n: int = RING_LEN) -> int:
    """Size of the shared buffer for ``n`` records [bytes]."""
    return 8 * (_HEADER + n) + RECORD.itemsize * n


def needs_lock(machine: str | None = None) -> bool:
    """Whether the ring must use its lock on this CPU (``machine``: ``platform.machine()``);
    ``$WORKSTATION_RING_LOCK`` (``1`` / ``0``) decides instead when set."""
    forced = os.environ.get(ENV_RING_LOCK, "")
    if forced in ("0", "1"):
        return forced == "1"
    return (machine if machine is not None else platform.machine()) not in LOCK_FREE_MACHINES


class RingMemory(NamedTuple):
    """The ring's shared memory: the buffer and, on CPUs that need it, the lock (None: lock-free)."""

    buf: Any
    lock: Any = None


def shared_memory(ctx: Any, n: int = RING_LEN, locked: bool | None = None) -> RingMemory:
    """A ring's memory made with the multiprocessing context ``ctx`` (to hand to a child at
    spawn); ``locked`` None: ``needs_lock()``."""
    lock = ctx.Lock() if (needs_lock() if locked is None else locked) else None
    return RingMemory(ctx.RawArray("b", buffer_bytes(n)), lock)


def _encode(text: str, size: int) -> bytes:
    raw = text.encode("utf-8")
    if len(raw) <= size:
        return raw
    return raw[: size - 3].decode("utf-8", errors="ignore").encode("utf-8") + "…".encode()


class SnapshotRing:
    """Views over the shared buffer; ``write`` in the control process, the rest anywhere.

    Args:
        buf: a ``RingMemory``, or the shared buffer alone (a ``RawArray`` of at least
            ``buffer_bytes(n)`` bytes, or any writable buffer in tests).
        n: slots.
        lock: the lock writer and readers share (``multiprocessing`` or ``threading``), for
            CPUs the seqlock is not proven on; None: lock-free (a ``RingMemory`` brings its own).
    """

    def __init__(self, buf: Any, n: int = RING_LEN, lock: Any = None) -> None:
        if isinstance(buf, RingMemory):
            buf, lock = buf.buf, buf.lock if lock is None else lock
        if isinstance(buf, SynchronizedBase):  # pragma: no cover - we hand out RawArrays
            buf = buf.get_obj()
        mem = memoryview(buf).cast("B")
        if len(mem) < buffer_bytes(n):
            raise ValueError(f"shared buffer too small: {len(mem)} < {buffer_bytes(n)} bytes")
        self.n = n
        self._header = np.frombuffer(mem, dtype=np.int64, count=_HEADER)
        self._seqs = np.frombuffer(mem, dtype=np.int64, count=n, offset=8 * _HEADER)
        self._records = np.frombuffer(mem, dtype=RECORD, count=n, offset=8 * (_HEADER + n))
        self._cache: tuple[int, Snapshot] | None = None
        self._lock = lock
        self._pending: list[Snapshot] = []

    @property
    def locked(self) -> bool:
        """True if writer and readers take the lock (else the lock-free seqlock)."""
        return self._lock is not None

    def reset(self) -> None:
        """Empty the ring (before the writer starts)."""
        self._header[:] = 0
        self._seqs[:] = -1

    # ------------------------------------------------------------ writer (control process) -------
    def write(self, snap: Snapshot) -> None:
        """Append ``snap`` as record ``snap.seq`` (must be ``count``). With the lock: only if it
        is free now, else it is kept and published, in order, with the next record."""
        lock = self._lock
        if lock is None:
            self._store(snap)
            return
        self._pending.append(snap)
        if not lock.acquire(False):
            del self._pending[:-_PENDING_MAX]
            return
        try:
            for s in self._pending:
                self._store(s)
        finally:
            lock.release()
        self._pending.clear()

    def _store(self, snap: Snapshot) -> None:
        k = snap.seq
        i = k % self.n
        self._seqs[i] = -1
        self._records[i] = tuple(
            _encode(getattr(snap, name) or "", dt.itemsize) if dt.kind == "S" else getattr(snap, name)
            for name, dt in _FIELDS
        )
        self._seqs[i] = k
        self._header[0] = k + 1

    # ------------------------------------------------------------ e-stop flag ---------------------
    def request_estop(self, shutdown: bool = False) -> None:
        """Raise the e-stop flag (any process; the loop latches it at the start of its next period).

        ``shutdown``: an orderly shutdown's (``ESTOP_SHUTDOWN``: the links are closed next, nothing
        is latched robot-side); a press (``ESTOP_PRESSED``) wins over it."""
        self._header[1] = ESTOP_SHUTDOWN if shutdown and self._header[1] != ESTOP_PRESSED else ESTOP_PRESSED

    def take_estop_request(self) -> int:
        """Once after ``request_estop``: ``ESTOP_PRESSED`` or ``ESTOP_SHUTDOWN``; else 0 (the control
        process calls this every period)."""
        flag = int(self._header[1])
        if flag:
            self._header[1] = 0
        return flag

    def clear_estop_request(self) -> None:
        self._header[1] = 0

    # ------------------------------------------------------------ readers -------------------------
    @property
    def count(self) -> int:
        """Records written so far (the next record's seq)."""
        return int(self._header[0])

    def _read(self, k: int) -> Snapshot | None:
        i = k % self.n
        lock = self._lock
        if lock is not None:
            with lock:
                if self._seqs[i] != k:
                    return None
                rec = self._records[i].copy()
            return _decode(rec)
        if self._seqs[i] != k:
            return None
        rec = self._records[i].copy()
        if self._seqs[i] != k:  # overwritten while we copied
            return None
        return _decode(rec)

    def latest(self) -> Snapshot | None:
        """The newest record (None before the first one); decoded once per new record."""
        for _ in range(8):
            c = self.count
            if c == 0:
                return None
            if self._cache is not None and self._cache[0] == c - 1:
                return self._cache[1]
            snap = self._read(c - 1)
            if snap is not None:
                self._cache = (c - 1, snap)
                return snap
        return self._cache[1] if self._cache else None  # pragma: no cover - writer lapped us 8 times

    def since(self, seq: int) -> list[Snapshot]:
        """Every record newer than ``seq`` still in the ring, oldest first (a gap means records were
        overwritten before they were read)."""
        c = self.count
        out: list[Snapshot] = []
        for k in range(max(seq + 1, c - self.n + 1), c):
            snap = self._read(k)
            if snap is not None:
                out.append(snap)
        return out

    def columns_since(self, seq: int, names: Sequence[str]) -> dict[str, np.ndarray]:
        """Fields of every record newer than ``seq`` still in the ring, as arrays (oldest first;
        ``"seq"`` always included) — no ``Snapshot`` objects, for monitors that need a few fields
        of every period (a vectorized copy; records overwritten meanwhile are dropped)."""
        c = self.count
        ks = np.arange(max(seq + 1, c - self.n + 1), c, dtype=np.int64)
        idx = ks % self.n
        if self._lock is not None:
            parts = []
            for j in range(0, len(idx), _LOCKED_BATCH):
                sl = idx[j : j + _LOCKED_BATCH]
                with self._lock:
                    parts.append((self._records[sl], self._seqs[sl] == ks[j : j + _LOCKED_BATCH]))
            recs = np.concatenate([r for r, _ in parts]) if parts else self._records[idx]
            ok = np.concatenate([o for _, o in parts]) if parts else np.zeros(0, dtype=bool)
        else:
            recs = self._records[idx]  # a copy (fancy indexing)
            ok = self._seqs[idx] == ks  # each slot's seq after the copy: unchanged means intact
        out = {name: np.array(recs[name][ok]) for name in names}
        out["seq"] = ks[ok]
        return out


def _decode(rec: np.void) -> Snapshot:
    kw: dict[str, Any] = {}
    for name, dt in _FIELDS:
        v = rec[name]
        if dt.kind == "S":
            s = bytes(v).decode("utf-8", errors="replace")
            kw[name] = (s or None) if name in _OPTIONAL_STR else s
        elif dt.kind == "b":
            kw[name] = bool(v)
        elif dt.kind == "i":
            kw[name] = int(v)
        elif dt.shape:
            a = np.array(v, dtype=float)
            a.flags.writeable = False
            kw[name] = a
        else:
            kw[name] = float(v)
    return Snapshot(**kw)


def snapshots_equal(a: Snapshot, b: Snapshot, fields: Sequence[str] | None = None) -> bool:
    """Field-wise equality (arrays compared exactly) — for tests."""
    for f in dataclasses.fields(Snapshot):
        if fields is not None and f.name not in fields:
            continue
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            if not np.array_equal(x, y):
                return False
        elif x != y:
            return False
    return True
