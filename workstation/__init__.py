"""SDM workstation: UR5 + snake-like manipulator teleoperation through a remote center of motion."""
