"""Metrics, figures and sweeps computed from results folders."""
