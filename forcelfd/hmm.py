"""HMM encoding of the demonstrations (paper section 4) and its size chosen by BIC (section 6.2).

hmmlearn's :class:`~hmmlearn.hmm.GaussianHMM` with full covariances does the Baum-Welch work;
this module decides how it is started, regularised, checked and compared:

- **Ergodic start** (as in the paper): uniform ``startprob_`` and ``transmat_`` before EM;
  the means start at k-means centres (one k-means run per restart, seeded, so restarts really
  start from different places; hmmlearn's own init runs 10 k-means and would make restarts
  nearly identical); the covariances start at the data covariance (hmmlearn's ``"c"`` init).
- **Restarts**: ``n_restarts`` seeded starts per state count, each run for ``probe_iter``
  EM iterations; the one with the best log-likelihood then runs to convergence (the "short
  runs" strategy of Biernacki, Celeux & Govaert 2003: EM's ranking of starts is settled after a
  few iterations, and continuing every start would double the cost of the sweep).
- **Covariance floor** (``floor_mode``): hmmlearn's ``min_covar`` only acts at
  initialisation. ``"clip"`` (default): after hmmlearn's M-step (no prior) every state
  covariance's eigenvalues are raised to ``floor`` (:class:`FlooredGaussianHMM`). That is the
  exact M-step under the constraint ``Sigma_k >= floor I``: the Gaussian log-likelihood
  ``-N_k/2 (log|Sigma| + tr(Sigma^-1 S_k / N_k))`` separates over the eigenvalues of ``S_k`` and
  each is maximised at ``max(s_i, floor)``, so EM still never decreases the likelihood, and
  every state, however few samples it holds, is floored by the same ``floor``.
  ``"prior"``: the inverse-Wishart prior of hmmlearn's M-step, ``Sigma_k = (Psi + S_k) /
  (w - D + N_k)`` with ``S_k`` the state's scatter and ``N_k`` its occupancy; we set
  ``w - D = eps * T`` (T samples in all) and ``Psi = T * floor * (1 + eps) * I``, so every
  eigenvalue is at least ``floor`` whatever the data (``N_k <= T``), but a state holding a
  fraction ``f_k`` of the samples is widened by about ``floor / f_k``: ten times the floor for
  a tenth of the data, which blurs the small states of a large model and adds an occupancy
  term to the likelihood that BIC then compares. ``floor`` is in the units of the
  (standardised) data: 1e-3 means no state is narrower than ~3 % of a variable's spread.
  Without a floor a state that captures a stretch of identical samples (an arm at rest
  commands exactly zero velocity) collapses and its likelihood diverges.
- **Convergence check**: hmmlearn's ``monitor_.converged`` is also true when ``n_iter`` is
  reached, so we test the last log-likelihood gain against ``tol`` ourselves
  (``converged``) and report models that merely hit ``n_iter``. ``tol`` is per sample.
- **BIC**: hmmlearn's ``bic()``, ``-2 log L + p log T``, with ``p`` counted by hmmlearn for full
  covariances as ``(N - 1) + N (N - 1) + N D + N D (D + 1) / 2`` (start, transitions, means,
  covariances): the right count of free parameters (:func:`n_free_parameters`).
- **BIC with an effective sample size** (``criterion="bic-ess"``): ``-2 log L / tau + p log(T /
  tau)``. BIC's ``log T`` and its likelihood both count samples as independent; 50 Hz samples
  of a smooth demonstration are not (an integrated autocorrelation time ``tau`` of 20-30
  ticks), so a T-sample likelihood holds the evidence of about ``T / tau`` independent ones and
  plain BIC keeps adding states that model the within-state correlation. ``tau``
  (:func:`integrated_time`) is Sokal's integrated autocorrelation time, ``1 + 2 sum_k rho_k``
  summed up to his automatic window (the smallest ``M >= c tau(M)``, ``c = 5``, as emcee's
  ``integrated_time``), with ``rho_k`` the autocorrelation pooled over the demonstrations:
  each one's autocovariance (FFT, its own mean removed), summed over demonstrations and
  normalised by the pooled lag-0 sum, so every sample counts once and no pair straddles two
  demonstrations. Removing each demonstration's mean biases the estimate low by about ``(2M +
  1) / n`` of itself (``n`` ticks per demonstration, ``M`` the window; the mean-removed
  autocovariances sum to zero over all lags): 4 % for ``tau`` 19 and ``n`` 5000, but no longer
  small when demonstrations are only a few windows long (ball-in-box: ``tau`` 27, windows of
  135 ticks, demonstrations of 100-260), where ``tau`` is a lower bound and the correction
  weaker than the truth's. One ``tau`` for all columns: the largest of the columns' values
  (:func:`sample_tau`). The states plain BIC adds beyond the truth follow slow excursions
  within a state, so their evidence is most overcounted in the slowest column, and a
  correction that holds there holds for the others; a median would depend on how many
  uninformative columns the data happen to have (a white-noise column has ``tau`` 1, a joint
  velocity carrying only the teacher's 8-12 Hz tremor has ``tau`` below 1, and a ball-in-box
  joint set has six outputs to two or three inputs) and turn the correction off as they
  outnumber the rest. Its risk, a column that never decorrelates within a demonstration
  setting ``T_eff`` alone, is visible in ``BICResult.tau_columns``. Columns constant within
  every demonstration (a parametric HMM's ``theta``) have no ``tau`` and are
  left out. ``tau`` below 1 (negative correlation, or the estimate's noise on independent
  samples) is taken as 1, which gives plain BIC exactly: the correction only removes
  overcounted evidence. Both criteria are always computed (:class:`BICResult`); the config's
  ``criterion`` says which one picks the model.

- **Parametric HMM** (``HMMConfig.parameters``; Wilson & Bobick's linear PHMM, the paper's
  section 7 "parametric Hidden Markov models" for the initial wrench as "a parameter of the
  skill"): a few columns ``theta`` (constant within a demonstration) are not emitted by the
  states but condition them: ``p(z | state i, theta) = N(z; W_i theta + b_i, Sigma_i)``. An
  ordinary HMM of ``[theta, z]`` rewards a state for holding a single value of ``theta`` (its
  ``theta`` variance shrinks to the floor), so with four fill levels it gives each level states
  of its own, fitted to that level's drinks alone; the parametric one shares states between
  levels and moves their means with ``theta``. It is stored as an ordinary joint Gaussian per
  state whose ``theta`` marginal is the same for every state (the data's mean and covariance of
  ``theta``): ``mu_z = W_i m + b_i``, ``Sigma_z theta = W_i S``, ``Sigma_zz = Sigma_i + W_i S
  W_i'``. The joint density is then ``N(theta; m, S) p(z | i, theta)``, whose first factor is
  the same for every state, so hmmlearn's own forward-backward gives the PHMM's posteriors, the
  policy's GMRa forward variable (normalised per tick) is the PHMM's, and GMR's conditional
  mean is the PHMM's regression; the policy file is unchanged. The M-step is hmmlearn's
  unconstrained one (the state's weighted joint moments) followed by their conditional on
  ``theta``: ``W_i = S_z theta (S_theta theta + floor I)^-1`` (the weighted least-squares
  regression; the ridge of one floor keeps a state that holds a single ``theta`` at ``W = 0``)
  and ``Sigma_i`` the residual scatter, eigenvalues clipped to the floor. BIC counts ``W_i,
  b_i, Sigma_i`` per state, not a ``theta`` marginal per state.

Restarts and state counts run in parallel with joblib (``n_jobs``), the largest models first.
Multiple demonstrations go in as ``X`` plus ``lengths`` (hmmlearn's convention). Never imported
by the real-time path.

- **Speed** (``HMMConfig.estep``, :class:`FastGaussianHMM`, the base of the floored and
  parametric classes). hmmlearn's log-space forward-backward spends most of an EM iteration in
  ``exp``/``log``; its densities factor every state's covariance once per demonstration; its
  scatter is a three-operand ``einsum``. The ``"fast"`` E-step (the default) runs hmmlearn's
  scaled forward-backward (``implementation="scaling"``) on emissions divided by their largest
  state at each sample, ``b_t(i) / max_j b_t(j)``: a constant per sample, which leaves the
  posteriors and the transition counts unchanged and adds ``sum_t log max_j b_t(j)`` to the
  log-likelihood, and keeps the pass from underflowing on samples far from every state (an
  iteration whose scaled pass still underflows, a zero transition into the only state that
  explains a sample, is done in log space); the states' Cholesky factors once per iteration
  and every state's densities in one batched product; the scatter ``sum_t gamma_t(i) x_t
  x_t^T`` as one batched matrix product. Same EM, other rounding: on the 40-demonstration
  benchmark set the sweep's iterations, the chosen state count and the inputs are the same,
  the policy's states agree to 2e-13, and the sweep takes a sixth of the CPU time
  (docs/benchmarks.md, "learn"; ``tests/test_hmm_estep.py`` against hmmlearn's E-step and
  scipy's densities). ``estep="hmmlearn"`` is hmmlearn's own, unchanged. Warm starts: the kept
  short run is continued where it stopped; a state count is not started from the fit of
  another (that finds another local optimum, so another result).
"""

from __future__ import annotations

import contextlib
import logging
import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from .errors import ConfigError, DataError, ModelError
from .mi import check_samples

FLOOR_MODES = ("clip", "prior")
CRITERIA = ("bic", "bic-ess")
ESTEPS = ("fast", "hmmlearn")
SOKAL_C = 5.0  # Sokal's window constant (his notes suggest 4-10; emcee's default)


@dataclass(frozen=True)
class HMMConfig:
    """``n_restarts``: EM starts per state count (different seeds); each runs ``probe_iter``
    iterations and only the best continues (one start runs to convergence directly).
    ``n_iter``: EM iteration cap (in all). ``tol``: convergence threshold on the log-likelihood gain per
    iteration, in nats per sample. ``covar_floor``: smallest eigenvalue of any state covariance
    (data units; the data are standardised). ``floor_mode``: ``"clip"`` (eigenvalues raised
    to the floor after each M-step) or ``"prior"`` (the inverse-Wishart prior). ``floor_weight``:
    eps, the prior's weight as a fraction of all samples (``"prior"`` only). ``n_jobs``: parallel
    fits (joblib; 1 = in this process). ``parameters``: columns of the data that are parameters of
    the skill, constant within a demonstration (pouring's ``Fz@start``); when given, the HMM is
    parametric (module docstring): every state's other columns are a linear function of them.
    ``()``: an ordinary HMM of every column. ``criterion``: what :func:`select_by_bic` picks the
    state count by, ``"bic"`` (``-2 log L + p log T``) or ``"bic-ess"`` (``-2 log L / tau + p
    log(T / tau)``, the demonstrations' autocorrelation time ``tau``; module docstring).
    ``estep``: how EM's E-step is computed. ``"fast"`` (default): the scaled forward-backward
    on emissions shifted by their largest state per sample, all states' densities from one
    Cholesky factor each per iteration, the scatter as one batched product (a log-space pass
    for an iteration whose scaled pass underflows); ``"hmmlearn"``: hmmlearn's own log-space
    E-step, the reference. The two agree to rounding (module docstring, "Speed")."""

    n_restarts: int = 2
    probe_iter: int = 10
    n_iter: int = 100
    tol: float = 1e-4
    covar_floor: float = 1e-3
    floor_weight: float = 0.01
    n_jobs: int = 1
    floor_mode: str = "clip"
    parameters: tuple = ()
    criterion: str = "bic"
    estep: str = "fast"

    def __post_init__(self):
        for name in ("n_restarts", "probe_iter", "n_iter", "n_jobs"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or v < 1:
                raise ConfigError(f"{name} must be a positive integer, got {v!r}")
        if not (self.tol > 0):
            raise ConfigError(f"tol must be > 0 nats per sample, got {self.tol!r}")
        if not (self.covar_floor >= 0):
            raise ConfigError(f"covar_floor must be >= 0, got {self.covar_floor!r}")
        if not (self.floor_weight > 0):
            raise ConfigError(f"floor_weight must be > 0, got {self.floor_weight!r}")
        if self.floor_mode not in FLOOR_MODES:
            raise ConfigError(f"floor_mode must be {' or '.join(FLOOR_MODES)}, got {self.floor_mode!r}")
        p = self.parameters
        if not (isinstance(p, (tuple, list)) and all(isinstance(i, (int, np.integer)) and i >= 0 for i in p)
                and len(set(p)) == len(p)):
            raise ConfigError(f"parameters must be distinct column indices >= 0, got {p!r}")
        if p and self.floor_mode != "clip":
            raise ConfigError("a parametric HMM (parameters) takes floor_mode 'clip'")
        if self.criterion not in CRITERIA:
            raise ConfigError(f"criterion must be {' or '.join(CRITERIA)}, got {self.criterion!r}")
        if self.estep not in ESTEPS:
            raise ConfigError(f"estep must be {' or '.join(ESTEPS)}, got {self.estep!r}")


@dataclass
class HMMFit:
    """One fitted model. ``model``: the hmmlearn GaussianHMM; ``log_likelihood``: log p(X);
    ``converged``: the last EM gain was below tol (False: stopped at n_iter);
    ``restarts``: (seed, log-likelihood after the short run, None if it failed) of every start;
    ``history``: log-likelihood per EM iteration of the kept run; ``fit_s`` / ``cpu_s``: wall
    and CPU seconds of all its runs."""

    n_states: int
    model: object
    log_likelihood: float
    bic: float
    n_params: int
    converged: bool
    n_iter: int
    seed: int
    history: list[float]
    restarts: list[tuple] = field(default_factory=list)
    fit_s: float = 0.0
    cpu_s: float = 0.0

    def params(self) -> dict:
        """startprob (N,), transmat (N, N), means (N, D), covars (N, D, D) as arrays."""
        m = self.model
        return {"startprob": np.array(m.startprob_), "transmat": np.array(m.transmat_),
                "means": np.array(m.means_), "covars": np.array(m.covars_)}


@dataclass
class BICResult:
    """The sweep: ``states`` tried, their plain ``bic`` (``-2 log L + p log T``), ``bic_ess``
    (``-2 log L / tau + p log(T / tau)``) and ``log_likelihood``, every ``fits`` entry, and the
    ``best`` by ``criterion`` (``"bic"`` or ``"bic-ess"``). ``tau``: the integrated
    autocorrelation time used (ticks, at least 1; :func:`sample_tau`), ``tau_columns`` the
    value of each column (NaN: constant within every demonstration), ``n_samples`` T and
    ``n_eff`` T / tau."""

    states: list[int]
    bic: np.ndarray
    log_likelihood: np.ndarray
    n_params: list[int]
    fits: list[HMMFit]
    best: HMMFit
    bic_ess: np.ndarray
    tau: float
    tau_columns: np.ndarray
    n_samples: int
    criterion: str
    skipped: tuple = ()  # state counts asked for that the data cannot support (skip_unsupported)

    @property
    def n_eff(self) -> float:
        return self.n_samples / self.tau

    @property
    def choices(self) -> dict:
        """The state count each criterion picks: ``{"bic": N, "bic-ess": N}``."""
        return {"bic": self.states[int(np.argmin(self.bic))], "bic-ess": self.states[int(np.argmin(self.bic_ess))]}

    @property
    def runner_up(self) -> dict | None:
        """The criterion's second choice and how far behind it is: ``{"states": N, "margin": d}``
        (d >= 0, in the criterion's units), None with one size tried."""
        return runner_up(self.states, self.bic_ess if self.criterion == "bic-ess" else self.bic)

    @property
    def not_converged(self) -> list[int]:
        return [f.n_states for f in self.fits if not f.converged]

    def to_dict(self) -> dict:
        return {"states": self.states, "bic": self.bic.tolist(), "log_likelihood": self.log_likelihood.tolist(),
                "n_params": self.n_params, "best": self.best.n_states,
                "converged": [f.converged for f in self.fits], "n_iter": [f.n_iter for f in self.fits],
                "criterion": self.criterion, "bic_ess": self.bic_ess.tolist(), "tau": self.tau,
                "tau_columns": [None if np.isnan(t) else float(t) for t in self.tau_columns],
                "n_samples": self.n_samples, "n_eff": self.n_eff, "choices": self.choices,
                "runner_up": self.runner_up}


def runner_up(states, values) -> dict | None:
    """The size with the second lowest of ``values`` and its margin over the lowest (a close one
    says the choice sits on a boundary; docs/learning.md), None with fewer than two."""
    if len(states) < 2:
        return None
    v = np.asarray(values, dtype=float)
    order = np.argsort(v, kind="stable")
    return {"states": int(states[order[1]]), "margin": round(float(v[order[1]] - v[order[0]]), 2)}


def n_free_parameters(n_states: int, n_features: int) -> int:
    """Free parameters of an N-state full-covariance Gaussian HMM in D dimensions."""
    n, d = n_states, n_features
    return (n - 1) + n * (n - 1) + n * d + n * d * (d + 1) // 2


def check_lengths(X: np.ndarray, lengths) -> np.ndarray:
    """``lengths`` (M,) positive ints summing to len(X); None means one sequence."""
    if lengths is None:
        return np.array([len(X)])
    lengths = np.asarray(lengths)
    if lengths.ndim != 1 or lengths.size == 0 or not np.issubdtype(lengths.dtype, np.integer):
        raise DataError(f"lengths must be a 1-D array of integers, got {lengths!r}")
    if np.any(lengths < 1) or lengths.sum() != len(X):
        raise DataError(f"lengths must be positive and sum to the {len(X)} samples, got sum {lengths.sum()}")
    return lengths


def fit_hmm(X: np.ndarray, lengths, n_states: int, config: HMMConfig = HMMConfig(), seed: int = 0) -> HMMFit:
    """Fit an ``n_states`` HMM to ``X`` (T, D): ``config.n_restarts`` short runs, the best continued."""
    return _sweep(X, lengths, [n_states], config, seed, None)[0]


def supported_states(n_samples: int, n_features: int, states) -> list[int]:
    """The counts of ``states`` that ``n_samples`` samples of ``n_features`` columns support:
    at least two samples per free parameter, the check every fit makes."""
    return [int(n) for n in states if n_samples >= 2 * n_free_parameters(int(n), n_features)]


def select_by_bic(X: np.ndarray, lengths, states=range(2, 11), config: HMMConfig = HMMConfig(),
                  seed: int = 0, progress=None, skip_unsupported: bool = False) -> BICResult:
    """Fit every state count in ``states`` and keep the one of lowest ``config.criterion``
    (paper Fig. 14); both criteria are reported (:class:`BICResult`).

    ``progress(done, total, n_states)`` is called after each EM run finishes.
    ``skip_unsupported``: sweep only the counts the data supports (:func:`supported_states`),
    the others listed in ``BICResult.skipped``; without it, or when it supports none, a count
    too large is a DataError.
    """
    states = sorted({int(n) for n in states})
    if not states or states[0] < 1:
        raise ConfigError(f"state counts must be positive integers, got {states}")
    skipped = ()
    if skip_unsupported:
        T, D = np.shape(X)
        kept = supported_states(T, D, states)
        if kept:
            skipped, states = tuple(n for n in states if n not in kept), kept
    tau_columns = integrated_time(X, lengths)
    tau = sample_tau(tau_columns)
    fits = _sweep(X, lengths, states, config, seed, progress)
    T = len(X)
    bic = np.array([f.bic for f in fits])
    bic_ess = np.array([information_criterion(f.log_likelihood, f.n_params, T, tau) for f in fits])
    best = fits[int(np.argmin(bic_ess if config.criterion == "bic-ess" else bic))]
    return BICResult(states, bic, np.array([f.log_likelihood for f in fits]),
                     [f.n_params for f in fits], fits, best, bic_ess, tau, tau_columns, T, config.criterion, skipped)


def warm_fit(X: np.ndarray, lengths, params: dict, config: HMMConfig = HMMConfig(), n_iter: int = 10,
             seed: int = 0) -> HMMFit:
    """EM on ``X`` (T, D) from a fitted model's ``params`` (startprob, transmat, means, covars:
    :meth:`HMMFit.params`), with ``config``'s floor, for at most ``n_iter`` iterations: the
    same states refined on more data (a teaching session's corrections), not a new sweep.
    Raises ModelError when EM fails or ends degenerate."""
    X = check_samples(X, "X")
    lengths = check_lengths(X, lengths)
    means = np.asarray(params["means"], dtype=float)
    n, D = means.shape
    if X.shape[1] != D:
        raise DataError(f"the model has {D} columns, the data {X.shape[1]}")
    model = _new_model(n, len(X), D, config, seed, X)
    model.init_params = ""
    model.startprob_ = np.asarray(params["startprob"], dtype=float)
    model.transmat_ = np.asarray(params["transmat"], dtype=float)
    model.means_ = means
    model.covars_ = np.asarray(params["covars"], dtype=float)
    run = _em(X, lengths, _Run(n, seed), model, n_iter)
    if not run.ok:
        raise ModelError(f"the warm-started {n}-state HMM failed: {run.error}")
    ll = float(run.model.score(X, lengths))
    p = n_free_parameters(n, D)
    return HMMFit(n, run.model, ll, information_criterion(ll, p, len(X)), p, run.converged, run.iters, seed,
                  run.history, fit_s=run.wall_s, cpu_s=run.cpu_s)


def information_criterion(log_likelihood: float, n_params: int, n_samples: int, tau: float = 1.0) -> float:
    """``-2 log L / tau + p log(T / tau)``: BIC of ``T / tau`` effective samples; ``tau = 1``
    gives plain BIC, ``-2 log L + p log T``, to the last bit."""
    return -2.0 * log_likelihood / tau + n_params * np.log(n_samples / tau)


def integrated_time(X: np.ndarray, lengths=None, c: float = SOKAL_C) -> np.ndarray:
    """Integrated autocorrelation time (ticks) of every column of ``X`` (T, D), pooled over
    the sequences ``lengths`` (module docstring): ``1 + 2 sum_{k=1..M} rho_k``, ``M`` Sokal's
    automatic window, the smallest lag with ``M >= c tau(M)``. Returns (D,); NaN for a column
    that is constant within every sequence. An AR(1) process of coefficient ``a`` has
    ``(1 + a) / (1 - a)``, independent samples 1 (``tests/test_bic.py``)."""
    from scipy.signal import fftconvolve

    X = check_samples(X, "X")
    lengths = check_lengths(X, lengths)
    acov = np.zeros((int(lengths.max()), X.shape[1]))
    for seq in np.split(X, np.cumsum(lengths)[:-1]):
        y = seq - seq.mean(axis=0)
        n = len(y)
        # sum_t y[t] y[t + k] for k = 0..n-1: y convolved with itself reversed, from lag 0 on
        acov[:n] += fftconvolve(y, y[::-1], mode="full", axes=0)[n - 1:]
    tau = np.full(X.shape[1], np.nan)
    varies = acov[0] > 1e-12 * (X ** 2).sum(axis=0)  # not rounding error of a per-sequence constant
    rho = acov[:, varies] / acov[0, varies]
    taus = 2.0 * np.cumsum(rho, axis=0) - 1.0  # tau(M) for M = 0, 1, ...
    short = np.arange(len(taus))[:, None] < c * taus
    window = np.where(short.all(axis=0), len(taus) - 1, np.argmin(short, axis=0))
    tau[varies] = taus[window, np.arange(taus.shape[1])]
    return tau


def sample_tau(tau_columns: np.ndarray) -> float:
    """One autocorrelation time for the joint samples: the largest over the columns that vary
    within a sequence, at least 1 (module docstring)."""
    finite = np.asarray(tau_columns, float)
    finite = finite[np.isfinite(finite)]
    if finite.size == 0:
        raise DataError("no column varies within a demonstration: nothing to estimate an autocorrelation time from")
    return max(1.0, float(finite.max()))


def make_prior(n_states: int, n_features: int, n_samples: int, config: HMMConfig) -> tuple[np.ndarray, float]:
    """(covars_prior (N, D, D), covars_weight) that give hmmlearn's M-step the floor above."""
    eps = config.floor_weight
    psi = n_samples * config.covar_floor * (1.0 + eps) * np.eye(n_features)
    return np.broadcast_to(psi, (n_states, n_features, n_features)).copy(), eps * n_samples + n_features


@dataclass
class _Run:
    n_states: int
    seed: int
    model: object = None
    error: str = ""
    history: list = field(default_factory=list)
    iters: int = 0
    probe_ll: float | None = None  # log-likelihood when the short run ended
    wall_s: float = 0.0
    cpu_s: float = 0.0

    @property
    def ok(self) -> bool:
        return self.model is not None

    @property
    def converged(self) -> bool:
        h = self.history
        return len(h) >= 2 and (h[-1] - h[-2]) < self.model.monitor_.tol


def _sweep(X, lengths, states, config: HMMConfig, seed: int, progress) -> list[HMMFit]:
    """Short runs for every (state count, restart) pair, then the best run of each state count
    continued to convergence; both stages in parallel when ``config.n_jobs > 1``."""
    X = check_samples(X, "X")
    lengths = check_lengths(X, lengths)
    for n in states:
        _check_size(X, n)
    probe = config.n_iter if config.n_restarts == 1 else min(config.probe_iter, config.n_iter)
    starts = [_Run(n, s) for n in states for s in _restart_seeds(seed, n, config)]
    total = len(starts) + (len(states) if config.n_restarts > 1 else 0)
    tick = _Ticker(progress, total)
    starts = _map(_start, [(X, lengths, r, config, probe) for r in starts], config.n_jobs, tick)
    best = [_pick(n, [r for r in starts if r.n_states == n]) for n in states]
    if config.n_restarts > 1:
        best = _map(_finish, [(X, lengths, r, config) for r in best], config.n_jobs, tick)
    fits = []
    for n, run in zip(states, best):
        if not run.ok:
            raise ModelError(f"every EM run for {n} states failed ({run.error}); raise covar_floor or use fewer states")
        # the kept run as finished (a worker returns a copy of it), its other restarts as probed
        group = [run if r.seed == run.seed else r for r in starts if r.n_states == n]
        fits.append(_to_fit(X, lengths, run, group))
    return fits


def clip_eigenvalues(covars: np.ndarray, floor: float) -> np.ndarray:
    """(N, D, D) symmetric matrices with every eigenvalue raised to at least ``floor``."""
    w, V = np.linalg.eigh(covars)
    return np.einsum("nij,nj,nkj->nik", V, np.maximum(w, floor), V)


def gaussian_factors(covars: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, D, D) covariances -> (N, D, D) inverse lower Cholesky factors ``L^-1`` and (N,)
    ``log det``; ``numpy.linalg.LinAlgError`` when one is not positive definite."""
    L = np.linalg.cholesky(covars)
    return np.linalg.inv(L), 2.0 * np.log(np.diagonal(L, axis1=1, axis2=2)).sum(axis=1)


def log_gaussian_densities(X: np.ndarray, means: np.ndarray, factors) -> np.ndarray:
    """(T, N) ``log N(x_t; mu_i, Sigma_i)`` of ``X`` (T, D) under ``means`` (N, D), with
    ``factors`` from :func:`gaussian_factors` (every state in one batched product)."""
    inv_L, log_det = factors
    sol = np.matmul(X[None, :, :] - means[:, None, :], inv_L.transpose(0, 2, 1))  # rows L^-1 (x - mu)
    maha = np.einsum("ntd,ntd->tn", sol, sol)
    return -0.5 * (maha + (X.shape[1] * np.log(2.0 * np.pi) + log_det))


def _fast_class():
    """:class:`FastGaussianHMM`, created on first use (hmmlearn is imported only then)."""
    global _FAST
    if _FAST is None:
        from hmmlearn import _hmmc, _utils
        from hmmlearn._emissions import BaseGaussianHMM
        from hmmlearn.hmm import GaussianHMM

        class FastGaussianHMM(GaussianHMM):
            """hmmlearn's full-covariance GaussianHMM with the E-step of ``HMMConfig.estep``
            (``estep = "fast"``: module docstring, "Speed"; else hmmlearn's own, unchanged)."""

            estep = "hmmlearn"
            _factors = None  # the states' Cholesky factors while an E-step runs

            def _do_estep(self, X, lengths):
                if self.estep != "fast":
                    return super()._do_estep(X, lengths)
                try:
                    self._factors = gaussian_factors(self._covars_)
                except np.linalg.LinAlgError:
                    self._factors = None  # hmmlearn's density below: its own fallback and error
                try:
                    return super()._do_estep(X, lengths)
                except ValueError:  # the scaled pass underflowed: this iteration in log space
                    return self._in_log_space(super()._do_estep, X, lengths)
                finally:
                    self._factors = None

            def _score(self, X, lengths=None, *, compute_posteriors):
                if self.estep != "fast":
                    return super()._score(X, lengths, compute_posteriors=compute_posteriors)
                try:
                    return super()._score(X, lengths, compute_posteriors=compute_posteriors)
                except ValueError:
                    return self._in_log_space(super()._score, X, lengths, compute_posteriors=compute_posteriors)

            def _in_log_space(self, fn, *args, **kwargs):
                self.implementation = "log"
                try:
                    return fn(*args, **kwargs)
                finally:
                    self.implementation = "scaling"

            def _compute_log_likelihood(self, X):
                if self.estep != "fast":
                    return super()._compute_log_likelihood(X)
                factors = self._factors
                if factors is None:
                    try:
                        factors = gaussian_factors(self._covars_)
                    except np.linalg.LinAlgError:
                        return super()._compute_log_likelihood(X)
                return log_gaussian_densities(X, self.means_, factors)

            def _shifted_likelihood(self, X):
                """exp(log b - its largest state) per sample, and the sum of the shifts: the
                scaled pass's posteriors do not change, its log-likelihood gains the sum."""
                log_b = self._compute_log_likelihood(X)
                shift = log_b.max(axis=1, keepdims=True)
                return np.exp(log_b - shift), float(shift.sum())

            def _fit_scaling(self, X):
                if self.estep != "fast":
                    return super()._fit_scaling(X)
                b, shift = self._shifted_likelihood(X)
                log_prob, fwd, scale = _hmmc.forward_scaling(self.startprob_, self.transmat_, b)
                bwd = _hmmc.backward_scaling(self.startprob_, self.transmat_, b, scale)
                return b, log_prob + shift, self._compute_posteriors_scaling(fwd, bwd), fwd, bwd

            def _score_scaling(self, X, lengths=None, *, compute_posteriors):
                if self.estep != "fast":
                    return super()._score_scaling(X, lengths, compute_posteriors=compute_posteriors)
                log_prob, post = 0.0, [np.empty((0, self.n_components))]
                for sub in _utils.split_X_lengths(X, lengths):
                    b, shift = self._shifted_likelihood(sub)
                    lp, fwd, scale = _hmmc.forward_scaling(self.startprob_, self.transmat_, b)
                    log_prob += lp + shift
                    if compute_posteriors:
                        bwd = _hmmc.backward_scaling(self.startprob_, self.transmat_, b, scale)
                        post.append(self._compute_posteriors_scaling(fwd, bwd))
                return log_prob, np.concatenate(post)

            def _accumulate_sufficient_statistics(self, stats, X, lattice, posteriors, fwdlattice, bwdlattice):
                if self.estep != "fast":
                    return super()._accumulate_sufficient_statistics(stats, X, lattice, posteriors, fwdlattice,
                                                                     bwdlattice)
                # start and transitions as hmmlearn's base does them; the Gaussian moments here
                super(BaseGaussianHMM, self)._accumulate_sufficient_statistics(
                    stats, X, lattice, posteriors, fwdlattice, bwdlattice)
                if self._needs_sufficient_statistics_for_mean():
                    stats["post"] += posteriors.sum(axis=0)
                    stats["obs"] += posteriors.T @ X
                if self._needs_sufficient_statistics_for_covars():
                    # sum_t gamma_t(i) x_t x_t^T for every i: one batched product, not einsum's loop
                    stats["obs*obs.T"] += np.matmul(posteriors.T[:, None, :] * X.T[None], X)

        FastGaussianHMM.__module__, FastGaussianHMM.__qualname__ = __name__, "FastGaussianHMM"
        _FAST = FastGaussianHMM
    return _FAST


def _floored_class():
    """:class:`FlooredGaussianHMM`, created on first use (hmmlearn is imported only then)."""
    global _FLOORED
    if _FLOORED is None:

        class FlooredGaussianHMM(_fast_class()):
            """hmmlearn's GaussianHMM whose M-step raises every state covariance's
            eigenvalues to ``covar_floor`` (the constrained maximiser; module docstring)."""

            covar_floor = 0.0

            def _do_mstep(self, stats):
                means, covars = self.means_.copy(), self._covars_.copy()
                super()._do_mstep(stats)
                # without a prior a state no sample visits would get 0/0: it keeps its Gaussian
                empty = stats["post"] < 1e-12
                self.means_[empty], self._covars_[empty] = means[empty], covars[empty]
                if "c" in self.params:
                    self._constrain()

            def _constrain(self):
                """The constraint on the M-step's states: every eigenvalue at least the floor."""
                if self.covar_floor > 0:
                    self._covars_ = clip_eigenvalues(self._covars_, self.covar_floor)

        FlooredGaussianHMM.__module__, FlooredGaussianHMM.__qualname__ = __name__, "FlooredGaussianHMM"
        _FLOORED = FlooredGaussianHMM
    return _FLOORED


_FAST = None
_FLOORED = None
_PARAMETRIC = None


def parametric_states(means: np.ndarray, covars: np.ndarray, idx, theta_mean: np.ndarray,
                      theta_cov: np.ndarray, floor: float) -> tuple[np.ndarray, np.ndarray]:
    """Joint Gaussians (N, D), (N, D, D) -> the parametric states of the same moments: each
    state's other columns regressed on the ``idx`` columns (ridge ``floor``), the residual
    covariance clipped to ``floor``, and the ``idx`` marginal replaced by ``theta_mean``,
    ``theta_cov`` (module docstring)."""
    idx = np.asarray(idx, dtype=int)
    z = np.setdiff1d(np.arange(means.shape[1]), idx)
    m, S = np.asarray(theta_mean, float), np.asarray(theta_cov, float)
    out_m, out_c = means.copy(), covars.copy()
    for i in range(len(means)):
        C = covars[i]
        A = C[np.ix_(idx, idx)] + floor * np.eye(len(idx))
        W = np.linalg.solve(A, C[np.ix_(idx, z)]).T  # (Dz, P)
        resid = C[np.ix_(z, z)] - W @ C[np.ix_(idx, z)]
        resid = clip_eigenvalues(((resid + resid.T) / 2)[None], floor)[0] if floor > 0 else (resid + resid.T) / 2
        b = means[i, z] - W @ means[i, idx]
        out_m[i, idx], out_m[i, z] = m, W @ m + b
        out_c[i][np.ix_(idx, idx)] = S
        out_c[i][np.ix_(z, idx)] = W @ S
        out_c[i][np.ix_(idx, z)] = (W @ S).T
        out_c[i][np.ix_(z, z)] = resid + W @ S @ W.T
    return out_m, out_c


def _parametric_class():
    """:class:`ParametricGaussianHMM`, created on first use."""
    global _PARAMETRIC
    if _PARAMETRIC is None:

        class ParametricGaussianHMM(_floored_class()):
            """A linear parametric HMM (module docstring) in hmmlearn's GaussianHMM: columns
            ``parameters`` condition the states instead of being emitted by them. The floored
            M-step's weighted joint moments (no prior) become the parametric states."""

            parameters = ()
            theta_mean = theta_cov = None

            def _constrain(self):
                self.means_, self._covars_ = parametric_states(
                    self.means_, self._covars_, self.parameters, self.theta_mean, self.theta_cov, self.covar_floor)

            def _get_n_fit_scalars_per_param(self):
                n = super()._get_n_fit_scalars_per_param()
                nc, P = self.n_components, len(self.parameters)
                n["m"] -= nc * P  # no theta mean or variance per state: one shared, from the data
                n["c"] -= nc * P * (P + 1) // 2
                return n

        ParametricGaussianHMM.__module__, ParametricGaussianHMM.__qualname__ = __name__, "ParametricGaussianHMM"
        _PARAMETRIC = ParametricGaussianHMM
    return _PARAMETRIC


def __getattr__(name):  # pickling (joblib workers) finds the class by name
    if name == "FastGaussianHMM":
        return _fast_class()
    if name == "FlooredGaussianHMM":
        return _floored_class()
    if name == "ParametricGaussianHMM":
        return _parametric_class()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _new_model(n_states, T, D, config: HMMConfig, seed: int, X=None):
    fast = config.estep == "fast"
    common = dict(covariance_type="full", tol=config.tol * T, init_params="c", params="stmc", random_state=seed,
                  implementation="scaling" if fast else "log")
    if config.floor_mode == "prior":
        prior, weight = make_prior(n_states, D, T, config)
        model = _fast_class()(n_states, covars_prior=prior, covars_weight=weight, **common)
        model.estep = config.estep
        return model
    # no prior at all (hmmlearn's default adds 0.01 I to every scatter)
    if config.parameters:
        if X is None or max(config.parameters) >= D:
            raise ConfigError(f"parameters {config.parameters} must be columns of the {D}-column data")
        model = _parametric_class()(n_states, covars_prior=0.0, covars_weight=0.0, **common)
        theta = X[:, list(config.parameters)]
        model.parameters = tuple(int(i) for i in config.parameters)
        model.theta_mean, model.theta_cov = theta.mean(axis=0), np.atleast_2d(np.cov(theta, rowvar=False))
    else:
        model = _floored_class()(n_states, covars_prior=0.0, covars_weight=0.0, **common)
    model.covar_floor, model.estep = config.covar_floor, config.estep
    return model


def _start(X, lengths, run: _Run, config: HMMConfig, n_iter: int) -> _Run:
    """Ergodic start, k-means means, then ``n_iter`` EM iterations."""
    from sklearn.cluster import KMeans

    model = _new_model(run.n_states, len(X), X.shape[1], config, run.seed, X)
    model.startprob_ = np.full(run.n_states, 1.0 / run.n_states)
    model.transmat_ = np.full((run.n_states, run.n_states), 1.0 / run.n_states)
    with _quiet_and_single_threaded():
        model.means_ = KMeans(run.n_states, n_init=1, random_state=run.seed).fit(X).cluster_centers_
    run = _em(X, lengths, run, model, n_iter)
    run.probe_ll = run.history[-1] if run.ok else None
    return run


def _finish(X, lengths, run: _Run, config: HMMConfig) -> _Run:
    """Continue a short run to convergence (or to ``n_iter`` iterations in all)."""
    if not run.ok or run.converged or run.iters >= config.n_iter:
        return run
    run.model.init_params = ""  # keep the parameters the short run reached
    return _em(X, lengths, run, run.model, config.n_iter - run.iters)


def _em(X, lengths, run: _Run, model, n_iter: int) -> _Run:
    t0, c0 = time.perf_counter(), time.process_time()
    model.n_iter = model.monitor_.n_iter = n_iter
    with _quiet_and_single_threaded():
        try:
            model.fit(X, lengths)
            run.history = run.history + list(model.monitor_.history)
            run.iters += int(model.monitor_.iter)
            run.model, run.error = model, _degenerate(model)
        except (ValueError, np.linalg.LinAlgError) as err:
            run.model, run.error = None, str(err)
    if run.error:
        run.model = None
    run.wall_s += time.perf_counter() - t0
    run.cpu_s += time.process_time() - c0
    return run


def _degenerate(model) -> str:
    eig = np.linalg.eigvalsh(model.covars_)
    # hmmlearn scores a singular state by silently adding min_covar: catch the collapse here.
    if not np.all(np.isfinite(eig)) or eig.min() <= 1e-12 * max(1.0, eig.max()):
        return "a state collapsed onto identical samples"
    return ""


def _pick(n_states: int, runs: list[_Run]) -> _Run:
    good = [r for r in runs if r.ok]
    if not good:
        return runs[0]
    return max(good, key=lambda r: r.probe_ll)


def _to_fit(X, lengths, run: _Run, group: list[_Run]) -> HMMFit:
    model = run.model
    with _quiet_and_single_threaded():
        ll = float(model.score(X, lengths))
    if not np.isfinite(ll):
        raise ModelError(f"the {run.n_states}-state model has a non-finite log-likelihood; raise covar_floor")
    # Equal to model.bic(X, lengths) (tests check it) without scoring the data a second time.
    n_params = sum(model._get_n_fit_scalars_per_param().values())  # noqa: SLF001 - hmmlearn's own count
    bic = information_criterion(ll, n_params, len(X))
    restarts = [(r.seed, r.probe_ll) for r in group]
    return HMMFit(run.n_states, model, ll, bic, n_params, run.converged, run.iters, run.seed, run.history,
                  restarts, sum(r.wall_s for r in group), sum(r.cpu_s for r in group))


def _restart_seeds(seed: int, n_states: int, config: HMMConfig) -> list[int]:
    ss = np.random.SeedSequence([int(seed), int(n_states)])
    return [int(s.generate_state(1)[0] & 0x7FFFFFFF) for s in ss.spawn(config.n_restarts)]


class _Ticker:
    def __init__(self, progress, total):
        self.progress, self.total, self.done = progress, total, 0

    def __call__(self, run: _Run) -> None:
        self.done += 1
        if self.progress:
            self.progress(self.done, self.total, run.n_states)


def _map(fn, arglist, n_jobs: int, tick) -> list:
    """fn(*args) for each args, in order; in joblib workers when n_jobs > 1 (largest models first)."""
    if n_jobs == 1 or len(arglist) == 1:
        out = []
        for args in arglist:
            out.append(fn(*args))
            tick(out[-1])
        return out
    from joblib import Parallel, delayed

    order = sorted(range(len(arglist)), key=lambda i: -arglist[i][2].n_states)
    out = [None] * len(arglist)
    par = Parallel(n_jobs=n_jobs, return_as="generator_unordered")
    for i, res in par(delayed(_indexed)(i, fn, arglist[i]) for i in order):
        out[i] = res
        tick(res)
    return out


def _indexed(i, fn, args):
    return i, fn(*args)


@contextlib.contextmanager
def _quiet_and_single_threaded():
    """hmmlearn logs a warning whenever the log-likelihood dips; with the covariance prior EM
    maximises the posterior, so small dips of the likelihood alone are expected. On 2 shared
    cores, multithreaded BLAS on these small matrices is several times slower than one thread."""
    from threadpoolctl import threadpool_limits

    log = logging.getLogger("hmmlearn.base")
    level = log.level
    log.setLevel(logging.ERROR)
    try:
        with threadpool_limits(1), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            yield
    finally:
        log.setLevel(level)


def _check_size(X: np.ndarray, n_states: int) -> None:
    if n_states < 1:
        raise ConfigError(f"number of states must be >= 1, got {n_states}")
    T, D = X.shape
    p = n_free_parameters(n_states, D)
    if T < 2 * p:
        raise DataError(f"{T} samples are too few for a {n_states}-state HMM in {D} dimensions "
                        f"({p} free parameters); record more demonstrations or use fewer states/inputs")
