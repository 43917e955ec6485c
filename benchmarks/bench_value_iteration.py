"""Value-iteration benchmark: one plan on the 500×250 mountain-car grid (target < 2 s).

Measures building the interpolated transition matrices and the backups, for T = 500 backups
(``patience=0``) and with the stable-policy stop (``patience=30``, the default), on grids of
125×62, 250×125 and 500×250 (how the cost grows with the grid), plus the cart-pole 50×30×30
and hydro 7×11×11×11 grids. The baseline in the same run is the smallest grid: the ratio
column is time per node relative to it (≈ 1 means linear growth in the number of nodes).

Run: ``.venv/bin/python benchmarks/bench_value_iteration.py``
"""

from __future__ import annotations

import time

import numpy as np

from ground.batch.models import CartPoleModel, MountainCarModel
from ground.batch.planning import model_matrices, value_iteration
from ground.batch.tasks import cartpole_task, hydro_task, mountain_car_task


def _time(task, successor, patience: int) -> tuple[float, float]:
    """Process CPU seconds of building the matrices and of the backups (the machine is
    shared, so wall time includes waiting for a core; CPU time does not)."""
    t0 = time.process_time()
    mdp = model_matrices(task, successor)
    t1 = time.process_time()
    value_iteration(task, mdp, patience=patience)
    return t1 - t0, time.process_time() - t1


def main() -> None:
    car = MountainCarModel((-0.0025, 3.0)).successor
    base = None
    print("CPU seconds\ngrid        nodes    build s   VI(T=500) s   VI(stop) s   per-node ratio")
    for shape in ((125, 62), (250, 125), (500, 250)):
        task = mountain_car_task(shape)
        build, full = _time(task, car, 0)
        _, stop = _time(task, car, 30)
        per_node = (build + full) / task.grid.size
        base = base or per_node
        print(f"{shape!s:<11} {task.grid.size:>7,}  {build:8.3f}  {full:12.3f}  {stop:11.3f}"
              f"  {per_node / base:8.2f}")
    for name, task, model in (
            ("cartpole 50x30x30", cartpole_task(), CartPoleModel((1.0, 1.0, 1.0))),
            ("hydro 7x11x11x11", hydro_task(), CartPoleModel((1.0, 1.0, 1.0),
                                                             tuple(np.linspace(-1, 1, 21)),
                                                             True, 5.0))):
        build, full = _time(task, model.successor, 0)
        _, stop = _time(task, model.successor, 30)
        print(f"{name}: build {build:.3f} s, VI(T=500) {full:.3f} s, VI(stop) {stop:.3f} s")


if __name__ == "__main__":
    main()
