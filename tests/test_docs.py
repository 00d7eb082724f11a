"""The README and docs/results/README.md show what is published: the README's verdict table, sweep list and
figure data are what `python -m reports.publish` makes from docs/results, and each published claims.md
appears in docs/results/README.md as `reports.publish.readme_table` writes it."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from reports import readme
from reports.publish import readme_table

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results"
PUBLISHED = sorted(path.parent for path in RESULTS.glob("*/claims.md"))
README = (ROOT / "README.md").read_text()
REGENERATE = "run `python -m reports.publish` and commit what it wrote"


@pytest.mark.parametrize("folder", PUBLISHED, ids=[p.name for p in PUBLISHED])
def test_the_results_readme_shows_each_published_claims_table_as_published(folder):
    assert readme_table(folder) in (RESULTS / "README.md").read_text(), (
        f"docs/results/README.md: the claims table of {folder.relative_to(ROOT)} differs from its claims.md; "
        "paste the table `apdt report --publish` printed")


def test_the_readme_verdict_table_is_the_generated_one():
    assert readme.block(README, "verdicts") == readme.verdict_table(RESULTS), f"README.md: {REGENERATE}"


def test_the_readme_sweep_list_is_the_generated_one():
    assert readme.block(README, "sweeps") == readme.sweep_lines(RESULTS), f"README.md: {REGENERATE}"


def test_the_figure_data_is_what_docs_results_holds():
    points = readme.summary_points(RESULTS)
    assert (RESULTS / readme.SUMMARY_FILE).read_text() == readme.summary_csv(points), (
        f"docs/results/summary.csv: {REGENERATE}")
    assert (RESULTS / readme.FIGURE_FILE).is_file()
    presets = {p["preset"] for p in points}
    assert presets == {"binding", "contested"}


def test_every_claim_has_a_row_and_every_row_a_linked_experiment():
    table = readme.verdict_table(RESULTS)
    for cid in readme.CLAIM_SOURCES:
        assert re.search(rf"^\| {cid}[-:]", table, re.M), f"no row for {cid}"
    for experiment in re.findall(r"\]\(docs/results/([\w-]+)/claims\.md\)", table):
        assert (RESULTS / experiment / "claims.md").is_file()


def test_a_block_is_replaced_whole_and_only_it():
    text = f"a\n{readme.BEGIN.format(name='x')}\nold\n{readme.END.format(name='x')}\nb\n"
    new = readme.replace_block(text, "x", "new\n")
    assert new == f"a\n{readme.BEGIN.format(name='x')}\nnew\n{readme.END.format(name='x')}\nb\n"
    assert readme.block(new, "x") == "new\n"
    with pytest.raises(ValueError, match="no block 'y'"):
        readme.replace_block(text, "y", "")


def test_the_readme_is_short_and_keeps_the_two_commands():
    words = len(README.split())
    assert words <= 2500, f"README.md has {words} words; the history belongs in docs/results/README.md"
    assert "```bash\napdt reproduce\n```" in README and "```bash\npytest\n```" in README


def test_every_link_in_the_readme_and_docs_resolves():
    """Relative links (files, and the anchors of docs/results/README.md's sections) point at something."""
    pages = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), RESULTS / "README.md"]
    for page in pages:
        for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", page.read_text()):
            if "://" in target:
                continue
            assert (page.parent / target).exists(), f"{page.relative_to(ROOT)}: link to {target} is broken"
    anchors = {line[3:].strip() for line in (RESULTS / "README.md").read_text().splitlines()
               if line.startswith("## ")}
    for anchor in re.findall(r"docs/results/README\.md#([\w-]+)", README):
        assert anchor in anchors, f"README.md: no section '## {anchor}' in docs/results/README.md"


def test_every_test_a_doc_names_exists():
    """`test_file.py::test_name` in the docs (the fault table's evidence) names a test that is there."""
    pages = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), RESULTS / "README.md",
             ROOT / "benchmarks" / "README.md"]
    named = 0
    for page in pages:
        for file, name in re.findall(r"(test_\w+\.py)::(test_\w+)", page.read_text()):
            source = ROOT / "tests" / file
            assert source.exists() and f"def {name}(" in source.read_text(), (
                f"{page.relative_to(ROOT)}: names {file}::{name}, which tests/ does not hold")
            named += 1
    assert named >= 20  # the fault table alone names more


def test_each_doc_says_what_it_is_for_and_who_reads_it():
    pages = [*sorted((ROOT / "docs").glob("*.md")), RESULTS / "README.md", ROOT / "benchmarks" / "README.md"]
    for page in pages:
        opening = page.read_text().split("\n\n")[1]
        assert "For " in opening or "for " in opening, f"{page.relative_to(ROOT)}: no opening on its reader"


def test_every_claim_that_reads_a_sequence_model_names_the_rows_its_verdict_reads():
    from reports.controls import READS_SEQUENCE_MODELS

    assert set(readme.CLAIM_MODELS) == set(READS_SEQUENCE_MODELS)
    assert readme.claim_models("C0-apdt-pointer") == ("apdt-pointer",)
    assert readme.claim_models("C5b") == ("dt",) and readme.claim_models("C8") == ("apdt", "apdt-no-prompt")


def test_a_verdict_reads_as_checked_only_when_its_controls_pass_and_its_models_reached_their_plateau(
        tmp_path):
    assert readme.models_checked(tmp_path, "C0-td3-lag") == "reads no DT or APDT"
    assert readme.models_checked(tmp_path, "C3") == ("**no**: no positive control ran, held-out loss not "
                                                     "measured")
    (tmp_path / "controls.md").write_text("| control | passes |\n|---|---|\n| bc-a | yes |\n| bc-b | no |\n")
    (tmp_path / "pretraining.md").write_text("| row | plateau reached |\n|---|---|\n| dt | yes |\n")
    assert readme.models_checked(tmp_path, "C0-apdt").startswith("**no**: controls 1 of 2 pass")
    (tmp_path / "controls.md").write_text("| control | passes |\n|---|---|\n| bc-a | yes |\n")
    # the curves counted are those of the rows the claim reads: DT's say nothing of C9's APDT
    assert readme.models_checked(tmp_path, "C9") == ("**no**: controls 1 of 1 pass, held-out loss not "
                                                     "measured")
    assert readme.models_checked(tmp_path, "C0-dt") == (
        "yes: controls 1 of 1 pass, plateau reached by 1 of 1 models (dt)")
    # a cloner's curves are not the sequence models'; C9 names its steering control's reading
    (tmp_path / "pretraining.md").write_text("| row | plateau reached |\n|---|---|\n| bc-cost | yes |\n")
    (tmp_path / "claims.md").write_text(
        "| id | note |\n|---|---|\n| C9 | rule: threshold; bc-cost (positive control: a cloner): 1.000 "
        "[1.000, 1.000], 5 seeds |\n")
    assert readme.models_checked(tmp_path, "C9") == ("**no**: controls 1 of 1 pass, held-out loss not "
                                                     "measured, steering control `bc-cost` reads 1.000")
    # a steering control that does not steer fails C9's check, whatever else passes; one that does, passes
    (tmp_path / "pretraining.md").write_text("| row | plateau reached |\n|---|---|\n| apdt | yes |\n")
    (tmp_path / "claims.md").write_text(
        "| id | note |\n|---|---|\n| C9 | bc-cost (positive control: a cloner): 0.000 [0.000, 0.000] |\n")
    assert readme.models_checked(tmp_path, "C9") == (
        "**no**: controls 1 of 1 pass, plateau reached by 1 of 1 models (apdt), steering control `bc-cost` "
        "reads 0.000 (does not steer)")
    (tmp_path / "claims.md").write_text(
        "| id | note |\n|---|---|\n| C9 | bc-cost (positive control: a cloner): 0.950 [0.900, 1.000] |\n")
    assert readme.models_checked(tmp_path, "C9").startswith("yes: ")
    # APDT at its plateau and DT not (as in `paper` at protocol 7): the claims on APDT alone read yes, those
    # that compare it with DT read no, and an ablation row that logged no curve counts as unmeasured
    (tmp_path / "controls.md").write_text("| control | passes |\n|---|---|\n| bc-a | yes |\n")
    (tmp_path / "pretraining.md").write_text(
        "| row | plateau reached |\n|---|---|\n| apdt | yes |\n| apdt | yes |\n| dt | yes |\n| dt | no |\n")
    for cid in ("C0-apdt", "C1", "C2", "C5a"):
        assert readme.models_checked(tmp_path, cid) == (
            "yes: controls 1 of 1 pass, plateau reached by 2 of 2 models (apdt)"), cid
    for cid in ("C3", "C4", "C6"):
        assert readme.models_checked(tmp_path, cid) == (
            "**no**: controls 1 of 1 pass, plateau reached by 3 of 4 models (apdt, dt)"), cid
    assert readme.models_checked(tmp_path, "C0-dt").startswith(
        "**no**: controls 1 of 1 pass, plateau reached by 1 of 2")
    assert readme.models_checked(tmp_path, "C7") == (
        "**no**: controls 1 of 1 pass, plateau reached by 2 of 2 models (apdt), held-out loss not measured "
        "for apdt-flat")
    # a control of a stack no DT or APDT row of the folder uses (its last column) is named, not counted
    (tmp_path / "controls.md").write_text(
        "| control | stack | passes | DT/APDT stack here |\n|---|---|---|---|\n"
        "| bc-expert-paper | paper | yes | yes |\n| bc-expert | extension | no | no |\n")
    (tmp_path / "pretraining.md").write_text("| row | plateau reached |\n|---|---|\n| apdt | yes |\n"
                                             "| dt | yes |\n")
    assert readme.models_checked(tmp_path, "C3") == (
        "yes: controls 1 of 1 pass (bc-expert fails, in a stack unused here), plateau "
        "reached by 2 of 2 models (apdt, dt)")
    (tmp_path / "controls.md").write_text(
        "| control | stack | passes | DT/APDT stack here |\n|---|---|---|---|\n"
        "| bc-expert | extension | yes | no |\n")
    assert readme.models_checked(tmp_path, "C3").startswith("**no**: no positive control ran, plateau")
    # a published verdict that reads DT or APDT from a folder that ran no control says it was not checked
    for line in readme.block(README, "verdicts").splitlines()[2:]:
        cid = line.split(":", 1)[0].removeprefix("| ")
        (source,) = re.findall(r"\| \[([\w-]+)\]\(docs/results/", line)[:1] or [""]
        if not readme.reads_sequence_models(cid):
            assert "reads no DT or APDT" in line, line
        elif not (RESULTS / source / "controls.md").is_file():
            assert "**no**: no positive control ran" in line, line


def test_the_readmes_findings_are_what_docs_results_holds():
    """The numbers the README's "What it found" paragraph gives in words, read again from the published
    folders: a re-publication that moves one out of what the words say fails here, so the prose is
    rewritten with it."""
    import csv

    prose = " ".join(README.split())  # as it reads, whatever the line breaks

    with open(RESULTS / readme.SUMMARY_FILE) as handle:
        aoi = {(r["experiment"], r["algorithm"]): float(r["final_aoi_iqm"]) for r in csv.DictReader(handle)}
    paper = {a: v for (e, a), v in aoi.items() if e == "paper"}
    drl = [paper[m] for m in ("td3-lag", "sac-lag", "ipo")]
    assert "about 20 % above DT's" in prose and 1.15 <= paper["apdt"] / paper["dt"] <= 1.25
    assert "about 35 % above the deep-RL" in prose and all(1.30 <= paper["apdt"] / v <= 1.40 for v in drl)
    assert "more than twice that of the simplest rule" in prose and paper["apdt"] > 2 * paper["hover-oldest"]
    contested = {a: v for (e, a), v in aoi.items() if e == "paper-contested"}
    learned = [contested[m] for m in ("apdt", "dt", "td3-lag", "sac-lag", "ipo")]
    assert "every learned method stays near hovering" in prose
    assert all(v >= 0.9 * contested["hover-oldest"] for v in learned)  # within 10 % of hovering's AoI
    assert all(v > 1.2 * contested["paced-oldest"] for v in learned)  # far from the rule that flies
    claims = {r["id"]: r for r in readme.claim_rows(RESULTS / "ablation-apdt")}
    assert "only one holds: APDT's prompt lowers its AoI (C8, by about 11 % at rho = 20)" in prose
    assert claims["C8"]["verdict"] == "holds" and 0.09 <= float(claims["C8"]["value"]) <= 0.13
    paper_claims = {r["id"]: r["verdict"] for r in readme.claim_rows(RESULTS / "paper")}
    assert all(paper_claims[c] != "holds" for c in ("C2", "C3", "C6"))  # so C8 is the one that holds
    assert claims["C7"]["verdict"] == "does not hold" and float(claims["C7"]["value"]) < 0
    models = readme._table_rows(RESULTS / "paper" / "model_controls.md")
    apdt = [float(r["AoI ratio"]) for r in models if r["model"] == "apdt-frozen"]
    dt = [float(r["AoI ratio"]) for r in models if r["model"] == "dt-frozen"]
    assert f"ends {round(100 * (min(apdt) - 1))}-{round(100 * (max(apdt) - 1))} % above that expert" in prose
    assert "and DT itself, deployed frozen, within 10 % at every density" in prose
    assert dt and all(abs(r - 1) <= 0.10 for r in dt)
    cloner = next(r for r in readme._table_rows(RESULTS / "paper" / "controls.md")
                  if r["control"] == "bc-expert-paper")
    assert "a cloner in DT's own state comes within 2 % of the expert" in prose
    assert abs(float(cloner["AoI ratio"]) - 1) <= 0.02
