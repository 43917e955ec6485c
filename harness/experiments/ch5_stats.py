"""Confidence intervals over seeds and true returns of policies on a rig."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy import stats

from firmware_sim.rigs.rollout import BatchDynamics, rollout_returns


def ci95(values: Sequence[float]) -> dict:
    """Mean, standard error and the 95 % Student-t interval over independent seeds."""
    v = np.asarray(values, dtype=float)
    n = v.size
    mean = float(v.mean()) if n else float("nan")
    if n < 2:
        return {"mean": mean, "se": float("nan"), "lo": float("nan"), "hi": float("nan"),
                "n": int(n)}
    se = float(v.std(ddof=1) / np.sqrt(n))
    half = float(stats.t.ppf(0.975, n - 1) * se)
    return {"mean": mean, "se": se, "lo": mean - half, "hi": mean + half, "n": int(n)}


def true_return(dyn: BatchDynamics, policy, n_rollouts: int, horizon: int, seed: int,
                obs_map=None) -> dict:
    """Mean real return (eq. 2.3) and mean episode length of ``n_rollouts`` rollouts."""
    pol = policy if obs_map is None else (lambda o: policy(obs_map(o)))
    ret, length = rollout_returns(dyn, pol, n_rollouts, horizon, seed)
    return {"return": float(ret.mean()), "return_sd": float(ret.std()),
            "length": float(length.mean())}
