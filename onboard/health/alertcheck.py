"""Replacement alerts as a user meets them (thesis §4.2.2, Fig. 4-7), pack by pack.

For every pack of a stand the model was not trained on, run the running remaining-life tracker
(:class:`onboard.health.life.RemainingLifeTracker`, the one the monitor uses) over the pack's
cooling cycles in order and record the first cycle at which it alerts,
P(remaining < w) ≥ ``alert_probability``. The lead of an alert is death − first alert
(cycles); a perfectly placed alert has lead ≈ w. The tracker is fed the same behaviour
posteriors the monitor computes per rest (one batched call instead of one per cycle).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from onboard.health.data import CoolingCycle
from onboard.health.dpmixture import CoolingBehaviourModel
from onboard.health.life import DEFAULT_PERSISTENCE, RemainingLifeTracker


def first_alerts(model: CoolingBehaviourModel, cycles: Sequence[CoolingCycle],
                 lives: dict[str, int], *, threshold_w: float = 50.0,
                 alert_probability: float = 0.5, persistence: float = DEFAULT_PERSISTENCE
                 ) -> list[dict[str, Any]]:
    """Per pack: life, first alert cycle (None = died without an alert) and lead."""
    out = []
    for pid in sorted({c.pack_id for c in cycles}, key=lambda p: (len(p), p)):
        pack = sorted((c for c in cycles if c.pack_id == pid), key=lambda c: c.cycle)
        post = model.behaviour_posteriors(pack)
        tr = RemainingLifeTracker(model, threshold_w=threshold_w,
                                  alert_probability=alert_probability, persistence=persistence)
        first = None
        for c, p in zip(pack, post, strict=True):
            if tr.update_posterior(p, c.cycle).alert:
                first = c.cycle
                break
        life = int(lives[pid])
        out.append({"pack": pid, "life": life, "first_alert": first,
                    "lead": None if first is None else life - first})
    return out


def summarise_alerts(rows: Sequence[dict[str, Any]], threshold_w: float) -> dict[str, Any]:
    """Median lead, its distance to w, share alerted > 150 cycles before death, misses."""
    leads = np.array([r["lead"] for r in rows if r["lead"] is not None], float)
    n = len(rows)
    return {"n_packs": n, "missed": int(n - len(leads)),
            "lead_median": float(np.median(leads)) if len(leads) else None,
            "lead_quartiles": [float(x) for x in np.percentile(leads, [25, 75])]
            if len(leads) else None,
            "median_minus_w": float(np.median(leads) - threshold_w) if len(leads) else None,
            "share_lead_gt_150": float(np.mean(leads > 150)) if len(leads) else None,
            "threshold_w": threshold_w}
