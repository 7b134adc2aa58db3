"""Baseline policies that do not go through a PW-Net (VIPER)."""

from .viper import VIPER, VIPERConfig, criticality

__all__ = ["VIPER", "VIPERConfig", "criticality"]
