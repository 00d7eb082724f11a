"""The application on the top floor: the `apdt` command line, above the core (`apdt`), the algorithms
(`baselines`), the harness (`sweeps`) and the report (`reports`). Nothing below imports it."""

__version__ = "0.1.0"
"""The same as pyproject.toml's; `apdt --version` reads the installed package's first."""
