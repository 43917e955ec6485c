"""Missions through the seeded fault proxy, one seed per fault kind: the mission completes,
the command retries match the command frames the proxy lost, and, where the link keeps every
world step it delivers, the reward stays within a stated margin of the loss-free reference —
the lockstep run of the same world seed and
planner, which a loss-free MAVLink mission reproduces (the benchmark
``benchmarks/bench_link_faults.py`` sweeps 0–30 % loss and every kind over more seeds)."""

from __future__ import annotations

import functools
import socket
import statistics
import threading
import time
from typing import Any

import pytest

from firmware_sim.heli.sim import HeliSim, WorldConfig
from firmware_sim.world.mission_env import MissionEnv
from ground.missions.runner import MissionSettings, fly_episode, run_mavlink
from ground.planner.policies import geometry_from_config, make_planner
from kestrel.mavlink.dialect import mavlink
from kestrel.mavlink.faultproxy import FaultProfile, FaultProxy

EPISODES = 2
#: the margin of the vehicle's reward of the episodes after the first against the loss-free
#: reference, in reward units: one interception's bonus in BLOCKS (a value chosen here; the
#: thesis studies no link faults). The first episode also pays for the link's set-up — the
#: ground station joins it once GUIDED is acknowledged, and at speedup 25 every lost command
#: try costs one world step of it — so it is not compared. docs/results/reliability.md has
#: the measured differences of both.
MARGIN = 100.0
#: MAV_CMD_REQUEST_MESSAGE is also sent once without retries (the first heartbeat's request
#: for the geodetic origin), so its losses bound the retries from above only
REQUEST = mavlink.MAV_CMD_REQUEST_MESSAGE
LATE_ACKS = 2


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def udp_bound(port: int) -> bool:
    with open("/proc/net/udp") as f:
        return f":{port:04X} " in f.read()


def settings(seed: int) -> MissionSettings:
    """Pursuit through the forward search without a time budget: its moves depend only on
    what it observed."""
    return MissionSettings("blocks", "pursuit", EPISODES, seed=seed, depth=2, budget_ms=None,
                           max_branches=2)


@functools.cache
def loss_free(seed: int) -> tuple[float, ...]:
    """The lockstep episode rewards of the same world seed and planner (no link at all)."""
    env = MissionEnv("blocks", seed=seed)
    s = settings(seed)
    planner = make_planner(s.planner, geometry_from_config(env.config), depth=s.depth,
                           budget_ms=None, max_branches=s.max_branches, seed=seed)
    return tuple(fly_episode(env, planner, e).total for e in range(EPISODES))


def fly(profile: FaultProfile, seed: int) -> dict[str, Any]:
    """A mission through the proxy; what the vehicle, the ground and the proxy counted."""
    gport = free_udp_port()
    box: dict[str, Any] = {}

    def ground() -> None:
        box["runs"], box["out"] = run_mavlink(settings(seed), f"udpin:127.0.0.1:{gport}",
                                              vehicle_timeout_s=30.0)

    g = threading.Thread(target=ground, daemon=True)
    g.start()
    deadline = time.monotonic() + 30
    while not udp_bound(gport) and time.monotonic() < deadline:
        time.sleep(0.01)
    with FaultProxy(gport, profile, seed) as proxy:
        sim = HeliSim("blocks", seed, f"udpout:127.0.0.1:{proxy.vehicle_port}", speedup=25.0,
                      world=WorldConfig(episodes=EPISODES)).start()
        g.join(180)
        sim.stop()
        tally = dict(proxy.tally)
    assert "out" in box, "the ground station did not finish"
    return {"runs": box["runs"], "out": box["out"], "vehicle": list(sim.episode_rewards),
            "vstats": dict(sim.stats), "tally": tally}


def lost_command_frames(tally: dict, exclude: int | None = None) -> int:
    """Command and acknowledgement frames the proxy kept from their receiver."""
    n = 0
    for (direction, msg, fate), count in tally.items():
        kind, _, cmd = msg.partition("/")
        if not cmd or fate not in ("dropped", "burst_dropped", "corrupted"):
            continue
        if (direction, kind) in (("to_vehicle", "COMMAND_LONG"), ("to_ground", "COMMAND_ACK")) \
                and int(cmd) != exclude:
            n += count
    return n


def check_mission(res: dict[str, Any], seed: int, margin: float | None) -> None:
    out, vehicle = res["out"], res["vehicle"]
    st = out.link_stats
    # completed: every episode flown by both ends, no command left unanswered
    assert len(res["runs"][0]) == EPISODES and len(vehicle) == EPISODES
    assert st.get("commands_unanswered", 0) == 0
    # lost tries of a command were retried, and retries come from losses (exact accounting,
    # without a mission's timing: tests/test_mavlink_faults_link.py); a loaded machine may
    # deliver an acknowledgement after the 0.4 s timeout, a retry no loss caused
    retries = st.get("command_retries", 0)
    lost_retried = lost_command_frames(res["tally"], exclude=REQUEST)
    assert retries > 0 or lost_retried == 0
    assert retries <= lost_command_frames(res["tally"]) + LATE_ACKS
    # the reward: the vehicle's own totals (true world) after the set-up episode against the
    # loss-free reference
    if margin is None:
        return
    ref = loss_free(seed)
    assert abs(statistics.fmean(vehicle[1:]) - statistics.fmean(ref[1:])) <= margin, \
        (vehicle, ref)


@pytest.mark.slow
# The reward is held to the margin where the link keeps every world step it delivers:
# reordering and duplication. A world step lost at all three copies costs the planner a
# sighting and the helicopter a move, and in partially observed BLOCKS one such step can
# lose a target for the rest of the episode, so a single seed's reward under loss is not
# repeatable (which datagram a seeded draw hits shifts with wall time); the margin under
# loss holds on the mean over seeds, measured by benchmarks/bench_link_faults.py
# (docs/results/reliability.md). Here the mission must complete with every lost command
# retried.
@pytest.mark.parametrize("kind,profile,seed,margin", [
    ("loss 30 %", FaultProfile(loss=0.3), 2, None),
    ("burst loss", FaultProfile(burst_enter=0.05, burst_exit=0.25), 3, None),
    ("reordering", FaultProfile(reorder=0.2), 4, MARGIN),
    ("duplication", FaultProfile(duplicate=0.2), 1, MARGIN),
])
def test_mission_through_faults(kind, profile, seed, margin):
    res = fly(profile, seed)
    check_mission(res, seed, margin)
    undelivered = sum(c for (_d, m, f), c in res["tally"].items()
                      if "/" not in m and f in ("dropped", "burst_dropped"))
    if profile.mean_loss > 0:
        assert undelivered > 100  # the link really lost that much
    if profile.duplicate > 0:  # duplicates dropped by both ends and counted (but those
        # relayed after the receiver closed at the end); the ground also drops the vehicle's
        # second copies of the world steps it got the first of
        dups = {d: sum(c for (dd, m, f), c in res["tally"].items()
                       if dd == d and "/" not in m and f == "duplicated")
                for d in ("to_ground", "to_vehicle")}
        assert 0.9 * dups["to_ground"] <= res["out"].link_stats["duplicates"] \
            <= dups["to_ground"] + res["vstats"]["step_copies_queued"]
        assert 0.9 * dups["to_vehicle"] <= res["vstats"]["duplicates"] <= dups["to_vehicle"]
        assert dups["to_ground"] > 100
