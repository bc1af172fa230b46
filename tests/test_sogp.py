"""SOGP against independent truths: scikit-learn's full GP, a known function, the posterior's
own identities (Q = K^-1, G = posterior precision) and a numerical minimisation of the KL
divergence that a deletion is meant to minimise."""

import copy
import subprocess
import sys

import numpy as np
import pytest
from scipy.optimize import minimize
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel

from forcelfd.errors import ConfigError, DataError, NotFittedError
from forcelfd.sogp import SOGP, SOGPConfig

TWO_PI = 2.0 * np.pi


def _sklearn(config: SOGPConfig, X, Y):
    kernel = ConstantKernel(config.signal_var, "fixed") * RBF(np.array(config.length_scales), "fixed")
    return GaussianProcessRegressor(kernel, alpha=config.noise_var, optimizer=None).fit(X, Y)


def _sine(rng, n, noise=0.1):
    X = rng.uniform(0.0, TWO_PI, (n, 1))
    return X, np.sin(X[:, 0]) + noise * rng.standard_normal(n)


def _walk(rng, n, d=9, m=6, step=0.05):
    """A teaching loop's kind of stream: inputs along a random walk, outputs tanh(x W) + noise."""
    X = np.cumsum(step * rng.standard_normal((n, d)), axis=0)
    W = rng.standard_normal((d, m)) / 3.0
    return X, np.tanh(X @ W) + 0.05 * rng.standard_normal((n, m))


def test_without_deletion_it_is_the_full_gp(rng):
    """Capacity above the number of points, novelty_tol 0: mean and std equal scikit-learn's
    GaussianProcessRegressor with the same fixed kernel (measured: 5e-13 and 2e-13); 3 inputs
    with their own length scales, 2 outputs, 80 points (the slots grow 16 -> 32 -> 64 -> 81)."""
    config = SOGPConfig(length_scales=(0.7, 1.1, 1.5), signal_var=1.3, noise_var=0.01, capacity=100,
                        novelty_tol=0.0)
    X = rng.uniform(-2, 2, (80, 3))
    Y = np.c_[np.sin(X.sum(axis=1)), np.cos(X[:, 0])] + 0.1 * rng.standard_normal((80, 2))
    g = SOGP(config).partial_fit(X, Y)
    assert (g.n_basis_, g.n_projected_, g.n_deleted_) == (80, 0, 0)
    T = rng.uniform(-3, 3, (200, 3))
    mean, std = g.predict(T, return_std=True)
    ref_mean, ref_std = _sklearn(config, X, Y).predict(T, return_std=True)
    assert mean.shape == (200, 2) and std.shape == (200,)
    assert np.max(np.abs(mean - ref_mean)) < 1e-8
    assert np.max(np.abs(std - ref_std[:, 0])) < 1e-8
    # one row goes through the loop's path (the shared buffers): the same numbers
    m1, s1 = g.predict(T[:1], return_std=True)
    assert np.max(np.abs(m1 - ref_mean[:1])) < 1e-8 and abs(s1[0] - ref_std[0, 0]) < 1e-8


def test_order_does_not_matter_without_deletion(rng):
    config = SOGPConfig(length_scales=0.8, noise_var=0.01, capacity=200, novelty_tol=0.0)
    X, Y = _walk(rng, 120, d=3, m=2, step=0.3)
    T = rng.uniform(-2, 2, (100, 3)) + X.mean(axis=0)
    a = SOGP(config).partial_fit(X, Y).predict(T, return_std=True)
    p = rng.permutation(len(X))
    b = SOGP(config).partial_fit(X[p], Y[p]).predict(T, return_std=True)
    assert np.max(np.abs(a[0] - b[0])) < 1e-9 and np.max(np.abs(a[1] - b[1])) < 1e-9


@pytest.mark.parametrize("order", ["random", "sorted"])
def test_rmse_grows_as_the_capacity_shrinks(order):
    """sin on [0, 2 pi], 1000 points with 0.1 noise, length scale 0.07 (about 90 length scales,
    so every capacity here deletes). RMSE against sin on a grid, measured over seeds 0-5:
    capacity 100: 0.029-0.036 random, 0.028-0.038 sorted (the full GP: 0.031-0.037);
    30: 0.16-0.24 / 0.43-0.50; 10: 0.44-0.50 / 0.66-0.69. Bounds: capacity 100 within 10 % of
    the full GP, each smaller capacity worse than the one above it, and all below the RMSE of
    the prior mean (0.707: predicting 0)."""
    X, Y = _sine(np.random.default_rng(0), 1000)
    if order == "sorted":
        o = np.argsort(X[:, 0])
        X, Y = X[o], Y[o]
    T = np.linspace(0.0, TWO_PI, 500)[:, None]
    truth = np.sin(T[:, 0])
    rmse = {}
    for capacity in (100, 30, 10):
        config = SOGPConfig(length_scales=0.07, noise_var=0.01, capacity=capacity)
        g = SOGP(config).partial_fit(X, Y)
        assert g.n_deleted_ > 0 and g.n_basis_ == capacity
        rmse[capacity] = float(np.sqrt(np.mean((g.predict(T)[:, 0] - truth) ** 2)))
    full = _sklearn(SOGPConfig(length_scales=0.07, noise_var=0.01), X, Y).predict(T)
    full_rmse = float(np.sqrt(np.mean((full - truth) ** 2)))
    assert rmse[100] < 1.1 * full_rmse
    assert rmse[100] < rmse[30] < rmse[10] < np.sqrt(0.5)


def test_variance_is_lower_near_the_data():
    """Data on [0, pi] only: the std at pi / 2 is below the one at 3 pi / 2, the confidence the
    other way round; ten length scales away the posterior is the prior (confidence 0, std
    sqrt(signal_var))."""
    rng = np.random.default_rng(1)
    X = rng.uniform(0.0, np.pi, (200, 1))
    g = SOGP(SOGPConfig(length_scales=0.5, signal_var=2.0, noise_var=0.01, capacity=50))
    g.partial_fit(X, np.sin(X[:, 0]))
    _, std = g.predict(np.array([[np.pi / 2], [1.5 * np.pi], [np.pi + 5.0]]), return_std=True)
    assert std[0] < 0.1 * std[1]
    assert std[2] == pytest.approx(np.sqrt(2.0), rel=1e-12)
    near, far, away = g.confidence([np.pi / 2]), g.confidence([1.5 * np.pi]), g.confidence([np.pi + 5.0])
    assert 0.99 < near <= 1.0 and 0.0 <= far < 0.5 and away < 1e-12


def test_confidence_of_repeated_observations_is_analytic():
    """n observations at one x: var_f = s sn / (n s + sn), so confidence = n s / (n s + sn)."""
    s, sn = 1.5, 0.2
    g = SOGP(SOGPConfig(length_scales=1.0, signal_var=s, noise_var=sn, capacity=5))
    assert g.confidence([0.3, -0.1]) == 0.0  # no data: the prior
    for n in range(1, 30):
        g.update([0.3, -0.1], [1.0])
        assert g.confidence([0.3, -0.1]) == pytest.approx(n * s / (n * s + sn), rel=1e-9)
    assert g.n_basis_ == 1 and g.n_projected_ == 28


def test_deletions_keep_q_and_g_the_inverses_they_stand_for():
    """3000 updates along a 9-input walk at capacity 50 (about 2800 deletions): Q K_bb = I and
    G (K_bb + K_bb C K_bb) = I (measured 4e-12 and 1e-8), and the latent variance stays
    within [0, signal_var] at inputs around the path."""
    rng = np.random.default_rng(2)
    X, Y = _walk(rng, 3000)
    g = SOGP(SOGPConfig(length_scales=1.0, noise_var=0.0025, capacity=50)).partial_fit(X, Y)
    assert g.n_deleted_ > 2500 and g.n_basis_ == 50
    K = g.kernel(g.basis_, g.basis_)
    eye = np.eye(50)
    assert np.max(np.abs(g.Q_ @ K - eye)) < 1e-9
    assert np.max(np.abs(g.G_ @ (K + K @ g.C_ @ K) - eye)) < 1e-6
    T = X[::10] + 0.3 * rng.standard_normal((300, 9))
    Kt = g.kernel(T, g.basis_)
    var = 1.0 + np.einsum("ij,ij->i", Kt @ g.C_, Kt)
    assert np.all(var > 0.0) and np.all(var <= 1.0 + 1e-12)


def test_a_deletion_minimises_the_kl_divergence():
    """7 points, capacity 6: one deletion. The truth, independent of the SOGP's formulas: for
    each candidate BV, the family of processes on the other six (any Gaussian on their f, the
    prior's conditional for the seventh) is searched numerically (BFGS) for the smallest
    KL(reduced || full). The SOGP deletes the candidate whose minimum is smallest, and its
    reduced process attains that minimum (measured: equal to 1e-13)."""
    rng = np.random.default_rng(7)
    n = 6
    X = rng.uniform(0.0, 3.0, (n + 1, 1))
    Y = np.sin(2.0 * X[:, 0]) + 0.1 * rng.standard_normal(n + 1)
    kw = dict(length_scales=0.6, noise_var=0.01, novelty_tol=0.0)
    full = SOGP(SOGPConfig(capacity=50, **kw)).partial_fit(X, Y)
    red = SOGP(SOGPConfig(capacity=n, **kw)).partial_fit(X, Y)
    A = full.basis_
    K = full.kernel(A, A)
    m = K @ full.alpha_[:, 0]
    S = K + K @ full.C_ @ K
    S_inv, logdet_S = np.linalg.inv(S), np.linalg.slogdet(S)[1]

    def kl(mean, cov):  # KL(N(mean, cov) || N(m, S)) over f at all seven points
        d = m - mean
        return 0.5 * (np.trace(S_inv @ cov) + d @ S_inv @ d - len(m) + logdet_S - np.linalg.slogdet(cov)[1])

    tril = np.tril_indices(n)
    minima = []
    for i in range(n + 1):
        keep = [j for j in range(n + 1) if j != i]
        b0 = np.linalg.solve(K[np.ix_(keep, keep)], K[keep, i])  # prior: f_i | f_keep ~ N(b0 f, v0)
        v0 = K[i, i] - K[keep, i] @ b0
        back = np.argsort(keep + [i])

        def joint(p):
            L = np.zeros((n, n))
            L[tril] = p[n:]
            L[np.diag_indices(n)] = np.exp(np.diag(L))
            cov = L @ L.T
            cov = np.block([[cov, (cov @ b0)[:, None]], [(b0 @ cov)[None, :], np.array([[v0 + b0 @ cov @ b0]])]])
            return np.r_[p[:n], b0 @ p[:n]][back], cov[np.ix_(back, back)]

        L0 = np.linalg.cholesky(S[np.ix_(keep, keep)])
        L0[np.diag_indices(n)] = np.log(np.diag(L0))
        res = minimize(lambda p: kl(*joint(p)), np.r_[m[keep], L0[tril]], method="BFGS",
                       options={"gtol": 1e-9, "maxiter": 20000})
        minima.append(res.fun)
    deleted = [i for i in range(n + 1) if not np.any(np.all(np.isclose(red.basis_, A[i]), axis=1))]
    assert deleted == [int(np.argmin(minima))]
    Kb = full.kernel(A, red.basis_)
    assert kl(Kb @ red.alpha_[:, 0], K + Kb @ red.C_ @ Kb.T) == pytest.approx(min(minima), rel=1e-6, abs=1e-10)


def test_the_mean_score_is_the_seeds_and_deletes_too():
    """score="mean" (libsogp's alpha^2 / (Q_ii + C_ii)) keeps no G and holds the same inverse."""
    X, Y = _walk(np.random.default_rng(3), 600, d=3, m=2, step=0.2)
    g = SOGP(SOGPConfig(length_scales=0.5, noise_var=0.0025, capacity=20, score="mean")).partial_fit(X, Y)
    assert g.n_deleted_ > 100
    K = g.kernel(g.basis_, g.basis_)
    assert np.max(np.abs(g.Q_ @ K - np.eye(20))) < 1e-9
    with pytest.raises(AttributeError):
        g.G_


def test_predict_confidence_update_share_one_kernel_evaluation(rng):
    """The loop's tick (predict one row, confidence, update at that input) leaves exactly the
    state plain updates leave: the shared buffers change nothing."""
    X, Y = _walk(rng, 400, d=4, m=3, step=0.2)
    config = SOGPConfig(length_scales=0.7, noise_var=0.0025, capacity=30)
    plain, ticked = SOGP(config), SOGP(config)
    for x, y in zip(X, Y):
        plain.update(x, y)
        if ticked.n_basis_:  # before the first observation predict raises NotFittedError
            ticked.predict(x[None], return_std=True)
        ticked.confidence(x)
        ticked.update(x, y)
    for name in ("basis_", "alpha_", "C_", "Q_", "G_"):
        assert np.array_equal(getattr(plain, name), getattr(ticked, name)), name
    T = X[::20] + 0.1
    assert np.array_equal(plain.predict(T), ticked.predict(T))


def test_errors():
    for bad in (dict(length_scales=0.0), dict(length_scales=(1.0, np.nan)), dict(signal_var=-1.0),
                dict(noise_var=0.0), dict(capacity=0), dict(capacity=2.5), dict(novelty_tol=1.0),
                dict(score="variance")):
        with pytest.raises(ConfigError):
            SOGPConfig(**bad)
    g = SOGP(SOGPConfig(length_scales=(1.0, 2.0)))
    with pytest.raises(NotFittedError):
        g.predict(np.zeros((1, 2)))
    with pytest.raises(NotFittedError):
        g.basis_
    with pytest.raises(DataError):
        g.update(np.zeros(3), [1.0])  # 3 inputs, 2 length scales
    g.update([0.0, 0.0], [1.0, 2.0])
    with pytest.raises(DataError):
        g.update([0.0, np.nan], [1.0, 2.0])
    with pytest.raises(DataError):
        g.update([0.0, 0.0], [1.0])
    with pytest.raises(DataError):
        g.predict(np.zeros((2, 3)))
    with pytest.raises(DataError):
        g.confidence([np.inf, 0.0])
    with pytest.raises(DataError):
        g.partial_fit(np.zeros((3, 2)), np.zeros((2, 2)))
    assert g.n_seen_ == 1


def test_imports_no_learning_stack():
    code = ("import sys, forcelfd.sogp; bad = [m for m in ('hmmlearn', 'sklearn', 'matplotlib') "
            "if m in sys.modules]; print(','.join(bad))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def test_copy_learns_on_independently_as_the_original_would():
    rng = np.random.default_rng(4)
    X, Y = rng.uniform(-3, 3, (80, 2)), rng.standard_normal((80, 2))
    cfg = SOGPConfig(length_scales=1.0, capacity=20)
    a = SOGP(cfg).partial_fit(X[:40], Y[:40])
    b = copy.deepcopy(a)
    b.partial_fit(X[40:], Y[40:])  # the copy learns on; the original keeps its posterior
    ref = SOGP(cfg).partial_fit(X, Y)
    np.testing.assert_array_equal(b.alpha_, ref.alpha_)
    np.testing.assert_array_equal(b.predict(X[:5]), ref.predict(X[:5]))
    np.testing.assert_array_equal(a.predict(X[:5]), SOGP(cfg).partial_fit(X[:40], Y[:40]).predict(X[:5]))
