"""Signing key files and the mission progress file of the ground station's MAVLink side."""

from __future__ import annotations

import json

import pytest

from ground.link.fly import main as fly_main
from ground.link.progress import FILENAME, MissionProgress
from ground.link.signing import read_key
from onboard.cli_support import InputError

KEY = bytes(range(32))


def test_key_file_formats_match_the_vehicle(tmp_path):
    from firmware_sim.heli.sim import load_signing_key

    (tmp_path / "hex").write_text("  " + KEY.hex().upper() + "\n")
    (tmp_path / "raw").write_bytes(KEY)
    for name in ("hex", "raw"):
        assert read_key(tmp_path / name) == KEY == load_signing_key(tmp_path / name)
    (tmp_path / "bad").write_text("zz" * 32)
    (tmp_path / "short").write_bytes(b"\x01" * 31)
    for name in ("bad", "short", "missing"):
        with pytest.raises(InputError, match=name):
            read_key(tmp_path / name)


def test_progress_round_trip_resume_and_refusals(tmp_path):
    p = MissionProgress.open(tmp_path, "blocks", 3)
    assert p.next_episode == 0
    p.begin(0, 3)
    p.rewards += [-10.0, 3.0]
    p.intercepted = [True, False, False]
    p.step = 2
    p.model_path = "model.json"
    p.save()
    assert not [f for f in tmp_path.iterdir() if f.name.startswith(".mission_state.")]
    q = MissionProgress.open(tmp_path, "blocks", 3)
    assert (q.episode, q.step, q.rewards, q.intercepted, q.model_path) == \
        (0, 2, [-10.0, 3.0], [True, False, False], "model.json")
    q.begin(0, 3)  # the same episode: kept
    assert q.rewards == [-10.0, 3.0]
    q.finish(-7.0, -5.0)
    q.save()
    r = MissionProgress.open(tmp_path, "blocks", 3)
    assert r.totals == [-7.0] and r.vehicle_totals == {"0": -5.0} and r.next_episode == 1
    with pytest.raises(InputError, match="belongs to scenario 'blocks' seed 3"):
        MissionProgress.open(tmp_path, "corridor", 3)
    (tmp_path / FILENAME).write_text(json.dumps({"format": "other"}))
    with pytest.raises(InputError, match=FILENAME):
        MissionProgress.open(tmp_path, "blocks", 3)
    (tmp_path / FILENAME).write_text("{not json")
    with pytest.raises(InputError, match=FILENAME):
        MissionProgress.open(tmp_path, "blocks", 3)


def test_fly_driver_bad_input_exit_2(tmp_path, capsys):
    for argv in (["--scenario", "blocks", "--episodes", "0"],
                 ["--scenario", "nowhere", "--episodes", "1", "--timeout", "0.2"],
                 ["--scenario", "blocks", "--episodes", "1", "--signing-key-file",
                  str(tmp_path / "nokey")]):
        try:
            rc = fly_main(argv)
        except SystemExit as exc:
            rc = exc.code
        err = capsys.readouterr().err
        assert rc == 2, (argv, err)
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
