"""``firmware-sim charger``: bad input is one line on stderr and exit 2; help works."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from firmware_sim.cli import main


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["charger", "--packs", "0", "--out-dir", "{tmp}"], "--packs"),
        (["charger", "--packs", "abc", "--out-dir", "{tmp}"], "--packs"),
        (["charger", "--packs", "2"], "--out-dir"),
        (["charger", "--packs", "2", "--seed", "-3", "--out-dir", "{tmp}"], "--seed"),
        (["charger", "--packs", "2", "--out-dir", "{file}"], "--out-dir"),
        (["charger", "--packs", "2", "--out-dir", "{tmp}", "--ageing-acceleration", "0"],
         "acceleration"),
        (["charger", "--stream"], "--pack-seed"),
        (["charger", "--stream", "--pack-seed", "1", "--pack-id", "256"], "--pack-id"),
        (["charger", "--stream", "--pack-seed", "1", "--cycles", "0"], "--cycles"),
        (["charger", "--stream", "--pack-seed", "1", "--rate", "-1"], "--rate"),
        (["charger", "--stream", "--pack-seed", "1", "--realtime", "nan"], "--realtime"),
        (["charger", "--stream", "--pack-seed", "1", "--log", "{tmp}/x.nope"], "x.nope"),
        (["charger", "--stream", "--pack-seed", "1", "--can-interface", "udp_multicast"],
         "udp_multicast"),
        (["charger", "--stream", "--pack-seed", "1", "--packs", "0"], "--packs"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(argv, needle, tmp_path: Path, capsys) -> None:
    afile = tmp_path / "a_file"
    afile.write_text("x")
    argv = [a.format(tmp=tmp_path, file=afile) for a in argv]
    with pytest.raises(SystemExit) as exc:
        raise SystemExit(main(argv))
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert needle in err


def test_console_script_help_and_bad_input_without_traceback(tmp_path: Path) -> None:
    exe = Path(sys.executable).with_name("firmware-sim")
    ok = subprocess.run([str(exe), "charger", "--help"], capture_output=True, text=True,
                        timeout=60)
    assert ok.returncode == 0 and "--pack-seed" in ok.stdout and "--out-dir" in ok.stdout
    bad = subprocess.run([str(exe), "charger", "--stream", "--pack-seed", "1", "--cycles",
                          "-4"], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2
    assert bad.stderr.strip().count("\n") == 0 and "Traceback" not in bad.stderr
