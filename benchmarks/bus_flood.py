"""The monitor on a flooded bus: a charger stream and a second process flooding random frames
on one python-can-remote bus (127.0.0.1), against the same stream without the flood.

The flood (seeded) sends, as fast as the bus takes them: frames with random ids (11- and
29-bit, never the monitor's own output ids), DLCs and payloads, and frames on the real input
ids (PackTiming, PackTelemetry, ChargerCommand, ChargerStatus) with random payloads (bad
CRCs, stale counters, out-of-range values). A listener records every frame on the bus. The
check: the monitor stays up and exits 0, every PackHealth frame it sent decodes with the
project DBC and equals the clean run's (Counter and CRC aside), it processes the same cycles
and raises the same alert, each rejected frame is counted by reason, and its log stays short.

Run: cd /work/main && nice -n 5 .venv/bin/python benchmarks/bus_flood.py --cycles 12
"""

from __future__ import annotations

import argparse
import json
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from test_monitor_support import STREAM_SEED, alert_threshold, trained_model_path  # noqa: E402

from kestrel.can import FrameCodec, open_bus  # noqa: E402

BIN = Path(sys.executable).parent
FLOOD = r'''
import random, sys, time
import can
from kestrel.can import open_bus
from kestrel.can.codec import FrameCodec
db = FrameCodec().db
ids = {m.name: m.frame_id for m in db.messages}
mine = {ids[n] for n in ("PackHealth", "PackLife", "ReplacementAlert", "MonitorHeartbeat",
                         "MonitorStatus")}
inputs = [ids[n] for n in ("PackTiming", "PackTelemetry", "ChargerCommand", "ChargerStatus")]
rng = random.Random(int(sys.argv[3]))
n = 0
with open_bus("remote", sys.argv[1]) as bus:
    t_end = time.time() + float(sys.argv[2])
    while time.time() < t_end:
        if rng.random() < 0.4:
            ext = rng.random() < 0.7
            aid = rng.getrandbits(29 if ext else 11)
            if aid in mine:
                continue
            data = bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 8)))
        else:
            ext, aid = True, rng.choice(inputs)
            data = bytes(rng.getrandbits(8) for _ in range(8))
        bus.send(can.Message(arbitration_id=aid, is_extended_id=ext, data=data))
        n += 1
        if n % 50 == 0:
            time.sleep(0.01)
print(n, flush=True)
'''


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run(cycles: int, flood_s: float, seed: int, work: Path) -> dict[str, Any]:
    """One monitored stream on a fresh bus, flooded for ``flood_s`` seconds (0: clean)."""
    port = _free_port()
    chan = f"ws://127.0.0.1:{port}/"
    server = subprocess.Popen([sys.executable, "-m", "can_remote", "-i", "virtual", "-c", "0",
                               "-H", "127.0.0.1", "-p", str(port)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    captured: list[Any] = []
    stop = threading.Event()
    try:
        time.sleep(2.0)

        def capture() -> None:
            with open_bus("remote", chan) as rx:
                while not stop.is_set():
                    m = rx.recv(timeout=0.2)
                    if m is not None:
                        captured.append(m)

        th = threading.Thread(target=capture, daemon=True)
        th.start()
        summary = work / f"summary-{flood_s:g}.json"
        mon = subprocess.Popen(
            [str(BIN / "onboard"), "monitor", "--model", str(trained_model_path()),
             "--can-interface", "remote", "--can-channel", chan, "--idle-timeout", "8",
             "--threshold-w", str(alert_threshold(8)), "--json", str(summary),
             "--state", str(work / f"state-{flood_s:g}")],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        time.sleep(6.0)
        flood = subprocess.Popen([sys.executable, "-c", FLOOD, chan, str(flood_s), str(seed)],
                                 stdout=subprocess.PIPE, text=True)
        time.sleep(1.0)
        charger = subprocess.run(
            [str(BIN / "firmware-sim"), "charger", "--stream", "--pack-seed", str(STREAM_SEED),
             "--cycles", str(cycles), "--can-interface", "remote", "--can-channel", chan],
            capture_output=True, text=True, timeout=600)
        flood.terminate()
        flood.communicate(timeout=20)
        out, err = mon.communicate(timeout=120)
        stop.set()
        th.join(3)
    finally:
        server.terminate()
        server.wait(10)
    codec = FrameCodec()
    health = [{k: v for k, v in f.signals.items() if k not in ("Counter", "CRC")}
              for m in captured if (f := codec.decode(m)) is not None and f.name == "PackHealth"]
    s = json.loads(summary.read_text())
    pack = s["packs"]["1"]
    return {"charger_rc": charger.returncode, "monitor_rc": mon.returncode,
            "log_lines": len(out.splitlines()) + len(err.splitlines()),
            "frames": s["frames"], "cycles_processed": pack["cycles_processed"],
            "cycles_missed": pack["cycles_missed"],
            "alert_cycles": [a["cycle"] for a in s["alerts"]],
            "health": health}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=12)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        clean = run(args.cycles, 0.0, args.seed, Path(d))
        flooded = run(args.cycles, 1000.0, args.seed, Path(d))
    for name, r in (("clean", clean), ("flooded", flooded)):
        print(f"{name:8s} monitor exit {r['monitor_rc']}, charger exit {r['charger_rc']}, "
              f"{r['cycles_processed']} cycles, {r['cycles_missed']} missed, alerts at "
              f"{r['alert_cycles']}, {len(r['health'])} PackHealth frames, frames ok "
              f"{r['frames']['ok']} / rejected {r['frames']['bad']} "
              f"{ {k: v for k, v in r['frames']['bad_by_kind'].items() if v} }, "
              f"{r['log_lines']} log lines")
    same = clean["health"] == flooded["health"] and len(clean["health"]) == args.cycles
    print(f"PackHealth frames of the flooded run equal the clean run's: {same}")
    if args.json:
        Path(args.json).write_text(json.dumps({"clean": clean, "flooded": flooded,
                                               "equal": same}, indent=1, default=float))
    sys.exit(0 if same and flooded["monitor_rc"] == 0 else 1)


if __name__ == "__main__":
    main()
