"""``ground status`` and the link's commands against a real simulated helicopter (UDP loopback)."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from firmware_sim.heli.sim import HeliSim, TelemetryConfig
from ground.link.link import CommandError, MavLink, mavlink

BIN = Path(sys.executable).parent


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def vehicle_proc():
    port = free_udp_port()
    p = subprocess.Popen([str(BIN / "firmware-sim"), "heli", "--scenario", "blocks",
                          "--mavlink", f"udpout:127.0.0.1:{port}", "--speedup", "5", "-q"],
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    yield port
    p.terminate()
    p.wait(10)


def status(*args: str, timeout: float = 30) -> subprocess.CompletedProcess:
    return subprocess.run([str(BIN / "ground"), "status", *args], capture_output=True,
                          text=True, timeout=timeout)


@pytest.mark.slow
def test_status_against_running_vehicle(vehicle_proc):
    url = f"udpin:127.0.0.1:{vehicle_proc}"
    r = status("--mavlink", url, "--timeout", "10")
    assert r.returncode == 0, r.stderr
    out = r.stdout
    assert "mode STABILIZE, armed" in out
    assert "position local NED: N" in out and "D -50.0 m" in out
    assert "lat 42.36" in out and "lon -71.0" in out
    assert "battery: 100%, 16.80 V" in out
    assert "targets in view: 3" in out  # BLOCKS: the three targets start in view
    r = status("--mavlink", url, "--timeout", "10", "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["mode"] == "STABILIZE"  # how it starts; ground status commands no mode
    assert d["armed"] is True and d["battery_remaining_pct"] == 100
    n, e, down = d["local_ned_m"]
    assert d["world_xy_m"] == pytest.approx([e, n]) and down == pytest.approx(-50.0)
    assert all(t["callsign"].startswith("TGT") and len(t["xy_m"]) == 2 for t in d["targets"])
    assert "last_statustext" in d  # texts are events: none may have come since we listened


def test_status_without_vehicle_exits_1_and_bad_usage_2(tmp_path, capsys):
    from ground.cli import main  # the console script's entry point, in-process

    t0 = time.monotonic()
    rc = main(["status", "--mavlink", f"udpin:127.0.0.1:{free_udp_port()}", "--timeout", "0.5"])
    err = capsys.readouterr().err
    assert rc == 1
    assert len(err.strip().splitlines()) == 1 and "no vehicle" in err
    assert time.monotonic() - t0 < 5
    key = tmp_path / "short.key"
    key.write_text("abcd")
    for bad in (["--timeout", "-1"], ["--timeout", "abc"],
                ["--signing-key-file", str(tmp_path / "missing")],
                ["--signing-key-file", str(key)], ["--mavlink", "nonsense:xyz"]):
        try:
            rc = main(["status", *bad])
        except SystemExit as exc:  # argparse usage errors
            rc = exc.code
        err = capsys.readouterr().err
        assert rc == 2, (bad, err)
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_commands_get_acks_and_give_up_clearly():
    port = free_udp_port()
    link = MavLink(f"udpin:127.0.0.1:{port}")
    sim = HeliSim("blocks", 0, f"udpout:127.0.0.1:{port}", speedup=20.0,
                  telemetry=TelemetryConfig(rates_hz={"HEARTBEAT": 5.0})).start()
    try:
        assert link.wait_vehicle(5) is not None
        assert link.command_long(mavlink.MAV_CMD_GET_HOME_POSITION) == \
            mavlink.MAV_RESULT_ACCEPTED
        link.set_mode("GUIDED")
        assert link.wait_for(lambda: sim.mode_name == "GUIDED", 2)
        link.set_mode("STABILIZE", via="set_mode")  # SET_MODE message, acked as ArduPilot
        assert link.wait_for(lambda: sim.mode_name == "STABILIZE", 2)
        # a truthful refusal is an answer, not a retry
        assert link.command_long(mavlink.MAV_CMD_DO_FENCE_ENABLE, 1) == \
            mavlink.MAV_RESULT_UNSUPPORTED
        with pytest.raises(CommandError, match="MAV_RESULT_DENIED"):
            link.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, require_accepted=True)
        # the vehicle's heartbeat says GUIDED once we set it
        link.set_mode("GUIDED")
        assert link.wait_for(lambda: link.state.mode == "GUIDED" and
                             sim.snapshot()["mode"] == "GUIDED", 2)
        # our heartbeats count as a live ground station
        assert link.wait_for(lambda: sim.gcs_last_hb is not None, 3)
        assert link.stats["commands_unanswered"] == 0
    finally:
        sim.stop()
    sim.join(5)
    # vehicle gone: bounded retries, then a clear error naming the command
    t0 = time.monotonic()
    with pytest.raises(CommandError, match="MAV_CMD_GET_HOME_POSITION: no COMMAND_ACK after 3"):
        link.command_long(mavlink.MAV_CMD_GET_HOME_POSITION, retries=3, timeout_s=0.2)
    assert time.monotonic() - t0 < 2
    link.close()
