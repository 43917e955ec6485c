"""rerun logging of the monitor: per-cycle curves, the remaining-life band, alerts.

Entity layout (one recording, timeline ``cycle`` = the pack's cycle index)::

    /life/pack_<id>/median, /p10, /p90     remaining cycles (eq. 4.10 distribution), Scalars
    /risk/pack_<id>                        P(remaining < w), Scalars
    /behaviour/pack_<id>                   most probable behaviour (-1 = new), Scalars
    /curves/voltage/pack_<id>/measured     this cycle's samples, Points2D
    /curves/voltage/pack_<id>/fitted       this cycle's least-squares curve (eq. 4.2), LineStrips2D
    /curves/voltage/pack_<id>/behaviour    the chosen behaviour's characteristic curve
    /curves/temperature/pack_<id>/...      the same for temperature (eq. 4.3)
    /alerts                                TextLog, one entry per replacement alert
    /events                                TextLog, rejected rests and other notes

The curves are drawn in the model's normalised coordinates (§4.2: time, voltage and
temperature centred -- and here also scaled -- with the training statistics), so that time and
value axes have comparable ranges in a 2D view; scrub the ``cycle`` timeline to step through
the cycles. Without a model normalisation each cycle is standardised on its own.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from onboard.monitor.outputs import HealthReport
from onboard.monitor.segmenter import CompletedRest

log = logging.getLogger(__name__)

CURVE_POINTS = 60


def blueprint() -> rrb.Blueprint:
    """Layout for review: life band + behaviour over cycles, the two curve views, the logs."""
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(
                rrb.TimeSeriesView(origin="/life", name="remaining cycles (median, p10-p90)"),
                rrb.Vertical(
                    rrb.TimeSeriesView(origin="/risk", name="P(remaining < w)"),
                    rrb.TimeSeriesView(origin="/behaviour", name="cooling behaviour id"),
                ),
                column_shares=[3, 2],
            ),
            rrb.Horizontal(
                rrb.Spatial2DView(origin="/curves/voltage", name="voltage rest curve (normalised)"),
                rrb.Spatial2DView(origin="/curves/temperature",
                                  name="temperature rest curve (normalised)"),
            ),
            rrb.Horizontal(
                rrb.TextLogView(origin="/alerts", name="replacement alerts"),
                rrb.TextLogView(origin="/events", name="monitor events"),
            ),
            row_shares=[3, 3, 1],
        ),
        collapse_panels=True,
    )


def quantile(grid: np.ndarray, pmf: np.ndarray, q: float) -> float:
    """Smallest grid value whose cumulative probability reaches ``q``."""
    c = np.cumsum(pmf)
    if c[-1] <= 0:
        return float("nan")
    i = int(np.searchsorted(c / c[-1], q, side="left"))
    return float(grid[min(i, len(grid) - 1)])


class RerunLog:
    """Writes the monitor's per-cycle results to a rerun recording stream."""

    def __init__(self, rec: rr.RecordingStream, model: Any, *, owner: Any = None) -> None:
        self.rec = rec
        self.model = model
        self._owner = owner
        self._styled: set[int] = set()
        self.norm = getattr(model, "norm_", None)
        try:
            grid = model.get_params()["b3_grid"]
        except Exception:  # noqa: BLE001 - any model without one: the default grid
            from onboard.health.curves import DEFAULT_B3_GRID as grid
        self._b3_grid = np.asarray(grid, float)

    @classmethod
    def open(cls, path: Path, model: Any) -> RerunLog:
        from kestrel.recording import open_recording

        cm = open_recording(name="monitor", path=path, blueprint=blueprint())
        rec = cm.__enter__()
        return cls(rec, model, owner=cm)

    def close(self) -> None:
        if self._owner is not None:
            self._owner.__exit__(None, None, None)
            self._owner = None

    # ------------------------------------------------------------------ helpers
    def _style(self, pid: int) -> None:
        if pid in self._styled:
            return
        self._styled.add(pid)
        base = f"/life/pack_{pid}"
        for name, color, width in (("median", [30, 120, 220], 2.5), ("p10", [230, 120, 30], 1.0),
                                   ("p90", [120, 180, 240], 1.0)):
            self.rec.log(f"{base}/{name}", rr.SeriesLines(colors=[color], widths=[width],
                                                            names=[f"pack {pid} {name}"]),
                         static=True)
        self.rec.log(f"/risk/pack_{pid}", rr.SeriesLines(colors=[[200, 40, 40]],
                                                         names=[f"pack {pid}"]), static=True)
        self.rec.log(f"/behaviour/pack_{pid}", rr.SeriesPoints(names=[f"pack {pid}"]),
                     static=True)

    def _normalise(self, t: np.ndarray, v: np.ndarray, e: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self.norm is not None and hasattr(self.norm, "apply"):
            return self.norm.apply(t, v, e)

        def z(x: np.ndarray) -> np.ndarray:
            s = float(np.std(x))
            return (x - float(np.mean(x))) / (s if s > 1e-12 else 1.0)

        return z(t), z(v), z(e)

    def _curves(self, t: np.ndarray, tn: np.ndarray, vn: np.ndarray, en: np.ndarray, est: Any
                ) -> dict[str, dict[str, np.ndarray]]:
        """Fitted (this cycle's least squares, eqs. 4.2-4.3) and chosen-behaviour curves
        (``model.predict_curves``), both in normalised units, on a common time grid."""
        out: dict[str, dict[str, np.ndarray]] = {"voltage": {}, "temperature": {}}
        tg_raw = np.linspace(float(t[0]), float(t[-1]), CURVE_POINTS)
        tg, _, _ = self._normalise(tg_raw, tg_raw, tg_raw)
        if self.norm is None:  # per-cycle standardisation: map the grid like the samples
            tg = np.interp(tg_raw, t, tn)
        try:
            from onboard.health.curves import fit_least_squares, stats_from_arrays

            grid = self._b3_grid
            st = stats_from_arrays(tn, vn, en, np.array([len(tn)]), grid)
            b0, c, b3, *d = fit_least_squares(st, grid)[0]
            out["voltage"]["fitted"] = b0 + c * np.exp(np.clip(b3 * tg, -300, 300))
            out["temperature"]["fitted"] = np.polyval(np.asarray(d)[::-1], tg)
        except Exception as exc:  # noqa: BLE001 - display only; never stop monitoring
            log.debug("no fitted curve: %s", exc)
        curve = getattr(self.model, "predict_curves", None)
        bid = int(getattr(est, "behaviour_id", -1))
        if callable(curve) and bid >= 0 and self.norm is not None:
            try:
                vb, eb = curve(tg_raw, bid)
                _, vbn, ebn = self._normalise(tg_raw, np.asarray(vb, float), np.asarray(eb, float))
                out["voltage"]["behaviour"] = vbn
                out["temperature"]["behaviour"] = ebn
            except Exception as exc:  # noqa: BLE001 - display only
                log.debug("no behaviour curve: %s", exc)
        for k in out:
            out[k]["_t"] = tg
        return out

    # ------------------------------------------------------------------ logging
    def log_cycle(self, rest: CompletedRest, est: Any, report: HealthReport) -> None:
        pid = report.pack_id
        self._style(pid)
        rec = self.rec
        rec.set_time("cycle", sequence=int(report.cycle))
        base = f"/life/pack_{pid}"
        rec.log(f"{base}/median", rr.Scalars(report.median))
        rec.log(f"{base}/p10", rr.Scalars(report.p10))
        grid = getattr(self.model, "life_grid_", None)
        pmf = getattr(est, "pmf", None)
        if grid is not None and pmf is not None and len(grid) == len(pmf):
            rec.log(f"{base}/p90", rr.Scalars(quantile(np.asarray(grid), np.asarray(pmf), 0.9)))
        rec.log(f"/risk/pack_{pid}", rr.Scalars(report.prob_below_w))
        rec.log(f"/behaviour/pack_{pid}", rr.Scalars(report.behaviour_id))
        tn, vn, en = self._normalise(rest.t, rest.v, rest.e)
        curves = self._curves(rest.t, tn, vn, en, est)
        for sig, y in (("voltage", vn), ("temperature", en)):
            root = f"/curves/{sig}/pack_{pid}"
            rec.log(f"{root}/measured",
                    rr.Points2D(np.column_stack([tn, -y]), radii=0.01, colors=[[200, 200, 200]]))
            tg = curves[sig]["_t"]
            for kind, color in (("fitted", [40, 160, 255]), ("behaviour", [255, 140, 0])):
                if kind in curves[sig]:
                    rec.log(f"{root}/{kind}", rr.LineStrips2D(
                        [np.column_stack([tg, -curves[sig][kind]])], colors=[color],
                        radii=0.006, labels=[f"{kind} (behaviour {report.behaviour_id})"
                                             if kind == "behaviour" else kind]))
                else:
                    rec.log(f"{root}/{kind}", rr.Clear(recursive=False))

    def log_alert(self, ev: Any) -> None:
        self.rec.set_time("cycle", sequence=int(ev.cycle))
        self.rec.log("/alerts", rr.TextLog(ev.line(), level=rr.TextLogLevel.WARN))

    def log_event(self, cycle: int, text: str) -> None:
        self.rec.set_time("cycle", sequence=int(cycle))
        self.rec.log("/events", rr.TextLog(text, level=rr.TextLogLevel.INFO))
