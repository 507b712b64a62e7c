"""Perception shared by the detectors (not a process of its own)."""
