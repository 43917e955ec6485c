"""The Metropolis–Hastings assignment step (ground.motion.dpgp.mh) and its proposal
(ground.motion.dpgp.proposal): exactness of the approximation where it must be exact, the
invariance of the step's target, and fits that agree with the exact Gibbs step."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import logsumexp

from ground.motion.dpgp import likelihoods as lk
from ground.motion.dpgp import mh
from ground.motion.dpgp import sampler as sm
from ground.motion.dpgp.proposal import SummaryStack, approx_logliks, build_summary
from ground.motion.gp_threads import blas_single_thread
from tests.test_dpgp_model import _line, _shared_theta_model, crossing_flows, make


@pytest.mark.parametrize("rho", [0.0, 0.3])
def test_approximation_is_eq_3_3_when_nothing_is_dropped(rho: float) -> None:
    """With at most ``SUMMARY_POINTS`` pattern points and ``PROPOSAL_QUERY`` query tuples the
    subset-of-data likelihood conditions on everything: it equals the exact eq. 3.3."""
    trajs, _ = crossing_flows(2, seed=3, n=6)
    m = make(n_sweeps=0, random_state=0, track_effect=rho, calibration_fraction=0.0)
    m.fit(trajs)
    cfg, st = m.settings(), m.state_
    for lab, p in st.patterns.items():
        for i in range(len(trajs)):
            others = [k for k in p.members if k != i]
            if not others or st.n_points(others) > 24 or len(st.X[i]) > 10:
                continue
            s = build_summary(cfg, st, others, p.log_hyp)
            got = approx_logliks(cfg, st.X[i], st.Y[i], s)[0]
            want = lk.loglik(cfg, st, st.X[i], st.Y[i], st.desc[i], p, i)
            assert got == pytest.approx(want, rel=1e-7, abs=1e-7), (lab, i)


def _four_tracks():
    rng = np.random.default_rng(4)
    return [_line("a0", (-30, 0), (3.0, 0.0), 5, rng, noise=1.5),
            _line("a1", (-25, 4), (3.0, 0.5), 5, rng, noise=1.5),
            _line("b0", (0, -30), (0.5, 3.0), 5, rng, noise=1.5),
            _line("b1", (-4, -25), (1.0, 2.5), 5, rng, noise=1.5)]


def _asymptotic_sd(P: np.ndarray, pi: np.ndarray) -> np.ndarray:
    """Per state k, the asymptotic standard deviation of √n × (visit frequency − π_k) of a
    finite chain with transition matrix P and stationary law π (fundamental matrix
    Z = (I − P + 1πᵀ)⁻¹: σ² = 2⟨f̄, Z f̄⟩_π − ⟨f̄, f̄⟩_π for f = 1_k)."""
    n = len(pi)
    Z = np.linalg.inv(np.eye(n) - P + np.outer(np.ones(n), pi))
    out = np.empty(n)
    for k in range(n):
        f = np.eye(n)[k] - pi[k]
        out[k] = np.sqrt(2 * pi @ (f * (Z @ f)) - pi @ (f * f))
    return out


def test_mh_step_leaves_the_exact_conditional_invariant(monkeypatch) -> None:
    """Trajectory 3's assignment, the others fixed in {0, 1} and {2}: the visit frequencies of
    many MH steps match the exact conditional of eqs. 3.8–3.9 (enumerated by
    ``log_weights``) within 4 asymptotic standard deviations of the chain (computed from its
    exact transition matrix, so the tolerance is the chain's own noise). The proposal's
    exponent is set to β = −0.5, so that it favours the least likely options and only the
    acceptance ratio's correction can make the frequencies right (without the q(z)/q(k')
    factor the visits are about (0.51, 0.33, 0.16) against π ≈ (0.14, 0.78, 0.08))."""
    monkeypatch.setattr(mh, "TEMPERATURE", -0.5)
    hyp = np.array([[3.0, 2.0, 30.0, 30.0], [3.0, 2.0, 30.0, 30.0]])
    m = _shared_theta_model(_four_tracks(), hyp, 1.0)
    cfg, st = m.settings(), m.state_
    base = max(st.patterns) + 1
    for k, lab in ((0, base), (1, base), (2, base + 1), (3, base + 2)):
        if st.z[k] >= 0:
            sm.move(st, k, -1)
        st.patterns.setdefault(lab, type(next(iter(st.patterns.values())))([], np.log(hyp)))
        sm.move(st, k, lab)
    st.next_label = base + 3
    labels, lw = lk.log_weights(cfg, st, st.X[3], st.Y[3], st.desc[3], 3, float(st.lnew[3]))
    pi = np.exp(lw - logsumexp(lw))                         # [{0,1}, {2}, new]
    assert pi.max() < 0.8 and pi.min() > 0.02                # spread: the test can fail
    bank = SummaryStack.empty()
    lab_counts = np.array([2.0, 1.0])
    q = np.exp(mh.proposal_log_probs(cfg, st, bank, 3, labels, lab_counts))
    # the chain's transition matrix from q and π alone
    A = np.minimum(1.0, (pi[None, :] * q[:, None]) / (pi[:, None] * q[None, :]))
    P = q[None, :] * A
    np.fill_diagonal(P, 0.0)
    P[np.diag_indices(3)] = 1.0 - P.sum(1)
    np.testing.assert_allclose(pi @ P, pi, atol=1e-12)
    n = 400
    visits = np.zeros(3)
    with blas_single_thread():
        for _ in range(n):
            mh.mh_step(cfg, st, 3, bank)
            z = st.z[3]
            visits[labels.index(z) if z in labels else 2] += 1
    freq = visits / n
    sd = _asymptotic_sd(P, pi) / np.sqrt(n)
    assert np.all(np.abs(freq - pi) < 4 * sd), (freq.round(3), pi.round(3), sd.round(4))


def test_mh_fit_matches_the_exact_gibbs_fit() -> None:
    """On two crossing flows the MH sampler and the exact Gibbs sampler both find the true
    partition, and the MH chain counted one step per trajectory and sweep."""
    trajs, labels = crossing_flows(6, seed=0)
    fits = {a: make(n_sweeps=2, random_state=0, assignment=a).fit(trajs)
            for a in ("mh", "gibbs")}
    for m in fits.values():
        assert m.n_patterns_ == 2
        assert len(set(zip(m.assignments_, labels, strict=True))) == 2
    st = fits["mh"].state_
    assert st.sampler_stats["steps"] == 2 * len(st.X)
    assert fits["gibbs"].state_.sampler_stats == {}


def test_summary_without_a_non_source_member_is_the_same_summary() -> None:
    """The MH step reuses a pattern's summary for a member none of its r points came from
    (the proposal must not depend on z_i): removing that member gives the same arrays bit
    for bit, and removing a source member does not."""
    trajs, _ = crossing_flows(8, seed=0)
    m = make(n_sweeps=0, random_state=0, calibration_fraction=0.0).fit(trajs)
    cfg, st = m.settings(), m.state_
    p = max(st.patterns.values(), key=lambda p: len(p.members))
    full = build_summary(cfg, st, p.members, p.log_hyp)
    outside = [k for k in p.members if k not in full.sources]
    assert outside and full.sources
    for i in outside:
        s = build_summary(cfg, st, [k for k in p.members if k != i], p.log_hyp)
        for a, b in ((s.X, full.X), (s.W, full.W), (s.a, full.a)):
            np.testing.assert_array_equal(a, b)
    src = sorted(full.sources)[0]
    s = build_summary(cfg, st, [k for k in p.members if k != src], p.log_hyp)
    assert not np.array_equal(s.X, full.X)
