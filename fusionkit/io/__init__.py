"""Readers and writers of the formats of this field (trajectories, recordings, calibration)."""
