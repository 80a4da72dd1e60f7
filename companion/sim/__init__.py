"""Offline closed-loop simulation, scenarios and metrics."""
