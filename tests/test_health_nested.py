"""The nested leave-one-pack-out protocol: no choice sees the held-out pack; CLI end to end."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from onboard.health.data import CoolingCycle
from onboard.health.folds import TrainSettings
from onboard.health.nested import InnerPack, NestedPlan, variant_scores
from onboard.health.report import mean_ci
from onboard.health.selection import choose_calibrated
from onboard.health.synthetic import synthetic_stand


def _write(d: Path, cycles: list[CoolingCycle], packs: dict[str, int]) -> None:
    d.mkdir(parents=True, exist_ok=True)
    with open(d / "cooling_cycles.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["pack_id", "cycle", "t_s", "voltage_v", "temp_c"])
        for c in cycles:
            for t, v, e in zip(c.t, c.v, c.e, strict=True):
                w.writerow([c.pack_id, c.cycle, f"{t:.2f}", f"{v:.5f}", f"{e:.3f}"])
    (d / "packs.csv").write_text("pack_id,cycles_to_death\n"
                                 + "".join(f"{k},{v}\n" for k, v in packs.items()))


@pytest.fixture(scope="module")
def stands(tmp_path_factory) -> list[Path]:
    out = []
    for seed in (0, 1):
        cycles, packs = synthetic_stand(6, seed, lives=((40, 50), (90, 100)), stages=(30, 12),
                                        mean_dt_s=60, duration_s=1200)
        d = tmp_path_factory.mktemp(f"stand{seed}")
        _write(d, cycles, packs)
        out.append(d)
    return out


def test_inner_models_never_train_on_the_held_out_pack() -> None:
    plan = NestedPlan.make("x", [str(i) for i in range(13)], TrainSettings(), n_groups=4)
    assert sorted(p for g in plan.groups for p in g) == sorted(plan.packs)
    for p in plan.packs:
        inner = plan.inner(plan.group_of(p))
        assert p in inner.held_out          # the inner model never saw p
        assert plan.outer(p).held_out == (p,)
    def pack(crps: dict[str, float], hits: dict[str, int], near: dict[str, int]) -> InnerPack:
        return InnerPack(n=10, n_near=5, crps=crps, hits90=hits, hits90_near=near,
                         pit={k: np.zeros(10) for k in crps})
    # on pack a, hmm_0.99 has the lower CRPS but under-covers; on b, hmm has, and covers
    table = {"a": pack({"hmm": 9.0, "hmm_0.99": 1.0}, {"hmm": 9, "hmm_0.99": 6},
                       {"hmm": 5, "hmm_0.99": 2}),
             "b": pack({"hmm": 1.0, "hmm_0.99": 5.0}, {"hmm": 9, "hmm_0.99": 9},
                       {"hmm": 4, "hmm_0.99": 5})}
    a_out = {v.name: v for v in variant_scores(table, "a")}   # scores of b only
    assert a_out["hmm"].crps == pytest.approx(0.1) and a_out["hmm"].cov_near == 0.8
    assert choose_calibrated(list(a_out.values())) == "hmm"
    both = {v.name: v for v in variant_scores({**table, "c": table["b"]}, "a")}
    assert both["hmm_0.99"].cov_all == pytest.approx(0.9)
    assert choose_calibrated(variant_scores(table, "b")) == "hmm"   # none calibrated on a:
    # hmm (90 / 100 %) is nearer nominal than hmm_0.99 (60 / 40 %)


def test_mean_ci() -> None:
    e = mean_ci([1.0, 2.0, 3.0])
    assert e["mean"] == pytest.approx(2.0) and e["ci95"] == pytest.approx(2.4841, abs=1e-3)


def test_cli_evaluate_nested(stands: list[Path], tmp_path: Path) -> None:
    from onboard.cli import main

    out = tmp_path / "n.json"
    args = ["evaluate-nested", "--json", str(out), "--sweeps", "2", "--train-stride", "1",
            "--cache", str(tmp_path / "cache"), "--quiet"]
    for d in stands:
        args += ["--stand", str(d)]
    assert main(args) == 0
    res = json.loads(out.read_text())
    across = res["across_stands"]["methods"]
    for m in ("dp", "dp_hmm", "dp_per_cycle", "naive", "linear", "knn", "kmeans"):
        assert across[m]["mae_all"]["n"] == 2
        assert 0 <= across[m]["cov90_all"]["mean"] <= 1
    st = next(iter(res["stands"].values()))
    assert len(st["dp_choice_per_fold"]) == 6
    assert sum(st["methods"]["dp"]["pit_all"]) == pytest.approx(1.0)
    # the synthetic behaviours mark the end of life: the DP must beat the naive baseline there
    assert across["dp"]["mae_lt100"]["mean"] < across["naive"]["mae_lt100"]["mean"]
    # cached training jobs are reused: a second run gives the same numbers
    out2 = tmp_path / "n2.json"
    plots = tmp_path / "plots"
    assert main([*args[:1], "--json", str(out2), *args[3:], "--plots", str(plots)]) == 0
    again = json.loads(out2.read_text())["across_stands"]["methods"]
    assert again["dp"]["mae_all"] == across["dp"]["mae_all"]
    for f in ("fig4_5_mae_nested.png", "fig4_6_replacement_nested.png", "fig4_7_roc_nested.png",
              "pit_stand0.png"):
        assert (plots / f).stat().st_size > 1000
    curve = st["methods"]["dp"]["mae_by_remaining"]
    assert len(curve) == 16 and curve[0] is not None and curve[-1] is None
    assert main(["evaluate-nested", "--stand", str(tmp_path / "nope"), "--json",
                 str(tmp_path / "x.json")]) == 2
    assert np.isfinite(res["wall_s"])
