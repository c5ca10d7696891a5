"""Recordings: MCAP telemetry of every period, the 3D scene (``.viser``), the sessions the GUI
and API start, reading back, CSV/HTML export, run summaries and the report's figures.
"""

from typing import TYPE_CHECKING

from workstation.core.exports import lazy_exports

_EXPORTS = {
    "COVERAGE_NPZ": "report",
    "FRAMES_NAME": "files",
    "ID_PATTERN": "manager",
    "INFO_NAME": "files",
    "MCAP_NAME": "files",
    "REPLAY_NAME": "files",
    "Recording": "reader",
    "RecordingBusyError": "manager",
    "RecordingError": "reader",
    "RecordingInfo": "manager",
    "RecordingManager": "manager",
    "RecordingStorageError": "manager",
    "ReportError": "report",
    "Summary": "summary",
    "SummaryError": "summary",
    "TelemetryRecorder": "telemetry",
    "TelemetryWriter": "telemetry",
    "VISER_NAME": "files",
    "default_recordings_dir": "manager",
    "export_csv": "export",
    "export_html": "export",
    "load_coverage_grid": "report",
    "read_recording": "reader",
    "read_viser": "scene",
    "summarize": "summary",
    "write_report": "report",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)

if TYPE_CHECKING:
    from workstation.recording.export import export_csv, export_html
    from workstation.recording.files import FRAMES_NAME, INFO_NAME, MCAP_NAME, REPLAY_NAME, VISER_NAME
    from workstation.recording.manager import (
        ID_PATTERN,
        RecordingBusyError,
        RecordingInfo,
        RecordingManager,
        RecordingStorageError,
        default_recordings_dir,
    )
    from workstation.recording.reader import Recording, RecordingError, read_recording
    from workstation.recording.report import COVERAGE_NPZ, ReportError, load_coverage_grid, write_report
    from workstation.recording.scene import read_viser
    from workstation.recording.summary import Summary, SummaryError, summarize
    from workstation.recording.telemetry import TelemetryRecorder, TelemetryWriter
