"""Robot drivers: the UR5 arm and the cable motor, simulated or over the network."""
