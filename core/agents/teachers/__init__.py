"""Privileged scripted controllers that label states for imitation (DAgger) training."""

from core.agents.teachers.carracing import CarRacingPursuit

TEACHERS = {"carracing_pursuit": CarRacingPursuit}

__all__ = ["TEACHERS", "CarRacingPursuit"]
