"""The mission contract both ends read (kestrel.mission): the definition by scenario name, the
episode roster the vehicle announces, and where each mission command lives."""

from __future__ import annotations

import numpy as np
import pytest

from firmware_sim.world.episodes import load_mission
from firmware_sim.world.mission_env import MissionEnv
from firmware_sim.world.world import World
from ground.cli import main as ground_main
from harness.cli import main as lab_main
from kestrel.cli import InputError
from kestrel.mission.catalog import mission_for
from kestrel.mission.roster import TEXT_LIMIT, EpisodeRoster, RosterCollector
from kestrel.tracks.track_csv import write_tracks
from kestrel.tracks.trajectory import Trajectory


@pytest.mark.parametrize("scenario,info", [("corridor", None), ("blocks", None),
                                           ("blocks", "full"), ("city", None),
                                           ("city", "partial")])
def test_ground_reads_the_vehicles_mission_definition(scenario, info):
    cfg, _ = load_mission(scenario, seed=5, info=info)
    assert mission_for(scenario, info) == cfg
    assert mission_for(scenario, info, max_steps=7).max_steps == 7


def test_replayed_tracks_definition_matches_and_bad_names_are_input_errors(tmp_path):
    rng = np.random.default_rng(0)
    tracks = [Trajectory(f"v{i}", np.cumsum(rng.uniform(5, 15, 20)),
                         rng.normal(0, 300, (20, 2)).cumsum(0)) for i in range(4)]
    path = tmp_path / "t.csv"
    write_tracks(path, tracks)
    cfg, src = load_mission(f"tracks:{path}")
    assert mission_for(f"tracks:{path}") == cfg and cfg.n_targets == 3
    assert len(src.tracks(0)) == 3
    for bad in ("nowhere", "tracks:", f"tracks:{tmp_path / 'missing.csv'}"):
        with pytest.raises(InputError):
            mission_for(bad)


def test_roster_texts_round_trip_and_fit_statustext():
    tracks = [Trajectory("e3-0", [0.0, 40.0], [[0, 0], [40, 0]]),
              Trajectory("x" * 80, [10.0, 90.0], [[0, 0], [80, 0]])]
    world = World(tracks, dt_s=10.0, n_steps=12)
    roster = world.roster(3)
    assert np.array_equal(roster.active, world.active)
    assert roster.length == world.last_active_step() + 1
    texts = roster.texts()
    assert all(len(t) <= TEXT_LIMIT for t in texts) and len(texts) == 3
    got = RosterCollector()
    for t in reversed(texts):  # any order
        assert got.feed(t) == 3
    assert got.feed("EPISODE 3 start (2 targets)") is None
    heard = got.roster(3, n_targets=9, max_steps=99)
    assert heard.complete and heard.ids[0] == "e3-0" and heard.ids[1].startswith("xxx")
    assert heard.n_steps == 12 and np.array_equal(heard.active, world.active)
    assert EpisodeRoster.from_dict(heard.as_dict()) == heard


def test_lost_roster_texts_are_completed_from_the_definition():
    world = World([Trajectory("a", [0.0, 30.0], [[0, 0], [1, 0]]),
                   Trajectory("b", [0.0, 60.0], [[0, 0], [1, 0]])], 10.0, 8)
    header, first, second = world.roster(0).texts()
    got = RosterCollector()
    got.feed(second)  # the header and target 0 were lost
    r = got.roster(0, n_targets=2, max_steps=20)
    assert not r.complete and r.ids == ("TGT01", "b") and r.n_steps == 20
    assert r.active[:, 0].all() and r.last_step[1] == 6
    got.feed(header)
    got.feed(first)
    assert got.roster(0, 2, 20).complete
    nothing = RosterCollector().roster(4, n_targets=3, max_steps=5)
    assert nothing.ids == ("TGT01", "TGT02", "TGT03") and nothing.length == 5


def test_lockstep_env_rosters_match_its_world():
    env = MissionEnv("blocks", seed=2)
    env.reset(1)
    r = env.world.roster(1)
    assert r.ids == env.world.track_ids and r.n_steps == env.n_steps


def test_lockstep_missions_live_in_the_harness(capsys):
    base = ["mission", "--scenario", "corridor", "--planner", "pursuit", "--episodes", "1"]
    assert ground_main(base) == 2
    err = capsys.readouterr().err.strip()
    assert "--mavlink" in err and "kestrel-lab mission" in err and len(err.splitlines()) == 1
    assert lab_main([*base, "--depth", "1", "--budget-ms", "5", "--quiet"]) == 0
    with pytest.raises(SystemExit) as exc:  # not a harness option: argparse's usage error
        lab_main([*base, "--mavlink", "udpin:127.0.0.1:9"])
    assert exc.value.code == 2
