"""MissionEnv lockstep speed: env.step() and env.actions() cost per step, per scenario.

Baseline (same run): one ``np.linalg.norm`` of a (3, 2) array — the price of a single small
numpy call — so the ratio says how many such calls a step costs.
Run: cd /work/main && .venv/bin/python benchmarks/bench_mission_env.py
"""

from __future__ import annotations

import time

import numpy as np

from firmware_sim.world.mission_env import MissionEnv


def bench(name: str, episodes: int = 40, **kw) -> tuple[float, float, int]:
    env = MissionEnv(name, seed=0, **kw)
    rng = np.random.default_rng(0)
    t_step = t_reset = 0.0
    n = 0
    for e in range(episodes):
        t0 = time.perf_counter()
        env.reset(e)
        t_reset += time.perf_counter() - t0
        done = False
        while not done:
            t0 = time.perf_counter()
            acts = env.actions()
            _, _, done, _ = env.step(acts[int(rng.integers(len(acts)))])
            t_step += time.perf_counter() - t0
            n += 1
    return t_step / n, t_reset / episodes, n


def main() -> None:
    x = np.ones((3, 2))
    reps = 20000
    t0 = time.perf_counter()
    for _ in range(reps):
        np.linalg.norm(x, axis=1)
    base = (time.perf_counter() - t0) / reps
    print(f"baseline np.linalg.norm((3,2)): {base * 1e6:.2f} us")
    for name, kw in (("corridor", {}), ("blocks", {}), ("city", {}),
                     ("city", {"info": "partial"}), ("blocks", {"action_space": "continuous"})):
        step, reset, n = bench(name, **kw)
        label = name + "".join(f" {k}={v}" for k, v in kw.items())
        print(f"{label:32s} actions()+step(): {step * 1e6:7.1f} us/step "
              f"({1 / step:8.0f} steps/s, {step / base:5.1f}x baseline); "
              f"reset(): {reset * 1e3:.2f} ms/episode; {n} steps")


if __name__ == "__main__":
    main()
