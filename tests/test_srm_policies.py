"""Policy classes of eqs. 6.12 and 6.13 and their structures (eq. 6.11)."""

from __future__ import annotations

import numpy as np
import pytest

from ground.batch.srm import InverseDistanceBasis, PolicyStructure, RBFBasis
from kestrel.cli import InputError


def test_rbf_policy_is_the_clipped_weighted_sum_of_eq_6_12():
    basis = RBFBasis.grid([-1.0], [1.0], [4])  # centres −1, −1/3, 1/3, 1; spacing 2/3
    st = PolicyStructure.capped(basis, [0.0, 0.5], [-0.5], [0.5])
    theta = np.array([0.5, -0.2, 0.3, 0.9])  # 0.9 is outside the cap and is clipped to 0.5
    s = np.array([[0.1], [-0.7], [1.0]])
    centres = np.array([-1, -1 / 3, 1 / 3, 1])
    f = np.exp(-0.5 * ((s - centres) / (2 / 3)) ** 2)
    expect = np.clip(f @ np.array([0.5, -0.2, 0.3, 0.5]), -0.5, 0.5)
    np.testing.assert_allclose(st[1].policy(theta)(s)[:, 0], expect)
    np.testing.assert_allclose(st[0].policy(theta)(s), 0.0)  # cap 0: the zero policy


def test_projection_feeds_the_relative_position():
    proj = np.array([[-1.0, 0.0], [0.0, -1.0], [1.0, 0.0], [0.0, 1.0]])
    basis = RBFBasis.grid([-1, -1], [1, 1], [2, 2], projection=proj)
    s = np.array([[0.2, 0.1, 0.5, -0.3]])
    direct = RBFBasis.grid([-1, -1], [1, 1], [2, 2])
    np.testing.assert_allclose(basis.features(s), direct.features(s[:, 2:] - s[:, :2]))


def test_inverse_distance_basis_of_eq_6_13():
    basis = InverseDistanceBasis.grid([0.0], [1.0], [2], eps=0.05)  # points 0 and 1
    f = basis.features(np.array([[0.25], [1.0]]))
    np.testing.assert_allclose(f, [[4.0, 1 / 0.75], [1.0, 1 / 0.05]])


def test_tied_structure_unties_one_weight_per_class_and_nests():
    basis = InverseDistanceBasis.grid([0.0], [1.0], [3])
    st = PolicyStructure.tied(basis, 1.0, [-5.0], [5.0])
    assert [c.n_params for c in st.classes] == [1, 2, 3]
    np.testing.assert_allclose(st[0].weights([0.4])[:, 0], [0.4, 0.4, 0.4])
    np.testing.assert_allclose(st[1].weights([0.1, -0.3])[:, 0], [0.1, -0.3, -0.3])
    s = np.linspace(0, 1, 7)[:, None]
    for k in range(2):
        theta = np.random.default_rng(k).uniform(-1, 1, st[k].n_params)
        lifted = st[k + 1].lift(theta, st[k])
        np.testing.assert_allclose(st[k + 1].policy(lifted)(s), st[k].policy(theta)(s))


def test_structure_must_grow():
    basis = RBFBasis.grid([-1.0], [1.0], [4])
    a = PolicyStructure.capped(basis, [0.5], [-1.0], [1.0])
    b = PolicyStructure.capped(basis, [0.25], [-1.0], [1.0])
    with pytest.raises(InputError, match="nested and growing"):
        PolicyStructure(a.classes + b.classes)


def test_restarts_reach_the_vertices_of_the_box():
    """Half of the restarts are bang-bang (every |φ_i| = l_k), the rest inside the box."""
    basis = RBFBasis.grid([-1.0, -1.0], [1.0, 1.0], [4, 4])
    cls = PolicyStructure.capped(basis, [0.0, 50.0], [-50.0], [50.0])[1]
    draws = cls.sample(9, np.random.default_rng(0))
    assert draws.shape == (9, 16)
    assert np.all(np.abs(draws) <= 50.0)
    at_vertex = np.all(np.abs(draws) == 50.0, axis=1)
    assert at_vertex.tolist() == [False] * 5 + [True] * 4
    assert len({tuple(np.sign(r)) for r in draws[5:]}) == 4  # distinct random sign patterns
