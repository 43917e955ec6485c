"""The main job (``make demo``, ``python -m harness.demo``): one full simulation run on
embedded defaults.

What runs, each piece as its own process talking over real transports on loopback:

1. ``firmware-sim charger`` simulates a 13-pack test stand cycled to death and writes
   ``stand/cooling_cycles.csv`` and ``stand/packs.csv``.
2. ``onboard train`` learns the cooling-behaviour model (thesis ch. 4) from it.
3. A python-can-remote server (``python -m can_remote``, bound to 127.0.0.1) is the CAN bus.
   ``onboard monitor`` listens on it; ``firmware-sim charger --stream`` cycles a new pack
   (the helicopter's own pack) on it until the pack dies. The monitor's health frames and
   replacement alert go back on the bus.
4. ``firmware-sim heli`` flies BLOCKS and speaks MAVLink 2 to ``udpout:127.0.0.1:PORT``;
   ``ground mission --mavlink udpin:127.0.0.1:PORT`` is the ground station in another process,
   planning with DPGP forward search.
5. This process is the helicopter's battery gateway: it reads the monitor's frames for the
   helicopter's pack off the CAN bus and hands them to the vehicle (``--battery-file``), which
   reports them in BATTERY_STATUS and, on a replacement alert, a STATUSTEXT warning.

Everything lands in ``logs/<run>/``; the summary says how to open it.
"""

from __future__ import annotations

import argparse
import json
import re
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

from kestrel.atomic import write_json_atomic
from kestrel.can import FrameCodec, open_bus
from kestrel.can.bus import remote_server_command
from kestrel.cli import InputError, OneLineParser
from kestrel.mavlink.events import BATTERY_REPLACE
from kestrel.recording import run_directory

HELI_PACK_ID = 7
HELI_PACK_SEED = 20260
BATTERY_FULL_V = 16.8


def _free_port(kind: int = socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _udp_port_bound(port: int) -> bool:
    """Whether some process has bound UDP ``port`` on this host (Linux /proc; else True)."""
    try:
        table = Path("/proc/net/udp").read_text()
    except OSError:
        return True
    return f":{port:04X} " in table


def _scripts_dir() -> Path:
    return Path(sys.executable).parent


def _cmd(name: str, *args: str) -> list[str]:
    exe = _scripts_dir() / name
    return [str(exe), *args] if exe.exists() else [name, *args]


@dataclass
class Step:
    """A child process whose output goes to ``<run>/<name>.out``."""

    name: str
    argv: list[str]
    run_dir: Path
    proc: subprocess.Popen | None = None
    out_path: Path = field(init=False)

    def __post_init__(self) -> None:
        self.out_path = self.run_dir / f"{self.name}.out"

    def start(self) -> Step:
        fh = self.out_path.open("w")
        self.proc = subprocess.Popen(self.argv, stdout=fh, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL)
        fh.close()
        return self

    def wait(self, timeout: float | None = None) -> int:
        assert self.proc is not None
        return self.proc.wait(timeout=timeout)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()

    def tail(self, n: int = 5) -> str:
        lines = self.out_path.read_text(errors="replace").splitlines()
        return "\n".join(lines[-n:])

    def run(self, timeout: float | None = None) -> None:
        self.start()
        rc = self.wait(timeout)
        if rc != 0:
            raise RuntimeError(f"{self.name} failed (exit {rc}):\n{self.tail(10)}")


class BatteryGateway(threading.Thread):
    """Reads the monitor's PackHealth/PackLife/ReplacementAlert frames for one pack off the
    CAN bus and writes the helicopter's battery file (``firmware-sim heli --battery-file``).

    BATTERY_STATUS carries state of charge; the pack's *health* reaches the vehicle as the
    replacement warning (STATUSTEXT + the SYS_STATUS battery health bit).
    """

    def __init__(self, channel: str, pack_id: int, battery_file: Path, printer) -> None:
        super().__init__(daemon=True, name="battery-gateway")
        self.bus = open_bus("remote", channel)
        self.pack_id = pack_id
        self.battery_file = battery_file
        self.printer = printer
        self.codec = FrameCodec()
        self.stop_event = threading.Event()
        self.alerts: list[dict] = []
        self.last_health: dict | None = None
        write_json_atomic(battery_file, {"remaining_pct": 100, "voltage": BATTERY_FULL_V,
                                    "warning": None})

    def run(self) -> None:
        while not self.stop_event.is_set():
            msg = self.bus.recv(timeout=0.2)
            if msg is None:
                continue
            frame = self.codec.decode(msg)
            if frame is None or int(frame.signals.get("PackId", -1)) != self.pack_id:
                continue
            s = dict(frame.signals)
            if frame.name == "PackHealth":
                self.last_health = s
            elif frame.name == "ReplacementAlert":
                self.alerts.append(s)
                text = BATTERY_REPLACE(pack_id=self.pack_id,
                                       threshold_cycles=int(s["ThresholdCycles"]),
                                       probability=s["ProbReplace"], cycle=int(s["Cycle"]))
                self.printer(f"ALERT on the CAN bus: pack {self.pack_id} cycle "
                             f"{int(s['Cycle'])}: P(remaining < {int(s['ThresholdCycles'])}) = "
                             f"{s['ProbReplace']:.2f} -> helicopter STATUSTEXT")
                write_json_atomic(self.battery_file, {"remaining_pct": 100,
                                                 "voltage": BATTERY_FULL_V, "warning": text})

    def close(self) -> None:
        self.stop_event.set()
        self.join(timeout=5)
        self.bus.shutdown()


def _wait_for(pred, timeout: float, what: str, poll: float = 0.1) -> None:
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            raise RuntimeError(f"timed out waiting for {what}")
        time.sleep(poll)


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog="python -m harness.demo",
                      description="one full simulation run on embedded defaults (make demo)")
    p.add_argument("--run", default=None, help="run name (default: demo-<UTC time>)")
    p.add_argument("--packs", type=int, default=13, help="packs on the training stand")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--episodes", type=int, default=3, help="BLOCKS episodes to fly")
    p.add_argument("--speedup", type=float, default=20.0, help="helicopter real-time factor")
    p.add_argument("--quiet", action="store_true")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.packs < 2:
        print("demo: --packs must be at least 2 (leave-one-out needs others)", file=sys.stderr)
        return 2
    run = args.run or "demo-" + datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    try:
        run_dir = run_directory(run)
    except InputError as exc:
        print(f"demo: {exc}", file=sys.stderr)
        return 2
    run_dir.mkdir(parents=True, exist_ok=True)
    quiet = ["--quiet"] if args.quiet or not sys.stdout.isatty() else []
    t_start = time.monotonic()

    def say(line: str) -> None:
        print(line, flush=True)

    say(f"kestrel demo: run {run} -> {run_dir}/")
    stand = run_dir / "stand"
    model = run_dir / "battery-model.json"

    # 1-2. training stand and model --------------------------------------------------------
    say(f"[1/4] simulating a {args.packs}-pack test stand cycled to death ...")
    Step("stand", _cmd("firmware-sim", "charger", "--packs", str(args.packs), "--seed",
                       str(args.seed), "--out-dir", str(stand), *quiet), run_dir).run()
    lives = [ln.split(",")[1] for ln in (stand / "packs.csv").read_text().splitlines()[1:]]
    say(f"      pack lives (cycles): {', '.join(lives)}")
    say("[2/4] training the cooling-behaviour model (DP mixture, thesis ch. 4) ...")
    Step("train", _cmd("onboard", "train", "--cycles", str(stand / "cooling_cycles.csv"),
                       "--packs", str(stand / "packs.csv"), "--out", str(model), "--seed",
                       str(args.seed), *quiet), run_dir).run()
    n_beh = len(json.loads(model.read_text()).get("behaviours", []))
    say(f"      {n_beh} cooling behaviours -> {model}")

    # 3-4. CAN bus, monitor, helicopter, ground station, pack stream -------------------------
    can_port = _free_port()
    channel = f"ws://127.0.0.1:{can_port}/"
    mav_port = _free_port(socket.SOCK_DGRAM)
    battery_file = run_dir / "heli-battery.json"
    server = Step("can-server", remote_server_command(can_port, "kestrel"), run_dir)
    children: list[Step] = [server]
    gateway: BatteryGateway | None = None
    try:
        server.start()
        _wait_for(lambda: "listening" in server.out_path.read_text(), 20, "the CAN server")

        def connected() -> int:
            return len(re.findall("Connected to bus", server.out_path.read_text()))

        gateway = BatteryGateway(channel, HELI_PACK_ID, battery_file, say)
        gateway.start()
        monitor = Step("monitor", _cmd(
            "onboard", "monitor", "--model", str(model), "--can-interface", "remote",
            "--can-channel", channel, "--state", str(run_dir / "monitor-state"),
            "--rrd", str(run_dir / "monitor.rrd"), "--exit-on-dead", "--idle-timeout", "60",
            "--json", str(run_dir / "monitor-summary.json")), run_dir).start()
        children.append(monitor)
        _wait_for(lambda: connected() >= 2, 60, "the monitor to join the CAN bus")

        say(f"[3/4] helicopter on MAVLink udpout:127.0.0.1:{mav_port}, ground station "
            f"flying {args.episodes} BLOCKS episodes (DPGP forward search) ...")
        ground = Step("ground", _cmd(
            "ground", "mission", "--scenario", "blocks", "--planner", "dpgp", "--episodes",
            str(args.episodes), "--seed", str(args.seed), "--mavlink",
            f"udpin:127.0.0.1:{mav_port}", "--rrd-dir", str(run_dir),
            "--json", str(run_dir / "mission.json"), "--quiet"), run_dir).start()
        children.append(ground)

        # the ground station listens first, so the vehicle's episode 0 is flown from step 0
        _wait_for(lambda: _udp_port_bound(mav_port) or ground.proc.poll() is not None, 60,
                  "the ground station to listen on MAVLink")
        time.sleep(1.0)
        heli = Step("heli", _cmd(
            "firmware-sim", "heli", "--scenario", "blocks", "--seed", str(args.seed),
            "--mavlink", f"udpout:127.0.0.1:{mav_port}", "--tlog", str(run_dir / "heli.tlog"),
            "--speedup", str(args.speedup), "--battery-file", str(battery_file),
            "--episodes", str(args.episodes), "--quiet"), run_dir).start()
        children.append(heli)
        say(f"[4/4] streaming the helicopter's pack {HELI_PACK_ID} on the CAN bus until it "
            "dies; the onboard monitor watches it ...")
        stream = Step("charger-stream", _cmd(
            "firmware-sim", "charger", "--stream", "--pack-seed", str(HELI_PACK_SEED),
            "--pack-id", str(HELI_PACK_ID), "--can-interface", "remote", "--can-channel",
            channel, "--log", str(run_dir / "charger-can.log"), "--quiet"), run_dir)
        children.append(stream)
        stream.run(timeout=1800)
        if monitor.wait(timeout=300) != 0:
            raise RuntimeError(f"monitor failed:\n{monitor.tail(10)}")
        rc = ground.wait(timeout=1800)
        if rc != 0:
            raise RuntimeError(f"ground station failed (exit {rc}):\n{ground.tail(10)}")
        time.sleep(1.5)  # let the gateway see the last frames
    finally:
        if gateway is not None:
            gateway.close()
        for child in reversed(children):
            child.stop()

    # summary ------------------------------------------------------------------------------
    mon = json.loads((run_dir / "monitor-summary.json").read_text())
    mission = json.loads((run_dir / "mission.json").read_text())
    pack = mon.get("packs", {}).get(str(HELI_PACK_ID), {})
    death_match = re.search(r"died at cycle (\d+)", stream.out_path.read_text())
    death = int(death_match.group(1)) if death_match else None
    first = pack.get("first_alert_cycle")
    say("")
    say("summary")
    say(f"  battery: pack {HELI_PACK_ID} died at cycle {death}; the monitor classified "
        f"{pack.get('cycles_processed', '?')} cooling cycles; first replacement alert at cycle "
        f"{first}" + (f" ({death - first} cycles before death)" if first and death else ""))
    say(f"  CAN frames at the monitor: {mon.get('frames', {})}")
    say(f"  alerts seen by the helicopter gateway: {len(gateway.alerts) if gateway else 0}")
    say(f"  mission: BLOCKS, planner {mission.get('planner')}, episode rewards "
        f"{mission.get('runs')}, decision p95 {mission.get('decision_ms_p95')} ms")
    say(f"  logs: {run_dir}/ ({', '.join(sorted(p.name for p in run_dir.iterdir()))})")
    say(f"  open them with: rerun {run_dir}/*.rrd")
    say(f"  the MAVLink link: mavlogdump.py {run_dir}/heli.tlog")
    say(f"  wall time {time.monotonic() - t_start:.0f} s")
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except RuntimeError as exc:
        print(f"demo: error: {exc}", file=sys.stderr)
        sys.exit(1)
