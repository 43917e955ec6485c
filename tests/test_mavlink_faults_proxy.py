"""The seeded fault proxy itself: each fault does what it says, at the rate it says, and the
same seed gives the same faults."""

from __future__ import annotations

import socket

import pytest

from kestrel.cli import InputError
from kestrel.mavlink.dialect import mavlink
from kestrel.mavlink.faultproxy import FaultProfile, FaultProxy, frame_kind

N = 400


def _relay(profile: FaultProfile, seed: int, n: int = N) -> tuple[list[int], FaultProxy]:
    """Send datagrams 0..n-1 vehicle → ground through the proxy; the indices received."""
    ground = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ground.bind(("127.0.0.1", 0))
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vehicle.bind(("127.0.0.1", 0))
    got: list[int] = []

    def drain(wait_s: float) -> None:
        ground.settimeout(wait_s)
        try:
            while True:
                data = ground.recv(100)
                got.append(int.from_bytes(data[:4], "little") if data[:4] * 4 == data else -1)
        except TimeoutError:
            pass

    with FaultProxy(ground.getsockname()[1], profile, seed) as proxy:
        for i in range(n):
            vehicle.sendto(i.to_bytes(4, "little") * 4, ("127.0.0.1", proxy.vehicle_port))
            if i % 10 == 9:  # no socket buffer overflows: only the proxy loses datagrams
                drain(0.002)
        drain(0.3)
    ground.close()
    vehicle.close()
    return got, proxy


def test_no_faults_relays_everything_in_order_on_loopback():
    got, proxy = _relay(FaultProfile(), 0)
    assert got == list(range(N))
    assert proxy.totals() == {"relayed": N}
    assert proxy.vside.family == socket.AF_INET


def test_loss_is_seeded_and_at_its_rate():
    a, pa = _relay(FaultProfile(loss=0.2), 3)
    b, _ = _relay(FaultProfile(loss=0.2), 3)
    c, _ = _relay(FaultProfile(loss=0.2), 4)
    assert a == b != c  # same seed, same losses
    lost = N - len(a)
    assert lost == pa.totals()["dropped"]
    assert 0.14 * N < lost < 0.26 * N  # binomial(400, 0.2): ±3.7 sd
    assert a == sorted(a)


def test_bursts_are_long_and_their_share_as_stated():
    p = FaultProfile(burst_enter=0.05, burst_exit=0.25)
    got, _ = _relay(p, 1, n=2000)
    missing = sorted(set(range(2000)) - set(got))
    runs, start = [], None
    for i, j in zip(missing, [*missing[1:], None], strict=True):
        start = i if start is None else start
        if j != i + 1:
            runs.append(i - start + 1)
            start = None
    assert abs(len(missing) / 2000 - p.mean_loss) < 0.06  # 1/6 in the long run
    assert 2.5 < sum(runs) / len(runs) < 6.0  # mean burst 1/0.25 = 4 datagrams
    # independent loss at the same rate has mean runs of 1/(1-0.17) = 1.2
    got_iid, _ = _relay(FaultProfile(loss=p.mean_loss), 1, n=2000)
    miss_iid = sorted(set(range(2000)) - set(got_iid))
    n_runs_iid = 1 + sum(1 for i, j in zip(miss_iid, miss_iid[1:], strict=False) if j != i + 1)
    assert len(miss_iid) / n_runs_iid < 1.6


def test_duplication_reordering_and_corruption():
    got, proxy = _relay(FaultProfile(duplicate=0.2), 5)
    dups = proxy.totals()["duplicated"]
    assert len(got) == N + dups and sorted(set(got)) == list(range(N)) and dups > 40
    got, proxy = _relay(FaultProfile(reorder=0.2), 5)
    late = proxy.totals()["reordered"]
    assert sorted(got) == list(range(N)) and got != list(range(N)) and late > 40
    inversions = sum(1 for i, j in zip(got, got[1:], strict=False) if j < i)
    assert 0.9 * late <= inversions <= late  # a held one with no successor goes out in order
    got, proxy = _relay(FaultProfile(corrupt=0.2), 5)
    assert len(got) == N and got.count(-1) == proxy.totals()["corrupted"] > 40


def test_frame_kind_reads_commands_and_acks():
    mav = mavlink.MAVLink(None, 255, 190)
    cl = bytes(mav.command_long_encode(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 4, 0, 0, 0,
                                       0, 0).pack(mav))
    ack = bytes(mav.command_ack_encode(mavlink.MAV_CMD_DO_SET_MODE, 0).pack(mav))
    assert frame_kind(cl) == ("COMMAND_LONG", mavlink.MAV_CMD_DO_SET_MODE)
    assert frame_kind(ack) == ("COMMAND_ACK", mavlink.MAV_CMD_DO_SET_MODE)
    assert frame_kind(b"junk") == ("?", None)


def test_bad_profiles_are_one_line_errors():
    for bad in ({"loss": 1.5}, {"reorder": -0.1}, {"hold_s": 0.0},
                {"burst_enter": 0.1, "burst_exit": 0.0}):
        with pytest.raises(InputError):
            FaultProfile(**bad)
