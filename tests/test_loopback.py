"""Loopback only: every socket kestrel opens is on 127.0.0.1 (read back from /proc/net), and
an address off the loopback interface is refused with one line unless
``--allow-non-loopback`` is given."""

from __future__ import annotations

import ipaddress
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from firmware_sim.heli.sim import HeliSim
from ground.link.link import MavLink
from kestrel.can.bus import BusConfigError, open_bus, remote_server_command
from kestrel.cli import InputError
from kestrel.loopback import check_host
from kestrel.mavlink.connection import check_url

BIN = Path(sys.executable).parent
LOOPBACK_HEX = "0100007F"  # 127.0.0.1 as /proc/net/{udp,tcp} print it (little-endian)
#: the all-interfaces address, which the checks must refuse (never bound here)
ANY_ADDRESS = str(ipaddress.IPv4Address(socket.INADDR_ANY))


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def sockets_of(pid: int) -> dict[str, list[tuple[str, int]]]:
    """The IPv4/IPv6 UDP and TCP sockets process ``pid`` holds: protocol → [(local address
    in /proc hex, port)] (TCP: listening sockets only)."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            link = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if link.startswith("socket:["):
            inodes.add(link[8:-1])
    out: dict[str, list[tuple[str, int]]] = {}
    for proto in ("udp", "udp6", "tcp", "tcp6"):
        rows = Path(f"/proc/net/{proto}").read_text().splitlines()[1:]
        for row in rows:
            f = row.split()
            if f[9] not in inodes or (proto.startswith("tcp") and f[3] != "0A"):  # 0A: LISTEN
                continue
            addr, port = f[1].split(":")
            out.setdefault(proto, []).append((addr, int(port, 16)))
    return out


def wait_sockets(pid: int, proto: str, timeout: float = 20.0) -> list[tuple[str, int]]:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        got = sockets_of(pid).get(proto)
        if got:
            return got
        time.sleep(0.05)
    raise AssertionError(f"process {pid} opened no {proto} socket within {timeout} s")


@pytest.mark.parametrize("url", ["udpin:0.0.0.0:14550", "udpout:192.168.1.20:14550",
                                 "tcpin::5760", "tcp:10.0.0.1:5760", "0.0.0.0:14550",
                                 "udpbcast:255.255.255.255:14550", "mcast:",
                                 "wsserver:0.0.0.0:8080"])
def test_network_urls_off_loopback_are_refused_unless_allowed(url):
    with pytest.raises(InputError, match="--allow-non-loopback"):
        check_url(url)
    check_url(url, allow_non_loopback=True)


@pytest.mark.parametrize("url", ["udpin:127.0.0.1:14550", "udpout:127.0.0.1:14550",
                                 "tcp:localhost:5760", "udp:127.0.0.2:1", "/dev/ttyUSB0",
                                 "logs/flight.tlog"])
def test_loopback_and_non_network_urls_are_accepted(url):
    check_url(url)


def test_command_lines_refuse_with_one_line_and_exit_2(capsys):
    from firmware_sim.cli import main as fsim
    from ground.cli import main as ground

    for main, argv in ((fsim, ["heli", "--scenario", "blocks", "--mavlink",
                               "udpin:0.0.0.0:14550"]),
                       (ground, ["status", "--mavlink", "udpin:0.0.0.0:14550"]),
                       (ground, ["mission", "--scenario", "blocks", "--planner", "pursuit",
                                 "--episodes", "1", "--mavlink", "udpin:0.0.0.0:14550"])):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and "--allow-non-loopback" in err, err
    # with the flag the address passes the check (nothing is bound here: tests only ever
    # bind loopback addresses)
    check_host(ANY_ADDRESS, "--mavlink", allow_non_loopback=True)
    with pytest.raises(BusConfigError, match="--allow-non-loopback"):
        open_bus("remote", "ws://0.0.0.0:54701/")
    with pytest.raises(InputError, match="--allow-non-loopback"):
        remote_server_command(54701, host=ANY_ADDRESS)


def test_vehicle_and_ground_sockets_are_bound_to_loopback():
    port = free_port()
    me = os.getpid()
    before = {a for v in sockets_of(me).values() for a in v}
    link = MavLink(f"udpin:127.0.0.1:{port}")
    sim = HeliSim("blocks", 0, f"udpout:127.0.0.1:{port}", speedup=5.0).start()
    try:
        assert link.wait_vehicle(5) is not None  # the vehicle has sent: its port is bound
        new = [a for v in sockets_of(me).values() for a in v if a not in before]
        assert (LOOPBACK_HEX, port) in new  # the ground station's udpin
        assert len(new) == 2 and all(addr == LOOPBACK_HEX for addr, _ in new), new
    finally:
        sim.stop()
        link.close()
    # the check reads the bound address itself: a socket on another loopback address
    # (tests never bind outside 127.0.0.0/8) shows as that address, not as 127.0.0.1
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as other:
        other.bind(("127.0.0.2", 0))
        assert ("0200007F", other.getsockname()[1]) in sockets_of(me)["udp"]
    with pytest.raises(InputError):
        HeliSim("blocks", 0, "udpout:10.1.2.3:14550").open()


@pytest.mark.slow
def test_heli_program_and_can_server_listen_on_loopback_only(tmp_path):
    port = free_port()
    heli = subprocess.Popen([str(BIN / "firmware-sim"), "heli", "--scenario", "blocks",
                             "--mavlink", f"udpout:127.0.0.1:{port}", "--speedup", "5", "-q"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    can_port = free_port(socket.SOCK_STREAM)
    server = subprocess.Popen(remote_server_command(can_port, "kestrel"),  # as the demo does
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        assert wait_sockets(heli.pid, "udp") == [(LOOPBACK_HEX, mine)
                                                 for _a, mine in sockets_of(heli.pid)["udp"]]
        assert wait_sockets(server.pid, "tcp") == [(LOOPBACK_HEX, can_port)]
        assert "tcp6" not in sockets_of(server.pid) and "udp6" not in sockets_of(heli.pid)
    finally:
        for p in (heli, server):
            p.terminate()
            p.wait(10)
