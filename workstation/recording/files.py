"""The file names in a recording's folder (a live recording or ``simulate --record``).

While a live recording runs its files carry ``PART_SUFFIX`` (the scene: ``SPOOL_NAME``) and
``LOCK_NAME`` is locked; each gets its own name only once complete.
"""

MCAP_NAME = "telemetry.mcap"
VISER_NAME = "scene.viser"
FRAMES_NAME = "frames.csv"
REPLAY_NAME = "replay.html"
INFO_NAME = "recording.json"
PART_SUFFIX = ".part"
SPOOL_NAME = VISER_NAME + ".spool"
LOCK_NAME = ".lock"
