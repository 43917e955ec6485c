"""Tests of the DP cooling-behaviour model against the equations of thesis §4.1.2."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy import integrate, optimize, stats
from scipy.special import gammaln
from sklearn.metrics import adjusted_rand_score

from kestrel.cli import InputError
from kestrel.dirichlet import GammaPrior, resample_concentration
from onboard.health.curves import compute_stats, stats_from_arrays
from onboard.health.dpmixture import BehaviourPrior, CoolingBehaviourModel
from onboard.health.dpmixture.behaviour import (
    log_likelihood,
    map_params,
    map_temperature,
    map_voltage,
)
from onboard.health.dpmixture.gibbs import conditional_log_probs
from onboard.health.dpmixture.marginal import (
    log_marginal_new,
    log_marginal_temperature,
    log_marginal_voltage,
)
from onboard.health.dpmixture.model_io import FORMAT_VERSION
from onboard.health.synthetic import DEFAULT_BEHAVIOURS, sample_mixture


def _set_partitions(items: list[int]) -> list[list[list[int]]]:
    if not items:
        return [[]]
    first, rest = items[0], items[1:]
    out = []
    for p in _set_partitions(rest):
        out.append([[first], *p])
        for k in range(len(p)):
            out.append([*p[:k], [first, *p[k]], *p[k + 1:]])
    return out


def _log_eppf(partition: list[list[int]], alpha: float) -> float:
    """log p(partition) under the CRP (Antoniak): α^K Γ(α)/Γ(α+N) Π (n_k − 1)!."""
    n = sum(len(b) for b in partition)
    return (len(partition) * math.log(alpha) + gammaln(alpha) - gammaln(alpha + n)
            + sum(gammaln(len(b)) for b in partition))


def _direct_loglik(model: CoolingBehaviourModel, cyc, p: dict, j: int) -> float:
    """log N(v; b0 + c·exp(b3 t), 1/s_v) + log N(e; cubic, 1/s_e) from raw samples."""
    tn, vn, en = model.norm_.apply(cyc.t, cyc.v, cyc.e)
    b3 = model.prior.grid[p["g"][j]]
    mv = p["b0"][j] + p["c"][j] * np.exp(b3 * tn)
    me = np.polyval(p["d"][j][::-1], tn)
    return float(stats.norm.logpdf(vn, mv, 1 / math.sqrt(p["s_v"][j])).sum()
                 + stats.norm.logpdf(en, me, 1 / math.sqrt(p["s_e"][j])).sum())


@pytest.fixture(scope="module")
def tiny() -> tuple[CoolingBehaviourModel, list]:
    rng = np.random.default_rng(3)
    cycles = sample_mixture(rng, DEFAULT_BEHAVIOURS, np.array([0, 0, 2, 2]), duration_s=400,
                            mean_dt_s=40)
    model = CoolingBehaviourModel(n_sweeps=1, n_mc=64, random_state=0).fit(
        cycles, np.array([40, 39, 3, 2]))
    return model, cycles


@pytest.mark.parametrize("i", [0, 2, 3])
def test_gibbs_conditional_matches_partition_enumeration(tiny, i: int) -> None:
    """Eqs. 4.7/4.8: p(z_i | z_-i) equals the normalised joint over all set partitions of 4
    trajectories that agree with z_-i (CRP prior × likelihoods, singleton = eq. 4.8 integral)."""
    model, cycles = tiny
    alpha = 0.7
    z = np.array([0, 0, 1, 1])
    others = [m for m in range(4) if m != i]
    blocks = [[m for m in others if z[m] == k] for k in range(2)]
    blocks = [b for b in blocks if b]
    labels = np.full(4, -1)
    for k, b in enumerate(blocks):
        labels[b] = k
    st = compute_stats(cycles, model.norm_, model.prior.grid)
    params = map_params(model.prior,
                        st.take(np.array(others)).sum_by(labels[others], len(blocks)))
    zz = labels.copy()
    zz[i] = 0
    log_m_i = float(log_marginal_new(model.prior, st.take(slice(i, i + 1)), model.mc_draws_)[0])
    got = np.exp(conditional_log_probs(
        i, zz, len(blocks), log_likelihood(st.take(slice(i, i + 1)), params)[0], log_m_i, alpha))
    target_other = sorted(sorted(b) for b in blocks)
    want = np.zeros(len(blocks) + 1)
    for part in _set_partitions(list(range(4))):
        restricted = sorted(sorted(m for m in b if m != i) for b in part)
        restricted = [b for b in restricted if b]
        if restricted != target_other:
            continue
        lp = _log_eppf(part, alpha)
        blk_i = next(b for b in part if i in b)
        if len(blk_i) == 1:
            slot = len(blocks)
            lp += log_m_i
        else:
            slot = next(k for k, b in enumerate(blocks) if set(b) <= set(blk_i))
            lp += _direct_loglik(model, cycles[i], params, slot)
        want[slot] = math.exp(lp)
    want /= want.sum()
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-12)


def _lin_marginal(y: np.ndarray, x: np.ndarray, mu0: np.ndarray, s0: np.ndarray,
                  s: float) -> float:
    """log N(y; X μ0, I/s + X S0⁻¹ Xᵀ) evaluated directly in n dimensions (no Woodbury)."""
    cov = np.eye(len(y)) / s + x @ np.diag(1 / s0) @ x.T
    r = y - x @ mu0
    sign, logdet = np.linalg.slogdet(cov)
    assert sign > 0
    return float(-0.5 * (len(y) * math.log(2 * math.pi) + logdet + r @ np.linalg.solve(cov, r)))


def _quad_over_s(f, shape: float, scale: float, centre: float) -> float:
    """log ∫ exp(f(s)) G(s; shape, scale) ds by adaptive quadrature in log s."""
    def integrand(u: float, off: float) -> float:
        s = math.exp(u)
        return math.exp(f(s) + stats.gamma.logpdf(s, shape, scale=scale) + u - off)
    us = np.linspace(math.log(centre) - 8, math.log(centre) + 8, 81)
    u0 = float(us[np.argmax([f(math.exp(u)) + stats.gamma.logpdf(math.exp(u), shape,
                                                                  scale=scale) + u
                             for u in us])])
    off = f(math.exp(u0)) + stats.gamma.logpdf(math.exp(u0), shape, scale=scale) + u0
    val, _ = integrate.quad(integrand, u0 - 6, u0 + 6, args=(off,), limit=400, points=[u0])
    return math.log(val) + off


def test_new_behaviour_integral_matches_quadrature() -> None:
    """Eq. 4.8 Monte Carlo (Rao-Blackwellised) ≈ exact Gaussian marginal + quadrature in s."""
    rng = np.random.default_rng(0)
    t = np.sort(rng.uniform(-1.5, 1.5, 9))
    v = 0.3 + 0.5 * np.exp(-1.2 * t) + rng.normal(0, 0.05, 9)
    e = 0.1 - 0.8 * t + 0.2 * t**3 + rng.normal(0, 0.05, 9)
    prior = BehaviourPrior(gamma_v=(2.0, 200.0), gamma_e=(2.0, 200.0),
                           b3_grid=(-3.0, -1.6, -1.0, -0.4, 0.3, 1.1))
    grid = prior.grid
    st = stats_from_arrays(t, v, e, np.array([9]), grid)
    eps = np.random.default_rng(1).standard_normal(6000)
    got_e = float(log_marginal_temperature(prior, st, eps)[0])
    x_e = t[:, None] ** np.arange(4)
    mu_e, s0_e = np.asarray(prior.mu_e, float), np.asarray(prior.prec_e, float)
    want_e = _quad_over_s(lambda s: _lin_marginal(e, x_e, mu_e, s0_e, s), 2.0, 200.0, 400.0)
    assert got_e == pytest.approx(want_e, abs=0.03)
    got_v = float(log_marginal_voltage(prior, st, eps)[0])
    mc, pc = prior.c_prior
    mu_v = np.array([prior.mu_v[0], mc])
    s0_v = np.array([prior.prec_v[0], pc])
    log_pi = prior.log_b3_prior
    per_g = [log_pi[g] + _quad_over_s(
        lambda s, g=g: _lin_marginal(v, np.column_stack([np.ones(9), np.exp(grid[g] * t)]),
                                     mu_v, s0_v, s), 2.0, 200.0, 400.0)
        for g in range(len(grid))]
    want_v = float(np.logaddexp.reduce(per_g))
    assert got_v == pytest.approx(want_v, abs=0.03)


def test_cubic_map_matches_numerical_optimisation() -> None:
    """Coordinate ascent on the §4.1.2 closed-form conditionals reaches the joint MAP."""
    rng = np.random.default_rng(2)
    lens = np.array([15, 20, 12])
    t = np.concatenate([np.sort(rng.uniform(-1.6, 1.6, n)) for n in lens])
    e = 0.3 - 0.9 * t - 0.2 * t**2 + 0.15 * t**3 + rng.normal(0, 0.1, len(t))
    v = np.zeros_like(t)
    prior = BehaviourPrior(gamma_e=(2.0, 50.0), prec_e=(0.5, 0.5, 0.5, 0.5),
                           mu_e=(0.1, 0.0, 0.0, 0.0))
    st = stats_from_arrays(t, v, e, lens, prior.grid)
    d, s = map_temperature(prior, st.sum_by(np.zeros(3, int), 1))
    x = t[:, None] ** np.arange(4)
    mu0, s0 = np.asarray(prior.mu_e), np.asarray(prior.prec_e)

    def neg(theta: np.ndarray) -> float:
        dd, ss = theta[:4], theta[4]
        return -(stats.norm.logpdf(e, x @ dd, 1 / math.sqrt(ss)).sum()
                 + stats.norm.logpdf(dd, mu0, 1 / np.sqrt(s0)).sum()
                 + stats.gamma.logpdf(ss, 2.0, scale=50.0))

    res = optimize.minimize(neg, np.r_[np.zeros(4), 10.0], method="L-BFGS-B",
                            bounds=[(None, None)] * 4 + [(1e-6, None)],
                            options={"ftol": 1e-14, "gtol": 1e-10, "maxiter": 5000})
    np.testing.assert_allclose(d[0], res.x[:4], atol=2e-4)
    assert s[0] == pytest.approx(res.x[4], rel=2e-3)


def test_voltage_map_matches_brute_force_over_grid() -> None:
    rng = np.random.default_rng(4)
    t = np.sort(rng.uniform(-1.6, 1.6, 40))
    prior = BehaviourPrior(b3_grid=(-3.0, -1.5, -0.7, 0.5), gamma_v=(2.0, 100.0))
    grid = prior.grid
    v = 0.2 + 0.4 * np.exp(-1.5 * t) + rng.normal(0, 0.05, 40)
    st = stats_from_arrays(t, v, np.zeros_like(t), np.array([40]), grid)
    b0, c, g, s = map_voltage(prior, st)
    mc, pc = prior.c_prior
    log_pi = prior.log_b3_prior
    best = None
    for gi, b3 in enumerate(grid):
        def neg(th: np.ndarray, b3: float = b3, gi: int = gi) -> float:
            mean = th[0] + th[1] * np.exp(b3 * t)
            return -(stats.norm.logpdf(v, mean, 1 / math.sqrt(th[2])).sum()
                     + stats.norm.logpdf(th[0], prior.mu_v[0], 1 / math.sqrt(prior.prec_v[0]))
                     + stats.norm.logpdf(th[1], mc, 1 / math.sqrt(pc))
                     + stats.gamma.logpdf(th[2], 2.0, scale=100.0) + log_pi[gi])
        r = optimize.minimize(neg, [0.0, 0.1, 10.0], method="L-BFGS-B",
                              bounds=[(None, None), (None, None), (1e-6, None)],
                              options={"ftol": 1e-14, "gtol": 1e-10})
        if best is None or r.fun < best[0]:
            best = (r.fun, gi, r.x)
    assert g[0] == best[1] == 1
    np.testing.assert_allclose([b0[0], c[0]], best[2][:2], atol=1e-4)
    assert s[0] == pytest.approx(best[2][2], rel=2e-3)


def test_alpha_resampling_matches_eq_4_6_by_quadrature() -> None:
    """The α update the sampler uses has eq. 4.6 with a (shape, rate) prior as its stationary
    law: p(α | k, N) ∝ α^k Γ(α)/Γ(α+N) · Gamma(α; shape, rate), normalised by quadrature."""
    k, n, shape, rate = 6, 120, 2.0, 1.5

    def logp(a: float) -> float:
        return (k * math.log(a) + gammaln(a) - gammaln(a + n)
                + stats.gamma.logpdf(a, shape, scale=1.0 / rate))

    z, _ = integrate.quad(lambda a: math.exp(logp(a)), 0, 60, limit=200)
    mean, _ = integrate.quad(lambda a: a * math.exp(logp(a)) / z, 0, 60, limit=200)
    cdf = lambda x: integrate.quad(lambda a: math.exp(logp(a)) / z, 0, x)[0]  # noqa: E731
    rng = np.random.default_rng(0)
    a, draws = 1.0, []
    for _ in range(20000):
        a = resample_concentration(a, k, n, GammaPrior(shape, rate), rng)
        draws.append(a)
    draws = np.array(draws[500:])
    assert draws.mean() == pytest.approx(mean, rel=0.03)
    for q in (0.1, 0.5, 0.9):
        assert cdf(float(np.quantile(draws, q))) == pytest.approx(q, abs=0.02)


def test_alpha_prior_is_shape_and_rate() -> None:
    """A strong prior Gamma(shape 400, rate 4) (mean 100, sd 5) holds α near 100 during the fit;
    read as (shape, scale) it would have mean 1600."""
    cycles = _mixture(12, np.repeat([0, 2], [20, 20]))
    model = CoolingBehaviourModel(alpha_prior=(400.0, 4.0), n_sweeps=4, random_state=0).fit(
        cycles, np.arange(40)[::-1])
    assert model.get_params()["alpha_prior"] == GammaPrior(400.0, 4.0)
    assert 70 < float(np.mean(model.alpha_trace_)) < 130

def _mixture(seed: int, labels: np.ndarray) -> list:
    return sample_mixture(np.random.default_rng(seed), DEFAULT_BEHAVIOURS, labels,
                          duration_s=1200, mean_dt_s=30)


def test_recovers_known_behaviours() -> None:
    labels = np.repeat([0, 1, 2], [90, 60, 50])
    cycles = _mixture(5, labels)
    rem = np.arange(len(labels))[::-1]
    model = CoolingBehaviourModel(n_sweeps=6, random_state=1).fit(cycles, rem)
    assert model.n_behaviours_ == 3
    assert adjusted_rand_score(labels, model.assignments_) > 0.98
    post = model.behaviour_posteriors(_mixture(6, np.array([0, 1, 2])))
    assert len({int(j) for j in post.argmax(axis=1)}) == 3
    assert post.max(axis=1).min() > 0.99


def test_deterministic_given_random_state() -> None:
    labels = np.repeat([0, 2], [30, 30])
    cycles = _mixture(7, labels)
    rem = np.arange(60)[::-1]
    a = CoolingBehaviourModel(n_sweeps=3, random_state=11).fit(cycles, rem)
    b = CoolingBehaviourModel(n_sweeps=3, random_state=11).fit(cycles, rem)
    assert a.to_dict() == b.to_dict()
    np.testing.assert_array_equal(a.assignments_, b.assignments_)


def test_life_pmf_eq_4_9_and_prediction_eq_4_10() -> None:
    labels = np.repeat([0, 2], [40, 20])
    cycles = _mixture(8, labels)
    rem = np.concatenate([np.arange(100, 60, -1), np.arange(20, 0, -1)])
    model = CoolingBehaviourModel(n_sweeps=3, random_state=0, sigma_l=7.0).fit(cycles, rem)
    grid = model.life_grid_
    for j in range(model.n_behaviours_):
        brute = sum(stats.norm.pdf(grid, li, 7.0) for li in rem[model.assignments_ == j])
        np.testing.assert_allclose(model.life_pmf_[j], brute / brute.sum(), atol=1e-12)
    pooled = sum(stats.norm.pdf(grid, li, 7.0) for li in rem)
    np.testing.assert_allclose(model.life_pmf_[-1], pooled / pooled.sum(), atol=1e-12)
    c = cycles[-1]
    post = model.behaviour_posterior(c.t, c.v, c.e)
    assert post.shape == (model.n_behaviours_ + 1,) and post.sum() == pytest.approx(1.0)
    pmf = model.predict_pmf(c.t, c.v, c.e)
    np.testing.assert_allclose(pmf, post @ model.life_pmf_)
    assert pmf.sum() == pytest.approx(1.0)
    assert abs(float(grid @ pmf) - rem[-20:].mean()) < 5  # near-death behaviour


@pytest.fixture(scope="module")
def saved(tmp_path_factory: pytest.TempPathFactory) -> tuple[CoolingBehaviourModel, Path]:
    cycles = _mixture(9, np.repeat([0, 1], [25, 25]))
    model = CoolingBehaviourModel(n_sweeps=2, random_state=0).fit(cycles, np.arange(50)[::-1])
    path = tmp_path_factory.mktemp("m") / "model.json"
    model.save(path)
    return model, path


def test_save_load_round_trip(saved) -> None:
    model, path = saved
    loaded = CoolingBehaviourModel.load(path)
    c = _mixture(10, np.array([1]))[0]
    np.testing.assert_allclose(loaded.behaviour_posterior(c.t, c.v, c.e),
                               model.behaviour_posterior(c.t, c.v, c.e), rtol=1e-12)
    np.testing.assert_allclose(loaded.life_pmf_, model.life_pmf_)
    assert loaded.to_dict()["behaviours"] == model.to_dict()["behaviours"]
    assert json.loads(path.read_text())["format"] == "kestrel-cooling-behaviour-model"


@pytest.mark.parametrize(
    ("mutate", "fragment"),
    [
        (lambda d: d.update(format="other"), "format is 'other'"),
        (lambda d: d.update(version=99), "unsupported model version 99"),
        (lambda d: d["params"]["alpha_prior"].update(rate=-1.0), "bad params"),
        (lambda d: d["params"]["prior"].update(prec_v=[1, 1, 1]), "bad params: prec_v"),
        (lambda d: d["behaviours"][0].update(count=10**6), "train_remaining must be"),
        (lambda d: d["behaviours"][0].update(s_v=-1.0), "precisions must be > 0"),
        (lambda d: d["behaviours"][0].update(b3_index=999), "b3_index out of range"),
        (lambda d: d["life"]["pmf"][0].__setitem__(0, -0.5), "life.pmf rows"),
        (lambda d: d["life"].pop("pmf"), "invalid model: KeyError"),
        (lambda d: d["normalisation"].update(t_scale=0.0), "scales must be > 0"),
        (lambda d: d.update(alpha="x"), "invalid model"),
    ],
)
def test_load_rejects_corrupted_files(saved, tmp_path: Path, mutate, fragment: str) -> None:
    _, path = saved
    data = json.loads(path.read_text())
    mutate(data)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(data))
    with pytest.raises(InputError) as ei:
        CoolingBehaviourModel.load(bad)
    assert fragment in str(ei.value) and str(bad) in str(ei.value)
    assert "\n" not in str(ei.value)


def _as_version_1(data: dict, alpha_scale: float) -> dict:
    """The same model in the version-1 layout: flat priors, alpha_prior = [shape, scale]."""
    old = json.loads(json.dumps(data))
    prm = old["params"]
    pr = prm.pop("prior")
    prm.pop("alpha_prior")
    prm["alpha_prior"] = [1.0, alpha_scale]
    prm["gamma_v"] = [pr["gamma_v"]["shape"], pr["gamma_v"]["scale"]]
    prm["gamma_e"] = [pr["gamma_e"]["shape"], pr["gamma_e"]["scale"]]
    for key in ("mu_v", "prec_v", "mu_e", "prec_e", "b3_grid"):
        prm[key] = pr[key]
    old["version"] = 1
    return old


def test_version_1_file_is_read_with_rate_one_over_scale(saved, tmp_path: Path) -> None:
    model, path = saved
    assert json.loads(path.read_text())["version"] == FORMAT_VERSION == 2
    v1 = tmp_path / "v1.json"
    v1.write_text(json.dumps(_as_version_1(json.loads(path.read_text()), 0.5)))
    loaded = CoolingBehaviourModel.load(v1)
    assert loaded.get_params()["alpha_prior"] == GammaPrior(1.0, 2.0)
    assert loaded.prior == model.prior
    c = _mixture(10, np.array([0]))[0]
    np.testing.assert_array_equal(loaded.predict_pmf(c.t, c.v, c.e),
                                  model.predict_pmf(c.t, c.v, c.e))
    resaved = tmp_path / "v2.json"
    loaded.save(resaved)
    assert json.loads(resaved.read_text())["params"]["alpha_prior"] == {"shape": 1.0,
                                                                        "rate": 2.0}


def test_version_1_scale_without_rate_is_refused(saved, tmp_path: Path) -> None:
    _, path = saved
    v1 = tmp_path / "v1.json"
    v1.write_text(json.dumps(_as_version_1(json.loads(path.read_text()), 5e-324)))
    with pytest.raises(InputError) as ei:
        CoolingBehaviourModel.load(v1)
    msg = str(ei.value)
    assert str(v1) in msg and "no (shape, rate) equivalent" in msg and "\n" not in msg


def test_load_rejects_truncated_json(saved, tmp_path: Path) -> None:
    _, path = saved
    bad = tmp_path / "trunc.json"
    bad.write_text(path.read_text()[: 200])
    with pytest.raises(InputError, match="not a JSON model file"):
        CoolingBehaviourModel.load(bad)


def test_invalid_configuration_is_rejected() -> None:
    cycles = _mixture(1, np.array([0, 1, 2]))
    with pytest.raises(ValueError, match="alpha_prior"):
        CoolingBehaviourModel(alpha_prior=(0.0, 1.0)).fit(cycles, [3, 2, 1])
    with pytest.raises(ValueError, match="prec_e"):
        BehaviourPrior(prec_e=(1.0, 1.0, -1.0, 1.0))
    with pytest.raises(ValueError, match="gamma_v"):
        BehaviourPrior(gamma_v=(1.0, 0.0))
    with pytest.raises(ValueError, match="prior must be a BehaviourPrior"):
        CoolingBehaviourModel(prior=(1.0, 2.0)).fit(cycles, [3, 2, 1])
