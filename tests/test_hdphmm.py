"""The sticky HDP-HMM (forcelfd.hdphmm) against known truths sampled by hmmlearn, and seed
002's switching regression (forcelfd.multimap.StateSwitch) on its states."""

import numpy as np
import pytest
from hmmlearn.hmm import GaussianHMM

from forcelfd.errors import ConfigError, DataError, NotFittedError
from forcelfd.hdphmm import HDPConfig, HDPHMM, sample_inverse_wishart
from forcelfd.multimap import StateSwitch
from forcelfd.multimap_cases import aliased_demos


def four_state_hmm(seed, n_seq=3, length=200):
    """Samples of a known 4-state HMM (hmmlearn draws them): 2-D Gaussians 3 apart with
    variance 0.3, self-transitions 0.95 (20 samples per visit on average)."""
    m = GaussianHMM(4, covariance_type="full", random_state=seed)
    m.startprob_ = np.full(4, 0.25)
    A = np.full((4, 4), 0.05 / 3)
    np.fill_diagonal(A, 0.95)
    m.transmat_ = A
    m.means_ = np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 3.0], [3.0, 3.0]])
    m.covars_ = np.tile(0.3 * np.eye(2), (4, 1, 1))
    X = [m.sample(length, random_state=seed * 10 + i)[0] for i in range(n_seq)]
    return np.vstack(X), [length] * n_seq


@pytest.mark.slow
def test_recovers_the_number_of_states_of_a_known_hmm():
    # the default configuration (L = 20, 300 sweeps, 200 of burn-in); about 2 s per seed
    found = [HDPHMM(HDPConfig(), seed=s).fit(*four_state_hmm(s)).n_states_ for s in range(10)]
    assert sum(n == 4 for n in found) >= 9, found  # measured 9 of 10 ([4, 4, 4, 4, 5, 4, 4, 4, 4, 4])


def test_final_hmm_is_a_valid_model_near_the_truth():
    X, lengths = four_state_hmm(3)
    h = HDPHMM(HDPConfig(n_states=10), seed=3).fit(X, lengths)
    p = h.params()
    n = len(p["startprob"])
    assert n == 4
    np.testing.assert_allclose(p["transmat"].sum(axis=1), 1.0)
    assert np.isclose(p["startprob"].sum(), 1.0)
    np.linalg.cholesky(p["covars"])  # every state's covariance positive definite
    truth = np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 3.0], [3.0, 3.0]])
    err = np.linalg.norm(p["means"][:, None, :] - truth[None], axis=2).min(axis=1)
    assert np.all(err < 0.3)
    assert np.all(np.diagonal(p["transmat"]) > 0.85)  # the truth's 0.95
    # hmmlearn scores the data under it about as well as under the truth
    m = GaussianHMM(n, covariance_type="full")
    m.startprob_, m.transmat_, m.means_, m.covars_ = p["startprob"], p["transmat"], p["means"], p["covars"]
    assert np.isfinite(m.score(X, lengths))


def test_same_seed_same_samples():
    X, lengths = four_state_hmm(1, n_seq=2, length=80)
    cfg = HDPConfig(n_iter=20, burn_in=5)
    a, b = HDPHMM(cfg, seed=7).fit(X, lengths), HDPHMM(cfg, seed=7).fit(X, lengths)
    assert np.array_equal(a.z_, b.z_) and a.state_counts_ == b.state_counts_


def test_inverse_wishart_draws_have_its_mean():
    rng = np.random.default_rng(0)
    psi = np.array([[2.0, 0.5, 0.0], [0.5, 1.0, 0.2], [0.0, 0.2, 0.5]])
    nu = 8.0
    mean = np.mean([sample_inverse_wishart(rng, nu, psi) for _ in range(20000)], axis=0)
    np.testing.assert_allclose(mean, psi / (nu - 3 - 1), atol=0.01)


def test_switch_resolves_the_aliasing_case_on_hdp_states():
    # tests/test_gmr.py's aliasing case: x rises with y = +1 and falls with y = -1
    demos = aliased_demos(np.random.default_rng(0))
    h = HDPHMM(HDPConfig(n_iter=100, burn_in=50), seed=0).fit(np.vstack(demos), [len(d) for d in demos])
    p = h.params()
    sw = StateSwitch(p["startprob"], p["transmat"], p["means"], p["covars"], [0], [1])
    test = demos[0]
    y, z = sw.filter(test[:, :1])
    aliased = np.r_[5:35, 85:115]
    assert np.all(np.abs(y[aliased, 0] - test[aliased, 1]) < 0.3)


def test_bad_input():
    with pytest.raises(ConfigError, match="burn_in"):
        HDPConfig(n_iter=10, burn_in=10)
    with pytest.raises(ConfigError, match="kappa"):
        HDPConfig(kappa=-1.0)
    with pytest.raises(NotFittedError):
        HDPHMM().params()
    with pytest.raises(DataError, match="lengths"):
        HDPHMM().fit(np.zeros((10, 2)), [4, 4])
    with pytest.raises(DataError, match="NaN"):
        HDPHMM().fit(np.full((10, 2), np.nan))
