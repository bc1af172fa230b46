"""Confidence in [0, 1] per learner, for the arbitration of a teaching session (issue 22).

Seed 001's arbitrator runs the most confident source (teacher present 1.0, default 0.1), so
every learner's confidence must be a number on the same scale, bounded, high where the learner
has seen data like the input and low far from it.

- **GMRa** (:class:`LikelihoodConfidence`): the input's log predictive density under the
  policy's HMM, ``log p(x_t | x_1..t-1)`` (:attr:`forcelfd.policy.Policy.confidence`; GMR:
  ``log p(x_t)``), calibrated on the training data: ``F`` is the empirical CDF of the same
  quantity over every tick of the training demonstrations (each replayed through the filter
  from its start, as :func:`forcelfd.learn.reproduction_rmse` replays them), and

      confidence = min(1, F(log p) / reference_quantile)

  A log density is in nats of the input's units and says nothing on its own; its rank among the
  training ticks does. ``reference_quantile`` (default 0.1): an input at least as likely as the
  10 % least likely training ticks gets 1; below that it falls linearly in the rank, to 0 at or
  below the least likely training tick.  With the plain CDF (``reference_quantile`` 1) the
  median training input would score 0.5 and one training tick in ten would fall under the
  default's 0.1: the learner would yield on a tenth of what it was taught.  Monotone: a lower
  log density never scores higher (``F`` is non-decreasing).
- **SOGP**: ``1 - var_f(x) / k(x, x)`` (:meth:`forcelfd.sogp.SOGP.confidence`): the fraction of
  the prior variance the data removed; 0 before any data.  Nothing to calibrate: it is already
  a fraction, and it rises with the data seen near x.

numpy only (the teaching loop's tick evaluates it).  The calibration's quantiles are kept
(:data:`N_QUANTILES` of them), so an evaluation is one ``searchsorted``.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np

from .errors import ConfigError, DataError

N_QUANTILES = 1001  # quantiles of the training log densities kept (0, 0.1 %, ..., 100 %)


@dataclass(frozen=True)
class CalibrationConfig:
    """``reference_quantile`` in (0, 1]: the rank among the training ticks at and above which
    the confidence is 1 (module docstring)."""

    reference_quantile: float = 0.1

    def __post_init__(self):
        q = self.reference_quantile
        if not (isinstance(q, (int, float)) and not isinstance(q, bool) and 0.0 < q <= 1.0):
            raise ConfigError(f"reference_quantile must be in (0, 1], got {q!r}")


class LikelihoodCalibration:
    """The empirical CDF of training log densities, as a confidence.

    ``log_densities``: (T,) finite values (nats), the training ticks'.  ``__call__(ll)``: the
    confidence in [0, 1] of one log density (NaN, before a first input: 0).  Raises DataError
    for fewer than two finite values."""

    def __init__(self, log_densities, config: CalibrationConfig | None = None):
        self.config = config or CalibrationConfig()
        ll = np.asarray(log_densities, dtype=float).ravel()
        ll = ll[np.isfinite(ll)]
        if ll.size < 2:
            raise DataError("a confidence calibration needs at least two finite training log densities")
        self.n_samples = int(ll.size)
        self.quantiles = np.quantile(ll, np.linspace(0.0, 1.0, N_QUANTILES))
        self._ref = float(self.config.reference_quantile)
        self._levels = np.linspace(0.0, 1.0, N_QUANTILES)
        self._q_list, self._levels_list = self.quantiles.tolist(), self._levels.tolist()

    def cdf(self, ll: float) -> float:
        """F(ll): the (interpolated) fraction of training ticks with a log density at most ll.
        ``numpy.interp``'s arithmetic on Python floats (the knot at or below ll by bisection,
        ll on a knot its level, else slope times offset plus level): the same numbers, without
        numpy's per-call cost on one value at every learner tick (tested against it)."""
        q = self._q_list
        if not ll > q[0]:  # also NaN
            return 0.0
        if ll >= q[-1]:
            return 1.0
        j = bisect.bisect_right(q, ll) - 1
        x0, lv = q[j], self._levels_list
        if x0 == ll:
            return lv[j]
        return (lv[j + 1] - lv[j]) / (q[j + 1] - x0) * (ll - x0) + lv[j]

    def __call__(self, ll: float) -> float:
        return min(1.0, self.cdf(float(ll)) / self._ref)

    def to_dict(self) -> dict:
        return {"reference_quantile": self._ref, "n_samples": self.n_samples,
                "quantiles": [round(float(v), 6) for v in self.quantiles[::100]]}


def training_log_densities(policy, demos_inputs) -> np.ndarray:
    """(T,) the policy's per-tick log density over training demonstrations: each of
    ``demos_inputs`` (a list of (T_i, Dx) input arrays) from a :meth:`reset`, as the loop
    feeds them.  Resets the policy afterwards."""
    out = []
    for X in demos_inputs:
        X = np.asarray(X, dtype=float)
        if X.ndim != 2 or X.shape[1] != len(policy.input_names):
            raise DataError(f"training inputs must be (T, {len(policy.input_names)}), got {X.shape}")
        policy.reset()
        for x in X:
            policy.step(x)
            out.append(policy.confidence)
    policy.reset()
    return np.asarray(out, dtype=float)


class LikelihoodConfidence:
    """A policy's calibrated confidence: ``confidence(log_density)`` with the calibration
    fitted by :meth:`fit` on the training inputs."""

    def __init__(self, calibration: LikelihoodCalibration):
        self.calibration = calibration

    @classmethod
    def fit(cls, policy, demos_inputs, config: CalibrationConfig | None = None) -> "LikelihoodConfidence":
        return cls(LikelihoodCalibration(training_log_densities(policy, demos_inputs), config))

    def __call__(self, log_density: float) -> float:
        if not math.isfinite(log_density):
            return 0.0
        return self.calibration(log_density)


__all__ = ["CalibrationConfig", "LikelihoodCalibration", "LikelihoodConfidence", "training_log_densities"]
