"""Every figure and table a page quotes is its results file's (evaluate/pages.py)."""

import pytest

from evaluate import pages


def test_every_quoted_figure_and_table_matches_its_results_file():
    assert pages.differences() == []


def test_a_figure_that_disagrees_with_its_file_is_found_and_rewritten():
    page = "took <!-- fig benchmark_paper/summary_ais_timed_run.json seconds min_s -->99 min 0 s<!-- /fig --> here"
    fixed = pages.rendered(page)
    expected = pages.figure("benchmark_paper/summary_ais_timed_run.json", "seconds", "min_s")
    assert expected != "99 min 0 s" and fixed == page.replace("99 min 0 s", expected)
    assert pages.rendered(fixed) == fixed


def test_a_table_that_disagrees_with_its_files_is_rewritten():
    page = "<!-- table table-i -->\n| a stale table |\n<!-- /table -->\n"
    fixed = pages.rendered(page)
    assert "| `impc-ais-safe-shielded` | 5000 (100 %) | 5000 (100 %) | 5000 (100 %) |" in fixed
    assert "| paper, exploratory-data model | 4578 (91.6 %) | 4793 (95.9 %) | 4971 (99.4 %) | | |" in fixed


@pytest.mark.parametrize(
    ("key", "expected"),
    [("rows.agent=mpc-oracle.safe", 4982), ("rows.0.rho", 0.6), ("ipopt_check.same_outcomes", None)],
)
def test_figure_keys(key, expected):
    import json

    data = json.loads((pages.RESULTS / "benchmark_paper/summary.json").read_text())
    if expected is None:
        with pytest.raises(KeyError):
            pages.lookup(data, key)
    else:
        assert pages.lookup(data, key) == expected


def test_a_figure_key_can_match_several_names():
    data = {"rows": [{"agent": "a", "driver": "irl", "v": 1}, {"agent": "a", "driver": "sumo", "v": 2}]}
    assert pages.lookup(data, "rows.agent=a.v") == 1
    assert pages.lookup(data, "rows.agent=a&driver=sumo.v") == 2
