"""The ground link and the vehicle under link faults and attacks, in one process over
loopback: command retries equal the command frames the link lost, duplicated datagrams are
dropped (never a false episode boundary), replayed signed frames are rejected, a forged
signature cannot lock the ground station out, and a keyed ground station ignores unsigned
telemetry and counts it."""

from __future__ import annotations

import contextlib
import socket
import time
from collections.abc import Iterator

import pytest

from firmware_sim.heli.sim import HeliSim, LinkConfig, TelemetryConfig
from ground.link.link import MavLink
from kestrel.mavlink.datagram import DEDUP_AGE_S
from kestrel.mavlink.dialect import mavlink, mavutil
from kestrel.mavlink.faultproxy import FaultProfile, FaultProxy

KEY = bytes(range(32))
GUIDED, STABILIZE = 4, 0
INTERVAL = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def through_proxy(profile: FaultProfile, seed: int, speedup: float = 20.0
                  ) -> Iterator[tuple[MavLink, HeliSim, FaultProxy]]:
    """A ground link and a vehicle joined by the fault proxy (the vehicle sends each world
    step once, so every duplicate the ground drops is the network's)."""
    gport = free_udp_port()
    link = MavLink(f"udpin:127.0.0.1:{gport}")
    proxy = FaultProxy(gport, profile, seed)
    proxy.start()
    sim = HeliSim("blocks", 0, f"udpout:127.0.0.1:{proxy.vehicle_port}", speedup=speedup,
                  telemetry=TelemetryConfig(rates_hz={"HEARTBEAT": 5.0}),
                  link=LinkConfig(step_copies=1)).start()
    try:
        yield link, sim, proxy
    finally:
        sim.stop()
        proxy.stop()
        link.close()


@pytest.mark.slow
def test_command_retries_equal_the_command_frames_the_link_lost():
    with through_proxy(FaultProfile(loss=0.2), seed=11) as (link, _sim, proxy):
        assert link.wait_vehicle(10) is not None
        n = 20
        for _ in range(n):  # ATTITUDE at its default rate: harmless, acknowledged
            assert link.command_long(INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, 250_000,
                                     retries=10, timeout_s=0.5) == mavlink.MAV_RESULT_ACCEPTED
        # every try that failed lost exactly one frame: its command or its acknowledgement
        lost = (proxy.undelivered("to_vehicle", f"COMMAND_LONG/{INTERVAL}")
                + proxy.undelivered("to_ground", f"COMMAND_ACK/{INTERVAL}"))
        st = link.stats
    assert st["commands_unanswered"] == 0
    assert st["command_retries"] == lost > 0
    assert st["commands_sent"] == n + lost


def test_duplicated_datagrams_are_dropped_and_counted_never_a_false_episode_boundary():
    with through_proxy(FaultProfile(duplicate=0.3), seed=5) as (link, sim, proxy):
        assert link.wait_vehicle(10) is not None
        assert link.wait_for(lambda: link.frames_total >= 6, 10)
        proxy.stop()  # freeze the tally; let what is in flight arrive
        time.sleep(0.3)
        to_ground = proxy.totals("to_ground").get("duplicated", 0)
        to_vehicle = proxy.totals("to_vehicle").get("duplicated", 0)
        with link.lock:
            frames = list(link.frames)
        assert sim.episode == 0  # BLOCKS at speedup 20: still the first episode
    assert to_ground > 10 and link.stats["duplicates"] == to_ground
    assert sim.stats["duplicates"] == to_vehicle
    # a repeated SYSTEM_TIME means "an episode ended here": none may come from duplicates
    assert not any(f.repeat for f in frames)
    times = [f.t_ms for f in frames]
    assert times == sorted(set(times))


class _KeyedGcs:
    """A pymavlink ground station with the key, recording what it sends."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255,
                                               source_component=190, dialect="common")
        self.conn.setup_signing(KEY, sign_outgoing=True)
        self.sent: list[bytes] = []
        self.conn.mav.set_send_callback(lambda m: self.sent.append(bytes(m.get_msgbuf())))

    def wait(self, mtype: str, cond=lambda m: True, timeout: float = 5.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            m = self.conn.recv_match(type=mtype, blocking=True, timeout=0.2)
            if m is not None and cond(m):
                return m
        raise AssertionError(f"no {mtype} within {timeout} s")

    def set_mode(self, mode: int) -> int:
        self.conn.mav.command_long_send(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0,
                                        mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode,
                                        0, 0, 0, 0, 0)
        return self.wait("COMMAND_ACK",
                         lambda m: m.command == mavlink.MAV_CMD_DO_SET_MODE).result

    def raw(self, frame: bytes) -> None:
        self.conn.port.sendto(frame, next(iter(self.conn.clients)))


@pytest.fixture
def keyed_vehicle():
    port = free_udp_port()
    gcs = _KeyedGcs(port)
    sim = HeliSim("blocks", 0, f"udpout:127.0.0.1:{port}", speedup=5.0,
                  telemetry=TelemetryConfig(rates_hz={"HEARTBEAT": 10.0}),
                  link=LinkConfig(signing_key=KEY)).start()
    gcs.wait("HEARTBEAT")
    yield gcs, sim
    sim.stop()
    gcs.conn.close()


def test_replayed_signed_command_is_rejected(keyed_vehicle):
    gcs, sim = keyed_vehicle
    assert gcs.set_mode(GUIDED) == mavlink.MAV_RESULT_ACCEPTED
    guided = gcs.sent[-1]
    assert gcs.set_mode(STABILIZE) == mavlink.MAV_RESULT_ACCEPTED
    assert sim.mode_name == "STABILIZE" and sim.stats.get("rejected_badsig", 0) == 0
    time.sleep(DEDUP_AGE_S + 0.1)  # past the duplicate filter: the signature check decides
    gcs.raw(guided)  # an eavesdropper replays the genuine, validly signed GUIDED command
    ack = gcs.wait("COMMAND_ACK", lambda m: m.command == mavlink.MAV_CMD_DO_SET_MODE)
    assert ack.result == mavlink.MAV_RESULT_DENIED
    assert sim.stats["rejected_badsig"] == 1
    gcs.wait("HEARTBEAT")
    assert sim.mode_name == "STABILIZE"
    # the same frame again at once is a network duplicate: dropped before any check
    assert gcs.set_mode(GUIDED) == mavlink.MAV_RESULT_ACCEPTED
    gcs.raw(gcs.sent[-1])
    time.sleep(0.3)
    assert sim.stats["duplicates"] == 1 and sim.stats["rejected_badsig"] == 1


def test_forged_future_timestamp_cannot_lock_out_the_ground_station(keyed_vehicle):
    gcs, sim = keyed_vehicle
    forger = mavlink.MAVLink(None, 255, 190)  # our ids, a wrong key, a year ahead
    forger.signing.secret_key = bytes(32)
    forger.signing.sign_outgoing = True
    forger.signing.link_id = 0
    forger.signing.timestamp = gcs.conn.mav.signing.timestamp + 100 * 1000 * 3600 * 24 * 365
    frame = forger.command_long_encode(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0,
                                       mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED,
                                       0, 0, 0, 0, 0).pack(forger)
    gcs.raw(bytes(frame))
    ack = gcs.wait("COMMAND_ACK", lambda m: m.command == mavlink.MAV_CMD_DO_SET_MODE)
    assert ack.result == mavlink.MAV_RESULT_DENIED and sim.stats["rejected_badsig"] == 1
    # the genuine ground station's next frames are still newer than its stream's last
    assert gcs.set_mode(GUIDED) == mavlink.MAV_RESULT_ACCEPTED
    assert sim.stats["rejected_badsig"] == 1


def test_keyed_ground_station_ignores_unsigned_telemetry_and_counts_it():
    port, port2 = free_udp_port(), free_udp_port()
    link = MavLink(f"udpin:127.0.0.1:{port}", signing_key=KEY)
    signed_link = MavLink(f"udpin:127.0.0.1:{port2}", signing_key=KEY)
    rates = TelemetryConfig(rates_hz={"HEARTBEAT": 5.0})
    unsigned = HeliSim("blocks", 0, f"udpout:127.0.0.1:{port}", speedup=20.0,
                       telemetry=rates).start()
    signed = HeliSim("blocks", 0, f"udpout:127.0.0.1:{port2}", speedup=20.0, telemetry=rates,
                     link=LinkConfig(signing_key=KEY)).start()
    try:
        assert signed_link.wait_vehicle(5) is not None  # positive control: same key
        assert link.wait_vehicle(1.5) is None
        with link.lock:
            stats, state = dict(link.stats), link.state
            assert state.local_ned is None and state.sim_time_ms is None and not link.frames
        assert stats["rejected_signature"] > 20
        assert not [k for k in stats if k.startswith("rx_")]  # nothing of it was used
        assert signed_link.stats.get("rejected_signature", 0) == 0
    finally:
        unsigned.stop()
        signed.stop()
        link.close()
        signed_link.close()
