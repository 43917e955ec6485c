"""MFMC against a peer off-policy estimator (d3rlpy's fitted-Q evaluation) and the truth.

For each chapter-5 rig, the fixed hand-written policy of ``kestrel-lab mfmc-check`` is
evaluated on the same batch data (random-policy data; hydro: the poor hand-made controllers)
by three estimators:

* **truth**: the mean return of 1,000 real rollouts on the rig (eq. 2.3);
* **MFMC** (Alg. 4, p = 10, T = 500, kestrel's ``ground.batch.mfmc``);
* **FQE**: fitted-Q evaluation [Le et al., 2019] from the public library d3rlpy
  (``DiscreteFQE`` / ``FQE``), Q(s0, π(s0)) averaged over the MFMC start states.

FQE estimates a discounted return (γ < 1) while chapter 5 scores the undiscounted 500-step
return, so both are compared on the same target: the discounted return Σ_t γ^t r_t, computed
for the truth from the real rollouts and for MFMC from its stitched episodes (the rewards of
the matched transitions, weighted by γ^t); MFMC's undiscounted estimate against the
undiscounted truth is printed beside. Our choices (d3rlpy gives defaults, the thesis none):
γ = 0.99 (``--quick``: 0.95), FQE with d3rlpy's default network and optimiser, a
standardising observation scaler, batch 256, ``--fqe-steps`` gradient steps (default 10,000;
quick 2,000), the target network synced every 20 steps (quick 10): 500 (200) fitted-Q
iterations, enough for the horizon 1/(1 - γ) of ~100 (20) steps.
Reported per rig and data size: each estimator's mean over data seeds, its bias
against the truth, its spread (standard deviation over seeds) and CPU seconds per estimate
(the ratio FQE / MFMC is the cost baseline measured in the same run).

Needs the optional extra ``peer`` (``pip install -e '.[peer]'``; torch CPU and d3rlpy).
Run: ``.venv/bin/python benchmarks/bench_fqe.py [--quick] [--json out.json]``
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from firmware_sim.rigs.rollout import rollout_returns
from ground.batch.mfmc import MFMC
from ground.batch.transitions import Transitions
from harness.experiments import ch5_problems as problems
from harness.experiments.ch5_mfmc_check import POLICIES

P, T = 10, 500


@dataclass(frozen=True)
class Case:
    """One rig: its problem (data, truth, starts) and the data sizes to try."""

    name: str
    problem: problems.Problem
    sizes: tuple[int, ...]


def _cases(quick: bool) -> list[Case]:
    return [
        Case("mountain-car", problems.mountain_car(0.005, (10, 10)), (100,) if quick else (500,)),
        Case("cartpole", problems.cartpole(0.2, (5, 5, 5)), (200,) if quick else (1000,)),
        Case("hydro", problems.hydro((3, 3, 3, 3), 0), (316,)),
    ]


def _target_algo(policy, discrete: bool) -> SimpleNamespace:
    """A stand-in for the d3rlpy algorithm FQE evaluates: FQE only asks its ``impl`` for the
    greedy action on a batch of (torch) states, which here is the kestrel policy's."""
    import torch

    def best_action(x):
        a = np.asarray(policy(x.detach().cpu().numpy().astype(float)))
        if discrete:
            return torch.as_tensor(a.astype(np.int64), device=x.device)
        return torch.as_tensor(a.reshape(len(a), -1).astype(np.float32), device=x.device)

    return SimpleNamespace(impl=SimpleNamespace(predict_best_action=best_action))


def _mdp_dataset(data: Transitions):
    """The transitions as a d3rlpy MDPDataset (episode ends: terminal or timeout)."""
    import d3rlpy

    ids = data.episode_ids
    last = np.r_[ids[1:] != ids[:-1], True]
    terminals = (data.terminals & last).astype(np.float32)
    timeouts = (last & ~data.terminals).astype(np.float32)
    actions = data.actions if data.discrete else data.actions.astype(np.float32)
    kind = d3rlpy.ActionSpace.DISCRETE if data.discrete else d3rlpy.ActionSpace.CONTINUOUS
    size = int(data.actions.max()) + 1 if data.discrete else data.actions.shape[1]
    return d3rlpy.dataset.MDPDataset(data.observations.astype(np.float32), actions,
                                     data.rewards.astype(np.float32), terminals, timeouts,
                                     action_space=kind, action_size=size)


def fqe_estimate(data: Transitions, policy, starts: np.ndarray, fit: tuple[int, int, float],
                 seed: int) -> float:
    """Q^π(s0, π(s0)) from d3rlpy's fitted-Q evaluation, averaged over the start states;
    ``fit`` is (gradient steps, target sync interval, γ)."""
    import d3rlpy

    n_steps, sync, gamma = fit
    d3rlpy.seed(seed)
    cfg = d3rlpy.ope.FQEConfig(gamma=gamma, batch_size=256, target_update_interval=sync,
                               observation_scaler=d3rlpy.preprocessing.StandardObservationScaler())
    kind = d3rlpy.ope.DiscreteFQE if data.discrete else d3rlpy.ope.FQE
    fqe = kind(algo=_target_algo(policy, data.discrete), config=cfg, device=False)
    fqe.fit(_mdp_dataset(data), n_steps=n_steps, n_steps_per_epoch=n_steps,
            show_progress=False, logger_adapter=d3rlpy.logging.NoopAdapterFactory())
    a0 = np.asarray(policy(starts))
    a0 = a0 if data.discrete else a0.reshape(len(starts), -1).astype(np.float32)
    return float(np.mean(fqe.predict_value(starts.astype(np.float32), a0)))


def mfmc_estimates(data: Transitions, policy, starts: np.ndarray,
                   gamma: float) -> tuple[float, float]:
    """MFMC's undiscounted estimate (eq. 5.7) and the γ-discounted return of the same
    stitched episodes."""
    est = MFMC(data, P, T).evaluate(policy, starts)
    rows = est.rows
    r = np.where(rows >= 0, data.rewards[np.maximum(rows, 0)], 0.0)
    disc = float(np.mean(r @ (gamma ** np.arange(rows.shape[1]))))
    return est.value, disc


def _cpu(fn, *args):
    c = time.process_time()
    out = fn(*args)
    return out, time.process_time() - c


def run_case(case: Case, seeds: tuple[int, ...], fit: tuple[int, int, float],
             n_rollouts: int) -> dict:
    prob = case.problem
    policy = POLICIES[case.name][1]
    pol = policy if prob.obs_map is None else (lambda o: policy(prob.obs_map(o)))
    undisc = rollout_returns(prob.truth, pol, n_rollouts, T, 12345)[0].mean()
    disc = rollout_returns(prob.truth, pol, n_rollouts, T, 12345, gamma=fit[2])[0].mean()
    rows = []
    for size in case.sizes:
        est: dict[str, list[float]] = {"mfmc": [], "mfmc_disc": [], "fqe": []}
        cpu = {"mfmc": 0.0, "fqe": 0.0}
        for seed in seeds:
            data = prob.collect(size, seed)
            starts = prob.starts(P, np.random.default_rng(seed + 1))
            (mu, md), c = _cpu(mfmc_estimates, data, policy, starts, fit[2])
            est["mfmc"].append(mu)
            est["mfmc_disc"].append(md)
            cpu["mfmc"] += c
            q, c = _cpu(fqe_estimate, data, policy, starts, fit, seed)
            est["fqe"].append(q)
            cpu["fqe"] += c
        rows.append({"episodes": size, "n_transitions": len(data), "values": est,
                     "cpu_s": {k: v / len(seeds) for k, v in cpu.items()}})
    return {"rig": case.name, "policy": POLICIES[case.name][0], "gamma": fit[2],
            "true_return": float(undisc),
            "true_discounted": float(disc), "rows": rows}


def _print(res: dict) -> None:
    print(f"# {res['rig']} ({res['policy']}): true return {res['true_return']:.1f}, "
          f"true discounted (γ={res['gamma']}) {res['true_discounted']:.2f}")
    print("episodes | estimator | target | mean | bias | sd over seeds | CPU s")
    for r in res["rows"]:
        for key, target, truth, cpu in (("mfmc", "undiscounted", res["true_return"], "mfmc"),
                                        ("mfmc_disc", "discounted", res["true_discounted"],
                                         "mfmc"),
                                        ("fqe", "discounted", res["true_discounted"], "fqe")):
            v = np.asarray(r["values"][key])
            sd = v.std(ddof=1) if v.size > 1 else float("nan")
            print(f"{r['episodes']} | {key} | {target} | {v.mean():.2f} | "
                  f"{v.mean() - truth:+.2f} | {sd:.2f} | {r['cpu_s'][cpu]:.2f}")
        ratio = r["cpu_s"]["fqe"] / r["cpu_s"]["mfmc"]
        print(f"{r['episodes']} | CPU ratio FQE / MFMC | {ratio:.0f}×")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="MFMC vs d3rlpy FQE vs the truth")
    ap.add_argument("--quick", action="store_true", help="less data, 2 seeds, 2,000 steps, γ 0.95")
    ap.add_argument("--n-seeds", type=int, default=None)
    ap.add_argument("--fqe-steps", type=int, default=None, help="default 10,000 (quick 2,000)")
    ap.add_argument("--sync", type=int, default=None, help="target sync interval (20; quick 10)")
    ap.add_argument("--gamma", type=float, default=None, help="discount (0.99; quick 0.95)")
    ap.add_argument("--rollouts", type=int, default=1000)
    ap.add_argument("--rigs", default="mountain-car,cartpole,hydro")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    try:
        import d3rlpy  # noqa: F401
        import structlog
        import torch
    except ImportError:
        print("bench_fqe: needs the 'peer' extra: pip install -e '.[peer]'", file=sys.stderr)
        return 2
    torch.set_num_threads(1)
    structlog.configure(wrapper_class=structlog.make_filtering_bound_logger(logging.WARNING))
    n_seeds = args.n_seeds or (2 if args.quick else 3)
    fit = (args.fqe_steps or (2_000 if args.quick else 10_000),
           args.sync or (10 if args.quick else 20),
           args.gamma or (0.95 if args.quick else 0.99))
    if not (fit[0] >= 1 and fit[1] >= 1 and 0.0 < fit[2] < 1.0):
        print("bench_fqe: need --fqe-steps >= 1, --sync >= 1 and 0 < --gamma < 1",
              file=sys.stderr)
        return 2
    seeds = tuple(range(n_seeds))
    wanted = args.rigs.split(",")
    out = {"gamma": fit[2], "p": P, "T": T, "fqe_steps": fit[0], "sync": fit[1],
           "seeds": list(seeds),
           "command": " ".join(sys.argv), "results": []}
    for case in _cases(args.quick):
        if case.name in wanted:
            res = run_case(case, seeds, fit, args.rollouts)
            _print(res)
            out["results"].append(res)
            if args.json:
                with open(args.json, "w", encoding="utf-8") as fh:
                    json.dump(out, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
