"""The ur_rtde driver tests (``ur_arm_cases.py``), run in a pytest subprocess.

ur_rtde 1.6.5 can crash the interpreter (SIGSEGV inside the library) when its controller
disappears mid-stream; in the workstation the driver lives in the control process,
whose death the workstation reports, but here a crash would take the whole test session down
with it. So the cases run in a child pytest: their failures fail this test with the child's
report, and a crash of the library is reported as such, rerunning the cases once to tell a
library crash (reported, then rerun) from a reproducible one (fails).
"""

from __future__ import annotations

import signal
import subprocess
import sys
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
CASES = Path(__file__).with_name("ur_arm_cases.py")


def _run() -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-rA", str(CASES)]
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)


def _crashed(r: subprocess.CompletedProcess[str]) -> bool:
    return r.returncode in (-signal.SIGSEGV, 128 + signal.SIGSEGV, -signal.SIGABRT, 128 + signal.SIGABRT)


def test_ur_rtde_driver_cases() -> None:
    r = _run()
    if _crashed(r):
        tail = "\n".join((r.stdout + r.stderr).splitlines()[-25:])
        warnings.warn(
            f"ur_rtde crashed the driver tests' process (rc {r.returncode}); rerunning once:\n{tail}", stacklevel=1
        )
        r = _run()
    summary = [ln for ln in r.stdout.splitlines() if ln.startswith(("PASSED", "FAILED", "ERROR"))]
    print("\n".join(summary))
    assert r.returncode == 0, f"rc {r.returncode}\n{r.stdout[-6000:]}\n{r.stderr[-3000:]}"
    assert sum(ln.startswith("PASSED") for ln in summary) >= 20  # the cases really ran
