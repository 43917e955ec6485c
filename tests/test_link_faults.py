"""The MAVLink path against a real ``firmware-sim heli`` over UDP loopback: status, loss and
corruption, ground-station restart, signing."""

from __future__ import annotations

import json
import os
import select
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

from ground.link.link import CommandError, MavLink  # noqa: E402

mavlink = mavutil.mavlink
ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class LossyProxy:
    """UDP proxy on 127.0.0.1 between vehicle (udpout → ``port``) and ground (udpin at
    ``ground_port``): drops a fraction ``loss`` of datagrams and corrupts one random byte in a
    fraction ``corrupt`` of the rest, both directions, seeded."""

    def __init__(self, ground_port: int, loss: float, corrupt: float, seed: int = 0) -> None:
        self.rng = np.random.default_rng(seed)
        self.loss, self.corrupt = loss, corrupt
        self.a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.a.bind(("127.0.0.1", 0))
        self.port = self.a.getsockname()[1]
        self.b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.b.bind(("127.0.0.1", 0))
        self.ground = ("127.0.0.1", ground_port)
        self.vehicle: tuple[str, int] | None = None
        self.stats = {"forwarded": 0, "dropped": 0, "corrupted": 0}
        self._stop = threading.Event()
        self.t = threading.Thread(target=self._run, daemon=True)
        self.t.start()

    def _mangle(self, data: bytes) -> bytes | None:
        if self.rng.random() < self.loss:
            self.stats["dropped"] += 1
            return None
        if self.rng.random() < self.corrupt and data:
            b = bytearray(data)
            b[int(self.rng.integers(len(b)))] ^= int(self.rng.integers(1, 256))
            self.stats["corrupted"] += 1
            return bytes(b)
        self.stats["forwarded"] += 1
        return data

    def _run(self) -> None:
        while not self._stop.is_set():
            r, _, _ = select.select([self.a, self.b], [], [], 0.05)
            for s in r:
                data, addr = s.recvfrom(65535)
                if s is self.a:
                    self.vehicle = addr
                    out = self._mangle(data)
                    if out is not None:
                        self.b.sendto(out, self.ground)
                elif self.vehicle is not None:
                    out = self._mangle(data)
                    if out is not None:
                        self.a.sendto(out, self.vehicle)

    def close(self) -> None:
        self._stop.set()
        self.t.join(1)
        self.a.close()
        self.b.close()


def start_heli(port: int, *extra: str, scenario: str = "corridor",
               speedup: float = 40.0) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "firmware_sim.cli", "heli", "--scenario", scenario,
         "--speedup", str(speedup), "--mavlink", f"udpout:127.0.0.1:{port}", "--quiet", *extra],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def stop(p: subprocess.Popen) -> None:
    if p.poll() is None:
        p.terminate()
        try:
            p.wait(5)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


@pytest.fixture
def ground_port():
    return free_port()


def test_status_reports_the_vehicle(ground_port):
    heli = start_heli(ground_port)
    try:
        out = subprocess.run([sys.executable, "-m", "ground.cli", "status", "--mavlink",
                              f"udpin:127.0.0.1:{ground_port}", "--timeout", "10"],
                             cwd=ROOT, capture_output=True, text=True, timeout=30)
        assert out.returncode == 0, out.stderr
        text = out.stdout.lower()
        assert "stabilize" in text and "100%" in text and "battery" in text
        assert "position" in text and "tgt01" in text
    finally:
        stop(heli)
    out = subprocess.run([sys.executable, "-m", "ground.cli", "status", "--mavlink",
                          f"udpin:127.0.0.1:{free_port()}", "--timeout", "1"],
                         cwd=ROOT, capture_output=True, text=True, timeout=30)
    assert out.returncode == 1 and "no vehicle" in out.stderr


@pytest.mark.slow
def test_mission_survives_loss_and_corruption(ground_port, tmp_path):
    proxy = LossyProxy(ground_port, loss=0.2, corrupt=0.1, seed=3)
    heli = start_heli(proxy.port)
    try:
        from ground.cli import main as ground_main

        out = tmp_path / "m.json"
        rc = ground_main(["mission", "--scenario", "corridor", "--planner", "pursuit",
                          "--episodes", "3", "--mavlink", f"udpin:127.0.0.1:{ground_port}",
                          "--json", str(out), "--quiet", "--depth", "2"])
        assert rc == 0
        res = json.loads(out.read_text())
        assert len(res["runs"][0]) == 3
        assert all(np.isfinite(res["runs"][0]))
        assert proxy.stats["dropped"] > 10 and proxy.stats["corrupted"] > 5
    finally:
        stop(heli)
        proxy.close()


@pytest.mark.slow
def test_ground_station_restart_resumes_mission(ground_port, tmp_path):
    heli = start_heli(ground_port)
    state = tmp_path / "state.json"
    cmd = [sys.executable, "-m", "ground.cli", "mission", "--scenario", "corridor",
           "--planner", "pursuit", "--episodes", "3", "--depth", "2", "--mavlink",
           f"udpin:127.0.0.1:{ground_port}", "--resume", str(state), "--json",
           str(tmp_path / "m.json"), "--quiet"]
    try:
        g = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        t0 = time.monotonic()
        while not (state.exists() and len(json.loads(state.read_text())["runs"][0]) >= 1):
            assert g.poll() is None, g.stderr.read().decode()
            assert time.monotonic() - t0 < 60, "first episode never finished"
            time.sleep(0.1)
        g.kill()  # the ground station dies mid-mission
        g.wait()
        assert len(json.loads(state.read_text())["runs"][0]) < 3
        g2 = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)
        assert g2.returncode == 0, g2.stderr
        done = json.loads(state.read_text())["runs"][0]
        assert len(done) == 3
        res = json.loads((tmp_path / "m.json").read_text())
        assert res["runs"][0] == done
    finally:
        stop(heli)


def _position(conn, timeout: float = 3.0) -> np.ndarray:
    m = conn.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=timeout)
    assert m is not None
    return np.array([m.y, m.x])


@pytest.mark.slow
def test_unsigned_commands_never_move_a_signing_vehicle(ground_port, tmp_path):
    key = bytes(range(32))
    kf = tmp_path / "key.hex"
    kf.write_text(key.hex())
    heli = start_heli(ground_port, "--signing-key-file", str(kf), speedup=4.0)
    try:
        signed = MavLink(f"udpin:127.0.0.1:{ground_port}", signing_key=key)
        assert signed.wait_vehicle(10) is not None
        signed.set_mode("GUIDED")
        assert signed.pump(5, lambda: signed.state.mode == "GUIDED")
        signed.pump(0.5)
        p0 = np.array(signed.state.local_xy)
        signed.close()

        raw = mavutil.mavlink_connection(f"udpin:127.0.0.1:{ground_port}", source_system=255,
                                         source_component=190, dialect="common")
        assert raw.wait_heartbeat(timeout=5) is not None
        far = p0 + np.array([200.0, -200.0])  # inside the geofence
        acks = []
        t_end = time.monotonic() + 3.0
        while time.monotonic() < t_end:
            raw.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            raw.mav.set_position_target_local_ned_send(
                0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0b110111111000, far[1], far[0], -50.0,
                0, 0, 0, 0, 0, 0, 0, 0)
            raw.mav.command_long_send(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0,
                                      mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, 0, 0, 0, 0, 0)
            m = raw.recv_match(type=["COMMAND_ACK"], blocking=True, timeout=0.3)
            if m is not None:
                acks.append(m.result)
        p1 = _position(raw)
        raw.close()
        assert np.linalg.norm(p1 - p0) < 1.0, "an unsigned command moved the helicopter"
        assert acks and all(r == mavlink.MAV_RESULT_DENIED for r in acks)

        # positive control: the signed ground station does move it
        signed = MavLink(f"udpin:127.0.0.1:{ground_port}", signing_key=key)
        assert signed.wait_vehicle(10) is not None
        if signed.state.mode != "GUIDED":
            signed.set_mode("GUIDED")
        for _ in range(10):
            signed.goto_local(*far, alt_m=50.0)
            signed.pump(0.2)
        assert np.linalg.norm(np.array(signed.state.local_xy) - p0) > 5.0
        signed.close()
    finally:
        stop(heli)


def test_command_without_vehicle_gives_up_clearly(ground_port):
    link = MavLink(f"udpin:127.0.0.1:{ground_port}")
    try:
        t0 = time.monotonic()
        with pytest.raises(CommandError, match="DO_SET_MODE") as exc:
            link.command_long(mavlink.MAV_CMD_DO_SET_MODE, 1.0, 4.0, retries=2,
                              timeout_s=0.2)
        assert "2" in str(exc.value)  # says how many attempts it made
        assert 0.3 < time.monotonic() - t0 < 5.0
        assert link.stats["commands_sent"] == 2
    finally:
        link.close()
