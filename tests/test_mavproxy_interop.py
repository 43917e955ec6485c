"""A real ground station attaches: MAVProxy drives ``firmware-sim heli``.

Starts ``firmware-sim heli`` and ``mavproxy.py --master=udpin:127.0.0.1:<port> --no-state``
(HOME in a temp folder), feeds commands on stdin once MAVProxy has detected the vehicle, and
checks: vehicle detected, GUIDED shown after ``mode GUIDED``, and ``position 120 0 0`` (MAVProxy
sends SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_BODY_NED, type_mask 3576) moves the
helicopter — observed independently through MAVProxy's ``--out`` forwarding by a pymavlink
listener.
"""

from __future__ import annotations

import importlib.util
import os
import queue
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

BIN = Path(sys.executable).parent
MAVPROXY = BIN / "mavproxy.py"

pytestmark = pytest.mark.skipif(
    not MAVPROXY.exists() or importlib.util.find_spec("MAVProxy") is None,
    reason="MAVProxy is not installed (pip install 'kestrel[mavproxy]')")


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Lines:
    """Collect a process's stdout lines in a thread."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.q: queue.Queue[str] = queue.Queue()
        self.all: list[str] = []
        threading.Thread(target=self._pump, args=(proc,), daemon=True).start()

    def _pump(self, proc: subprocess.Popen) -> None:
        for line in proc.stdout:
            self.q.put(line)

    def wait_for(self, text: str, timeout: float) -> str:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            try:
                line = self.q.get(timeout=0.2)
            except queue.Empty:
                continue
            self.all.append(line)
            if text in line:
                return line
        raise AssertionError(f"MAVProxy never printed {text!r}; output:\n{''.join(self.all)}")


@pytest.mark.slow
def test_mavproxy_detects_sets_guided_and_moves_helicopter(tmp_path):
    port, out_port = free_udp_port(), free_udp_port()
    env = dict(os.environ, HOME=str(tmp_path), MAVLINK20="1")
    tlog = tmp_path / "heli.tlog"
    heli = subprocess.Popen(
        [str(BIN / "firmware-sim"), "heli", "--scenario", "blocks", "--mavlink",
         f"udpout:127.0.0.1:{port}", "--speedup", "10", "--duration", "1000", "--quiet",
         "--tlog", str(tlog)], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
        text=True)
    listener = mavutil.mavlink_connection(f"udpin:127.0.0.1:{out_port}", dialect="common")
    mp = subprocess.Popen(
        [str(MAVPROXY), f"--master=udpin:127.0.0.1:{port}", "--no-state",
         f"--out=udpout:127.0.0.1:{out_port}"],
        env=env, cwd=tmp_path, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True, bufsize=1)
    try:
        lines = Lines(mp)
        lines.wait_for("Detected vehicle 1:1", timeout=30)
        lines.wait_for("Mode STABILIZE", timeout=15)
        mp.stdin.write("mode GUIDED\n")
        mp.stdin.flush()
        lines.wait_for("Mode GUIDED", timeout=15)

        def local_pos():
            m = listener.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=5)
            assert m is not None, "no LOCAL_POSITION_NED forwarded by MAVProxy"
            return m

        start = local_pos()
        mp.stdin.write("position 120 0 0\n")
        mp.stdin.flush()
        lines.wait_for("x:120.000000", timeout=10)
        end = time.monotonic() + 20
        moved = 0.0
        while time.monotonic() < end:
            m = local_pos()
            moved = ((m.x - start.x) ** 2 + (m.y - start.y) ** 2) ** 0.5
            if abs(moved - 120.0) < 0.5:
                break
        assert abs(moved - 120.0) < 0.5, f"helicopter moved {moved:.1f} m, wanted 120 m"
        assert abs(m.z - start.z) < 0.5  # z offset 0: altitude kept
        while not lines.q.empty():
            lines.all.append(lines.q.get())
        text = "".join(lines.all).lower()
        assert "fence enabled" in text and "breach" not in text  # honest geofence bits
    finally:
        heli.terminate()  # SIGTERM: the simulator stops cleanly and closes its tlog
        mp.terminate()
        for proc, grace in ((heli, 10), (mp, 2)):
            try:
                proc.wait(grace)
            except subprocess.TimeoutExpired:
                proc.kill()  # MAVProxy's threads may ignore SIGTERM
                proc.wait()
        listener.close()
    assert heli.returncode == 0, heli.stderr.read()
    # the link recording holds MAVProxy's commands
    from pymavlink import mavutil as mu
    rec = mu.mavlink_connection(str(tlog), dialect="common")
    types = set()
    while (msg := rec.recv_match(blocking=False)) is not None:
        types.add(msg.get_type())
    assert {"HEARTBEAT", "COMMAND_LONG", "SET_POSITION_TARGET_LOCAL_NED"} <= types
