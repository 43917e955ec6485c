"""``ground mission-compare``: paired differences, episodes to plateau, bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ground.cli import main as ground_main
from ground.missions.compare import compare, episodes_to_plateau, load_summary
from ground.missions.results import ci95_halfwidth
from harness.cli import main as lab_main
from kestrel.cli import InputError


def _doc(planner: str, runs, scenario: str = "corridor") -> dict:
    return {"planner": planner, "scenario": scenario, "runs": runs}


def test_episodes_to_plateau_counts_the_learning_phase() -> None:
    # two runs that learn after 7 episodes, then sit at 70
    runs = [[0.0] * 7 + [70.0] * 33, [10.0] * 7 + [70.0] * 33]
    plateau, reach = episodes_to_plateau(runs, window=5)
    assert plateau == pytest.approx(70.0)
    assert reach == 8
    flat = [[70.0] * 40, [70.0] * 40]
    assert episodes_to_plateau(flat, window=5) == (pytest.approx(70.0), 1)
    # a single good episode inside the learning phase does not count: the window averages it
    spike = [[0.0] * 3 + [70.0] + [0.0] * 6 + [70.0] * 30]
    assert episodes_to_plateau(spike, window=5)[1] == 11


def test_paired_difference_against_the_reference() -> None:
    a = _doc("markov", [[1.0, 2.0, 3.0], [2.0, 2.0, 2.0], [0.0, 1.0, 5.0]])
    b = _doc("dpgp", [[3.0, 3.0, 3.0], [4.0, 2.0, 3.0], [5.0, 5.0, 5.0, 9.0]])
    doc = compare([a, b], window=2, first=2)
    ref, other = doc["planners"]
    assert "minus_reference" not in ref
    # paired over the episodes both flew (the last run of b has one extra episode)
    want = [3.0 - 2.0, 3.0 - 2.0, 5.0 - 2.0]
    assert other["minus_reference"]["per_run"] == pytest.approx(want)
    assert other["minus_reference"]["ci95"] == pytest.approx(ci95_halfwidth(want))
    assert ref["first_episodes_mean"] == pytest.approx(np.mean([1.5, 2.0, 0.5]))
    with pytest.raises(InputError, match="different scenarios"):
        compare([a, _doc("x", [[1.0]], scenario="blocks")])


def test_cli_table_plot_and_json(tmp_path, capsys) -> None:
    files = []
    for planner in ("pursuit", "naive"):
        out = tmp_path / f"{planner}.json"
        assert lab_main(["mission", "--scenario", "corridor", "--planner", planner,
                            "--episodes", "4", "--runs", "2", "--seed", "1", "--json",
                            str(out), "--quiet"]) == 0
        files.append(str(out))
    capsys.readouterr()
    rc = ground_main(["mission-compare", "--json", *files, "--plot",
                      str(tmp_path / "cmp.png"), "--out", str(tmp_path / "cmp.json"),
                      "--window", "2", "--plateau-window", "2"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "pursuit" in text and "naive" in text and "vs pursuit" in text
    assert (tmp_path / "cmp.png").stat().st_size > 1000
    doc = json.loads((tmp_path / "cmp.json").read_text())
    runs = [json.loads(open(f).read())["runs"] for f in files]
    want = [np.mean(b) - np.mean(a) for a, b in zip(runs[0], runs[1], strict=True)]
    assert doc["planners"][1]["minus_reference"]["per_run"] == pytest.approx(want)


@pytest.mark.parametrize("content, msg", [
    ("not json", "not a mission results JSON"),
    ('{"planner": "a", "scenario": "b"}', "no 'runs'"),
    ('{"planner": "a", "scenario": "b", "runs": [[1, "x"]]}', "non-numeric"),
    ('{"planner": "a", "scenario": "b", "runs": []}', "non-empty"),
])
def test_bad_files_give_one_line_errors(tmp_path, capsys, content, msg) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text(content)
    with pytest.raises(InputError, match=msg):
        load_summary(bad)
    rc = ground_main(["mission-compare", "--json", str(bad)])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "bad.json" in err and "\n" not in err and "Traceback" not in err
    rc = ground_main(["mission-compare", "--json", str(tmp_path / "missing.json")])
    assert rc == 2 and "no such file" in capsys.readouterr().err


def test_episodes_to_the_best_plateau() -> None:
    fast = _doc("dpgp", [[70.0] * 20, [70.0] * 20])
    slow = _doc("markov", [[0.0] * 6 + [70.0] * 14, [0.0] * 6 + [70.0] * 14])
    low = _doc("coarse", [[40.0] * 20, [40.0] * 20])
    doc = compare([fast, slow, low], window=3)
    assert doc["best_plateau"] == pytest.approx(70.0)
    rows = {r["planner"]: r for r in doc["planners"]}
    assert rows["dpgp"]["episodes_to_best_plateau"] == 1
    assert rows["markov"]["episodes_to_best_plateau"] == 7
    assert rows["coarse"]["episodes_to_plateau"] == 1
    assert rows["coarse"]["episodes_to_best_plateau"] is None


def test_results_of_one_planner_are_pooled_as_runs() -> None:
    a0 = _doc("dpgp", [[1.0, 2.0]])
    a1 = _doc("dpgp", [[3.0, 4.0]])
    m = _doc("markov", [[0.0, 0.0], [1.0, 1.0]])
    doc = compare([m, a0, a1], window=1)
    rows = {r["planner"]: r for r in doc["planners"]}
    assert len(doc["planners"]) == 2 and rows["dpgp"]["runs"] == 2
    assert rows["dpgp"]["run_means"] == pytest.approx([1.5, 3.5])
    assert rows["dpgp"]["minus_reference"]["per_run"] == pytest.approx([1.5, 2.5])
