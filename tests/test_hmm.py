"""HMM fitting and BIC selection with the real hmmlearn, on data sampled from known HMMs."""

import numpy as np
import pytest
from hmmlearn.hmm import GaussianHMM
from scipy.optimize import linear_sum_assignment

from forcelfd.errors import ConfigError, DataError, ModelError
from forcelfd.hmm import HMMConfig, clip_eigenvalues, fit_hmm, make_prior, n_free_parameters, select_by_bic

TRUE_MEANS = np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 1.0], [3.0, 3.0, -1.0], [0.0, 3.0, 2.0]])


def _known_hmm(seed=0):
    rng = np.random.default_rng(seed)
    m = GaussianHMM(4, "full")
    m.startprob_ = np.array([0.7, 0.1, 0.1, 0.1])
    m.transmat_ = np.array([[0.95, 0.05, 0, 0], [0, 0.95, 0.05, 0], [0, 0, 0.95, 0.05], [0.03, 0, 0, 0.97]])
    m.means_ = TRUE_MEANS
    a = rng.standard_normal((4, 3, 3)) * 0.3
    m.covars_ = np.array([x @ x.T + 0.2 * np.eye(3) for x in a])
    return m


def _sample(model, n_seq=10, length=300, seed=0):
    parts = [model.sample(length, random_state=seed * 100 + i)[0] for i in range(n_seq)]
    return np.vstack(parts), [length] * n_seq


@pytest.fixture(scope="module")
def sweep():
    truth = _known_hmm()
    X, lengths = _sample(truth)
    return truth, X, lengths, select_by_bic(X, lengths, range(2, 7), HMMConfig(), seed=3)


def test_bic_selects_the_true_state_count_and_recovers_the_means(sweep):
    truth, X, lengths, res = sweep
    assert res.states == [2, 3, 4, 5, 6]
    assert res.best.n_states == 4
    assert type(res.best.model).__name__ == "FlooredGaussianHMM"  # the default floor, clip
    assert np.argmin(res.bic) == 2
    est = res.best.model.means_
    cost = np.linalg.norm(est[:, None, :] - TRUE_MEANS[None, :, :], axis=2)
    rows, cols = linear_sum_assignment(cost)
    # 3000 samples, ~750 per state, state sd <= 0.9: the mean's standard error is ~0.03
    assert cost[rows, cols].max() < 0.15
    # the transition structure is recovered too (self-transition 0.95..0.97)
    perm = np.empty(4, int)
    perm[cols] = rows
    A = res.best.model.transmat_[np.ix_(perm, perm)]
    assert np.allclose(np.diag(A), np.diag(truth.transmat_), atol=0.03)


def test_bic_is_hmmlearns_with_the_full_covariance_parameter_count(sweep):
    _, X, lengths, res = sweep
    for fit in res.fits:
        n, d = fit.n_states, X.shape[1]
        assert fit.n_params == n_free_parameters(n, d) == (n - 1) + n * (n - 1) + n * d + n * d * (d + 1) // 2
        assert fit.bic == pytest.approx(fit.model.bic(X, lengths), rel=1e-12)
        assert fit.log_likelihood == pytest.approx(fit.model.score(X, lengths), rel=1e-12)


def test_prior_em_never_decreases_its_objective():
    """With the covariance prior (floor_mode="prior"), EM maximises log p(X) + log prior(Sigma); hmmlearn's M-step
    Sigma = (Psi + S) / (w - D + N_k) is the maximiser of -(w - D)/2 log|Sigma| - tr(Psi Sigma^-1)/2.
    One EM step at a time from the same start, that objective must never go down."""
    X, lengths = _sample(_known_hmm(), n_seq=4, length=250, seed=1)
    T, D = X.shape
    cfg = HMMConfig(covar_floor=0.05, floor_weight=0.05)  # a strong prior, so the check bites
    prior, weight = make_prior(4, D, T, cfg)
    m = GaussianHMM(4, "full", covars_prior=prior, covars_weight=weight, n_iter=1, init_params="", random_state=0)
    rng = np.random.default_rng(0)
    m.n_features = D
    m.startprob_, m.transmat_ = np.full(4, 0.25), np.full((4, 4), 0.25)
    m.means_, m.covars_ = X[rng.choice(T, 4, replace=False)], np.array([np.cov(X.T)] * 4)
    objective = []
    for _ in range(25):
        covars = m.covars_.copy()
        log_prior = sum(-0.5 * (weight - D) * np.linalg.slogdet(c)[1] - 0.5 * np.trace(prior[0] @ np.linalg.inv(c))
                        for c in covars)
        m.fit(X, lengths)  # one E-step at the current parameters, then one M-step
        objective.append(m.monitor_.history[0] + log_prior)
    steps = np.diff(objective)
    assert steps.min() > -1e-8 * abs(objective[-1])
    assert objective[-1] > objective[0] + 10.0


def _resting_arm_data():
    rng = np.random.default_rng(0)
    X = rng.standard_normal((2000, 4))
    X[500:900] = X[500]  # an arm at rest: 400 identical samples
    return X, [1000, 1000]


def test_clip_floor_holds_every_state_at_the_floor_and_no_wider():
    """The default floor ("clip"): after each M-step every eigenvalue of every state covariance
    is raised to the floor, the same floor for a state of any size."""
    X, lengths = _resting_arm_data()
    floor = 1e-3
    fit = fit_hmm(X, lengths, 4, HMMConfig(covar_floor=floor), seed=0)
    assert type(fit.model).__name__ == "FlooredGaussianHMM"
    eig = np.array([np.linalg.eigvalsh(c) for c in fit.model.covars_])
    assert eig.min() >= floor * (1 - 1e-9)
    assert np.isfinite(fit.log_likelihood)
    # the state that took the identical stretch (400 samples) sits exactly at the floor in
    # every direction (the prior would have widened it to Psi / (eps T + N_k) = 4.8 floor)
    occupancy = fit.model.predict_proba(X, lengths).sum(axis=0)
    k = int(np.argmin(eig.min(axis=1)))
    assert occupancy[k] == pytest.approx(400, abs=0.5)
    assert np.allclose(eig[k], floor, rtol=1e-6)
    # the other states are the plain maximum-likelihood covariances: unit-variance noise
    others = np.delete(eig, k, axis=0)
    assert 0.4 < others.min() and others.max() < 1.4
    # without the floor the same data collapse a state (hmmlearn would score it by silently
    # adding min_covar); every run is rejected and the error says what to do
    with pytest.raises(ModelError, match="collapsed.*raise covar_floor"):
        fit_hmm(X, lengths, 4, HMMConfig(covar_floor=0.0), seed=0)


def test_clip_is_the_constrained_maximiser():
    """For a scatter S, max over Sigma >= floor I of -log|Sigma| - tr(Sigma^-1 S) is at S's
    eigenvalues clipped to the floor: no feasible perturbation does better."""
    rng = np.random.default_rng(1)
    floor = 0.05
    a = rng.standard_normal((5, 3))
    S = a.T @ a / 5 * np.array([1.0, 0.1, 0.01])  # two directions below the floor
    S = (S + S.T) / 2
    (C,) = clip_eigenvalues(S[None], floor)

    def q(sigma):
        return -np.linalg.slogdet(sigma)[1] - np.trace(np.linalg.solve(sigma, S))

    assert np.linalg.eigvalsh(S).min() < floor and np.linalg.eigvalsh(C).min() == pytest.approx(floor)
    best = q(C)
    tried = 0
    for _ in range(400):
        b = rng.standard_normal((3, 3)) * 0.02
        cand = C + (b + b.T) / 2
        if np.linalg.eigvalsh(cand).min() < floor:
            continue
        tried += 1
        assert q(cand) <= best + 1e-12
    assert tried > 50
    assert q(S + floor * np.eye(3)) < best  # adding the floor (hmmlearn's prior-like fix) is worse


def test_clip_em_never_decreases_the_log_likelihood():
    """With the clip floor EM maximises the plain log-likelihood (no prior term): one EM step
    at a time, on data where the floor binds, it must never go down."""
    from forcelfd.hmm import _floored_class

    X, lengths = _resting_arm_data()
    T, D = X.shape
    m = _floored_class()(4, "full", covars_prior=0.0, covars_weight=0.0, n_iter=1, init_params="",
                         random_state=0, implementation="log")
    m.covar_floor = 1e-3
    rng = np.random.default_rng(0)
    m.n_features = D
    m.startprob_, m.transmat_ = np.full(4, 0.25), np.full((4, 4), 0.25)
    m.means_, m.covars_ = X[rng.choice(T, 4, replace=False)], np.array([np.cov(X.T)] * 4)
    ll, floor_bound = [], False
    for _ in range(40):
        m.fit(X, lengths)
        ll.append(m.monitor_.history[0])
        floor_bound |= bool(np.isclose(np.linalg.eigvalsh(m.covars_).min(), 1e-3))
    assert floor_bound  # the check covers steps where the clip acted
    assert np.diff(ll).min() > -1e-8 * abs(ll[-1])
    assert ll[-1] > ll[0] + 100.0


def test_prior_floor_widens_a_small_state_by_its_occupancy():
    """The alternative floor ("prior", inverse-Wishart): the same bound, but a state holding
    N_k samples sits at Psi / (eps T + N_k)."""
    X, lengths = _resting_arm_data()
    floor = 1e-3
    fit = fit_hmm(X, lengths, 4, HMMConfig(covar_floor=floor, floor_mode="prior"), seed=0)
    # hmmlearn's GaussianHMM with its prior (the fast E-step only), not the clipping subclass
    assert isinstance(fit.model, GaussianHMM) and type(fit.model).__name__ == "FastGaussianHMM"
    eig = np.array([np.linalg.eigvalsh(c) for c in fit.model.covars_])
    assert eig.min() >= floor * (1 - 1e-9)
    occupancy = fit.model.predict_proba(X, lengths).sum(axis=0)
    k = int(np.argmin(eig.min(axis=1)))
    expected = 2000 * floor * 1.01 / (0.01 * 2000 + occupancy[k])
    assert eig[k].min() == pytest.approx(expected, rel=1e-3)
    with pytest.raises(ConfigError, match="floor_mode must be clip or prior"):
        HMMConfig(floor_mode="wishart")


def test_hitting_n_iter_is_not_reported_as_convergence():
    X, lengths = _sample(_known_hmm(), n_seq=4, length=250, seed=2)
    capped = fit_hmm(X, lengths, 4, HMMConfig(n_iter=2, tol=1e-9, n_restarts=1), seed=0)
    assert capped.n_iter == 2 and not capped.converged
    assert capped.model.monitor_.converged  # hmmlearn itself calls this "converged"
    free = fit_hmm(X, lengths, 4, HMMConfig(n_iter=500, tol=1e-4, n_restarts=1), seed=0)
    assert free.converged and free.n_iter < 500
    assert free.history[-1] - free.history[-2] < 1e-4 * len(X)


def test_same_seed_same_result_serial_or_parallel():
    X, lengths = _sample(_known_hmm(), n_seq=4, length=250, seed=4)
    a = select_by_bic(X, lengths, [3, 4], HMMConfig(n_jobs=1), seed=11)
    b = select_by_bic(X, lengths, [3, 4], HMMConfig(n_jobs=2), seed=11)
    assert np.array_equal(a.bic, b.bic)
    assert np.array_equal(a.best.model.means_, b.best.model.means_)
    calls = []
    select_by_bic(X, lengths, [3], HMMConfig(n_restarts=2), seed=11, progress=lambda *a: calls.append(a))
    assert calls == [(1, 3, 3), (2, 3, 3), (3, 3, 3)]  # two short runs, one continued


def test_restarts_continue_the_best_short_run():
    X, lengths = _sample(_known_hmm(), n_seq=4, length=250, seed=5)
    cfg = HMMConfig(n_restarts=3, probe_iter=3)
    fit = fit_hmm(X, lengths, 4, cfg, seed=0)
    seeds, probe_lls = zip(*fit.restarts)
    assert len(set(seeds)) == 3  # three different starts
    assert fit.seed == seeds[int(np.argmax(probe_lls))]
    assert fit.n_iter > 3 and fit.converged  # the kept one ran on to convergence
    assert fit.log_likelihood >= max(probe_lls) - 1e-6 * abs(max(probe_lls))
    # one start: no short run, straight to convergence
    single = fit_hmm(X, lengths, 4, HMMConfig(n_restarts=1), seed=0)
    assert single.converged and len(single.restarts) == 1


def test_bad_input():
    X = np.random.default_rng(0).standard_normal((100, 3))
    with pytest.raises(DataError, match="sum to the 100"):
        fit_hmm(X, [50, 40], 2)
    with pytest.raises(DataError, match="too few"):
        fit_hmm(X, None, 10)
    X[3, 1] = np.inf
    with pytest.raises(DataError, match="NaN or inf"):
        fit_hmm(X, None, 2)
    with pytest.raises(ConfigError, match="n_restarts"):
        HMMConfig(n_restarts=0)
    with pytest.raises(ConfigError, match="state counts"):
        select_by_bic(np.zeros((100, 2)), None, [])


def test_all_runs_failing_is_a_model_error():
    # one distinct value repeated: every state collapses and without a floor hmmlearn fails
    X = np.ones((400, 2))
    X[::2] = 2.0
    with pytest.raises(ModelError, match="covar_floor"):
        fit_hmm(X, None, 3, HMMConfig(covar_floor=0.0, n_restarts=1))


# --------------------------------------------------------------------------- parametric HMM

def test_parametric_states_keep_each_states_regression_and_share_the_parameter_marginal():
    """Without a floor the conversion keeps every state's conditional p(z | theta) exactly (the
    regression of its joint moments) and gives all states the one theta marginal."""
    from forcelfd.hmm import parametric_states

    rng = np.random.default_rng(4)
    N, D, idx = 3, 5, [1, 3]
    means = rng.standard_normal((N, D))
    covars = np.array([a @ a.T + 0.1 * np.eye(D) for a in rng.standard_normal((N, D, D))])
    m0, S0 = np.array([0.2, -0.4]), np.array([[1.0, 0.3], [0.3, 0.5]])
    out_m, out_c = parametric_states(means, covars, idx, m0, S0, floor=0.0)
    z = [0, 2, 4]
    theta = np.array([0.7, -1.1])
    for i in range(N):
        def conditional(mu, C):
            K = C[np.ix_(z, idx)] @ np.linalg.inv(C[np.ix_(idx, idx)])
            return mu[z] + K @ (theta - mu[idx]), C[np.ix_(z, z)] - K @ C[np.ix_(idx, z)]
        (a_mu, a_C), (b_mu, b_C) = conditional(means[i], covars[i]), conditional(out_m[i], out_c[i])
        assert np.allclose(a_mu, b_mu, atol=1e-12) and np.allclose(a_C, b_C, atol=1e-12)
        assert np.allclose(out_m[i, idx], m0) and np.allclose(out_c[i][np.ix_(idx, idx)], S0)
        assert np.allclose(out_c[i], out_c[i].T) and np.linalg.eigvalsh(out_c[i]).min() > 0
    # a floor: the residual covariance has no eigenvalue below it
    _, fl = parametric_states(means, covars, idx, m0, S0, floor=0.5)
    for C in fl:
        K = C[np.ix_(z, idx)] @ np.linalg.inv(C[np.ix_(idx, idx)])
        assert np.linalg.eigvalsh(C[np.ix_(z, z)] - K @ C[np.ix_(idx, z)]).min() >= 0.5 - 1e-9


def _parametric_data(seed=0):
    """Two states (a left-right 'pour' and 'return'), each z = W_i theta + b_i + noise, with
    theta constant per sequence at one of four levels: a truth a parametric HMM recovers."""
    rng = np.random.default_rng(seed)
    W = [np.array([1.5, -0.5]), np.array([-1.0, 2.0])]
    b = [np.array([0.0, 0.0]), np.array([3.0, 1.0])]
    X, lengths = [], []
    for level in np.tile([-1.5, -0.5, 0.5, 1.5], 4):
        n0, n1 = rng.integers(40, 60), rng.integers(40, 60)
        s = np.r_[np.zeros(n0, int), np.ones(n1, int)]
        z = np.array([W[k] * level + b[k] for k in s]) + 0.1 * rng.standard_normal((len(s), 2))
        X.append(np.column_stack([np.full(len(s), level), z]))
        lengths.append(len(s))
    return np.vstack(X), lengths, W, b


def test_a_parametric_hmm_recovers_states_shared_between_parameter_levels():
    X, lengths, W, b = _parametric_data()
    res = select_by_bic(X, lengths, range(2, 6), HMMConfig(parameters=(0,)), seed=0)
    fit = res.best
    assert type(fit.model).__name__ == "ParametricGaussianHMM"
    # two states explain every level; an ordinary HMM of the same data needs a state per level and phase
    assert fit.n_states == 2
    plain = select_by_bic(X, lengths, range(2, 10), HMMConfig(), seed=0).best
    assert plain.n_states >= 6
    m, C = fit.model.means_, fit.model.covars_
    matched = set()
    for i in range(2):
        Wi = C[i][1:, :1] / C[i][0, 0]  # the regression on theta
        bi = m[i, 1:] - Wi[:, 0] * m[i, 0]
        k = int(np.argmin([np.linalg.norm(bi - bk) for bk in b]))  # which true state
        matched.add(k)
        assert np.allclose(Wi[:, 0], W[k], atol=0.05) and np.allclose(bi, b[k], atol=0.05)
        assert m[i, 0] == pytest.approx(X[:, 0].mean()) and C[i][0, 0] == pytest.approx(X[:, 0].var(ddof=1))
    assert matched == {0, 1}  # one fitted state per true state
    # BIC counts W, b and the residual covariance per state, not a theta marginal per state
    n, dz, p = 2, 2, 1
    assert fit.n_params == (n - 1) + n * (n - 1) + n * (dz * p + dz + dz * (dz + 1) // 2)
    # hmmlearn's emission is the shared theta density times the parametric one: p(z | i, theta)
    from scipy.stats import multivariate_normal

    ll = fit.model._compute_log_likelihood(X)  # noqa: SLF001
    shared = multivariate_normal(m[0, :1], C[0][:1, :1]).logpdf(X[:, :1])
    for i in range(2):
        Wi = C[i][1:, :1] / C[i][0, 0]
        mu = m[i, 1:] + (X[:, :1] - m[i, 0]) @ Wi.T
        resid = C[i][1:, 1:] - Wi @ C[i][:1, 1:]
        cond = np.array([multivariate_normal(mu[t], resid).logpdf(X[t, 1:]) for t in range(len(X))])
        assert np.allclose(ll[:, i] - shared, cond, atol=1e-8)


def test_parametric_hmm_arguments_are_checked():
    with pytest.raises(ConfigError, match="parameters"):
        HMMConfig(parameters=(0, 0))
    with pytest.raises(ConfigError, match="clip"):
        HMMConfig(parameters=(0,), floor_mode="prior")
    X, lengths, _, _ = _parametric_data()
    with pytest.raises(ConfigError, match="columns"):
        fit_hmm(X, lengths, 2, HMMConfig(parameters=(3,)), seed=0)


def test_sweep_skips_the_counts_the_data_cannot_support():
    """With ``skip_unsupported`` the sweep tries only the counts with two samples per free
    parameter, lists the others, and refuses as before when it supports none."""
    from forcelfd.hmm import n_free_parameters, select_by_bic, supported_states

    rng = np.random.default_rng(0)
    X = np.r_[rng.normal(-3, 1, (60, 3)), rng.normal(3, 1, (60, 3))]
    fits = [n for n in range(2, 11) if len(X) >= 2 * n_free_parameters(n, 3)]
    assert supported_states(len(X), 3, range(2, 11)) == fits and 2 <= max(fits) < 10
    r = select_by_bic(X, None, range(2, 11), HMMConfig(n_restarts=1), skip_unsupported=True)
    assert r.states == fits and r.skipped == tuple(range(max(fits) + 1, 11)) and len(r.fits) == len(fits)
    with pytest.raises(DataError, match="too few"):
        select_by_bic(X, None, range(2, 11), HMMConfig(n_restarts=1))
    with pytest.raises(DataError, match="too few"):
        select_by_bic(X, None, [40, 50], HMMConfig(n_restarts=1), skip_unsupported=True)
