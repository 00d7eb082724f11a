"""The README's paper-scale claims tables are the published ones: for each docs/results/*/claims.md, its
id, claim, claimed, value, CI and verdict as `reports.publish.readme_table` writes them."""

from __future__ import annotations

from pathlib import Path

import pytest

from reports.publish import claims_overview, readme_table

ROOT = Path(__file__).resolve().parents[1]
PUBLISHED = sorted(path.parent for path in (ROOT / "docs" / "results").glob("*/claims.md"))


@pytest.mark.parametrize("folder", PUBLISHED, ids=[p.name for p in PUBLISHED])
def test_the_readme_shows_each_published_claims_table_as_published(folder):
    assert readme_table(folder) in (ROOT / "README.md").read_text(), (
        f"README.md: the claims table of {folder.relative_to(ROOT)} differs from its claims.md; paste the "
        "table `apdt report --publish` printed")


def test_the_readme_has_every_claim_from_the_experiment_that_reads_it():
    """One table of C0-C9 at paper scale, each row from the published experiment that reads it
    (`reports.publish.CLAIM_SOURCES`), as `python -m reports.publish` prints it."""
    assert claims_overview(ROOT / "docs" / "results") in (ROOT / "README.md").read_text(), (
        "README.md: the table of every claim differs from the published claims.md files; paste what "
        "`python -m reports.publish` prints")
