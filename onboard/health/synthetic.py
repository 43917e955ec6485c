"""Draws from the generative model of thesis §4.1.2 (for tests and benchmarks, not the simulator).

A *behaviour* is a pair of characteristic curves (eqs. 4.2, 4.3) with Gaussian noise; a
synthetic pack walks through a sequence of behaviours over its life, the last ones marking the
approach of death (as in Fig. 4-3). Everything is in raw units (seconds, volts, °C).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from onboard.health.data import CoolingCycle


@dataclass(frozen=True)
class Behaviour:
    """v = b0 + b1·exp(b3·t) (b2 folded into b1), e = cubic(d), noise sds sigma_v, sigma_e."""

    b0: float
    b1: float
    b3: float
    d: tuple[float, float, float, float]
    sigma_v: float = 0.003
    sigma_e: float = 0.05

    def sample(self, rng: np.random.Generator, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        v = self.b0 + self.b1 * np.exp(self.b3 * t) + rng.normal(0, self.sigma_v, len(t))
        e = np.polyval(self.d[::-1], t) + rng.normal(0, self.sigma_e, len(t))
        return v, e


def sample_times(rng: np.random.Generator, duration_s: float = 1800.0,
                 mean_dt_s: float = 20.0) -> np.ndarray:
    """Irregular sample times on [0, duration]: jittered steps of about ``mean_dt_s``."""
    steps = rng.uniform(0.6, 1.4, int(duration_s / mean_dt_s * 1.5) + 2) * mean_dt_s
    t = np.concatenate([[0.0], np.cumsum(steps)])
    return t[t <= duration_s]


#: Three clearly different behaviours (fresh, ageing, near death).
DEFAULT_BEHAVIOURS: tuple[Behaviour, ...] = (
    Behaviour(8.2, 0.30, -1 / 300, (30.0, 4e-3, -1.0e-5, 3.0e-9)),
    Behaviour(8.0, 0.45, -1 / 150, (33.0, 8e-3, -1.6e-5, 4.0e-9)),
    Behaviour(7.7, 0.70, -1 / 60, (37.0, 1.4e-2, -2.6e-5, 6.0e-9)),
)


def sample_mixture(rng: np.random.Generator, behaviours: tuple[Behaviour, ...],
                   labels: np.ndarray, *, pack_id: str = "p0", duration_s: float = 1800.0,
                   mean_dt_s: float = 20.0) -> list[CoolingCycle]:
    """One cycle per label, cycle index = position, drawn from ``behaviours[label]``."""
    out = []
    for k, lab in enumerate(labels):
        t = sample_times(rng, duration_s, mean_dt_s)
        v, e = behaviours[int(lab)].sample(rng, t)
        out.append(CoolingCycle(pack_id, k, t, v, e))
    return out


def synthetic_stand(n_packs: int, seed: int, *, behaviours: tuple[Behaviour, ...] =
                    DEFAULT_BEHAVIOURS, mean_dt_s: float = 20.0,
                    lives: tuple[tuple[int, int], tuple[int, int]] = ((270, 400), (600, 700)),
                    stages: tuple[int, int] = (150, 50), duration_s: float = 1800.0,
                    ) -> tuple[list[CoolingCycle], dict[str, int]]:
    """K packs with bimodal lives (even packs short, odd packs long; default ranges as the
    thesis's 269-697); each pack shows behaviour 0 until ``stages[0]`` cycles before death,
    then 1, then 2 in its last ``stages[1]`` cycles.
    Returns (cycles, {pack_id: cycles_to_death}); cycles count from 0 to cycles_to_death."""
    rng = np.random.default_rng(seed)
    cycles: list[CoolingCycle] = []
    packs: dict[str, int] = {}
    for p in range(n_packs):
        lo, hi = lives[p % 2]
        life = int(rng.integers(lo, hi))
        pid = f"pack{p:02d}"
        packs[pid] = life
        rem = life - np.arange(life + 1)
        labels = np.where(rem < stages[1], 2, np.where(rem < stages[0], 1, 0))
        cycles += sample_mixture(rng, behaviours, labels, pack_id=pid, mean_dt_s=mean_dt_s,
                                 duration_s=duration_s)
    return cycles, packs
