"""kill -9 during a recording: the file is readable up to its last flush (≤ 1 s lost)."""

from __future__ import annotations

import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from workstation.recording.reader import read_recording

ROOT = Path(__file__).resolve().parents[2]


def test_kill_9_leaves_a_readable_file(tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-m", "tests.recording.record_child", str(path)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    lines: queue.Queue[str] = queue.Queue()

    def _pump() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.put(line.strip())

    pump = threading.Thread(target=_pump, daemon=True)
    pump.start()
    flushed: list[tuple[int, float]] = []
    try:
        t_end = time.monotonic() + 60.0
        while len(flushed) < 4:  # four flushes: ~2 s recorded
            assert proc.poll() is None, f"the child exited early: {proc.stderr.read() if proc.stderr else ''}"
            assert time.monotonic() < t_end, f"no 4 flushes within 60 s (got {flushed})"
            try:
                line = lines.get(timeout=0.5)
            except queue.Empty:
                continue
            if line.startswith("flushed "):
                _, seq, t = line.split()
                flushed.append((int(seq), float(t)))
        # Kill between flushes, 1.2 s after the last flush we were told of: a writer that flushed
        # less often than every second would lose more than 1 s here.
        time.sleep(max(0.0, flushed[-1][1] + 1.2 - time.time()))
        os.kill(proc.pid, signal.SIGKILL)
        t_kill = time.time()
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
        pump.join(5.0)  # EOF once the child is gone
        for pipe in (proc.stdout, proc.stderr):
            if pipe is not None:
                pipe.close()
    assert proc.returncode == -signal.SIGKILL

    rec = read_recording(path)
    assert rec.truncated, "a killed writer leaves no summary section"
    seqs = [s["seq"] for s in rec.states]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), "periods are missing in what was read"
    last_flushed_seq = flushed[-1][0]
    assert seqs[-1] >= last_flushed_seq, f"read up to seq {seqs[-1]}, but seq {last_flushed_seq} was flushed"
    lost_s = t_kill - rec.log_time_ns[-1] / 1e9
    assert lost_s <= 1.0, f"the last {lost_s:.2f} s before the kill are lost (limit 1 s)"
    assert len(rec.states) > 500  # ~2 s at 500 Hz
    assert any(e["kind"] == "start" for e in rec.events)
