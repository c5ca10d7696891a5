"""The control service: the fixed-rate loop that owns the robot, its drivers and its request API."""
