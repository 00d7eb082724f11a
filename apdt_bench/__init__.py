"""The application on the top floor: the `apdt` command line, above the core (`apdt`), the algorithms
(`baselines`), the harness (`sweeps`) and the report (`reports`). Nothing below imports it."""
