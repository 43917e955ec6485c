"""Every console script has --help, and bad usage is one line on stderr with exit 2."""

from __future__ import annotations

import subprocess
import sys

import pytest

SCRIPTS = {"firmware-sim": "firmware_sim.cli", "onboard": "onboard.cli", "ground": "ground.cli"}


def _run(module: str, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", module, *args], capture_output=True,
                          text=True, timeout=60)


@pytest.mark.parametrize("module", SCRIPTS.values())
def test_help_exits_zero(module):
    out = _run(module, "--help")
    assert out.returncode == 0 and "usage:" in out.stdout


@pytest.mark.parametrize("module", SCRIPTS.values())
def test_unknown_command_is_one_line_and_exit_2(module):
    out = _run(module, "no-such-command")
    assert out.returncode == 2
    assert len(out.stderr.strip().splitlines()) == 1
    assert "Traceback" not in out.stderr
