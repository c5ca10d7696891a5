"""Suite-wide setup: the compiled control step is built (or loaded from its cache) once, up front.

A fresh checkout compiles ``workstation/control/kernel.py`` the first time a controller is made
(~15 s); done here, no test that starts the workstation in a subprocess meets it under its timeout.
"""

from __future__ import annotations

import pytest


def pytest_sessionstart(session: pytest.Session) -> None:
    from workstation.control.controller import load_kernel

    load_kernel()
