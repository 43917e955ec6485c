"""``kestrel-lab rbms ice``: GP-per-action MAP against RBMS by data removal (thesis §5.4.2).

Per seed: 100 random episodes from random starts on the ice-and-concrete rig, one GP per
action fitted by MAP, and the data-removal RBMS search from it (scored by MFMC with p = 10,
T = 20 from the fixed start: the data hold too few transitions for T = 100). Both policies are
rolled out on the rig from the start. The plots are the thesis's Figs. 5-7 and 5-8: the GPs'
mean southward displacement for each action over the world, MAP against RBMS, and the slice at
x2 = 0.05 with ± 2 standard deviations.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from firmware_sim.rigs import ice_concrete as ic  # noqa: E402
from ground.batch.bnp_rbms import DataRemovalRBMS, RemovalConfig  # noqa: E402
from ground.batch.gp_model import GPActionModel, fit_gp_model  # noqa: E402
from ground.batch.mfmc import MFMC  # noqa: E402
from ground.batch.planning import plan  # noqa: E402
from ground.batch.tasks import ice_task  # noqa: E402
from harness.experiments.ch5_data import collect_batch, random_discrete  # noqa: E402
from harness.experiments.ch5_stats import ci95, true_return  # noqa: E402

CHOICES = {"layout": "see firmware_sim.rigs.ice_concrete (start (0.05, 0.05), goal x1 >= 0.95, "
           "pits x2 < 0 and x1 in [0.2, 0.8] with x2 >= 0.12)", "slide": 0.05,
           "episodes": 100, "mfmc": "p = 10, T = 20 from the fixed start",
           "removal": "greedy, 40 moves, drop kept rows within a random radius 0.05-0.3 "
           "(max-norm) of a random kept row; MAP kernels fixed", "grid": [41, 45]}


def run_ice(seeds: tuple[int, ...], n_moves: int) -> dict:
    """MAP vs RBMS-by-removal per seed, with true returns from the start."""
    p = ic.IceParams()
    dyn = ic.dynamics(p)
    task = ice_task()
    runs, models = [], {}
    for seed in seeds:
        data = collect_batch(dyn, random_discrete(2), 100, task.horizon, seed, discrete=True,
                             reset=lambda n, rng: ic.reset_batch(p, n, rng, "uniform"))
        map_model = fit_gp_model(data, 2, seed=seed)

        def planner(model: GPActionModel):
            return plan(task, model.successor, patience=0)

        starts = np.tile(np.asarray(p.start), (10, 1))
        mfmc = MFMC(data, 10, 20)
        map_policy = planner(map_model)
        rb = DataRemovalRBMS(data, 2, planner, mfmc, starts,
                             RemovalConfig(n_moves=n_moves, seed=seed)).fit(map_model)
        row = {"seed": seed, "n_transitions": len(data), "kept": int(rb.keep_.sum())}
        for name, pol in (("map", map_policy), ("rbms", rb.policy_)):
            res = true_return(dyn, pol, 1, task.horizon, 0)
            res["mfmc"] = mfmc.evaluate(pol, starts).value
            row[name] = res
        row["trace"] = rb.trace_
        runs.append(row)
        removed = len(data) - int(rb.keep_.sum())
        if not models or removed > models["removed"]:  # plot the seed RBMS changed most
            models = {"map": map_model, "rbms": rb.model_, "data": data, "keep": rb.keep_,
                      "removed": removed, "seed": seed}
    summary = {m: ci95([r[m]["return"] for r in runs]) for m in ("map", "rbms")}
    return {"runs": runs, "summary": summary, "choices": CHOICES, "plotted_seed": models["seed"],
            "_models": models}


def plot_ice(models: dict, out_dir: Path) -> None:
    """Figs. 5-7 (mean southward displacement per action) and 5-8 (slice at x2 = 0.05)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    x1, x2 = np.meshgrid(np.linspace(0, 1, 60), np.linspace(0, 1, 60))
    pts = np.column_stack([x1.ravel(), x2.ravel()])
    data, keep = models["data"], models["keep"]
    fig, axes = plt.subplots(2, 2, figsize=(9, 6), sharex=True, sharey=True)
    for i, name in enumerate(("map", "rbms")):
        for k, label in enumerate(("up", "right")):
            mean = models[name].predict(pts, k)[0][:, 1].reshape(x1.shape)
            ax = axes[i, k]
            cs = ax.contourf(x1, x2, mean, levels=20, cmap="viridis")
            rows = np.flatnonzero((data.actions == k) & (keep if name == "rbms" else True))
            ice = data.observations[rows, 1] >= 0.1
            ax.scatter(*data.observations[rows][~ice].T, marker="x", c="k", s=12)
            ax.scatter(*data.observations[rows][ice].T, marker="x", c="tab:blue", s=12)
            ax.axhline(0.1, color="w", lw=0.8, ls="--")
            ax.set_title(f"{name.upper()} GP, u = {label}: mean Δx2", fontsize=9)
            ax.set_ylim(0, 1)
            fig.colorbar(cs, ax=ax)
    fig.tight_layout()
    fig.savefig(out_dir / "ch5-ice-means.png", dpi=110)
    plt.close(fig)
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.5))
    xs = np.linspace(0, 1, 100)
    sl = np.column_stack([xs, np.full(100, 0.05)])
    for k, label in enumerate(("up", "right")):
        for name, color in (("map", "tab:blue"), ("rbms", "goldenrod")):
            mean, sd = models[name].predict(sl, k)
            axes[k].plot(xs, mean[:, 1], color=color, label=name.upper())
            axes[k].fill_between(xs, mean[:, 1] - 2 * sd[:, 1], mean[:, 1] + 2 * sd[:, 1],
                                 color=color, alpha=0.2)
        axes[k].set_title(f"u = {label}, x2 = 0.05: mean Δx2 ± 2 sd", fontsize=9)
        axes[k].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out_dir / "ch5-ice-slice.png", dpi=110)
    plt.close(fig)
