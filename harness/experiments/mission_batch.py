"""``kestrel-lab mission-rbms``: DPGP's hyperparameters chosen by mission return (beyond §5.4).

The thesis hypothesises (§5.4 and the conclusion's decision guide) that RBMS (Alg. 5) should
choose the parameters of the Bayesian nonparametric models of chapter 3 by return rather than
by likelihood, but never does it. Here the model is the planner's DPGP motion model and the
return is the CORRIDOR mission's:

1. log lockstep episodes of an ε-pursuit behaviour policy as batch transitions
   (:mod:`harness.experiments.mission_batch_data`: state, distance Δ and its normalisation);
2. for every candidate per-trajectory flow deviation ρ (``kernel.track_effect``) on a small
   grid fixed beforehand, fit DPGP(ρ) on the logged targets' tracks, plan with the mission
   planner (forward search) in that model, and score the planner by MFMC (Alg. 4, eq. 5.7)
   from the logged transitions — :meth:`ground.batch.rbms.RBMS.score`, i.e. RBMS's θ ↦ π^θ ↦
   V̂ with a grid in place of Alg. 5's compass search (one dimension, a handful of points);
3. keep the best ρ (ties go to the ``mission`` preset's ρ, which is only left for a strictly
   higher estimate), then fly the chosen and the default planner for real on fresh worlds,
   ``runs`` paired runs (same world seed and planner seed for both settings), and report the
   paired difference of mission return with a Student-t 95 % interval. Every other grid
   point is flown on the same worlds too, so the JSON also says whether MFMC's ranking of
   the ρ matches the real one (Spearman's rank correlation; null when either is constant).

Choices the thesis does not make (all recorded in the results JSON): the grid of ρ, the
behaviour policy's ε, the number of logged tracks the model is fitted on, p, T, the planner's
depth and branches, no anytime budget (decisions are deterministic given the seed).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import asdict, dataclass, replace

import numpy as np
from scipy.stats import spearmanr

from ground.batch.mfmc import MFMC, MFMCConfig
from ground.batch.rbms import RBMS, RBMSConfig
from ground.missions.runner import fly_episode
from ground.motion.dpgp.presets import PRESETS
from ground.planner.policies import (
    MISSION_DPGP_PRESET,
    PredictorOptions,
    SearchPlanner,
    geometry_from_config,
    make_planner,
)
from harness.experiments.ch5_stats import ci95
from harness.experiments.mission_batch_data import (
    Logged,
    MissionSetup,
    PlannerPolicy,
    action_box,
    epsilon_pursuit,
    log_episodes,
    mfmc_ranges,
)
from harness.experiments.mission_batch_options import mission_batch_options, recorded_command
from harness.experiments.mission_batch_srm import register as register_srm
from kestrel.atomic import write_json_atomic
from kestrel.cli import InputError, common_options

DEFAULT_RHO = float(PRESETS[MISSION_DPGP_PRESET].overrides["kernel.track_effect"])
EVAL_SEED_OFFSET = 1000   # real flights fly worlds seed + 1000 + r, never the logged ones


@dataclass(frozen=True)
class HyperScale:
    """Sizes and settings of one run of the experiment (chosen here; module docstring)."""

    n_log: int = 40
    epsilon: float = 0.5
    n_model_tracks: int = 8
    rhos: tuple[float, ...] = (0.0, 0.01, DEFAULT_RHO, 0.16, 0.64)
    n_stitched: int = 10
    horizon: int = 15
    runs: int = 5
    episodes_per_run: int = 4
    depth: int = 3
    max_branches: int = 3
    action_width: float = 4.0


QUICK = HyperScale()
FULL = HyperScale(n_log=80, n_stitched=20, episodes_per_run=10,
                  rhos=(0.0, 0.005, 0.01, 0.02, DEFAULT_RHO, 0.08, 0.16, 0.32, 0.64))


def dpgp_planner(rho: float, env_config, scale: HyperScale, seed: int, logged: Logged
                 ) -> SearchPlanner:
    """The mission planner (``dpgp``, preset ``mission``, ρ overridden) with its motion model
    fitted on the first ``scale.n_model_tracks`` logged tracks."""
    planner = make_planner("dpgp", geometry_from_config(env_config), depth=scale.depth,
                           budget_ms=None, max_branches=scale.max_branches, seed=seed,
                           predictor=PredictorOptions(
                               dpgp_params={"kernel.track_effect": float(rho)}))
    for tr in logged.tracks[:scale.n_model_tracks]:
        planner.predictor.learn(tr)
    return planner


def choose(values: dict[float, float], default: float) -> float:
    """The ρ of the highest estimate; the default unless another is strictly higher."""
    best = max(values.values())
    if values.get(default, -np.inf) >= best:
        return default
    return max(values, key=values.get)


def fly(setup: MissionSetup, rho: float, scale: HyperScale, seed: int, logged: Logged
        ) -> list[float]:
    """Mission return (mean episode total) of each of ``scale.runs`` real lockstep runs:
    run r flies world seed ``seed + EVAL_SEED_OFFSET + r`` with planner seed ``seed + r``,
    the model pre-fitted on the logged tracks and learning online after each episode."""
    out = []
    for r in range(scale.runs):
        env = setup.env(seed + EVAL_SEED_OFFSET + r)
        planner = dpgp_planner(rho, env.config, scale, seed + r, logged)
        totals = [fly_episode(env, planner, e).total for e in range(scale.episodes_per_run)]
        out.append(float(np.mean(totals)))
    return out


def run_experiment(setup: MissionSetup, scale: HyperScale, seed: int) -> dict:
    """Log, score every ρ by MFMC, fly the chosen and default ρ (module docstring)."""
    t0 = time.perf_counter()
    env = setup.env(seed)
    env.reset(0)
    logged = log_episodes(setup, range(scale.n_log), seed,
                          epsilon_pursuit(scale.epsilon, env.config.cell_m))
    data = logged.transitions()
    low, high = mfmc_ranges(env)
    a_low, a_high = action_box(scale.action_width)
    mfmc = MFMC(data, scale.n_stitched, scale.horizon,
                config=MFMCConfig(state_low=low, state_high=high, action_low=a_low,
                                  action_high=a_high))
    rng = np.random.default_rng([seed, 1])
    starts = logged.start_states()[rng.choice(scale.n_log, scale.n_stitched, replace=False)]
    rbms = RBMS(lambda th: PlannerPolicy(dpgp_planner(th[0], env.config, scale, seed, logged),
                                         env),
                mfmc, starts, RBMSConfig(low=(min(scale.rhos),), high=(max(scale.rhos),),
                                         seed=seed))
    grid = []
    for rho in scale.rhos:
        est = rbms.score(np.array([rho])).estimate
        grid.append({"rho": rho, "mfmc": est.value, "se": est.standard_error,
                     "episode_returns": est.episode_returns.tolist(),
                     "mean_distance": float(est.distances.sum(axis=1).mean())})
    chosen = choose({g["rho"]: g["mfmc"] for g in grid}, DEFAULT_RHO)
    t_score = time.perf_counter() - t0
    # every grid point flown on the same worlds: does the MFMC ranking match the real one?
    real = {g["rho"]: fly(setup, g["rho"], scale, seed, logged) for g in grid}
    for g in grid:
        g["real"] = ci95(real[g["rho"]])
    real_default, real_chosen = real[DEFAULT_RHO], real[chosen]
    diff = np.array(real_chosen) - np.array(real_default)
    est, true = [g["mfmc"] for g in grid], [g["real"]["mean"] for g in grid]
    rank = (float(spearmanr(est, true).statistic) if np.ptp(est) > 0 and np.ptp(true) > 0
            else None)
    return {
        "experiment": "mission-rbms",
        "settings": {**setup.as_dict(), **asdict(scale), "seed": seed,
                     "default_rho": DEFAULT_RHO, "dpgp_preset": MISSION_DPGP_PRESET,
                     "behaviour": f"epsilon-pursuit (epsilon={scale.epsilon})",
                     "planner": "dpgp forward search, budget_ms=None",
                     "eval_world_seeds": [seed + EVAL_SEED_OFFSET + r for r in range(scale.runs)],
                     "mfmc_state": "(heli_x, heli_y, x, y, v_x, v_y) m",
                     "mfmc_ranges": {"low": low.tolist(), "high": high.tolist()},
                     "tie_rule": "default unless strictly higher"},
        "data": {"transitions": len(data), "logged_return_mean": float(logged.returns().mean()),
                 "terminal": int(data.terminals.sum())},
        "grid": grid,
        "chosen_rho": chosen,
        "real": {"default": real_default, "chosen": real_chosen,
                 "paired_difference": diff.tolist(), "ci95": ci95(diff),
                 "spearman_mfmc_vs_real": rank},
        "wall_s": {"score": t_score, "total": time.perf_counter() - t0},
    }


def _scale(args: argparse.Namespace) -> HyperScale:
    scale = QUICK if args.quick else FULL
    action_box(args.action_width)   # one-line error for a bad width
    scale = replace(scale, action_width=float(args.action_width))
    if args.runs is not None:
        if args.runs < 2:
            raise InputError(f"--runs must be >= 2 for a confidence interval, got {args.runs}")
        scale = replace(scale, runs=args.runs)
    if args.rhos:
        if any(r < 0 for r in args.rhos):
            raise InputError("--rhos must be >= 0")
        scale = replace(scale, rhos=tuple(sorted({*args.rhos, DEFAULT_RHO})))
    return scale


def cmd_mission_rbms(args: argparse.Namespace) -> int:
    scale = _scale(args)
    result = run_experiment(MissionSetup(), scale, args.seed)
    extra = [f"--runs {args.runs}"] if args.runs else []
    if args.rhos:
        extra.append("--rhos " + " ".join(str(r) for r in args.rhos))
    result["settings"]["command"] = recorded_command("mission-rbms", args, extra)
    write_json_atomic(args.json, result, indent=1)
    if not args.quiet:
        for g in result["grid"]:
            print(f"rho={g['rho']:<6g} V_MFMC {g['mfmc']:8.2f} ± {g['se']:.2f}   real "
                  f"{g['real']['mean']:8.2f}")
        c = result["real"]["ci95"]
        print(f"chosen rho={result['chosen_rho']:g}; real paired difference (chosen - default) "
              f"{c['mean']:.2f} [{c['lo']:.2f}, {c['hi']:.2f}] over {c['n']} runs")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "mission-rbms", parents=[common_options(), mission_batch_options()],
        help="DPGP's flow deviation chosen by MFMC mission return, then flown (CORRIDOR)")
    p.add_argument("--runs", type=int, help="paired real runs per setting (default 5)")
    p.add_argument("--rhos", type=float, nargs="+", help="grid of kernel.track_effect")
    p.set_defaults(func=cmd_mission_rbms)
    register_srm(subparsers)   # the chapter-6 mission experiment (one MODULES entry for both)
