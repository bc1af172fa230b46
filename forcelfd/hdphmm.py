"""Sticky HDP-HMM with Gaussian emissions: the weak-limit Gibbs sampler of Fox et al. (2011).

Seed 002 extends the HDP-HMM so that its states are the demonstrator's hidden objectives, each
with a single-valued regressor, and the number of states is discovered rather than chosen.
No package on the registry does this for Python 3.11 and numpy 2 (pyhsmm 0.1.7 and bnpy 0.1.7
do not build; bayesian-hmm 0.0.4 has categorical emissions only, ``docs/multimap.md``), so it
is written here and tested against known truths (hmmlearn samples a known HMM).

The model, truncated at ``L`` states (the weak limit: a Dirichlet of L components in place of
the Dirichlet process, which it approaches as L grows):

    beta ~ Dir(gamma / L, ..., gamma / L)                      global state weights
    pi_j ~ Dir(alpha beta + kappa e_j)                         row j of the transitions (sticky)
    (mu_k, Sigma_k) ~ NIW(mu0, kappa0, nu0, Psi0)              state k's Gaussian
    z_1 ~ pi_0 = Dir(alpha beta),  z_t ~ pi_{z_{t-1}},  x_t ~ N(mu_{z_t}, Sigma_{z_t})

One Gibbs sweep (Fox et al., Algorithm 3):

1. every sequence's states by forward filtering, backward sampling given pi, pi_0 and the
   Gaussians;
2. the transition counts n_jk; the auxiliary table counts m_jk (each the number of tables of
   a Chinese restaurant with n_jk customers and concentration ``alpha beta_k + kappa [j = k]``,
   drawn as a sum of Bernoullis); the override counts w_j ~ Binomial(m_jj, rho / (rho +
   beta_j (1 - rho))), rho = kappa / (alpha + kappa), taken off m_jj;
3. beta ~ Dir(gamma / L + sum_j m_bar_jk); pi_j ~ Dir(alpha beta + kappa e_j + n_j);
   pi_0 ~ Dir(alpha beta + counts of the first states);
4. each (mu_k, Sigma_k) from its NIW posterior given the samples in state k (from the prior
   when there are none).

**The number of states** is the number holding at least ``min_occupancy`` of the samples; the
estimate is its most frequent value over the sweeps after ``burn_in`` (``state_counts_`` has
every sweep's). The final model is the last sweep's assignment, its states of at least
``min_occupancy``: Gaussians at their NIW posterior means, transitions and start at the
posterior means of pi and pi_0 restricted to them (:meth:`HDPHMM.params`, the same fields as
:meth:`forcelfd.hmm.HMMFit.params`), so that GMRa, GMR and seed 002's switching regression
(:class:`forcelfd.multimap.StateSwitch`) run on it: each state's single-valued regressor is its
Gaussian's conditional, a linear map.

The concentrations are fixed (Fox et al. resample them under Gamma priors; named options
here). The NIW prior is set from the data: mu0 the data mean, Psi0 such that the prior's mean
covariance is ``emission_scale`` times the data covariance, nu0 = D + 2, kappa0 = 0.01.
Seeded: the same data and seed give the same samples.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .errors import ConfigError, DataError, NotFittedError, check_number

_LOG_2PI = math.log(2.0 * math.pi)


@dataclass(frozen=True)
class HDPConfig:
    """``n_states``: L, the truncation. ``gamma``, ``alpha``: the top-level and transition
    concentrations; ``kappa``: the stickiness (extra prior self-transition weight, in counts).
    ``kappa0``: the NIW prior's weight of its mean (in samples); ``emission_scale``: the
    prior's mean state covariance as a fraction of the data covariance. ``n_iter``: sweeps;
    ``burn_in``: sweeps not counted in the state-count estimate. ``min_occupancy``: the
    fraction of the samples a state must hold to count. ``ess``: raise the emission likelihood
    to the power 1 / tau, tau the data's integrated autocorrelation time
    (:func:`forcelfd.hmm.integrated_time`, :func:`forcelfd.hmm.sample_tau`): the samples count
    as T / tau independent ones, as BIC-ESS counts them (a departure from Fox et al.; False:
    every sample is evidence, as there)."""

    n_states: int = 20
    gamma: float = 1.0
    alpha: float = 1.0
    kappa: float = 10.0
    kappa0: float = 0.01
    emission_scale: float = 0.1
    n_iter: int = 300
    burn_in: int = 200
    min_occupancy: float = 0.01
    ess: bool = False

    def __post_init__(self):
        for name in ("n_states", "n_iter"):
            v = getattr(self, name)
            if not (isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v >= 1):
                raise ConfigError(f"{name} must be a positive integer, got {v!r}")
        if not (isinstance(self.burn_in, (int, np.integer)) and 0 <= self.burn_in < self.n_iter):
            raise ConfigError(f"burn_in must be an integer in [0, n_iter), got {self.burn_in!r}")
        for name in ("gamma", "alpha", "kappa0", "emission_scale"):
            check_number(getattr(self, name), f"HDPConfig.{name}")
        check_number(self.kappa, "HDPConfig.kappa", strict=False)
        if not (0.0 <= self.min_occupancy < 1.0):
            raise ConfigError(f"min_occupancy must be in [0, 1), got {self.min_occupancy!r}")


@dataclass
class _Prior:
    mu0: np.ndarray
    kappa0: float
    nu0: float
    psi0: np.ndarray


class HDPHMM:
    """The sampler (module docstring). ``fit(X, lengths)`` with X (T, D) and hmmlearn's
    ``lengths``; learned: ``n_states_`` (the estimate), ``state_counts_`` (per sweep),
    ``z_`` (T,) the last sweep's states (labels 0..L-1), ``log_likelihood_`` (per sweep, of the
    data given the sweep's parameters, by the forward pass; tempered with ``ess``), ``tau_``
    (1 without ``ess``). :meth:`params` the final HMM."""

    def __init__(self, config: HDPConfig | None = None, seed: int = 0):
        self.config = config if config is not None else HDPConfig()
        self.seed = seed

    def fit(self, X, lengths=None) -> "HDPHMM":
        X = np.asarray(X, dtype=float)
        if X.ndim != 2 or len(X) < 2:
            raise DataError(f"the HDP-HMM needs X (T, D) with T >= 2, got shape {X.shape}")
        if not np.isfinite(X).all():
            raise DataError("the HDP-HMM's data hold NaN or inf")
        lengths = np.array([len(X)] if lengths is None else lengths, dtype=int)
        if lengths.ndim != 1 or np.any(lengths < 1) or lengths.sum() != len(X):
            raise DataError(f"lengths must be positive and sum to {len(X)}, got {lengths.sum()}")
        c = self.config
        rng = np.random.default_rng(self.seed)
        T, D = X.shape
        L = c.n_states
        cov = np.atleast_2d(np.cov(X, rowvar=False)) + 1e-9 * np.eye(D)
        nu0 = D + 2.0
        self._prior = _Prior(X.mean(axis=0), float(c.kappa0), nu0, c.emission_scale * cov * (nu0 - D - 1.0))
        starts = np.r_[0, np.cumsum(lengths)[:-1]]
        if c.ess:
            from .hmm import integrated_time, sample_tau

            self.tau_ = sample_tau(integrated_time(X, lengths))
        else:
            self.tau_ = 1.0
        w = self._power = 1.0 / self.tau_
        self._X, self._starts, self._lengths = X, starts, lengths
        # start: every state's Gaussian about a random sample (the prior's mean covariance),
        # uniform transitions, the states sampled given those; each sweep then draws the
        # parameters given the states and the states given the parameters. (A start from the
        # prior alone leaves the unused states' Gaussians where the NIW prior puts them, far
        # from the data with a weak kappa0, and two true states merged into one are not
        # split again within a few hundred sweeps.)
        means = X[rng.choice(T, size=L, replace=T < L)].copy()
        covs = np.broadcast_to(c.emission_scale * cov, (L, D, D)).copy()
        beta = np.full(L, 1.0 / L)
        z, _ = _sample_states(rng, w * _log_gaussians(X, means, covs), np.full((L, L), 1.0 / L), beta, starts,
                              lengths)
        self.state_counts_, self.log_likelihood_ = [], []
        for _ in range(c.n_iter):
            n, n0 = _transition_counts(z, starts, lengths, L)
            beta = self._sample_beta(rng, n, beta)
            pi = np.array([_dirichlet(rng, c.alpha * beta + c.kappa * (np.arange(L) == j) + n[j]) for j in range(L)])
            pi0 = _dirichlet(rng, c.alpha * beta + n0)
            means, covs = self._sample_gaussians(rng, z, L)
            z, ll = _sample_states(rng, w * _log_gaussians(X, means, covs), pi, pi0, starts, lengths)
            occ = np.bincount(z, minlength=L) / T
            self.state_counts_.append(int(np.sum(occ >= c.min_occupancy)))
            self.log_likelihood_.append(float(ll))
        n, n0 = _transition_counts(z, starts, lengths, L)
        self.z_, self._beta, self._n, self._n0 = z, beta, n, n0
        kept = self.state_counts_[c.burn_in:]
        values, counts = np.unique(kept, return_counts=True)
        self.n_states_ = int(values[np.argmax(counts)])
        return self

    def _sample_beta(self, rng, n: np.ndarray, beta: np.ndarray) -> np.ndarray:
        c = self.config
        L = len(beta)
        conc = c.alpha * beta[None, :] + c.kappa * np.eye(L)
        m = _table_counts(rng, n, conc)
        if c.kappa > 0:
            rho = c.kappa / (c.alpha + c.kappa)
            diag = np.diagonal(m).copy()
            p = rho / (rho + beta * (1.0 - rho))
            w = rng.binomial(diag.astype(np.int64), p)
            m[np.diag_indices(L)] = diag - w
        return _dirichlet(rng, c.gamma / L + m.sum(axis=0))

    def _sample_gaussians(self, rng, z: np.ndarray, L: int):
        D = self._X.shape[1]
        means, covs = np.empty((L, D)), np.empty((L, D, D))
        for k in range(L):
            mu_n, kappa_n, nu_n, psi_n = self._posterior(self._X[z == k])
            covs[k] = S = sample_inverse_wishart(rng, nu_n, psi_n)
            means[k] = mu_n + np.linalg.cholesky(S / kappa_n) @ rng.standard_normal(D)
        return means, covs

    def _posterior(self, Xk: np.ndarray):
        p = self._prior
        if len(Xk) == 0:
            return p.mu0, p.kappa0, p.nu0, p.psi0
        n = self._power * len(Xk)  # the samples' weight: T / tau of them count with ``ess``
        xbar = Xk.mean(axis=0)
        R = Xk - xbar
        kappa_n, nu_n = p.kappa0 + n, p.nu0 + n
        mu_n = (p.kappa0 * p.mu0 + n * xbar) / kappa_n
        d = xbar - p.mu0
        psi_n = p.psi0 + self._power * (R.T @ R) + (p.kappa0 * n / kappa_n) * np.outer(d, d)
        return mu_n, kappa_n, nu_n, psi_n

    def params(self) -> dict:
        """The final HMM (module docstring): ``startprob`` (N,), ``transmat`` (N, N), ``means``
        (N, D), ``covars`` (N, D, D) over the N states of the last sweep holding at least
        ``min_occupancy`` of the samples (ordered by first visit); ``states`` their labels."""
        if not hasattr(self, "z_"):
            raise NotFittedError("the HDP-HMM is not fitted; call fit() first")
        c = self.config
        T, D = self._X.shape
        L = c.n_states
        occ = np.bincount(self.z_, minlength=L) / T
        keep = [k for k in dict.fromkeys(self.z_.tolist()) if occ[k] >= c.min_occupancy]
        if not keep:
            keep = [int(np.argmax(occ))]
        means, covars = [], []
        for k in keep:
            mu_n, _, nu_n, psi_n = self._posterior(self._X[self.z_ == k])
            means.append(mu_n)
            covars.append(psi_n / (nu_n - D - 1.0))
        beta = self._beta[keep]
        A = c.alpha * beta[None, :] + c.kappa * np.eye(len(keep)) + self._n[np.ix_(keep, keep)]
        start = c.alpha * beta + self._n0[keep]
        return {"startprob": start / start.sum(), "transmat": A / A.sum(axis=1, keepdims=True),
                "means": np.array(means), "covars": np.array(covars), "states": keep}


def sample_inverse_wishart(rng, nu: float, psi: np.ndarray) -> np.ndarray:
    """One draw of IW(nu, Psi) (mean Psi / (nu - D - 1)), by Bartlett's decomposition of the
    Wishart(nu, Psi^-1) draw it inverts (scipy's invwishart costs ~0.2 ms a call here)."""
    D = len(psi)
    chol = np.linalg.cholesky(np.linalg.inv(psi))
    A = np.tril(rng.standard_normal((D, D)), -1)
    A[np.diag_indices(D)] = np.sqrt(rng.chisquare(nu - np.arange(D)))
    LA = chol @ A
    return np.linalg.inv(LA @ LA.T)


def _dirichlet(rng, a: np.ndarray) -> np.ndarray:
    """A Dirichlet draw that stays finite for tiny parameters (gamma draws floored)."""
    g = np.maximum(rng.gamma(np.maximum(a, 1e-300)), 1e-300)
    return g / g.sum()


def _log_gaussians(X: np.ndarray, means: np.ndarray, covs: np.ndarray) -> np.ndarray:
    """(T, L) log N(x_t; mu_k, Sigma_k)."""
    T, D = X.shape
    out = np.empty((T, len(means)))
    for k in range(len(means)):
        chol = np.linalg.cholesky(covs[k])
        z = np.linalg.solve(chol, (X - means[k]).T)
        out[:, k] = -0.5 * (D * _LOG_2PI + np.einsum("ij,ij->j", z, z)) - np.log(np.diagonal(chol)).sum()
    return out


def _sample_states(rng, loglik, pi, pi0, starts, lengths):
    """Forward filtering, backward sampling of every sequence, all sequences in one batch
    (padded to the longest: a step per tick of the longest, not per sample); returns z (T,)
    and log p(X)."""
    T, L = loglik.shape
    S, n_max = len(lengths), int(lengths.max())
    tick = np.arange(n_max)
    valid = tick[None, :] < lengths[:, None]  # (S, n_max)
    rows = np.where(valid, starts[:, None] + tick[None, :], 0)
    ll = np.where(valid[:, :, None], loglik[rows], 0.0)  # (S, n_max, L); padding explains nothing
    top = ll.max(axis=2, keepdims=True)
    e = np.exp(ll - top)
    f = np.empty((n_max, S, L))
    C = np.empty((n_max, S))  # padding steps give 1: their e is 1 and f is normalised
    a = pi0[None, :] * e[:, 0]
    C[0] = a.sum(axis=1)
    f[0] = a / C[0][:, None]
    for t in range(1, n_max):
        a = f[t - 1] @ pi
        a *= e[:, t]
        c = C[t] = a.sum(axis=1)
        a /= c[:, None]
        f[t] = a
    total = float(np.log(C).sum() + top[valid].sum())
    # backward: row k of pT is the column of pi into state k; row L, ones, for a sequence's last tick
    pT = np.vstack([pi.T, np.ones(L)])
    u = rng.random((n_max, S, 1))
    zs = np.zeros((S, n_max), dtype=np.int64)
    k = np.full(S, L)
    last = lengths - 1
    for t in range(n_max - 1, -1, -1):
        cp = np.cumsum(f[t] * pT[k], axis=1)
        new = (cp < u[t] * cp[:, -1:]).sum(axis=1)
        k = np.where(t <= last, new, k)
        zs[:, t] = k
    return zs[valid], total


def _sample_chain(rng, pi, pi0, starts, lengths):
    """States drawn from the Markov chain alone (no data)."""
    z = np.empty(int(np.sum(lengths)), dtype=np.int64)
    cpi, c0 = np.cumsum(pi, axis=1), np.cumsum(pi0)
    for s, n in zip(starts, lengths):
        k = int(min(np.searchsorted(c0, rng.random() * c0[-1]), len(pi0) - 1))
        z[s] = k
        for t in range(1, n):
            k = int(min(np.searchsorted(cpi[k], rng.random() * cpi[k, -1]), len(pi0) - 1))
            z[s + t] = k
    return z


def _transition_counts(z, starts, lengths, L):
    n = np.zeros((L, L))
    n0 = np.zeros(L)
    for s, m in zip(starts, lengths):
        seq = z[s:s + m]
        n0[seq[0]] += 1
        np.add.at(n, (seq[:-1], seq[1:]), 1)
    return n, n0


def _table_counts(rng, n: np.ndarray, conc: np.ndarray) -> np.ndarray:
    """m_jk: tables of a CRP with n_jk customers and concentration conc_jk, all pairs at once
    (customer i sits at a new table with probability conc / (conc + i))."""
    counts = n.astype(np.int64).ravel()
    total = int(counts.sum())
    m = np.zeros(counts.size)
    if total:
        group = np.repeat(np.arange(counts.size), counts)
        first = np.repeat(np.cumsum(counts) - counts, counts)
        i = np.arange(total) - first
        a = conc.ravel()[group]
        new = rng.random(total) < a / (a + i)
        m = np.bincount(group, weights=new, minlength=counts.size)
    return m.reshape(n.shape)


__all__ = ["HDPConfig", "HDPHMM"]
