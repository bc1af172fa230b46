"""Sparse online Gaussian process regression (SOGP; Csato & Opper 2002), multi-output.

The learner of Grollman & Jenkins' "dogged learning" (seed 000): a GP with a fixed RBF kernel,

    k(x, x') = signal_var * exp(-0.5 * sum_d ((x_d - x'_d) / length_scale_d)^2),

Gaussian observation noise ``noise_var``, and a posterior kept on at most ``capacity`` basis
vectors (BVs) ``b_1..b_n`` in Csato & Opper's parameterisation:

    mean(x)   = k_b(x)^T alpha                      alpha (n, M): one column per output
    var_f(x)  = k(x, x) + k_b(x)^T C k_b(x)         C (n, n), shared by the outputs
    Q         = K_bb^-1                             the inverse Gram matrix of the BVs

Every output shares the kernel and the noise, so the outputs share the BVs, C and Q and each
has its own column of alpha (as seed 000's SOGP does).

One observation (x, y) is one exact Bayesian update of that posterior (Gaussian likelihood),
``q = (y - mean(x)) / (noise_var + var_f(x))`` (M,), ``r = -1 / (noise_var + var_f(x))``:

- **novelty** ``gamma = k(x, x) - k_b^T Q k_b``: the prior variance of f(x) the BVs do not
  explain (the squared distance of k(., x) from their span in the kernel's feature space);
- if ``gamma >= novelty_tol * signal_var``: x becomes a BV, ``s = [C k_b; 1]``,
  ``alpha += s q^T``, ``C += r s s^T`` (both extended by a zero row and column first) and Q by
  the partitioned inverse, ``Q += [Q k_b; -1][Q k_b; -1]^T / gamma`` (Csato & Opper, eq. 3.5);
- else the observation is projected onto the BVs, ``s = C k_b + Q k_b``, with
  ``eta = 1 / (1 + gamma r)``: ``alpha += eta s q^T``, ``C += eta r s s^T`` (exactly the
  Bayesian update for observing the projection ``(Q k_b)^T f_b`` of f(x) with noise_var);
- past ``capacity`` one BV is deleted, with the KL-optimal reduction of Csato's thesis (2002,
  "KL-optimal parameter reduction", appendix D; Csato's own code and Grollman's libsogp use it): with ``a*``, ``c*``, ``q*``
  its row of alpha and diagonal entries and ``C*``, ``Q*`` its columns without them,
  ``alpha -= (Q* + C*) a*^T / (q* + c*)``,
  ``C += Q* Q*^T / q* - (Q* + C*)(Q* + C*)^T / (q* + c*)``, ``Q -= Q* Q*^T / q*``.
  This is the process on the other BVs closest to the current one in KL(reduced || current)
  (tested: a stationary point of it).

**Which BV is deleted** (``SOGPConfig.score``): the one of smallest score.
``"kl"`` (default): that KL divergence itself, in closed form,
``0.5 * (sum_j alpha_ij^2 / (Q_ii + C_ii) + M * (G_ii / Q_ii - 1 + ln(1 + C_ii / Q_ii)))``,
where ``G = (K_bb + K_bb C K_bb)^-1`` is the posterior precision of f at the BVs, kept beside Q
by rank updates (``G += u u^T / gamma`` and ``G_jj += 1 / noise_var`` for a new BV j,
``G += e e^T / noise_var`` with ``e = Q k_b`` for a projection, and for a deletion
``G += G_ii Q* Q*^T / q*^2 - (G* Q*^T + Q* G*^T) / q*``); tested against the divergence
computed by brute force. ``"mean"``: the first term alone, Csato's and libsogp's score (the
seed's): cheaper (no G) but it ignores what the deletion does to the variance, and on a sine
(docs/learning.md, "SOGP") it leaves gaps a few times larger in RMSE than ``"kl"``.

With ``capacity`` at least the number of observations and ``novelty_tol = 0`` nothing is
projected or deleted, and the posterior is the full GP's: ``alpha = (K + noise_var I)^-1 Y``,
``C = -(K + noise_var I)^-1`` (tested against scikit-learn's GaussianProcessRegressor).
``novelty_tol`` defaults to 1e-2: Q is an explicit inverse, accurate to about cond(K_bb) times
the rounding error, and with 1e-6 (libsogp's) inputs that arrive in order along a path (as a
teaching loop's do) built BV sets with cond(K_bb) of 1e16 and a Q with ``|Q K_bb - I|`` of
1e26 within 1000 updates; with 1e-2 it stayed below 1e-5 (docs/learning.md, "SOGP").

Seed 000's own description differs in one point: it adds every point and then deletes the one
of lowest variance; we keep Csato & Opper's novelty test.

**Confidence** in [0, 1]: ``1 - var_f(x) / k(x, x)``, the fraction of the prior variance of
f(x) the data has removed: 0 where there is no data (the posterior is the prior), towards 1 as
observations accumulate at x (n observations at one x give ``n s / (n s + noise_var)`` with
``s = signal_var``). libsogp's confidence divides the noisy variance by the noisy prior
instead, which is this times ``k(x, x) / (k(x, x) + noise_var)``.

Storage: ``capacity + 1`` slots (grown by doubling up to that at need), each matrix full size
with zero rows and columns on free slots, so every product runs over all slots without
indexing, a deletion only zeroes its slot, and each update is a few BLAS calls in place
(``_rank_update``). numpy and scipy only: this module runs in the teaching loop (never
scikit-learn, hmmlearn or matplotlib).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg.blas import dgemm as _dgemm

from .errors import ConfigError, DataError, NotFittedError, check_number

SCORES = ("kl", "mean")
_TINY_VAR = 1e-12  # floor of var_f in an update (rounding can leave it slightly below 0)
_FREE_SCORE = 1e300  # the score of a free slot: no BV's comes near it
_dot, _add, _sub, _mul, _div, _exp, _log, _sum = (np.dot, np.add, np.subtract, np.multiply, np.divide,
                                                  np.exp, np.log, np.sum)


@dataclass(frozen=True)
class SOGPConfig:
    """Hyperparameters of :class:`SOGP` (fixed; nothing here is learned).

    ``length_scales``: one RBF length scale per input, in the input's units, or one number
    for all. ``signal_var``: prior variance of each output, output units squared.
    ``noise_var``: observation noise variance, output units squared. ``capacity``: most BVs
    kept. ``novelty_tol``: an input whose novelty gamma is below ``novelty_tol * signal_var``
    is projected onto the BVs instead of added; in [0, 1). ``score``: which BV a deletion
    removes, ``"kl"`` or ``"mean"`` (module docstring).
    """

    length_scales: tuple[float, ...] | float = 1.0
    signal_var: float = 1.0
    noise_var: float = 0.01
    capacity: int = 200
    novelty_tol: float = 1e-2
    score: str = "kl"

    def __post_init__(self):
        ls = np.atleast_1d(np.asarray(self.length_scales, dtype=float))
        if ls.ndim != 1 or ls.size == 0 or not np.all(np.isfinite(ls)) or np.any(ls <= 0):
            raise ConfigError(f"length_scales must be positive finite numbers, got {self.length_scales!r}")
        object.__setattr__(self, "length_scales", tuple(float(v) for v in ls))
        for name in ("signal_var", "noise_var"):
            check_number(getattr(self, name), f"SOGPConfig.{name}")
        if not (isinstance(self.capacity, (int, np.integer)) and not isinstance(self.capacity, bool)
                and self.capacity >= 1):
            raise ConfigError(f"capacity must be an integer >= 1, got {self.capacity!r}")
        if not (isinstance(self.novelty_tol, (int, float)) and 0.0 <= self.novelty_tol < 1.0):
            raise ConfigError(f"novelty_tol must be in [0, 1), got {self.novelty_tol!r}")
        if self.score not in SCORES:
            raise ConfigError(f"score must be one of {', '.join(SCORES)}, got {self.score!r}")


class SOGP:
    """Sparse online GP regressor (module docstring) with scikit-learn's shape of API.

    ``update(x, y)`` takes one observation, x (D,) and y (M,) (or a number for M = 1);
    ``partial_fit(X, Y)`` a batch (T, D), (T, M) in order; ``predict(X, return_std)`` the
    mean (T, M) and the latent function's standard deviation (T,) (shared by the outputs; add
    ``noise_var`` to the variance for an observation's); ``confidence(x)`` in [0, 1].
    D and M are fixed by the first observation. ``predict`` of one row, ``confidence`` and
    ``update`` at the same input share one kernel evaluation (the loop's tick).
    Learned attributes: ``n_basis_``, ``basis_`` (n, D), ``alpha_`` (n, M), ``C_``, ``Q_``
    and (score "kl") ``G_`` (n, n), copies in slot order; ``n_seen_``, ``n_added_``,
    ``n_projected_``, ``n_deleted_``.
    Raises DataError for shapes that do not match or values that are not finite,
    NotFittedError from ``predict`` and the learned arrays before the first observation.
    """

    def __init__(self, config: SOGPConfig | None = None):
        self.config = config if config is not None else SOGPConfig()
        c = self.config
        self._sf2 = float(c.signal_var)
        self._sn2 = float(c.noise_var)
        self._tol = float(c.novelty_tol) * self._sf2
        self._inv_ls = 1.0 / np.asarray(c.length_scales)
        self._kl = c.score == "kl"
        self._n = 0
        self._m = 0  # slots allocated
        self._key = None  # the input whose kernel products the buffers hold (_k_products)
        self._dims: tuple[int, int] | None = None  # (D, M) once fitted
        self.n_seen_ = self.n_added_ = self.n_projected_ = self.n_deleted_ = 0

    def copy(self) -> "SOGP":
        """An independent copy, learning on from the same posterior. (``C``, ``Q`` and
        ``alpha`` are views of one array: a plain ``copy.deepcopy`` of the arrays would part
        them, so the views are made again; ``copy.deepcopy`` calls this.)"""
        new = object.__new__(SOGP)
        for name, v in self.__dict__.items():
            if isinstance(v, np.ndarray):
                v = v.copy(order="K")
            elif isinstance(v, list):
                v = list(v)
            new.__dict__[name] = v
        if self._dims is not None:
            m, CQA = self._m, new._CQA
            new._C, new._Q, new._alpha = CQA[:, :m], CQA[:, m:2 * m], CQA[:, 2 * m:]
        return new

    def __deepcopy__(self, memo):
        return self.copy()

    # -- learned state ---------------------------------------------------------------------
    @property
    def n_basis_(self) -> int:
        return self._n

    @property
    def basis_(self) -> np.ndarray:
        """(n, D) basis vectors in input units."""
        i = self._slots()
        return self._B[i] / self._inv_ls

    @property
    def alpha_(self) -> np.ndarray:
        i = self._slots()
        return self._alpha[i]

    @property
    def C_(self) -> np.ndarray:
        return self._block(self._C)

    @property
    def Q_(self) -> np.ndarray:
        return self._block(self._Q)

    @property
    def G_(self) -> np.ndarray:
        if not self._kl:
            raise AttributeError("G_ is kept only with score='kl'")
        return self._block(self._G)

    def kernel(self, A, B) -> np.ndarray:
        """The prior covariance k(A, B): (Ta, Tb) for A (Ta, D), B (Tb, D)."""
        As = np.atleast_2d(np.asarray(A, dtype=float)) * self._inv_ls
        Bs = np.atleast_2d(np.asarray(B, dtype=float)) * self._inv_ls
        return self._sf2 * np.exp(-0.5 * _sqdist(As, Bs))

    # -- learning --------------------------------------------------------------------------
    def update(self, x, y) -> "SOGP":
        """Take one observation: x (D,), y (M,) or a number. Returns self."""
        xs, yv = self._check_pair(x, y)
        self._update(xs, yv)
        return self

    def partial_fit(self, X, Y) -> "SOGP":
        """Take the observations X (T, D), Y (T, M) or (T,), in order. Returns self."""
        X = np.asarray(X, dtype=float)
        Y = np.asarray(Y, dtype=float)
        if Y.ndim == 1:
            Y = Y[:, None]
        if X.ndim != 2 or Y.ndim != 2 or X.shape[0] != Y.shape[0]:
            raise DataError(f"partial_fit needs X (T, D) and Y (T, M) with the same T, got {X.shape} and {Y.shape}")
        for x, y in zip(X, Y):
            self.update(x, y)
        return self

    def _update(self, xs: np.ndarray, y: np.ndarray) -> None:
        if self._n == self._m:  # every slot holds a BV (only below capacity): make room first
            self._grow()
        n, sf2, sn2 = self._n, self._sf2, self._sn2
        m = self._m
        k, kp = self._k_products(xs)
        self._key = None  # the state changes below: no kernel product of it is current
        Ck, e = kp[:m], kp[m:2 * m]
        var_f = max(sf2 + _dot(k, Ck), _TINY_VAR)
        r = -1.0 / (sn2 + var_f)
        q = (y - kp[2 * m:]) * -r  # (M,)
        gamma = sf2 - _dot(k, e)
        self.n_seen_ += 1
        if gamma < self._tol and n > 0:
            eta = 1.0 / (1.0 + gamma * r)
            s = _add(Ck, e, out=self._s)
            _rank_update(self._alpha, s, eta * q)
            _rank_update(self._C, (eta * r) * s, s)
            if self._kl:
                _rank_update(self._G, e / sn2, e)
            self.n_projected_ += 1
            return
        j = self._free.pop()
        s, u = self._s, self._u
        s[:] = Ck
        s[j] = 1.0
        u[:] = e
        u[j] = -1.0
        _rank_update(self._alpha, s, q)
        self._set_slot(j, True)
        self._B[j] = xs
        self.n_added_ += 1
        if self._kl:
            self._G[j, j] += 1.0 / sn2
        if n + 1 <= self.config.capacity:
            _rank_update(self._C, r * s, s)
            _rank_update(self._Q, u / gamma, u)
            if self._kl:
                _rank_update(self._G, u / gamma, u)
            self._n = n + 1
            return
        self._delete_extended(s, u, r, gamma)

    def _delete_extended(self, s, u, r: float, gamma: float) -> None:
        """Delete one BV of the posterior extended by the new BV (``C + r s s^T``,
        ``Q + u u^T / gamma``, G likewise), without applying the extension first: what the
        deletion reads of it (diagonals, the deleted slot's columns) is computed, and extension
        and reduction go in one pass over each matrix."""
        ug = u / gamma
        uu = u * ug
        cd = self._C.diagonal() + r * s * s
        qd = self._Q.diagonal() + uu
        gd = self._G.diagonal() + uu if self._kl else None
        i = self._lowest_score(cd, qd, gd)
        c_col = self._C[:, i] + (r * s[i]) * s
        Qs = self._Q[:, i] + u[i] * ug
        c_star, q_star = c_col[i], Qs[i]
        qc = q_star + c_star
        Qs[i] = 0.0
        QCs = _add(Qs, c_col, out=c_col)
        QCs[i] = 0.0
        mQC = QCs / -qc
        _rank_update(self._alpha, mQC, self._alpha[i].copy())
        nQ = Qs / -q_star
        _rank_update(self._C, _cols(r * s, -nQ, mQC), _cols(s, Qs, QCs))
        _rank_update(self._Q, _cols(ug, nQ), _cols(u, Qs))
        if self._kl:
            Gs = self._G[:, i] + u[i] * ug  # G_jj's 1 / noise_var is in G already
            g_star = Gs[i]
            Gs[i] = 0.0
            _rank_update(self._G, _cols(ug, (Gs + nQ * g_star) / -q_star, nQ), _cols(u, Qs, Gs))
            self._G[i, :] = 0.0
            self._G[:, i] = 0.0
        self._CQA[i, :] = 0.0  # the slot's rows of C, Q and alpha
        self._CQA[:, [i, self._m + i]] = 0.0  # its columns of C and Q
        self._set_slot(i, False)
        self._free.append(i)
        self.n_deleted_ += 1

    def _lowest_score(self, cd: np.ndarray, qd: np.ndarray, gd: np.ndarray | None) -> int:
        """Slot of the BV of smallest score (module docstring); free slots get 1e300 / 1
        instead of 0 / 0, so no warning context is needed. Overwrites cd and qd."""
        a = self._alpha
        num = np.einsum("ij,ij->i", a, a)
        _add(num, self._free_big, out=num)
        _add(qd, self._free_one, out=qd)
        p = _add(cd, qd, out=cd)  # Q_ii + C_ii (1 on a free slot)
        score = _div(num, p, out=num)
        if gd is not None:
            # the covariance term 0.5 * M * (G_ii / Q_ii - 1 + ln(P_ii / Q_ii)), doubled like the
            # mean term; P = Q + C is positive definite (K_bb P K_bb is the posterior covariance
            # at the BVs), the floor only guards the logarithm against rounding
            ratio = _div(p, qd, out=p)
            _log(np.maximum(ratio, 1e-300, out=ratio), out=ratio)
            ratio += _div(gd, qd, out=gd)
            ratio -= 1.0
            score += self._dims[1] * ratio
        return int(np.argmin(score))

    # -- prediction ------------------------------------------------------------------------
    def predict(self, X, return_std: bool = False):
        """Mean (T, M) at X (T, D); with ``return_std`` also the latent std (T,)."""
        self._check_fitted()
        Xs = self._check_inputs(X)
        if Xs.shape[0] == 1:  # the loop's case: one input, through the buffers update reuses
            k, kp = self._k_products(Xs[0])
            mean = kp[None, 2 * self._m:].copy()
            if not return_std:
                return mean
            var = min(max(self._sf2 + _dot(k, kp[: self._m]), 0.0), self._sf2)
            return mean, np.array([math.sqrt(var)])
        K = self._sf2 * np.exp(-0.5 * _sqdist(Xs, self._B))  # (T, slots)
        K *= self._active
        mean = K @ self._alpha
        if not return_std:
            return mean
        var = self._sf2 + np.einsum("ti,ti->t", K @ self._C, K)
        return mean, np.sqrt(np.clip(var, 0.0, self._sf2))

    def confidence(self, x) -> float:
        """``1 - var_f(x) / k(x, x)`` in [0, 1] for one input x (D,); 0 before any data."""
        xs = self._check_one(x)
        if self._n == 0:
            return 0.0
        k, kp = self._k_products(xs)
        reduction = -_dot(k, kp[: self._m]) / self._sf2
        return min(max(reduction, 0.0), 1.0)

    # -- helpers ---------------------------------------------------------------------------
    def _k_products(self, xs: np.ndarray):
        """``k = k(B, x)`` (slots,), 0 on free slots, and ``k^T [C Q alpha]`` =
        [C k, Q k, mean(x)] (2 slots + M,), in buffers.

        Remembered for the x last asked about until the state changes, so that the loop's
        predict, confidence and update at one input compute them once."""
        key = xs.tobytes()
        if key == self._key:
            return self._k, self._kp
        d = _sub(self._B, xs, out=self._d)
        _mul(d, d, out=d)
        k = _sum(d, axis=1, out=self._k)
        _mul(k, -0.5, out=k)
        _exp(k, out=k)
        _mul(k, self._w, out=k)
        _dot(k, self._CQA, out=self._kp)  # C and Q are symmetric: k^T C = (C k)^T
        self._key = key
        return k, self._kp

    def _set_slot(self, j: int, active: bool) -> None:
        self._active[j] = active
        self._w[j] = self._sf2 if active else 0.0
        self._free_one[j] = 0.0 if active else 1.0
        self._free_big[j] = 0.0 if active else _FREE_SCORE

    def _slots(self) -> np.ndarray:
        self._check_fitted()
        return np.flatnonzero(self._active)

    def _block(self, A: np.ndarray) -> np.ndarray:
        i = self._slots()
        return A[np.ix_(i, i)]

    def _allocate(self, D: int, M: int) -> None:
        if self._inv_ls.size not in (1, D):
            raise DataError(f"inputs have {D} columns but the config gives {self._inv_ls.size} length scales")
        if self._inv_ls.size == 1:
            self._inv_ls = np.full(D, self._inv_ls[0])
        self._dims = (D, M)
        self._B = np.zeros((0, D))
        self._CQA = np.zeros((0, M), order="F")
        self._C = self._Q = np.zeros((0, 0), order="F")
        self._alpha = self._CQA
        self._G = np.zeros((0, 0), order="F")
        self._active = np.zeros(0, dtype=bool)
        self._free: list[int] = []
        self._grow()

    def _grow(self) -> None:
        """Double the slots (up to capacity + 1), keeping every BV in its slot."""
        m0 = self._m
        m = min(max(2 * m0, 16), self.config.capacity + 1)
        D, M = self._dims
        # [C Q alpha] in one array: one product k^T [C Q alpha] gives all three
        CQA = np.zeros((m, 2 * m + M), order="F")
        CQA[:m0, :m0] = self._C
        CQA[:m0, m:m + m0] = self._Q
        CQA[:m0, 2 * m:] = self._alpha
        self._CQA, self._C, self._Q, self._alpha = CQA, CQA[:, :m], CQA[:, m:2 * m], CQA[:, 2 * m:]
        if self._kl:
            G = np.zeros((m, m), order="F")
            G[:m0, :m0] = self._G
            self._G = G
        self._B = np.concatenate([self._B, np.zeros((m - m0, D))])
        self._active = np.concatenate([self._active, np.zeros(m - m0, dtype=bool)])
        self._free = list(range(m - 1, m0 - 1, -1)) + self._free
        # per slot, kept with _active by _set_slot: signal_var on a BV's slot (0 on a free one)
        # for the kernel; 1 and 1e300 on a free slot (0 on a BV's) for the scores
        self._w = self._sf2 * self._active
        self._free_one = (~self._active).astype(float)
        self._free_big = _FREE_SCORE * self._free_one
        self._d = np.empty((m, D))
        self._k, self._s, self._u = np.empty(m), np.empty(m), np.empty(m)
        self._kp = np.empty(2 * m + M)
        self._m = m
        self._key = None

    def _check_pair(self, x, y):
        x = np.asarray(x, dtype=float)
        y = np.atleast_1d(np.asarray(y, dtype=float))
        if x.ndim != 1 or y.ndim != 1:
            raise DataError(f"update takes x (D,) and y (M,), got shapes {x.shape} and {y.shape}")
        if self._dims is None:
            self._allocate(x.size, y.size)
        if (x.size, y.size) != self._dims:
            raise DataError(f"update takes x ({self._dims[0]},) and y ({self._dims[1]},), "
                            f"got {x.shape} and {y.shape}")
        if not (np.isfinite(x).all() and np.isfinite(y).all()):
            raise DataError("observation holds NaN or inf")
        return x * self._inv_ls, y

    def _check_one(self, x) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        D = self._dims[0] if self._dims is not None else x.size
        if x.ndim != 1 or x.size != D or self._inv_ls.size not in (1, D):
            raise DataError(f"input must have shape ({D},), got {x.shape}")
        if not np.isfinite(x).all():
            raise DataError("input holds NaN or inf")
        return x * self._inv_ls

    def _check_inputs(self, X) -> np.ndarray:
        X = np.asarray(X, dtype=float)
        D = self._dims[0]
        if X.ndim != 2 or X.shape[1] != D:
            raise DataError(f"inputs must be (T, {D}), got shape {X.shape}")
        if not np.isfinite(X).all():
            raise DataError("inputs hold NaN or inf")
        return X * self._inv_ls

    def _check_fitted(self) -> None:
        if self._n == 0:
            raise NotFittedError("SOGP has no observations yet; call update() or partial_fit() first")


def _rank_update(A: np.ndarray, U: np.ndarray, W: np.ndarray) -> None:
    """A += U W^T in place: A (m, n) Fortran-ordered; U (m, k) and W (n, k) Fortran-ordered
    (``_cols``), or U (m,) and W (n,) for the outer product.

    One BLAS dgemm reading and writing A once (numpy's outer product and add pass over A three
    times). OpenBLAS runs gemm of this size on one thread, where it splits ger and gemv over
    threads; on a busy 2-core machine a threaded ger of 200 x 200 took milliseconds."""
    if U.ndim == 1:
        U, W = U[:, None], W[:, None]
    _dgemm(1.0, U, W, beta=1.0, c=A, trans_b=1, overwrite_c=1)


def _cols(*vectors) -> np.ndarray:
    """(m, k) Fortran-ordered, the k vectors (m,) as columns, in one C-level call."""
    return np.array(vectors).T


def _sqdist(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """(Ta, Tb) squared Euclidean distances, each as a sum of squared differences (exact for
    near-identical rows, which the expansion |a|^2 + |b|^2 - 2 a.b is not)."""
    diff = A[:, None, :] - B[None, :, :]
    return np.einsum("ijk,ijk->ij", diff, diff)
