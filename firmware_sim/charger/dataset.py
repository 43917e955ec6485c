"""A K-pack test-stand data set (thesis §4.1.1), the files ``onboard train`` reads.

Files written into the output directory:

``cooling_cycles.csv`` (or ``cooling_cycles.csv.gz``)
    ``pack_id,cycle,t_s,voltage_v,temp_c`` — one row per sample of the cooling rest that
    follows each charge; ``t_s`` counts from the start of that rest. Sampling is irregular,
    the number of samples differs from cycle to cycle, and the measurement noise, rare spikes
    and dropped samples of the stand are in the data (as on a real stand).
``packs.csv``
    ``pack_id,cycles_to_death``. Cycles count from 1. ``cycles_to_death`` is the cycle number
    of the last cooling rest recorded for the pack: the pack was charged and cooled in that
    cycle and then failed its discharge (delivered < ``death_fraction`` of the nominal
    capacity). So remaining life ``cycles_to_death − cycle`` is 0 on the last recorded cycle.

Pack seeds: pack ``k`` (1-based) uses child ``k−1`` of ``numpy.random.SeedSequence(seed)``
(``SeedSequence.spawn``), so ``--packs 13 --seed 0`` is reproducible and the first packs of a
larger stand are the same packs as those of a smaller one.

Both files are written atomically (temporary file in the same directory, fsync, os.replace).
"""

from __future__ import annotations

import gzip
import io
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from firmware_sim.charger.pack import PackDesign
from firmware_sim.charger.stand import COOL, StandConfig, TestStand
from kestrel.atomic import write_atomic
from kestrel.progress import progress

COOLING_COLUMNS = ("pack_id", "cycle", "t_s", "voltage_v", "temp_c")
PACKS_COLUMNS = ("pack_id", "cycles_to_death")


@dataclass(frozen=True)
class CoolingRows:
    """Column arrays of ``cooling_cycles.csv`` (all of length ``len(self)``)."""

    pack_id: np.ndarray
    cycle: np.ndarray
    t_s: np.ndarray
    voltage_v: np.ndarray
    temp_c: np.ndarray

    def __len__(self) -> int:
        return int(self.pack_id.shape[0])


@dataclass(frozen=True)
class PackRecord:
    """One row of ``packs.csv``; ``died`` is False if the cycle limit stopped the pack."""

    pack_id: int
    cycles_to_death: int
    died: bool = True


def pack_seeds(seed: int, n_packs: int) -> list[np.random.SeedSequence]:
    """The seeds of packs 1..n_packs of the stand with seed ``seed``."""
    return np.random.SeedSequence(seed).spawn(n_packs)


def simulate_pack(
    pack_seed: int | np.random.SeedSequence,
    pack_id: int = 1,
    *,
    design: PackDesign | None = None,
    config: StandConfig | None = None,
    max_cycles: int | None = None,
) -> tuple[CoolingRows, PackRecord]:
    """Cycle one pack to death; return its cooling rows and its ``packs.csv`` record."""
    stand = TestStand(pack_seed, pack_id, design or PackDesign(), config or StandConfig(),
                      max_cycles=max_cycles, record_all=False)
    cyc: list[int] = []
    ts: list[float] = []
    vs: list[float] = []
    es: list[float] = []
    for s in stand.samples():
        if s.phase == COOL:
            cyc.append(s.cycle)
            ts.append(s.phase_time_s)
            vs.append(s.voltage_v)
            es.append(s.temp_c)
    n = len(cyc)
    rows = CoolingRows(np.full(n, pack_id, dtype=np.int64), np.asarray(cyc, dtype=np.int64),
                       np.asarray(ts, dtype=float), np.asarray(vs, dtype=float),
                       np.asarray(es, dtype=float))
    last = int(rows.cycle.max()) if n else 0
    return rows, PackRecord(pack_id, last, stand.death_cycle is not None)


def simulate_stand(
    n_packs: int,
    seed: int,
    *,
    design: PackDesign | None = None,
    config: StandConfig | None = None,
    max_cycles: int | None = None,
    quiet: bool = True,
) -> tuple[CoolingRows, list[PackRecord]]:
    """Cycle ``n_packs`` packs (ids 1..n_packs) to death; return all cooling rows and packs."""
    if n_packs < 1:
        raise ValueError(f"n_packs must be >= 1, got {n_packs}")
    parts: list[CoolingRows] = []
    packs: list[PackRecord] = []
    seeds = pack_seeds(seed, n_packs)
    for k in progress(range(n_packs), total=n_packs, desc="packs", quiet=quiet, unit="pack"):
        rows, rec = simulate_pack(seeds[k], k + 1, design=design, config=config,
                                  max_cycles=max_cycles)
        parts.append(rows)
        packs.append(rec)
    cat = CoolingRows(*(np.concatenate([getattr(p, c) for p in parts]) for c in COOLING_COLUMNS))
    return cat, packs


# --------------------------------------------------------------------------- writing
def _atomic_write(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically, readable by all (data sets are shared)."""
    write_atomic(path, data, mode=0o644)


def cooling_csv_text(rows: CoolingRows) -> str:
    """``cooling_cycles.csv`` as text (header + one line per row)."""
    buf = io.StringIO()
    buf.write(",".join(COOLING_COLUMNS) + "\n")
    lines = (f"{p},{c},{t:.2f},{v:.4f},{e:.3f}\n" for p, c, t, v, e in zip(
        rows.pack_id.tolist(), rows.cycle.tolist(), rows.t_s.tolist(),
        rows.voltage_v.tolist(), rows.temp_c.tolist(), strict=True))
    buf.writelines(lines)
    return buf.getvalue()


def packs_csv_text(packs: Iterable[PackRecord]) -> str:
    return ",".join(PACKS_COLUMNS) + "\n" + "".join(
        f"{p.pack_id},{p.cycles_to_death}\n" for p in packs)


def write_stand(
    out_dir: str | os.PathLike[str],
    rows: CoolingRows,
    packs: Iterable[PackRecord],
    *,
    compress: bool = False,
) -> tuple[Path, Path]:
    """Write ``cooling_cycles.csv[.gz]`` and ``packs.csv`` into ``out_dir``; return the paths.

    ``compress`` gzips the cycles file (``mtime=0`` so the bytes are deterministic).
    """
    out = Path(out_dir)
    cycles_path = out / ("cooling_cycles.csv.gz" if compress else "cooling_cycles.csv")
    packs_path = out / "packs.csv"
    data = cooling_csv_text(rows).encode()
    if compress:
        data = gzip.compress(data, compresslevel=6, mtime=0)
    _atomic_write(cycles_path, data)
    _atomic_write(packs_path, packs_csv_text(packs).encode())
    return cycles_path, packs_path
