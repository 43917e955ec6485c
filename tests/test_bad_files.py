"""Every bad state or model file is refused in one line (InputError, exit 2), naming the file,
and nothing already stored is changed; file names inside state files are bare names; a run
name cannot leave ``logs/``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from test_monitor_core import frames, make_monitor

from ground.link.progress import FILENAME, MissionProgress
from ground.missions.model_state import load_planner_model
from kestrel.atomic import write_json_atomic
from kestrel.cli import InputError
from kestrel.recording import rrd_path, run_directory
from onboard.cli import main as onboard_main
from onboard.monitor.journal import Journal
from onboard.monitor.state import read_state


def _good_state(tmp_path: Path) -> dict[str, Any]:
    d = tmp_path / "good"
    make_monitor(state_dir=d).run(frames(cycles=7))
    return read_state(d)[1]


def _legacy_dir(tmp_path: Path, name: str, state: Any) -> Path:
    d = tmp_path / name
    d.mkdir()
    write_json_atomic(d / "pack_1.json", state)
    return d


BAD_MONITOR_STATES = {
    "last_health_keys": lambda s: {**s, "last_health": {"cycle": 3, "wrong": 1}},
    "last_cycle_text": lambda s: {**s, "last_cycle": "x"},
    "array": lambda s: [s],
    "tracker_list": lambda s: {**s, "tracker": [1, 2]},
    "alert_status": lambda s: {**s, "alert": {"status": "maybe", "cycle": 1, "prob": 0.5}},
    "dead_text": lambda s: {**s, "dead": "no"},
    "pack_id_big": lambda s: {**s, "pack_id": 999},
    "health_value": lambda s: {**s, "last_health": {**s["last_health"], "median": "41"}},
}


@pytest.mark.parametrize("case", sorted(BAD_MONITOR_STATES))
def test_bad_monitor_state_file_is_one_input_error_naming_it(tmp_path, case) -> None:
    d = _legacy_dir(tmp_path, case, BAD_MONITOR_STATES[case](_good_state(tmp_path)))
    before = (d / "pack_1.json").read_bytes()
    with pytest.raises(InputError, match="pack_1.json"):
        make_monitor(state_dir=d)
    assert (d / "pack_1.json").read_bytes() == before


@pytest.mark.parametrize("case", sorted(BAD_MONITOR_STATES))
def test_bad_journal_record_is_one_input_error_naming_the_directory(tmp_path, case) -> None:
    good = _good_state(tmp_path)
    d = tmp_path / case
    j = Journal(d)
    j.open()
    j.stage(1, BAD_MONITOR_STATES[case](good))
    j.close()
    before = (d / "journal-0.log").read_bytes()
    with pytest.raises(InputError, match=f"{d}: pack 1"):
        make_monitor(state_dir=d)
    assert (d / "journal-0.log").read_bytes() == before


def test_bad_snapshot_is_one_input_error(tmp_path) -> None:
    for doc in ([1], {"format": "kestrel.monitor.snapshot", "version": 1, "generation": "0",
                      "packs": {}}, "{torn"):
        (tmp_path / "snapshot.json").write_text(doc if isinstance(doc, str) else json.dumps(doc))
        with pytest.raises(InputError, match="snapshot.json"):
            make_monitor(state_dir=tmp_path)


def test_monitor_cli_exits_2_with_one_line(tmp_path, capsys) -> None:
    d = _legacy_dir(tmp_path, "cli", {**_good_state(tmp_path), "last_cycle": "x"})
    model = tmp_path / "model.json"
    model.write_text("{}")
    log = tmp_path / "x.log"
    log.write_text("")
    rc = onboard_main(["monitor", "--model", str(model), "--replay", str(log), "--state",
                       str(d)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "Traceback" not in err[0]


def test_fuzzed_monitor_state_fields_give_input_errors_only(tmp_path) -> None:
    good = _good_state(tmp_path)
    rng = np.random.default_rng(0)
    junk = [None, "x", -1, 2**40, 1.5, [], {}, [1], {"a": 1}, True, float("nan")]
    keys = sorted(good)
    refused = 0
    for k in range(60):
        st = json.loads(json.dumps(good))
        key = keys[int(rng.integers(len(keys)))]
        target = st
        if isinstance(st[key], dict) and st[key] and rng.random() < 0.5:
            target, key = st[key], sorted(st[key])[int(rng.integers(len(st[key])))]
        target[key] = junk[int(rng.integers(len(junk)))]
        d = tmp_path / f"f{k}"
        d.mkdir()
        (d / "pack_1.json").write_text(json.dumps(st))
        try:
            make_monitor(state_dir=d).close()
        except InputError as exc:
            assert str(d) in str(exc) and "\n" not in str(exc)
            refused += 1
    assert refused >= 40


def _progress(tmp_path: Path, **over: Any) -> Path:
    d = tmp_path / "mission"
    d.mkdir(exist_ok=True)
    doc = {"format": "kestrel-mission-progress", "version": 1, "scenario": "blocks",
           "seed": 0, **over}
    (d / FILENAME).write_text(json.dumps(doc))
    return d


@pytest.mark.parametrize("bad", [
    [1, 2], "text", {"model_path": "/etc/passwd"}, {"model_path": "../model_dpgp.npz"},
    {"model_path": "sub/model.npz"}, {"model_path": ".."}, {"totals": "x"},
    {"totals": [1, "2"]}, {"seed": "0"}, {"episode": -1}, {"step": 1.5},
    {"intercepted": [1]}, {"extra": []}, {"unknown": 1}, {"vehicle_totals": {"0": "x"}},
])
def test_bad_mission_state_is_one_input_error(tmp_path, bad) -> None:
    if isinstance(bad, dict):
        d = _progress(tmp_path, **bad)
    else:
        d = tmp_path / "mission"
        d.mkdir()
        (d / FILENAME).write_text(json.dumps(bad))
    before = (d / FILENAME).read_bytes()
    with pytest.raises(InputError, match=FILENAME):
        MissionProgress.open(d, "blocks", 0)
    assert (d / FILENAME).read_bytes() == before


def test_good_mission_state_with_a_bare_model_name_loads(tmp_path) -> None:
    d = _progress(tmp_path, model_path="model_markov.json", totals=[1.0, 2.5], episode=2,
                  step=4, rewards=[0.5], intercepted=[False, True])
    prog = MissionProgress.open(d, "blocks", 0)
    assert prog.model_path == "model_markov.json" and prog.totals == [1.0, 2.5]


class _Planner:
    name = "markov"

    class predictor:  # noqa: N801 - a stand-in attribute namespace
        model = None
        n_learned_ = 0


@pytest.mark.parametrize("doc", [
    [1], {"format": "kestrel-markov-tracks", "version": 1, "params": [], "trajectories": []},
    {"format": "kestrel-markov-tracks", "version": 1, "params": {}, "trajectories": [1]},
    {"format": "kestrel-markov-tracks", "version": 1, "params": {},
     "trajectories": [{"track_id": "a", "t": [0, 1], "xy": [1, 2, 3], "observed": [1, 1]}]},
    {"format": "kestrel-markov-tracks", "version": 2, "params": {}, "trajectories": []},
])
def test_bad_markov_model_file_is_one_input_error(tmp_path, doc) -> None:
    p = tmp_path / "model_markov.json"
    p.write_text(json.dumps(doc))
    with pytest.raises(InputError, match="model_markov.json"):
        load_planner_model(_Planner(), p, 1)


@pytest.mark.parametrize("run", ["..", ".", "", "..."])
def test_a_run_name_cannot_leave_logs(tmp_path, run) -> None:
    with pytest.raises(InputError, match="run name"):
        run_directory(run, tmp_path)
    with pytest.raises(InputError):
        rrd_path(run, "x", tmp_path)


@pytest.mark.parametrize("run", ["../up", "a/../../b", "/etc", "/", "ok-run.1"])
def test_run_names_stay_one_folder_inside_logs(tmp_path, run) -> None:
    p = run_directory(run, tmp_path)
    assert p.parent == tmp_path and p.name not in (".", "..")
    assert rrd_path(run, "../m", tmp_path).parent == p
