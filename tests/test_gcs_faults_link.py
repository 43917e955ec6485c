"""Fault tests of the ground station's MAVLink side (real UDP loopback, a real vehicle):
20 % datagram loss + byte corruption + a link drop, SIGKILL and restart of the ground
station mid-mission, and MAVLink 2 signing."""

from __future__ import annotations

import json
import math
import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from firmware_sim.heli.sim import HeliSim
from ground.link.fly import fly
from ground.link.link import CommandError, MavLink
from ground.link.remote_env import MavlinkMissionEnv

KEY = bytes(range(32))


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class LossyProxy(threading.Thread):
    """Seeded UDP relay vehicle ⇄ ground on 127.0.0.1: drops ``drop`` of the datagrams,
    flips 1–3 random bytes in ``corrupt`` of the others; :meth:`blackout` drops all."""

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
        self.vehicle_addr = None
        self.counts = {"relayed": 0, "dropped": 0, "corrupted": 0}
        self._blackout_until = 0.0
        self._halt = threading.Event()

    def blackout(self, seconds: float) -> None:
        self._blackout_until = time.monotonic() + seconds

    def run(self) -> None:
        while not self._halt.is_set():
            r, _, _ = select.select([self.vside, self.gside], [], [], 0.05)
            for s in r:
                data, addr = s.recvfrom(65535)
                if s is self.vside:
                    self.vehicle_addr = addr
                    out, dest = self.gside, self.ground
                else:
                    if self.vehicle_addr is None:
                        continue
                    out, dest = self.vside, self.vehicle_addr
                u = self.rng.random()
                if time.monotonic() < self._blackout_until or u < self.drop:
                    self.counts["dropped"] += 1
                    continue
                if u < self.drop + self.corrupt:
                    b = bytearray(data)
                    for pos in self.rng.integers(0, len(b), size=int(self.rng.integers(1, 4))):
                        b[pos] ^= int(self.rng.integers(1, 256))
                    data = bytes(b)
                    self.counts["corrupted"] += 1
                out.sendto(data, dest)
                self.counts["relayed"] += 1

    def stop(self) -> None:
        self._halt.set()
        self.join(2)
        self.vside.close()
        self.gside.close()


@pytest.mark.slow
def test_mission_survives_loss_corruption_and_a_link_drop():
    gport = free_udp_port()
    proxy = LossyProxy(gport, seed=7)
    proxy.start()
    link = MavLink(f"udpin:127.0.0.1:{gport}", heartbeat_timeout_s=1.0)
    env = MavlinkMissionEnv(link, "blocks", 0)
    # 5 Hz vehicle heartbeats so a 1 s silence means a drop, not bad luck with 20 % loss
    sim = HeliSim("blocks", 0, f"udpout:127.0.0.1:{proxy.vehicle_port}", speedup=100.0,
                  rates_hz={"HEARTBEAT": 5.0})
    try:
        sim.start()
        # mid-mission the link drops completely for 20 world steps
        threading.Timer(2.5, proxy.blackout, args=(2.0,)).start()
        results = fly(env, 2, quiet=True)
    finally:
        sim.stop()
        link.close()
        proxy.stop()
    assert [x["episode"] for x in results] == [0, 1]
    assert all(math.isfinite(x["reward"]) for x in results)
    assert len(sim.episode_rewards) >= 2
    assert proxy.counts["dropped"] > 100 and proxy.counts["corrupted"] > 20
    # corruption was detected and counted on both ends, never fatal
    assert link.stats["bad_crc"] + link.stats["bad_packets"] > 10
    assert sim.stats["bad_packets"] + sim.stats["recv_errors"] > 0
    # the drop was noticed (heartbeat timeout) and the link reopened, then came back
    assert link.stats["heartbeat_timeouts"] >= 1 and link.stats["reconnects"] >= 1
    assert link.link_up
    assert link.stats["command_retries"] >= 0 and sim.stats["setpoint_accepted"] > 10
    # (the vehicle's GCS failsafe may have started during the outage: it is cleared by the
    # next heartbeat and GUIDED is re-commanded at the next step — not asserted either way)
    # the vehicle's own totals, when their STATUSTEXT got through (it is lossy too), are
    # the vehicle's: nothing was mis-parsed from corrupted data
    for x in results:
        if x["vehicle_reward"] is not None:
            assert x["vehicle_reward"] in sim.episode_rewards


def _fly_cmd(port: int, state: str, out: str) -> list[str]:
    return [sys.executable, "-m", "ground.link.fly", "--mavlink", f"udpin:127.0.0.1:{port}",
            "--scenario", "blocks", "--episodes", "1", "--state", state, "--json", out, "-q"]


@pytest.mark.slow
def test_sigkill_and_restart_resumes_the_mission(tmp_path):
    port = free_udp_port()
    state_dir = tmp_path / "state"
    out = tmp_path / "out.json"
    sim = HeliSim("blocks", 0, f"udpout:127.0.0.1:{port}", speedup=40.0)
    first = subprocess.Popen(_fly_cmd(port, str(state_dir), str(out)),
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    sim.start()
    try:
        state_file = state_dir / "mission_state.json"
        deadline = time.monotonic() + 30
        saved = None
        while time.monotonic() < deadline:
            if state_file.exists():
                saved = json.loads(state_file.read_text())
                if saved["episode"] == 0 and len(saved["rewards"]) >= 3:
                    break
            time.sleep(0.05)
        assert saved is not None and len(saved["rewards"]) >= 3, first.stderr
        os.kill(first.pid, signal.SIGKILL)
        first.wait(5)
        assert not out.exists()
        second = subprocess.run(_fly_cmd(port, str(state_dir), str(out)), capture_output=True,
                                text=True, timeout=60)
        assert second.returncode == 0, second.stderr
    finally:
        if first.poll() is None:
            first.kill()
        sim.stop()
    res = json.loads(out.read_text())
    assert [e["episode"] for e in res["episodes"]] == [0]   # continued, did not start over
    assert res["stats"]["resumed"] == 1 and res["stats"]["joined_mid_episode"] == 1
    final = json.loads(state_file.read_text())
    assert final["episode"] is None and len(final["totals"]) == 1
    assert final["totals"][0] == pytest.approx(res["episodes"][0]["reward"])
    assert sim.episode_rewards and sim.mode_name == "GUIDED"


@pytest.mark.slow
def test_signing_unsigned_ground_never_moves_the_helicopter():
    port = free_udp_port()
    sim = HeliSim("blocks", 0, f"udpout:127.0.0.1:{port}", speedup=50.0, signing_key=KEY,
                  rates_hz={"HEARTBEAT": 5.0}).start()
    try:
        # a ground station with the wrong key hears nothing: every message fails its signature
        wrong = MavLink(f"udpin:127.0.0.1:{port}", signing_key=bytes(32))
        assert wrong.wait_vehicle(0.8) is None
        assert wrong.stats["rejected_signature"] > 0
        wrong.close()
        # unsigned: hears the vehicle (signed messages parse) but cannot command it
        link = MavLink(f"udpin:127.0.0.1:{port}")
        env = MavlinkMissionEnv(link, "blocks", 0)
        xy0 = sim.snapshot()["xy"]
        with pytest.raises(CommandError, match="DENIED"):
            env.reset(0)
        for _ in range(20):
            link.send_position_target(float(xy0[0]) - 300, float(xy0[1]), 50.0)
            time.sleep(0.02)
        snap = sim.snapshot()
        assert snap["mode"] == "STABILIZE" and np.allclose(snap["xy"], xy0)
        assert sim.stats["rejected_unsigned"] > 20 and sim.stats["setpoint_accepted"] == 0
        assert sim.gcs_last_hb is None  # unsigned heartbeats are no live ground station
        link.close()
        # with the key: GUIDED, and the setpoints move it
        link = MavLink(f"udpin:127.0.0.1:{port}", signing_key=KEY)
        env = MavlinkMissionEnv(link, "blocks", 0)
        obs = env.reset()
        west = [a for a in env.actions() if (a.di, a.dj) == (-2, 0)][0]
        for _ in range(3):
            obs, r, done, info = env.step(west)
        snap = sim.snapshot()
        assert snap["mode"] == "GUIDED" and sim.stats["setpoint_accepted"] > 0
        assert snap["xy"][0] < xy0[0] - 100
        assert link.stats["rejected_signature"] == 0 and sim.gcs_last_hb is not None
        link.close()
    finally:
        sim.stop()
