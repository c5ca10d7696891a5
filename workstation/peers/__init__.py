"""Protocol-level peers that speak the real wire formats, for tests and demos without hardware:
a UR controller (RTDE, dashboard, script port) and a CiA 402 cable drive.
"""

from typing import TYPE_CHECKING

from workstation.core.exports import lazy_exports

_EXPORTS = {
    "CablePeer": "cable_peer",
    "UrPeer": "ur_peer",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)

if TYPE_CHECKING:
    from workstation.peers.cable_peer import CablePeer
    from workstation.peers.ur_peer import UrPeer
