"""pomdp_py's POUCT and POMCP (Silver & Veness 2010) on kestrel's interception problem.

:class:`PomdpPySearch` answers the same ``plan(problem) -> SearchResult`` as
:class:`~ground.planner.search.ForwardSearch` (it has ``max_depth`` and ``budget_ms`` too),
so a :class:`~ground.planner.policies.SearchPlanner` flies it with the same beliefs, the same
motion-model forecasts and the same rewards; only the solver differs. The generative model is
:class:`~ground.planner.generative.InterceptionModel`.

Per decision a fresh pomdp_py agent is built from the planner's current beliefs (the belief
tracker, not pomdp_py, updates them between decisions, as for the forward search, so neither
solver reuses its previous tree):

* ``pouct`` — root states drawn afresh from the Gaussian beliefs at every simulation;
* ``pomcp`` — a particle belief of ``n_particles`` states drawn from the same Gaussians
  (pomdp_py keeps particles in the tree's belief nodes).

Choices the thesis does not make (it uses forward search only), recorded by the benchmark:
random rollouts (pomdp_py's default) to ``max_depth``; discount ``gamma`` = 0.95 as the
forward search; UCB1 exploration constant = the reward range of one step
(``intercept_bonus − step_penalty`` or ``cell_bonus × targets + 2``), since pomdp_py's
default √2 assumes rewards in [0, 1]; ``n_particles`` = 500.

pomdp_py is the optional ``pomdp`` extra; building a :class:`PomdpPySearch` without it raises
:class:`kestrel.cli.InputError` naming the extra.
"""

from __future__ import annotations

import random
from typing import Any

import numpy as np

from ground.planner.generative import InterceptionModel, SimState
from ground.planner.problem import PlanningProblem
from ground.planner.search import SearchResult
from kestrel.cli import InputError

try:
    import pomdp_py
except ImportError:  # the one-line error PomdpPySearch raises without the extra
    pomdp_py = None
    MISSING = "pomdp_py is not installed: install the 'pomdp' extra (pip install 'kestrel[pomdp]')"
else:
    MISSING = "pomdp_py is not usable: reinstall the 'pomdp' extra (pip install 'kestrel[pomdp]')"

SOLVERS = ("pouct", "pomcp")


def _base(name: str) -> type:
    """pomdp_py's base class ``name``, or ``object`` without the extra (never instantiated)."""
    return getattr(pomdp_py, name) if pomdp_py is not None else object


class _State(_base("State")):  # type: ignore[misc]
    def __init__(self, s: SimState) -> None:
        self.s = s

    def __hash__(self) -> int:
        return hash(self.s)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, _State) and self.s == other.s

    def __deepcopy__(self, memo: dict) -> Any:
        return self   # immutable: POMCP deep-copies its root particles every plan


class _Action(_base("Action")):  # type: ignore[misc]
    def __init__(self, i: int) -> None:
        self.i = i

    def __hash__(self) -> int:
        return self.i

    def __eq__(self, other: object) -> bool:
        return isinstance(other, _Action) and self.i == other.i


class _Observation(_base("Observation")):  # type: ignore[misc]
    def __init__(self, o: tuple) -> None:
        self.o = o

    def __hash__(self) -> int:
        return hash(self.o)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, _Observation) and self.o == other.o


class _Model(_base("BlackboxModel")):  # type: ignore[misc]
    """One call of the generative model per step (pomdp_py's black-box interface)."""

    def __init__(self, g: InterceptionModel) -> None:
        self.g = g

    def sample(self, state: Any, action: Any) -> tuple:
        s, o, r = self.g.step(state.s, action.i)
        return _State(s), _Observation(o), r, 1


class _Policy(_base("RolloutPolicy")):  # type: ignore[misc]
    """Every action is valid; rollouts pick uniformly at random."""

    def __init__(self, n: int, rng: random.Random) -> None:
        self.all = [_Action(i) for i in range(n)]
        self.rng = rng

    def get_all_actions(self, state: Any = None, history: Any = None) -> list:
        return self.all

    def sample(self, state: Any) -> Any:
        return self.rng.choice(self.all)

    def rollout(self, state: Any, history: Any = None) -> Any:
        return self.rng.choice(self.all)


class _GaussianBelief(_base("GenerativeDistribution")):  # type: ignore[misc]
    """Draws a fresh root state from the Gaussian beliefs (POUCT)."""

    def __init__(self, g: InterceptionModel) -> None:
        self.g = g
        self.buf: list[SimState] = []

    def random(self) -> Any:
        if not self.buf:
            self.buf = self.g.sample_root(256)
        return _State(self.buf.pop())

    def mpe(self) -> Any:
        return self.random()


class PomdpPySearch:
    """POUCT or POMCP with the forward search's interface (module docstring).

    solver : "pouct" | "pomcp"; max_depth : tree depth (and forecast steps the planner
    caches); budget_ms : planning time per decision, or None with ``num_sims``;
    num_sims : simulations per decision when ``budget_ms`` is None; seed : per-decision
    seeds derive from it. Last decision's statistics: ``last_sims_``.
    """

    def __init__(self, solver: str = "pouct", max_depth: int = 3,
                 budget_ms: float | None = 30.0, num_sims: int | None = None,
                 gamma: float = 0.95, n_particles: int = 500, seed: int = 0) -> None:
        if pomdp_py is None:
            raise InputError(MISSING)
        if solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
        if budget_ms is None and (num_sims is None or num_sims < 1):
            raise ValueError("give budget_ms or num_sims >= 1")
        if max_depth < 1:
            raise ValueError(f"max_depth must be >= 1, got {max_depth}")
        self.solver = solver
        self.max_depth = max_depth
        self.budget_ms = budget_ms
        self.num_sims = num_sims
        self.gamma = gamma
        self.n_particles = n_particles
        self.seed = seed
        self.n_decisions_ = 0
        self.last_sims_ = 0

    def exploration_const(self, pb: PlanningProblem) -> float:
        """UCB1 constant: the reward range of one step (module docstring)."""
        r = pb.reward
        if r.kind == "cell":
            return r.cell_bonus * len(pb.means) + 2.0
        return r.intercept_bonus - r.step_penalty

    def plan(self, problem: PlanningProblem) -> SearchResult:
        """Choose an action for ``problem`` with pomdp_py (fresh agent and tree)."""
        seed = hash((self.seed, self.n_decisions_)) & 0x7FFFFFFF
        self.n_decisions_ += 1
        rng = random.Random(seed)
        random.seed(seed)          # pomdp_py's own draws (UCB ties) use the module generator
        g = InterceptionModel(problem, seed)
        A = len(problem.actions)
        policy = _Policy(A, rng)
        model = _Model(g)
        if self.solver == "pomcp":
            belief = pomdp_py.Particles([_State(s) for s in g.sample_root(self.n_particles)])
        else:
            belief = _GaussianBelief(g)
        agent = pomdp_py.Agent(belief, policy, blackbox_model=model)
        timing = ({"planning_time": self.budget_ms / 1e3, "num_sims": -1}
                  if self.budget_ms is not None else {"planning_time": -1.0,
                                                      "num_sims": int(self.num_sims or 1)})
        cls = pomdp_py.POMCP if self.solver == "pomcp" else pomdp_py.POUCT
        planner = cls(max_depth=self.max_depth, discount_factor=self.gamma,
                      exploration_const=self.exploration_const(problem),
                      num_visits_init=0, value_init=0, rollout_policy=policy, **timing)
        try:
            action = planner.plan(agent)
        except AttributeError:
            # no simulation started within the budget (pomdp_py then has no tree): one
            planner = cls(max_depth=self.max_depth, discount_factor=self.gamma,
                          exploration_const=self.exploration_const(problem), num_visits_init=0,
                          value_init=0, rollout_policy=policy, planning_time=-1.0, num_sims=1)
            action = planner.plan(agent)
        self.last_sims_ = int(planner.last_num_sims)
        qv = np.full(A, -np.inf)
        for a in policy.all:
            child = agent.tree[a] if agent.tree is not None else None
            if child is not None and child.num_visits > 0:
                qv[a.i] = float(child.value)
        return SearchResult(int(action.i), float(qv[action.i]), qv, self.max_depth,
                            self.last_sims_)
