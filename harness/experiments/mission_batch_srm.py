"""``kestrel-lab mission-srm``: SRM over interception policy classes on CORRIDOR (beyond ch. 6).

Structural Return Maximization (§6.1.2, eqs. 6.14–6.15, :class:`ground.batch.srm.SRM`) on the
lockstep CORRIDOR mission, against MR (max V_MFMC over the largest class) and against the
DPGP forward-search planner the mission normally flies.

The structure, fixed before any data are seen: position-target policies

    a(s) = clip(Σ_i φ_i f_i(z), −2, 2)  cells,   z = (x + v_x − h_x, y + v_y − h_y)

— z is where the target will be, relative to the helicopter, if it keeps its last
displacement (a linear projection of the state of :mod:`~harness.experiments.mission_batch_data`);
f_i are 3 × 3 radial basis functions (eq. 6.12) over z ∈ [−500, 500] × [−400, 400] m; the action
is a displacement in cells, flown as the nearest legal grid move; classes Π_k cap the weights
|φ_i| ≤ l_k with l = (0.25, 0.5, 1, 2, 4) (nested: :class:`PolicyStructure.capped`).

Data: N logged episodes of an ε-pursuit behaviour (ε = 0.5, continuous actions uniform in
[−2, 2]² when exploring); MFMC over the logged continuous actions (Δ adds |Δa|/4 per action
axis to the state distance); Ñ = min(⌊N/2⌋, ⌊|D|/T⌋) stitched episodes of T = 25 steps (as
long as the longest CORRIDOR episode, so V_MFMC and the real return measure the same thing)
from logged start states (the chapter-6 experiments use Ñ = 0.1·N, but CORRIDOR's data sizes
are small); return range [A, B] = [−10·T, 100] (every step −10 at worst, an interception at
the first step +100 at best). ``--state relative`` runs the same on the relative state
(:func:`~harness.experiments.mission_batch_data.relative`). True returns: real lockstep
rollouts on worlds never logged.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import asdict, dataclass, replace

import numpy as np

from ground.batch.mfmc import MFMC, MFMCConfig
from ground.batch.srm import MR, SRM
from ground.batch.srm.policies import PolicyStructure, RBFBasis
from ground.batch.srm.search import SearchConfig
from ground.missions.runner import fly_episode
from ground.planner.policies import PredictorOptions, geometry_from_config, make_planner
from harness.experiments.ch5_stats import ci95
from harness.experiments.mission_batch_data import (
    MissionSetup,
    action_box,
    epsilon_pursuit,
    log_episodes,
    mfmc_ranges,
    relative,
    relative_ranges,
    rollout_returns,
)
from harness.experiments.mission_batch_options import mission_batch_options, recorded_command
from kestrel.atomic import write_json_atomic
from kestrel.cli import InputError, common_options

EVAL_SEED_OFFSET = 2000   # true returns are flown on worlds seed + 2000 (never logged)
CAPS = (0.25, 0.5, 1.0, 2.0, 4.0)
#: state → z (module docstring): z = target + displacement − helicopter, from the absolute
#: state (6,) or the relative one (4,)
PROJECTIONS = {
    "absolute": np.array([[-1.0, 0.0], [0.0, -1.0], [1.0, 0.0], [0.0, 1.0], [1.0, 0.0],
                          [0.0, 1.0]]),
    "relative": np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 0.0], [0.0, 1.0]]),
}


@dataclass(frozen=True)
class SRMScale:
    """Sizes of one run (chosen here; module docstring)."""

    sizes: tuple[int, ...] = (20, 40, 80)
    trials: int = 3
    epsilon: float = 0.5
    horizon: int = 25
    n_true: int = 60
    planner_runs: int = 3
    planner_episodes: int = 4
    n_sign_draws: int = 10
    delta: float = 0.05
    action_width: float = 4.0
    state: str = "absolute"
    search: SearchConfig = SearchConfig(n_restarts=16, local_rounds=4, local_moves=8,
                                        sup_rounds=2, sup_moves=4)


QUICK = SRMScale()
FULL = SRMScale(sizes=(20, 40, 80, 160), trials=4, n_true=200, planner_runs=5,
                planner_episodes=10, n_sign_draws=20, search=SearchConfig())


def structure(state: str = "absolute") -> PolicyStructure:
    """The nested classes of the module docstring (fixed before any data) over the
    ``"absolute"`` or ``"relative"`` state."""
    basis = RBFBasis.grid((-500.0, -400.0), (500.0, 400.0), (3, 3),
                          projection=PROJECTIONS[state])
    return PolicyStructure.capped(basis, CAPS, (-2.0, -2.0), (2.0, 2.0))


def run_cell(setup: MissionSetup, scale: SRMScale, n_data: int, trial: int, seed: int) -> dict:
    """One (N, trial): log N episodes, fit SRM and MR, fly both chosen policies for real."""
    log_seed = seed + 100 * trial
    env = setup.env(log_seed)
    env.reset(0)
    logged = log_episodes(setup, range(n_data), log_seed,
                          epsilon_pursuit(scale.epsilon, env.config.cell_m, uniform_box=True))
    tf = relative if scale.state == "relative" else None
    data = logged.transitions(tf)
    p = min(n_data // 2, len(data) // scale.horizon)
    if p < 1:
        raise InputError(f"N = {n_data} logged episodes give no stitched episode; use N >= 2")
    low, high = relative_ranges(env) if tf is not None else mfmc_ranges(env)
    a_low, a_high = action_box(scale.action_width)
    mfmc = MFMC(data, p, scale.horizon, config=MFMCConfig(
        state_low=low, state_high=high, action_low=a_low, action_high=a_high))
    starts = logged.start_states(tf)[:p]
    rr = (-10.0 * scale.horizon, 100.0)
    fit_seed = seed + 7919 * trial + n_data
    srm = SRM(structure(scale.state), rr, delta=scale.delta, n_sign_draws=scale.n_sign_draws,
              search=scale.search, seed=fit_seed).fit(mfmc, starts)
    mr = MR(structure(scale.state), rr, search=scale.search, seed=fit_seed).fit(mfmc, starts)
    eval_eps = range(scale.n_true)
    eval_seed = seed + EVAL_SEED_OFFSET
    true_srm = rollout_returns(setup, srm.policy_, eval_eps, eval_seed, tf)
    true_mr = rollout_returns(setup, mr.policy_, eval_eps, eval_seed, tf)
    # how MFMC stitched the chosen policy's episodes: transitions used and Σ_t δ_t per episode
    check = mfmc.evaluate(srm.policy_, starts)
    return {"n_data": n_data, "trial": trial, "transitions": len(data), "n_stitched": p,
            "k_hat": srm.k_, "srm_bound": srm.bound_, "classes": [c.as_dict() for c in
                                                                  srm.classes_],
            "srm_true": float(true_srm.mean()), "mr_true": float(true_mr.mean()),
            "mr_mfmc": mr.value_, "srm_mfmc": srm.classes_[srm.k_].terms.as_dict(),
            "srm_stitch": {"mean_length": float(check.episode_lengths.mean()),
                           "mean_distance": float(check.distances.sum(axis=1).mean())}}


def planner_returns(setup: MissionSetup, scale: SRMScale, seed: int) -> list[float]:
    """The DPGP forward-search mission planner (``mission`` preset, depth 3, learning online
    from its own flights, no logged data), mean episode total per run on the same worlds."""
    out = []
    for r in range(scale.planner_runs):
        env = setup.env(seed + EVAL_SEED_OFFSET)
        planner = make_planner("dpgp", geometry_from_config(env.config), depth=3,
                               budget_ms=None, max_branches=3, seed=seed + r,
                               predictor=PredictorOptions())
        eps = range(r * scale.planner_episodes, (r + 1) * scale.planner_episodes)
        out.append(float(np.mean([fly_episode(env, planner, e).total for e in eps])))
    return out


def run_experiment(setup: MissionSetup, scale: SRMScale, seed: int) -> dict:
    t0 = time.perf_counter()
    cells = [run_cell(setup, scale, n, t, seed) for n in scale.sizes for t in range(scale.trials)]
    per_n = []
    for n in scale.sizes:
        cs = [c for c in cells if c["n_data"] == n]
        per_n.append({"n_data": n, "srm": ci95([c["srm_true"] for c in cs]),
                      "mr": ci95([c["mr_true"] for c in cs]),
                      "srm_minus_mr": ci95([c["srm_true"] - c["mr_true"] for c in cs]),
                      "k_hat": [c["k_hat"] for c in cs]})
    planner = planner_returns(setup, scale, seed)
    settings = {**setup.as_dict(), **asdict(scale), "seed": seed, "caps": list(CAPS),
                "structure": structure(scale.state).describe(),
                "return_range": [-10.0 * scale.horizon, 100.0],
                "eval_world_seed": seed + EVAL_SEED_OFFSET, "n_stitched": "min(N // 2, |D| // T)",
                "dispersion": "0 (no Lipschitz constants given)"}
    return {"experiment": "mission-srm", "settings": settings, "cells": cells, "per_n": per_n,
            "planner": {"returns": planner, "ci95": ci95(planner)},
            "wall_s": time.perf_counter() - t0}


def _scale(args: argparse.Namespace) -> SRMScale:
    scale = QUICK if args.quick else FULL
    action_box(args.action_width)   # one-line error for a bad width
    scale = replace(scale, action_width=float(args.action_width), state=args.state)
    if args.sizes:
        if min(args.sizes) < 2:
            raise InputError("--sizes must be >= 2 episodes")
        scale = replace(scale, sizes=tuple(args.sizes))
    if args.trials is not None:
        if args.trials < 2:
            raise InputError(f"--trials must be >= 2 for a confidence interval, got {args.trials}")
        scale = replace(scale, trials=args.trials)
    return scale


def cmd_mission_srm(args: argparse.Namespace) -> int:
    result = run_experiment(MissionSetup(), _scale(args), args.seed)
    extra = ["--sizes " + " ".join(str(n) for n in args.sizes)] if args.sizes else []
    if args.trials is not None:
        extra.append(f"--trials {args.trials}")
    if args.state != "absolute":
        extra.append(f"--state {args.state}")
    result["settings"]["command"] = recorded_command("mission-srm", args, extra)
    write_json_atomic(args.json, result, indent=1)
    if not args.quiet:
        for r in result["per_n"]:
            s, m = r["srm"], r["mr"]
            print(f"N={r['n_data']:4d}  SRM {s['mean']:7.2f} [{s['lo']:.2f}, {s['hi']:.2f}]  "
                  f"MR {m['mean']:7.2f} [{m['lo']:.2f}, {m['hi']:.2f}]  k̂ {r['k_hat']}")
        c = result["planner"]["ci95"]
        print(f"DPGP planner {c['mean']:.2f} [{c['lo']:.2f}, {c['hi']:.2f}]")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "mission-srm", parents=[common_options(), mission_batch_options()],
        help="SRM vs MR vs the DPGP planner over RBF interception policies (CORRIDOR)")
    p.add_argument("--sizes", type=int, nargs="+", help="data sizes N (logged episodes)")
    p.add_argument("--trials", type=int, help="trials per N")
    p.add_argument("--state", choices=tuple(PROJECTIONS), default="absolute",
                   help="MFMC's state: absolute (helicopter, target, displacement) or "
                        "relative (target − helicopter, displacement)")
    p.set_defaults(func=cmd_mission_srm)
