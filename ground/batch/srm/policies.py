"""Policy classes and structures of policy classes (thesis §6.1.2, eqs. 6.11–6.13).

A structure Π_1 ⊆ Π_2 ⊆ … (eq. 6.11) is fixed before any data are seen. Every class here is
linear in a fixed basis, a ← clip(Σ_i φ_i f_i(s), A), with the weights boxed by the class's
cap l_k (|φ_i| ≤ l_k); with increasing caps the classes are nested. Two bases:

* radial basis functions (eq. 6.12), f_i(s) = exp(−c ‖(s − s̄_i) / h‖²), centres s̄_i on a
  grid fixed beforehand. The thesis gives neither the width c nor a per-dimension scale; we
  scale each state dimension by the grid spacing h and choose c = 1/2 (neighbouring centres
  overlap at e^(−1/2)), recorded by every experiment;
* inverse distance (eq. 6.13), f_i(s) = 1 / max(‖s − l_i‖, ε), with ε (not in the thesis,
  chosen as 0.05 of the smallest grid spacing) keeping the policy Lipschitz and finite.

Actions are clipped to the action space (the thesis's RBF sum is not bounded by itself). For
eq. 6.13 the thesis also describes "tying": class k has its first k − 1 weights free and the
rest equal; :meth:`PolicyStructure.tied` builds that structure.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from kestrel.cli import InputError


def _grid(low, high, counts) -> tuple[np.ndarray, np.ndarray]:
    low = np.asarray(low, dtype=float)
    high = np.asarray(high, dtype=float)
    counts = np.asarray(counts, dtype=int)
    if not (low.shape == high.shape == counts.shape) or np.any(counts < 1) or np.any(high < low):
        raise InputError("basis grid: low, high and counts must match, counts ≥ 1, high ≥ low")
    axes = [np.linspace(lo, hi, n) for lo, hi, n in zip(low, high, counts, strict=True)]
    centres = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(low))
    spacing = np.where(counts > 1, (high - low) / np.maximum(counts - 1, 1), 1.0)
    return centres, np.where(spacing > 0, spacing, 1.0)


@dataclass(frozen=True)
class RBFBasis:
    """f_i(s) = exp(−c ‖(z − s̄_i) / h‖²) with z = s (or z = s·P with a ``projection`` P of
    shape (d_s, d_z), e.g. the intruder's position relative to the camera) (eq. 6.12);
    ``centres`` (M, d_z), ``scale`` h (d_z,)."""

    centres: np.ndarray
    scale: np.ndarray
    width: float = 0.5
    projection: np.ndarray | None = None

    @classmethod
    def grid(cls, low, high, counts, width: float = 0.5,
             projection: np.ndarray | None = None) -> RBFBasis:
        """Centres evenly spaced over the box (``counts`` per dimension), h = grid spacing."""
        centres, spacing = _grid(low, high, counts)
        return cls(centres, spacing, float(width), projection)

    @property
    def n_basis(self) -> int:
        return len(self.centres)

    def features(self, states: np.ndarray) -> np.ndarray:
        """Feature matrix (p, M) for states (p, d_s)."""
        s = np.asarray(states, dtype=float)
        if self.projection is not None:
            s = s @ self.projection
        z = (s[:, None, :] - self.centres[None]) / self.scale
        return np.exp(-self.width * np.einsum("pmd,pmd->pm", z, z))

    def describe(self) -> dict:
        proj = None if self.projection is None else np.asarray(self.projection).tolist()
        return {"kind": "rbf", "n_basis": self.n_basis, "width_c": self.width,
                "scale": self.scale.tolist(), "centres": self.centres.tolist(),
                "projection": proj}


@dataclass(frozen=True)
class InverseDistanceBasis:
    """f_i(s) = 1 / max(‖(s − l_i) / h‖, ε) (eq. 6.13)."""

    centres: np.ndarray
    scale: np.ndarray
    eps: float = 0.05

    @classmethod
    def grid(cls, low, high, counts, eps: float = 0.05) -> InverseDistanceBasis:
        centres, spacing = _grid(low, high, counts)
        return cls(centres, spacing, float(eps))

    @property
    def n_basis(self) -> int:
        return len(self.centres)

    def features(self, states: np.ndarray) -> np.ndarray:
        z = (np.asarray(states, dtype=float)[:, None, :] - self.centres[None]) / self.scale
        return 1.0 / np.maximum(np.sqrt(np.einsum("pmd,pmd->pm", z, z)), self.eps)

    def describe(self) -> dict:
        return {"kind": "inverse_distance", "n_basis": self.n_basis, "eps": self.eps,
                "scale": self.scale.tolist(), "centres": self.centres.tolist()}


@dataclass(frozen=True)
class LinearPolicy:
    """a = clip(f(s) @ Φ, low, high); maps states (p, d_s) to actions (p, d_a)."""

    basis: RBFBasis | InverseDistanceBasis
    weights: np.ndarray  # (M, d_a)
    low: np.ndarray
    high: np.ndarray

    def __call__(self, states: np.ndarray) -> np.ndarray:
        s = np.atleast_2d(np.asarray(states, dtype=float))
        return np.clip(self.basis.features(s) @ self.weights, self.low, self.high)


@dataclass(frozen=True)
class PolicyClass:
    """Π_k: weights boxed by |φ| ≤ ``cap``; with ``n_free`` set, weights i ≥ n_free − 1 are
    tied to one value (the tied structure of §6.1.2). Parameters θ live in the box
    [−cap, cap]^n_params and map to the weight matrix by :meth:`weights`."""

    basis: RBFBasis | InverseDistanceBasis
    cap: float
    low: np.ndarray
    high: np.ndarray
    n_free: int | None = None
    _expand: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        m = self.basis.n_basis
        free = m if self.n_free is None else int(self.n_free)
        expand = np.zeros((m, free))
        expand[np.arange(m), np.minimum(np.arange(m), free - 1)] = 1.0
        object.__setattr__(self, "_expand", expand)

    @property
    def action_dim(self) -> int:
        return len(self.low)

    @property
    def n_params(self) -> int:
        return self._expand.shape[1] * self.action_dim

    def weights(self, theta: np.ndarray) -> np.ndarray:
        """θ (n_params,) → Φ (M, d_a), θ clipped into the class's box first."""
        t = np.clip(np.asarray(theta, dtype=float), -self.cap, self.cap)
        return self._expand @ t.reshape(-1, self.action_dim)

    def policy(self, theta: np.ndarray) -> LinearPolicy:
        return LinearPolicy(self.basis, self.weights(theta), self.low, self.high)

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``n`` restart points (n, n_params): the first ⌈n/2⌉ uniform in the box, the rest at
        uniformly drawn vertices (every |φ_i| = l_k, random signs).

        The thesis says only "random restarts" (§6.1.2). With actions clipped to the action
        space the extreme policies (bang-bang, e.g. the pendulum's stabilising
        φ_i = 50·sign(θ̄_i + θ̇̄_i/3)) sit at the box's vertices, which uniform draws in a
        16-dimensional box essentially never reach; the same draws serve π̂_k, MR and every
        supremum of eq. 6.8, so a stronger search also raises R̂ (a weak one under-estimates it).
        """
        n_box = (n + 1) // 2
        box = rng.uniform(-self.cap, self.cap, size=(n_box, self.n_params))
        signs = rng.choice(np.array([-1.0, 1.0]), size=(n - n_box, self.n_params))
        return np.vstack([box, self.cap * signs])

    def lift(self, theta: np.ndarray, smaller: PolicyClass) -> np.ndarray:
        """Parameters in this class of the policy ``smaller.policy(theta)`` (Π_j ⊆ Π_k)."""
        w = smaller.weights(theta)
        free = self._expand.shape[1]
        return w[:free].reshape(-1)


@dataclass(frozen=True)
class PolicyStructure:
    """Nested policy classes Π_1 ⊆ Π_2 ⊆ … (eq. 6.11), fixed before the data are seen."""

    classes: tuple[PolicyClass, ...]

    def __post_init__(self) -> None:
        if not self.classes:
            raise InputError("a policy structure needs at least one class")
        for a, b in zip(self.classes, self.classes[1:], strict=False):
            free_a, free_b = a.n_params, b.n_params
            grows = (b.cap > a.cap and free_b >= free_a) or (b.cap == a.cap and free_b > free_a)
            if not grows:
                raise InputError(
                    f"policy classes must be nested and growing: caps "
                    f"{[c.cap for c in self.classes]} are not strictly increasing"
                )

    @classmethod
    def capped(cls, basis, caps, low, high) -> PolicyStructure:
        """Eq. 6.12 / 6.13 structure by caps l_1 < l_2 < … on |φ_i|."""
        caps = [float(c) for c in caps]
        if any(c < 0 for c in caps):
            raise InputError(f"caps must be ≥ 0, got {caps}")
        if any(b <= a for a, b in zip(caps, caps[1:], strict=False)):
            raise InputError(f"caps must be strictly increasing, got {caps}")
        lo, hi = np.atleast_1d(np.asarray(low, float)), np.atleast_1d(np.asarray(high, float))
        return cls(tuple(PolicyClass(basis, c, lo, hi) for c in caps))

    @classmethod
    def tied(cls, basis, cap, low, high) -> PolicyStructure:
        """Eq. 6.13's second structure: class k unties the first k − 1 weights."""
        lo, hi = np.atleast_1d(np.asarray(low, float)), np.atleast_1d(np.asarray(high, float))
        return cls(tuple(
            PolicyClass(basis, float(cap), lo, hi, n_free=k)
            for k in range(1, basis.n_basis + 1)
        ))

    def __len__(self) -> int:
        return len(self.classes)

    def __getitem__(self, k: int) -> PolicyClass:
        return self.classes[k]

    def describe(self) -> dict:
        first = self.classes[0]
        return {"basis": first.basis.describe(), "caps": [c.cap for c in self.classes],
                "n_free": [c.n_free for c in self.classes],
                "action_low": first.low.tolist(), "action_high": first.high.tolist()}
