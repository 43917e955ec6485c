"""Per-datagram MAVLink parsing: :func:`kestrel.mavlink.datagram.parse_datagram` (a fresh
pymavlink parser per datagram sharing the connection's signing state) against a baseline
measured in the same run — one long-lived parser fed the same datagrams (pymavlink's own
``parse_buffer``, no per-datagram isolation). The ratio is the price of the isolation.

Datagrams: what the vehicle sends in one world step — SYSTEM_TIME, then 3 × (ADSB_VEHICLE +
CAMERA_TRACKING_GEO_STATUS) — one message per datagram, MAVLink 2, unsigned and signed.
Run: cd /work/main && .venv/bin/python benchmarks/bench_mavlink_datagram.py
"""

from __future__ import annotations

import time

from kestrel.mavlink.datagram import parse_datagram
from kestrel.mavlink.dialect import mavlink

KEY = bytes(range(32))


def _mav(key: bytes | None) -> mavlink.MAVLink:
    mav = mavlink.MAVLink(None, 1, 1)
    mav.robust_parsing = True
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
    return mav


def datagrams(key: bytes | None, steps: int) -> list[bytes]:
    tx = _mav(key)
    out = []
    nan = float("nan")
    for k in range(steps):
        out.append(bytes(tx.system_time_encode(k, 1000 * k).pack(tx)))
        for i in range(3):
            out.append(bytes(tx.adsb_vehicle_encode(
                i + 1, 423601000, -710589000, 1, 10000, 0, 0, 0, f"TGT0{i + 1}".encode(), 19,
                0, 0x1 | 0x10 | 0x8000, 0).pack(tx)))
            out.append(bytes(tx.camera_tracking_geo_status_encode(
                1, 423601000, -710589000, 10.0, 0.0, 0.0, nan, nan, nan, nan, 60.0, nan,
                nan).pack(tx)))
    return out


def run(key: bytes | None, steps: int = 2000) -> tuple[float, float, int]:
    data = datagrams(key, steps)
    rx = _mav(key)
    t0 = time.perf_counter()
    n_new = sum(len(parse_datagram(d, rx).messages) for d in data)
    t_new = (time.perf_counter() - t0) / len(data)
    base = _mav(key)
    t0 = time.perf_counter()
    n_base = sum(len(base.parse_buffer(d) or []) for d in data)
    t_base = (time.perf_counter() - t0) / len(data)
    assert n_new == n_base == len(data)
    return t_new, t_base, len(data)


def main() -> None:
    print(f"{'datagrams':>10} {'signed':>6} {'parse_datagram µs':>18} {'baseline µs':>12} "
          f"{'ratio':>6}")
    for key in (None, KEY):
        t_new, t_base, n = run(key)
        print(f"{n:>10} {key is not None!s:>6} {t_new * 1e6:>18.1f} {t_base * 1e6:>12.1f} "
              f"{t_new / t_base:>6.2f}")


if __name__ == "__main__":
    main()
