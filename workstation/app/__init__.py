"""The composition root: the ``workstation`` command line and ``start_workstation``, which wires the
control process, scene, API and recorder. Nothing imports it.
"""

from typing import TYPE_CHECKING

from workstation.core.exports import lazy_exports

_EXPORTS = {
    "Workstation": "serve",
    "main": "cli",
    "start_workstation": "serve",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)

if TYPE_CHECKING:
    from workstation.app.cli import main
    from workstation.app.serve import Workstation, start_workstation
