"""The README's paper-scale claims tables are the published ones: for each docs/results/*/claims.md, its
id, claim, claimed, value, CI and verdict as `reports.publish.readme_table` writes them."""

from __future__ import annotations

from pathlib import Path

import pytest

from reports.publish import readme_table

ROOT = Path(__file__).resolve().parents[1]
PUBLISHED = sorted(path.parent for path in (ROOT / "docs" / "results").glob("*/claims.md"))


@pytest.mark.parametrize("folder", PUBLISHED, ids=[p.name for p in PUBLISHED])
def test_the_readme_shows_each_published_claims_table_as_published(folder):
    assert readme_table(folder) in (ROOT / "README.md").read_text(), (
        f"README.md: the claims table of {folder.relative_to(ROOT)} differs from its claims.md; paste the "
        "table `apdt report --publish` printed")
