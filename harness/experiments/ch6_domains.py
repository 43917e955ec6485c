"""The chapter-6 domains as experiment settings: rig, policy structure, data sizes, budgets.

Thesis §6.2 gives the dynamics, the number of RBFs and the caps l_k; everything else here is
our choice (the thesis gives no N grid, trial count, horizon, RBF width, δ or search budget),
and :func:`domain_settings` puts all of it into every results JSON.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from firmware_sim.rigs import intruder, pendulum, toy1d
from firmware_sim.rigs.vector_rig import VectorRig
from ground.batch.mfmc import MFMCConfig
from ground.batch.srm import PolicyStructure, RBFBasis, SearchConfig


@dataclass(frozen=True)
class Scale:
    """How big a run is: the N grid (data episodes), trials per N, σ draws, search budget."""

    sizes: tuple[int, ...]
    n_trials: int
    n_sign_draws: int
    search: SearchConfig


@dataclass(frozen=True)
class Domain:
    """One experiment of §6.2."""

    name: str
    rig: VectorRig
    structure: PolicyStructure
    full: Scale
    quick: Scale
    constants: dict[str, Any] = field(default_factory=dict)

    def mfmc_config(self) -> MFMCConfig:
        """Δ normalised by the state and action spaces' ranges (eq. 5.5 as in §5.3)."""
        obs, act = self.rig.observation_space, self.rig.action_space
        return MFMCConfig(state_low=obs.low, state_high=obs.high,
                          action_low=act.low, action_high=act.high)


def _toy() -> Domain:
    rig = toy1d.Toy1DEnv()
    basis = RBFBasis.grid([-1.0], [1.0], [4])  # four evenly spaced RBFs (§6.2.1)
    structure = PolicyStructure.capped(basis, [0.0, 0.125, 0.25, 0.375, 0.5],
                                       rig.action_space.low, rig.action_space.high)
    search = SearchConfig(n_restarts=32, n_local=1, local_rounds=12, local_moves=8,
                          sup_rounds=6, sup_moves=8)  # moves = 2D: full compass steps
    return Domain(
        "toy1d", rig, structure,
        full=Scale((10, 20, 50, 100, 200, 500, 1000, 2000), 10, 20, search),
        quick=Scale((10, 20, 50, 200), 4, 8, search),
        constants={"horizon": rig.horizon, "noise": toy1d.TOY_NOISE,
                   "reward": "-5|s| (thesis prints 5|s|)", "s0": 0.0},
    )


def _pendulum() -> Domain:
    rig = pendulum.PendulumEnv()
    # 16 RBFs (§6.2.2): a 4 × 4 grid over θ ∈ [−π/2, π/2], θ̇ ∈ [−3, 3] (grid not in thesis)
    basis = RBFBasis.grid([-np.pi / 2, -3.0], [np.pi / 2, 3.0], [4, 4])
    structure = PolicyStructure.capped(basis, [0.0, 50.0], rig.action_space.low,
                                       rig.action_space.high)
    search = SearchConfig(n_restarts=32, n_local=1, local_rounds=12, local_moves=16,
                          sup_rounds=6, sup_moves=8)
    return Domain(
        "pendulum", rig, structure,
        full=Scale((20, 50, 100, 200, 500, 1000), 10, 20, search),
        quick=Scale((20, 50, 200), 4, 8, search),
        constants={"horizon": rig.horizon, "g": pendulum.G, "m": pendulum.MASS_PENDULUM,
                   "M": pendulum.MASS_CART, "l": pendulum.HALF_LENGTH, "dt": pendulum.DT,
                   "force_noise": pendulum.FORCE_NOISE, "integrator": "rk4",
                   "reward": "-1 at |theta| > pi/2 (terminal), else 0"},
    )


def _intruder() -> Domain:
    rig = intruder.IntruderEnv()
    # 16 RBFs on a grid in [−1, 1]² (§6.2.3) over the intruder's position relative to the
    # camera (the thesis does not say which 2-D quantity the grid lives on)
    relative = np.array([[-1.0, 0.0], [0.0, -1.0], [1.0, 0.0], [0.0, 1.0]])
    basis = RBFBasis.grid([-1.0, -1.0], [1.0, 1.0], [4, 4], projection=relative)
    structure = PolicyStructure.capped(basis, [0.0, 0.1], rig.action_space.low,
                                       rig.action_space.high)
    search = SearchConfig(n_restarts=32, n_local=1, local_rounds=12, local_moves=16,
                          sup_rounds=6, sup_moves=8)
    return Domain(
        "intruder", rig, structure,
        full=Scale((20, 50, 100, 200, 500, 1000), 10, 20, search),
        quick=Scale((20, 50, 200), 4, 8, search),
        constants={"horizon": rig.horizon, "intruder_speed": intruder.INTRUDER_SPEED,
                   "intruder_noise": intruder.INTRUDER_NOISE,
                   "camera_radius": intruder.CAMERA_RADIUS,
                   "basis_input": "intruder - camera", "n_intruders": 1,
                   "reward": "-sum_i min(|cam-X_i|,0.5)/max(|X_i|,0.05)"},
    )


DOMAINS = {"toy1d": _toy, "pendulum": _pendulum, "intruder": _intruder}


def get_domain(name: str) -> Domain:
    return DOMAINS[name]()


def domain_settings(domain: Domain, scale: Scale) -> dict:
    """Everything a results JSON must record about the domain and the run's size."""
    return {"domain": domain.name, "return_range": list(domain.rig.return_range),
            "constants": domain.constants, "structure": domain.structure.describe(),
            "sizes": list(scale.sizes), "n_trials": scale.n_trials,
            "n_sign_draws": scale.n_sign_draws, "search": asdict(scale.search)}
