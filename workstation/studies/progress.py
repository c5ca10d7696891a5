"""The sweep's progress line: tasks and cases done, failures, elapsed time and an ETA.

On a terminal it redraws one line (``\\r``); otherwise (a log, a pipe) it prints a line at most
every ``LOG_EVERY_S`` seconds and at the end. The ETA is the time per task so far (since Ray was
ready, so the start-up does not count) times the tasks left.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO

#: Seconds between progress lines when the output is not a terminal.
LOG_EVERY_S = 10.0
BAR = 24


def _clock(s: float) -> str:
    s = max(0.0, s)
    return f"{int(s // 60)}:{int(s % 60):02d}" if s >= 60 else f"{s:.0f} s"


class Progress:
    """Progress of one study (``quiet``: say nothing)."""

    def __init__(self, name: str, cases: int, cases_done: int, stream: TextIO | None = None, quiet: bool = False):
        self.name = name
        self.cases = cases
        self.cases_done = cases_done
        self.failed = 0
        self.stream = stream or sys.stderr
        self.quiet = quiet
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.tasks = 0
        self.tasks_done = 0
        self.t0 = time.monotonic()
        self.t_ready: float | None = None
        self._last_line = 0.0

    def _say(self, text: str) -> None:
        if not self.quiet:
            print(text, file=self.stream, flush=True)

    def start(self, tasks: int) -> None:
        self.tasks = tasks
        if self.cases_done:
            self._say(f"{self.name}: {self.cases_done} of {self.cases} cases already done (resumed)")

    def ready(self, what: str) -> None:
        self.t_ready = time.monotonic()
        self._say(f"{self.name}: {what}; {self.tasks} tasks for {self.cases - self.cases_done} cases")

    def task_done(self) -> None:
        self.tasks_done += 1
        self.tick(force=self.tasks_done == self.tasks)

    def case_done(self, failed: bool) -> None:
        self.cases_done += 1
        self.failed += int(failed)

    def eta_s(self) -> float | None:
        """Seconds left at the pace so far (None before the first task finished)."""
        if self.t_ready is None or self.tasks_done == 0:
            return None
        per_task = (time.monotonic() - self.t_ready) / self.tasks_done
        return per_task * (self.tasks - self.tasks_done)

    def line(self) -> str:
        frac = self.tasks_done / self.tasks if self.tasks else 1.0
        fill = int(round(frac * BAR))
        eta = self.eta_s()
        return (
            f"{self.name}: [{'#' * fill}{'.' * (BAR - fill)}] {self.tasks_done}/{self.tasks} tasks, "
            f"{self.cases_done}/{self.cases} cases, {self.failed} failed, {_clock(time.monotonic() - self.t0)}"
            f", ETA {'?' if eta is None else _clock(eta)}"
        )

    def tick(self, force: bool = False) -> None:
        if self.quiet or self.t_ready is None:
            return
        now = time.monotonic()
        if self.tty:
            if force or now - self._last_line >= 0.2:
                end = "\n" if force and self.tasks_done == self.tasks else ""
                print("\r" + self.line(), end=end, file=self.stream, flush=True)
                self._last_line = now
        elif force or now - self._last_line >= LOG_EVERY_S:
            self._say(self.line())
            self._last_line = now
