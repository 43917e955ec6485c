"""The K-pack test-stand data set (cooling_cycles.csv, packs.csv)."""

from __future__ import annotations

import csv
import gzip
from pathlib import Path

import numpy as np

from firmware_sim.charger.dataset import (
    COOLING_COLUMNS,
    PACKS_COLUMNS,
    pack_seeds,
    simulate_pack,
    simulate_stand,
    write_stand,
)
from firmware_sim.charger.pack import PackDesign
from firmware_sim.cli import main

FAST = PackDesign(acceleration=25.0)


def _read(path: Path) -> list[list[str]]:
    opener = gzip.open if path.suffix == ".gz" else open
    with opener(path, "rt", newline="") as f:
        return list(csv.reader(f))


def test_written_files_have_the_design_columns_and_consistent_lives(tmp_path: Path) -> None:
    rows, packs = simulate_stand(3, 4, design=FAST)
    cycles_path, packs_path = write_stand(tmp_path, rows, packs)
    assert cycles_path.name == "cooling_cycles.csv" and packs_path.name == "packs.csv"
    cyc = _read(cycles_path)
    assert tuple(cyc[0]) == COOLING_COLUMNS == ("pack_id", "cycle", "t_s", "voltage_v", "temp_c")
    data = np.array(cyc[1:], dtype=float)
    assert len(data) == len(rows)
    pk = _read(packs_path)
    assert tuple(pk[0]) == PACKS_COLUMNS == ("pack_id", "cycles_to_death")
    lives = {int(a): int(b) for a, b in pk[1:]}
    assert sorted(lives) == [1, 2, 3]
    for pid, life in lives.items():
        d = data[data[:, 0] == pid]
        assert d[:, 1].min() == 1
        assert d[:, 1].max() == life  # remaining life 0 on the last recorded cycle
        assert set(np.unique(d[:, 1]).astype(int)) == set(range(1, life + 1))
        assert np.all(d[:, 2] >= 0) and np.all(d[:, 2] < 2000)
        per_cycle = np.bincount(d[:, 1].astype(int))[1:]
        assert per_cycle.min() > 40 and len(set(per_cycle.tolist())) > 1
    assert not list(tmp_path.glob(".*tmp")), "temporary files must not be left behind"


def test_pack_seeds_are_spawned_so_prefixes_agree() -> None:
    a = pack_seeds(0, 3)
    b = pack_seeds(0, 5)
    ra, pa = simulate_pack(a[1], 2, design=FAST, max_cycles=3)
    rb, pb = simulate_pack(b[1], 2, design=FAST, max_cycles=3)
    assert np.array_equal(ra.voltage_v, rb.voltage_v) and pa == pb
    assert not pa.died and pa.cycles_to_death == 3


def test_cli_is_deterministic_and_gzip_holds_the_same_rows(tmp_path: Path) -> None:
    args = ["charger", "--packs", "2", "--seed", "3", "--ageing-acceleration", "30", "--quiet"]
    assert main([*args, "--out-dir", str(tmp_path / "a")]) == 0
    assert main([*args, "--out-dir", str(tmp_path / "b")]) == 0
    assert main([*args, "--out-dir", str(tmp_path / "c"), "--gzip"]) == 0
    for name in ("cooling_cycles.csv", "packs.csv"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    gz = tmp_path / "c" / "cooling_cycles.csv.gz"
    assert gzip.decompress(gz.read_bytes()) == (tmp_path / "a" / "cooling_cycles.csv").read_bytes()
    assert main([*args, "--seed", "4", "--out-dir", str(tmp_path / "d")]) == 0  # last wins
    other = (tmp_path / "d" / "cooling_cycles.csv").read_bytes()
    assert other != (tmp_path / "a" / "cooling_cycles.csv").read_bytes()
