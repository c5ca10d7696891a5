"""Headless simulation: scenario files and the closed-loop run against the plant snake."""
