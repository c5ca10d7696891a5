"""Fixtures for the hardware-driver tests: ``ur_peers`` starts UR peers as subprocesses."""

from tests.peers.ur_process import ur_peers  # noqa: F401  (a fixture)
