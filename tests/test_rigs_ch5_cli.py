"""``kestrel-lab rbms``: bad input is one line on stderr and exit 2."""

from __future__ import annotations

import pytest

from harness.cli import main


def _run(capsys, *args: str) -> tuple[int, str, str]:
    try:
        rc = main(["rbms", *args])
    except SystemExit as exc:
        rc = int(exc.code)
    out = capsys.readouterr()
    return rc, out.out, out.err


@pytest.mark.parametrize("args", [
    ("mountain-car", "--quick", "--n-seeds", "0"),
    ("cartpole", "--quick", "--methods", "ml,nope"),
    ("no-such-rig",),
])
def test_bad_input_is_one_line_and_exit_2(capsys, args):
    rc, _, err = _run(capsys, *args)
    assert rc == 2
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_help_lists_the_experiments(capsys):
    rc, out, _ = _run(capsys, "--help")
    assert rc == 0 and "mountain-car" in out and "--quick" in out


def test_rbms_data_writes_a_minari_dataset_the_learner_reads(capsys, tmp_path):
    from ground.batch.transitions import load_minari

    rc, out, err = _run_data(capsys, "mountain-car", "--episodes", "3", "--seed", "2",
                             "--root", str(tmp_path))
    assert rc == 0, err
    data = load_minari("kestrel/mountain-car-seed2-v0", root=tmp_path)
    assert data.n_episodes == 3 and data.state_dim == 2 and data.discrete
    rc, _, err = _run_data(capsys, "mountain-car", "--episodes", "3", "--seed", "2",
                           "--root", str(tmp_path))
    assert rc == 2 and "already exists" in err and len(err.strip().splitlines()) == 1


def _run_data(capsys, *args: str) -> tuple[int, str, str]:
    try:
        rc = main(["rbms-data", *args])
    except SystemExit as exc:
        rc = int(exc.code)
    out = capsys.readouterr()
    return rc, out.out, out.err


def _run_scan(capsys, *args: str) -> tuple[int, str, str]:
    try:
        rc = main(["rbms-scan", *args])
    except SystemExit as exc:
        rc = int(exc.code)
    out = capsys.readouterr()
    return rc, out.out, out.err


@pytest.mark.parametrize("args", [("cartpole", "--values", "1"),
                                  ("cartpole", "--values", "0", "1"),
                                  ("cartpole", "--episodes", "0")])
def test_rbms_scan_bad_input_is_one_line_and_exit_2(capsys, args):
    rc, _, err = _run_scan(capsys, *args)
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_rbms_scan_shows_most_cartpole_models_balance_in_a_light_wind(capsys, tmp_path):
    import json

    out_json = tmp_path / "scan.json"
    rc, out, err = _run_scan(capsys, "cartpole", "--knob", "0.3", "--episodes", "400",
                             "--values", "0.3", "3", "--rollouts", "10", "--history", "0",
                             "--json", str(out_json))
    assert rc == 0, err
    res = json.loads(out_json.read_text())
    rows = {r["model"]: r for r in res["rows"] if r["model"] != "grid"}
    assert rows["true"]["agreement"] == 1.0 and len(rows["ml"]["theta"]) == 3
    assert res["summary"]["n_grid"] == 8 and res["summary"]["n_within_90pct"] >= 6
    assert "Spearman" in out
