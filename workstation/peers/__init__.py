"""Protocol-level peers: stand-ins that speak the real wire formats, for tests and demos without hardware."""
