"""HMM encoding of the demonstrations (paper section 4) and its size chosen by BIC (section 6.2).

hmmlearn's :class:`~hmmlearn.hmm.GaussianHMM` with full covariances does the Baum-Welch work;
this module decides how it is started, regularised, checked and compared:

- **Ergodic start** (as in the paper): uniform ``startprob_`` and ``transmat_`` before EM;
  the means start at k-means centres (one k-means run per restart, seeded, so restarts really
  start from different places; hmmlearn's own init runs 10 k-means and would make restarts
  nearly identical); the covariances start at the data covariance (hmmlearn's ``"c"`` init).
- **Restarts**: ``n_restarts`` seeds per state count; the best final log-likelihood is kept.
- **Covariance floor**: hmmlearn's ``min_covar`` only acts at initialisation. The lever is the
  inverse-Wishart prior of its M-step, ``Sigma_k = (Psi + S_k) / (w - D + N_k)`` with ``S_k``
  the state's scatter and ``N_k`` its occupancy. We set ``w - D = eps * T`` (T samples in all)
  and ``Psi = T * floor * (1 + eps) * I``, so every eigenvalue of every state covariance is at
  least ``floor`` whatever the data (``N_k <= T``), while a state holding a fraction ``f_k`` of
  the samples is widened by about ``floor / f_k`` only. ``floor`` is in the units of the
  (standardised) data: 1e-3 means no state is narrower than ~3 % of a variable's spread.
  Without it a state that captures a stretch of identical samples (an arm at rest commands
  exactly zero velocity) collapses and its likelihood diverges.
- **Convergence check**: hmmlearn's ``monitor_.converged`` is also true when ``n_iter`` is
  reached, so we test the last log-likelihood gain against ``tol`` ourselves
  (``converged``) and report models that merely hit ``n_iter``. ``tol`` is per sample.
- **BIC**: hmmlearn's ``bic()``, ``-2 log L + p log T``, with ``p`` counted by hmmlearn for full
  covariances as ``(N - 1) + N (N - 1) + N D + N D (D + 1) / 2`` (start, transitions, means,
  covariances): the right count of free parameters (:func:`n_free_parameters`).

Restarts and state counts run in parallel with joblib (``n_jobs``). Multiple demonstrations go
in as ``X`` plus ``lengths`` (hmmlearn's convention). Never imported by the real-time path.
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


@dataclass(frozen=True)
class HMMConfig:
    """``n_restarts``: EM runs per state count (different seeds), best kept.
    ``n_iter``: EM iteration cap. ``tol``: convergence threshold on the log-likelihood gain per
    iteration, in nats per sample. ``covar_floor``: smallest eigenvalue of any state covariance
    (data units; the data are standardised). ``floor_weight``: eps, the prior's weight as a
    fraction of all samples. ``n_jobs``: parallel fits (joblib; 1 = in this process)."""

    n_restarts: int = 2
    n_iter: int = 100
    tol: float = 1e-4
    covar_floor: float = 1e-3
    floor_weight: float = 0.01
    n_jobs: int = 1

    def __post_init__(self):
        for name in ("n_restarts", "n_iter", "n_jobs"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or v < 1:
                raise ConfigError(f"{name} must be a positive integer, got {v!r}")
        if not (self.tol > 0):
            raise ConfigError(f"tol must be > 0 nats per sample, got {self.tol!r}")
        if not (self.covar_floor >= 0):
            raise ConfigError(f"covar_floor must be >= 0, got {self.covar_floor!r}")
        if not (self.floor_weight > 0):
            raise ConfigError(f"floor_weight must be > 0, got {self.floor_weight!r}")


@dataclass
class HMMFit:
    """One fitted model. ``model``: the hmmlearn GaussianHMM; ``log_likelihood``: log p(X);
    ``converged``: the last EM gain was below tol (False: stopped at n_iter);
    ``restarts``: (seed, log_likelihood, converged, n_iter) of every run; ``history``: the
    log-likelihood per EM iteration of the kept run."""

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

    def params(self) -> dict:
        """startprob (N,), transmat (N, N), means (N, D), covars (N, D, D) as arrays."""
        m = self.model
        return {"startprob": np.array(m.startprob_), "transmat": np.array(m.transmat_),
                "means": np.array(m.means_), "covars": np.array(m.covars_)}


@dataclass
class BICResult:
    """The sweep: ``states`` tried, their ``bic`` and ``log_likelihood``, every ``fits``
    entry, and the ``best`` (lowest BIC)."""

    states: list[int]
    bic: np.ndarray
    log_likelihood: np.ndarray
    n_params: list[int]
    fits: list[HMMFit]
    best: HMMFit

    @property
    def not_converged(self) -> list[int]:
        return [f.n_states for f in self.fits if not f.converged]

    def to_dict(self) -> dict:
        return {"states": self.states, "bic": self.bic.tolist(), "log_likelihood": self.log_likelihood.tolist(),
                "n_params": self.n_params, "best": self.best.n_states,
                "converged": [f.converged for f in self.fits], "n_iter": [f.n_iter for f in self.fits],
                "fit_s": [round(f.fit_s, 3) for f in self.fits]}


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
    """Fit an ``n_states`` HMM to ``X`` (T, D) with ``config.n_restarts`` restarts; best kept."""
    X = check_samples(X, "X")
    lengths = check_lengths(X, lengths)
    _check_size(X, n_states)
    runs = [_fit_once(X, lengths, n_states, config, s) for s in _restart_seeds(seed, n_states, config)]
    return _best_of(runs, n_states, len(X))


def select_by_bic(X: np.ndarray, lengths, states=range(2, 11), config: HMMConfig = HMMConfig(),
                  seed: int = 0, progress=None) -> BICResult:
    """Fit every state count in ``states`` and keep the one of lowest BIC (paper Fig. 14).

    ``progress(done, total, n_states)`` is called after each EM run finishes.
    """
    X = check_samples(X, "X")
    lengths = check_lengths(X, lengths)
    states = sorted({int(n) for n in states})
    if not states or states[0] < 1:
        raise ConfigError(f"state counts must be positive integers, got {states}")
    for n in states:
        _check_size(X, n)
    jobs = [(n, s) for n in states for s in _restart_seeds(seed, n, config)]
    runs = _run_jobs(X, lengths, jobs, config, progress)
    fits = [_best_of([r for (n2, _), r in zip(jobs, runs) if n2 == n], n, len(X)) for n in states]
    bic = np.array([f.bic for f in fits])
    best = fits[int(np.argmin(bic))]
    return BICResult(states, bic, np.array([f.log_likelihood for f in fits]),
                     [f.n_params for f in fits], fits, best)


def make_prior(n_states: int, n_features: int, n_samples: int, config: HMMConfig) -> tuple[np.ndarray, float]:
    """(covars_prior (N, D, D), covars_weight) that give hmmlearn's M-step the floor above."""
    eps = config.floor_weight
    psi = n_samples * config.covar_floor * (1.0 + eps) * np.eye(n_features)
    return np.broadcast_to(psi, (n_states, n_features, n_features)).copy(), eps * n_samples + n_features


def _fit_once(X, lengths, n_states, config: HMMConfig, seed: int) -> tuple:
    from hmmlearn.hmm import GaussianHMM
    from sklearn.cluster import KMeans
    from threadpoolctl import threadpool_limits

    t0 = time.perf_counter()
    T, D = X.shape
    prior, weight = make_prior(n_states, D, T, config)
    model = GaussianHMM(n_states, covariance_type="full", covars_prior=prior, covars_weight=weight,
                        n_iter=config.n_iter, tol=config.tol * T, init_params="c", params="stmc",
                        random_state=seed, implementation="log")
    model.startprob_ = np.full(n_states, 1.0 / n_states)
    model.transmat_ = np.full((n_states, n_states), 1.0 / n_states)
    # On 2 shared cores, multithreaded BLAS on these small matrices is several times slower.
    with threadpool_limits(1), warnings.catch_warnings(), _quiet_hmmlearn():
        warnings.simplefilter("ignore")
        model.means_ = KMeans(n_states, n_init=1, random_state=seed).fit(X).cluster_centers_
        try:
            model.fit(X, lengths)
            ll = float(model.score(X, lengths))
        except (ValueError, np.linalg.LinAlgError) as err:
            return (seed, None, str(err), time.perf_counter() - t0)
    if not np.isfinite(ll):
        return (seed, None, "log-likelihood is not finite", time.perf_counter() - t0)
    eig = np.linalg.eigvalsh(model.covars_)
    # hmmlearn scores a singular state by silently adding min_covar: catch the collapse here.
    if eig.min() <= 1e-12 * max(1.0, eig.max()):
        return (seed, None, "a state collapsed onto identical samples", time.perf_counter() - t0)
    return (seed, model, ll, time.perf_counter() - t0)


def _best_of(runs, n_states: int, n_samples: int) -> HMMFit:
    good = [r for r in runs if r[1] is not None]
    if not good:
        raise ModelError(f"every EM run for {n_states} states failed ({runs[0][2]}); "
                         "raise covar_floor or use fewer states")
    seed, model, ll, _ = max(good, key=lambda r: r[2])
    restarts = [(r[0], r[2] if r[1] is not None else None, _converged(r[1]), _iters(r[1])) for r in runs]
    # Equal to model.bic(X, lengths) (tests check it) without scoring the data a second time.
    n_params = sum(model._get_n_fit_scalars_per_param().values())  # noqa: SLF001 - hmmlearn's own count
    bic = -2.0 * ll + n_params * np.log(n_samples)
    return HMMFit(n_states, model, ll, bic, n_params, _converged(model), int(model.monitor_.iter), seed,
                  list(model.monitor_.history), restarts, sum(r[3] for r in runs))


def _converged(model) -> bool | None:
    if model is None:
        return None
    h = model.monitor_.history
    return len(h) >= 2 and (h[-1] - h[-2]) < model.monitor_.tol


def _iters(model) -> int | None:
    return None if model is None else int(model.monitor_.iter)


def _restart_seeds(seed: int, n_states: int, config: HMMConfig) -> list[int]:
    ss = np.random.SeedSequence([int(seed), int(n_states)])
    return [int(s.generate_state(1)[0] & 0x7FFFFFFF) for s in ss.spawn(config.n_restarts)]


def _run_jobs(X, lengths, jobs, config: HMMConfig, progress) -> list:
    total = len(jobs)
    if config.n_jobs == 1 or total == 1:
        out = []
        for i, (n, s) in enumerate(jobs):
            out.append(_fit_once(X, lengths, n, config, s))
            if progress:
                progress(i + 1, total, n)
        return out
    from joblib import Parallel, delayed

    # Largest models first so the last job to finish is a short one.
    order = sorted(range(total), key=lambda i: -jobs[i][0])
    par = Parallel(n_jobs=config.n_jobs, return_as="generator_unordered")
    out = [None] * total
    results = par(delayed(_indexed)(i, X, lengths, jobs[i][0], config, jobs[i][1]) for i in order)
    for done, (i, res) in enumerate(results, 1):
        out[i] = res
        if progress:
            progress(done, total, jobs[i][0])
    return out


@contextlib.contextmanager
def _quiet_hmmlearn():
    """hmmlearn logs a warning whenever the log-likelihood dips; with the covariance prior EM
    maximises the posterior, so small dips of the likelihood alone are expected."""
    log = logging.getLogger("hmmlearn.base")
    level = log.level
    log.setLevel(logging.ERROR)
    try:
        yield
    finally:
        log.setLevel(level)


def _indexed(i, X, lengths, n, config, seed):
    return i, _fit_once(X, lengths, n, config, seed)


def _check_size(X: np.ndarray, n_states: int) -> None:
    if n_states < 1:
        raise ConfigError(f"number of states must be >= 1, got {n_states}")
    T, D = X.shape
    p = n_free_parameters(n_states, D)
    if T < 2 * p:
        raise DataError(f"{T} samples are too few for a {n_states}-state HMM in {D} dimensions "
                        f"({p} free parameters); record more demonstrations or use fewer states/inputs")
