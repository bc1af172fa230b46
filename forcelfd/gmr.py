"""Gaussian mixture regression: GMR (paper eq. 9) and GMRa (eq. 10, Calinon et al.).

Both regress the outputs on the inputs through the same per-state linear maps,
``y_i(x) = mu_i^y + Sigma_i^yx (Sigma_i^xx)^-1 (x - mu_i^x)``, and differ only in the weights:

- GMR: ``beta_i ~ p(i) N(x; mu_i^x, Sigma_i^xx)`` from the input marginals alone;
- GMRa: the HMM's forward variable on the input marginal, normalised every step,
  ``alpha_t ~ (alpha_{t-1} A) * N(x_t; mu^x, Sigma^xx)``, ``alpha_1 ~ pi * N(x_1; ...)``,
  i.e. the filtered state posterior p(state_t | x_1..x_t); it carries the past, so an input
  seen in two phases of the task (perceptual aliasing, paper Fig. 8a) picks the right one.

GMRa keeps log alpha and does the transition as a log-sum-exp, so it never underflows and no
state is lost however unlikely the past made it (a normalised probability vector would drop
states below 1e-308 of the best one, and an input that later only such a state explains would
then be misread; hmmlearn's log-space forward pass keeps them, and so do we).

Both also give a **confidence**, the log predictive density of the input in nats:
``log p(x_t | x_1..x_{t-1})`` for GMRa (summed over a sequence it is hmmlearn's ``score`` of
the input marginal) and ``log p(x)`` for GMR.

Everything that depends only on the model is precomputed at construction: the inverse
Cholesky factors of every ``Sigma_i^xx`` and the regression matrices are stacked into one
matrix, so a step costs one (N (Dx + Dy), Dx) matrix-vector product, O(N Dx) for the
Mahalanobis terms and O(N^2 + N Dy) for the weights, transition (one logaddexp reduction) and output, all into
preallocated buffers.

This module is on the real-time path: numpy only (never hmmlearn, scikit-learn, matplotlib).
"""

from __future__ import annotations

import math

import numpy as np

from .errors import DataError

_LOG_2PI = math.log(2.0 * math.pi)
_TINY = 1e-300  # priors of exactly 0 get log(1e-300): such a state never wins
_dot, _add, _sub, _mul, _div, _exp, _log = np.dot, np.add, np.subtract, np.multiply, np.divide, np.exp, np.log
_max = np.maximum.reduce
_logaddexp = np.logaddexp.reduce


class GMR:
    """Regression from a Gaussian mixture. ``priors`` (N,), ``means`` (N, D), ``covars``
    (N, D, D) of the joint (input and output) space; ``in_idx`` (Dx,) and ``out_idx`` (Dy,)
    index the input and output dimensions.

    :meth:`step` takes one input (Dx,) and returns the output (Dy,); :attr:`confidence` is
    then ``log p(x)`` and :attr:`weights` the (N,) component weights. :meth:`predict` does a
    batch. Raises DataError for inconsistent shapes, non-finite values or a covariance that is
    not positive definite.
    """

    def __init__(self, priors, means, covars, in_idx, out_idx):
        priors, means, covars = _check_mixture(priors, means, covars)
        in_idx, out_idx = _check_indices(in_idx, out_idx, means.shape[1])
        n, dx, dy = len(priors), len(in_idx), len(out_idx)
        self.n_components, self.n_inputs, self.n_outputs = n, dx, dy
        self.in_idx, self.out_idx = in_idx, out_idx
        self.priors, self.means, self.covars = priors, means, covars

        mu_x, mu_y = means[:, in_idx], means[:, out_idx]
        sxx = covars[:, in_idx][:, :, in_idx]
        syx = covars[:, out_idx][:, :, in_idx]
        try:
            chol = np.linalg.cholesky(sxx)
        except np.linalg.LinAlgError as err:
            raise DataError("an input covariance block is not positive definite; refit the model "
                            "with a covariance floor") from err
        eye = np.broadcast_to(np.eye(dx), (n, dx, dx))
        l_inv = np.linalg.solve(chol, eye)  # (N, Dx, Dx): z = L^-1 (x - mu) whitens x
        gain = syx @ np.linalg.inv(sxx)     # (N, Dy, Dx): Sigma^yx (Sigma^xx)^-1
        self.gain = gain
        self.offset = mu_y - np.einsum("nij,nj->ni", gain, mu_x)  # y_i(x) = gain_i x + offset_i
        # one stacked product gives the whitened inputs and every state's linear prediction
        self._M = np.ascontiguousarray(np.concatenate([l_inv.reshape(n * dx, dx), gain.reshape(n * dy, dx)]))
        self._c = np.einsum("nij,nj->ni", l_inv, mu_x).reshape(n * dx)
        self._S = np.kron(np.eye(n), np.full((dx, 1), -0.5))  # (N Dx, N): -0.5 * squared norm per state
        self._log_norm = -0.5 * dx * _LOG_2PI - np.log(np.diagonal(chol, axis1=1, axis2=2)).sum(axis=1)
        self._log_prior = np.log(np.maximum(priors, _TINY))
        # The normaliser of each state's Gaussian rides with its log prior (GMR) or with the
        # columns of log A (GMRa), so a step adds one vector instead of two.
        # buffers: one step allocates only its returned output
        self._v = np.empty(n * (dx + dy))
        self._vy = self._v[n * dx:].reshape(n, dy)
        self._z = np.empty(n * dx)
        self._la = np.empty(n)
        self._w = np.empty(n)
        self._Y = np.empty((n, dy))
        self._log_pred = self._log_prior + self._log_norm  # log(pred_i) + log normaliser_i + K
        self._K = 0.0  # GMRa lets log_pred carry log p(x_1..t-1) instead of renormalising it
        self._total = 0.0
        self._ones = np.ones(n)
        self._vz = self._v[: n * dx]
        self.weights = np.array(priors, dtype=float)
        self.confidence = float("nan")

    # -- online ------------------------------------------------------------------------
    def reset(self) -> None:
        """Nothing to forget for GMR; kept so GMR and GMRa are interchangeable."""
        self.confidence = float("nan")

    def step(self, x) -> np.ndarray:
        """Output (Dy,) for input ``x`` (Dx,); sets :attr:`weights` and :attr:`confidence`."""
        # Bound ufuncs and reductions by dot products: at N = 5 each numpy call costs about a
        # microsecond of overhead, so the step is written as few calls as possible.
        try:
            v = _dot(self._M, x, out=self._v)
        except (ValueError, TypeError) as err:
            raise DataError(f"input must have shape ({self.n_inputs},), got {np.shape(x)}") from err
        z = _sub(self._vz, self._c, out=self._z)
        _mul(z, z, out=z)
        la = _dot(z, self._S, out=self._la)
        _add(la, self._log_pred, out=la)  # log of pred_i * N(x; mu_i, Sigma_i), + offset K
        top = _max(la)
        w = _sub(la, top, out=self._w)
        _exp(w, out=w)
        s = _dot(w, self._ones)  # >= 1: the best state contributes exp(0)
        if not s >= 1.0:
            raise DataError("input holds NaN or inf; the sensor value is invalid")
        _div(w, s, out=self.weights)
        self._total = top + math.log(s)
        self.confidence = self._total - self._K
        _add(self._vy, self.offset, out=self._Y)
        return _dot(self.weights, self._Y)

    # -- batch -------------------------------------------------------------------------
    def log_emissions(self, X) -> np.ndarray:
        """log N(x_t; mu_i^x, Sigma_i^xx) for X (T, Dx): (T, N)."""
        X = self._check_batch(X)
        z = X @ self._M[: self._c.size].T - self._c
        return (z * z) @ self._S + self._log_norm

    def predict(self, X) -> np.ndarray:
        """GMR outputs (T, Dy) for inputs X (T, Dx) (eq. 9)."""
        X = self._check_batch(X)
        la = self.log_emissions(X) + self._log_prior
        w = np.exp(la - la.max(axis=1, keepdims=True))
        w /= w.sum(axis=1, keepdims=True)
        return np.einsum("tn,tnd->td", w, self._state_outputs(X))

    def _state_outputs(self, X) -> np.ndarray:
        """(T, N, Dy) per-state linear predictions."""
        return np.einsum("nij,tj->tni", self.gain, X) + self.offset

    def _check_batch(self, X) -> np.ndarray:
        X = np.asarray(X, dtype=float)
        if X.ndim != 2 or X.shape[1] != self.n_inputs:
            raise DataError(f"inputs must be (T, {self.n_inputs}), got shape {X.shape}")
        if not np.all(np.isfinite(X)):
            raise DataError("inputs hold NaN or inf")
        return X


def valid_transition_floor(eps) -> bool:
    """A transition floor :class:`GMRa` takes: a number in [0, 1) (one rule for every layer
    that checks one: the policy file, the training settings, the replay override)."""
    return isinstance(eps, (int, float)) and 0.0 <= eps < 1.0


class GMRa(GMR):
    """GMR weighted by the HMM forward variable (eq. 10). ``startprob`` (N,), ``transmat``
    (N, N), ``means`` (N, D), ``covars`` (N, D, D) are the HMM's; ``in_idx``/``out_idx`` as GMR.

    Call :meth:`reset` at the start of each execution (alpha goes back to pi), then
    :meth:`step` once per policy tick. :attr:`alpha` is the filtered state posterior and
    :attr:`confidence` is ``log p(x_t | x_1..x_{t-1})``.

    ``transition_floor`` eps in [0, 1): the filter runs on ``(1 - eps) A + eps / N`` and
    ``(1 - eps) pi + eps / N`` (every state reachable from every state with probability at
    least eps / N per step).  0 is the HMM as fitted.  An HMM fitted to demonstrations that
    all end in the same way has an absorbing last state (A_ii = 1: no demonstration ever left
    it) and a pi on the states the demonstrations started in; with eps = 0 a filter that has
    entered that state stays there whatever it then sees (the ball rolled past the hole), and
    one started from a situation no demonstration started in must walk the demonstrated
    sequence first.  With eps > 0 the evidence moves it once a state explains the input
    about N / eps times better (``docs/learning.md``).
    """

    def __init__(self, startprob, transmat, means, covars, in_idx, out_idx, transition_floor: float = 0.0):
        eps = float(transition_floor)
        if not valid_transition_floor(eps):
            raise DataError(f"transition_floor must be in [0, 1), got {transition_floor!r}")
        n = len(np.atleast_1d(startprob))
        if eps > 0.0:
            startprob = (1.0 - eps) * np.asarray(startprob, dtype=float) + eps / n
        super().__init__(startprob, means, covars, in_idx, out_idx)
        A = np.asarray(transmat, dtype=float)
        n = self.n_components
        if A.shape != (n, n) or not np.all(np.isfinite(A)) or np.any(A < 0):
            raise DataError(f"transmat must be a ({n}, {n}) matrix of probabilities")
        if not np.allclose(A.sum(axis=1), 1.0, atol=1e-8):
            raise DataError("every row of transmat must sum to 1")
        if eps > 0.0:
            A = (1.0 - eps) * A + eps / n
        self.transition_floor = eps
        self.transmat = np.ascontiguousarray(A)
        self.startprob = self.priors
        # A forbidden transition gets a log of -1e30, not -inf: exp() still gives exactly 0,
        # and a state nothing leads to cannot turn a column of -inf into NaN.
        self._log_A = np.log(np.maximum(A, 1e-300))
        self._log_A[A == 0] = -1e30
        self._log_A += self._log_norm[None, :]
        self._log_start = np.where(self.startprob > 0, np.log(np.maximum(self.startprob, 1e-300)), -1e30)
        self._T = np.empty((n, n))
        self._la_col = self._la[:, None]
        self.reset()

    @property
    def alpha(self) -> np.ndarray:
        """(N,) filtered state posterior after the last step (a view; copy to keep it)."""
        return self.weights

    def reset(self) -> None:
        """Start a new execution: the next step weighs the states by pi."""
        self._log_pred[:] = self._log_start + self._log_norm
        self._K = 0.0
        self.weights[:] = self.startprob
        self.confidence = float("nan")

    def step(self, x) -> np.ndarray:
        y = GMR.step(self, x)
        # log pred_j = logsumexp_i(la_i + log A_ij) (one logaddexp reduction, stable): la is
        # log alpha up to the constant K, which the next step's confidence subtracts.
        T = _add(self._la_col, self._log_A, out=self._T)
        lp = _logaddexp(T, axis=0, out=self._log_pred)
        self._K = self._total
        if abs(self._K) > 1e6:  # fold the offset back before it costs precision
            _sub(lp, self._K, out=lp)
            self._K = 0.0
        return y

    def filter(self, X) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Run :meth:`reset` then :meth:`step` over X (T, Dx).

        Returns outputs (T, Dy), alphas (T, N) and confidences (T,).
        """
        X = self._check_batch(X)
        self.reset()
        Y = np.empty((len(X), self.n_outputs))
        alphas = np.empty((len(X), self.n_components))
        conf = np.empty(len(X))
        for t, x in enumerate(X):
            Y[t] = self.step(x)
            alphas[t] = self.weights
            conf[t] = self.confidence
        return Y, alphas, conf


def _check_mixture(priors, means, covars):
    priors = np.asarray(priors, dtype=float)
    means = np.asarray(means, dtype=float)
    covars = np.asarray(covars, dtype=float)
    if priors.ndim != 1 or means.ndim != 2 or covars.ndim != 3:
        raise DataError(f"expected priors (N,), means (N, D), covars (N, D, D); got shapes "
                        f"{priors.shape}, {means.shape}, {covars.shape}")
    n, d = means.shape
    if priors.shape != (n,) or covars.shape != (n, d, d):
        raise DataError(f"inconsistent mixture shapes: priors {priors.shape}, means {means.shape}, "
                        f"covars {covars.shape}")
    for name, a in (("priors", priors), ("means", means), ("covars", covars)):
        if not np.all(np.isfinite(a)):
            raise DataError(f"mixture {name} hold NaN or inf")
    if np.any(priors < 0) or not math.isclose(priors.sum(), 1.0, abs_tol=1e-8):
        raise DataError(f"priors must be probabilities summing to 1, got sum {priors.sum():.6g}")
    return priors, means, covars


def _check_indices(in_idx, out_idx, d):
    in_idx = np.asarray(in_idx, dtype=int).ravel()
    out_idx = np.asarray(out_idx, dtype=int).ravel()
    both = np.concatenate([in_idx, out_idx])
    if in_idx.size == 0 or out_idx.size == 0 or np.any(both < 0) or np.any(both >= d) or len(set(both)) != both.size:
        raise DataError(f"in_idx and out_idx must be non-empty, distinct indices below {d}")
    return in_idx, out_idx
