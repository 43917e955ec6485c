"""Fault tests of ``ground mission --mavlink`` against a real ``firmware-sim heli`` subprocess
over UDP loopback: 20 % datagram loss + byte corruption (the seeded fault proxy,
:mod:`kestrel.mavlink.faultproxy`), SIGKILL and restart of the ground station mid-mission
with the same ``--state DIR``, and MAVLink 2 signing."""

from __future__ import annotations

import ast
import json
import math
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from kestrel.mavlink.faultproxy import FaultProfile, FaultProxy

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

BIN = Path(sys.executable).parent
KEY = bytes(range(32))
#: reward margin against the loss-free run (as in tests/test_mavlink_faults_missions.py)
MARGIN = 100.0
#: acknowledgements a loaded machine may deliver after the 0.4 s timeout (a retry that no
#: lost frame caused)
LATE_ACKS = 2


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_bound(port: int, proc: subprocess.Popen, timeout: float = 30.0) -> None:
    """Wait until ``proc`` listens on UDP ``port`` (so the vehicle's first episode is heard)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.communicate()[1]
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                return
        time.sleep(0.05)
    raise AssertionError(f"nothing bound UDP {port} within {timeout} s")


def heli(port: int, *extra: str, speedup: float = 50.0) -> subprocess.Popen:
    """``firmware-sim heli`` BLOCKS seed 0 (not quiet: it prints its stats on exit)."""
    return subprocess.Popen([str(BIN / "firmware-sim"), "heli", "--scenario", "blocks",
                             "--seed", "0", "--speedup", str(speedup), "--mavlink",
                             f"udpout:127.0.0.1:{port}", *extra],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def heli_report(p: subprocess.Popen, timeout: float = 20.0) -> tuple[int, dict[str, int]]:
    """(episodes completed, stats) from the vehicle's exit line (terminating it if needed)."""
    try:
        _, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        p.terminate()
        _, err = p.communicate(timeout=10)
    m = re.search(r"heli: (\d+) episode\(s\) completed; stats (\{.*\})", err)
    assert m, err
    return int(m.group(1)), ast.literal_eval(m.group(2))


def stop(p: subprocess.Popen) -> None:
    if p.poll() is None:
        p.terminate()
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def mission(port: int, episodes: int, *extra: str, planner: str = "pursuit",
            budget_ms: str = "20") -> list[str]:
    return [str(BIN / "ground"), "mission", "--scenario", "blocks", "--seed", "0",
            "--planner", planner, "--episodes", str(episodes), "--depth", "2",
            "--budget-ms", budget_ms, "--branches", "2", "--mavlink",
            f"udpin:127.0.0.1:{port}", "--quiet", *extra]


def _lockstep_rewards(seed: int, episodes: int) -> list[float]:
    """The loss-free reference: the same world seed and planner in lockstep (no link)."""
    from firmware_sim.world.mission_env import MissionEnv
    from ground.missions.runner import fly_episode
    from ground.planner.policies import geometry_from_config, make_planner

    env = MissionEnv("blocks", seed=seed)
    planner = make_planner("pursuit", geometry_from_config(env.config), depth=2,
                           budget_ms=None, max_branches=2, seed=seed)
    return [fly_episode(env, planner, e).total for e in range(episodes)]


@pytest.mark.slow
def test_mission_completes_through_loss_and_corruption(tmp_path):
    """``ground mission`` and ``firmware-sim heli`` as programs, 20 % loss and 10 %
    corruption in both directions: the mission completes, every lost command try was
    retried, corruption is counted on both ends, and the reward after the set-up episode is
    within the margin of the loss-free run (tests/test_mavlink_faults_missions.py)."""
    gport = free_udp_port()
    proxy = FaultProxy(gport, FaultProfile(loss=0.2, corrupt=0.1), seed=7)
    proxy.start()
    out = tmp_path / "m.json"
    g = subprocess.Popen(mission(gport, 2, "--json", str(out), "--timeout", "30",
                                 budget_ms="0"),
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    v = None
    try:
        wait_bound(gport, g)
        v = heli(proxy.vehicle_port, "--episodes", "2", speedup=25.0)
        _, gerr = g.communicate(timeout=90)
        assert g.returncode == 0, gerr
        n_done, vstats = heli_report(v)
    finally:
        stop(g)
        if v is not None:
            stop(v)
        proxy.stop()
    res = json.loads(out.read_text())
    mav, link = res["mavlink"], res["mavlink"]["link_stats"]
    assert n_done == 2 and len(res["runs"][0]) == 2 and mav["missed_episodes"] == []
    faults = proxy.totals()
    assert faults["dropped"] > 100 and faults["corrupted"] > 30
    # corruption was detected and counted on both ends, never fatal
    corrupt_in = proxy.totals("to_ground")["corrupted"]
    assert link.get("bad_crc", 0) + link.get("bad_packets", 0) >= 0.8 * corrupt_in
    assert vstats.get("bad_packets", 0) + vstats.get("recv_errors", 0) > 0
    # the command tries the link lost were retried (exact accounting, without the timing of
    # a whole mission: tests/test_mavlink_faults_link.py); nothing was left unanswered
    lost = sum(proxy.undelivered(d, m) for d, m in (("to_vehicle", "COMMAND_LONG"),
                                                     ("to_ground", "COMMAND_ACK")))
    lost_retried = lost - proxy.undelivered("to_vehicle", "COMMAND_LONG/512") \
        - proxy.undelivered("to_ground", "COMMAND_ACK/512")
    retries = link.get("command_retries", 0)
    assert retries > 0 or lost_retried == 0, (retries, lost)
    assert retries <= lost + LATE_ACKS
    assert link.get("commands_unanswered", 0) == 0
    # the helicopter flew the ground's setpoints (GUIDED) despite the losses
    assert vstats["setpoint_accepted"] > 20
    # episode totals: the vehicle's own (true world) where its STATUSTEXT got through, else
    # the ground's reckoning; after the set-up episode within the margin of the loss-free run
    for r, vr, gr, src in zip(res["runs"][0], mav["vehicle_rewards"], mav["ground_rewards"],
                              mav["reward_source"], strict=True):
        assert r == (vr if src == "vehicle" else gr) and math.isfinite(gr)
    assert abs(res["runs"][0][1] - _lockstep_rewards(0, 2)[1]) <= MARGIN


@pytest.mark.slow
def test_sigkill_and_restart_with_same_state_resumes(tmp_path):
    port = free_udp_port()
    state = tmp_path / "state"
    out = tmp_path / "m.json"
    cmd = mission(port, 2, "--state", str(state), "--json", str(out), planner="markov")
    state_file = state / "mission_state.json"
    first = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    v = None
    try:
        wait_bound(port, first)
        v = heli(port, "--episodes", "2", speedup=40.0)
        deadline = time.monotonic() + 40
        saved = None
        while time.monotonic() < deadline:  # episode 0 done, a few steps into episode 1
            if state_file.exists():
                saved = json.loads(state_file.read_text())
                if saved["episode"] == 1 and len(saved["rewards"]) >= 3:
                    break
            assert first.poll() is None, first.communicate()[1]
            time.sleep(0.02)
        assert saved is not None and saved["episode"] == 1, saved
        os.kill(first.pid, signal.SIGKILL)
        first.wait(5)
        assert not out.exists()
        assert saved["model_path"] == "model_markov-e1.json" and len(saved["totals"]) == 1
        second = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
        assert second.returncode == 0, second.stderr
        n_done, vstats = heli_report(v)
    finally:
        if first.poll() is None:
            first.kill()
        if v is not None:
            stop(v)
    res = json.loads(out.read_text())
    mav = res["mavlink"]
    # continued, did not restart: episode 0 is the first run's, episode 1 was re-joined with
    # the rewards it had, and the learned model was reloaded. On a loss-free link the ground's
    # reckoning of episode 0 equals the vehicle's own total (each world step arrives whole in
    # one datagram with the helicopter's position at the step: nothing to guess, also when the
    # vehicle is descheduled in the middle of a step under load)
    assert saved["vehicle_totals"] == {"0": saved["totals"][0]}, saved
    assert len(res["runs"][0]) == 2 and res["runs"][0][0] == saved["totals"][0]
    assert mav["resumed_episodes"] == 1 and mav["model_loaded"] is True
    assert mav["env_stats"]["resumed"] == 1 and mav["env_stats"]["joined_mid_episode"] == 1
    assert mav["missed_episodes"] == []
    final = json.loads(state_file.read_text())
    assert final["episode"] is None and final["totals"] == mav["ground_rewards"]
    assert res["runs"][0] == [final["vehicle_totals"].get(str(i), g)
                              for i, g in enumerate(final["totals"])]
    assert final["extra"]["model_episodes"] == 2
    assert n_done == 2 and vstats["setpoint_accepted"] > 0


def _tlog(path: Path) -> tuple[list[np.ndarray], set[int]]:
    conn = mavutil.mavlink_connection(str(path), dialect="common")
    xy, modes = [], set()
    while (m := conn.recv_match(type=["LOCAL_POSITION_NED", "HEARTBEAT"])) is not None:
        if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1:
            modes.add(int(m.custom_mode))
        elif m.get_type() == "LOCAL_POSITION_NED":
            xy.append(np.array([m.y, m.x]))
    conn.close()
    return xy, modes


@pytest.mark.slow
def test_signing_unsigned_ground_never_moves_the_helicopter(tmp_path):
    kf = tmp_path / "key.hex"
    kf.write_text(KEY.hex())
    # the vehicle signs and requires signed commands; the ground station has no key
    port = free_udp_port()
    g = subprocess.Popen(mission(port, 1, "--timeout", "4"), stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    v = None
    try:
        wait_bound(port, g)
        v = heli(port, "--signing-key-file", str(kf), "--tlog", str(tmp_path / "a.tlog"))
        _, gerr = g.communicate(timeout=40)
        time.sleep(1.5)  # anything still in flight reaches the vehicle; it keeps reporting
        v.send_signal(signal.SIGTERM)
        _, vstats = heli_report(v)
    finally:
        stop(g)
        if v is not None:
            stop(v)
    assert g.returncode == 1 and len(gerr.strip().splitlines()) == 1, gerr
    assert "DENIED" in gerr and "Traceback" not in gerr
    assert vstats.get("setpoint_accepted", 0) == 0 and vstats["rejected_unsigned"] > 0
    xy, modes = _tlog(tmp_path / "a.tlog")
    assert len(xy) >= 5 and 4 not in modes  # never GUIDED
    assert max(float(np.linalg.norm(p - xy[0])) for p in xy) < 1.0

    # positive control: the same vehicle setup and a ground station with the key
    port = free_udp_port()
    out = tmp_path / "m.json"
    g = subprocess.Popen(mission(port, 1, "--signing-key-file", str(kf), "--json", str(out)),
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    v = None
    try:
        wait_bound(port, g)
        v = heli(port, "--signing-key-file", str(kf), "--episodes", "1",
                 "--tlog", str(tmp_path / "b.tlog"), speedup=100.0)
        _, gerr = g.communicate(timeout=40)
        _, vstats = heli_report(v)
    finally:
        stop(g)
        if v is not None:
            stop(v)
    assert g.returncode == 0, gerr
    assert vstats["setpoint_accepted"] > 0 and vstats.get("rejected_unsigned", 0) == 0
    xy, modes = _tlog(tmp_path / "b.tlog")
    assert 4 in modes and max(float(np.linalg.norm(p - xy[0])) for p in xy) > 50.0
    res = json.loads(out.read_text())
    assert res["mavlink"]["link_stats"].get("rejected_signature", 0) == 0
