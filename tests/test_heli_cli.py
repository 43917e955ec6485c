"""``firmware-sim heli`` command line: bad input is one line and exit 2; a short run exits 0."""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

import pytest

BIN = Path(sys.executable).parent / "firmware-sim"


def run(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([str(BIN), "heli", *args], capture_output=True, text=True,
                          timeout=timeout)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("args", [
    ["--scenario", "nowhere"],
    ["--scenario", "tracks:/nonexistent/trips.csv"],
    ["--scenario", "blocks", "--speedup", "-3"],
    ["--scenario", "blocks", "--speedup", "nan"],
    ["--scenario", "blocks", "--origin", "abc"],
    ["--scenario", "blocks", "--signing-key-file", "/nonexistent/key"],
    ["--scenario", "blocks", "--episodes", "0"],
    ["--scenario", "blocks", "--mavlink", "bogus:xyz"],
    ["--seed", "1"],
])
def test_bad_input_one_line_exit_2(args, tmp_path):
    r = run(*args)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "error" in lines[0] and "Traceback" not in r.stderr


def test_bad_key_file_and_bad_tracks_file(tmp_path):
    key = tmp_path / "key"
    key.write_text("00ff")
    r = run("--scenario", "blocks", "--signing-key-file", str(key))
    assert r.returncode == 2 and "signing key" in r.stderr
    bad = tmp_path / "t.csv"
    bad.write_text("track_id,t_s,x_m,y_m\na,0,0,zz\n")
    r = run("--scenario", f"tracks:{bad}")
    assert r.returncode == 2 and "t.csv" in r.stderr and len(r.stderr.splitlines()) == 1


def test_short_run_exits_zero(tmp_path):
    port = free_udp_port()
    r = run("--scenario", "corridor", "--mavlink", f"udpout:127.0.0.1:{port}",
            "--speedup", "100", "--duration", "120", "--tlog", str(tmp_path / "x.tlog"))
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "x.tlog").stat().st_size > 0
    assert "episode" in r.stderr
