"""The 1-D toy domain of thesis §6.2.1 (Fig. 6-1(a), (b)).

An agent starts at s_0 = 0 and tries to stay at 0 in the presence of noise:

    s_{t+1} = clip(s_t + a_t + e_t, −1, 1),   e_t ~ U[−1/4, 1/4],   a_t ∈ [−1/2, 1/2]
    ρ(s) = −5 |s|

The thesis prints ρ(s_t) = 5|s_t|; with the stated aim ("stabilize at s = 0") the reward must
be −5|s| and that is what is used here. The thesis does not give the horizon: we choose
T = 10 steps (:data:`TOY_HORIZON`), so a return lies in [−50, 0]. Keeping s inside [−1, 1] by
clipping is our reading of "s_t ∈ [−1, 1]".
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from firmware_sim.rigs.vector_rig import VectorRig

TOY_HORIZON = 10  # not given by the thesis; chosen here
TOY_NOISE = 0.25  # e ~ U[-1/4, 1/4] (thesis §6.2.1)
TOY_MAX_ACTION = 0.5  # a in [-1/2, 1/2] (thesis §6.2.1)
TOY_REWARD_SCALE = 5.0  # rho(s) = -5|s| (sign corrected, see module docstring)


def toy_reward(s: np.ndarray) -> np.ndarray:
    """ρ(s) = −5|s| (thesis §6.2.1, sign corrected), elementwise."""
    return -TOY_REWARD_SCALE * np.abs(s)


class Toy1DEnv(VectorRig):
    """Gymnasium env ``kestrel/Toy1D-v0``: state ``[s]``, action ``[a]``."""

    def __init__(self, horizon: int = TOY_HORIZON):
        self.horizon = int(horizon)
        self.observation_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float64)
        self.action_space = spaces.Box(
            -TOY_MAX_ACTION, TOY_MAX_ACTION, shape=(1,), dtype=np.float64
        )
        self.return_range = (-TOY_REWARD_SCALE * self.horizon, 0.0)

    def reset_batch(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """s_0 = 0 for every episode (thesis §6.2.1)."""
        return np.zeros((n, 1))

    def step_batch(self, states, actions, rng):
        """s' = clip(s + a + e, −1, 1), e ~ U[−1/4, 1/4]; reward ρ(s') = −5|s'|."""
        a = self.clip_actions(actions)
        e = rng.uniform(-TOY_NOISE, TOY_NOISE, size=states.shape)
        nxt = np.clip(states + a + e, -1.0, 1.0)
        return nxt, toy_reward(nxt[:, 0]), np.zeros(len(states), dtype=bool)
