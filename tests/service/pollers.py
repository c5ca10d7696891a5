"""Finding the idle pollers (``service.loop_cpu.IdlePoller``) running on this machine, for tests."""

from __future__ import annotations

import os


def pollers(parent: int | None = None) -> list[int]:
    """Pids of running idle pollers (recognised by their command line), only ``parent``'s if given."""
    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/cmdline", "rb") as f:
                if b"PR_SET_PDEATHSIG" not in f.read():
                    continue
            with open(f"/proc/{entry}/stat") as f:
                ppid = int(f.read().split(") ")[-1].split()[1])
        except (OSError, IndexError, ValueError):
            continue
        if parent is None or ppid == parent:
            found.append(int(entry))
    return found
