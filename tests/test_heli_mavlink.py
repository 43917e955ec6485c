"""The helicopter's MAVLink 2 endpoint, driven by a pymavlink client over loopback UDP."""

from __future__ import annotations

import math
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

from firmware_sim.heli.sim import (  # noqa: E402
    FlightConfig,
    HeliSim,
    LinkConfig,
    TelemetryConfig,
    WorldConfig,
)
from kestrel.cli import InputError  # noqa: E402
from kestrel.mavlink.signing import read_signing_key as load_signing_key  # noqa: E402
from kestrel.mavlink.targets import icao_for  # noqa: E402

M = mavutil.mavlink
VENV_BIN = Path(sys.executable).parent
KEY = bytes(range(32))


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Link:
    """A test ground station: listens where the vehicle sends."""

    def __init__(self, port: int, key: bytes | None = None, sysid: int = 255) -> None:
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=sysid,
                                               source_component=190, dialect="common")
        if key is not None:
            self.conn.setup_signing(key, sign_outgoing=True)
        self.mav = self.conn.mav

    def wait(self, mtype: str, timeout: float = 5.0, cond=None):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            m = self.conn.recv_match(type=mtype, blocking=True, timeout=0.2)
            if m is not None and (cond is None or cond(m)):
                return m
        raise AssertionError(f"no {mtype} within {timeout}s")

    def gcs_heartbeat(self) -> None:
        self.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def command(self, cmd: int, *p: float) -> int:
        params = list(p) + [0.0] * (7 - len(p))
        self.mav.command_long_send(1, 1, cmd, 0, *params)
        return self.wait("COMMAND_ACK", cond=lambda m: m.command == cmd).result

    def position(self) -> tuple[float, float, float]:
        m = self.wait("LOCAL_POSITION_NED")
        return m.x, m.y, m.z

    def close(self) -> None:
        self.conn.close()


@pytest.fixture
def sim_link(request):
    kw = getattr(request, "param", {})
    port = free_udp_port()
    link = Link(port, key=kw.pop("client_key", None))
    # faster status messages than the 1 Hz defaults keep the tests short
    rates = kw.pop("rates_hz", {"HEARTBEAT": 5.0, "SYS_STATUS": 5.0, "BATTERY_STATUS": 5.0})
    sim = HeliSim(kw.pop("scenario", "blocks"), 0, f"udpout:127.0.0.1:{port}",
                  speedup=kw.pop("speedup", 20.0), telemetry=TelemetryConfig(rates_hz=rates),
                  flight=FlightConfig(**kw.pop("flight", {})),
                  link=LinkConfig(**kw.pop("link", {}))).start()
    link.wait("HEARTBEAT")
    yield sim, link
    sim.stop()
    link.close()


def set_guided(link: Link) -> None:
    assert link.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4) == 0
    link.wait("HEARTBEAT", cond=lambda m: m.custom_mode == 4)


@pytest.mark.parametrize("sim_link", [{"rates_hz": {}}], indirect=True)
def test_heartbeat_and_status_fields(sim_link):
    sim, link = sim_link
    assert sim.rates_hz["HEARTBEAT"] == 1.0  # default rate
    hb = link.wait("HEARTBEAT")
    assert hb.type == M.MAV_TYPE_HELICOPTER and hb.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert hb.custom_mode == 0
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED  # starts airborne, armed
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
    assert hb.get_msgbuf()[0] == 0xFD  # MAVLink 2 frame
    ss = link.wait("SYS_STATUS")
    fence = M.MAV_SYS_STATUS_GEOFENCE
    assert ss.onboard_control_sensors_present & fence
    assert ss.onboard_control_sensors_enabled & fence
    assert ss.onboard_control_sensors_health & fence
    gp = link.wait("GLOBAL_POSITION_INT")
    assert gp.lat == pytest.approx(42.3601e7, abs=2e5) and gp.relative_alt == 50000
    assert link.command(M.MAV_CMD_GET_HOME_POSITION) == M.MAV_RESULT_ACCEPTED
    home = link.wait("HOME_POSITION")
    assert home.x == pytest.approx(link.position()[0], abs=1e-3)
    link.wait("ATTITUDE")
    assert link.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN) == 0
    origin = link.wait("GPS_GLOBAL_ORIGIN")
    assert origin.latitude == round(sim.origin.lat_deg * 1e7)


def test_battery_state_from_outside(sim_link):
    sim, link = sim_link
    sim.set_battery(37.0, 15.2, "Pack P3 replacement due")
    txt = link.wait("STATUSTEXT", cond=lambda m: "replacement" in m.text)
    assert txt.severity == M.MAV_SEVERITY_WARNING
    bs = link.wait("BATTERY_STATUS", cond=lambda m: m.battery_remaining == 37)
    assert bs.voltages[0] == 15200 and bs.charge_state == M.MAV_BATTERY_CHARGE_STATE_LOW
    ss = link.wait("SYS_STATUS", cond=lambda m: m.battery_remaining == 37)
    assert not ss.onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_BATTERY
    with pytest.raises(ValueError):
        sim.set_battery(140.0)


def test_mode_changes_and_ack_results(sim_link):
    sim, link = sim_link
    set_guided(link)
    # SET_MODE message (older ground stations) is acknowledged like ArduPilot does
    link.mav.set_mode_send(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0)
    ack = link.wait("COMMAND_ACK", cond=lambda m: m.command == M.MAVLINK_MSG_ID_SET_MODE)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    link.wait("HEARTBEAT", cond=lambda m: m.custom_mode == 0)
    flag = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert link.command(M.MAV_CMD_DO_SET_MODE, flag, 5) == M.MAV_RESULT_UNSUPPORTED  # LOITER
    assert link.command(M.MAV_CMD_DO_SET_MODE, flag, 99) == M.MAV_RESULT_DENIED
    # disarming in flight is refused; an unknown command is unsupported
    assert link.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_DENIED
    assert link.command(M.MAV_CMD_DO_FENCE_ENABLE, 1) == M.MAV_RESULT_UNSUPPORTED
    # takeoff while flying fails
    set_guided(link)
    assert link.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 20) == M.MAV_RESULT_FAILED
    assert link.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION) == 0
    link.wait("HOME_POSITION")
    assert link.command(M.MAV_CMD_REQUEST_MESSAGE, 9999) == M.MAV_RESULT_UNSUPPORTED
    assert link.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, -1) == 0
    assert sim.rates_hz["ATTITUDE"] == 0.0


@pytest.mark.parametrize("sim_link", [{"flight": {"airborne": False}}], indirect=True)
def test_landed_arm_takeoff_land(sim_link):
    sim, link = sim_link
    assert link.position()[2] == pytest.approx(0.0)
    assert link.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10) == M.MAV_RESULT_FAILED
    set_guided(link)
    assert link.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    link.wait("HEARTBEAT", cond=lambda m: m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
    assert link.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10) == M.MAV_RESULT_ACCEPTED
    link.wait("LOCAL_POSITION_NED", cond=lambda m: m.z < -9.9, timeout=8)
    assert link.command(M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED
    hb = link.wait("HEARTBEAT", timeout=15,
                   cond=lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
    assert hb.custom_mode == 9


def test_position_targets_move_the_helicopter(sim_link):
    sim, link = sim_link
    n0, e0, d0 = link.position()
    # not in GUIDED: ignored
    link.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000,
                                                n0 + 200, e0, d0, 0, 0, 0, 0, 0, 0, 0, 0)
    time.sleep(0.5)
    assert abs(link.position()[0] - n0) < 1.0
    set_guided(link)
    link.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000,
                                                n0 - 100, e0 - 60, -30, 0, 0, 0, 0, 0, 0, 0, 0)
    m = link.wait("LOCAL_POSITION_NED", timeout=8,
                  cond=lambda m: abs(m.x - (n0 - 100)) < 0.5 and abs(m.y - (e0 - 60)) < 0.5
                  and abs(m.z + 30) < 0.5)
    assert m is not None
    # BODY_NED (MAVProxy `position`): offset from here, rotated by heading
    hdg = math.radians(link.wait("GLOBAL_POSITION_INT").hdg / 100)
    n1, e1, _ = link.position()
    link.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_BODY_NED, 3576,
                                                50, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    tn, te = n1 + 50 * math.cos(hdg), e1 + 50 * math.sin(hdg)
    link.wait("LOCAL_POSITION_NED", timeout=8,
              cond=lambda m: abs(m.x - tn) < 0.5 and abs(m.y - te) < 0.5)
    # outside the geofence: rejected
    link.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000,
                                                1e6, 0, -30, 0, 0, 0, 0, 0, 0, 0, 0)
    time.sleep(0.3)
    assert sim.stats["setpoint_rejected"] >= 1


def test_reposition_and_guided_mission_item(sim_link):
    sim, link = sim_link
    gp = link.wait("GLOBAL_POSITION_INT")
    lat, lon = gp.lat + 5000, gp.lon - 5000  # ~55 m north, ~41 m west
    frame = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    # STABILIZE without the change-mode flag: failed
    link.mav.command_int_send(1, 1, frame, M.MAV_CMD_DO_REPOSITION, 0, 0, -1, 0, 0, 0,
                              lat, lon, 40)
    assert link.wait("COMMAND_ACK").result == M.MAV_RESULT_FAILED
    link.mav.command_int_send(1, 1, frame, M.MAV_CMD_DO_REPOSITION, 0, 0, -1,
                              M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0, 0, lat, lon, 40)
    assert link.wait("COMMAND_ACK").result == M.MAV_RESULT_ACCEPTED
    link.wait("GLOBAL_POSITION_INT", timeout=8,
              cond=lambda m: abs(m.lat - lat) < 20 and abs(m.lon - lon) < 20
              and abs(m.relative_alt - 40000) < 300)
    # MISSION_ITEM_INT current=2: guided "fly to here" (MAVProxy `guided`, map "fly to")
    link.mav.mission_item_int_send(1, 1, 0, frame, M.MAV_CMD_NAV_WAYPOINT, 2, 0, 0, 0, 0, 0,
                                   gp.lat, gp.lon, 40)
    assert link.wait("MISSION_ACK").type == M.MAV_MISSION_ACCEPTED
    link.wait("GLOBAL_POSITION_INT", timeout=8,
              cond=lambda m: abs(m.lat - gp.lat) < 20 and abs(m.lon - gp.lon) < 20)
    link.mav.mission_request_list_send(1, 1)
    assert link.wait("MISSION_COUNT").count == 0


def test_params_and_ftp_nak(sim_link):
    sim, link = sim_link
    link.mav.param_request_list_send(1, 1)
    seen = {}
    while len(seen) < 8:
        m = link.wait("PARAM_VALUE")
        seen[m.param_id] = m.param_value
        assert m.param_count == 8
    assert {"WPNAV_SPEED", "FS_GCS_TIMEOUT", "RTL_ALT", "SYSID_THISMAV"} <= set(seen)
    link.mav.param_set_send(1, 1, b"WPNAV_SPEED", 1234.0, M.MAV_PARAM_TYPE_REAL32)
    m = link.wait("PARAM_VALUE", cond=lambda m: m.param_id == "WPNAV_SPEED")
    assert m.param_value == pytest.approx(1234.0)
    assert sim.vehicle.heli.speed_ms == pytest.approx(12.34)
    link.mav.param_set_send(1, 1, b"FS_GCS_TIMEOUT", 1e6, M.MAV_PARAM_TYPE_REAL32)
    m = link.wait("PARAM_VALUE", cond=lambda m: m.param_id == "FS_GCS_TIMEOUT")
    assert m.param_value == pytest.approx(seen["FS_GCS_TIMEOUT"])  # out of range: unchanged
    link.mav.param_request_read_send(1, 1, b"RTL_ALT", -1)
    assert link.wait("PARAM_VALUE", cond=lambda m: m.param_id == "RTL_ALT").param_value == 3000
    # MAVFTP: OpenFileRO of @PARAM/param.pck → NAK with the request's opcode
    payload = bytearray(251)
    payload[0:2] = (7).to_bytes(2, "little")
    payload[3] = 4  # OpenFileRO
    name = b"@PARAM/param.pck"
    payload[4] = len(name)
    payload[12:12 + len(name)] = name
    link.mav.file_transfer_protocol_send(0, 1, 1, list(payload))
    reply = bytes(link.wait("FILE_TRANSFER_PROTOCOL").payload)
    assert int.from_bytes(reply[0:2], "little") == 8
    assert reply[3] == 129 and reply[5] == 4 and reply[4] == 1 and reply[12] != 0


@pytest.mark.parametrize("sim_link", [{"flight": {"gcs_timeout_s": 2.0, "failsafe_hover_s": 0.5}}],
                         indirect=True)
def test_failsafe_hover_then_rtl(sim_link):
    sim, link = sim_link
    link.gcs_heartbeat()
    set_guided(link)
    n0, e0, _ = link.position()
    link.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000,
                                                n0 - 300, e0 - 300, -50, 0, 0, 0, 0, 0, 0, 0,
                                                0)
    # no more heartbeats: failsafe hover, then RTL
    txt = link.wait("STATUSTEXT", timeout=5, cond=lambda m: "hovering" in m.text)
    assert txt.severity == M.MAV_SEVERITY_CRITICAL
    link.wait("STATUSTEXT", timeout=3, cond=lambda m: "RTL" in m.text)
    link.wait("HEARTBEAT", cond=lambda m: m.custom_mode == 6)
    assert sim.failsafe_stage == "rtl"


@pytest.mark.parametrize("sim_link", [{"link": {"signing_key": KEY}}], indirect=True)
def test_signing_rejects_unsigned_and_badly_signed(sim_link, tmp_path):
    sim, link = sim_link  # the test link does not sign
    hb = link.wait("HEARTBEAT")
    assert hb.get_msgbuf()[2] & M.MAVLINK_IFLAG_SIGNED  # vehicle signs its messages
    n0, e0, _ = link.position()
    link.gcs_heartbeat()
    assert link.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4) == \
        M.MAV_RESULT_DENIED
    link.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000,
                                                n0 + 200, e0, -50, 0, 0, 0, 0, 0, 0, 0, 0)
    time.sleep(0.5)
    assert link.wait("HEARTBEAT").custom_mode == 0
    n1, e1, _ = link.position()
    assert abs(n1 - n0) < 1e-3 and abs(e1 - e0) < 1e-3  # never moved
    assert sim.stats["rejected_unsigned"] >= 3
    assert sim.gcs_last_hb is None  # an unsigned heartbeat is no live ground station
    # wrong key: counted as bad signature
    link.conn.setup_signing(bytes(32), sign_outgoing=True,
                            allow_unsigned_callback=lambda *_: True)  # still reads replies
    assert link.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4) == \
        M.MAV_RESULT_DENIED
    assert sim.stats["rejected_badsig"] >= 1
    # right key: accepted
    link.conn.setup_signing(KEY, sign_outgoing=True)
    link.gcs_heartbeat()
    assert link.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4) == \
        M.MAV_RESULT_ACCEPTED
    assert sim.gcs_last_hb is not None


def test_signing_key_file_formats(tmp_path):
    (tmp_path / "hex").write_text(KEY.hex() + "\n")
    (tmp_path / "raw").write_bytes(KEY)
    (tmp_path / "bad").write_text("short")
    assert load_signing_key(tmp_path / "hex") == KEY
    assert load_signing_key(tmp_path / "raw") == KEY
    with pytest.raises(InputError):
        load_signing_key(tmp_path / "bad")


def test_targets_reported_and_garbage_survived(sim_link):
    sim, link = sim_link  # blocks: agent starts with all three targets in view
    adsb = link.wait("ADSB_VEHICLE")
    assert adsb.emitter_type == M.ADSB_EMITTER_TYPE_POINT_OBSTACLE
    assert adsb.callsign.startswith("TGT")
    assert adsb.ICAO_address == icao_for(sim.world.track_ids[int(adsb.callsign[3:]) - 1])
    cam = link.wait("CAMERA_TRACKING_GEO_STATUS")
    assert cam.tracking_status == M.CAMERA_TRACKING_STATUS_FLAGS_ACTIVE
    assert math.isnan(cam.vel_n)  # the camera measures position only
    x, y = sim.origin.to_local(cam.lat / 1e7, cam.lon / 1e7)
    truth = sim.world.positions[:, :, :]  # the reported point lies on a true path
    d = ((truth[..., 0] - x) ** 2 + (truth[..., 1] - y) ** 2) ** 0.5
    assert d.min() < 0.1
    # garbage and corrupted frames to the vehicle's port are counted, never fatal
    addr = next(iter(link.conn.clients))
    good = link.mav.command_long_encode(1, 1, M.MAV_CMD_GET_HOME_POSITION, 0, 0, 0, 0, 0, 0,
                                        0, 0).pack(link.mav)
    bad = bytearray(good)
    bad[-3] ^= 0x55
    for pkt in (b"\xfd\x09garbage" * 5, bytes(bad), b"\x00" * 40, bytes(range(256))):
        link.conn.port.sendto(pkt, addr)
    time.sleep(0.3)
    assert sim.stats["bad_packets"] >= 1
    assert sim.running
    assert link.command(M.MAV_CMD_GET_HOME_POSITION) == M.MAV_RESULT_ACCEPTED


def test_tlog_readable_by_mavlogdump(tmp_path):
    port = free_udp_port()
    link = Link(port)
    tlog = tmp_path / "heli.tlog"
    sim = HeliSim("corridor", 0, f"udpout:127.0.0.1:{port}", speedup=20.0,
                  link=LinkConfig(tlog=tlog)).start()
    link.wait("HEARTBEAT")
    link.gcs_heartbeat()
    set_guided(link)
    sim.stop()
    link.close()
    out = subprocess.run([str(VENV_BIN / "mavlogdump.py"), "--types",
                          "HEARTBEAT,COMMAND_LONG,COMMAND_ACK", str(tlog)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "HEARTBEAT" in out.stdout and "COMMAND_ACK" in out.stdout
    assert "COMMAND_LONG" in out.stdout  # the ground station's side is recorded too


def test_episodes_and_duration_limits():
    port = free_udp_port()
    link = Link(port)
    sim = HeliSim("corridor", 3, f"udpout:127.0.0.1:{port}", speedup=200.0,
                  world=WorldConfig(episodes=2))
    t0 = time.monotonic()
    sim.start()
    sim.join(20)
    assert not sim.running and time.monotonic() - t0 < 20
    assert len(sim.episode_rewards) == 2
    texts = []
    while (m := link.conn.recv_match(type="STATUSTEXT", blocking=True, timeout=0.2)):
        texts.append(m.text)
    assert any(t.startswith("EPISODE 1 end") for t in texts)
    link.close()
    with pytest.raises(InputError):
        HeliSim("corridor", 0, "udpout:127.0.0.1:1", speedup=0)


def test_battery_file_from_another_process(tmp_path):
    port = free_udp_port()
    link = Link(port)
    bf = tmp_path / "battery.json"
    sim = HeliSim("blocks", 0, f"udpout:127.0.0.1:{port}", speedup=20.0,
                  telemetry=TelemetryConfig(rates_hz={"BATTERY_STATUS": 5.0},
                                            battery_file=bf)).start()
    try:
        link.wait("HEARTBEAT")
        bf.write_text("{not json")
        time.sleep(1.3)
        assert sim.stats["battery_file_errors"] == 1 and sim.running
        tmp = tmp_path / "battery.tmp"
        tmp.write_text('{"remaining_pct": 12, "voltage": 14.1, "warning": "P2 replace now"}')
        os.replace(tmp, bf)
        link.wait("STATUSTEXT", cond=lambda m: "P2 replace now" in m.text)
        bs = link.wait("BATTERY_STATUS", cond=lambda m: m.battery_remaining == 12)
        assert bs.voltages[0] == 14100
    finally:
        sim.stop()
        link.close()


def test_replayed_tracks_world_steps_report_time(tmp_path):
    f = tmp_path / "trips.csv"
    rows = ["track_id,t_s,x_m,y_m"]
    for k in range(3):
        rows += [f"v{k},{30 * i},{i * 100.0},{k * 200.0}" for i in range(12)]
    f.write_text("\n".join(rows) + "\n")
    port = free_udp_port()
    link = Link(port)
    sim = HeliSim(f"tracks:{f}", 0, f"udpout:127.0.0.1:{port}", speedup=50.0).start()
    try:
        st = link.wait("SYSTEM_TIME", cond=lambda m: m.time_boot_ms > 0)
        assert st.time_boot_ms % 30000 == 0  # sent on the 30 s world-step grid
        adsb = link.wait("ADSB_VEHICLE")
        assert adsb.callsign in ("TGT01", "TGT02", "TGT03")
    finally:
        sim.stop()
        link.close()


def test_each_world_step_is_one_datagram_with_its_events_and_closing_position():
    from kestrel.mavlink.datagram import parse_datagram
    from kestrel.mavlink.dialect import mavlink as dialect

    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(2.0)
    sim = HeliSim("blocks", 0, f"udpout:127.0.0.1:{rx.getsockname()[1]}", speedup=50.0).start()
    steps, raw = [], []
    try:
        while len(raw) < 12:
            data = rx.recv(65535)
            msgs = parse_datagram(data, dialect.MAVLink(None, 255, 190)).messages
            if msgs and msgs[0].get_type() == "SYSTEM_TIME":
                raw.append(data)
                if raw.count(data) == 1:
                    steps.append(msgs)
    finally:
        sim.stop()
        rx.close()
    # every step datagram is sent STEP_COPIES times, the very same bytes, before the next step
    # (a receiver drops the copies)
    from firmware_sim.heli.config import STEP_COPIES
    assert STEP_COPIES == 3
    assert raw[0::3] == raw[1::3] == raw[2::3] and len(set(raw)) == 4
    first, later = steps[0], steps[1:]
    types = [m.get_type() for m in first]
    # the episode's first step: alerts none (BLOCKS), three targets in view, its announcements
    assert types[:7] == ["SYSTEM_TIME"] + ["ADSB_VEHICLE", "CAMERA_TRACKING_GEO_STATUS"] * 3
    texts = [m.text for m in first if m.get_type() == "STATUSTEXT"]
    assert texts[0] == "EPISODE 0 start (3 targets)" and texts[1].startswith("ROSTER 0 ")
    assert types[-1] == "GLOBAL_POSITION_INT"
    for msgs in later:  # every later step closes with the helicopter's position at the step
        assert msgs[-1].get_type() == "LOCAL_POSITION_NED"
        assert msgs[-1].time_boot_ms == msgs[0].time_boot_ms
        assert {m.get_type() for m in msgs[1:-1]} <= {"ADSB_VEHICLE", "CAMERA_TRACKING_GEO_STATUS",
                                                    "STATUSTEXT"}
