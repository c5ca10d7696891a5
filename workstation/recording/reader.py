"""Read a telemetry recording back: states (the ``/state`` messages), events, paths, coverage, metadata.

Reads records in file order with ``mcap``'s ``StreamReader``, so a file whose writer was killed
(no summary section, possibly a partial last chunk) is read up to its last complete chunk;
``Recording.truncated`` then says so. ``snapshots()`` rebuilds ``Snapshot`` objects.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from mcap.records import Channel, Header, Message, Metadata
from mcap.stream_reader import StreamReader

from workstation.core import Snapshot
from workstation.recording import channels as ch

_ARRAY_FIELDS = ("q", "tip_m", "model_tip_m", "target_m", "reference_m", "rcm_m", "entry_axis")


class RecordingError(ValueError):
    """The file is not a readable telemetry recording (the message says why)."""


@dataclass
class Recording:
    """A telemetry recording read back (world frame, SI units).

    Attributes:
        states: the ``/state`` messages (``StateOut`` dicts), in file order.
        log_time_ns: their MCAP log times [ns since the epoch].
        events: the ``/events`` messages.
        paths: the ``/paths`` messages.
        coverage: the ``/coverage`` messages (``sdm.Coverage``), in file order.
        metadata: metadata records by name (the writer's is ``sdm.recording``).
        truncated: the file ends without its summary section (the writer did not finish).
        gaps: ``(seq before, seq after)`` wherever ``seq`` jumps by more than one.
    """

    states: list[dict[str, Any]] = field(default_factory=list)
    log_time_ns: list[int] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)
    paths: list[dict[str, Any]] = field(default_factory=list)
    coverage: list[dict[str, Any]] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    truncated: bool = False
    gaps: list[tuple[int, int]] = field(default_factory=list)
    messages: dict[str, int] = field(default_factory=dict)

    def snapshots(self) -> list[Snapshot]:
        """The states as ``Snapshot`` objects (fields not in the API schema take their defaults)."""
        out = []
        for s in self.states:
            kw = dict(s)
            for name in _ARRAY_FIELDS:
                kw[name] = np.asarray(kw[name], dtype=float)
            out.append(Snapshot(**kw))
        return out

    def column(self, name: str) -> np.ndarray:
        """One ``/state`` field over all states (vectors stacked: shape (N, k))."""
        return np.asarray([s[name] for s in self.states])


def read_recording(
    path: str | Path, topics: set[str] | None = None, progress: Callable[[int], None] | None = None
) -> Recording:
    """Read ``path`` (an ``.mcap`` written by ``TelemetryWriter``); ``topics`` limits what is decoded.

    ``progress(bytes_read)`` is called every few thousand messages (long files).
    """
    p = Path(path)
    rec = Recording()
    channels: dict[int, str] = {}
    want = topics
    try:
        f = p.open("rb")
    except OSError as exc:
        raise RecordingError(f"cannot open {p}: {exc.strerror or exc}") from None
    with f:
        reader = StreamReader(f, skip_magic=False)
        n = 0
        header = False
        try:
            for record in reader.records:
                if isinstance(record, Header):
                    header = True
                elif isinstance(record, Channel):
                    channels[record.id] = record.topic
                elif isinstance(record, Message):
                    topic = channels.get(record.channel_id, "?")
                    rec.messages[topic] = rec.messages.get(topic, 0) + 1
                    n += 1
                    if progress is not None and n % 5000 == 0:
                        progress(f.tell())
                    if want is not None and topic not in want:
                        continue
                    if topic == ch.STATE:
                        rec.states.append(json.loads(record.data))
                        rec.log_time_ns.append(int(record.log_time))
                    elif topic == ch.EVENTS:
                        rec.events.append(json.loads(record.data))
                    elif topic == ch.PATHS:
                        rec.paths.append(json.loads(record.data))
                    elif topic == ch.COVERAGE:
                        rec.coverage.append(json.loads(record.data))
                elif isinstance(record, Metadata):
                    rec.metadata[record.name] = dict(record.metadata)
        except Exception as exc:  # noqa: BLE001 - a killed writer leaves a partial record: stop there
            if not header:  # a cut-off file with its header is an (empty) recording, cut off
                raise RecordingError(f"{p} is not an MCAP telemetry recording ({type(exc).__name__}: {exc})") from None
            rec.truncated = True
    seqs = [int(s["seq"]) for s in rec.states]
    rec.gaps = [(a, b) for a, b in zip(seqs, seqs[1:], strict=False) if b > a + 1]
    return rec
