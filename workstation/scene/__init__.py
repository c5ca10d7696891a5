"""The 3D scene and per-browser GUI (viser): ``SceneViewer`` composes the scene graph, one
control panel per browser and the scene thread; ``SceneAccess`` is the page's port and who may do what.
"""

from typing import TYPE_CHECKING

from workstation.core.exports import lazy_exports

_EXPORTS = {
    "SCENE_HZ": "viewer",
    "SceneAccess": "access",
    "SceneViewer": "viewer",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)

if TYPE_CHECKING:
    from workstation.scene.access import SceneAccess
    from workstation.scene.viewer import SCENE_HZ, SceneViewer
