"""Loader tests for cooling_cycles.csv / packs.csv (the test-stand data formats)."""

from __future__ import annotations

import gzip
from pathlib import Path

import numpy as np
import pytest

from kestrel.cli import InputError
from onboard.health.data import load_cycles, load_dataset, load_packs, remaining_lives

HEADER = "pack_id,cycle,t_s,voltage_v,temp_c\n"


def _write(p: Path, text: str, gz: bool = False) -> Path:
    if gz:
        p.write_bytes(gzip.compress(text.encode()))
    else:
        p.write_text(text)
    return p


def _rows(pack: str, cycle: int, n: int, t0: float = 0.0) -> str:
    return "".join(f"{pack},{cycle},{t0 + 10 * k:.1f},{8.0 - 0.01 * k:.4f},{30 + 0.1 * k:.2f}\n"
                   for k in range(n))


def test_groups_sorted_and_values(tmp_path: Path) -> None:
    text = HEADER + _rows("B", 1, 4) + _rows("A", 2, 3) + _rows("A", 1, 6)
    cyc = load_cycles(_write(tmp_path / "cooling_cycles.csv", text))
    assert [(c.pack_id, c.cycle, len(c.t)) for c in cyc] == [("A", 1, 6), ("A", 2, 3),
                                                             ("B", 1, 4)]
    np.testing.assert_allclose(cyc[0].t, 10.0 * np.arange(6))
    np.testing.assert_allclose(cyc[0].v, 8.0 - 0.01 * np.arange(6))
    np.testing.assert_allclose(cyc[0].e, 30 + 0.1 * np.arange(6))


def test_gzip_by_magic_extra_columns_any_order(tmp_path: Path) -> None:
    text = "temp_c,junk,voltage_v,t_s,cycle,pack_id\n" + "".join(
        f"{30 + k},x,{8 - 0.1 * k},{5.0 * k},0,P\n" for k in range(5))
    p = _write(tmp_path / "data.csv", text, gz=True)  # no .gz suffix: detected by magic
    (c,) = load_cycles(p)
    assert c.pack_id == "P" and c.cycle == 0
    np.testing.assert_allclose(c.e, 30 + np.arange(5))
    packs = load_packs(_write(tmp_path / "packs.csv.gz", "x,cycles_to_death,pack_id\n1,9,P\n",
                              gz=True))
    assert packs == {"P": 9}


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        (HEADER + "A,1,0,8.0,30\nA,1,10,abc,30\n", "cooling_cycles.csv:3: voltage_v 'abc' is"),
        (HEADER + "A,1,0,8.0,30\nA,1,10,8.0\n", "cooling_cycles.csv:3: expected at least 5"),
        (HEADER + "A,1.5,0,8.0,30\n", "cooling_cycles.csv:2: cycle '1.5' is not an integer"),
        (HEADER + "A,1,0,8.0,nan\n", "cooling_cycles.csv:2: temp_c 'nan' is not a finite"),
        ("pack_id,cycle,t_s,temp_c\nA,1,0,3\n", "cooling_cycles.csv:1: missing column(s) "
                                                "voltage_v"),
        ("", "cooling_cycles.csv:1: empty file"),
        (HEADER, "cooling_cycles.csv: no data rows"),
        (HEADER + "A,1,0,8,30\nB,1,0,8,30\nA,1,20,8,30\nA,1,10,8,30\n",
         "cooling_cycles.csv:5: t_s 10.0 decreases within pack 'A' cycle 1"),
    ],
)
def test_malformed_cycles_name_file_and_line(tmp_path: Path, text: str, fragment: str) -> None:
    with pytest.raises(InputError) as ei:
        load_cycles(_write(tmp_path / "cooling_cycles.csv", text))
    assert fragment in str(ei.value)
    assert "\n" not in str(ei.value)


def test_malformed_packs(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"packs.csv:3: duplicate pack_id 'A'"):
        load_packs(_write(tmp_path / "packs.csv", "pack_id,cycles_to_death\nA,3\nA,4\n"))
    with pytest.raises(InputError, match=r"packs.csv:2: cycles_to_death 'x' is not a number"):
        load_packs(_write(tmp_path / "packs.csv", "pack_id,cycles_to_death\nA,x\n"))


def test_pack_without_life_and_cycle_after_death(tmp_path: Path) -> None:
    cp = _write(tmp_path / "cooling_cycles.csv", HEADER + _rows("A", 1, 6) + _rows("B", 1, 6))
    pp = _write(tmp_path / "packs.csv", "pack_id,cycles_to_death\nA,10\n")
    with pytest.raises(InputError, match="pack.s. B have no cycles_to_death"):
        load_dataset(cp, pp)
    pp = _write(tmp_path / "packs.csv", "pack_id,cycles_to_death\nA,10\nB,0\n")
    with pytest.raises(InputError, match="cycle 1 is after its cycles_to_death 0"):
        load_dataset(cp, pp)


def test_remaining_life_from_zero_or_one(tmp_path: Path) -> None:
    cp = _write(tmp_path / "c.csv", HEADER + _rows("A", 0, 6) + _rows("A", 1, 6))
    cyc = load_cycles(cp)
    np.testing.assert_array_equal(remaining_lives(cyc, {"A": 5}), [5, 4])


def test_cli_bad_file_exits_2_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                       ) -> None:
    from onboard.cli import main

    cp = _write(tmp_path / "cooling_cycles.csv", HEADER + "A,1,0,8.0,30\nA,1,10,abc,30\n")
    pp = _write(tmp_path / "packs.csv", "pack_id,cycles_to_death\nA,10\n")
    rc = main(["train", "--cycles", str(cp), "--packs", str(pp), "--out",
               str(tmp_path / "m.json"), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert err.count("\n") == 0 and "cooling_cycles.csv:3: voltage_v 'abc'" in err
