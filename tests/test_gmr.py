"""GMR and GMRa against independent references: the gmr package and hmmlearn."""

import subprocess
import sys

import numpy as np
import pytest
from gmr import GMM
from hmmlearn.hmm import GaussianHMM

from forcelfd.errors import DataError
from forcelfd.gmr import GMR, GMRa
from forcelfd.hmm import HMMConfig, fit_hmm
from forcelfd.multimap_cases import aliased_demos


def _mixture(rng, n=5, d=9):
    means = rng.standard_normal((n, d)) * 2
    a = rng.standard_normal((n, d, d))
    covars = np.array([x @ x.T / d + 0.3 * np.eye(d) for x in a])
    return rng.dirichlet(np.ones(n) * 2), means, covars


def _marginal_hmm(startprob, transmat, means, covars, in_idx):
    """hmmlearn model of the input marginal: the independent reference for GMRa's alpha."""
    m = GaussianHMM(len(startprob), "full")
    m.n_features = len(in_idx)
    m.startprob_, m.transmat_ = startprob, transmat
    m.means_ = means[:, in_idx]
    m.covars_ = covars[:, in_idx][:, :, in_idx]
    return m


@pytest.mark.parametrize("in_idx", [[0, 1, 2], [1, 4, 7]])
def test_gmr_equals_the_gmr_package(rng, in_idx):
    priors, means, covars = _mixture(rng)
    out_idx = [i for i in range(9) if i not in in_idx]  # gmr's order for the outputs
    X = means[rng.integers(0, 5, 300)][:, in_idx] + rng.standard_normal((300, 3))
    ref = GMM(5, priors, means, covars).predict(np.array(in_idx), X)
    ours = GMR(priors, means, covars, in_idx, out_idx)
    assert np.max(np.abs(ours.predict(X) - ref)) < 1e-9
    stepped = np.array([ours.step(x) for x in X])
    assert np.max(np.abs(stepped - ref)) < 1e-9
    # confidence is log p(x) of the input marginal
    gm = GMM(5, priors, means, covars)
    marg = gm.marginalize(np.array(in_idx)) if hasattr(gm, "marginalize") else None
    assert np.isfinite(ours.confidence)
    if marg is not None:
        dens = marg.to_probability_density(X[-1:])[0]
        assert ours.confidence == pytest.approx(np.log(dens), rel=1e-9)


def test_gmra_alpha_is_hmmlearns_filtered_posterior(rng):
    """alpha_t = p(s_t | x_1..t): the last row of hmmlearn's posterior on the prefix x_1..t;
    the confidence is log p(x_t | x_<t) = score(x_1..t) - score(x_1..t-1)."""
    priors, means, covars = _mixture(rng)
    A = rng.dirichlet(np.ones(5) * 0.5, size=5)
    in_idx, out_idx = [0, 1, 2], list(range(3, 9))
    ref = _marginal_hmm(priors, A, means, covars, in_idx)
    X, _ = ref.sample(40, random_state=1)
    g = GMRa(priors, A, means, covars, in_idx, out_idx)
    Y, alphas, conf = g.filter(X)
    prev_score = 0.0
    for t in range(len(X)):
        assert np.allclose(alphas[t], ref.predict_proba(X[: t + 1])[-1], atol=1e-9)
        score = ref.score(X[: t + 1])
        assert conf[t] == pytest.approx(score - prev_score, abs=1e-8)
        prev_score = score
    # the output is eq. 10: alpha-weighted per-state regressions
    per_state = np.einsum("nij,tj->tni", g.gain, X) + g.offset
    assert np.allclose(Y, np.einsum("tn,tnd->td", alphas, per_state), atol=1e-12)


def test_gmra_never_underflows_on_a_long_sequence(rng):
    priors, means, covars = _mixture(rng)
    A = rng.dirichlet(np.ones(5) * 0.5, size=5)
    ref = _marginal_hmm(priors, A, means, covars, [0, 1, 2])
    X, _ = ref.sample(5000, random_state=2)
    _, alphas, conf = GMRa(priors, A, means, covars, [0, 1, 2], list(range(3, 9))).filter(X)
    assert np.allclose(alphas.sum(axis=1), 1.0, atol=1e-12)
    assert np.all(np.isfinite(conf))
    # the unnormalised forward variable would be ~exp(sum(conf)): far below the float range
    assert conf.sum() < -2000
    assert conf.sum() == pytest.approx(ref.score(X), rel=1e-10)


def test_a_state_the_past_made_very_unlikely_is_not_lost():
    """Left-to-right model. After x = 0, 10, 10, 10 the path that stayed in state 1 is e^-1000
    less likely than the one in state 2 (beyond float range: a normalised probability filter
    drops it), yet for a final x = 0 it is the best explanation (e^-1500 against e^-2000).
    The log-space forward variable keeps it and agrees with hmmlearn's."""
    means = np.array([[0.0, 0.0], [10.0, 1.0], [20.0, 2.0]])
    covars = np.array([np.eye(2) * 0.1] * 3)
    A = np.array([[0.9, 0.1, 0.0], [0.0, 0.9, 0.1], [0.0, 0.0, 1.0]])
    start = np.array([1.0, 0.0, 0.0])
    X = np.array([[0.0], [10.0], [20.0], [20.0], [0.0]])
    g = GMRa(start, A, means, covars, [0], [1])
    _, alphas, conf = g.filter(X)
    ref = _marginal_hmm(start, A, means, covars, [0])
    for t in range(len(X)):
        assert np.allclose(alphas[t], ref.predict_proba(X[: t + 1])[-1], atol=1e-9)
    assert alphas[-1].argmax() == 1
    assert np.sum(conf) == pytest.approx(ref.score(X), rel=1e-12)


def test_far_inputs_keep_alpha_and_confidence_exact(rng):
    """Inputs 1e4 standard deviations away: log-likelihoods of -1e7 per step (the internal
    offset is folded back once it passes 1e6) still give hmmlearn's posterior and score."""
    priors, means, covars = _mixture(rng)
    A = rng.dirichlet(np.ones(5), size=5)
    ref = _marginal_hmm(priors, A, means, covars, [0, 1, 2])
    X, _ = ref.sample(12, random_state=3)
    X[4:8] += 1e4
    _, alphas, conf = GMRa(priors, A, means, covars, [0, 1, 2], list(range(3, 9))).filter(X)
    prev = 0.0
    for t in range(len(X)):
        assert np.allclose(alphas[t], ref.predict_proba(X[: t + 1])[-1], atol=1e-9)
        score = ref.score(X[: t + 1])
        assert conf[t] == pytest.approx(score - prev, rel=1e-9, abs=1e-6)
        prev = score
    assert conf[4:8].max() < -1e6


def test_transition_floor_is_hmmlearns_filter_on_the_smoothed_chain(rng):
    """With eps > 0 GMRa is exactly the forward filter of the HMM whose pi and A are mixed
    with the uniform distribution: (1 - eps) A + eps / N (hmmlearn on that model agrees)."""
    priors, means, covars = _mixture(rng)
    A = rng.dirichlet(np.ones(5) * 0.3, size=5)
    eps, n = 0.02, 5
    ref = _marginal_hmm((1 - eps) * priors + eps / n, (1 - eps) * A + eps / n, means, covars, [0, 1, 2])
    X, _ = ref.sample(30, random_state=4)
    g = GMRa(priors, A, means, covars, [0, 1, 2], list(range(3, 9)), transition_floor=eps)
    _, alphas, conf = g.filter(X)
    for t in range(len(X)):
        assert np.allclose(alphas[t], ref.predict_proba(X[: t + 1])[-1], atol=1e-9)
    assert np.sum(conf) == pytest.approx(ref.score(X), rel=1e-10)
    assert np.allclose(g.transmat.sum(axis=1), 1.0) and g.transmat.min() >= eps / n - 1e-15


def test_transition_floor_lets_the_filter_leave_an_absorbing_state():
    """The demonstrations all ended in state 1, so A_11 = 1.  After 40 steps there, an input
    that state 0 explains (the ball rolled back past the hole) leaves eps = 0 in state 1 and
    its output for as long again (the path that stayed in state 0 is e^-1000 behind); with
    eps = 0.01 the filter moves to state 0 at once."""
    means = np.array([[0.0, 1.0], [5.0, -1.0]])  # (input, output) per state: outputs +1 and -1
    covars = np.array([np.eye(2) * 0.5] * 2)
    A = np.array([[0.9, 0.1], [0.0, 1.0]])
    start = np.array([1.0, 0.0])
    X = np.r_[np.zeros(3), np.full(40, 5.0), np.zeros(10)][:, None]
    stuck = GMRa(start, A, means, covars, [0], [1])
    free = GMRa(start, A, means, covars, [0], [1], transition_floor=0.01)
    y0, a0, _ = stuck.filter(X)
    y1, a1, _ = free.filter(X)
    back = slice(43, 53)
    assert np.all(a0[back, 1] > 0.999) and np.allclose(y0[back, 0], -1.0, atol=1e-2)
    assert np.all(a1[back, 0] > 0.999) and np.allclose(y1[back, 0], 1.0, atol=1e-2)
    # while the input is what the demonstrations showed, both filters agree to within the floor
    assert np.allclose(a0[:43], a1[:43], atol=0.02)
    with pytest.raises(DataError, match="transition_floor"):
        GMRa(start, A, means, covars, [0], [1], transition_floor=1.0)


_aliased_demos = aliased_demos  # the case lives in forcelfd.multimap_cases (shared with the multimap learners)


def test_gmra_resolves_perceptual_aliasing_where_gmr_averages(rng):
    demos = _aliased_demos(rng)
    fit = fit_hmm(np.vstack(demos), [len(d) for d in demos], 5, HMMConfig(n_restarts=3), seed=0)
    p = fit.params()
    gmra = GMRa(p["startprob"], p["transmat"], p["means"], p["covars"], [0], [1])
    # GMR on the same states, weighted by their occupancy
    occ = fit.model.predict_proba(np.vstack(demos)).mean(axis=0)
    gmr = GMR(occ / occ.sum(), p["means"], p["covars"], [0], [1])
    test = _aliased_demos(np.random.default_rng(99), n_demos=1)[0]
    y_true = test[:, 1]
    y_a, _, _ = gmra.filter(test[:, :1])
    y_g = gmr.predict(test[:, :1])
    rmse_a = np.sqrt(np.mean((y_a[:, 0] - y_true) ** 2))
    rmse_g = np.sqrt(np.mean((y_g[:, 0] - y_true) ** 2))
    assert rmse_a < 0.3  # measured 0.17: errors only at the two phase changes
    assert rmse_g > 0.6  # measured 0.81: GMR answers ~0 wherever x is aliased
    aliased = np.r_[5:35, 85:115]
    assert np.all(np.abs(y_a[aliased, 0] - y_true[aliased]) < 0.2)
    # GMR is a function of x alone: for the same x it errs by 2 in the two phases together
    assert np.mean(np.abs(y_g[aliased, 0] - y_true[aliased])) > 0.8


def test_reset_restarts_the_filter(rng):
    priors, means, covars = _mixture(rng)
    A = rng.dirichlet(np.ones(5), size=5)
    g = GMRa(priors, A, means, covars, [0, 1, 2], list(range(3, 9)))
    X = rng.standard_normal((20, 3))
    first = g.filter(X)[0]
    g.step(X[0] * 5)
    g.reset()
    assert np.array_equal(g.alpha, priors)
    assert np.array_equal(g.filter(X)[0], first)


def test_bad_models_and_inputs(rng):
    priors, means, covars = _mixture(rng)
    g = GMR(priors, means, covars, [0, 1, 2], list(range(3, 9)))
    with pytest.raises(DataError, match=r"shape \(3,\)"):
        g.step(np.zeros(4))
    with pytest.raises(DataError, match="NaN"):
        g.step(np.array([0.0, np.nan, 0.0]))
    with pytest.raises(DataError, match=r"\(T, 3\)"):
        g.predict(np.zeros((5, 2)))
    bad = covars.copy()
    bad[1, 0, 0] = -1.0
    with pytest.raises(DataError, match="positive definite"):
        GMR(priors, means, bad, [0, 1, 2], [3])
    with pytest.raises(DataError, match="distinct"):
        GMR(priors, means, covars, [0, 1], [1, 2])
    with pytest.raises(DataError, match="sum to 1"):
        GMRa(priors, np.ones((5, 5)), means, covars, [0], [1])
    with pytest.raises(DataError, match="summing to 1"):
        GMR(priors * 2, means, covars, [0], [1])


def test_gmr_module_imports_no_learning_stack():
    code = ("import sys, forcelfd.gmr; bad = [m for m in ('hmmlearn', 'sklearn', 'matplotlib') "
            "if m in sys.modules]; print(','.join(bad))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""
