#!/usr/bin/env bash
# Re-resolve constraints.txt from pyproject.toml in a throw-away venv (Python 3.11).
set -euo pipefail
cd "$(dirname "$0")/.."
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
python -m venv "$tmp/venv"
"$tmp/venv/bin/pip" install -q "torch==2.13.0" -e ".[dev,peer]"
{
  echo "# Resolved set for Python 3.11 (pip freeze of a clean install of .[dev,peer]); refresh with"
  echo "# scripts/refresh_constraints.sh after changing dependencies in pyproject.toml."
  "$tmp/venv/bin/pip" freeze --exclude-editable | sed 's/^torch==\([0-9.]*\)+cpu$/torch==\1/'
} > constraints.txt
echo "wrote constraints.txt ($(grep -vc '^#' constraints.txt) packages)"
