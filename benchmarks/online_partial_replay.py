"""Online DPGP learning from partially observed BLOCKS tracks, without the planner.

    python benchmarks/online_partial_replay.py VARIANT SEED EPISODES [KEY=VALUE,...]
    python benchmarks/online_partial_replay.py fly SEED EPISODES OUT.json
    python benchmarks/online_partial_replay.py tracks OUT.json

``fly`` flies a BLOCKS mission with the DPGP planner (``make_planner``, lockstep) and saves
every track it learns from, at each episode's end (observed flags and observer positions,
JSON); ``tracks`` learns those tracks again as the planner does
(``DPGPPredictor.learn``: the first with ``fit``, tracks with gaps with Algorithm 2),
printing the pattern count after each episode, as the flight's own counts are printed.

VARIANT: ``add_partial`` (Algorithm 2 online, as the mission planner learns) or ``observed``
(observed runs only, no completion), each with the suffix ``_nowait`` for tracks that end
when the target reaches its destination, as the mission world's do (it makes a target
inactive, never seen, outside its track's time span). Without the suffix each track goes on,
waiting at its destination, until the episode ends. Each episode draws 3 BLOCKS targets
(``sample_episode``); a synthetic observer flies at 10 m/s towards the nearest target (70 %)
or a random one and sees within 250 m, for 60 steps of 10 s. The DPGP is the ``mission``
preset with the overrides given (dotted names, numbers). Prints the pattern count after
every episode, then α, the pattern sizes, the adjusted Rand index of the learned
assignments against the true routes (``above-j`` / ``below-j``, 6 in all; 1 = the same
partition, 0 = chance) and the wall time.
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np
from sklearn.metrics import adjusted_rand_score

from firmware_sim.world.scenarios import get_scenario
from ground.belief.predictor import dpgp_add_partial
from ground.motion.dpgp import DPGP
from kestrel.tracks.trajectory import Trajectory

R_OBS, V_HELI, STEP, MAX_STEPS = 250.0, 10.0, 10.0, 60
VARIANTS = ("add_partial", "observed", "add_partial_nowait", "observed_nowait")


def observer_path(pos: np.ndarray, start: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Observer positions on the step grid: towards the nearest target (70 %) or a random
    one, at most ``V_HELI`` m/s; ``pos (targets, steps, 2)``."""
    heli = np.zeros((pos.shape[1], 2))
    heli[0] = start
    for k in range(1, len(heli)):
        d = np.linalg.norm(pos[:, k - 1] - heli[k - 1], axis=1)
        j = int(np.argmin(d)) if rng.random() < 0.7 else int(rng.integers(len(pos)))
        step = pos[j, k - 1] - heli[k - 1]
        n = float(np.linalg.norm(step))
        heli[k] = heli[k - 1] + (step if n <= V_HELI * STEP else step / n * V_HELI * STEP)
    return heli


def episode_tracks(trs: list[Trajectory], labels: list[str], grid: np.ndarray,
                   heli: np.ndarray, ep: int, wait: bool
                   ) -> list[tuple[Trajectory, np.ndarray, str]]:
    """Each target's track with its observed flags, the observer's positions and the true
    route."""
    out = []
    for tr, lab in zip(trs, labels, strict=True):
        tt = tr.t[tr.t <= grid[-1]]
        xy = tr.xy[: len(tt)]
        if wait:
            tt = np.r_[tt, np.arange(tt[-1] + STEP, grid[-1] + 1e-9, STEP)]
            xy = np.vstack([xy, np.repeat(xy[-1:], len(tt) - len(xy), 0)])
        ob = np.column_stack([np.interp(tt, grid, heli[:, 0]), np.interp(tt, grid, heli[:, 1])])
        seen = np.linalg.norm(xy - ob, axis=1) <= R_OBS
        if seen.sum() >= 2:
            out.append((Trajectory(f"{tr.track_id}-{ep}", tt, xy, seen), ob, lab))
    return out


def fly(seed: int, n_ep: int, out: str) -> None:
    """Fly ``n_ep`` BLOCKS episodes with the DPGP planner; save its tracks to ``out``."""
    from firmware_sim.world.mission_env import MissionEnv
    from ground.missions.runner import fly_episode
    from ground.planner.policies import geometry_from_config, make_planner

    env = MissionEnv("blocks", seed=seed)
    planner = make_planner("dpgp", geometry_from_config(env.config), seed=seed)
    learn, recs, totals, counts = planner.end_episode, [], [], []

    def end_episode() -> None:
        for tid, b in planner.tracker.beliefs.items():
            tr = b.log.trajectory(tid)
            recs.append({"episode": len(totals), "id": str(tid), "t": tr.t.tolist(),
                         "xy": tr.xy.tolist(), "observed": tr.observed.tolist(),
                         "observer_xy": np.asarray(b.log.observer_xy).tolist()})
        learn()

    planner.end_episode = end_episode
    for e in range(n_ep):
        res = fly_episode(env, planner, e)
        totals.append(res.total)
        counts.append(res.n_patterns)
        print(e, res.total, res.n_patterns, flush=True)
    with open(out, "w") as f:
        json.dump({"seed": seed, "r_obs": float(env.config.r_obs_m), "totals": totals,
                   "patterns": counts, "tracks": recs}, f)
    print(f"flown seed {seed}: mean reward {np.mean(totals):.1f}, patterns {counts}")


def relearn(path: str) -> None:
    """Learn the tracks saved by :func:`fly` as the planner does."""
    with open(path) as f:
        doc = json.load(f)
    model = DPGP.from_preset("mission", None, random_state=doc["seed"])
    n, counts, t0 = 0, [], time.time()
    for e in sorted({r["episode"] for r in doc["tracks"]}):
        for r in (r for r in doc["tracks"] if r["episode"] == e):
            tr = Trajectory(r["id"], np.asarray(r["t"]), np.asarray(r["xy"]).reshape(-1, 2),
                            np.asarray(r["observed"], bool))
            if tr.observed.sum() < 2:
                continue
            if n == 0:
                model.fit([tr])
            elif tr.observed.all():
                model.add_trajectory(tr)
            else:
                dpgp_add_partial(model, tr, np.asarray(r["observer_xy"]), doc["r_obs"])
            n += 1
        counts.append(model.n_patterns_)
        print(e, model.n_patterns_, flush=True)
    print(f"{path}: patterns per episode {counts} (flown: {doc['patterns']}), "
          f"wall {time.time() - t0:.0f} s")


def main() -> None:
    if sys.argv[1] == "fly":
        return fly(int(sys.argv[2]), int(sys.argv[3]), sys.argv[4])
    if sys.argv[1] == "tracks":
        return relearn(sys.argv[2])
    variant, seed, n_ep = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    if variant not in VARIANTS:
        raise SystemExit(f"VARIANT must be one of {', '.join(VARIANTS)}")
    items = sys.argv[4].split(",") if len(sys.argv) > 4 and sys.argv[4] else []
    over = {k: float(v) if "." in v else int(v) for k, v in (x.split("=") for x in items)}
    sc = get_scenario("blocks")
    rng = np.random.default_rng(seed)
    model = DPGP.from_preset("mission", over, random_state=seed)
    start = np.array([sc.bounds.x1 - 50.0, 0.5 * (sc.bounds.y0 + sc.bounds.y1)])
    grid = np.arange(0, MAX_STEPS + 1) * STEP
    n_learned, counts, truth, t0 = 0, [], [], time.time()
    for ep in range(n_ep):
        drawn = sc.sample_episode(rng, 3)
        trs, labels = [tr for tr, _ in drawn], [lab for _, lab in drawn]
        pos = np.stack([tr.position_at(np.minimum(grid, tr.t[-1])) for tr in trs])
        heli = observer_path(pos, start, rng)
        for traj, ob, lab in episode_tracks(trs, labels, grid, heli, ep,
                                            not variant.endswith("_nowait")):
            truth.append(lab)
            if n_learned == 0:
                model.fit([traj])
            elif not variant.startswith("add_partial") or traj.observed.all():
                model.add_trajectory(traj)
            else:
                dpgp_add_partial(model, traj, ob, R_OBS)
            n_learned += 1
        counts.append(model.n_patterns_)
        print(ep, model.n_patterns_, flush=True)
    sizes = sorted((len(p["members"]) for p in model.patterns_), reverse=True)
    used = model.assignments_ >= 0
    ari = adjusted_rand_score(np.asarray(truth)[used], model.assignments_[used])
    print(f"{variant} seed {seed} {over}: patterns per episode {counts}, "
          f"alpha {model.alpha_:.2f}, sizes {sizes}, ARI {ari:.2f}, "
          f"wall {time.time() - t0:.0f} s")


if __name__ == "__main__":
    main()
