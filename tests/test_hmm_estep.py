"""The fast E-step (``HMMConfig.estep="fast"``) against hmmlearn's own (the reference) and
scipy: the same densities, statistics, EM trajectories and BIC choices to rounding, and the
log-space fallback where the scaled pass underflows.  Budget: about 10 s."""

import numpy as np
import pytest
from hmmlearn.hmm import GaussianHMM
from scipy.stats import multivariate_normal

from forcelfd.hmm import HMMConfig, _new_model, fit_hmm, gaussian_factors, log_gaussian_densities, select_by_bic
from test_hmm import _known_hmm

def _sample(n_seq=8, length=250, seed=0):
    truth = _known_hmm(seed)
    X = np.vstack([truth.sample(length, random_state=seed * 100 + i)[0] for i in range(n_seq)])
    return X, np.full(n_seq, length)


def test_densities_are_scipys():
    rng = np.random.default_rng(1)
    a = rng.standard_normal((5, 4, 4))
    covars = np.array([x @ x.T + 0.05 * np.eye(4) for x in a])
    means, X = rng.standard_normal((5, 4)), 3 * rng.standard_normal((200, 4))
    got = log_gaussian_densities(X, means, gaussian_factors(covars))
    ref = np.column_stack([multivariate_normal(m, c).logpdf(X) for m, c in zip(means, covars)])
    assert got.shape == (200, 5)
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-9)


def _pair(X, lengths, n_states, config=HMMConfig(), seed=0):
    """The same model, one with each E-step, from the same start."""
    out = []
    for estep in ("hmmlearn", "fast"):
        m = _new_model(n_states, len(X), X.shape[1], HMMConfig(**{**config.__dict__, "estep": estep}), seed, X)
        m.startprob_ = np.full(n_states, 1 / n_states)
        m.transmat_ = np.full((n_states, n_states), 1 / n_states)
        m.means_ = X[np.linspace(0, len(X) - 1, n_states).astype(int)]
        m.covars_ = np.array([np.cov(X.T)] * n_states)
        m.init_params = ""
        out.append(m)
    return out


def test_one_e_step_gives_hmmlearns_statistics_and_log_likelihood():
    X, lengths = _sample()
    ref, fast = _pair(X, lengths, 4)
    for m in (ref, fast):
        m._init(X, lengths)  # noqa: SLF001 - hmmlearn's own set-up before an E-step
        m._check()  # noqa: SLF001
    s_ref, ll_ref = ref._do_estep(X, lengths)  # noqa: SLF001
    s_fast, ll_fast = fast._do_estep(X, lengths)  # noqa: SLF001
    assert ll_fast == pytest.approx(ll_ref, rel=1e-12)
    assert set(s_fast) == set(s_ref)
    for k in s_ref:
        np.testing.assert_allclose(s_fast[k], s_ref[k], rtol=1e-10, atol=1e-10, err_msg=k)


@pytest.mark.parametrize("config", [HMMConfig(), HMMConfig(floor_mode="prior"), HMMConfig(parameters=(2,))],
                         ids=["clip", "prior", "parametric"])
def test_em_follows_hmmlearns_trajectory(config):
    X, lengths = _sample()
    if config.parameters:  # a parameter column: constant within each demonstration
        X = X.copy()
        X[:, 2] = np.repeat(np.arange(len(lengths), dtype=float) % 3, lengths)
    ref, fast = _pair(X, lengths, 4, config)
    for m in (ref, fast):
        m.n_iter = 25
        m.fit(X, lengths)
    h_ref, h_fast = np.array(ref.monitor_.history), np.array(fast.monitor_.history)
    assert len(h_ref) == len(h_fast)
    np.testing.assert_allclose(h_fast, h_ref, rtol=1e-11)
    for name in ("startprob_", "transmat_", "means_", "covars_"):
        np.testing.assert_allclose(getattr(fast, name), getattr(ref, name), rtol=1e-7, atol=1e-9, err_msg=name)
    assert fast.score(X, lengths) == pytest.approx(ref.score(X, lengths), rel=1e-12)
    np.testing.assert_allclose(fast.predict_proba(X, lengths), ref.predict_proba(X, lengths), atol=1e-8)


def test_bic_sweep_chooses_the_same_model_with_either_e_step():
    X, lengths = _sample(seed=2)
    res = {e: select_by_bic(X, lengths, range(2, 7), HMMConfig(estep=e), seed=3) for e in ("hmmlearn", "fast")}
    a, b = res["hmmlearn"], res["fast"]
    assert a.best.n_states == b.best.n_states == 4 and a.choices == b.choices
    assert [f.n_iter for f in a.fits] == [f.n_iter for f in b.fits]
    np.testing.assert_allclose(b.log_likelihood, a.log_likelihood, rtol=1e-10)
    # the same model up to the order of its states: two restarts can reach the same optimum with
    # the states permuted, at likelihoods equal to rounding, so which one is kept may differ
    from scipy.optimize import linear_sum_assignment

    ma, mb = a.best.model, b.best.model
    _, order = linear_sum_assignment(np.linalg.norm(ma.means_[:, None] - mb.means_[None], axis=2))
    np.testing.assert_allclose(mb.means_[order], ma.means_, atol=1e-7)
    np.testing.assert_allclose(mb.transmat_[np.ix_(order, order)], ma.transmat_, atol=1e-7)
    np.testing.assert_allclose(mb.startprob_[order], ma.startprob_, atol=1e-7)


def _absorbing(model):
    model.n_features = 1
    model.startprob_, model.transmat_ = np.array([1.0, 0.0]), np.array([[1.0, 0.0], [0.5, 0.5]])
    model.means_, model.covars_ = np.array([[0.0], [45.0]]), np.array([[[1.0]], [[1.0]]])
    return model


def test_a_scaled_pass_that_underflows_is_done_in_log_space():
    """An absorbing state 0 the chain starts in, and a sample only state 1 explains: even with
    the per-sample shift, the scaled forward pass meets exp(-1000) against a zero transition."""
    X = np.array([[0.0], [0.1], [45.0], [0.2]])
    ref, fast = (_absorbing(_new_model(2, len(X), 1, HMMConfig(estep=e), 0)) for e in ("hmmlearn", "fast"))
    with pytest.raises(ValueError, match="underflow"):  # hmmlearn's scaled pass, as it stands
        _absorbing(GaussianHMM(2, "full", implementation="scaling")).score(X)
    with pytest.raises(ValueError, match="underflow"):  # and the shifted one: the fallback is needed
        fast._fit_scaling(X)  # noqa: SLF001
    assert np.isfinite(ref.score(X)) and fast.score(X) == pytest.approx(ref.score(X), rel=1e-12)
    assert fast.implementation == "scaling"  # the fallback was for that pass only
    s_ref, ll_ref = ref._do_estep(X, None)  # noqa: SLF001
    s_fast, ll_fast = fast._do_estep(X, None)  # noqa: SLF001
    assert ll_fast == pytest.approx(ll_ref, rel=1e-12)
    np.testing.assert_allclose(s_fast["obs"], s_ref["obs"], atol=1e-12)


def test_estep_is_checked_and_the_default_is_fast():
    from forcelfd.errors import ConfigError

    assert HMMConfig().estep == "fast"
    with pytest.raises(ConfigError, match="estep must be fast or hmmlearn"):
        HMMConfig(estep="gpu")
    X, lengths = _sample(n_seq=3)
    fit = fit_hmm(X, lengths, 3, HMMConfig(n_restarts=1, n_iter=3), seed=0)
    assert fit.model.estep == "fast" and fit.model.implementation == "scaling"
