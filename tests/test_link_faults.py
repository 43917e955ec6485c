"""Fault tests of ``ground mission --mavlink`` against a real ``firmware-sim heli`` subprocess
over UDP loopback: 20 % datagram loss + byte corruption (seeded proxy), SIGKILL and restart of
the ground station mid-mission with the same ``--state DIR``, and MAVLink 2 signing."""

from __future__ import annotations

import ast
import json
import math
import os
import re
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

BIN = Path(sys.executable).parent
KEY = bytes(range(32))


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


class LossyProxy(threading.Thread):
    """Seeded UDP relay vehicle ⇄ ground on 127.0.0.1: drops ``drop`` of the datagrams and
    flips 1–3 random bytes in ``corrupt`` of the others, both directions."""

    def __init__(self, ground_port: int, seed: int, drop: float = 0.2,
                 corrupt: float = 0.1) -> None:
        super().__init__(daemon=True)
        self.ground = ("127.0.0.1", ground_port)
        self.vside = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.vside.bind(("127.0.0.1", 0))
        self.vehicle_port = self.vside.getsockname()[1]
        self.gside = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.gside.bind(("127.0.0.1", 0))
        self.rng = np.random.default_rng(seed)
        self.drop, self.corrupt = drop, corrupt
        self.vehicle_addr: tuple[str, int] | None = None
        self.counts = {"relayed": 0, "dropped": 0, "corrupted": 0, "to_vehicle": 0}
        self._halt = threading.Event()

    def run(self) -> None:
        while not self._halt.is_set():
            r, _, _ = select.select([self.vside, self.gside], [], [], 0.05)
            for s in r:
                try:
                    data, addr = s.recvfrom(65535)
                except OSError:  # ICMP port unreachable from a ground not yet listening
                    continue
                if s is self.vside:
                    self.vehicle_addr = addr
                    out, dest = self.gside, self.ground
                else:
                    if self.vehicle_addr is None:
                        continue
                    out, dest = self.vside, self.vehicle_addr
                u = self.rng.random()
                if u < self.drop:
                    self.counts["dropped"] += 1
                    continue
                if u < self.drop + self.corrupt:
                    b = bytearray(data)
                    for pos in self.rng.integers(0, len(b), size=int(self.rng.integers(1, 4))):
                        b[pos] ^= int(self.rng.integers(1, 256))
                    data = bytes(b)
                    self.counts["corrupted"] += 1
                try:
                    out.sendto(data, dest)
                except OSError:
                    continue
                self.counts["relayed"] += 1
                self.counts["to_vehicle"] += s is self.gside

    def stop(self) -> None:
        self._halt.set()
        self.join(2)
        self.vside.close()
        self.gside.close()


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


def mission(port: int, episodes: int, *extra: str, planner: str = "pursuit") -> list[str]:
    return [str(BIN / "ground"), "mission", "--scenario", "blocks", "--seed", "0",
            "--planner", planner, "--episodes", str(episodes), "--depth", "2",
            "--budget-ms", "20", "--branches", "2", "--mavlink", f"udpin:127.0.0.1:{port}",
            "--quiet", *extra]


@pytest.mark.slow
def test_mission_completes_through_loss_and_corruption(tmp_path):
    gport = free_udp_port()
    proxy = LossyProxy(gport, seed=7)
    proxy.start()
    out = tmp_path / "m.json"
    g = subprocess.Popen(mission(gport, 2, "--json", str(out), "--timeout", "30"),
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    v = None
    try:
        wait_bound(gport, g)
        v = heli(proxy.vehicle_port, "--episodes", "2", speedup=100.0)
        _, gerr = g.communicate(timeout=60)
        assert g.returncode == 0, gerr
        n_done, vstats = heli_report(v)
    finally:
        stop(g)
        if v is not None:
            stop(v)
        proxy.stop()
    res = json.loads(out.read_text())
    rewards = res["runs"][0]
    assert len(rewards) == 2 and all(math.isfinite(r) for r in rewards)
    assert n_done == 2
    assert proxy.counts["dropped"] > 100 and proxy.counts["corrupted"] > 30
    link = res["mavlink"]["link_stats"]
    # corruption was detected and counted on both ends, never fatal
    assert link.get("bad_crc", 0) + link.get("bad_packets", 0) > 10
    assert vstats.get("bad_packets", 0) + vstats.get("recv_errors", 0) > 0
    # the helicopter flew the ground's setpoints (GUIDED) despite the losses
    assert vstats["setpoint_accepted"] > 20
    # episode totals: the vehicle's own (true world) where its STATUSTEXT got through, else
    # the ground's reckoning (which misses what the lossy link lost: it is not compared)
    mav = res["mavlink"]
    for r, vr, gr, src in zip(rewards, mav["vehicle_rewards"], mav["ground_rewards"],
                              mav["reward_source"], strict=True):
        assert r == (vr if src == "vehicle" else gr) and math.isfinite(gr)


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
        assert saved["model_path"] == "model_markov.json" and len(saved["totals"]) == 1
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
