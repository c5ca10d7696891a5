"""The file names in a recording's folder (a live recording or ``simulate --record``)."""

MCAP_NAME = "telemetry.mcap"
VISER_NAME = "scene.viser"
FRAMES_NAME = "frames.csv"
REPLAY_NAME = "replay.html"
INFO_NAME = "recording.json"
