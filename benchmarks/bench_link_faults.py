"""MAVLink missions through a seeded fault proxy: completion, command retries and reward
against the loss-free run of the same world seeds, per fault kind and level.

Each run flies ``--episodes`` BLOCKS episodes with the pursuit planner (depth 2, 2 branches,
no time budget: its decisions depend only on what it observed) on an in-process ``HeliSim``
(speedup ``--speedup``) and an in-process ground station (``run_mavlink``) joined by
:class:`kestrel.mavlink.faultproxy.FaultProxy` on 127.0.0.1. World seed = proxy seed = s for
s in 0..``--seeds``-1; every faulty run is paired with the loss-free run of the same world
seed (the proxy with no faults), so the reward difference is the link's doing; the lockstep
run of the same seed (no link at all) is a second reference, and the loss-free row's
difference from it is the noise of flying in real time on a loaded machine. Rewards are the
vehicle's own episode totals (true world, read from the simulator object), of the episodes
after the first: the first also pays for the link's set-up (the ground station joins it once
GUIDED is acknowledged; each lost command try costs it 0.4 s of wall time, 10 s of simulated
time at speedup 25), reported separately as ``episode0_diff`` (against the lockstep run: the
loss-free run's first episode pays for the set-up too).

Margin (chosen here; the thesis studies no link faults): a fault level passes when every run
completes all its episodes with no unanswered command, and the mean reward over its seeds is
within ``--margin`` (default 100, one interception's bonus in BLOCKS) of the loss-free mean.

The baseline of the ``wall_ratio`` column is the loss-free run in the same invocation.

Run: cd /work/main && nice -n 10 .venv/bin/python benchmarks/bench_link_faults.py
(``--quick`` for a two-seed smoke run; ``--json FILE`` to keep the table.)
"""

from __future__ import annotations

import argparse
import json
import socket
import statistics
import threading
import time
from dataclasses import asdict, dataclass
from typing import Any

from firmware_sim.heli.sim import HeliSim, WorldConfig
from firmware_sim.world.mission_env import MissionEnv
from ground.missions.runner import MissionSettings, fly_episode, run_mavlink
from ground.planner.policies import geometry_from_config, make_planner
from kestrel.mavlink.faultproxy import FaultProfile, FaultProxy

#: the fault kinds and levels of the sweep: (kind, level label, profile)
SWEEP: tuple[tuple[str, str, FaultProfile], ...] = (
    ("none", "0", FaultProfile()),
    ("loss", "10%", FaultProfile(loss=0.10)),
    ("loss", "20%", FaultProfile(loss=0.20)),
    ("loss", "30%", FaultProfile(loss=0.30)),
    ("corruption", "10%", FaultProfile(corrupt=0.10)),
    ("reordering", "20%", FaultProfile(reorder=0.20)),
    ("duplication", "20%", FaultProfile(duplicate=0.20)),
    ("burst loss", "~17% in bursts of 4", FaultProfile(burst_enter=0.05, burst_exit=0.25)),
    ("mixed", "20% loss + 10% corrupt + 5% dup/reorder",
     FaultProfile(loss=0.2, corrupt=0.1, duplicate=0.05, reorder=0.05)),
)


@dataclass
class RunResult:
    kind: str
    level: str
    seed: int
    completed: int
    vehicle_rewards: list[float]
    ground_rewards: list[float]
    command_retries: int
    commands_unanswered: int
    commands_sent: int
    lost_command_frames: int
    lost_datagrams: int
    bad_crc: int
    wall_s: float


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _udp_bound(port: int) -> bool:
    with open("/proc/net/udp") as f:
        return f":{port:04X} " in f.read()


def fly(kind: str, level: str, profile: FaultProfile, seed: int, args: argparse.Namespace
        ) -> RunResult:
    """One mission of ``args.episodes`` episodes through the proxy."""
    gport = _free_udp_port()
    settings = MissionSettings("blocks", "pursuit", args.episodes, seed=seed, depth=2,
                               budget_ms=None, max_branches=2)
    box: dict[str, Any] = {}

    def ground() -> None:
        try:
            box["out"] = run_mavlink(settings, f"udpin:127.0.0.1:{gport}",
                                     vehicle_timeout_s=30.0)
        except Exception as exc:  # noqa: BLE001 - reported as an incomplete run
            box["error"] = exc

    t0 = time.perf_counter()
    g = threading.Thread(target=ground, daemon=True)
    g.start()
    while not _udp_bound(gport) and g.is_alive():
        time.sleep(0.01)
    with FaultProxy(gport, profile, seed) as proxy:
        sim = HeliSim("blocks", seed, f"udpout:127.0.0.1:{proxy.vehicle_port}",
                      speedup=args.speedup, world=WorldConfig(episodes=args.episodes)).start()
        g.join(args.episodes * 120)
        sim.stop()
        lost_cmd = sum(proxy.undelivered(d, m) for d, m in
                       (("to_vehicle", "COMMAND_LONG"), ("to_ground", "COMMAND_ACK")))
        lost = sum(v for k, v in proxy.totals().items()
                   if k in ("dropped", "burst_dropped", "corrupted"))
    wall = time.perf_counter() - t0
    if "out" not in box:
        return RunResult(kind, level, seed, 0, list(sim.episode_rewards), [], 0, 0, 0,
                         lost_cmd, lost, 0, wall)
    runs, out = box["out"]
    st = out.link_stats
    return RunResult(kind, level, seed, len(runs[0]), list(sim.episode_rewards),
                     out.ground_rewards, st.get("command_retries", 0),
                     st.get("commands_unanswered", 0), st.get("commands_sent", 0), lost_cmd,
                     lost, st.get("bad_crc", 0), wall)


def lockstep_rewards(seed: int, episodes: int) -> list[float]:
    """The same world seed and planner in lockstep, no link: the ideal loss-free run."""
    env = MissionEnv("blocks", seed=seed)
    planner = make_planner("pursuit", geometry_from_config(env.config), depth=2,
                           budget_ms=None, max_branches=2, seed=seed)
    return [fly_episode(env, planner, e).total for e in range(episodes)]


def _mean_reward(r: RunResult, episodes: int, first: int = 1) -> float:
    """Mean vehicle reward of episodes ``first``..``episodes``-1 of a run (NaN if none)."""
    got = r.vehicle_rewards[first:episodes]
    return statistics.fmean(got) if got else float("nan")


def summarise(results: list[RunResult], episodes: int, margin: float) -> list[dict[str, Any]]:
    """One row per fault level: completion, retries, reward and its difference from the
    loss-free runs of the same seeds (and from the lockstep runs, no link at all)."""
    lock_runs = {s: lockstep_rewards(s, episodes) for s in {r.seed for r in results}}
    lock = {s: statistics.fmean(v[1:]) for s, v in lock_runs.items()}
    base = {r.seed: _mean_reward(r, episodes) for r in results if r.kind == "none"}
    base_mean = statistics.fmean(base.values())
    rows = []
    for kind, level, _ in SWEEP:
        rs = [r for r in results if r.kind == kind and r.level == level]
        if not rs:
            continue
        means = [_mean_reward(r, episodes) for r in rs]
        diffs = [m - base[r.seed] for m, r in zip(means, rs, strict=True)]
        diffs0 = [_mean_reward(r, 1, 0) - lock_runs[r.seed][0] for r in rs]
        ok = all(r.completed == episodes and r.commands_unanswered == 0 for r in rs)
        mean = statistics.fmean(means)
        rows.append({
            "kind": kind, "level": level, "seeds": len(rs),
            "completed": f"{sum(r.completed == episodes for r in rs)}/{len(rs)}",
            "mean_reward": round(mean, 1),
            "diff_vs_loss_free": round(statistics.fmean(diffs), 1),
            "worst_seed_diff": round(min(diffs), 1),
            "diff_vs_lockstep": round(statistics.fmean(
                m - lock[r.seed] for m, r in zip(means, rs, strict=True)), 1),
            "episode0_diff": round(statistics.fmean(diffs0), 1),
            "retries_total": sum(r.command_retries for r in rs),
            "lost_command_frames": sum(r.lost_command_frames for r in rs),
            "lost_datagrams": sum(r.lost_datagrams for r in rs),
            "wall_ratio": round(statistics.fmean(r.wall_s for r in rs)
                                / statistics.fmean(r.wall_s for r in results
                                                   if r.kind == "none"), 2),
            "within_margin": bool(ok and abs(mean - base_mean) <= margin),
        })
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--speedup", type=float, default=25.0)
    ap.add_argument("--margin", type=float, default=100.0)
    ap.add_argument("--kinds", default=None, help="comma-separated fault kinds (default all)")
    ap.add_argument("--quick", action="store_true", help="2 seeds, 2 episodes")
    ap.add_argument("--json", default=None, help="write the rows and runs here")
    args = ap.parse_args()
    if args.quick:
        args.seeds, args.episodes = 2, 2
    kinds = None if args.kinds is None else {"none", *args.kinds.split(",")}
    results = []
    for kind, level, profile in SWEEP:
        if kinds is not None and kind not in kinds:
            continue
        for seed in range(args.seeds):
            r = fly(kind, level, profile, seed, args)
            results.append(r)
            print(f"{kind:12s} {level:10s} seed {seed}: {r.completed}/{args.episodes} "
                  f"episodes, vehicle {r.vehicle_rewards}, ground {r.ground_rewards}, "
                  f"retries {r.command_retries} (lost command frames {r.lost_command_frames}), "
                  f"{r.wall_s:.1f} s", flush=True)
    rows = summarise(results, args.episodes, args.margin)
    cols = list(rows[0])
    print("| " + " | ".join(cols) + " |")
    print("|" + "---|" * len(cols))
    for row in rows:
        print("| " + " | ".join(str(row[c]) for c in cols) + " |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"settings": {k: v for k, v in vars(args).items() if k != "json"},
                       "margin_chosen_here": args.margin, "rows": rows,
                       "runs": [asdict(r) for r in results]}, f, indent=1)


if __name__ == "__main__":
    main()
