"""One Gaussian process per action as the dynamics model class (thesis §5.4.2).

Each action's GP maps the state s to the displacement s' - s (both components share one
squared-exponential kernel plus white noise, scikit-learn's ``GaussianProcessRegressor``).
The MAP model fits the kernel hyperparameters by maximising the marginal likelihood on all the
data (type-II maximum a posteriori with flat priors). The planner uses the posterior mean as a
deterministic model.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

from ground.batch.transitions import Transitions
from kestrel.cli import InputError


@dataclass(frozen=True)
class GPActionModel:
    """Fitted per-action GPs over the kept data rows."""

    gps: tuple[GaussianProcessRegressor, ...]
    rows: tuple[np.ndarray, ...]

    def successor(self, states: np.ndarray, action: int) -> np.ndarray:
        return states + self.predict(states, action)[0]

    def predict(self, states: np.ndarray, action: int) -> tuple[np.ndarray, np.ndarray]:
        """Posterior mean and standard deviation of the displacement, both (m, d)."""
        mean, sd = self.gps[action].predict(states, return_std=True)
        shape = states.shape
        return mean.reshape(shape), np.broadcast_to(sd.reshape(len(states), -1), shape)


def _kernel():
    return (ConstantKernel(0.01, (1e-5, 10.0)) * RBF(0.2, (0.01, 5.0))
            + WhiteKernel(1e-4, (1e-8, 1e-1)))


def fit_gp_model(data: Transitions, n_actions: int, *, keep: np.ndarray | None = None,
                 kernels: tuple | None = None, seed: int = 0) -> GPActionModel:
    """Fit one GP per action on the rows ``keep`` (all by default).

    Without ``kernels`` the hyperparameters are fitted (MAP, 2 optimiser restarts, seeded);
    with ``kernels`` (e.g. the MAP model's) they are kept fixed and only the data change, which
    is how the data-removal search refits cheaply.
    """
    if not data.discrete:
        raise InputError("fit_gp_model: needs discrete actions")
    keep = np.ones(len(data), bool) if keep is None else keep
    gps, rows = [], []
    for k in range(n_actions):
        sel = np.flatnonzero(keep & (data.actions == k))
        if sel.size < 2:
            raise InputError(f"fit_gp_model: fewer than 2 transitions kept for action {k}")
        if kernels is None:
            gp = GaussianProcessRegressor(_kernel(), n_restarts_optimizer=2, random_state=seed,
                                          normalize_y=False)
        else:
            gp = GaussianProcessRegressor(kernels[k], optimizer=None, normalize_y=False)
        disp = data.next_observations[sel] - data.observations[sel]
        gps.append(gp.fit(data.observations[sel], disp))
        rows.append(sel)
    return GPActionModel(tuple(gps), tuple(rows))
