"""Mutual information and entropy from histogram densities (paper section 3, eq. 4).

Both the marginal and the joint densities are histograms (the paper's choice; its footnote 4
allows Parzen windows instead). Every variable is cut into bins once and the same edges serve
every pair it is in, so ``I(x; y)`` and ``H(x)`` in MIFS-U's eq. 5 share one partition.

Bin count (parameter ``bins``, default ``"sturges"``): ``ceil(log2 N) + 1`` bins per axis
(15 for N = 10,000, 16 for 20,000), or any :func:`numpy.histogram_bin_edges` rule, or a count.

Bin placement (parameter ``strategy``): ``"quantile"`` (default) puts the edges at equally
spaced quantiles, so every bin holds about the same number of samples; ``"width"`` uses numpy's
equal-width edges. Quantile bins make the estimate depend on ranks only: it is unchanged by
units, scaling or any monotone change of a variable (as the true MI is), and a few contact
spikes or a skewed joint-velocity distribution (mostly near zero) cannot squeeze the bulk of
the data into one or two bins. Tied values (a joint that rests at exactly zero) merge bins.
On correlated Gaussians both placements agree to 0.015 nat; on skewed or non-monotone
dependencies quantile bins lose less (``tests/test_mi.py``).

The plug-in MI estimate has two biases of opposite sign:

- finite samples inflate it by about ``(Bx - 1)(By - 1) / (2 N)`` nats (Miller-Madow; the
  mean MI of two independent variables), which grows with the square of the bin count;
- equal-width bins of width ``h`` hide detail below the bin size, which acts like adding
  noise of variance ``h**2 / 12`` to each variable, so a strong dependency is underestimated
  (for correlated Gaussians: rho becomes ``rho / (1 + h**2 / 12)`` in unit-variance units).

Freedman-Diaconis (``"fd"``, numpy's density-estimation rule) gives 80 bins per axis at
N = 20,000, hence 6,400 cells for 20,000 samples and a +0.08 to +0.1 nat bias that swamps the
ranking; Sturges keeps the inflation below 0.01 nat at 20,000 samples and below 0.03 at 2,000
while the quantisation loss stays under 0.01 nat up to rho = 0.6 (under 0.08 at rho = 0.9,
which still ranks strong dependencies first). MIFS-U needs a ranking, not absolute values, so
the low-variance, slightly conservative rule is the right default. Any numpy rule name or a
fixed count can be passed.

All values are in nats.
"""

from __future__ import annotations

import numpy as np

from .errors import DataError

DEFAULT_BINS = "sturges"
DEFAULT_STRATEGY = "quantile"
STRATEGIES = ("quantile", "width")


def bin_edges(x: np.ndarray, bins: int | str = DEFAULT_BINS,
              strategy: str = DEFAULT_STRATEGY) -> np.ndarray:
    """Bin edges for one variable.

    ``x``: (T,) finite samples. ``bins``: a count or a :func:`numpy.histogram_bin_edges`
    rule. ``strategy``: ``"quantile"`` or ``"width"``. A constant variable gets one bin.
    Returns (B + 1,) strictly increasing edges (B may be smaller than asked when values tie).
    """
    x = _check_1d(x, "x")
    if isinstance(bins, (int, np.integer)) and bins < 1:
        raise DataError(f"bins must be a positive count or a numpy rule name, got {bins}")
    if strategy not in STRATEGIES:
        raise DataError(f"bin strategy must be one of {', '.join(STRATEGIES)}, got {strategy!r}")
    try:
        edges = np.histogram_bin_edges(x, bins=bins)
    except ValueError as err:
        raise DataError(f"bad bin rule {bins!r}: {err}") from err
    if strategy == "width" or x.min() == x.max():
        return edges
    return np.unique(np.quantile(x, np.linspace(0.0, 1.0, edges.size)))


def entropy(x: np.ndarray, bins: int | str = DEFAULT_BINS, strategy: str = DEFAULT_STRATEGY,
            edges: np.ndarray | None = None) -> float:
    """Entropy of the discretised variable, ``-sum p log p`` over its bins (nats, >= 0).

    ``edges``: precomputed edges from :func:`bin_edges` (then ``bins``/``strategy`` are unused).
    """
    x = _check_1d(x, "x")
    edges = bin_edges(x, bins, strategy) if edges is None else edges
    counts, _ = np.histogram(x, bins=edges)
    return _entropy_of_counts(counts)


def mutual_information(x: np.ndarray, y: np.ndarray, bins: int | str = DEFAULT_BINS,
                       strategy: str = DEFAULT_STRATEGY,
                       edges_x: np.ndarray | None = None,
                       edges_y: np.ndarray | None = None) -> float:
    """``I(x; y) = H(x) + H(y) - H(x, y)`` from the histograms of x, y and (x, y) (nats, >= 0).

    ``x``, ``y``: (T,) paired samples. ``bins``, ``strategy``: as :func:`bin_edges`, unless
    precomputed ``edges_x`` / ``edges_y`` are given.
    """
    x = _check_1d(x, "x")
    y = _check_1d(y, "y")
    if x.shape != y.shape:
        raise DataError(f"x and y must have the same number of samples, got {x.size} and {y.size}")
    ex = bin_edges(x, bins, strategy) if edges_x is None else edges_x
    ey = bin_edges(y, bins, strategy) if edges_y is None else edges_y
    joint, _, _ = np.histogram2d(x, y, bins=[ex, ey])
    h_xy = _entropy_of_counts(joint.ravel())
    h_x = _entropy_of_counts(joint.sum(axis=1))
    h_y = _entropy_of_counts(joint.sum(axis=0))
    # The three plug-in entropies share one partition, so the difference is >= 0 up to rounding.
    return max(h_x + h_y - h_xy, 0.0)


def mi_matrix(X: np.ndarray, Y: np.ndarray, bins: int | str = DEFAULT_BINS,
              strategy: str = DEFAULT_STRATEGY) -> np.ndarray:
    """MI of every input column with every output column.

    ``X``: (T, n_in), ``Y``: (T, n_out). Returns (n_in, n_out) in nats.
    """
    X = check_samples(X, "X")
    Y = check_samples(Y, "Y")
    if X.shape[0] != Y.shape[0]:
        raise DataError(f"X and Y must have the same number of rows, got {X.shape[0]} and {Y.shape[0]}")
    ex = [bin_edges(c, bins, strategy) for c in X.T]
    ey = [bin_edges(c, bins, strategy) for c in Y.T]
    out = np.empty((X.shape[1], Y.shape[1]))
    for i, xi in enumerate(X.T):
        for j, yj in enumerate(Y.T):
            out[i, j] = mutual_information(xi, yj, edges_x=ex[i], edges_y=ey[j])
    return out


def miller_madow_bias(n_bins_x: int, n_bins_y: int, n_samples: int) -> float:
    """Expected upward bias of the plug-in MI for independent variables, in nats."""
    return (n_bins_x - 1) * (n_bins_y - 1) / (2.0 * n_samples)


def check_samples(A: np.ndarray, name: str) -> np.ndarray:
    """(T, D) finite float64 samples with T >= 2, or DataError saying what is wrong."""
    A = np.asarray(A, dtype=float)
    if A.ndim != 2:
        raise DataError(f"{name} must be a (T, D) array of samples, got shape {A.shape}")
    if A.shape[0] < 2 or A.shape[1] < 1:
        raise DataError(f"{name} needs at least 2 samples and 1 column, got shape {A.shape}")
    if not np.all(np.isfinite(A)):
        bad = np.argwhere(~np.isfinite(A))[0]
        raise DataError(f"{name} holds NaN or inf (first at row {bad[0]}, column {bad[1]}); clean the data first")
    return A


def _check_1d(x, name: str) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    if x.ndim != 1:
        raise DataError(f"{name} must be a 1-D array of samples, got shape {x.shape}")
    check_samples(x[:, None], name)
    return x


def _entropy_of_counts(counts: np.ndarray) -> float:
    counts = counts[counts > 0]
    p = counts / counts.sum()
    return float(-(p * np.log(p)).sum())
