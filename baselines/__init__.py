"""Comparison methods behind the one `apdt.registry.Algorithm` interface."""
