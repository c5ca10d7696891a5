"""Kinematics: UR5 DH model, the snake (fitted model and physical plant), the coupled robot."""
