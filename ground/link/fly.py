"""A small MAVLink mission driver: ``python -m ground.link.fly`` (tests, demos, smoke checks).

Flies ``--episodes`` episodes of a running ``firmware-sim heli`` through
:class:`~ground.link.remote_env.MavlinkMissionEnv` with :class:`LastSeenPursuit` — the
thesis's pursuit baseline without search (§3.3.3: go to the last observed location of the
nearest target not yet intercepted) — keeping progress in ``--state DIR`` so a killed and
restarted driver resumes. The mission runner (``ground mission --mavlink``) uses the same
environment with the real planners; this driver exists so the link can be exercised alone.

Exit codes: 0 done; 1 link failure (one line on stderr); 2 bad usage / input.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from onboard.cli_support import InputError, OneLineParser, common_options, run_main


class LastSeenPursuit:
    """Pick the move whose next position is closest to the last observed (or alerted)
    position of the nearest target not yet intercepted; stay when none is known."""

    def __init__(self) -> None:
        self.last: dict[str, np.ndarray] = {}

    def begin(self, env: Any, obs: Any) -> None:
        self.last = {a.track_id: np.asarray(a.xy, float) for a in env.alerts()}
        self.observe(obs)

    def observe(self, obs: Any) -> None:
        for tid, p, caught in zip(obs.track_ids, obs.targets, obs.intercepted, strict=True):
            if caught:
                self.last.pop(tid, None)
            elif p is not None:
                self.last[tid] = np.asarray(p, float)

    def act(self, env: Any, obs: Any) -> Any:
        acts = env.actions()
        here = np.asarray(obs.heli_xy, float)
        if not self.last:
            return min(acts, key=lambda a: getattr(a, "cells", 0))
        goal = min(self.last.values(), key=lambda p: math.dist(p, here))
        return min(acts, key=lambda a: math.dist(env.next_heli_xy(here, a)[0], goal))


def fly(env: Any, episodes: int, *, start: int | None = None,
        quiet: bool = False) -> list[dict[str, Any]]:
    """Fly episodes ``start`` … ``episodes − 1``; ``start`` defaults to the progress's
    ``next_episode`` (0 without progress)."""
    prog = env.progress
    if start is None:
        start = prog.next_episode if prog is not None else 0
    out = []
    policy = LastSeenPursuit()
    e = start
    while e < episodes:
        obs = env.reset(e)
        e = env.episode
        if e >= episodes:
            break
        policy.begin(env, obs)
        done, steps, info = False, 0, {}
        while not done:
            obs, r, done, info = env.step(policy.act(env, obs))
            policy.observe(obs)
            steps += len(info["steps"])
        total = float(info["episode_reward"])
        rec = {"episode": e, "reward": total, "vehicle_reward": info.get(
            "vehicle_episode_reward"), "steps": steps}
        out.append(rec)
        if not quiet:
            print(f"episode {e}: reward {total:g} (vehicle {rec['vehicle_reward']}), "
                  f"{steps} steps", flush=True)
        e += 1
    return out


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog="python -m ground.link.fly", parents=[common_options()],
                      description=__doc__.split("\n\n")[0])
    p.add_argument("--mavlink", default="udpin:127.0.0.1:14550", metavar="URL")
    p.add_argument("--scenario", required=True)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--episodes", type=int, required=True)
    p.add_argument("--state", type=Path, default=None, metavar="DIR")
    p.add_argument("--signing-key-file", type=Path, default=None)
    p.add_argument("--timeout", type=float, default=20.0,
                   help="seconds to wait for the vehicle / a world step")
    p.add_argument("--json", type=Path, default=None, help="write the episode results here")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    from ground.link.link import LinkError
    from ground.link.remote_env import make_remote_env
    from ground.link.signing import read_key

    if args.episodes < 1:
        raise InputError("--episodes must be >= 1")
    if not args.timeout > 0:
        raise InputError("--timeout must be > 0")
    key = read_key(args.signing_key_file) if args.signing_key_file else None
    env = make_remote_env(args.mavlink, args.scenario, args.seed, key,
                          state_dir=None if args.state is None else str(args.state),
                          vehicle_timeout_s=args.timeout)
    try:
        res = fly(env, args.episodes, quiet=args.quiet)
    except LinkError as exc:
        sys.stderr.write(f"ground.link.fly: {exc}\n")
        return 1
    finally:
        env.close()
    if args.json is not None:
        args.json.write_text(json.dumps({"episodes": res, "stats": dict(env.stats),
                                         "link": dict(env.link.stats)}, indent=1))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return run_main(build_parser, argv)


if __name__ == "__main__":
    sys.exit(main())
