"""``kestrel-lab srm``: bad input is one line and exit 2; a tiny run end to end."""

from __future__ import annotations

import json

import pytest

from ground.batch.srm import SearchConfig
from harness.cli import main
from harness.experiments.ch6_domains import Scale, get_domain
from harness.experiments.ch6_srm import Learners, run_experiment, summarise


@pytest.mark.parametrize(("argv", "needle"), [
    (["--sizes", "5", "50"], "0.1·N < 1"),
    (["--delta", "1.5"], "delta must lie in (0, 1)"),
    (["--delta", "0"], "delta must lie in (0, 1)"),
    (["--trials", "1"], "--trials must be ≥ 2"),
])
def test_bad_input_is_one_line_and_exit_2(argv, needle, tmp_path, capsys):
    out = tmp_path / "r.json"
    rc = main(["srm", "toy1d", "--quick", "--json", str(out), *argv])
    err = capsys.readouterr().err
    assert rc == 2
    assert needle in err and err.count("\n") == 1 and "Traceback" not in err
    assert not out.exists()


def test_unknown_domain_is_a_usage_error(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["srm", "mars", "--json", str(tmp_path / "r.json")])
    assert exc.value.code == 2


def test_tiny_run_end_to_end(tmp_path):
    domain = get_domain("toy1d")
    scale = Scale((10, 20), 2, 2, SearchConfig(n_restarts=3, n_local=1, local_rounds=1,
                                                local_moves=2, sup_rounds=1, sup_moves=2))
    result = run_experiment(domain, scale, Learners(), seed=3)
    cells = result["cells"]
    assert len(cells) == 4 and {c["n_tilde"] for c in cells} == {1, 2}
    for c in cells:
        assert c["srm_true"] == c["classes"][c["k_hat"]]["true_return"]
        assert -50 <= c["srm_true"] <= 0 and -50 <= c["mr_true"] <= 0
    s = result["summary"]
    assert s["bound_coverage"] == pytest.approx(
        sum(c["srm_true"] >= c["srm_bound"] for c in cells) / 4)
    assert result["settings"]["delta"] == 0.05 and result["settings"]["stitch_ratio"] == 0.1
    json.dumps(result)  # serialisable as is
    # the summary flags an increasing k̂ correctly
    fake = [{"n_data": n, "srm_true": -1.0, "mr_true": -2.0, "k_hat": k, "srm_bound": -9.0}
            for n, k in ((10, 0), (10, 0), (20, 1), (20, 0), (50, 0), (50, 0))]
    assert not summarise(fake, (10, 20, 50), 0.05)["k_hat_non_decreasing"]
    assert summarise(fake[:4], (10, 20), 0.05)["k_hat_non_decreasing"]
