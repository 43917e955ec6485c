"""The ground station's saved learning across a SIGKILL between saving the model and saving
the progress that names it (ground.missions.model_state.persist_learning).

A child process learns BLOCKS episodes in lockstep and persists after each one exactly as
``run_mavlink`` does; it SIGKILLs itself at a seeded episode and instant: after the model file
is written and before the progress is (``between``), or after the progress and before older
model files are removed (``after``). The restart must find a consistent pair: the progress
names a model file that exists, loads, and has learned the number of tracks the progress says.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from ground.link.progress import MissionProgress
from ground.missions.model_state import load_planner_model

CHILD = r"""
import os, signal, sys
from pathlib import Path
from firmware_sim.world.mission_env import MissionEnv
from ground.link.progress import MissionProgress
from ground.missions import model_state
from ground.missions.runner import fly_episode
from ground.planner.policies import geometry_from_config, make_planner

state, name, kill_episode, when = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4]
env = MissionEnv("blocks", seed=0, max_steps=12)
planner = make_planner(name, geometry_from_config(env.config), depth=2, budget_ms=None,
                       max_branches=2, seed=0)
prog = MissionProgress.open(state, "blocks", 0)
real_save, real_unlink = MissionProgress.save, Path.unlink
for e in range(4):
    fly_episode(env, planner, e)
    prog.begin(e, 1)
    prog.finish(0.0, None)
    prog.save()
    if e == kill_episode and when == "between":
        MissionProgress.save = lambda self: os.kill(os.getpid(), signal.SIGKILL)
    if e == kill_episode and when == "after":
        Path.unlink = lambda self, missing_ok=False: os.kill(os.getpid(), signal.SIGKILL)
    model_state.persist_learning(planner, prog, state, e + 1)
    MissionProgress.save, Path.unlink = real_save, real_unlink
"""


def _run(state: Path, name: str, episode: int, when: str) -> int:
    r = subprocess.run([sys.executable, "-c", CHILD, str(state), name, str(episode), when],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode in (0, -signal.SIGKILL), r.stderr
    return r.returncode


def _planner(name: str):
    from firmware_sim.world.mission_env import MissionEnv
    from ground.planner.policies import geometry_from_config, make_planner

    env = MissionEnv("blocks", seed=0, max_steps=12)
    return make_planner(name, geometry_from_config(env.config), depth=2, budget_ms=None,
                        max_branches=2, seed=0)


@pytest.mark.slow
@pytest.mark.parametrize(("episode", "when"), [(0, "between"), (1, "between"), (2, "between"),
                                               (1, "after"), (2, "after")])
def test_kill_between_model_and_progress_leaves_a_consistent_pair(tmp_path, episode, when
                                                                  ) -> None:
    state = tmp_path / "state"
    assert _run(state, "markov", episode, when) == -signal.SIGKILL
    prog = MissionProgress.open(state, "blocks", 0)
    assert len(prog.totals) == episode + 1  # the episode itself was recorded
    models = sorted(p.name for p in state.glob("model_*"))
    if when == "between":
        # the new model is on disk, the progress still names the previous one (or none)
        assert f"model_markov-e{episode + 1}.json" in models
        want = None if episode == 0 else f"model_markov-e{episode}.json"
        assert prog.model_path == want
        if want is not None:
            assert prog.extra["model_episodes"] == episode
    else:
        assert prog.model_path == f"model_markov-e{episode + 1}.json"
        assert prog.extra["model_episodes"] == episode + 1
    if prog.model_path is not None:
        doc = json.loads((state / prog.model_path).read_text())
        planner = _planner("markov")
        load_planner_model(planner, state / prog.model_path, prog.extra["model_n_learned"])
        assert len(doc["trajectories"]) == prog.extra["model_n_learned"]
        assert len(planner.predictor.model.trajectories_) == prog.extra["model_n_learned"]
    # the restart goes on and ends with one model file, the one the progress names
    assert _run(state, "markov", -1, "none") == 0
    final = MissionProgress.open(state, "blocks", 0)
    assert sorted(p.name for p in state.glob("model_*")) == [final.model_path]
