"""Low-pass filtering of the wrist wrench: CLS FIR design, streaming filter, cutoff estimate.

Three parts, one job (turning a raw wrench into the smooth one the teacher feels):

* :func:`design_cls_lowpass` -- constrained least-squares (CLS) linear-phase low-pass FIR
  design *without a specified transition band* (Selesnick, Lang and Burrus, IEEE Trans. SP
  44(8), 1996), the semantics of MATLAB's ``fircls1(n, wo, dp, ds)``.  SciPy has no CLS
  design (``firls`` and ``remez`` need a transition band), so the exchange is written here.
* :class:`StreamingFIR` -- one multi-channel sample in, one out, for the 1 kHz loop
  (a doubled ring buffer and one dot product), equal to ``scipy.signal.lfilter``.
* :func:`estimate_fundamental` -- the container's vibration frequency from a recorded wrench
  (Welch PSD); the paper used that frequency as the cutoff.

Frequencies are in Hz at the API and in rad/sample inside the design.  This module is on the
real-time path: numpy and scipy only.
"""

from __future__ import annotations

import functools
import math
from dataclasses import asdict, dataclass, field

import numpy as np
from scipy import linalg, optimize, signal

from .errors import ConfigError, DataError, DesignError

# The paper's design (section 2.1.1): order 75, cutoff 7.5 Hz, 1 kHz.  dp = ds = 0.01: a
# static force is rendered within 1 % of its value (DC is a passband extremum, so it is always
# held inside 1 +/- dp), and vibration above the stopband edge is attenuated by at least 40 dB,
# well below what a teacher feels through a haptic handle.  At order 75 these bounds hold all
# 38 coefficients, so they, not the cutoff, shape the filter: -3 dB at 7.9 Hz, stopband from
# 22.4 Hz (docs/filters.md).  Tighter ds widens the transition.
DEFAULT_ORDER = 75
DEFAULT_CUTOFF_HZ = 7.5
DEFAULT_FS_HZ = 1000.0
DEFAULT_DP = 0.01
DEFAULT_DS = 0.01
MAX_ORDER = 2000
PRIME_MODES = ("zero", "first")


# --------------------------------------------------------------------------- configuration


def _check_spec(order, cutoff_hz, fs_hz, dp, ds) -> None:
    """Raise ConfigError (one line) when a design specification is malformed."""
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or not 2 <= order <= MAX_ORDER:
        raise ConfigError(f"filter order must be an integer from 2 to {MAX_ORDER}, got {order!r}")
    for name, v in (("cutoff_hz", cutoff_hz), ("fs_hz", fs_hz), ("dp", dp), ("ds", ds)):
        if not isinstance(v, (int, float, np.floating, np.integer)) or not math.isfinite(v):
            raise ConfigError(f"filter {name} must be a finite number, got {v!r}")
    if fs_hz <= 0:
        raise ConfigError(f"sampling rate fs_hz must be positive, got {fs_hz}")
    if not 0 < cutoff_hz < fs_hz / 2:
        raise ConfigError(f"cutoff_hz must lie between 0 and Nyquist ({fs_hz / 2:g} Hz), got {cutoff_hz}")
    if not (0 < dp < 1 and 0 < ds < 1):
        raise ConfigError(f"deviations dp and ds must lie in (0, 1), got dp={dp}, ds={ds}")
    if ds >= 1 - dp:
        raise ConfigError(f"bounds overlap: the stopband bound ds={ds} must stay below the passband floor 1-dp={1 - dp:g}")


@dataclass(frozen=True)
class FilterConfig:
    """The wrench low-pass as the loop uses it and as session metadata stores it.

    ``order``: FIR order (taps = order + 1).  ``cutoff_hz``: ideal cutoff, Hz.  ``fs_hz``: sample
    rate, Hz.  ``dp`` / ``ds``: peak passband deviation from 1 and stopband deviation from 0.
    ``prime``: start-up of :class:`StreamingFIR` ("first": the state is filled with the first
    sample, so a wrench already present at start is rendered at once instead of ramping up
    from zero over ``order`` samples; "zero": zero state, like ``lfilter`` without ``zi``).
    """

    order: int = DEFAULT_ORDER
    cutoff_hz: float = DEFAULT_CUTOFF_HZ
    fs_hz: float = DEFAULT_FS_HZ
    dp: float = DEFAULT_DP
    ds: float = DEFAULT_DS
    prime: str = "first"

    def __post_init__(self):
        _check_spec(self.order, self.cutoff_hz, self.fs_hz, self.dp, self.ds)
        if self.prime not in PRIME_MODES:
            raise ConfigError(f"prime must be one of {', '.join(PRIME_MODES)}, got {self.prime!r}")

    def design(self) -> "CLSDesign":
        """The CLS design of this config (cached: a CLSDesign is immutable)."""
        return _cached_design(self.order, self.cutoff_hz, self.fs_hz, self.dp, self.ds)

    def streaming(self, n_channels: int) -> "StreamingFIR":
        """A streaming filter with this design's taps and start-up mode."""
        return StreamingFIR(self.design().taps, n_channels, prime=self.prime)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "FilterConfig":
        unknown = set(d) - set(cls.__dataclass_fields__)
        if unknown:
            raise ConfigError(f"unknown filter config key(s) {', '.join(sorted(unknown))}")
        try:
            kw = {k: (str(v) if k == "prime" else float(v)) for k, v in d.items()}
        except (TypeError, ValueError) as err:
            raise ConfigError(f"filter config has a non-numeric value: {err}") from err
        if "order" in kw:
            if not kw["order"].is_integer():
                raise ConfigError(f"filter order must be an integer, got {d['order']!r}")
            kw["order"] = int(kw["order"])
        return cls(**kw)


@functools.lru_cache(maxsize=32)
def _cached_design(order, cutoff_hz, fs_hz, dp, ds) -> "CLSDesign":
    return design_cls_lowpass(order, cutoff_hz, fs_hz, dp, ds)


# --------------------------------------------------------------------------- CLS design


@dataclass(frozen=True)
class CLSDesign:
    """A designed linear-phase low-pass FIR.

    ``taps``: (order + 1,) float64, symmetric.  ``passband_edge_hz`` / ``stopband_edge_hz``: the
    transition region the algorithm left: below the first the amplitude stays in 1 +/- dp,
    above the second in +/- ds, and in between it falls monotonically.
    ``constrained_hz``: frequencies where a bound was active at the solution.
    """

    taps: np.ndarray
    order: int
    cutoff_hz: float
    fs_hz: float
    dp: float
    ds: float
    iterations: int
    passband_edge_hz: float
    stopband_edge_hz: float
    constrained_hz: np.ndarray = field(repr=False)

    def __post_init__(self):
        self.taps.flags.writeable = False

    @property
    def group_delay_samples(self) -> float:
        """Constant group delay of a symmetric FIR: order / 2 samples."""
        return self.order / 2

    def amplitude(self, f_hz) -> np.ndarray:
        """Zero-phase (signed) amplitude A(f) at frequencies (N,) Hz; |A| is the magnitude."""
        f = np.atleast_1d(np.asarray(f_hz, dtype=float))
        _, h = signal.freqz(self.taps, 1.0, worN=f, fs=self.fs_hz)
        return np.real(h * np.exp(1j * np.pi * f / self.fs_hz * self.order))

    def attenuation_db(self, f_hz) -> np.ndarray:
        """Attenuation 20 log10 |H(f)| in dB (negative numbers) at (N,) Hz."""
        return 20 * np.log10(np.maximum(np.abs(self.amplitude(f_hz)), 1e-300))

    def crossing_hz(self, level: float) -> float:
        """First frequency (Hz) where |H| falls to ``level`` (e.g. 1/sqrt(2) for -3 dB)."""
        a = lambda f: abs(float(self.amplitude([f])[0])) - level  # noqa: E731 - local scalar wrapper
        f = np.linspace(0, self.fs_hz / 2, 4097)
        below = np.nonzero(np.abs(self.amplitude(f)) < level)[0]
        if below.size == 0 or below[0] == 0:
            return float("nan")
        return float(optimize.brentq(a, f[below[0] - 1], f[below[0]], xtol=1e-9))

    def figures(self, at_hz=()) -> dict:
        """Measured figures on a dense grid (scipy freqz), for the CLI, docs and tests."""
        f = np.linspace(0, self.fs_hz / 2, 1 << 15)
        amp = self.amplitude(f)
        pb, sb = f <= self.passband_edge_hz, f >= self.stopband_edge_hz
        at = [float(x) for x in at_hz]
        return {
            "order": self.order,
            "taps_count": int(self.taps.size),
            "cutoff_hz": self.cutoff_hz,
            "fs_hz": self.fs_hz,
            "dp": self.dp,
            "ds": self.ds,
            "iterations": self.iterations,
            "dc_gain": float(np.sum(self.taps)),
            "max_passband_deviation": float(np.max(np.abs(amp[pb] - 1))),
            "max_stopband_deviation": float(np.max(np.abs(amp[sb]))),
            "passband_edge_hz": self.passband_edge_hz,
            "stopband_edge_hz": self.stopband_edge_hz,
            "minus_3db_hz": self.crossing_hz(10 ** (-3 / 20)),
            "group_delay_samples": self.group_delay_samples,
            "group_delay_ms": 1e3 * self.group_delay_samples / self.fs_hz,
            "attenuation_db": {f"{x:g}": float(v) for x, v in zip(at, self.attenuation_db(at))} if at else {},
        }


class _CosineBasis:
    """Amplitude basis of a symmetric FIR of ``n_taps`` taps, scaled to be orthonormal.

    Type I (odd length 2M+1): A(w) = a0 + sum_k a_k cos(k w); type II (even length 2M):
    A(w) = sum_k b_k cos((k - 1/2) w).  With weights ``scale`` = sqrt(1/pi int cos^2), the
    integral squared error (1/pi) int (A - D)^2 dw becomes a plain Euclidean distance between
    coefficient vectors, so the equality-constrained problem is a projection.
    """

    def __init__(self, n_taps: int):
        self.n_taps = n_taps
        if n_taps % 2:
            self.m = np.arange((n_taps - 1) // 2 + 1, dtype=float)
        else:
            self.m = np.arange(1, n_taps // 2 + 1) - 0.5
        self.scale = np.where(self.m == 0, 1.0, math.sqrt(0.5))

    def rows(self, w) -> np.ndarray:
        """(N, K) matrix: amplitude = rows(w) @ x for scaled coefficients x."""
        return np.cos(np.outer(w, self.m)) / self.scale

    def derivatives(self, w, x):
        """First and second derivative of A at (N,) frequencies."""
        mw = np.outer(w, self.m)
        d1 = -(np.sin(mw) * (self.m / self.scale)) @ x
        d2 = -(np.cos(mw) * (self.m**2 / self.scale)) @ x
        return d1, d2

    def ideal_lowpass(self, wo: float) -> np.ndarray:
        """Scaled coefficients of the unconstrained least-squares fit to the ideal low-pass."""
        m = self.m
        a = np.where(m == 0, wo / np.pi, np.sin(m * wo) / (np.pi * 0.5 * np.where(m == 0, 1.0, m)))
        return self.scale * a

    def taps(self, x) -> np.ndarray:
        a = x / self.scale
        if self.n_taps % 2:
            return np.concatenate([a[:0:-1] / 2, a[:1], a[1:] / 2])
        return np.concatenate([a[::-1] / 2, a / 2])


def ls_lowpass(order: int, cutoff_hz: float, fs_hz: float) -> np.ndarray:
    """Unconstrained least-squares low-pass (no transition band): (order + 1,) taps.

    The closed form the CLS design starts from (type II: b_k = 2 sin((k-1/2) wo) / (pi (k-1/2))).
    """
    _check_spec(order, cutoff_hz, fs_hz, 0.5, 0.25)
    basis = _CosineBasis(order + 1)
    return basis.taps(basis.ideal_lowpass(2 * np.pi * cutoff_hz / fs_hz))


def _extrema(basis: _CosineBasis, x, grid, rows_grid) -> np.ndarray:
    """Local extrema of A in [0, pi]: sign changes of the slope on a dense grid, refined by
    safeguarded Newton steps on A'.  w = 0 is always included (A'(0) = 0 for both types);
    w = pi too for odd length (for even length A(pi) = 0 identically)."""
    d = np.diff(rows_grid @ x)
    idx = np.nonzero(d[:-1] * d[1:] < 0)[0] + 1
    lo, hi = grid[idx - 1], grid[idx + 1]
    w = grid[idx].copy()
    for _ in range(8):
        d1, d2 = basis.derivatives(w, x)
        safe = np.abs(d2) > 1e-300
        w = np.clip(np.where(safe, w - d1 / np.where(safe, d2, 1.0), w), lo, hi)
    ends = [np.pi] if basis.n_taps % 2 else []
    w = np.unique(np.concatenate([[0.0], w, ends]))
    # Newton can land two grid extrema on one root: keep one of each close pair.
    keep = np.concatenate([[True], np.diff(w) > 0.25 * (grid[1] - grid[0])])
    return w[keep]


def _project(basis: _CosineBasis, x_ls, w, sign, bound):
    """Closest x to x_ls (Euclidean = integral squared error) with A(w_i) held at bound_i.

    Rows are sign * A(w) <= sign * bound (sign +1 upper, -1 lower), so KKT needs every
    multiplier >= 0; the most negative one is dropped until none is (Selesnick et al.).
    Solved through a QR factorisation of the constraint rows rather than their Gram matrix,
    which would square the conditioning.  Returns x and the kept constraints (w, sign, bound).
    """
    while w.size:
        c = basis.rows(w) * sign[:, None]
        if w.size > basis.m.size:
            raise DesignError(f"{w.size} bounds active at once, more than the {basis.m.size} coefficients can hold")
        q, r = np.linalg.qr(c.T)
        diag = np.abs(np.diag(r))
        if diag.min() < 1e-10 * diag.max():
            raise DesignError(f"{w.size} active bounds became linearly dependent (bounds near rounding level)")
        resid = q.T @ x_ls - linalg.solve_triangular(r.T, sign * bound, lower=True)
        mu = linalg.solve_triangular(r, resid)
        k = int(np.argmin(mu))
        if mu[k] >= 0:
            return x_ls - q @ resid, (w, sign, bound)
        keep = np.arange(w.size) != k
        w, sign, bound = w[keep], sign[keep], bound[keep]
    return x_ls.copy(), (w, sign, bound)


def _bounds(w, wo, dp, ds):
    """Lower and upper bound and allowed deviation at each frequency: passband below the
    cutoff, DC included; stopband above."""
    pb = (w < wo) | (w == 0)
    return np.where(pb, 1 - dp, -ds), np.where(pb, 1 + dp, ds), np.where(pb, dp, ds)


def _violations(basis, x, w, wo, dp, ds, touch, rule):
    """Extrema that reach or cross a bound, as a tuple (w, sign, bound); the worst excess
    over a bound, relative to that band's deviation, and where it is.  ``touch`` is relative
    too; excesses below 1e-13 (the rounding of A) count as none.

    rule "both": every extremum is checked against both its bounds, so a passband maximum
    below 1 - dp (DC of the least-squares fit at narrow cutoffs) is lifted.  rule "published":
    maxima against the upper bound only and minima against the lower only, as fircls1 and
    cl2bp do; kept to show what that rule does to DC (docs/filters.md).
    """
    a = basis.rows(w) @ x
    lo, up, dev = _bounds(w, wo, dp, ds)
    over, under = a > up - touch * dev, a < lo + touch * dev
    if rule == "published":
        is_max = basis.derivatives(w, x)[1] < 0
        over, under = over & is_max, under & ~is_max
        a_up, a_lo = np.where(is_max, a, -np.inf), np.where(is_max, np.inf, a)
    else:
        a_up, a_lo = a, a
    excess = np.maximum(a_up - up, lo - a_lo)
    excess = np.where(excess > 1e-13, excess / dev, 0.0)
    k = int(np.argmax(excess))
    ws = np.concatenate([w[over], w[under]])
    sign = np.concatenate([np.ones(over.sum()), -np.ones(under.sum())])
    return (ws, sign, np.concatenate([up[over], lo[under]])), max(0.0, float(excess[k])), float(w[k])


def _exchange(basis, wo, dp, ds, max_iter, rule):
    """The CLS exchange of Selesnick, Lang and Burrus (1996); returns (x, iterations,
    active frequencies, extrema).

    Each round holds the extrema that reach a bound at that bound (a projection from the
    least-squares solution), dropping those whose multiplier has the wrong sign, then looks
    for the new extrema.  Extrema are located exactly (Newton on A') and the projection is
    solved by QR, which is what lets this converge where grid-based versions stall.
    """
    n_grid = max(8192, 64 * basis.n_taps)
    grid = np.linspace(0.0, np.pi, n_grid + 1)
    rows_grid = basis.rows(grid)
    x_ls = basis.ideal_lowpass(wo)
    tol = 1e-6  # of each band's deviation
    x, active = x_ls.copy(), np.zeros(0)
    best, since_best = (np.inf, 0.0), 0
    for it in range(max_iter + 1):
        ext = _extrema(basis, x, grid, rows_grid)
        new, worst, w_worst = _violations(basis, x, ext, wo, dp, ds, tol / 10, rule)
        if worst < tol:
            return x, it, active, ext
        if worst < 0.9 * best[0]:
            best, since_best = (worst, w_worst), 0
        elif (since_best := since_best + 1) >= 12:
            break  # cycling or stalled: more rounds will not help
        x, (active, _, _) = _project(basis, x_ls, *new)
    raise _NoConvergence(*best, it)


class _NoConvergence(Exception):
    """The exchange stopped with a bound still exceeded (caught and worded by the designer)."""

    def __init__(self, excess: float, w: float, rounds: int):
        super().__init__(excess, w, rounds)
        self.excess, self.w, self.rounds = excess, w, rounds


def _transition_edges(basis, x, ext, wo, dp, ds):
    """Edges (rad/sample) of the region the exchange left as transition.

    Between the last passband extremum and the first stopband extremum A is monotone, so it
    crosses 1 - dp (passband edge) and ds (stopband edge) once each.
    """
    pb = ext[ext < wo]
    sb = ext[ext > wo]
    w0, w1 = pb.max(), (sb.min() if sb.size else np.pi)
    amp = lambda w: float(basis.rows([w])[0] @ x)  # noqa: E731 - scalar wrapper for brentq

    def cross(level):
        if amp(w0) <= level:
            return w0
        if amp(w1) >= level:
            return w1
        return optimize.brentq(lambda w: amp(w) - level, w0, w1, xtol=1e-12)

    return cross(1 - dp), cross(ds)


def design_cls_lowpass(
    order: int = DEFAULT_ORDER,
    cutoff_hz: float = DEFAULT_CUTOFF_HZ,
    fs_hz: float = DEFAULT_FS_HZ,
    dp: float = DEFAULT_DP,
    ds: float = DEFAULT_DS,
    *,
    max_iter: int = 100,
    rule: str = "both",
) -> CLSDesign:
    """CLS low-pass without a specified transition band (``fircls1(order, 2 fc/fs, dp, ds)``).

    Minimises the integral squared error to the ideal low-pass (1 below ``cutoff_hz``, 0
    above, over the whole band) subject to every local extremum of the amplitude lying in
    1 +/- ``dp`` below the cutoff (DC always counts) and in +/- ``ds`` above it.  Length
    ``order + 1``: odd lengths give type I, even lengths type II (zero at Nyquist).

    ``rule="published"`` checks maxima only against upper bounds and minima only against
    lower bounds, as fircls1 and cl2bp do (it loses DC at narrow cutoffs; for comparison).

    Raises ConfigError for a malformed specification and DesignError (one line: which bound,
    by how much, where) when no such filter is found: the exchange stops converging, more
    bounds must be held than there are coefficients, or the transition it leaves does not
    contain the cutoff.
    """
    _check_spec(order, cutoff_hz, fs_hz, dp, ds)
    wo = 2 * np.pi * cutoff_hz / fs_hz
    basis = _CosineBasis(order + 1)
    hz = fs_hz / (2 * np.pi)
    spec = f"order {order}, cutoff {cutoff_hz:g} Hz at {fs_hz:g} Hz, dp={dp:g}, ds={ds:g}"
    if rule not in ("both", "published"):
        raise ConfigError(f"rule must be 'both' or 'published', got {rule!r}")
    try:
        x, iterations, act_w, ext = _exchange(basis, wo, dp, ds, max_iter, rule)
    except _NoConvergence as err:
        band, dev = (f"passband bound dp={dp:g}", dp) if err.w < wo or err.w == 0 else (f"stopband bound ds={ds:g}", ds)
        raise DesignError(
            f"CLS bounds cannot be met ({spec}): the {band} is still exceeded by {err.excess * dev:.3g} at "
            f"{err.w * hz:.4g} Hz after {err.rounds} rounds; loosen that bound or change the order"
        ) from None
    except DesignError as err:
        raise DesignError(f"CLS bounds cannot be met ({spec}): {err}; loosen ds or dp or change the order") from None
    w_pass, w_stop = _transition_edges(basis, x, ext, wo, dp, ds)
    if not w_pass <= wo <= w_stop:
        where = "still inside the passband bound" if w_pass > wo else "already inside the stopband bound"
        raise DesignError(
            f"CLS bounds cannot be met around the cutoff ({spec}): the response is {where} at "
            f"{cutoff_hz:g} Hz (transition {w_pass * hz:.3g} to {w_stop * hz:.3g} Hz); loosen ds or raise the order"
        )
    return CLSDesign(
        taps=basis.taps(x),
        order=order,
        cutoff_hz=float(cutoff_hz),
        fs_hz=float(fs_hz),
        dp=float(dp),
        ds=float(ds),
        iterations=iterations,
        passband_edge_hz=float(w_pass * hz),
        stopband_edge_hz=float(w_stop * hz),
        constrained_hz=np.sort(act_w) * hz,
    )


# --------------------------------------------------------------------------- streaming


class StreamingFIR:
    """Causal FIR on ``n_channels`` channels, one sample at a time (the 1 kHz loop's filter).

    ``taps``: (L,) coefficients, b[0] applied to the newest sample.  ``prime``: start-up state.

    * "zero": the past is zero, exactly ``scipy.signal.lfilter(taps, 1, X, axis=0)``; a
      constant input ramps up over L samples.
    * "first": the past is filled with the first sample, so a constant input gives
      ``sum(taps) * x0`` (DC gain times the input) from the first output on; equal to
      ``lfilter(taps, 1, X, axis=0, zi=lfilter_zi(taps, 1)[:, None] * X[0])``.

    The state is a doubled ring buffer (each sample written twice, L apart), so the last L
    samples are always one contiguous slice and a step is one numpy dot product.
    ``step`` allocates nothing when given ``out``.  A non-finite sample raises DataError and
    leaves the state untouched.
    """

    def __init__(self, taps, n_channels: int, prime: str = "zero"):
        b = np.asarray(taps, dtype=np.float64)
        if b.ndim != 1 or b.size < 1 or not np.all(np.isfinite(b)):
            raise ConfigError("taps must be a non-empty 1-D array of finite numbers")
        if isinstance(n_channels, bool) or not isinstance(n_channels, (int, np.integer)) or n_channels < 1:
            raise ConfigError(f"n_channels must be a positive integer, got {n_channels!r}")
        if prime not in PRIME_MODES:
            raise ConfigError(f"prime must be one of {', '.join(PRIME_MODES)}, got {prime!r}")
        self.taps = b.copy()
        self.taps.flags.writeable = False
        self.n_channels = int(n_channels)
        self.prime = prime
        self._rev = np.ascontiguousarray(b[::-1])  # oldest-first window times reversed taps
        self._ones = np.ones(self.n_channels)
        self._shape = (self.n_channels,)
        self._buf = np.zeros((2 * b.size, self.n_channels))
        # rows i and i + L of the buffer as one (2, C) item: one write stores both copies
        row, col = self._buf.strides
        self._pair = np.lib.stride_tricks.as_strided(self._buf, (b.size, 2, self.n_channels), (row, b.size * row, col))
        self.reset()

    def reset(self) -> None:
        """Forget the past: zero state, and "first" primes again on the next sample."""
        self._buf[:] = 0.0
        self._i = self.taps.size - 1  # index of the newest sample
        self._started = False

    def step(self, x, out=None) -> np.ndarray:
        """Filter one sample ``x`` (C,) -> (C,) float64 (written into ``out`` if given)."""
        x = np.asarray(x, dtype=np.float64)
        if x.shape != self._shape:
            raise DataError(f"StreamingFIR.step expects a ({self.n_channels},) sample, got shape {x.shape}")
        if not math.isfinite(x.dot(self._ones)):
            raise DataError("StreamingFIR.step got a NaN or infinite sample; drop it or reset() the filter")
        n = self.taps.size
        if not self._started:
            self._started = True
            if self.prime == "first":
                self._buf[:] = x
        i = self._i + 1
        if i == n:
            i = 0
        self._pair[i] = x
        self._i = i
        return np.dot(self._rev, self._buf[i + 1 : i + 1 + n], out=out)

    def filter(self, X) -> np.ndarray:
        """Filter a block (T, C) -> (T, C), continuing from (and updating) the state, exactly
        as T calls of :meth:`step` would."""
        X = np.asarray(X, dtype=np.float64)
        if X.ndim != 2 or X.shape[1] != self.n_channels:
            raise DataError(f"StreamingFIR.filter expects a (T, {self.n_channels}) array, got shape {X.shape}")
        if not np.all(np.isfinite(X)):
            raise DataError("StreamingFIR.filter got NaN or infinite samples; clean the signal first")
        if X.shape[0] == 0:
            return X.copy()
        n = self.taps.size
        if not self._started and self.prime == "first":
            self._buf[:] = X[0]
        self._started = True
        past = self._buf[self._i + 2 : self._i + 1 + n]  # the last n - 1 samples, oldest first
        ext = np.concatenate([past, X])
        y = signal.lfilter(self.taps, 1.0, ext, axis=0)[n - 1 :]
        self._buf[:n] = ext[-n:]
        self._buf[n:] = ext[-n:]
        self._i = n - 1
        return y


# --------------------------------------------------------------------------- cutoff estimate


def estimate_fundamental(
    samples, fs_hz: float, fmin_hz: float = 1.0, fmax_hz: float | None = None, segment_s: float = 4.0
) -> dict:
    """Fundamental vibration frequency of a recorded wrench (the paper's tap test).

    ``samples``: (T,) or (T, D) signal at ``fs_hz`` (e.g. the six wrench channels after a
    tap on the container).  Welch PSD per channel (``segment_s`` windows, linear detrend so
    the static load and slow drift drop out, zero-padded 8x for a fine frequency grid); each
    channel's PSD is normalised to unit power in [fmin_hz, fmax_hz] so forces and torques
    weigh alike, and the peak of their sum is the fundamental.  The paper used that
    frequency itself as the cutoff, so ``proposed_cutoff_hz`` equals it.

    Returns dict: frequency_hz, proposed_cutoff_hz, channels (per-channel peak frequency_hz,
    peak_psd, prominence = peak over the band's median), psd_freq_hz (F,), psd (F, D).
    """
    x = np.asarray(samples, dtype=np.float64)
    x = x[:, None] if x.ndim == 1 else x
    fmax_hz = fs_hz / 2 if fmax_hz is None else fmax_hz
    if x.ndim != 2 or x.shape[0] < 64:
        raise DataError(f"need a (T,) or (T, D) signal with at least 64 samples, got shape {np.shape(samples)}")
    if not np.all(np.isfinite(x)):
        raise DataError("the signal has NaN or infinite samples; clean or cut the recording first")
    if not (fs_hz > 0 and 0 <= fmin_hz < fmax_hz <= fs_hz / 2 and segment_s > 0):
        raise ConfigError(f"need fs_hz > 0 and 0 <= fmin_hz < fmax_hz <= fs_hz/2, got {fs_hz}, {fmin_hz}, {fmax_hz}")
    nperseg = int(min(x.shape[0], round(segment_s * fs_hz)))
    f, psd = signal.welch(x, fs=fs_hz, nperseg=nperseg, nfft=8 * nperseg, detrend="linear", axis=0)
    band = (f >= fmin_hz) & (f <= fmax_hz)
    if band.sum() < 3:
        raise ConfigError(f"the band {fmin_hz:g}-{fmax_hz:g} Hz holds too few PSD bins; widen it or record longer")
    power = psd[band].sum(axis=0) * (f[1] - f[0])  # variance in the band per channel
    # A channel at rounding level (a constant after detrending) would add only noise.
    live = (power > 1e-20 * np.mean(x**2, axis=0)) & (power > 1e-12 * float(power.max()))
    if not live.any():
        raise DataError(f"no vibration between {fmin_hz:g} and {fmax_hz:g} Hz: every channel is flat there")
    fb, pb = f[band], psd[band]
    combined = (pb[:, live] / power[live]).sum(axis=1)
    channels = []
    for c in range(x.shape[1]):
        k = int(np.argmax(pb[:, c]))
        med = float(np.median(pb[:, c]))
        channels.append({
            "channel": c,
            "frequency_hz": float(fb[k]),
            "peak_psd": float(pb[k, c]),
            "prominence": float(pb[k, c] / med) if med > 0 else float("inf"),
        })
    f0 = float(fb[int(np.argmax(combined))])
    return {"frequency_hz": f0, "proposed_cutoff_hz": f0, "channels": channels, "psd_freq_hz": f, "psd": psd}
