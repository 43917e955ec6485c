"""The chapter-5 problems wired up: a rig (truth, data) beside the learner's task and model class.

Each :class:`Problem` holds what one experiment of §5.3 needs: the true batch dynamics (for
collecting data and rolling out true returns), the data policy, the learner's task (grid,
reward, terminal set), the model class with its ML fit and planner, the RBMS search box, the
true-model planner and the MFMC start states. Choices the thesis does not make are in the
``choices`` dict, which goes into every results JSON.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from firmware_sim.rigs import cartpole_wind as cp
from firmware_sim.rigs import hydro_cartpole as hy
from firmware_sim.rigs import mountain_car as mc
from firmware_sim.rigs.rollout import BatchDynamics
from ground.batch.models import CartPoleModel, MountainCarModel, fit_cartpole, fit_mountain_car
from ground.batch.planning import Task, plan
from ground.batch.tasks import cartpole_task, hydro_task, mountain_car_task
from ground.batch.transitions import Transitions
from harness.experiments.ch5_data import DataPolicy, collect_batch, random_discrete


@dataclass(frozen=True)
class Problem:
    """One experiment's pieces (see the module docstring)."""

    name: str
    env_id: str
    knob: str
    truth: BatchDynamics
    data_reset: Callable[[int, np.random.Generator], np.ndarray] | None
    data_policy: DataPolicy
    task: Task
    fit: Callable[[Transitions], np.ndarray]
    model: Callable[[np.ndarray], object]
    true_successor: Callable[[np.ndarray, int], np.ndarray] | None
    box: tuple[tuple[float, ...], tuple[float, ...]]
    starts: Callable[[int, np.random.Generator], np.ndarray]
    obs_map: Callable[[np.ndarray], np.ndarray] | None = None
    trim: Callable[[Transitions], Transitions] | None = None
    choices: dict = field(default_factory=dict)

    def collect(self, n_episodes: int, seed: int) -> Transitions:
        data = collect_batch(self.truth, self.data_policy, n_episodes, self.task.horizon, seed,
                             discrete=self.task.discrete, reset=self.data_reset)
        if self.obs_map is None:
            return data
        return Transitions(self.obs_map(data.observations), data.actions, data.rewards,
                           self.obs_map(data.next_observations), data.terminals, data.discrete,
                           data.episode_ids)

    def planner(self, theta: np.ndarray, patience: int):
        return plan(self.task, self.model(theta).successor, patience=patience)


def mountain_car(rock_c: float, grid: tuple[int, int]) -> Problem:
    """§5.3.1 with rock strength c (data: uniformly random policy from uniform starts)."""
    p = mc.MountainCarParams(rock_c=rock_c)
    task = mountain_car_task(grid)

    def true_successor(states: np.ndarray, k: int) -> np.ndarray:
        return mc.step_batch(p, states, np.full(len(states), k))[0]

    def trim(data: Transitions) -> Transitions:
        return data.subset(data.observations[:, 0] >= mc.LEFT_HILLTOP)

    return Problem(
        name="mountain-car", env_id="kestrel/MountainCarRock-v0", knob="rock_c",
        truth=mc.dynamics(p), data_reset=lambda n, rng: mc.reset_batch(p, n, rng, "uniform"),
        data_policy=random_discrete(2), task=task,
        fit=lambda d: np.asarray(fit_mountain_car(d).theta),
        model=lambda th: MountainCarModel((float(th[0]), float(th[1]))),
        true_successor=true_successor, box=((-0.015, 1.0), (0.0, 5.0)),
        starts=lambda n, rng: mc.reset_batch(p, n, rng), trim=trim,
        choices={"data_start": "uniform over the state box", "rbms_box": [[-0.015, 1.0],
                 [0.0, 5.0]], "trimmed": "transitions with x < -pi/2 removed",
                 "grid_range": "x in [-pi/2-2pi/3, 0.6], v in [-0.07, 0.07]"})


def cartpole(wind_f: float, grid: tuple[int, int, int], wind_form: str = "gravity") -> Problem:
    """§5.3.2 with wind f (data: uniformly random policy from the upright start)."""
    p = cp.CartPoleParams(wind_f=wind_f, wind_form=wind_form)
    task = cartpole_task(grid)
    template = CartPoleModel((1.0, 1.0, 1.0))

    def drop_x(obs: np.ndarray) -> np.ndarray:
        return obs[:, 1:]

    def true_successor(states: np.ndarray, k: int) -> np.ndarray:
        full = np.hstack([np.zeros((len(states), 1)), states])
        return cp.step_batch(p, full, np.full(len(states), k), None)[0][:, 1:]

    return Problem(
        name="cartpole", env_id="kestrel/CartPoleWind-v0", knob="wind_f", truth=cp.dynamics(p),
        data_reset=None, data_policy=random_discrete(2), task=task,
        fit=lambda d: np.asarray(fit_cartpole(d, template).theta),
        model=lambda th: CartPoleModel(tuple(float(t) for t in th)),
        true_successor=true_successor, box=((0.05, 0.05, 0.05), (5.0, 5.0, 5.0)),
        starts=lambda n, rng: np.zeros((n, 3)), obs_map=drop_x,
        choices={"state_for_learning": "(psi, x_dot, psi_dot): x dropped as in the thesis grid",
                 "rbms_box": [[0.05] * 3, [5.0] * 3], "true_model": "noise-free rig dynamics",
                 "wind_form": wind_form,
                 "grid_range": "psi +-pi/15, x_dot +-2, psi_dot +-3"})


#: the state feedback (x, ψ, ẋ, ψ̇) that holds the stand-in's plate (see the MFMC check)
HYDRO_FEEDBACK = np.array([-1.91, 3.93, -8.18, 4.54])


def _poor_controllers(n_total: int, seed: int, feedback_share: float = 0.25) -> DataPolicy:
    """Hand-made, poor controllers for the hydro data (§5.3.3): per episode one of a mis-tuned
    PD on ψ (gains drawn too soft, sometimes of the wrong sign), an open-loop sinusoid,
    uniform random commands, or (a share ``feedback_share``) a state feedback with gains
    mis-scaled by 0.3-1.2 and command noise, abandoned for random commands after 0.5-3 s.
    The thesis's controllers include ones that hold the plate "for a few seconds" and many
    that "quickly fell over"; without the last kind every episode falls within ~1 s and the
    data never show the states a holding controller visits. Our choice of families and
    ranges; none holds the plate for more than ~4 s."""
    rng = np.random.default_rng(seed)
    kind = np.where(rng.random(n_total) < feedback_share, 3, rng.integers(0, 3, n_total))
    kp = rng.uniform(-2.0, 6.0, n_total)
    kd = rng.uniform(-0.5, 1.0, n_total)
    amp = rng.uniform(0.2, 1.0, n_total)
    freq = rng.uniform(0.2, 2.0, n_total)
    gains = HYDRO_FEEDBACK * rng.uniform(0.3, 1.2, (n_total, 4))
    cmd_noise = rng.uniform(0.1, 0.5, n_total)
    give_up = rng.uniform(25, 150, n_total)  # steps of 20 ms: 0.5-3 s

    def policy(obs, idx, t, r):
        pd = np.clip(kp[idx] * obs[:, 1] + kd[idx] * obs[:, 3], -1, 1)
        sine = amp[idx] * np.sin(2 * np.pi * freq[idx] * t * 0.02)
        rand = r.uniform(-1, 1, len(idx))
        held = np.clip(np.sum(obs * gains[idx], axis=1) + cmd_noise[idx] * r.normal(size=len(idx)),
                       -1, 1)
        feedback = np.where(t < give_up[idx], held, rand)
        k = kind[idx]
        return np.select([k == 0, k == 1, k == 2], [pd, sine, rand], feedback)[:, None]

    return policy


def hydro(grid: tuple[int, int, int, int], seed: int) -> Problem:
    """§5.3.3 on the simulated stand-in (data: poor hand-made controllers)."""
    p = hy.HydroParams()
    task = hydro_task(grid)
    template = CartPoleModel((1.0, 1.0, 1.0), task.actions, True, 5.0)
    return Problem(
        name="hydro", env_id="kestrel/HydroCartPole-v0", knob="flow_scale",
        truth=hy.dynamics(p), data_reset=None, data_policy=_poor_controllers(100_000, seed),
        task=task, fit=lambda d: np.asarray(fit_cartpole(d, template).theta),
        model=lambda th: CartPoleModel(tuple(float(t) for t in th), task.actions, True, 5.0),
        true_successor=None, box=((0.05, 0.05, 0.05), (5.0, 5.0, 5.0)),
        starts=lambda n, rng: np.column_stack([np.zeros(n), rng.uniform(-0.02, 0.02, n),
                                               np.zeros((n, 2))]),
        choices={"force_scale": "action a in [-1, 1] is a force of 5a N in the model class",
                 "data_policies": "mis-tuned PD, open-loop sinusoids, uniform random; 25 % a "
                                  "mis-scaled noisy state feedback abandoned after 0.5-3 s",
                 "rbms_box": [[0.05] * 3, [5.0] * 3], "reward": "1 - (psi/(pi/15))^2",
                 "grid_range": "x +-0.3, psi +-pi/15, x_dot +-0.5, psi_dot +-2"})
