"""The writer side of the snapshot ring's cross-process stress test: records whose every field is
a function of their seq, written flat out into a small ring (so slots are overwritten while
readers copy them); ``consistent`` tells an intact record from a torn one."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from workstation.core.state import Snapshot
from workstation.service.snapshot_ring import RingMemory, SnapshotRing


def pattern(base: Snapshot, k: int) -> Snapshot:
    """Record ``k``: numbers, vectors and long strings that all encode ``k``."""
    v = float(k)
    text = f"{k:012d}" * 30  # 360 bytes: a long field, written last of the strings
    return replace(
        base,
        seq=k,
        t_s=v * 1e-3,
        period_s=v,
        q=np.full(7, v),
        tip_m=np.array([v, -v, 2.0 * v]),
        target_m=np.array([v + 1.0, v + 2.0, v + 3.0]),
        message=text,
        fault=text[::-1],
        holder=f"h{k}",
        enabled=bool(k % 2),
    )


def consistent(s: Snapshot) -> bool:
    """True if every field of ``s`` encodes ``s.seq`` (an intact record)."""
    k = s.seq
    v = float(k)
    text = f"{k:012d}" * 30
    return (
        s.t_s == v * 1e-3
        and s.period_s == v
        and bool(np.all(s.q == v))
        and s.tip_m.tolist() == [v, -v, 2.0 * v]
        and s.target_m.tolist() == [v + 1.0, v + 2.0, v + 3.0]
        and s.message == text
        and s.fault == text[::-1]
        and s.holder == f"h{k}"
        and s.enabled == bool(k % 2)
    )


def run_writer(mem: RingMemory, n: int, base: Snapshot, go: Any, stop: Any) -> None:
    """Write records 0, 1, 2, ... into the ring until ``stop`` is set (after ``go``)."""
    ring = SnapshotRing(mem, n)
    go.wait(30)
    k = 0
    while not stop.is_set():
        ring.write(pattern(base, k))
        k += 1
