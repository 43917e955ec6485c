"""The headless rerun helper writes a .rrd that rerun itself verifies."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import rerun as rr

from kestrel.recording import open_recording, rrd_path


def _rerun_cli() -> str:
    exe = Path(sys.executable).with_name("rerun")
    return str(exe) if exe.exists() else (shutil.which("rerun") or "rerun")


def test_recording_writes_a_verifiable_rrd_under_logs(tmp_path, monkeypatch):
    monkeypatch.setenv("KESTREL_LOGS", str(tmp_path / "logs"))
    with open_recording("run 1", "unit") as rec:
        for i in range(5):
            rec.set_time("sim_time", duration=float(i))
            rec.log("series/x", rr.Scalars(float(i * i)))
        rec.log("log", rr.TextLog("hello"))
    path = rrd_path("run 1", "unit")
    assert path == tmp_path / "logs" / "run_1" / "unit.rrd"
    assert path.stat().st_size > 0
    out = subprocess.run([_rerun_cli(), "rrd", "verify", str(path)], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "1 file verified" in (out.stdout + out.stderr)
    printed = subprocess.run([_rerun_cli(), "rrd", "print", str(path)], capture_output=True,
                             text=True, timeout=60)
    assert "series/x" in printed.stdout + printed.stderr
