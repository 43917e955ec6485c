"""End to end: simulated charger -> CAN -> monitor (virtual bus, python-can-remote across
processes, socketcan where the kernel has it), live vs replayed log, the .rrd read back, and
the command line's error handling."""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import pytest
from test_monitor_support import (
    STREAM_SEED,
    alert_threshold,
    have_charger_stream,
    recorded_log,
    stream,
    tracker_io,
    trained_model,
    trained_model_path,
)

from kestrel.can import FrameCodec, open_bus, socketcan_available
from onboard.monitor.intake import bus_messages, log_messages
from onboard.monitor.monitor import Monitor, MonitorHooks, MonitorSettings
from onboard.monitor.outputs import HealthReport
from onboard.monitor.state import read_state

VENV_BIN = Path(sys.executable).parent
ROOT = Path(__file__).resolve().parents[1]
CYCLES = 15


def _decode_outputs(rx: can.BusABC) -> dict[str, list[dict[str, float]]]:
    codec = FrameCodec()
    got: dict[str, list[dict[str, float]]] = {}
    while (m := rx.recv(timeout=0.1)) is not None:
        f = codec.decode(m)
        assert f is not None, "the monitor sent an invalid frame"
        got.setdefault(f.name, []).append(dict(f.signals))
    assert codec.stats.bad == 0
    return got


def _live_run(channel: str, log_path: Path | None = None, **kw) -> tuple[Monitor, dict, list]:
    """Charger thread streaming onto a virtual bus; monitor consuming it concurrently."""
    reports: list[HealthReport] = []
    with open_bus("virtual", channel) as charger_bus, open_bus("virtual", channel) as mon_bus, \
            open_bus("virtual", channel) as listener:
        logger = can.Logger(str(log_path)) if log_path else None
        notifier = can.Notifier(listener, [logger]) if logger else None
        done = threading.Event()

        def charger() -> None:
            try:
                stream(charger_bus, STREAM_SEED, cycles=CYCLES)
            finally:
                done.set()

        th = threading.Thread(target=charger, daemon=True)
        th.start()
        mon = Monitor(trained_model(), mon_bus, settings=MonitorSettings(**kw),
                      hooks=MonitorHooks(on_health=reports.append))
        msgs = bus_messages(mon_bus, idle_timeout=1.0)  # ends once the charger has finished
        summary = mon.run(msgs)
        th.join(5)
        if notifier:
            time.sleep(0.2)
            notifier.stop()
            logger.stop()
        outputs = _decode_outputs(listener) if not log_path else {}
    return mon, summary, [reports, outputs]


def test_charger_to_monitor_on_virtual_bus() -> None:
    mon, s, (reports, out) = _live_run("e2e-virtual", threshold_w=alert_threshold(8))
    pack = s["packs"]["1"]
    assert s["frames"]["bad"] == 0
    # every cooling rest of the streamed cycles except possibly the last (cut by max_cycles)
    assert CYCLES - 2 <= pack["cycles_processed"] + sum(pack["rejected"].values()) <= CYCLES
    assert pack["cycles_processed"] >= CYCLES - 4
    assert [r.cycle for r in reports] == sorted({r.cycle for r in reports})
    assert len(out["PackHealth"]) == len(out["PackLife"]) == len(reports)
    assert [h["Cycle"] for h in out["PackHealth"]] == [r.cycle for r in reports]
    assert [x["RemainingMedian"] for x in out["PackLife"]] == [round(r.median) for r in reports]
    assert out["MonitorHeartbeat"][-1]["PacksTracked"] == 1
    # the alert: once, at the first cycle with P(remaining < w) >= p, carried on the bus
    first = next(r.cycle for r in reports if r.prob_below_w >= 0.5)
    assert [a["Cycle"] for a in out["ReplacementAlert"]] == [first]
    assert out["ReplacementAlert"][0]["ThresholdCycles"] == alert_threshold(8)


def test_live_and_replayed_log_give_identical_health(tmp_path: Path) -> None:
    log_path = tmp_path / "live.log"
    mon, s, (live, _) = _live_run("e2e-replay", log_path=log_path)
    assert len(live) >= CYCLES - 4
    replayed: list[HealthReport] = []
    mon2 = Monitor(trained_model(), None, hooks=MonitorHooks(on_health=replayed.append))
    s2 = mon2.run(log_messages(log_path))
    assert replayed == live
    assert s2["packs"] == s["packs"]
    assert s2["frames"]["ok_by_kind"]["PackTelemetry"] == s["frames"]["ok_by_kind"][
        "PackTelemetry"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_port(port: int, proc: subprocess.Popen, timeout: float = 15.0) -> None:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if proc.poll() is not None:
            raise RuntimeError(f"can_remote exited: {proc.stderr.read().decode()}")
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                return
        except OSError:
            time.sleep(0.1)
    raise TimeoutError("can_remote server did not start")


def _wait_for_monitor(channel: str, mon: subprocess.Popen, timeout: float = 30.0) -> None:
    """Probe with samples of pack 200 until the monitor's heartbeat comes back: then the
    monitor process is connected and the charger's stream will not be missed."""
    codec = FrameCodec()
    with open_bus("remote", channel) as probe:
        t_end = time.monotonic() + timeout
        k = 0
        while time.monotonic() < t_end:
            assert mon.poll() is None, mon.stderr.read() if mon.stderr else ""
            probe.send(codec.encode("PackTiming", {"PackId": 200, "Cycle": 0,
                                                   "PhaseTime": float(k)}, timestamp=k))
            probe.send(codec.encode("PackTelemetry", {"PackId": 200, "Phase": 0,
                                                      "Voltage": 8.0, "Temperature": 25.0,
                                                      "Current": 0.0}, timestamp=k))
            k += 2
            t_probe = time.monotonic() + 0.3
            while time.monotonic() < t_probe:
                m = probe.recv(timeout=0.1)
                if m is not None and (f := codec.decode(m)) and f.name == "MonitorHeartbeat":
                    return
    raise TimeoutError("the monitor did not connect to can_remote")


def _charger_cmd(port: int, cycles: int) -> list[str]:
    chan = f"ws://127.0.0.1:{port}/"
    if have_charger_stream():
        return [str(VENV_BIN / "firmware-sim"), "charger", "--stream", "--pack-seed",
                str(STREAM_SEED), "--cycles", str(cycles), "--can-interface", "remote",
                "--can-channel", chan]
    code = (f"import sys; sys.path.insert(0, {str(ROOT / 'tests')!r});"
            "from test_monitor_support import stream; from kestrel.can import open_bus\n"
            f"with open_bus('remote', {chan!r}) as b: stream(b, {STREAM_SEED}, cycles={cycles})")
    return [sys.executable, "-c", code]


@pytest.mark.slow
def test_charger_and_monitor_across_processes_over_can_remote(tmp_path: Path) -> None:
    port = _free_port()
    server = subprocess.Popen(
        [sys.executable, "-m", "can_remote", "-i", "virtual", "-c", "0", "-H", "127.0.0.1",
         "-p", str(port)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        _wait_port(port, server)
        summary_path = tmp_path / "summary.json"
        mon = subprocess.Popen(
            [str(VENV_BIN / "onboard"), "monitor", "--model", str(trained_model_path()),
             "--can-interface", "remote", "--can-channel", f"ws://127.0.0.1:{port}/",
             "--idle-timeout", "4", "--threshold-w", str(alert_threshold(8)),
             "--json", str(summary_path),
             "--state", str(tmp_path / "state")],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        _wait_for_monitor(f"ws://127.0.0.1:{port}/", mon)
        charger = subprocess.run(_charger_cmd(port, 12), capture_output=True, text=True,
                                 timeout=120)
        assert charger.returncode == 0, charger.stderr
        out, err = mon.communicate(timeout=120)
        assert mon.returncode == 0, err
    finally:
        server.terminate()
        server.wait(10)
    s = json.loads(summary_path.read_text())
    pack = s["packs"]["1"]
    # the same stream replayed in process from a recording is the reference
    from onboard.health.dpmixture import CoolingBehaviourModel

    ref = Monitor(CoolingBehaviourModel.load(trained_model_path()), None,
                  settings=MonitorSettings(threshold_w=alert_threshold(8))).run(log_messages(recorded_log(12)))
    rp = ref["packs"]["1"]
    # loopback websocket: nothing lost or corrupted, every cycle accounted for once
    assert s["frames"]["lost"] == 0 and s["frames"]["bad"] == 0
    assert pack["cycles_processed"] + sum(pack["rejected"].values()) \
        + pack["cycles_missed"] == rp["cycles_processed"] + sum(rp["rejected"].values())
    assert pack["cycles_processed"] == rp["cycles_processed"] >= 10
    assert pack["last_health"] == rp["last_health"]
    alert_lines = [ln for ln in out.splitlines() if ln.startswith("ALERT")]
    assert len(alert_lines) == len(s["alerts"]) == len(ref["alerts"]) == 1
    assert s["alerts"][0]["cycle"] == ref["alerts"][0]["cycle"]
    assert read_state(tmp_path / "state", tracker_io())[1]["last_cycle"] == pack["last_cycle"]


def test_socketcan_vcan0() -> None:
    ok, why = socketcan_available()
    if not ok:
        pytest.skip(f"socketcan: {why}")
    try:
        bus_a = open_bus("socketcan", "vcan0")
        bus_b = open_bus("socketcan", "vcan0")
    except Exception as exc:  # noqa: BLE001
        pytest.skip(f"vcan0 not set up ({exc}); see kestrel.can.bus for the set-up commands")
    reports: list[HealthReport] = []
    with bus_a, bus_b:
        th = threading.Thread(target=stream, args=(bus_a, STREAM_SEED), kwargs={"cycles": 6})
        th.start()
        Monitor(trained_model(), bus_b, on_health=reports.append).run(
            bus_messages(bus_b, idle_timeout=2.0))
        th.join()
    assert len(reports) >= 4


def _rrd_series(path: Path, entity: str, column: str) -> list[tuple[int, object]]:
    from rerun.chunk import RrdReader

    out: list[tuple[int, object]] = []
    for c in RrdReader(path).stream():
        if c.entity_path != entity or c.is_static:
            continue
        rb = c.to_record_batch()
        out += zip(rb.column("cycle").to_pylist(), rb.column(column).to_pylist(), strict=True)
    return sorted(out, key=lambda x: x[0])


def test_rrd_written_and_verified(tmp_path: Path) -> None:
    rrd = tmp_path / "monitor.rrd"
    reports: list[HealthReport] = []
    with Monitor(trained_model(), None, rrd=rrd,
                 settings=MonitorSettings(threshold_w=alert_threshold(8)),
                 hooks=MonitorHooks(on_health=reports.append)) as mon:
        s = mon.run(log_messages(recorded_log()))
    assert s["alerts"]
    rerun = shutil.which("rerun", path=str(VENV_BIN)) or str(VENV_BIN / "rerun")
    v = subprocess.run([rerun, "rrd", "verify", str(rrd)], capture_output=True, text=True,
                       timeout=60)
    assert v.returncode == 0, v.stderr
    assert "1 file verified" in (v.stdout + v.stderr)
    p = subprocess.run([rerun, "rrd", "print", str(rrd)], capture_output=True,
                       text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    text = p.stdout + p.stderr
    for entity in ("/life/pack_1/median", "/life/pack_1/p10", "/life/pack_1/p90",
                   "/behaviour/pack_1", "/risk/pack_1", "/curves/voltage/pack_1/measured",
                   "/curves/voltage/pack_1/fitted", "/curves/temperature/pack_1/behaviour",
                   "/alerts"):
        assert entity in text, entity
    # read the recording back: one median per cycle, the reported values, the alert text
    median = _rrd_series(rrd, "/life/pack_1/median", "Scalars:scalars")
    assert [(c, v[0]) for c, v in median] == [(r.cycle, r.median) for r in reports]
    p10 = _rrd_series(rrd, "/life/pack_1/p10", "Scalars:scalars")
    p90 = _rrd_series(rrd, "/life/pack_1/p90", "Scalars:scalars")
    assert all(a[1][0] <= m[1][0] <= b[1][0] for a, m, b in zip(p10, median, p90, strict=True))
    (alert,) = _rrd_series(rrd, "/alerts", "TextLog:text")
    first = s["alerts"][0]["cycle"]
    assert alert[0] == first and f"cycle {first}:" in alert[1][0]


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(VENV_BIN / "onboard"), "monitor", *args], capture_output=True,
                          text=True, timeout=120, env={**os.environ, "CAN_INTERFACE": ""})


def test_cli_replay_prints_alert_and_summary(tmp_path: Path) -> None:
    r = _cli("--model", str(trained_model_path()), "--replay", str(recorded_log()),
             "--threshold-w", str(alert_threshold(8)), "--json", str(tmp_path / "s.json"))
    assert r.returncode == 0, r.stderr
    s = json.loads((tmp_path / "s.json").read_text())
    alerts = [ln for ln in r.stdout.splitlines() if ln.startswith("ALERT")]
    assert len(alerts) == 1 and f"cycle {s['alerts'][0]['cycle']}:" in alerts[0]
    assert "frames ok" in r.stdout and "first alert cycle" in r.stdout
    assert s["replay"]["frames"] == s["frames"]["ok"] + s["frames"]["bad"]


@pytest.mark.parametrize("args, needle", [
    (["--model", "/nonexistent/model.json"], "model"),
    (["--model", "{bad}"], "model"),
    (["--model", "MODEL", "--alert-probability", "1.5"], "alert_probability"),
    (["--model", "MODEL", "--threshold-w", "x"], "threshold-w"),
    (["--model", "MODEL", "--idle-timeout", "-1"], "idle-timeout"),
    (["--model", "MODEL", "--replay", "/nonexistent.log"], "nonexistent.log"),
    (["--model", "MODEL", "--can-interface", "udp_multicast"], "udp_multicast"),
])
def test_cli_bad_input_is_one_line_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                          args: list[str], needle: str) -> None:
    from onboard.cli import main

    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "nope"}')
    args = [str(trained_model_path()) if a == "MODEL" else str(bad) if a == "{bad}" else a
            for a in args]
    if "--replay" not in args and "--can-interface" not in args:
        args += ["--replay", str(recorded_log())]
    try:
        rc = main(["monitor", *args])
    except SystemExit as exc:  # argparse usage errors
        rc = exc.code
    err = capsys.readouterr().err
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], err


def test_a_receive_batch_spanning_cycles_after_the_alert_sends_it_once() -> None:
    """A live bus that fell behind hands the monitor several cycles in one receive batch; a
    cycle that completes after the alert cycle but before the batch's commit must not queue
    the alert again (one alert, not marked resent, the frame-by-frame run's cycle)."""
    from onboard.health.dpmixture import CoolingBehaviourModel

    model = CoolingBehaviourModel.load(trained_model_path())
    settings = MonitorSettings(threshold_w=alert_threshold(8))
    msgs = list(log_messages(recorded_log(12)))
    one_by_one = Monitor(model, None, settings=settings).run(iter(msgs))
    batched = Monitor(model, None, settings=settings)
    batched.process_batch(msgs)  # the whole stream in one receive batch
    s = batched.summary()
    assert len(one_by_one["alerts"]) == 1
    assert s["alerts"] == one_by_one["alerts"]
    assert s["packs"]["1"]["last_health"] == one_by_one["packs"]["1"]["last_health"]
