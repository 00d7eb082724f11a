"""apdt-bench: a reproducibility-first benchmark suite for the APDT paper (UAV-assisted AoI)."""

__version__ = "0.1.0"
