"""How the report reads: columns as wide as their longest word, no table leaving one row alone on a
page, variants on panels of their own, coinciding curves drawn once, density axes at the densities that
ran, and the smoke profile marked."""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from reports.build import figure_density, figure_fig3  # noqa: E402
from reports.data import Results, Run  # noqa: E402
from reports.style import SMOKE_NOTE, coinciding, split_rows  # noqa: E402
from reports.tables import KEEP, PAGE_CHARS, _paginate, fit_widths, keep_together, table_pages  # noqa: E402


def test_a_column_is_as_wide_as_its_longest_word_and_the_table_still_fits():
    assert fit_widths(["final_violation_rate [CI]", "row"], [["0.1", "apdt-no-prompt"]], [8, 4]) == [20, 14]
    # 80 + 80 + a gap of 2 is more than a page of 153 characters: the column with room to spare gives
    # up what does not fit (153 - 2 - 80 = 71)
    assert PAGE_CHARS == 153
    assert fit_widths(["a", "b"], [["x" * 80, "y"]], [80, 80]) == [80, 71]


def test_a_continued_table_leaves_no_row_alone_on_its_last_page():
    # room for 4 rows of height 1: 4 + 1 would leave one alone, so the first page gives one up
    assert _paginate([1.0] * 5, room=4.0) == [[0, 1, 2], [3, 4]]
    assert _paginate([1.0] * 4, room=4.0) == [[0, 1, 2, 3]]


def test_a_ci_wraps_whole_after_its_value():
    cell = keep_together("19.049 [18.224, 20.428]")
    assert cell == f"19.049 [18.224,{KEEP}20.428]"
    figures = table_pages("t", ["final AoI [CI]"], [[cell]], [17])
    texts = [t.get_text() for t in figures[0].texts]
    assert f"19.049\n[18.224,{KEEP}20.428]" in texts
    plt.close("all")


def _run(algorithm: str, base: str, aoi: np.ndarray, density: float = 20.0, profile: str = "quick") -> Run:
    curves = {"aoi": aoi, "oldest_first_aoi": np.full(len(aoi), 10.0),
              "lower_bound_aoi": np.full(len(aoi), 8.0), "energy_kj": np.full(len(aoi), 40.0)}
    return Run(f"{algorithm}-{density}", algorithm, density, 0, "h", "sha",
               {"final_aoi": float(aoi[-1]), "eval_aoi": float(aoi[-1])}, curves, {"fig3_density": 20.0},
               {"base_algorithm": base, "profile": profile})


def _results(profile: str = "quick", densities=(20.0,)) -> Results:
    ramp = np.linspace(20.0, 12.0, 6)
    runs = []
    for d in densities:
        runs += [_run("apdt", "apdt", ramp, d, profile), _run("dt", "dt", ramp + 1, d, profile),
                 _run("hover-oldest", "hover-oldest", np.full(6, 10.0), d, profile),
                 _run("fly-oldest", "fly-oldest", np.full(6, 10.0), d, profile),
                 _run("apdt-pointer", "apdt", ramp - 1, d, profile),
                 _run("apdt-frozen", "apdt", ramp + 2, d, profile)]
    return Results("x", runs)


def test_variants_are_the_rows_whose_base_algorithm_is_another():
    assert split_rows(_results()) == (["apdt", "dt", "hover-oldest", "fly-oldest"],
                                      ["apdt-pointer", "apdt-frozen"])
    assert coinciding({"a": np.ones(3), "b": np.ones(3), "c": np.zeros(3)}) == [["a", "b"], ["c"]]


def test_fig3_draws_coinciding_curves_once_and_the_variants_apart():
    fig = figure_fig3(_results(), 20.0)
    (left, _), (variants, _) = fig.axes[0:2], fig.axes[2:4]
    labels = [line.get_label() for line in left.get_lines()]
    # the two oldest-first heuristics and the reference are one curve, the lower bound another
    assert labels == ["apdt", "dt", "hover-oldest = fly-oldest =\noldest-first reference",
                      "lower bound (provable)"]
    assert [line.get_label() for line in variants.get_lines()][:2] == ["apdt-pointer", "apdt-frozen"]
    assert not any(SMOKE_NOTE in t.get_text() for t in fig.texts)
    plt.close(fig)


def test_fig4_ticks_at_the_densities_and_the_smoke_profile_says_its_numbers_mean_nothing():
    fig = figure_density(_results("smoke"))
    assert [t.get_text() for t in fig.axes[0].get_xticklabels()] == ["20"]
    assert fig.axes[0].get_xlim() == (19.0, 21.0)
    assert any(SMOKE_NOTE[:40] in t.get_text() for t in fig.texts)
    plt.close(fig)
    fig = figure_density(_results(densities=(15.0, 20.0, 25.0)))
    assert [t.get_text() for t in fig.axes[0].get_xticklabels()] == ["15", "20", "25"]
    plt.close(fig)


def test_the_legend_under_a_table_goes_on_with_rows_never_alone():
    # 4 rows fill the page; a tail of 1.5 rows' height does not fit after them: 2 rows go on with it
    assert _paginate([1.0] * 4, room=4.0, tail=1.5) == [[0, 1], [2, 3]]
    assert _paginate([1.0] * 2, room=4.0, tail=1.5) == [[0, 1]]


def test_the_first_page_says_in_ten_lines_what_holds_what_does_not_and_why_not_testable():
    from reports.claims import Claim
    from reports.data import Results, Run
    from reports.summary import MAX_LINES, verdict_summary

    def claim(cid, verdict, rule, would="", seeds=5):
        return Claim(cid, "c", "m", "x", 0.0, 0.0, 0.0, "n/a", verdict, seeds, rule, f"rule: {rule}", would)

    table = [claim("C0-apdt", "does not hold", "threshold"),
             claim("C1", "not testable", "not learning"),
             claim("C2", "preliminary", "threshold, then preliminary", "holds", 2),
             claim("C4", "preliminary", "not learning, then preliminary", "not testable", 3),
             claim("C5a", "not testable", "met by hovering"),
             claim("C7", "inconclusive", "threshold")]
    runs = [Run(f"r{s}", "apdt", 20.0, s, "k", "sha", {}, {}, {}, {"preset": "contested", "profile": "quick"})
            for s in range(2)]
    lines = verdict_summary(Results("e", runs), table)
    assert len(lines) <= MAX_LINES
    assert lines[0] == "What ran: 2 runs of 1 row under `contested` (profile quick), rho 20, 2 seeds."
    smoke = [Run(f"r{s}", "apdt", 20.0, s, "k", "sha", {}, {}, {"online_episodes": 4},
                 {"preset": "binding", "profile": "smoke"}) for s in range(2)]
    assert verdict_summary(Results("e", smoke), table)[0] == (
        "What ran: 2 runs of 1 row under `binding` (profile smoke), rho 20, 2 seeds, "
        "4 online episodes per run.")
    assert "Does not hold: C0-apdt." in lines and not any(line.startswith("Holds") for line in lines)
    assert any(line.startswith("Not testable: C1 (a compared method does not learn online")
               and "C5a (the budget is met by hovering" in line for line in lines)
    assert "Inconclusive: C7 (the CI straddles the bar)." in lines
    # a preliminary claim is never listed as holding: it has a line of its own, with what it would read
    early = ("Preliminary (2 claims on fewer than 5 seeds, down to 2), what the rules would read: holds: C2; "
             "not testable: C4 (a compared method")
    assert any(line.startswith(early) for line in lines)
