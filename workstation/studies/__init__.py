"""Studies at scale on Ray: pre-operative reach planning (which screw hole and depth reach the lesion)
and robustness sweeps of headless runs (``workstation sweep``), and the reach plan ``serve`` shows.
"""

from typing import TYPE_CHECKING

from workstation.core.exports import lazy_exports

_EXPORTS = {
    "EngineError": "engine",
    "PlanError": "plan",
    "Study": "study",
    "StudyError": "study",
    "load_plan": "plan",
    "load_study": "study",
    "main_sweep": "sweep",
    "parse_study": "study",
    "run_study": "sweep",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)

if TYPE_CHECKING:
    from workstation.studies.engine import EngineError
    from workstation.studies.plan import PlanError, load_plan
    from workstation.studies.study import Study, StudyError, load_study, parse_study
    from workstation.studies.sweep import main_sweep, run_study
