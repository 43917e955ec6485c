"""``onboard monitor``: run the battery monitor on a CAN bus or over a recorded log.

Examples::

    onboard monitor --model logs/model.json --can-interface remote \\
        --can-channel ws://127.0.0.1:54701/ --state logs/monitor-state --rrd logs/run/monitor.rrd
    onboard monitor --model logs/model.json --replay logs/run/can.log --json summary.json

Each replacement alert is printed as one line on stdout as it is sent; at the end a summary
(frames ok/bad by kind, cycles processed per pack, first alert cycle) is printed (and written
as JSON with ``--json``). Without ``--replay`` frames come from the bus; with ``--replay``
they come from the log and the monitor's outputs go to the bus only if ``--can-interface`` is
given.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path
from typing import Any

from kestrel.can import add_can_arguments, open_bus
from kestrel.cli import InputError, common_options


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``monitor`` to ``sub``."""
    p = sub.add_parser(
        "monitor",
        parents=[common_options()],
        help="watch pack telemetry on CAN; send health frames and replacement alerts",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument("--model", required=True, help="trained cooling-behaviour model file")
    add_can_arguments(p)
    p.add_argument("--replay", metavar="FILE",
                   help="read frames from a python-can log (.log candump, .asc, .blf)")
    p.add_argument("--state", metavar="DIR", help="persist per-pack state here (resumed)")
    p.add_argument("--durability", choices=("power", "process"), default="power",
                   help="--state survives: 'power' a power cut (one fdatasync per receive "
                        "batch, default) or 'process' only a kill of the monitor (no flush)")
    p.add_argument("--rrd", metavar="FILE", help="write a rerun recording here")
    p.add_argument("--threshold-w", type=float, default=50.0, metavar="W",
                   help="alert threshold w in cycles (default 50)")
    p.add_argument("--alert-probability", type=float, default=0.5, metavar="P",
                   help="alert when P(remaining < w) >= P (default 0.5)")
    p.add_argument("--exit-on-dead", action="store_true",
                   help="stop once every pack seen has reported phase 'dead'")
    p.add_argument("--idle-timeout", type=float, default=None, metavar="S",
                   help="stop after S wall-clock seconds without a frame (bus input)")
    p.add_argument("--json", metavar="SUMMARY", help="write the summary as JSON here")
    p.set_defaults(func=main)


def _file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def format_summary(s: dict[str, Any]) -> str:
    f = s["frames"]
    lines = [
        f"frames ok {f['ok']} ({', '.join(f'{k} {v}' for k, v in f['ok_by_kind'].items())})",
        f"frames bad {f['bad']} ({', '.join(f'{k} {v}' for k, v in f['bad_by_kind'].items())}),"
        f" lost {f['lost']}; samples {s['samples']}, unpaired timing {s['unpaired_timing']},"
        f" telemetry {s['unpaired_telemetry']}",
    ]
    for pid, p in s["packs"].items():
        rej = sum(p["rejected"].values())
        first = p["first_alert_cycle"]
        lh = p["last_health"]
        life = "" if lh is None else (f", last cycle {lh['cycle']}: remaining median "
                                      f"{lh['median']:.0f} p10 {lh['p10']:.0f}")
        lines.append(
            f"pack {pid}: cycles processed {p['cycles_processed']} (this run "
            f"{p['cycles_this_run']}, rejected {rej}, repeated {p['repeated']}, missed "
            f"{p['cycles_missed']}), first alert "
            f"cycle {first if first is not None else '-'}{', dead' if p['dead'] else ''}{life}"
        )
    lines.append(f"alerts sent {len(s['alerts'])}, heartbeats {s['heartbeats']}, "
                 f"uptime {s['uptime_s']:.0f} sim s")
    return "\n".join(lines)


def main(args: argparse.Namespace) -> int:
    from onboard.health.dpmixture import CoolingBehaviourModel
    from onboard.monitor.intake import LogStats, batched, bus_batches, log_messages
    from onboard.monitor.monitor import Monitor, MonitorHooks, MonitorSettings

    if args.idle_timeout is not None and not args.idle_timeout > 0:
        raise InputError("--idle-timeout must be > 0 seconds")
    model_path = Path(args.model)
    if not model_path.is_file():
        raise InputError(f"{model_path}: no such model file")
    model = CoolingBehaviourModel.load(model_path)
    replay = Path(args.replay) if args.replay else None
    if replay is not None and not replay.is_file():
        raise InputError(f"{replay}: no such CAN log file")
    use_bus = replay is None or args.can_interface is not None

    def on_alert(ev: Any) -> None:
        print(ev.line(), flush=True)

    bus = (open_bus(args.can_interface, args.can_channel,
                    allow_non_loopback=args.allow_non_loopback) if use_bus else None)
    try:
        try:
            settings = MonitorSettings(
                threshold_w=args.threshold_w, alert_probability=args.alert_probability,
                model_id=_file_sha256(model_path), durability=args.durability)
            mon = Monitor(model, bus, settings=settings, hooks=MonitorHooks(on_alert=on_alert),
                          state_dir=args.state, rrd=args.rrd)
        except ValueError as exc:
            raise InputError(str(exc)) from None
        with mon:
            log_stats = LogStats()
            if replay is not None:
                batches = batched(log_messages(replay, log_stats))
            else:
                assert bus is not None
                batches = bus_batches(bus, idle_timeout=args.idle_timeout)
            try:
                summary = mon.run_batches(batches, exit_on_dead=args.exit_on_dead)
            except KeyboardInterrupt:
                summary = mon.summary()
            if replay is not None:
                summary["replay"] = {"file": str(replay), "frames": log_stats.frames,
                                     "bad_records": log_stats.bad_records}
    finally:
        if bus is not None:
            bus.shutdown()
    if args.json:
        out = Path(args.json)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(summary, indent=2, sort_keys=True))
    print(format_summary(summary), file=sys.stdout, flush=True)
    return 0
