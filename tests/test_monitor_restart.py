"""Kill-and-restart: SIGKILL the monitor process at random instants, restart it on the same
replayed log and state directory, and compare with an uninterrupted run.

What must hold (onboard.monitor.state): no completed cycle is lost or applied twice (the final
per-pack state -- tracker distribution, cycle count, last health -- equals the uninterrupted
run's exactly), and the replacement alert is sent exactly once, except that a kill in the few
milliseconds between sending it and recording it makes the restarted monitor send it again,
marked "(after restart, may be a repeat)" -- never dropped, never silently duplicated.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from test_monitor_support import alert_threshold, recorded_log, trained_model_path

VENV_BIN = Path(sys.executable).parent
N_KILLS = 3


def _cmd(state: Path, w: float, summary: Path) -> list[str]:
    return [str(VENV_BIN / "onboard"), "monitor", "--model", str(trained_model_path()),
            "--replay", str(recorded_log()), "--state", str(state), "--threshold-w", str(w),
            "--json", str(summary)]


def _persisted_cycle(state: Path) -> int:
    try:
        return int(read_state(state)[1]["last_cycle"])
    except (OSError, ValueError):  # not there yet (a torn read is impossible: os.replace)
        return -1


def _alert_lines(out: str) -> list[str]:
    return [ln for ln in out.splitlines() if ln.startswith("ALERT")]


@pytest.mark.slow
def test_sigkill_at_random_instants_then_restart_matches_uninterrupted_run(tmp_path: Path
                                                                          ) -> None:
    w = alert_threshold(20)
    env = {**os.environ, "CAN_INTERFACE": ""}
    ref = subprocess.run(_cmd(tmp_path / "ref", w, tmp_path / "ref.json"), capture_output=True,
                         text=True, timeout=120, env=env)
    assert ref.returncode == 0, ref.stderr
    ref_alerts = _alert_lines(ref.stdout)
    assert len(ref_alerts) == 1
    ref_state = read_state(tmp_path / "ref")[1]

    rng = np.random.default_rng(2026)
    state = tmp_path / "killed"
    outputs: list[str] = []
    # kill points: after a random number of further cycles has been persisted, plus a random
    # delay of up to ~2 cycles' work, so kills land anywhere in frame intake, model update,
    # state write or frame sending -- including around the alert cycle
    targets = np.sort(rng.choice(np.arange(3, 38), size=N_KILLS, replace=False))
    for target in targets:
        p = subprocess.Popen(_cmd(state, w, tmp_path / "k.json"), stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, env=env)
        t_end = time.monotonic() + 60
        while p.poll() is None and time.monotonic() < t_end:
            if _persisted_cycle(state) >= target:
                break
            time.sleep(0.002)
        time.sleep(float(rng.uniform(0.0, 0.06)))
        assert p.poll() is None, "the run ended before it could be killed"
        p.send_signal(signal.SIGKILL)
        out, err = p.communicate(timeout=60)
        assert p.returncode == -signal.SIGKILL, err
        outputs.append(out)
        # whatever instant the kill hit, the state on disk is a complete, loadable file
        assert _persisted_cycle(state) >= target
    final = subprocess.run(_cmd(state, w, tmp_path / "final.json"), capture_output=True,
                           text=True, timeout=120, env=env)
    assert final.returncode == 0, final.stderr
    outputs.append(final.stdout)

    got = read_state(state)[1]
    assert got == ref_state  # no cycle lost, none applied twice, same alert record
    marker = " (after restart, may be a repeat)"
    lines = [ln for out in outputs for ln in _alert_lines(out)]
    assert {ln.replace(marker, "") for ln in lines} == set(ref_alerts)  # never dropped
    assert len([ln for ln in lines if marker not in ln]) <= 1  # never silently repeated
    for i, out in enumerate(outputs):  # a marked alert only first thing after a restart
        marked = [ln for ln in _alert_lines(out) if marker in ln]
        if marked:
            assert i > 0 and _alert_lines(out)[0] == marked[0] and len(marked) == 1
    s = json.loads((tmp_path / "final.json").read_text())
    assert s["packs"]["1"]["cycles_processed"] == ref_state["cycles_processed"]
