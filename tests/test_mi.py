"""Histogram MI against the analytic MI of correlated Gaussians and against scikit-learn's
kNN estimator (an independent method) on the same data."""

import numpy as np
import pytest
from sklearn.feature_selection import mutual_info_regression

from forcelfd import mi
from forcelfd.errors import DataError

N = 20_000
# Sampling spread of the plug-in estimate at N = 20,000 is below 0.004 nat (5 seeds, all rho);
# 0.012 is three times that.
SAMPLING_TOL = 0.012


def _gaussian_pair(rng, rho, n=N):
    x = rng.standard_normal(n)
    y = rho * x + np.sqrt(1.0 - rho**2) * rng.standard_normal(n)
    return x, y


@pytest.mark.parametrize("rho", [0.0, 0.3, 0.6, 0.9])
def test_equal_width_bins_match_the_derived_bias_model(rng, rho):
    """Plug-in MI with equal-width bins = MI of the Gaussians blurred by the bin width
    (Sheppard: + h^2/12 variance per axis) + the Miller-Madow term (Bx-1)(By-1)/(2N)."""
    x, y = _gaussian_pair(rng, rho)
    ex, ey = mi.bin_edges(x, strategy="width"), mi.bin_edges(y, strategy="width")
    assert ex.size - 1 == int(np.ceil(np.log2(N))) + 1  # Sturges
    hx, hy = (ex[1] - ex[0]) / x.std(), (ey[1] - ey[0]) / y.std()
    rho_blur = rho / np.sqrt((1 + hx**2 / 12) * (1 + hy**2 / 12))
    predicted = -0.5 * np.log(1 - rho_blur**2) + mi.miller_madow_bias(ex.size - 1, ey.size - 1, N)
    est = mi.mutual_information(x, y, strategy="width")
    assert est == pytest.approx(predicted, abs=SAMPLING_TOL)
    analytic = -0.5 * np.log(1 - rho**2)
    # what the bias model implies against the analytic value itself
    assert abs(est - analytic) <= abs(predicted - analytic) + SAMPLING_TOL


@pytest.mark.parametrize("rho", [0.0, 0.3, 0.6, 0.9])
def test_quantile_bins_are_bounded_by_the_analytic_mi(rng, rho):
    """Discretising cannot create information, so the plug-in estimate stays below the true MI
    plus the Miller-Madow term; equiprobable bins lose no more than equal-width ones."""
    x, y = _gaussian_pair(rng, rho)
    ex, ey = mi.bin_edges(x), mi.bin_edges(y)
    analytic = -0.5 * np.log(1 - rho**2)
    est = mi.mutual_information(x, y)
    assert est <= analytic + mi.miller_madow_bias(ex.size - 1, ey.size - 1, N) + SAMPLING_TOL
    assert est >= mi.mutual_information(x, y, strategy="width") - SAMPLING_TOL
    if rho <= 0.6:  # where quantisation loss is small the estimate is close to the truth
        assert est == pytest.approx(analytic, abs=0.015)


@pytest.mark.parametrize("case", ["linear", "tanh", "abs", "independent"])
def test_agrees_with_sklearn_knn_estimator(rng, case):
    """Same data, two independent estimators. The histogram (a discretisation) may only fall
    short of kNN by its quantisation loss, largest for the fold of abs (measured over four
    seeds: up to 0.019 nat for tanh, 0.053 for abs; 0.07 bounds it), and may exceed it only by
    its Miller-Madow bias."""
    x = rng.standard_normal(N)
    e = rng.standard_normal(N)
    y = {"linear": 0.5 * x + np.sqrt(0.75) * e, "tanh": np.tanh(2 * x) + 0.5 * e,
         "abs": np.abs(x) + 0.5 * e, "independent": e}[case]
    ours = mi.mutual_information(x, y)
    knn = mutual_info_regression(x[:, None], y, n_neighbors=3, random_state=0)[0]
    bias = mi.miller_madow_bias(mi.bin_edges(x).size - 1, mi.bin_edges(y).size - 1, N)
    assert knn - 0.07 <= ours <= knn + bias + SAMPLING_TOL


def test_quantile_estimate_is_invariant_to_monotone_transforms(rng):
    x, y = _gaussian_pair(rng, 0.6, 5000)
    a = mi.mutual_information(x, y)
    b = mi.mutual_information(np.exp(3 * x), 1e3 * y - 7.0)
    assert b == pytest.approx(a, abs=1e-12)


def test_entropy_of_uniform_and_constant(rng):
    x = rng.uniform(0, 1, 100_000)
    edges = mi.bin_edges(x, bins=10, strategy="width")
    assert mi.entropy(x, edges=edges) == pytest.approx(np.log(10), abs=1e-3)
    assert mi.entropy(np.full(100, 3.0)) == 0.0
    assert mi.mutual_information(np.full(100, 3.0), rng.standard_normal(100)) == 0.0


def test_mi_matrix_shape_and_self_information(rng):
    X = rng.standard_normal((3000, 3))
    Y = np.column_stack([X[:, 0], rng.standard_normal(3000)])
    M = mi.mi_matrix(X, Y)
    assert M.shape == (3, 2)
    # I(x; x) = H(x) on the same bins
    assert M[0, 0] == pytest.approx(mi.entropy(X[:, 0]), abs=1e-12)
    assert M[0, 0] > 10 * M[1, 0]


@pytest.mark.parametrize("bad, msg", [
    (np.array([1.0, np.nan, 2.0]), "NaN"),
    (np.ones((3, 2)), "1-D"),
    (np.array([1.0]), "at least 2"),
])
def test_bad_input_gives_data_error(bad, msg):
    with pytest.raises(DataError, match=msg):
        mi.entropy(bad)


def test_bad_bins_and_mismatched_lengths():
    with pytest.raises(DataError, match="bins"):
        mi.bin_edges(np.arange(10.0), bins=0)
    with pytest.raises(DataError, match="rule"):
        mi.bin_edges(np.arange(10.0), bins="nonsense")
    with pytest.raises(DataError, match="same number"):
        mi.mutual_information(np.arange(10.0), np.arange(11.0))
