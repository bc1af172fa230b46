"""Run-time regressors of the multimap learners: ROGER's experts and the HDP-HMM's switch.

Both pick **one** expert (state) per tick and return its single-valued prediction, where GMR
averages the experts and GMRa weighs them by the forward variable:

- :class:`RogerPredictor` (seed 000, :mod:`forcelfd.roger`): the best particle's experts,
  each an SOGP posterior (basis vectors, alpha, C) and a Student-t input region. At tick t the
  expert of largest

      score_k = log n_k / (n + alpha) + log p(x_t | gate_k) + sum_{s in the last W ticks} log p(y_s | x_s, expert k)

  is chosen and its SOGP mean returned. ``y_s`` is the output the predictor returned at tick s
  (or the one :meth:`RogerPredictor.observe` says was applied instead): the *recent context*,
  which keeps the choice on the branch it is on where the experts' regions overlap (ROGER
  treats points as independent, so nothing else in the model carries the past). W =
  ``context``; 0 chooses by prior and gate alone. After :meth:`reset` the context is empty.
- :class:`StateSwitch` (seed 002, eqs. 2-5): an HMM's states as single-valued experts; with
  the previous tick's chosen state ``z'``, ``z_t = argmax_z log A_{z' z} + log N(x_t;
  mu_z^x, Sigma_z^xx) + log N(y_z(x_t); y_z(x_t), Sigma_z^{y|x})`` (the last term is the
  conditional Gaussian's peak, ``-0.5 log det(2 pi Sigma^{y|x})``), and ``y_z(x_t)`` is that
  state's linear regression (GMR's). The first tick after :meth:`reset` uses pi for the row
  of A.

Each has ``reset()``, ``step(x) -> y``, ``weights`` (the normalised scores of the last tick)
and ``confidence`` (log density of the input, nats). numpy only: this module is on the
policy's real-time path (never hmmlearn, scikit-learn, matplotlib or scipy.special).
"""

from __future__ import annotations

import math

import numpy as np

from .errors import DataError
from .gmr import GMR

_LOG_2PI = math.log(2.0 * math.pi)
_LOG_PI = math.log(math.pi)


_PAD_BUDGET = 4_000_000  # numbers in the zero-padded C blocks (32 MB)


def _lgamma(v: float) -> float:
    return math.lgamma(v)


class RogerPredictor:
    """ROGER's run-time regressor (module docstring).

    ``experts``: list of dicts with ``n`` (points), ``basis`` (n_bv, Dx), ``alpha``
    (n_bv, Dy), ``C`` (n_bv, n_bv), ``gate_mean`` (Dx,), ``gate_scale`` (Dx, Dx),
    ``gate_dof``, all in the model's (standardised) units; ``length_scales`` (Dx,) or a
    number, ``signal_var``, ``noise_var``, ``alpha`` (the CRP concentration) as fitted;
    ``context`` W ticks; the scalers map physical inputs to model units
    (``(x - input_mean) / input_scale``) and outputs back. Raises DataError for bad shapes.
    """

    def __init__(self, experts, length_scales, signal_var, noise_var, alpha, context=5,
                 input_mean=None, input_scale=None, output_mean=None, output_scale=None):
        if not experts:
            raise DataError("ROGER needs at least one expert")
        self.n_experts = len(experts)
        dx = np.asarray(experts[0]["basis"]).shape[1]
        dy = np.asarray(experts[0]["alpha"]).shape[1]
        self.n_inputs, self.n_outputs = dx, dy
        ls = np.broadcast_to(np.asarray(length_scales, dtype=float), (dx,))
        self._inv_ls = 1.0 / ls
        self._sf2, self._sn2 = float(signal_var), float(noise_var)
        self._B, self._A, self._C, self._gm, self._gl, self._gc, self._gdof = [], [], [], [], [], [], []
        counts = []
        for e in experts:
            B = np.asarray(e["basis"], dtype=float)
            A = np.asarray(e["alpha"], dtype=float)
            C = np.asarray(e["C"], dtype=float)
            n = len(B)
            if B.shape != (n, dx) or A.shape != (n, dy) or C.shape != (n, n) or n == 0:
                raise DataError("an expert's basis, alpha and C must be (n, Dx), (n, Dy), (n, n) with n > 0")
            S = np.asarray(e["gate_scale"], dtype=float)
            chol = np.linalg.cholesky(S)  # LinAlgError: not positive definite
            dof = float(e["gate_dof"])
            self._B.append(B * self._inv_ls)
            self._A.append(A)
            self._C.append(C)
            self._gm.append(np.asarray(e["gate_mean"], dtype=float))
            self._gl.append(np.linalg.inv(chol))
            self._gdof.append(dof)
            self._gc.append(_lgamma((dof + dx) / 2.0) - _lgamma(dof / 2.0) - 0.5 * dx * (math.log(dof) + _LOG_PI)
                            - float(np.log(np.diagonal(chol)).sum()))
            counts.append(float(e["n"]))
        counts = np.array(counts)
        self._log_prior = np.log(counts / (counts.sum() + float(alpha)))
        # every expert's basis vectors and alpha stacked: one kernel evaluation and one
        # segmented sum per tick for all experts (a loop over 46 experts cost 2.6 ms a tick);
        # C is block diagonal: each expert's block zero-padded to the largest (one einsum over
        # K x n_max^2 numbers), unless that would exceed _PAD_BUDGET numbers (then a loop)
        sizes = np.array([len(b) for b in self._B])
        n_max = int(sizes.max())
        self._pad = None
        if len(sizes) * n_max * n_max <= _PAD_BUDGET:
            Cp = np.zeros((len(sizes), n_max, n_max))
            idx = np.full((len(sizes), n_max), int(sizes.sum()))  # the last entry of kv_ext is 0
            for k, (C, st, n) in enumerate(zip(self._C, np.r_[0, np.cumsum(sizes)[:-1]], sizes)):
                Cp[k, :n, :n] = C
                idx[k, :n] = np.arange(st, st + n)
            self._pad = (Cp, idx, np.zeros(int(sizes.sum()) + 1))
        self._starts = np.r_[0, np.cumsum(sizes)[:-1]]
        self._Ball = np.vstack(self._B)
        self._Aall = np.vstack(self._A)
        self._slices = [slice(int(a), int(a + n)) for a, n in zip(self._starts, sizes)]
        self._Gm, self._Gl = np.array(self._gm), np.array(self._gl)
        self._Gc, self._Gdof = np.array(self._gc), np.array(self._gdof)
        self._im = np.zeros(dx) if input_mean is None else np.asarray(input_mean, dtype=float)
        self._is = np.ones(dx) if input_scale is None else np.asarray(input_scale, dtype=float)
        self._om = np.zeros(dy) if output_mean is None else np.asarray(output_mean, dtype=float)
        self._os = np.ones(dy) if output_scale is None else np.asarray(output_scale, dtype=float)
        self._log_jac = float(np.log(self._is).sum())
        self.context = int(context)
        self._ctx = np.zeros((max(self.context, 1), self.n_experts))
        self._means = np.empty((self.n_experts, dy))
        self._vars = np.empty(self.n_experts)
        self.weights = np.exp(self._log_prior - np.logaddexp.reduce(self._log_prior))
        self.chosen = -1
        self.reset()

    def reset(self) -> None:
        """Start an execution: the context is emptied."""
        self._ctx[:] = 0.0
        self._row = 0
        self._filled = False
        self.chosen = -1
        self.confidence = float("nan")

    def step(self, x) -> np.ndarray:
        """Output (Dy,) in physical units for the input x (Dx,) in physical units."""
        gate = self._evaluate(x)
        base = self._log_prior + gate
        score = base + (self._ctx.sum(axis=0) if self.context > 0 else 0.0)
        k = int(np.argmax(score))
        w = np.exp(score - score[k])
        self.weights = w / w.sum()
        self.chosen = k
        self.confidence = float(np.logaddexp.reduce(base)) - self._log_jac
        ys = self._means[k].copy()
        self._record(ys)
        return ys * self._os + self._om

    def expert_outputs(self, x, return_var: bool = False):
        """(K, Dy) every expert's prediction at x (Dx,), physical units; with ``return_var``
        also (K,) each one's predictive variance (noise included) in model units. The
        context is untouched."""
        self._evaluate(x)
        means = self._means * self._os + self._om
        return (means, self._vars.copy()) if return_var else means

    def largest_output_at_basis(self) -> float:
        """The largest |output| (physical units) any expert predicts at its own basis vectors,
        where its data were (one kernel matrix per expert: what a policy file's check reads)."""
        worst = 0.0
        for B, A in zip(self._B, self._A):
            d = B[:, None, :] - B[None, :, :]
            K = self._sf2 * np.exp(-0.5 * np.einsum("ijk,ijk->ij", d, d))
            worst = max(worst, float(np.max(np.abs((K @ A) * self._os + self._om))))
        return worst

    def _evaluate(self, x) -> np.ndarray:
        """Every expert's SOGP mean and predictive variance at x (into buffers); returns the
        (K,) log gate densities, model units."""
        x = np.asarray(x, dtype=float)
        if x.shape != (self.n_inputs,):
            raise DataError(f"input must have shape ({self.n_inputs},), got {x.shape}")
        if not np.isfinite(x).all():
            raise DataError("input holds NaN or inf; the sensor value is invalid")
        xs = (x - self._im) / self._is
        d = self._Ball - xs * self._inv_ls
        kv = np.exp(np.einsum("ij,ij->i", d, d) * -0.5)
        kv *= self._sf2
        self._means[:] = np.add.reduceat(kv[:, None] * self._Aall, self._starts, axis=0)
        if self._pad is not None:
            Cp, idx, ext = self._pad
            ext[:-1] = kv
            kp = ext[idx]
            self._vars[:] = np.einsum("ki,ki->k", np.matmul(Cp, kp[:, :, None])[:, :, 0], kp)
        else:
            for k, sl in enumerate(self._slices):
                kk = kv[sl]
                self._vars[k] = kk @ (self._C[k] @ kk)
        np.clip(self._vars + self._sf2, 0.0, self._sf2, out=self._vars)
        self._vars += self._sn2
        z = np.einsum("kij,kj->ki", self._Gl, xs - self._Gm)
        return self._Gc - 0.5 * (self._Gdof + self.n_inputs) * np.log1p(np.einsum("ki,ki->k", z, z) / self._Gdof)

    def observe(self, y) -> None:
        """The output actually applied at the last tick (physical units), in place of the one
        :meth:`step` returned, for the context (e.g. a teacher's correction)."""
        y = np.asarray(y, dtype=float)
        if y.shape != (self.n_outputs,) or not np.isfinite(y).all():
            raise DataError(f"observe takes a finite output of shape ({self.n_outputs},)")
        if self.chosen < 0:
            return
        self._row = (self._row - 1) % len(self._ctx)
        self._record((y - self._om) / self._os)

    def _record(self, ys: np.ndarray) -> None:
        if self.context <= 0:
            return
        r = ys[None, :] - self._means
        self._ctx[self._row] = -0.5 * (self.n_outputs * (_LOG_2PI + np.log(self._vars))
                                       + np.einsum("ij,ij->i", r, r) / self._vars)
        self._row = (self._row + 1) % len(self._ctx)

    def filter(self, X) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`reset` then :meth:`step` over X (T, Dx): outputs (T, Dy), chosen experts (T,)."""
        self.reset()
        Y = np.empty((len(X), self.n_outputs))
        z = np.empty(len(X), dtype=int)
        for t, x in enumerate(np.asarray(X, dtype=float)):
            Y[t] = self.step(x)
            z[t] = self.chosen
        return Y, z


MAX_EXPERTS = 256
MAX_BASIS = 4096
MAX_CONTEXT = 1000


def roger_block(experts, length_scales, signal_var, noise_var, alpha, context) -> dict:
    """The JSON-ready ``experts`` block of a ROGER policy (:func:`check_roger_block` reads it):
    ``experts`` as :class:`RogerPredictor` takes them, kernel, CRP concentration and context."""
    def arr(a):
        return np.asarray(a, dtype=float).tolist()

    return {"length_scales": arr(np.atleast_1d(length_scales)), "signal_var": float(signal_var),
            "noise_var": float(noise_var), "alpha": float(alpha), "context": int(context),
            "experts": [{"n": int(e["n"]), "basis": arr(e["basis"]), "alpha": arr(e["alpha"]), "C": arr(e["C"]),
                         "gate_mean": arr(e["gate_mean"]), "gate_scale": arr(e["gate_scale"]),
                         "gate_dof": float(e["gate_dof"])} for e in experts]}


def check_roger_block(block, dx: int, dy: int) -> dict:
    """A policy file's ROGER block, checked: the same fields with arrays, DataError (one line)
    naming the first field that is wrong (type, shape, NaN or inf, a variance or count that
    is not positive, C not symmetric, more than MAX_EXPERTS experts or MAX_BASIS basis
    vectors in one)."""
    if not isinstance(block, dict):
        raise DataError("must be an object")

    def number(d, key, where, low=0.0, integer=False):
        v = d.get(key)
        ok = isinstance(v, int) if integer else isinstance(v, (int, float))
        if not ok or isinstance(v, bool) or not math.isfinite(v) or not v > low:
            raise DataError(f"{where}{key} must be a finite number > {low:g}, got {v!r}")
        return v

    def array(d, key, shape, where):
        try:
            a = np.array(d.get(key), dtype=float)
        except (TypeError, ValueError):
            raise DataError(f"{where}{key} is not a numeric array") from None
        if a.shape != shape or not np.isfinite(a).all():
            raise DataError(f"{where}{key} must be a finite array of shape {shape}, got {a.shape}")
        return a

    out = {"length_scales": array(block, "length_scales", (dx,), ""),
           "signal_var": number(block, "signal_var", ""), "noise_var": number(block, "noise_var", ""),
           "alpha": number(block, "alpha", "")}
    if np.any(out["length_scales"] <= 0):
        raise DataError("length_scales must be positive")
    ctx = block.get("context")
    if not (isinstance(ctx, int) and not isinstance(ctx, bool) and 0 <= ctx <= MAX_CONTEXT):
        raise DataError(f"context must be an integer in 0..{MAX_CONTEXT}, got {ctx!r}")
    out["context"] = ctx
    experts = block.get("experts")
    if not (isinstance(experts, list) and 1 <= len(experts) <= MAX_EXPERTS):
        raise DataError(f"experts must be a list of 1..{MAX_EXPERTS} experts")
    out["experts"] = []
    for k, e in enumerate(experts):
        where = f"experts[{k}]."
        if not isinstance(e, dict):
            raise DataError(f"{where[:-1]} must be an object")
        B = e.get("basis")
        nb = len(B) if isinstance(B, list) else -1
        if not 1 <= nb <= MAX_BASIS:
            raise DataError(f"{where}basis must list 1..{MAX_BASIS} basis vectors")
        C = array(e, "C", (nb, nb), where)
        if np.max(np.abs(C - C.T)) > 1e-9 * max(np.max(np.abs(C)), 1e-300):
            raise DataError(f"{where}C is not symmetric")
        out["experts"].append({
            "n": number(e, "n", where, 0, integer=True), "basis": array(e, "basis", (nb, dx), where),
            "alpha": array(e, "alpha", (nb, dy), where), "C": C,
            "gate_mean": array(e, "gate_mean", (dx,), where), "gate_scale": array(e, "gate_scale", (dx, dx), where),
            "gate_dof": number(e, "gate_dof", where)})
    return out


class StateSwitch(GMR):
    """Seed 002's prediction (module docstring) over an HMM: ``startprob`` (N,), ``transmat``
    (N, N), ``means`` (N, D), ``covars`` (N, D, D) of the joint space; ``in_idx``/``out_idx``
    as :class:`forcelfd.gmr.GMR`. :attr:`chosen` is the state of the last tick, :attr:`weights`
    the posterior over the states given the previous choice and the input, :attr:`confidence`
    ``log sum_z A_{z' z} N(x_t; z)``."""

    def __init__(self, startprob, transmat, means, covars, in_idx, out_idx):
        super().__init__(startprob, means, covars, in_idx, out_idx)
        n = self.n_components
        A = np.asarray(transmat, dtype=float)
        if A.shape != (n, n) or not np.all(np.isfinite(A)) or np.any(A < 0):
            raise DataError(f"transmat must be a ({n}, {n}) matrix of probabilities")
        if not np.allclose(A.sum(axis=1), 1.0, atol=1e-8):
            raise DataError("every row of transmat must sum to 1")
        self.transmat = A
        self.startprob = self.priors
        self._log_A = np.where(A > 0, np.log(np.maximum(A, 1e-300)), -1e30)
        self._log_pi = np.where(self.priors > 0, np.log(np.maximum(self.priors, 1e-300)), -1e30)
        # the peak of each state's conditional Gaussian of the outputs: -0.5 log det(2 pi S^{y|x})
        syy = covars[:, out_idx][:, :, out_idx]
        cond = syy - np.einsum("nij,nkj->nik", self.gain, covars[:, out_idx][:, :, in_idx])
        sign, logdet = np.linalg.slogdet(cond)
        if np.any(sign <= 0):
            raise DataError("a state's conditional output covariance is not positive definite")
        self._peak = -0.5 * (len(out_idx) * _LOG_2PI + logdet)
        self.reset()

    def reset(self) -> None:
        self.chosen = -1
        self.confidence = float("nan")

    def step(self, x) -> np.ndarray:
        X = self._check_batch(np.asarray(x, dtype=float).reshape(1, -1) if np.ndim(x) == 1 else x)
        if X.shape[0] != 1:
            raise DataError(f"input must have shape ({self.n_inputs},), got {np.shape(x)}")
        le = self.log_emissions(X)[0]
        prior = self._log_pi if self.chosen < 0 else self._log_A[self.chosen]
        lp = prior + le
        top = lp.max()
        w = np.exp(lp - top)
        s = w.sum()
        self.weights = w / s
        self.confidence = float(top + math.log(s))
        k = int(np.argmax(lp + self._peak))
        self.chosen = k
        return self.gain[k] @ X[0] + self.offset[k]

    def filter(self, X) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`reset` then :meth:`step` over X (T, Dx): outputs (T, Dy), chosen states (T,)."""
        X = self._check_batch(X)
        self.reset()
        Y = np.empty((len(X), self.n_outputs))
        z = np.empty(len(X), dtype=int)
        for t, x in enumerate(X):
            Y[t] = self.step(x)
            z[t] = self.chosen
        return Y, z


__all__ = ["RogerPredictor", "StateSwitch", "check_roger_block", "roger_block"]
