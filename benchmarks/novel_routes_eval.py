"""DPGP on novel routes: the default predictor (recent-window weights, velocity-continuing
new-pattern term) against the whole-history weights, the thesis's predictor and constant
velocity.

    python benchmarks/novel_routes_eval.py --model M.npz --train TRAIN.csv --test TEST.csv \
        --radius 500 --max-test 40 --json out.json [--all]

``--model`` is a ``ground train`` file fitted on exactly ``--train``. The test set is the
test trips that start or end more than ``--radius`` m from every training fix
(:func:`ground.motion.novelty.novel_routes`; ``--all`` keeps every test trip), at most
``--max-test`` of them drawn with seed 1. Prints ADE (m), its ratio to constant velocity's
and the fraction inside the 95 % ellipse at 1, 5, 10, 15 and 20 minutes. The rows:
``dpgp`` the model as saved (its defaults), ``dpgp_history_weights`` with
``prediction.weight_window=0`` (eqs. 3.8–3.9 on the whole history), ``dpgp_thesis`` also with
the zero-mean new-pattern term left out (the thesis's §3.2.2 predictor).
"""

from __future__ import annotations

import argparse
import dataclasses
import json

import numpy as np

from ground.motion.evaluate import EvalConfig, run_predict_eval
from ground.motion.model_io import load_model
from ground.motion.novelty import novel_routes
from kestrel.tracks.track_csv import read_tracks

HORIZONS = [60, 300, 600, 900, 1200]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", required=True)
    ap.add_argument("--train", required=True)
    ap.add_argument("--test", required=True)
    ap.add_argument("--radius", type=float, default=500.0)
    ap.add_argument("--max-test", type=int, default=40)
    ap.add_argument("--all", action="store_true")
    ap.add_argument("--json", required=True)
    a = ap.parse_args()
    train, test = read_tracks(a.train), read_tracks(a.test)
    if not a.all:
        test = novel_routes(train, test, a.radius)
    if len(test) > a.max_test:
        rng = np.random.default_rng(1)
        test = [test[i] for i in sorted(rng.choice(len(test), a.max_test, replace=False))]
    variants = {
        "dpgp_history_weights": {"weight_window": 0},
        "dpgp_thesis": {"weight_window": 0, "new_pattern_mean": "zero", "include_new": False},
    }
    doc = run_predict_eval(train, test, HORIZONS, EvalConfig(methods=("dpgp", "cv", "knnv")),
                           models={"dpgp": load_model(a.model)})
    for name, changes in variants.items():
        m = load_model(a.model)
        m.prediction = dataclasses.replace(m.prediction, **changes)
        doc["methods"][name] = run_predict_eval(
            train, test, HORIZONS, EvalConfig(methods=("dpgp",)), models={"dpgp": m}
        )["methods"]["dpgp"]
    doc["radius_m"] = None if a.all else a.radius
    with open(a.json, "w") as f:
        json.dump(doc, f, indent=1)
    print(f"{doc['n_tracks']} trips, {doc['n_cuts']} cuts")
    cv = doc["methods"]["cv"]["ade"]
    for k, m in doc["methods"].items():
        ade = " ".join(f"{m['ade'][str(h)]:6.0f}" for h in HORIZONS)
        ratio = " ".join(f"{m['ade'][str(h)] / cv[str(h)]:.3f}" for h in HORIZONS)
        cov = " ".join(f"{m['inside95'][str(h)]:.2f}" for h in HORIZONS) if "inside95" in m else ""
        print(f"{k:22s} {ade}   {ratio}   {cov}")


if __name__ == "__main__":
    main()
