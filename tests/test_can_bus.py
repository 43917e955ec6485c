"""The one bus factory (kestrel.can.bus): configuration sources and back-ends."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time

import can
import pytest

from kestrel.can import BusConfigError, FrameCodec, open_bus, socketcan_available
from kestrel.can.bus import resolve_config


def test_default_is_the_virtual_bus(monkeypatch, tmp_path):
    monkeypatch.delenv("CAN_INTERFACE", raising=False)
    monkeypatch.delenv("CAN_CHANNEL", raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))  # no ~/.canrc
    monkeypatch.chdir(tmp_path)
    cfg = resolve_config()
    assert cfg["interface"] == "virtual" and cfg["channel"] == "kestrel"


def test_python_can_environment_configuration_is_honoured(monkeypatch, tmp_path):
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "bench7")
    assert resolve_config()["channel"] == "bench7"
    # explicit flags win over the environment
    assert resolve_config(channel="other")["channel"] == "other"


def test_python_can_config_file_is_honoured(monkeypatch, tmp_path):
    monkeypatch.delenv("CAN_INTERFACE", raising=False)
    monkeypatch.delenv("CAN_CHANNEL", raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    (tmp_path / ".canrc").write_text("[default]\ninterface = virtual\nchannel = fromfile\n")
    assert resolve_config()["channel"] == "fromfile"


def test_two_virtual_buses_on_one_channel_exchange_frames():
    codec = FrameCodec()
    with open_bus("virtual", "t-exchange") as a, open_bus("virtual", "t-exchange") as b:
        a.send(codec.encode("MonitorHeartbeat", {"PacksTracked": 1, "State": 1,
                                                  "BadFrames": 0, "Uptime": 5}, timestamp=5.0))
        msg = b.recv(timeout=1.0)
    assert msg is not None and msg.timestamp == 5.0  # simulated time preserved
    assert FrameCodec().decode(msg).name == "MonitorHeartbeat"


@pytest.mark.parametrize("bad", ["udp_multicast", "no-such-interface"])
def test_refused_or_unknown_interfaces_give_one_line_errors(bad):
    with pytest.raises(BusConfigError) as exc:
        open_bus(bad, "x")
    assert "\n" not in str(exc.value)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_remote_bus_across_processes():
    """python-can-remote on loopback: a frame sent by a child process reaches us."""
    port = _free_port()
    server = subprocess.Popen(
        [sys.executable, "-m", "can_remote", "-i", "virtual", "-c", "0", "-H", "127.0.0.1",
         "-p", str(port)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        url = f"ws://127.0.0.1:{port}/"
        deadline = time.monotonic() + 15
        while True:
            try:
                rx = open_bus("remote", url)
                break
            except BusConfigError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)
        with rx:
            code = (
                "from kestrel.can import open_bus, FrameCodec\n"
                f"b = open_bus('remote', {url!r})\n"
                "b.send(FrameCodec().encode('PackTelemetry', {'PackId': 9, 'Phase': 1, "
                "'Voltage': 15.0, 'Temperature': 25.0, 'Current': 2.0}))\n"
                "b.shutdown()\n"
            )
            subprocess.run([sys.executable, "-c", code], check=True, timeout=30)
            msg = None
            deadline = time.monotonic() + 10
            while msg is None and time.monotonic() < deadline:
                msg = rx.recv(timeout=0.5)
        assert msg is not None
        frame = FrameCodec().decode(msg)
        assert frame is not None and frame.signals["PackId"] == 9
    finally:
        server.terminate()
        server.wait(timeout=10)


def test_socketcan_vcan0():
    ok, why = socketcan_available()
    if not ok:
        pytest.skip(f"SocketCAN not testable here: {why}")
    if not os.path.exists("/sys/class/net/vcan0"):
        pytest.skip("SocketCAN available but no vcan0 (modprobe vcan; ip link add dev vcan0 "
                    "type vcan; ip link set up vcan0)")
    with open_bus("socketcan", "vcan0") as a, open_bus("socketcan", "vcan0") as b:
        a.send(can.Message(arbitration_id=0x18FF50E5, data=bytes(8), is_extended_id=True))
        assert b.recv(timeout=1.0) is not None


def test_socketcan_refused_with_reason_when_the_kernel_lacks_it():
    ok, why = socketcan_available()
    if ok:
        pytest.skip("this kernel has AF_CAN; the refusal path is not reachable")
    with pytest.raises(BusConfigError, match="socketcan unavailable"):
        open_bus("socketcan", "vcan0")
