"""Seeded synthetic target worlds of thesis ch. 3, with true pattern labels.

Every scenario is a :class:`ScenarioSpec` subclass whose geometry (region, obstacles, start
and destination points, routes) is explicit, immutable and in **metres**; time is in
**seconds**; targets are sampled every ``dt_s`` seconds on average, with ``dt_jitter``
relative jitter (irregular timing is normal in the data kestrel reads). Trajectories are
polylines through waypoints, walked at a per-target speed with small speed fluctuations,
plus Gaussian position noise ``noise_m``.

- ``corridor`` (§3.2.3, Fig. 3-7): targets roughly follow a straight line with occasional
  deviations (a sidestep around a "puddle"). One true pattern.
- ``blocks`` (§3.3.3, after Roy & Earnest 2006, Fig. 3-12): a rectangular region with a
  central obstacle; targets start near the right opening and go to one of three destinations
  on the left wall, above the obstacle with p = 0.75 and below with p = 0.25 — six true
  patterns ``above-0 … below-2``. No point ever lies inside the obstacle (rejection).
- ``city`` (§3.2.3 helicopter scenario): a 20 × 20 grid over ≈ 10 square miles (5.09 km
  square, 254.5 m cells); cars drive along the street grid on a fixed set of routes
  (origin → destination, going x-first or y-first), one true pattern per route.

Region, obstacles and step length come from the mission definition
(:data:`kestrel.mission.definition.REGIONS`), which the ground station reads too; the rest of
the geometry (start and destination points, routes, speeds, noise) only the target generator
needs. Draw targets with :meth:`ScenarioSpec.sample_track` (online, one at a time) or
:meth:`ScenarioSpec.generate` (batch). Same seed → same tracks.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from kestrel.mission.definition import BLOCKS_ENTRY, REGIONS
from kestrel.tracks.trajectory import Trajectory

Point = tuple[float, float]


@dataclass(frozen=True)
class Rect:
    """Axis-aligned rectangle ``[x0, x1] × [y0, y1]`` in metres."""

    x0: float
    y0: float
    x1: float
    y1: float

    def contains(self, xy: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """(N,) bool: points of ``xy`` (N, 2) inside the rectangle grown by ``margin``."""
        p = np.atleast_2d(xy)
        return ((p[:, 0] >= self.x0 - margin) & (p[:, 0] <= self.x1 + margin)
                & (p[:, 1] >= self.y0 - margin) & (p[:, 1] <= self.y1 + margin))

    @property
    def width(self) -> float:
        return self.x1 - self.x0

    @property
    def height(self) -> float:
        return self.y1 - self.y0


@dataclass(frozen=True)
class ScenarioSpec:
    """Geometry and timing shared by all scenarios (see module docstring for units)."""

    name: str
    bounds: Rect
    obstacles: tuple[Rect, ...] = ()
    starts: tuple[Point, ...] = ()
    destinations: tuple[Point, ...] = ()
    dt_s: float = 10.0
    dt_jitter: float = 0.3
    speed_mps: tuple[float, float] = (4.0, 6.0)
    speed_fluct: float = 0.1
    noise_m: float = 2.0
    patterns: tuple[str, ...] = field(default=())

    # -- what subclasses define -------------------------------------------------------------
    def _route(self, rng: np.random.Generator) -> tuple[np.ndarray, str]:
        """Waypoints (K, 2) of one target's path and its true pattern label."""
        raise NotImplementedError

    # -- shared machinery -------------------------------------------------------------------
    def _valid(self, xy: np.ndarray) -> bool:
        if any(ob.contains(xy).any() for ob in self.obstacles):
            return False
        return bool(self.bounds.contains(xy).all())

    def sample_track(self, rng: np.random.Generator, t0: float = 0.0,
                     track_id: str = "0") -> tuple[Trajectory, str]:
        """Draw one target trajectory starting at time ``t0``; returns (track, label).

        Times: ``t_{k+1} = t_k + dt_s·(1 + U(−dt_jitter, dt_jitter))``. Arc length walked:
        ``s(t) = ∫ v(τ) dτ`` with ``v`` the target's speed times a slowly varying factor
        ``1 + speed_fluct·sin(ωt + φ)``. Position: the polyline at ``s(t)`` plus
        N(0, noise_m²) per axis; the last fix is at the end of the path. Samples that touch
        an obstacle or leave the region are redrawn (rejection).
        """
        return self._sample(rng, self._route, t0, track_id)

    def _sample(self, rng: np.random.Generator, route, t0: float,
                track_id: str) -> tuple[Trajectory, str]:
        for _ in range(1000):
            way, label = route(rng)
            tr = self._walk(rng, way, t0, track_id)
            if tr is not None:
                return tr, label
        raise RuntimeError(f"{self.name}: could not draw a valid track (geometry too tight?)")

    def _walk(self, rng: np.random.Generator, way: np.ndarray, t0: float,
              track_id: str) -> Trajectory | None:
        """Walk the polyline ``way`` (K, 2); ``None`` if the result is invalid."""
        seg = np.linalg.norm(np.diff(way, axis=0), axis=1)
        s_cum = np.concatenate([[0.0], np.cumsum(seg)])
        length = s_cum[-1]
        v = rng.uniform(*self.speed_mps)
        omega, phi = 2 * np.pi / rng.uniform(60.0, 240.0), rng.uniform(0, 2 * np.pi)
        n_max = int(length / (v * (1 - self.speed_fluct))
                    / (self.dt_s * (1 - self.dt_jitter))) + 3
        dts = self.dt_s * (1 + rng.uniform(-self.dt_jitter, self.dt_jitter, n_max))
        t_rel = np.concatenate([[0.0], np.cumsum(dts)])
        # s(t) = v (t + (speed_fluct/ω)(cos φ − cos(ωt + φ)))
        s = v * (t_rel + self.speed_fluct / omega
                 * (np.cos(phi) - np.cos(omega * t_rel + phi)))
        k_end = int(np.searchsorted(s, length))
        t_rel, s = t_rel[: k_end + 1], np.minimum(s[: k_end + 1], length)
        xy = np.column_stack([np.interp(s, s_cum, way[:, 0]), np.interp(s, s_cum, way[:, 1])])
        xy = xy + rng.normal(0.0, self.noise_m, xy.shape)
        if len(xy) < 3 or not self._valid(xy):
            return None
        return Trajectory(track_id, t0 + t_rel, xy)

    def generate(self, n: int, seed: int | None = None,
                 t_gap_s: float = 0.0) -> tuple[list[Trajectory], list[str]]:
        """``n`` independent targets (ids ``"0" … str(n-1)``) and their true labels.

        Each target's clock starts at 0 unless ``t_gap_s > 0``, in which case targets follow
        one another (target i starts ``t_gap_s`` after target i−1 ended), as in the thesis's
        one-target-after-another episodes.
        """
        if n < 0:
            raise ValueError("n must be >= 0")
        rng = np.random.default_rng(seed)
        trajs: list[Trajectory] = []
        labels: list[str] = []
        t0 = 0.0
        for i in range(n):
            tr, lab = self.sample_track(rng, t0=t0, track_id=str(i))
            trajs.append(tr)
            labels.append(lab)
            if t_gap_s > 0:
                t0 = float(tr.t[-1]) + t_gap_s
        return trajs, labels


def _jitter(rng: np.random.Generator, p: Point, sd: float) -> np.ndarray:
    return np.asarray(p, dtype=float) + rng.normal(0.0, sd, 2)


@dataclass(frozen=True)
class CorridorSpec(ScenarioSpec):
    """CORRIDOR (§3.2.3): left → right along ``y = 200 m`` with occasional sidesteps.

    With probability ``p_deviation`` a target sidesteps ``deviation_m`` (±, random side) for
    a stretch of the corridor, like walking around a puddle. One pattern ``"corridor"``.
    """

    p_deviation: float = 0.3
    deviation_m: tuple[float, float] = (40.0, 100.0)
    lateral_sd_m: float = 10.0

    def _route(self, rng: np.random.Generator) -> tuple[np.ndarray, str]:
        (sx, sy), (ex, ey) = self.starts[0], self.destinations[0]
        start = np.array([sx, sy + rng.normal(0, self.lateral_sd_m)])
        end = np.array([ex, ey + rng.normal(0, self.lateral_sd_m)])
        pts = [start]
        if rng.random() < self.p_deviation:
            a = rng.uniform(0.2, 0.6)
            b = a + rng.uniform(0.1, 0.3)
            off = rng.choice([-1.0, 1.0]) * rng.uniform(*self.deviation_m)
            for f, d in ((a, 0.0), (a + 0.05, off), (b - 0.05, off), (b, 0.0)):
                p = start + f * (end - start)
                pts.append(np.array([p[0], p[1] + d]))
        pts.append(end)
        return np.vstack(pts), "corridor"


@dataclass(frozen=True)
class BlocksSpec(ScenarioSpec):
    """BLOCKS (§3.3.3): region 1200 × 800 m, obstacle [400, 800] × [250, 550] m.

    Start near the right opening (1150, 400) ± ``start_sd_m``; pass above the obstacle
    (corridor y ≈ 675 m) with probability ``p_above`` = 0.75, else below (y ≈ 125 m); end at
    one of three destinations on the left wall (x = 10 m; y = 150, 400, 650 m). Label
    ``"above-j"`` / ``"below-j"`` for destination j.
    """

    p_above: float = 0.75
    start_sd_m: float = 25.0
    via_sd_m: float = 15.0
    pass_y: tuple[float, float] = (675.0, 125.0)

    def _route(self, rng: np.random.Generator) -> tuple[np.ndarray, str]:
        above = rng.random() < self.p_above
        j = int(rng.integers(len(self.destinations)))
        return self.route_to(rng, above, j), f"{'above' if above else 'below'}-{j}"

    def route_to(self, rng: np.random.Generator, above: bool, j: int) -> np.ndarray:
        """Waypoints for a given side and destination (used by :meth:`sample_episode`)."""
        ob = self.obstacles[0]
        y = self.pass_y[0] if above else self.pass_y[1]
        start = _jitter(rng, self.starts[0], self.start_sd_m)
        enter = np.array([ob.x1 + 50.0, y]) + rng.normal(0, self.via_sd_m, 2)
        leave = np.array([ob.x0 - 50.0, y]) + rng.normal(0, self.via_sd_m, 2)
        dest = _jitter(rng, self.destinations[j], 10.0)
        dest[0] = self.destinations[j][0]
        return np.vstack([start, enter, leave, dest])

    def sample_episode(self, rng: np.random.Generator, n_targets: int = 3, t0: float = 0.0,
                       id_prefix: str = "") -> list[tuple[Trajectory, str]]:
        """Targets that start together and go to *different* destinations (§3.3.3: three
        targets, three destinations), each above (p_above) or below independently."""
        if n_targets > len(self.destinations):
            raise ValueError(f"at most {len(self.destinations)} targets per episode")
        out = []
        for i, j in enumerate(rng.permutation(len(self.destinations))[:n_targets]):
            above = bool(rng.random() < self.p_above)
            lab = f"{'above' if above else 'below'}-{int(j)}"

            def route(r: np.random.Generator, above=above, j=int(j), lab=lab):
                return self.route_to(r, above, j), lab

            out.append(self._sample(rng, route, t0, f"{id_prefix}{i}"))
        return out


@dataclass(frozen=True)
class CitySpec(ScenarioSpec):
    """Helicopter over a city (§3.2.3): ``grid_n`` × ``grid_n`` cells over ≈ 10 mi².

    Streets run along cell centres. ``routes`` are (origin cell, destination cell) pairs;
    a car drives x-first or y-first (each with probability ½), giving one pattern per
    (route, order): label ``"r{i}-xy"`` / ``"r{i}-yx"``.
    """

    grid_n: int = 20
    routes: tuple[tuple[tuple[int, int], tuple[int, int]], ...] = ()
    lane_sd_m: float = 8.0

    @property
    def cell_m(self) -> float:
        return self.bounds.width / self.grid_n

    def cell_centre(self, ij: tuple[int, int]) -> np.ndarray:
        """Centre (x, y) in metres of grid cell ``(i, j)`` (i along x, j along y)."""
        c = self.cell_m
        return np.array([self.bounds.x0 + (ij[0] + 0.5) * c, self.bounds.y0 + (ij[1] + 0.5) * c])

    def cell_of(self, xy: np.ndarray) -> np.ndarray:
        """(N, 2) int grid cells of points ``xy`` (N, 2), clipped to the grid."""
        p = np.atleast_2d(xy)
        ij = np.floor((p - [self.bounds.x0, self.bounds.y0]) / self.cell_m).astype(int)
        return np.clip(ij, 0, self.grid_n - 1)

    def _route(self, rng: np.random.Generator) -> tuple[np.ndarray, str]:
        i = int(rng.integers(len(self.routes)))
        a, b = (self.cell_centre(c) for c in self.routes[i])
        xfirst = rng.random() < 0.5
        corner = np.array([b[0], a[1]]) if xfirst else np.array([a[0], b[1]])
        off = rng.normal(0, self.lane_sd_m, 2)
        way = np.vstack([a, corner, b]) + off
        return way, f"r{i}-{'xy' if xfirst else 'yx'}"


def _region(name: str) -> dict:
    """Region, obstacles and step length of ``name`` from the mission definition
    (:data:`kestrel.mission.definition.REGIONS`: one copy of the numbers for both ends)."""
    r = REGIONS[name]
    return {"bounds": Rect(*r.bounds), "obstacles": tuple(Rect(*o) for o in r.obstacles),
            "dt_s": r.dt_s}


SCENARIOS: dict[str, ScenarioSpec] = {
    "corridor": CorridorSpec(
        name="corridor", **_region("corridor"),
        starts=((0.0, 200.0),), destinations=((1000.0, 200.0),),
        speed_mps=(4.0, 6.0), noise_m=2.0, patterns=("corridor",)),
    "blocks": BlocksSpec(
        name="blocks", **_region("blocks"),
        starts=(BLOCKS_ENTRY,),
        destinations=((10.0, 150.0), (10.0, 400.0), (10.0, 650.0)),
        speed_mps=(4.0, 6.0), noise_m=2.0,
        patterns=tuple(f"{s}-{j}" for s in ("above", "below") for j in range(3))),
    "city": CitySpec(
        name="city", **_region("city"), grid_n=REGIONS["city"].grid_n,
        routes=(((1, 1), (18, 17)), ((18, 2), (2, 16)), ((8, 0), (12, 19)),
                ((0, 9), (19, 12)), ((3, 18), (15, 4)), ((17, 18), (5, 1))),
        speed_mps=(8.0, 14.0), noise_m=5.0,
        patterns=tuple(f"r{i}-{o}" for i in range(6) for o in ("xy", "yx"))),
}


def get_scenario(name: str) -> ScenarioSpec:
    """The registered scenario ``name`` (``corridor``, ``blocks``, ``city``)."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ValueError(f"unknown scenario {name!r}; choose from "
                         f"{', '.join(sorted(SCENARIOS))}") from None
