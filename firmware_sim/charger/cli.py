"""``firmware-sim charger``: the simulated NiMH charger test stand.

Two modes:

* data set: ``firmware-sim charger --packs K --seed S --out-dir DIR [--gzip]`` cycles K packs
  to death and writes ``DIR/cooling_cycles.csv`` and ``DIR/packs.csv`` (``docs/formats.md``);
* streaming: ``firmware-sim charger --stream --pack-seed S [--pack-id N] [--cycles N]
  [--can-interface I --can-channel C] [--log FILE] [--rate F] [--realtime X]`` puts one pack's
  life on a CAN bus as DBC frames stamped with simulated time;
* a rack: ``firmware-sim charger --stream --packs K --pack-seed S [--pack-id N]
  [--stagger-s T]`` streams K packs at once (seeds S.., pack indices N.., DAQ node
  ``index // 256``), their frames interleaved on one bus in simulated-time order. ``--rate
  bus`` paces at the Elcon bus's capacity (250 kbit/s, about 1,900 frames/s).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

from firmware_sim.charger.pack import PackDesign
from kestrel.can import add_can_arguments, open_bus
from kestrel.cli import InputError, common_options


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``charger`` sub-command to ``sub``."""
    p = sub.add_parser(
        "charger",
        parents=[common_options()],
        help="NiMH charger test stand: write a K-pack data set or stream a pack onto CAN",
        description=__doc__.split("\n\n", 1)[1] if __doc__ else None,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    g = p.add_argument_group("data set")
    g.add_argument("--packs", type=int, help="number of packs to cycle to death")
    g.add_argument("--seed", type=int, default=0, help="stand seed (default 0)")
    g.add_argument("--out-dir", help="directory for cooling_cycles.csv and packs.csv")
    g.add_argument("--gzip", action="store_true", help="write cooling_cycles.csv.gz")
    g.add_argument("--max-cycles", type=int, default=None,
                   help="stop each pack after this many cycles (default: until death)")
    s = p.add_argument_group("streaming")
    s.add_argument("--stream", action="store_true",
                   help="stream one pack (or, with --packs K, a rack of K) onto a CAN bus")
    s.add_argument("--pack-seed", type=int, help="seed of the streamed pack")
    s.add_argument("--pack-id", type=int, default=None,
                   help="PackId of the frames (0..255; default 1), with --packs the first "
                        "pack index (0..4095; default 0)")
    s.add_argument("--stagger-s", type=float, default=10800.0, metavar="T",
                   help="rack: pack k starts at a seeded offset in [0, T) simulated seconds "
                        "(default 10800, about one cycle)")
    s.add_argument("--cycles", type=int, default=None,
                   help="stop after N cycles (default: until the pack dies)")
    s.add_argument("--log", default=None,
                   help="record the traffic with python-can's Logger (.log, .asc, .blf, ...)")
    s.add_argument("--rate", type=_rate, default=None,
                   help="cap on frames per second ('bus': the Elcon bus's 250 kbit/s)")
    s.add_argument("--realtime", type=float, default=None, metavar="X",
                   help="run simulated time at X times wall-clock time")
    p.add_argument("--ageing-acceleration", type=float, default=1.0, metavar="X",
                   help="multiply every ageing rate by X (tests and quick demos; default 1 "
                        "gives thesis-like lives of ~270-700 cycles)")
    add_can_arguments(p)
    p.set_defaults(func=run)


BUS_FRAMES_PER_S = 250_000 / 131
"""Frames per second a 250 kbit/s bus carries: an extended data frame of 8 bytes is 131 bits
on the wire before bit stuffing (so this is an upper bound)."""


def _rate(text: str) -> float:
    if text == "bus":
        return BUS_FRAMES_PER_S
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number or 'bus': {text!r}") from None


def _design(args: argparse.Namespace) -> PackDesign:
    try:
        return PackDesign(acceleration=args.ageing_acceleration)
    except ValueError as exc:
        raise InputError(f"--ageing-acceleration: {exc}") from None


def _check(args: argparse.Namespace) -> None:
    if args.stream:
        if args.pack_seed is None:
            raise InputError("--stream needs --pack-seed S")
        if args.pack_seed < 0:
            raise InputError(f"--pack-seed must be >= 0, got {args.pack_seed}")
        if args.packs is None and args.pack_id is not None and not 0 <= args.pack_id <= 255:
            raise InputError(f"--pack-id must be in 0..255, got {args.pack_id}")
        if args.cycles is not None and args.cycles < 1:
            raise InputError(f"--cycles must be >= 1, got {args.cycles}")
        for name in ("rate", "realtime"):
            v = getattr(args, name)
            if v is not None and not (math.isfinite(v) and v > 0):
                raise InputError(f"--{name} must be a positive number, got {v}")
        if args.out_dir is not None:
            raise InputError("--stream puts packs on a bus; --out-dir is for data sets")
        return
    if args.packs is None or args.out_dir is None:
        raise InputError("need --packs K --out-dir DIR (or --stream --pack-seed S)")
    if args.packs < 1:
        raise InputError(f"--packs must be >= 1, got {args.packs}")
    if args.seed < 0:
        raise InputError(f"--seed must be >= 0, got {args.seed}")
    if args.max_cycles is not None and args.max_cycles < 1:
        raise InputError(f"--max-cycles must be >= 1, got {args.max_cycles}")
    out = Path(args.out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out-dir {out}: exists and is not a directory")


def run(args: argparse.Namespace) -> int:
    _check(args)
    if args.stream:
        return _run_stream(args)
    return _run_dataset(args)


def _run_dataset(args: argparse.Namespace) -> int:
    from firmware_sim.charger.dataset import simulate_stand, write_stand

    t0 = time.perf_counter()
    rows, packs = simulate_stand(args.packs, args.seed, design=_design(args),
                                 max_cycles=args.max_cycles, quiet=args.quiet)
    try:
        cycles_path, packs_path = write_stand(args.out_dir, rows, packs, compress=args.gzip)
    except (NotADirectoryError, FileExistsError) as exc:
        raise InputError(f"--out-dir {args.out_dir}: {exc.strerror or exc}") from None
    if not args.quiet:
        lives = ",".join(str(p.cycles_to_death) for p in packs)
        n_cycles = sum(p.cycles_to_death for p in packs)
        print(f"wrote {cycles_path} ({len(rows)} rows, {n_cycles} cooling cycles) and "
              f"{packs_path}; lives {lives}; {time.perf_counter() - t0:.1f} s")
    return 0


def _run_stream(args: argparse.Namespace) -> int:
    from firmware_sim.charger.stream import (
        RackSpec,
        SendOptions,
        open_can_logger,
        stream_pack,
        stream_rack,
    )

    design = _design(args)
    if args.log is not None:  # validate the log format before the bus is opened
        open_can_logger(args.log).stop()
    rack = None
    if args.packs is not None:
        rack = RackSpec(args.packs, args.pack_seed, args.pack_id or 0, args.stagger_s,
                        seed=args.pack_seed)
    with open_bus(args.can_interface, args.can_channel,
                  allow_non_loopback=args.allow_non_loopback) as bus:
        options = SendOptions(rate=args.rate, realtime=args.realtime, log_path=args.log)
        if rack is not None:
            line = stream_rack(bus, rack, args.cycles, design=design, options=options).line()
        else:
            pack_id = 1 if args.pack_id is None else args.pack_id
            line = stream_pack(bus, args.pack_seed, pack_id, args.cycles, design=design,
                               options=options).line()
    print(line, file=sys.stdout)
    return 0
