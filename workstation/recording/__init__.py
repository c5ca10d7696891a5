"""Recordings: telemetry (MCAP), scene recordings (``.viser``), exports and report figures.

- ``channels``: the MCAP topics and their JSON schemas (Foxglove's well-known shapes);
- ``events``: events (enable, e-stop, faults, mode changes, ...) derived from snapshot changes;
- ``telemetry``: ``TelemetryWriter`` (encodes and writes) and ``TelemetryRecorder`` (its own thread,
  polling a snapshot source's ``snapshots_since``);
- ``reader``: reads a recording back (also a truncated one);
- ``export``: ``frames.csv`` columns from an MCAP; a self-contained replay HTML from a ``.viser``;
- ``scene``: the scene recording through viser's serializer;
- ``manager``: recording sessions (telemetry + scene) for the GUI and the API;
- ``headless``: ``simulate --record``;
- ``report``: figures and the one-page summary.
"""
