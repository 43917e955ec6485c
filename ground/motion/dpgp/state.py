"""The learned state of a :class:`~ground.motion.dpgp.DPGP`: one explicit dataclass.

Everything a fitted model knows lives in :class:`DPGPState` (``DPGP.state_``): the flow tuples
of every training trajectory, the pattern assignments ``z`` and each pattern's GP
hyperparameters, α, the data scales and the eq. 3.9 Monte Carlo draws, and the random
generator, so that a model written to a file and read back predicts exactly as the saved one
and keeps learning online as it would have. Every field declares in its metadata how it is
stored (``io``); the model file (:mod:`ground.motion.model_io`) and :meth:`DPGPState.copy`
iterate the fields, so a field added here without a storage kind fails at once instead of
being missed. Fields of kind ``derived`` are caches rebuilt from the others
(:meth:`DPGPState.rebuild_derived`).
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.special import logsumexp

from ground.motion.dpgp.tuples import N_DESC, descriptor
from ground.motion.dpgp_prior import DataScale
from ground.motion.gp import OutputFactor
from ground.motion.moment_matching import PatternSupport, StackedSupports

#: storage kinds of :class:`DPGPState` fields (see the module docstring)
IO_KINDS = ("rng", "ragged", "strings", "ints", "json", "patterns", "scale", "array",
            "optional_array", "derived")


def _io(kind: str, factory: Any = None, default: Any = dataclasses.MISSING,
        tail: tuple[int, ...] = ()) -> Any:
    """A state field stored as ``kind``; ``tail``: the trailing shape of a ragged field's
    per-trajectory arrays."""
    assert kind in IO_KINDS
    meta = {"io": kind, "tail": tail}
    if factory is not None:
        return field(default_factory=factory, metadata=meta)
    return field(default=default, metadata=meta)


@dataclass
class Cache:
    """Exact factorisation of all of a small pattern's points (both outputs), for the block
    leave-one-out likelihood of its members."""

    X: np.ndarray
    facs: list[OutputFactor]
    P: list[np.ndarray]
    offsets: dict[int, tuple[int, int]]


@dataclass
class Pattern:
    """One motion pattern: its member trajectories and GP hyperparameters, plus caches that
    :meth:`invalidate` drops whenever either changes."""

    members: list[int]
    log_hyp: np.ndarray                 # (2, 4): log (σ_x, σ_n, w_x, w_y) per output
    cache: Cache | None = None
    support: PatternSupport | None = None
    fitted_size: int = 0                # size at the last hyperparameter fit
    bbox: np.ndarray | None = None      # (4,) x0, y0, x1, y1 of all member points
    summary: Any = None                 # proposal.Summary of the MH assignment step
    fitted_members: frozenset[int] | None = None   # members at the last fit (not stored)

    def invalidate(self) -> None:
        self.cache = None
        self.support = None
        self.bbox = None
        self.summary = None

    def copy(self) -> Pattern:
        """A pattern sharing the (read-only) caches, with its own member list."""
        return dataclasses.replace(self, members=list(self.members))


@dataclass
class DPGPState:
    """The learned state of a DPGP (see the module docstring)."""

    rng: np.random.Generator = _io("rng", factory=np.random.default_rng)
    X: list[np.ndarray] = _io("ragged", factory=list, tail=(2,))   # positions (m_i, 2)
    Y: list[np.ndarray] = _io("ragged", factory=list, tail=(2,))   # derivatives (m_i, 2)
    dts: list[np.ndarray] = _io("ragged", factory=list)     # sampling intervals (m_i,)
    ids: list[str] = _io("strings", factory=list)           # track id of each trajectory
    z: list[int] = _io("ints", factory=list)                # pattern label (−1: unusable)
    patterns: dict[int, Pattern] = _io("patterns", factory=dict)
    next_label: int = _io("json", default=0)
    alpha: float = _io("json", default=1.0)                 # DP concentration α
    dt: float = _io("json", default=1.0)                    # integration step (s)
    resample_dt: float | None = _io("json", default=None)   # resampling step (None: raw)
    history_n_patterns: list[int] = _io("json", factory=list)
    calibration: dict[str, Any] | None = _io("json", default=None)   # conformal.to_json
    # [label, members at its last hyperparameter fit ...] per pattern (written by publish)
    fit_record: list[list[int]] = _io("json", factory=list)
    scale: DataScale | None = _io("scale", default=None)
    mc_hyp: np.ndarray = _io("array", factory=lambda: np.zeros((0, 2, 4)))
    lnew_s: np.ndarray = _io("array", factory=lambda: np.zeros((0, 0)))
    prior_median: np.ndarray = _io("array", factory=lambda: np.zeros((2, 4)))
    log_sn: np.ndarray | None = _io("optional_array", default=None)   # pooled log σ_n (2,)
    desc: np.ndarray = _io("derived", factory=lambda: np.zeros((0, N_DESC, 2)))
    lnew: np.ndarray = _io("derived", factory=lambda: np.zeros(0))
    order: list[int] = _io("derived", factory=list)          # labels in patterns_ order
    stack_cache: dict[tuple[int, ...], StackedSupports] = _io("derived", factory=dict)
    sampler_stats: dict[str, int] = _io("derived", factory=dict)   # MH step counts (mh.py)

    @classmethod
    def empty(cls, random_state: int | None, alpha: float, dt: float, n_mc: int
              ) -> DPGPState:
        """The state before any trajectory: α at its prior mean, no patterns."""
        return cls(rng=np.random.default_rng(random_state), alpha=float(alpha),
                   dt=float(dt), lnew_s=np.zeros((0, n_mc)))

    @property
    def n_trajectories(self) -> int:
        return len(self.X)

    def rebuild_derived(self) -> None:
        """Recompute every ``derived`` field from the stored ones (after loading)."""
        n, n_mc = len(self.X), self.lnew_s.shape[1] if self.lnew_s.ndim == 2 else 0
        self.desc = (np.stack([descriptor(x) for x in self.X]) if n
                     else np.zeros((0, N_DESC, 2)))
        self.lnew = (logsumexp(self.lnew_s, axis=1) - np.log(n_mc)) if n else np.zeros(0)
        self.order = []
        self.stack_cache = {}
        self.sampler_stats = {}
        for rec in self.fit_record:
            if rec and int(rec[0]) in self.patterns:
                self.patterns[int(rec[0])].fitted_members = frozenset(int(k) for k in rec[1:])

    def record_fits(self) -> None:
        """Copy every pattern's members at its last fit into :attr:`fit_record` (stored, so
        that a model read back refits the same patterns as the one that wrote it)."""
        self.fit_record = [[int(lab), *sorted(int(k) for k in p.fitted_members)]
                           for lab, p in self.patterns.items() if p.fitted_members is not None]

    def copy(self) -> DPGPState:
        """An independent copy (the read-only arrays and pattern caches are shared)."""
        kw: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            kind = f.metadata["io"]
            if kind in ("ragged", "strings", "ints", "json") and isinstance(v, list):
                kw[f.name] = list(v)
            elif kind == "patterns":
                kw[f.name] = {k: p.copy() for k, p in v.items()}
            elif kind in ("array", "optional_array") and v is not None:
                kw[f.name] = v.copy()
            elif kind == "rng":
                kw[f.name] = copy.deepcopy(v)
            elif f.name in ("stack_cache", "sampler_stats"):
                kw[f.name] = {}
            elif isinstance(v, np.ndarray):
                kw[f.name] = v.copy()
            else:
                kw[f.name] = copy.copy(v)
        return DPGPState(**kw)

    def n_points(self, idx: Sequence[int]) -> int:
        """Flow tuples of trajectories ``idx`` together."""
        return sum(len(self.X[k]) for k in idx)

    def gather_groups(self, idx: Sequence[int], cap: int
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The points of trajectories ``idx`` thinned to about ``cap``: positions, derivatives
        and the trajectory index of every point (n,)."""
        total = self.n_points(idx)
        stride = max(1, int(np.ceil(total / cap)))
        if not idx:
            return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, int)
        X = np.concatenate([self.X[k][::stride] for k in idx])
        Y = np.concatenate([self.Y[k][::stride] for k in idx])
        g = np.concatenate([np.full(len(self.X[k][::stride]), k) for k in idx])
        return X, Y, g

    def pattern_sizes(self) -> np.ndarray:
        """Members of each pattern in :attr:`order` (published order), as floats."""
        return np.array([len(self.patterns[lab].members) for lab in self.order], float)
