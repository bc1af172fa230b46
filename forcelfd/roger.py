"""ROGER: realtime overlapping Gaussian expert regression (Grollman & Jenkins, seed 000).

A multimap learner: the demonstrations are split among *experts*, each a single-valued SOGP
regressor (:mod:`forcelfd.sogp`), so that one input may map to several outputs (one per
expert) instead of to their average. Seed 000's generative model (the infinite mixture of GP
experts of Rasmussen & Ghahramani, made online):

    z_i ~ CRP(alpha)                                 which expert produced point i
    (mu_k, Sigma_k) ~ NIW(mu0, kappa0, nu0, Psi0)    expert k's region of the inputs (gating)
    x_i | z_i ~ N(mu_{z_i}, Sigma_{z_i})
    y_k | X_k ~ GP(0, k(., .)) + noise               expert k's outputs, an SOGP of capacity cap

Inference is a particle filter over the assignments: each of ``P`` particles holds one
assignment of the points seen so far and its experts. A new point (x, y) is scored in every
particle under each existing expert and under a new one,

    q_k = CRP prior (n_k or alpha, over i + alpha) * p(x | gate_k) * p(y | x, SOGP_k),

where ``p(x | gate_k)`` is the NIW posterior predictive (a Student t; the prior predictive
for a new expert) and ``p(y | x, SOGP_k)`` the SOGP's predictive ``N(mean, var_f + noise)``
per output (``N(0, signal_var + noise)`` for a new expert); the assignment is drawn from
``q / sum q`` and the particle's weight multiplied by ``sum q`` (the point's predictive
likelihood: the locally optimal proposal). When the effective sample size falls below
``resample_ess * P`` the particles are resampled (systematic). Experts are shared between
particles after resampling and copied on the first write (an SOGP is copied only when one of
the particles holding it takes a point into it).

Seed 000 leaves open how an expert is selected at run time ("the most likely one,
stochastically based on their ..."). :class:`forcelfd.multimap.RogerPredictor` uses the best
particle's most probable expert given the current input and the recent context (module
docstring there). :meth:`Roger.predictor` builds it.

Everything is in the units given (the learning pipeline standardises inputs and outputs, as
seed 000 requires). Seeded: the same data and seed give the same assignments.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field

import numpy as np
from scipy.special import gammaln, logsumexp

from .errors import ConfigError, DataError, NotFittedError, check_number
from .sogp import SOGP, SOGPConfig

_LOG_PI = math.log(math.pi)
_LOG_2PI = math.log(2.0 * math.pi)


def _default_sogp():
    # seed 000's robot run: cap = 333 and Theta = {1, 0.1, 0.1}, read as signal variance A = 1 and
    # noise n = 0.1 (a variance); its width w = 0.1 has no stated form, so the RBF length
    # scale is 1 in the standardised inputs
    return SOGPConfig(length_scales=1.0, signal_var=1.0, noise_var=0.1, capacity=333)


@dataclass(frozen=True)
class RogerConfig:
    """``n_particles``: P (seed 000: 10). ``alpha``: the CRP concentration (seed 000: 0.5).
    ``sogp``: every expert's SOGP (kernel, noise, ``capacity``: seed 000's cap, 333).
    ``mu0``, ``kappa0``, ``nu0``, ``psi0``: the NIW prior of each expert's input region
    (seed 000: mu0 = 0, kappa0 = 0.1, nu0 = the input dimension, Psi0 = psi0 * I); ``nu0``
    None is the input dimension D (the least that makes the prior proper is D - 1 + a bit;
    we take max(D, D - 1 + 0.5)). ``gate``: score the inputs under each expert's region
    (False: assignments from the outputs alone). ``resample_ess``: resample when the
    effective sample size is below this fraction of P. ``context``: the ticks of recent
    context the run-time predictor weighs (:class:`forcelfd.multimap.RogerPredictor`)."""

    n_particles: int = 10
    alpha: float = 0.5
    sogp: SOGPConfig = field(default_factory=_default_sogp)
    mu0: float = 0.0
    kappa0: float = 0.1
    nu0: float | None = None
    psi0: float = 1.0
    gate: bool = True
    resample_ess: float = 0.5
    context: int = 5

    def __post_init__(self):
        if not (isinstance(self.n_particles, (int, np.integer)) and not isinstance(self.n_particles, bool)
                and self.n_particles >= 1):
            raise ConfigError(f"n_particles must be an integer >= 1, got {self.n_particles!r}")
        for name in ("alpha", "kappa0", "psi0"):
            check_number(getattr(self, name), f"RogerConfig.{name}")
        if not (isinstance(self.mu0, (int, float)) and math.isfinite(self.mu0)):
            raise ConfigError(f"mu0 must be a finite number, got {self.mu0!r}")
        if self.nu0 is not None and not (isinstance(self.nu0, (int, float)) and self.nu0 > 0):
            raise ConfigError(f"nu0 must be None or a positive number, got {self.nu0!r}")
        if not isinstance(self.sogp, SOGPConfig):
            raise ConfigError("sogp must be a forcelfd.sogp.SOGPConfig")
        if not (isinstance(self.context, (int, np.integer)) and not isinstance(self.context, bool)
                and 0 <= self.context <= 1000):
            raise ConfigError(f"context must be an integer in 0..1000 ticks, got {self.context!r}")
        if not (0.0 <= self.resample_ess <= 1.0):
            raise ConfigError(f"resample_ess must be in [0, 1], got {self.resample_ess!r}")

    def nu0_for(self, d: int) -> float:
        nu = float(d) if self.nu0 is None else float(self.nu0)
        if nu <= d - 1:
            raise ConfigError(f"nu0 must exceed D - 1 = {d - 1} for a proper prior, got {nu}")
        return nu


class _Gate:
    """NIW sufficient statistics of one expert's inputs and its cached Student-t predictive."""

    def __init__(self, d: int, prior: tuple):
        self.n = 0
        self.sx = np.zeros(d)
        self.sxx = np.zeros((d, d))
        self._prior = prior
        self._refresh()

    def add(self, x: np.ndarray) -> None:
        self.n += 1
        self.sx += x
        self.sxx += np.outer(x, x)
        self._refresh()

    def _refresh(self) -> None:
        mu0, kappa0, nu0, psi0 = self._prior
        d = self.sx.size
        kn, nn = kappa0 + self.n, nu0 + self.n
        mun = (kappa0 * mu0 + self.sx) / kn
        psin = psi0 + self.sxx + kappa0 * np.outer(mu0, mu0) - kn * np.outer(mun, mun)
        dof = nn - d + 1.0
        scale = psin * (kn + 1.0) / (kn * dof)
        chol = np.linalg.cholesky(scale)
        self.mean, self.dof = mun, dof
        self._linv = np.linalg.inv(chol)
        self._const = (gammaln((dof + d) / 2.0) - gammaln(dof / 2.0) - 0.5 * d * (math.log(dof) + _LOG_PI)
                       - np.log(np.diagonal(chol)).sum())
        self.scale = scale

    def logpdf(self, x: np.ndarray) -> float:
        z = self._linv @ (x - self.mean)
        return float(self._const - 0.5 * (self.dof + x.size) * math.log1p(z @ z / self.dof))


class _Expert:
    __slots__ = ("sogp", "gate", "refs")

    def __init__(self, sogp: SOGP, gate: _Gate):
        self.sogp, self.gate, self.refs = sogp, gate, 1


class _Particle:
    __slots__ = ("experts", "z", "log_w")

    def __init__(self, n: int):
        self.experts: list[_Expert] = []
        self.z = np.full(n, -1, dtype=np.int32)
        self.log_w = 0.0


class Roger:
    """The particle filter of seed 000 over expert assignments.

    ``partial_fit(X, Y)`` takes points in order (X (T, D), Y (T, M) or (T,)); it may be called
    again with more. Learned: ``assignments_`` (T,) the best particle's expert per point,
    ``n_experts_``, ``particle_weights_`` (P,), ``n_resampled_`` (how often), ``best_``.
    ``predictor(...)`` the run-time regressor of the best particle."""

    def __init__(self, config: RogerConfig | None = None, seed: int = 0):
        self.config = config if config is not None else RogerConfig()
        self.seed = seed
        self._rng = np.random.default_rng(seed)
        self._particles: list[_Particle] | None = None
        self._t = 0
        self.n_resampled_ = 0

    # -- fitting ---------------------------------------------------------------------------
    def partial_fit(self, X, Y) -> "Roger":
        X = np.asarray(X, dtype=float)
        Y = np.asarray(Y, dtype=float)
        if Y.ndim == 1:
            Y = Y[:, None]
        if X.ndim != 2 or Y.ndim != 2 or len(X) != len(Y) or len(X) == 0:
            raise DataError(f"ROGER needs X (T, D) and Y (T, M) with the same T > 0, got {X.shape} and {Y.shape}")
        if not (np.isfinite(X).all() and np.isfinite(Y).all()):
            raise DataError("ROGER's training data hold NaN or inf")
        if self._particles is None:
            self._start(X.shape[1], Y.shape[1])
        if (X.shape[1], Y.shape[1]) != self._dims:
            raise DataError(f"ROGER was fitted on D = {self._dims[0]}, M = {self._dims[1]}; got {X.shape[1]}, {Y.shape[1]}")
        self._grow(len(X))
        P = self.config.n_particles
        for x, y in zip(X, Y):
            scores: dict = {}  # an expert shared by particles (since a resampling) is scored once
            for p in self._particles:
                self._assign(p, x, y, scores)
            self._t += 1
            lw = np.array([p.log_w for p in self._particles])
            w = np.exp(lw - lw.max())
            w /= w.sum()
            if 1.0 / np.dot(w, w) < self.config.resample_ess * P:
                self._resample(w)
        return self

    def fit(self, X, Y) -> "Roger":
        """Forget everything and take X, Y."""
        self._rng = np.random.default_rng(self.seed)
        self._particles, self._t, self.n_resampled_ = None, 0, 0
        return self.partial_fit(X, Y)

    def _start(self, d: int, m: int) -> None:
        c = self.config
        self._dims = (d, m)
        self._prior = (np.full(d, float(c.mu0)), float(c.kappa0), c.nu0_for(d), float(c.psi0) * np.eye(d))
        self._empty_gate = _Gate(d, self._prior)
        self._new_y_var = c.sogp.signal_var + c.sogp.noise_var
        self._particles = [_Particle(0) for _ in range(c.n_particles)]

    def _grow(self, n: int) -> None:
        need = self._t + n
        for p in self._particles:
            if p.z.size < need:
                p.z = np.concatenate([p.z, np.full(max(need - p.z.size, p.z.size), -1, dtype=np.int32)])

    def _assign(self, p: _Particle, x: np.ndarray, y: np.ndarray, scores: dict) -> None:
        """Score the point under p's experts and a new one, draw its expert, update it.
        ``scores``: id(expert) -> its score of this point, shared by the particles holding it
        (valid while it is unchanged: a shared expert is copied before it takes the point)."""
        c = self.config
        K = len(p.experts)
        logq = np.empty(K + 1)
        denom = math.log(self._t + c.alpha)
        sn2 = c.sogp.noise_var
        for k, e in enumerate(p.experts):
            lq = scores.get(id(e))
            if lq is None:
                mean, std = e.sogp.predict(x[None, :], return_std=True)
                var = std[0] ** 2 + sn2
                r = y - mean[0]
                lq = math.log(e.gate.n) - 0.5 * (y.size * (_LOG_2PI + math.log(var)) + float(r @ r) / var)
                if c.gate:
                    lq += e.gate.logpdf(x)
                scores[id(e)] = lq
            logq[k] = lq - denom
        v = self._new_y_var
        lq = math.log(c.alpha) - denom - 0.5 * (y.size * (_LOG_2PI + math.log(v)) + float(y @ y) / v)
        if c.gate:
            lq += self._empty_gate.logpdf(x)
        logq[K] = lq
        total = logsumexp(logq)
        p.log_w += total
        probs = np.exp(logq - total)
        k = int(min(np.searchsorted(np.cumsum(probs), self._rng.random() * probs.sum()), K))
        if k == K:
            e = _Expert(SOGP(c.sogp), _Gate(x.size, self._prior))
            p.experts.append(e)
        else:
            e = p.experts[k]
            if e.refs > 1:  # shared with another particle since a resampling: copy on write
                e.refs -= 1
                e = _Expert(e.sogp.copy(), copy.deepcopy(e.gate))
                p.experts[k] = e
        e.sogp.update(x, y)
        e.gate.add(x)
        p.z[self._t] = k

    def _resample(self, w: np.ndarray) -> None:
        P = len(w)
        u = (self._rng.random() + np.arange(P)) / P
        idx = np.minimum(np.searchsorted(np.cumsum(w), u), P - 1)
        new = []
        for i in idx:
            src = self._particles[i]
            q = _Particle(0)
            q.experts = list(src.experts)
            q.z = src.z.copy()
            new.append(q)
        for p in new:  # references held by the new set only
            for e in p.experts:
                e.refs = 0
        for p in new:
            for e in p.experts:
                e.refs += 1
        self._particles = new
        self.n_resampled_ += 1

    # -- results ---------------------------------------------------------------------------
    def _check_fitted(self) -> None:
        if self._particles is None or self._t == 0:
            raise NotFittedError("ROGER has seen no data; call fit() or partial_fit() first")

    @property
    def particle_weights_(self) -> np.ndarray:
        self._check_fitted()
        lw = np.array([p.log_w for p in self._particles])
        w = np.exp(lw - lw.max())
        return w / w.sum()

    @property
    def best_(self) -> int:
        return int(np.argmax(self.particle_weights_))

    @property
    def assignments_(self) -> np.ndarray:
        return self._particles[self.best_].z[: self._t].copy()

    @property
    def n_experts_(self) -> int:
        return len(self._particles[self.best_].experts)

    def particle_assignments(self, particle: int) -> np.ndarray:
        """(T,) the expert of every point in particle ``particle`` (0..P-1)."""
        self._check_fitted()
        return self._particles[particle].z[: self._t].copy()

    def experts(self, particle: int | None = None) -> list[dict]:
        """The experts of ``particle`` (default: the best): ``n`` points, SOGP ``basis``
        (n_bv, D), ``alpha`` (n_bv, M), ``C`` (n_bv, n_bv), and the gate's Student-t
        ``gate_mean`` (D,), ``gate_scale`` (D, D), ``gate_dof``."""
        self._check_fitted()
        out = []
        for e in self._particles[self.best_ if particle is None else particle].experts:
            s = e.sogp
            out.append({"n": int(e.gate.n), "basis": s.basis_, "alpha": s.alpha_, "C": s.C_,
                        "gate_mean": e.gate.mean.copy(), "gate_scale": e.gate.scale.copy(),
                        "gate_dof": float(e.gate.dof)})
        return out

    def block(self) -> dict:
        """The best particle as a policy file's ``experts`` block (:func:`forcelfd.multimap.roger_block`)."""
        from .multimap import roger_block

        c = self.config.sogp
        d = self._dims[0]
        ls = np.broadcast_to(np.asarray(c.length_scales, dtype=float), (d,))
        return roger_block(self.experts(), ls, c.signal_var, c.noise_var, self.config.alpha, self.config.context)

    def predictor(self, context: int | None = None, input_mean=None, input_scale=None, output_mean=None,
                  output_scale=None):
        """:class:`forcelfd.multimap.RogerPredictor` of the best particle (``context`` None:
        the config's); the optional scalers map physical inputs into the units fitted and
        outputs back."""
        from .multimap import RogerPredictor

        d, m = self._dims
        c = self.config.sogp
        return RogerPredictor(self.experts(), c.length_scales, c.signal_var, c.noise_var, self.config.alpha,
                              context=self.config.context if context is None else context,
                              input_mean=np.zeros(d) if input_mean is None else input_mean,
                              input_scale=np.ones(d) if input_scale is None else input_scale,
                              output_mean=np.zeros(m) if output_mean is None else output_mean,
                              output_scale=np.ones(m) if output_scale is None else output_scale)


def branch_purity(assignments, labels) -> float:
    """The fraction of points whose expert's majority label is their own label: 1 when every
    expert holds one branch only (however many experts), 0.5 for one expert over two equal
    branches."""
    z = np.asarray(assignments)
    lab = np.asarray(labels)
    right = 0
    for k in np.unique(z):
        _, counts = np.unique(lab[z == k], return_counts=True)
        right += counts.max()
    return right / len(z)


__all__ = ["Roger", "RogerConfig", "branch_purity"]
