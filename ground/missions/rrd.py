"""rerun recording of a mission: one ``.rrd`` per run (its episodes on one timeline).

Entities (Fig. 3-14 of the thesis, laid out by :func:`mission_blueprint`):

- ``world/heli`` the helicopter, ``world/heli/path`` its path this episode,
  ``world/heli/r_obs`` and ``world/heli/r_int`` the observation and interception radii;
- ``world/targets/<id>/seen`` true positions seen by the camera (×) and
  ``world/targets/<id>/unseen`` positions it could not see (○), red before interception and
  green after;
- ``world/belief/<id>`` the 2σ ellipse of the belief, ``world/predicted/<id>`` the predicted
  path the planner used;
- ``reward/step``, ``reward/cumulative``, ``model/patterns``, ``planner/decision_ms``.

Timelines: ``step`` (global over the run), ``episode``, ``sim_time`` (seconds in episode).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from ground.missions.runner import StepRecord
from kestrel.recording import open_recording

RED = (220, 40, 40)
GREEN = (40, 180, 60)
BLUE = (40, 90, 230)
CYAN = (0, 190, 210)


def mission_blueprint() -> rrb.Blueprint:
    """Map on the left; rewards and model state on the right."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial2DView(origin="world", name="map"),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="reward", name="reward"),
                rrb.TimeSeriesView(origin="model", name="patterns"),
                rrb.TimeSeriesView(origin="planner", name="decision time (ms)"),
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


def ellipse_points(mean: np.ndarray, cov: np.ndarray, n_sigma: float = 2.0,
                   n: int = 40) -> np.ndarray:
    """(n+1, 2) closed polygon of the ``n_sigma`` ellipse of N(mean, cov)."""
    w, V = np.linalg.eigh(0.5 * (cov + cov.T))
    a = np.linspace(0, 2 * np.pi, n + 1)
    circle = np.column_stack([np.cos(a), np.sin(a)])
    return mean + n_sigma * circle * np.sqrt(np.maximum(w, 0.0)) @ V.T


def _cross(p: np.ndarray, s: float) -> list[np.ndarray]:
    return [np.array([p + [-s, -s], p + [s, s]]), np.array([p + [-s, s], p + [s, -s]])]


class MissionRecorder:
    """Logs :class:`StepRecord` s of a run's episodes to an open recording stream."""

    def __init__(self, rec: rr.RecordingStream, r_obs: float, r_int: float, scale: float
                 ) -> None:
        self.rec = rec
        self.r_obs, self.r_int, self.scale = r_obs, r_int, scale
        self.global_step = 0
        self.episode = -1
        self._reset_episode()

    def _reset_episode(self) -> None:
        self.path: list[np.ndarray] = []
        self.seen_pts: dict[str, list[tuple[np.ndarray, bool]]] = {}
        self.unseen_pts: dict[str, list[tuple[np.ndarray, bool]]] = {}
        self.ids: set[str] = set()

    def start_episode(self, episode: int, obstacles: tuple = ()) -> None:
        if self.ids:
            for tid in self.ids:
                for ent in (f"world/targets/{tid}/seen", f"world/targets/{tid}/unseen",
                            f"world/belief/{tid}", f"world/predicted/{tid}"):
                    self.rec.log(ent, rr.Clear(recursive=False))
        self.episode = episode
        self._reset_episode()
        self.rec.set_time("episode", sequence=episode)
        for k, (x0, y0, x1, y1) in enumerate(obstacles):
            self.rec.log(f"world/obstacles/{k}", rr.Boxes2D(mins=[x0, y0], sizes=[x1 - x0, y1 - y0],
                                                           colors=[(120, 120, 120)]), static=True)

    def __call__(self, s: StepRecord) -> None:
        rec = self.rec
        self.global_step += 1
        rec.set_time("step", sequence=self.global_step)
        rec.set_time("episode", sequence=self.episode)
        rec.set_time("sim_time", duration=s.t_s)
        self.path.append(s.heli_xy)
        rec.log("world/heli", rr.Points2D([s.heli_xy], colors=[BLUE], radii=[self.scale * 0.6]))
        rec.log("world/heli/path", rr.LineStrips2D([np.array(self.path)], colors=[BLUE]))
        circ = np.linspace(0, 2 * np.pi, 65)
        unit = np.column_stack([np.cos(circ), np.sin(circ)])
        if np.isfinite(self.r_obs):
            rec.log("world/heli/r_obs", rr.LineStrips2D([s.heli_xy + self.r_obs * unit],
                                                        colors=[CYAN]))
        rec.log("world/heli/r_int", rr.LineStrips2D([s.heli_xy + self.r_int * unit],
                                                    colors=[BLUE]))
        ids = sorted(s.beliefs)
        self.ids.update(ids)
        for i, tid in enumerate(ids):
            inter = bool(s.intercepted.get(tid, False))
            if s.truth is not None and i < len(s.truth):
                p = np.asarray(s.truth[i], float)
                (self.seen_pts if tid in s.seen else self.unseen_pts).setdefault(
                    tid, []).append((p, inter))
            crosses, ccol = [], []
            for p, it in self.seen_pts.get(tid, []):
                crosses += _cross(p, self.scale * 0.4)
                ccol += [GREEN if it else RED] * 2
            if crosses:
                rec.log(f"world/targets/{tid}/seen", rr.LineStrips2D(crosses, colors=ccol))
            rings = [(p + self.scale * 0.4 * unit, GREEN if it else RED)
                     for p, it in self.unseen_pts.get(tid, [])]
            if rings:
                rec.log(f"world/targets/{tid}/unseen",
                        rr.LineStrips2D([r for r, _ in rings], colors=[c for _, c in rings]))
            m, P = s.beliefs[tid]
            rec.log(f"world/belief/{tid}", rr.LineStrips2D([ellipse_points(m, P)],
                                                           colors=[(230, 150, 0)]))
            if tid in s.forecasts:
                fm, _ = s.forecasts[tid]
                rec.log(f"world/predicted/{tid}", rr.LineStrips2D([np.vstack([m, fm])],
                                                                  colors=[(160, 60, 200)]))
        rec.log("reward/step", rr.Scalars(s.reward))
        rec.log("reward/cumulative", rr.Scalars(s.cumulative))
        if s.n_patterns is not None:
            rec.log("model/patterns", rr.Scalars(float(s.n_patterns)))
        rec.log("planner/decision_ms", rr.Scalars(float(s.decision_ms)))


class RunRecordings:
    """``make_recorder`` for the mission runners: one ``.rrd`` per run
    under ``rrd_dir``, named ``<scenario>_<planner>_run<r>.rrd``."""

    def __init__(self, rrd_dir: str | Path, scenario: str, planner: str) -> None:
        self.dir = Path(rrd_dir)
        self.scenario = scenario.replace(":", "_").replace("/", "_")
        self.planner = planner
        self._open: dict[int, tuple[Any, MissionRecorder]] = {}
        self.paths: list[Path] = []

    def path(self, run: int) -> Path:
        return self.dir / f"{self.scenario}_{self.planner}_run{run}.rrd"

    @contextmanager
    def __call__(self, run: int, episode: int, env: Any) -> Iterator[MissionRecorder]:
        if run not in self._open:
            for r in list(self._open):
                self._close(r)
            cm = open_recording(name="mission", path=self.path(run),
                                blueprint=mission_blueprint())
            rec = cm.__enter__()
            cfg = env.config
            self._open[run] = (cm, MissionRecorder(rec, cfg.r_obs_m, cfg.r_int_m, cfg.cell_m))
            self.paths.append(self.path(run))
        rec = self._open[run][1]
        rec.start_episode(episode, tuple(getattr(env.config, "obstacles", ())))
        yield rec

    def _close(self, run: int) -> None:
        cm, _ = self._open.pop(run)
        cm.__exit__(None, None, None)

    def close(self) -> None:
        for r in list(self._open):
            self._close(r)
