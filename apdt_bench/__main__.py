"""`python -m apdt_bench` is the `apdt` command."""

import sys

from apdt_bench.cli import main

sys.exit(main())
