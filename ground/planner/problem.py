"""One planning decision: the helicopter, its actions, the targets' beliefs and the rewards.

The POMDP of thesis §3.3.1: the state is the joint position of the agent and the targets;
the agent's own transition is deterministic (``heli + action``, clipped to the region); the
targets' transitions come from the motion model; the observation of a target is its exact
position when it lies within ``r_obs`` and nothing otherwise. The full-information MDP of
§3.2.1 is the special case ``full_information=True`` (no observation branching).

Rewards (per step, summed over targets ``t``), exactly as the scenarios define them:

* ``kind="intercept"`` (CORRIDOR §3.2.3, BLOCKS §3.3.3):
  ``step_penalty`` (−10) for every step a target is not yet intercepted, ``intercept_bonus``
  (+100) once when it comes within ``r_int``, ``track_bonus`` (+1) for every step it is within
  ``r_obs``. In expectation under a belief with :math:`q_t` = P(not yet intercepted),
  :math:`p^{int}_t`, :math:`p^{obs}_t` the Gaussian masses in the two discs:

  .. math:: r = c(a) + \\sum_t \\Big[q_t\\,(1 - \\delta\\,p^{int}_t)\\,r_{step}
            + q_t\\,p^{int}_t\\,r_{int} + \\beta_t\\,p^{obs}_t\\,r_{track}\\Big]

  with :math:`\\delta` = 1 when the intercepting step is not penalised, and
  :math:`\\beta_t = 1` (or :math:`1-q_t` when tracking counts only after interception).
* ``kind="cell"`` (city §3.2.3): ``action_costs`` 0 / −1 / −2 for stay / one / two cells and
  ``cell_bonus`` (+10) per step sharing the target's grid cell:
  :math:`r = c(a) + \\sum_t r_{cell}\\,P(\\text{target in the helicopter's cell})`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class RewardSpec:
    """Per-step reward definition (see module docstring); values in reward units, radii in m."""

    kind: str = "intercept"
    r_obs: float = 100.0
    r_int: float = 20.0
    step_penalty: float = -10.0
    intercept_bonus: float = 100.0
    track_bonus: float = 1.0
    penalise_intercept_step: bool = True
    track_only_after_intercept: bool = False
    cell_bonus: float = 10.0
    cell_m: float = 1.0
    grid_origin: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        if self.kind not in ("intercept", "cell"):
            raise ValueError(f"reward kind must be 'intercept' or 'cell', got {self.kind!r}")
        if self.kind == "intercept" and not (0 < self.r_int <= self.r_obs):
            raise ValueError(f"need 0 < r_int <= r_obs, got {self.r_int}, {self.r_obs}")
        if self.kind == "cell" and not self.cell_m > 0:
            raise ValueError("cell_m must be positive")


@dataclass
class PlanningProblem:
    """Everything one decision needs (arrays; T targets, A actions, D steps of lookahead).

    heli : (2,) helicopter position; actions : (A, 2) displacement per step (m);
    action_costs : (A,) reward of taking each action; means : (T, 2), covs : (T, 2, 2) current
    beliefs; q : (T,) probability each target is not yet intercepted (1 or 0 in practice);
    dm : (D, T, 2), dP : (D, T, 2, 2) the predicted per-step increments of each belief (from
    the motion model, cached per decision — they do not depend on the helicopter's action);
    bounds : (x0, y0, x1, y1) region the helicopter stays in, or None.
    """

    heli: np.ndarray
    actions: np.ndarray
    means: np.ndarray
    covs: np.ndarray
    q: np.ndarray
    dm: np.ndarray
    dP: np.ndarray
    reward: RewardSpec
    action_costs: np.ndarray | None = None
    full_information: bool = False
    negative_information: bool = True
    bounds: tuple[float, float, float, float] | None = None
    extra: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.heli = np.asarray(self.heli, float).reshape(2)
        self.actions = np.asarray(self.actions, float).reshape(-1, 2)
        self.means = np.asarray(self.means, float).reshape(-1, 2)
        T = len(self.means)
        self.covs = np.asarray(self.covs, float).reshape(T, 2, 2)
        self.q = np.asarray(self.q, float).reshape(T)
        self.dm = np.asarray(self.dm, float).reshape(-1, T, 2)
        self.dP = np.asarray(self.dP, float).reshape(-1, T, 2, 2)
        if self.action_costs is None:
            self.action_costs = np.zeros(len(self.actions))
        self.action_costs = np.asarray(self.action_costs, float).reshape(len(self.actions))
        if len(self.actions) == 0:
            raise ValueError("need at least one action")

    @property
    def horizon(self) -> int:
        """Number of predicted steps available (max search depth)."""
        return len(self.dm)

    def move(self, heli: np.ndarray, actions: np.ndarray | None = None) -> np.ndarray:
        """Helicopter positions after each action: (..., 2) + (A, 2) -> (..., A, 2), clipped."""
        a = self.actions if actions is None else actions
        out = np.asarray(heli, float)[..., None, :] + a
        if self.bounds is not None:
            x0, y0, x1, y1 = self.bounds
            out[..., 0] = np.clip(out[..., 0], x0, x1)
            out[..., 1] = np.clip(out[..., 1], y0, y1)
        return out
