"""Confidence in [0, 1] per learner: GMRa calibrated on training log densities, SOGP from its
variance.  In-distribution inputs score high, far ones low, monotone in distance, bounded."""

import numpy as np
import pytest
from scipy import stats

from forcelfd.confidence import CalibrationConfig, LikelihoodCalibration, LikelihoodConfidence
from forcelfd.errors import ConfigError, DataError
from forcelfd.policy import Policy
from forcelfd.sogp import SOGP, SOGPConfig


def _policy(n=3, dx=3, dy=2, regression="gmra", seed=0) -> Policy:
    rng = np.random.default_rng(seed)
    d = dx + dy
    a = rng.standard_normal((n, d, d))
    means = 3.0 * rng.standard_normal((n, d))
    A = 0.9 * np.eye(n) + 0.1 / n
    A /= A.sum(axis=1, keepdims=True)
    return Policy(
        task="ball-in-box", regression=regression, rate_hz=50.0,
        input_names=[f"x{i}" for i in range(dx)], input_sources=[["wrench_ext", i] for i in range(dx)],
        output_names=[f"dq{j + 1}" for j in range(dy)], output_signal="dq_cmd",
        input_mean=np.zeros(dx), input_scale=np.ones(dx), output_mean=np.zeros(dy), output_scale=np.ones(dy),
        startprob=np.full(n, 1.0 / n), transmat=A, means=means,
        covars=np.array([x @ x.T / d + 0.3 * np.eye(d) for x in a]), priors=np.full(n, 1.0 / n),
    )


def _sample(p: Policy, rng, n_seq=20, t=60) -> list:
    """Input sequences drawn from the policy's own HMM (its input marginals), numpy only."""
    dx = len(p.input_names)
    out = []
    for _ in range(n_seq):
        s = rng.choice(p.n_states, p=p.startprob)
        X = np.empty((t, dx))
        for k in range(t):
            X[k] = rng.multivariate_normal(p.means[s, :dx], p.covars[s, :dx, :dx])
            s = rng.choice(p.n_states, p=p.transmat[s])
        out.append(X)
    return out


@pytest.mark.parametrize("regression", ["gmra", "gmr"])
def test_in_distribution_scores_high_and_far_inputs_zero(regression):
    rng = np.random.default_rng(1)
    p = _policy(regression=regression)
    conf = LikelihoodConfidence.fit(p, _sample(p, rng))
    held_out = []
    for X in _sample(p, rng, n_seq=10):
        p.reset()
        for x in X:
            p.step(x)
            held_out.append(conf(p.confidence))
    held_out = np.array(held_out)
    assert np.all((held_out >= 0) & (held_out <= 1))
    # by construction about 90 % of the model's own inputs rank above the 10 % quantile: 1
    assert np.mean(held_out == 1.0) > 0.8 and np.median(held_out) == 1.0
    p.reset()
    p.step(p.means[0, :3] + 40.0)  # tens of standard deviations from every state
    assert conf(p.confidence) == 0.0


def test_monotone_in_distance_from_the_state():
    rng = np.random.default_rng(2)
    p = _policy(n=1, regression="gmr")
    conf = LikelihoodConfidence.fit(p, _sample(p, rng, n_seq=10))
    direction = rng.standard_normal(3)
    direction /= np.linalg.norm(direction)
    values = []
    for r in np.linspace(0.0, 15.0, 200):
        p.reset()
        p.step(p.means[0, :3] + r * direction)
        values.append(conf(p.confidence))
    values = np.array(values)
    assert np.all(np.diff(values) <= 1e-12)
    assert values[0] == 1.0 and values[-1] == 0.0


def test_cdf_agrees_with_scipy_percentile_of_score():
    rng = np.random.default_rng(3)
    ll = rng.gumbel(-5.0, 2.0, size=20000)
    cal = LikelihoodCalibration(ll, CalibrationConfig(reference_quantile=1.0))
    for v in np.quantile(ll, [0.01, 0.05, 0.2, 0.5, 0.9, 0.999]):
        assert cal.cdf(v) == pytest.approx(stats.percentileofscore(ll, v, kind="weak") / 100.0, abs=2e-3)
        assert cal(v) == pytest.approx(cal.cdf(v))
    assert cal(ll.min() - 1) == 0.0 and cal(ll.max() + 1) == 1.0 and cal(float("nan")) == 0.0
    half = LikelihoodCalibration(ll, CalibrationConfig(reference_quantile=0.5))
    assert half(np.quantile(ll, 0.25)) == pytest.approx(0.5, abs=5e-3)


def test_cdf_is_numpy_interp_to_the_bit():
    """The cdf's Python arithmetic against ``numpy.interp`` on the same knots: random log
    densities inside the range, every knot, and knots repeated (ties in the training data)."""
    rng = np.random.default_rng(27)
    for ll in (rng.normal(-7.0, 3.0, size=5000), np.round(rng.normal(-7.0, 3.0, size=3000), 1)):
        cal = LikelihoodCalibration(ll)
        q, levels = cal.quantiles, np.linspace(0.0, 1.0, len(cal.quantiles))
        xs = np.concatenate([rng.uniform(q[0], q[-1], 20000), q, np.nextafter(q, np.inf)])
        xs = xs[(xs > q[0]) & (xs < q[-1])]
        ours = np.array([cal.cdf(float(x)) for x in xs])
        assert np.array_equal(ours, np.interp(xs, q, levels))
    assert len(np.unique(q)) < len(q)  # the second set has ties


def test_bad_calibration_inputs():
    with pytest.raises(DataError):
        LikelihoodCalibration([1.0, np.nan])
    with pytest.raises(ConfigError):
        CalibrationConfig(reference_quantile=0.0)


def test_sogp_confidence_high_on_data_low_far_monotone_bounded():
    rng = np.random.default_rng(4)
    g = SOGP(SOGPConfig(length_scales=0.5, signal_var=1.0, noise_var=0.01, capacity=100))
    X = rng.uniform(-1, 1, size=(300, 2))
    g.partial_fit(X, np.sin(X[:, :1] * 3))
    inside = np.array([g.confidence(x) for x in rng.uniform(-0.9, 0.9, size=(50, 2))])
    assert np.all(inside > 0.9)
    d = np.array([1.0, 0.5]) / np.linalg.norm([1.0, 0.5])
    along = np.array([g.confidence(1.0 * d + r * d) for r in np.linspace(0.0, 5.0, 100)])
    assert np.all(np.diff(along) <= 1e-9)
    assert along[-1] < 1e-6
    assert np.all((along >= 0) & (along <= 1))
