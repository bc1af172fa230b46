"""Success models from recorded force data (SAIL, seed 004, section III-C and eq. 4).

On hardware there is no simulator to say whether a trial succeeded; the wrist wrench it
recorded can.  A trial (one demonstration of a session) becomes a **segment**: its signals
(``wrench_ext``, or ``wrench_base``: the same in the robot's base axes) over time normalised to
[0, 1] and resampled to ``n_samples`` points per feature (SAIL: 50), each point the mean of its
equal bin of normalised time (an average, so the 1 kHz content above the new rate does not
alias).  Two models read segments:

- :class:`TimeGaussianModel`, SAIL's: at every time point and feature one Gaussian of the
  success segments and one of the failures; a segment's probability of each class is the mean
  over time points and features of a per-point probability (eq. 4).  ``score="two-sided"``
  (default) takes the two-sided tail probability ``2 Phi(-|z|)``, ``score="cdf"`` eq. 4's
  printed ``Phi(z)``.  The printed one is one-sided: a sample far above the class mean scores
  1; the paper's reported figures (a success sample belongs to the success model with mean
  0.488 and to the failure model with 0.0018) are those of the two-sided reading, whose mean
  over in-class samples is exactly 0.5.  The decision is SAIL's ``P(success) - P(failure)``
  in [-1, 1] (its Fig. 6).
- a scikit-learn classifier on the same resampled features (:func:`make_classifier`:
  standardised logistic regression, or a random forest), beside it.

:func:`cross_validate` scores both out of fold (scikit-learn's stratified k-fold), with the
ROC and AUC (scikit-learn's) and an interval.  :func:`weight_change_ml` estimates the volume
a container lost from the change of the vertical force between two windows at rest.
:class:`SuccessModel` is the saved file (JSON with checksum, no pickle).  This module names
no task; ``forcelfd success-model`` drives it (docs/success-models.md).
"""

from __future__ import annotations

import hashlib
import json
import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.stats import norm
from sklearn.base import BaseEstimator, ClassifierMixin
from sklearn.exceptions import ConvergenceWarning

from .dataset import WRENCH_NAMES as AXES  # the six axes of a wrench signal
from .errors import ConfigError, DataError, NotFittedError, check_number

N_SAMPLES = 50  # SAIL: "resampled to contain 50 samples per feature in each segment"
SIGNALS = ("wrench_ext", "wrench_base")
SCORES = ("two-sided", "cdf")
TARE_S = (0.05, 0.3)  # at rest before the trial, after the filter settled (weight_change_ml's start window)
CLASSIFIERS = ("logistic", "forest")
FORMAT = "forcelfd.success-model"
VERSION = 1
G = 9.81


# --------------------------------------------------------------------------- segments


def time_normalise(X: np.ndarray, n_samples: int = N_SAMPLES) -> np.ndarray:
    """(T, D) samples, evenly spaced in time -> (n_samples, D): the mean of each of
    ``n_samples`` equal bins of normalised time.  A segment must have at least
    ``n_samples`` samples (DataError)."""
    X = np.asarray(X, dtype=np.float64)
    if X.ndim == 1:
        X = X[:, None]
    T = len(X)
    if T < n_samples:
        raise DataError(f"a segment of {T} samples cannot be resampled to {n_samples} points; it is too short")
    edges = np.round(np.linspace(0, T, n_samples + 1)).astype(int)
    sums = np.add.reduceat(X, edges[:-1], axis=0)
    return sums / np.diff(edges)[:, None]


N_SAMPLES_RANGE = (2, 10_000)  # points per feature of a time-normalised trial: what Features takes


def valid_axes(axes) -> bool:
    """``axes`` are some of :data:`AXES`, at least one, each once (:class:`Features`, ``--axes``)."""
    return bool(axes) and all(a in AXES for a in axes) and len(set(axes)) == len(axes)


@dataclass(frozen=True)
class Features:
    """What a segment is made of: ``signals`` (cycle fields, 6 columns each; ``wrench_base``:
    ``wrench_ext`` rotated into the robot's base axes with the recorded ``q``) and
    ``n_samples`` points per feature.  ``window_s``: None (SAIL) time-normalises the whole
    trial; a duration takes only the trial's last ``window_s`` seconds (the whole trial if it
    is shorter), resampled the same way: what the wrench holds once the trial is over, aligned
    to its end whatever the trial's duration (a departure from SAIL, named).  ``tare_s``: None
    (SAIL) reads the signals as recorded; a window ``(start, end)`` in seconds from the trial's
    start subtracts each signal's mean over it, as a sensor tared at rest before the trial
    (:data:`TARE_S`, the weight-change estimate's start window): what changed during the trial,
    whatever the container held at its start (a departure from SAIL, named).  ``axes``: None
    (SAIL's, every axis of each signal) or the wrench axes kept, in :data:`AXES` order
    (``("Fz",)``: a pour's weight alone; a departure, named)."""

    signals: tuple = ("wrench_ext",)
    n_samples: int = N_SAMPLES
    window_s: float | None = None
    tare_s: tuple | None = None
    axes: tuple | None = None

    def __post_init__(self):
        object.__setattr__(self, "signals", tuple(self.signals))
        bad = [s for s in self.signals if s not in SIGNALS]
        if not self.signals or bad:
            raise ConfigError(f"features are {', '.join(SIGNALS)}; got {', '.join(self.signals) or 'none'}")
        lo, hi = N_SAMPLES_RANGE
        if not (isinstance(self.n_samples, int) and lo <= self.n_samples <= hi):
            raise ConfigError(f"n_samples must be an integer in [{lo}, {hi}], got {self.n_samples!r}")
        if self.window_s is not None:
            object.__setattr__(self, "window_s", check_number(self.window_s, "the success model's window (s)"))
        if self.tare_s is not None:
            try:
                a, b = (float(v) for v in self.tare_s)
            except (TypeError, ValueError):
                raise ConfigError(f"the tare window is (start, end) in seconds, got {self.tare_s!r}") from None
            if not (math.isfinite(a) and math.isfinite(b) and 0 <= a < b):
                raise ConfigError(f"the tare window needs 0 <= start < end seconds, got ({a}, {b})")
            object.__setattr__(self, "tare_s", (a, b))
        if self.axes is not None:
            axes = tuple(self.axes)
            if not valid_axes(axes):
                raise ConfigError(f"the axes are some of {', '.join(AXES)}, each once; got {', '.join(map(str, axes)) or 'none'}")
            object.__setattr__(self, "axes", tuple(a for a in AXES if a in axes))

    @property
    def columns(self) -> list[int]:
        """The kept columns of each signal's six."""
        return list(range(6)) if self.axes is None else [AXES.index(a) for a in self.axes]

    @property
    def names(self) -> list[str]:
        axes = AXES if self.axes is None else self.axes
        return [f"{a}" if len(self.signals) == 1 else f"{s}.{a}" for s in self.signals for a in axes]

    def signal(self, demo, name: str) -> np.ndarray:
        """(T, 6) of ``name`` over one demonstration (a :class:`forcelfd.session.Demo`)."""
        if name == "wrench_ext":
            return demo.array("wrench_ext")
        from .robot import sensor_rotations, wrench_in_base

        return wrench_in_base(demo.array("wrench_ext"), sensor_rotations(_arm(), demo.array("q")))

    def segment(self, demo) -> np.ndarray:
        """(n_samples, D) of one demonstration."""
        X = np.hstack([self.signal(demo, s)[:, self.columns] for s in self.signals])
        t = demo.array("t_ns").reshape(-1)
        if self.tare_s is not None:
            rest = (t >= t[0] + int(round(self.tare_s[0] * 1e9))) & (t < t[0] + int(round(self.tare_s[1] * 1e9)))
            if rest.sum() < 2:
                raise DataError(f"a trial of {(t[-1] - t[0]) * 1e-9:.2f} s has no samples in the tare window "
                                f"{self.tare_s[0]}-{self.tare_s[1]} s; it is too short")
            X = X - X[rest].mean(axis=0)
        if self.window_s is not None:
            X = X[t >= t[-1] - int(round(self.window_s * 1e9))]
        return time_normalise(X, self.n_samples)


_ARM = []


def _arm():
    from .robot import load_arm

    if not _ARM:
        _ARM.append(load_arm())
    return _ARM[0]


@dataclass(frozen=True)
class LabelRule:
    """How a trial's recorded labels (its ``demo_end`` labels: simulation truth written by
    ``forcelfd replay``) give success: the boolean label ``key``, or, with ``within``
    (lo, hi), the numeric label ``key`` lying in [lo, hi]."""

    key: str = "success"
    within: tuple | None = None

    @classmethod
    def parse(cls, text: str) -> "LabelRule":
        """``"success"`` or ``"poured_ml=85:115"``."""
        if "=" not in text:
            return cls(text.strip())
        key, rng = text.split("=", 1)
        try:
            lo, hi = (float(v) for v in rng.split(":"))
        except ValueError:
            raise ConfigError(f"a label rule is KEY or KEY=LO:HI (e.g. poured_ml=85:115); got {text!r}") from None
        if not lo <= hi:
            raise ConfigError(f"label range {text!r}: LO must not exceed HI")
        return cls(key.strip(), (lo, hi))

    def __str__(self) -> str:
        return self.key if self.within is None else f"{self.key}={self.within[0]:g}:{self.within[1]:g}"

    def of(self, labels: dict) -> bool | None:
        """The label of one trial, None when it has none."""
        v = labels.get(self.key)
        if v is None:
            return None
        if self.within is None:
            if isinstance(v, str):
                raise DataError(f"label {self.key} is {v!r}: a success label is true or false")
            return bool(v)
        try:
            return bool(self.within[0] <= float(v) <= self.within[1])
        except (TypeError, ValueError):
            raise DataError(f"label {self.key} is {v!r}, not a number for the range {self}") from None


@dataclass
class Segments:
    """Segments of trials: ``X`` (N, n_samples, D), ``y`` (N,) bool or None per trial when
    unlabelled (``labelled`` selects), ``trials`` (per segment: session, demo, labels)."""

    X: np.ndarray
    y: list
    trials: list = field(default_factory=list)
    skipped: list = field(default_factory=list)

    @property
    def labelled(self) -> np.ndarray:
        return np.array([v is not None for v in self.y], dtype=bool)

    def labels(self) -> np.ndarray:
        """(N_labelled,) bool of the labelled segments."""
        return np.array([v for v in self.y if v is not None], dtype=bool)


def _label_value(text: str):
    """A label table's cell: true / false, a number, or the text itself; empty: no label."""
    t = text.strip()
    if not t:
        return None
    if t.lower() in ("true", "false", "yes", "no"):
        return t.lower() in ("true", "yes")
    try:
        v = float(t)
    except ValueError:
        return t
    return int(v) if v.is_integer() and "." not in t and "e" not in t.lower() else v


def read_label_table(path) -> dict:
    """Labels measured after the trials (on hardware: whether the ball came out, what the
    glass weighed), as a CSV file with a header: ``session`` (a session file's name, or its
    path when two folders hold the same name), ``demo`` (the demonstration's index) and one
    column per label (``true`` / ``false`` or ``yes`` / ``no``, numbers, text; an empty cell:
    none).  Returns
    ``{(session, demo): {label: value}}``; DataError, naming the line, for what cannot be
    read.  The session files themselves are never changed."""
    import csv

    try:
        with open(path, newline="") as fh:
            rows = list(csv.reader(fh))
    except OSError as err:
        raise DataError(f"cannot read label table {path}: {err.strerror}") from err
    except UnicodeDecodeError:
        raise DataError(f"label table {path} is not a text file") from None
    if not rows or [c.strip() for c in rows[0][:2]] != ["session", "demo"] or len(rows[0]) < 3:
        raise DataError(f"label table {path}: the header must be session,demo and at least one label column")
    names = [c.strip() for c in rows[0][2:]]
    if any(not n for n in names) or len(set(names)) != len(names):
        raise DataError(f"label table {path}: every label column needs its own name")
    table = {}
    for line, row in enumerate(rows[1:], start=2):
        if not any(c.strip() for c in row):
            continue
        if len(row) != len(rows[0]):
            raise DataError(f"label table {path} line {line}: {len(row)} cells, the header has {len(rows[0])}")
        try:
            demo = int(row[1])
        except ValueError:
            raise DataError(f"label table {path} line {line}: demo {row[1]!r} is not an index") from None
        key = (row[0].strip(), demo)
        if key in table:
            raise DataError(f"label table {path} line {line}: {key[0]} demo {demo} is labelled twice")
        table[key] = {n: v for n, v in zip(names, map(_label_value, row[2:])) if v is not None}
    return table


def _table_rows_for(table: dict, files) -> dict:
    """``table``'s rows by (file path, demo): a row names its file by name or by path."""
    by_name: dict = {}
    for f in files:
        by_name.setdefault(f.name, []).append(f)
    out = {}
    for (session, demo), labels in table.items():
        p = Path(session)
        match = [f for f in files if f.resolve() == p.resolve()] if len(p.parts) > 1 else by_name.get(p.name, [])
        if not match:
            raise DataError(f"the label table names {session} demo {demo}, which is not among the sessions read")
        if len(match) > 1:
            raise DataError(f"the label table's {session} is in several folders; name it by its path")
        out[(match[0], demo)] = labels
    return out


def read_segments(paths, features: Features = Features(), rule: LabelRule | None = LabelRule(),
                  labels: dict | None = None) -> Segments:
    """Every complete, undamaged demonstration of the session files (folders expanded) as a
    segment; ``rule`` None: unlabelled.  ``labels``: a :func:`read_label_table`, whose rows
    add to (and override) the labels the sessions recorded.  DataError when there is none."""
    from .dataset import session_files
    from .errors import SessionError
    from .session import SessionReader

    files, skipped = session_files(paths)
    extra = {} if not labels else _table_rows_for(labels, files)
    used = set()
    X, y, trials = [], [], []
    for path in files:
        try:
            reader = SessionReader(path)
        except SessionError as err:
            skipped.append(f"{path}: {err}")
            continue
        for d in reader.demos:
            used.add((path, d.index))  # a labelled trial left out below is named in ``skipped``
            if not d.complete or d.damaged:
                skipped.append(f"{path} demo {d.index}: {'damaged' if d.damaged else 'never ended'}")
                continue
            try:
                seg = features.segment(d)
            except DataError as err:
                skipped.append(f"{path} demo {d.index}: {err}")
                continue
            row = extra.get((path, d.index))
            lab = d.labels if row is None else {**d.labels, **row}
            X.append(seg)
            y.append(None if rule is None else rule.of(lab))
            trials.append({"session": str(path), "demo": d.index, "labels": lab})
    unused = [k for k in extra if k not in used]
    if unused:
        raise DataError(f"the label table names {unused[0][0].name} demo {unused[0][1]}, which that session does "
                        "not hold")
    if not X:
        raise DataError("no readable trial in " + ", ".join(map(str, paths))
                        + (f" ({skipped[0]})" if skipped else ""))
    if rule is not None and all(v is None for v in y):
        keys = sorted({k for t in trials for k, v in t["labels"].items() if isinstance(v, (bool, int, float))})
        raise DataError(f"no trial has a {rule.key!r} label; theirs: {', '.join(keys) or 'none'} (--label KEY, or "
                        "--labels CSV for labels measured after the trials)")
    return Segments(np.array(X), y, trials, skipped)


# --------------------------------------------------------------------------- SAIL's model


class TimeGaussianModel(ClassifierMixin, BaseEstimator):
    """SAIL's per-time Gaussian success model (eq. 4) over segments (N, n_samples, D).

    ``score``: "two-sided" (default, ``2 Phi(-|z|)``) or "cdf" (eq. 4's ``Phi(z)``; module
    docstring).  ``min_std``: a floor on every class's standard deviation, relative to the
    feature's standard deviation over both classes at that time (a time point where a class
    never varies must not score infinitely sure); ``eps`` the absolute floor.  Fitted:
    ``mean_`` and ``std_`` (2, n_samples, D), class 0 failure, 1 success.  Also a scikit-learn
    estimator on flattened segments (N, n_samples * D) with ``n_samples`` points: ``fit``,
    ``decision_function``, ``predict``, ``classes_``.
    """

    def __init__(self, n_samples: int = N_SAMPLES, score: str = "two-sided", min_std: float = 0.05,
                 eps: float = 1e-9):
        self.n_samples, self.score, self.min_std, self.eps = n_samples, score, min_std, eps

    def _segments(self, S) -> np.ndarray:
        S = np.asarray(S, dtype=np.float64)
        if S.ndim == 2:
            if S.shape[1] % self.n_samples:
                raise ConfigError(f"{S.shape[1]} features are not whole segments of {self.n_samples} points")
            S = S.reshape(len(S), self.n_samples, -1)
        if S.ndim != 3 or S.shape[1] != self.n_samples:
            raise ConfigError(f"segments must be (N, {self.n_samples}, D), got {S.shape}")
        return S

    def fit(self, S, y) -> "TimeGaussianModel":
        if self.score not in SCORES:
            raise ConfigError(f"score must be one of {', '.join(SCORES)}, got {self.score!r}")
        S = self._segments(S)
        y = np.asarray(y, dtype=bool)
        if len(y) != len(S):
            raise ConfigError(f"{len(S)} segments but {len(y)} labels")
        if min(y.sum(), (~y).sum()) < 2:
            raise DataError(f"a success model needs at least 2 successes and 2 failures; got {y.sum()} and {(~y).sum()}")
        floor = self.min_std * S.std(axis=0) + self.eps
        self.mean_ = np.stack([S[~y].mean(axis=0), S[y].mean(axis=0)])
        self.std_ = np.maximum(np.stack([S[~y].std(axis=0, ddof=1), S[y].std(axis=0, ddof=1)]), floor)
        self.classes_ = np.array([False, True])
        self.n_features_ = S.shape[2]
        return self

    def _check(self):
        if not hasattr(self, "mean_"):
            raise NotFittedError("this TimeGaussianModel is not fitted; call fit() first")

    def point_probabilities(self, S) -> np.ndarray:
        """(N, 2, n_samples, D): each point's probability under the failure (0) and success
        (1) Gaussians of its time and feature."""
        self._check()
        S = self._segments(S)
        if S.shape[2] != self.n_features_:
            raise ConfigError(f"the model reads {self.n_features_} features, these segments have {S.shape[2]}")
        z = (S[:, None] - self.mean_[None]) / self.std_[None]
        return 2.0 * norm.cdf(-np.abs(z)) if self.score == "two-sided" else norm.cdf(z)

    def step_probabilities(self, S) -> np.ndarray:
        """(N, 2, n_samples): per time step, the mean over features (failure, success)."""
        return self.point_probabilities(S).mean(axis=3)

    def class_probabilities(self, S) -> np.ndarray:
        """(N, 2): eq. 4's P(failure) and P(success) of each segment (they need not sum to 1)."""
        return self.point_probabilities(S).mean(axis=(2, 3))

    def decision_function(self, S) -> np.ndarray:
        """(N,) ``P(success) - P(failure)`` in [-1, 1]: > 0 reads as success."""
        p = self.class_probabilities(S)
        return p[:, 1] - p[:, 0]

    def predict(self, S) -> np.ndarray:
        return self.decision_function(S) > 0

    def separation(self) -> np.ndarray:
        """(n_samples, D): ``|mean_s - mean_f| / sqrt((std_s^2 + std_f^2) / 2)`` per time and
        feature: where and in what the classes differ."""
        self._check()
        return np.abs(self.mean_[1] - self.mean_[0]) / np.sqrt(0.5 * (self.std_[0] ** 2 + self.std_[1] ** 2))

    def to_dict(self) -> dict:
        self._check()
        return {"n_samples": self.n_samples, "score": self.score, "min_std": self.min_std, "eps": self.eps,
                "mean": self.mean_.tolist(), "std": self.std_.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> "TimeGaussianModel":
        m = cls(int(d["n_samples"]), str(d["score"]), float(d["min_std"]), float(d["eps"]))
        mean, std = np.array(d["mean"], dtype=float), np.array(d["std"], dtype=float)
        if mean.ndim != 3 or mean.shape[:2] != (2, m.n_samples) or std.shape != mean.shape:
            raise DataError(f"success model: gaussian mean/std must be (2, {m.n_samples}, D)")
        if not (np.all(np.isfinite(mean)) and np.all(std > 0)):
            raise DataError("success model: gaussian mean must be finite and std positive")
        if m.score not in SCORES:
            raise DataError(f"success model: score must be one of {', '.join(SCORES)}")
        m.mean_, m.std_, m.classes_, m.n_features_ = mean, std, np.array([False, True]), mean.shape[2]
        return m


# --------------------------------------------------------------------------- the classifier beside it


def make_classifier(kind: str = "logistic", seed: int = 0):
    """A scikit-learn classifier of flattened segments: "logistic" (standardised features,
    L2 logistic regression, C = 1) or "forest" (a random forest of 200 trees)."""
    from sklearn.ensemble import RandomForestClassifier
    from sklearn.linear_model import LogisticRegression
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    if kind == "logistic":
        return make_pipeline(StandardScaler(), LogisticRegression(C=1.0, max_iter=5000))
    if kind == "forest":
        return RandomForestClassifier(n_estimators=200, random_state=seed, n_jobs=1)
    raise ConfigError(f"classifier must be one of {', '.join(CLASSIFIERS)}, got {kind!r}")


def _scores_of(model, X) -> np.ndarray:
    if hasattr(model, "decision_function"):
        return model.decision_function(X)
    return model.predict_proba(X)[:, 1]


def auc_interval(auc: float, n_pos: int, n_neg: int, z: float = 1.96) -> list[float]:
    """Hanley and McNeil's (1982) normal interval of an AUC from ``n_pos`` and ``n_neg``
    (clipped to [0, 1]; it is degenerate at AUC 1, where the accuracy's exact interval says
    more)."""
    q1, q2 = auc / (2 - auc), 2 * auc * auc / (1 + auc)
    var = (auc * (1 - auc) + (n_pos - 1) * (q1 - auc * auc) + (n_neg - 1) * (q2 - auc * auc)) / (n_pos * n_neg)
    se = math.sqrt(max(var, 0.0))
    return [max(0.0, auc - z * se), min(1.0, auc + z * se)]


def roc_figures(y, scores, threshold: float) -> dict:
    """AUC (scikit-learn), its interval, the ROC curve and the accuracy at ``threshold``
    (score > threshold reads as success) with its exact 95 % interval."""
    from sklearn.metrics import roc_auc_score, roc_curve

    from .stats import interval

    y = np.asarray(y, dtype=bool)
    scores = np.asarray(scores, dtype=float)
    auc = float(roc_auc_score(y, scores))
    fpr, tpr, _ = roc_curve(y, scores)
    right = int(((scores > threshold) == y).sum())
    return {"auc": auc, "auc_ci95": auc_interval(auc, int(y.sum()), int((~y).sum())),
            "accuracy": right / len(y), "correct": right, "n": int(len(y)), "accuracy_ci95": interval(right, len(y)),
            "roc": {"fpr": fpr.tolist(), "tpr": tpr.tolist()}}


def cross_validate(S: np.ndarray, y, folds: int = 5, seed: int = 0, classifier: str = "logistic",
                   score: str = "two-sided") -> dict:
    """Out-of-fold scores of SAIL's model and the classifier on segments ``S`` (N, n, D)
    with labels ``y``: stratified ``folds``-fold cross-validation (scikit-learn, shuffled with
    ``seed``; fewer folds when a class has fewer members, at least 2), each model's
    :func:`roc_figures` and its out-of-fold scores."""
    from sklearn.model_selection import StratifiedKFold, cross_val_predict

    S = np.asarray(S, dtype=float)
    y = np.asarray(y, dtype=bool)
    k = min(folds, int(y.sum()), int((~y).sum()))
    if k < 2:
        raise DataError(f"cross-validation needs at least 2 successes and 2 failures; got {y.sum()} and {(~y).sum()}")
    cv = StratifiedKFold(n_splits=k, shuffle=True, random_state=seed)
    flat = S.reshape(len(S), -1)
    out = {"folds": k, "n": int(len(y)), "successes": int(y.sum()), "failures": int((~y).sum())}
    gauss = TimeGaussianModel(S.shape[1], score)
    models = {"gaussian": (gauss, 0.0), classifier: (make_classifier(classifier, seed),
                                                       0.0 if classifier == "logistic" else 0.5)}
    for name, (model, thr) in models.items():
        method = "decision_function" if hasattr(model, "decision_function") else "predict_proba"
        s = cross_val_predict(model, flat, y, cv=cv, method=method)
        s = s[:, 1] if s.ndim == 2 else s
        out[name] = roc_figures(y, s, thr) | {"scores": s.tolist()}
    return out


# --------------------------------------------------------------------------- which label to ask for

STRATEGIES = ("informative", "least-sampled")


LABEL_MODELS = ("gaussian", "logistic")


def _label_model(kind: str, S, y, score: str):
    """(predict, probabilities) of a model fitted on S, y: ``probabilities(X)`` (N, 2), column
    0 P(failure), 1 P(success), as :meth:`TimeGaussianModel.class_probabilities`."""
    if kind == "gaussian":
        m = TimeGaussianModel(S.shape[1], score).fit(S, y)
        return m.predict, m.class_probabilities
    m = make_classifier("logistic").fit(S.reshape(len(S), -1), y)  # classes_ sorted: [False, True]
    return (lambda X: m.predict(X.reshape(len(X), -1))), (lambda X: m.predict_proba(X.reshape(len(X), -1)))


def label_curve(S: np.ndarray, y, strategy: str, groups=None, n_start: int = 4, seed: int = 0,
                score: str = "two-sided", model: str = "gaussian") -> list[dict]:
    """Pool-based label choice with SAIL's model: start from ``n_start`` labels drawn at
    random (half successes, half failures: the model needs two of each), then ask for one
    label at a time until the pool is labelled, refitting after each.  ``strategy``:
    "informative" (SAIL: the unlabelled segment with the smallest ``|P(failure) - P(success)|``)
    or "least-sampled" (an unlabelled segment of the ``groups`` value with the fewest labels
    so far, at random among ties; ``groups`` None: every segment its own, i.e. at random).
    ``model``: "gaussian" (SAIL's :class:`TimeGaussianModel`) or "logistic" (the classifier
    of :func:`make_classifier`, a departure: it both chooses and is scored).  Returns per step
    ``labels`` and the model's ``accuracy`` over the whole pool."""
    if strategy not in STRATEGIES:
        raise ConfigError(f"strategy must be one of {', '.join(STRATEGIES)}, got {strategy!r}")
    if model not in LABEL_MODELS:
        raise ConfigError(f"the label model must be one of {', '.join(LABEL_MODELS)}, got {model!r}")
    S, y = np.asarray(S, dtype=float), np.asarray(y, dtype=bool)
    groups = np.arange(len(y)) if groups is None else np.asarray(groups)
    rng = np.random.default_rng(seed)
    half = n_start // 2
    if min(y.sum(), (~y).sum()) < max(half, 2):
        raise DataError(f"a label curve needs at least {max(half, 2)} successes and failures in the pool")
    labelled = list(rng.choice(np.flatnonzero(y), half, replace=False)) + \
        list(rng.choice(np.flatnonzero(~y), n_start - half, replace=False))
    curve = []
    while True:
        predict, probabilities = _label_model(model, S[labelled], y[labelled], score)
        curve.append({"labels": len(labelled), "accuracy": float((predict(S) == y).mean())})
        rest = np.setdiff1d(np.arange(len(y)), labelled)
        if not len(rest):
            return curve
        if strategy == "informative":
            p = probabilities(S[rest])
            pick = rest[int(np.argmin(np.abs(p[:, 0] - p[:, 1])))]
        else:
            counts = {g: 0 for g in np.unique(groups)}
            for i in labelled:
                counts[groups[i]] += 1
            c = np.array([counts[groups[i]] for i in rest])
            pick = rng.choice(rest[c == c.min()])
        labelled.append(int(pick))


def label_curves(S: np.ndarray, y, groups=None, repeats: int = 10, n_start: int = 4, seed: int = 0,
                 model: str = "gaussian") -> dict:
    """:func:`label_curve` of both strategies from the same ``repeats`` random starts: per
    strategy the mean and standard deviation of the accuracy at each label count, the area
    under each repeat's curve (its mean accuracy over the label counts) and the labels at
    which the mean curve first reaches the least-sampled curve's final mean (``labels_to_goal``;
    with every label both strategies fit the same model, so this is the whole pool's accuracy)
    and its best mean (``labels_to_best``: the best the least-sampled choice does);
    ``test``: Wilcoxon's signed-rank test of the paired areas (scipy; two-sided)."""
    from scipy.stats import wilcoxon

    out = {"repeats": repeats, "n_start": n_start, "pool": int(len(y)), "model": model}
    areas = {}
    for strategy in STRATEGIES:
        acc = np.array([[c["accuracy"] for c in label_curve(S, y, strategy, groups, n_start, seed + r, model=model)]
                        for r in range(repeats)])
        areas[strategy] = acc.mean(axis=1)
        out[strategy] = {"labels": list(range(n_start, n_start + acc.shape[1])), "mean": acc.mean(axis=0).tolist(),
                         "sd": acc.std(axis=0, ddof=1).tolist() if repeats > 1 else None,
                         "area_mean": float(areas[strategy].mean())}
    goal, best = out["least-sampled"]["mean"][-1], max(out["least-sampled"]["mean"])
    for strategy in STRATEGIES:
        m = np.array(out[strategy]["mean"])
        for key, level in (("labels_to_goal", goal), ("labels_to_best", best)):
            hit = np.flatnonzero(m >= level - 1e-12)
            out[strategy][key] = int(out[strategy]["labels"][hit[0]]) if len(hit) else None
    out["goal_accuracy"], out["best_accuracy"] = goal, best
    diff = areas["informative"] - areas["least-sampled"]
    out["test"] = ({"test": "wilcoxon signed-rank, paired areas", "p": float(wilcoxon(diff).pvalue),
                    "median_difference": float(np.median(diff))} if repeats > 1 and np.any(diff != 0) else None)
    return out


def plot_label_curves(ax, curves: dict) -> None:
    """Accuracy against the number of labels, both strategies (mean +/- sd)."""
    for strategy in STRATEGIES:
        c = curves[strategy]
        x, m = np.array(c["labels"]), np.array(c["mean"])
        ax.plot(x, m, label=strategy)
        if c["sd"] is not None:
            sd = np.array(c["sd"])
            ax.fill_between(x, m - sd, m + sd, alpha=0.2)
    ax.set_xlabel("labels")
    ax.set_ylabel("accuracy over the pool")
    ax.set_title(f"label choice, {curves['repeats']} random starts, pool of {curves['pool']}")
    ax.legend(loc="lower right", fontsize=8)


# --------------------------------------------------------------------------- volume from weight


def weight_change_ml(force_up_n: np.ndarray, t_s: np.ndarray, density_kg_m3: float,
                     start_s: tuple = TARE_S, end_s: float = 0.3) -> dict:
    """The volume a held container lost, from its weight.

    ``force_up_n`` (T,): the force the contents put on the sensor along world up (base-axes
    ``Fz`` of the compensated wrench, whose empty container is removed: ``-m g``), ``t_s``
    (T,) from the trial's start.  The mean of ``start_s`` (a window at rest before the pour,
    after the filter settled) and of the last ``end_s`` seconds (at rest after it) give the
    contents' masses; the loss ``(F_end - F_start) / g / density`` in ml (also the start and
    end contents)."""
    f, t = np.asarray(force_up_n, dtype=float), np.asarray(t_s, dtype=float)
    if not (math.isfinite(density_kg_m3) and density_kg_m3 > 0):
        raise ConfigError(f"density must be a finite number > 0 kg/m^3, got {density_kg_m3!r}")
    a = (t >= start_s[0]) & (t < start_s[1])
    b = t >= t[-1] - end_s
    if a.sum() < 2 or b.sum() < 2:
        raise DataError("a weight-change estimate needs samples in both windows; the trial is too short")
    to_ml = 1e6 / (G * density_kg_m3)
    f0, f1 = float(f[a].mean()), float(f[b].mean())
    return {"start_ml": -f0 * to_ml, "end_ml": -f1 * to_ml, "lost_ml": (f1 - f0) * to_ml}


def demo_weight_change_ml(demo, density_kg_m3: float, **windows) -> dict:
    """:func:`weight_change_ml` of one recorded demonstration (its ``wrench_ext`` in base axes)."""
    from .robot import sensor_rotations, wrench_in_base

    w = wrench_in_base(demo.array("wrench_ext"), sensor_rotations(_arm(), demo.array("q")))
    t = (demo.t_ns - demo.t_ns[0]) * 1e-9
    return weight_change_ml(w[:, 2], t, density_kg_m3, **windows)


def trial_volumes(trials, density_kg_m3: float, strict: bool = True) -> list:
    """:func:`demo_weight_change_ml` of every trial (``Segments.trials`` rows; each session
    read once), in order: ``start_ml``, ``end_ml``, ``lost_ml``.  A trial too short to weigh
    raises DataError, or is None when not ``strict``."""
    from .session import SessionReader

    out, readers = [], {}
    for tr in trials:
        reader = readers.get(tr["session"]) or readers.setdefault(tr["session"], SessionReader(tr["session"]))
        demo = next(d for d in reader.demos if d.index == tr["demo"])
        try:
            out.append(demo_weight_change_ml(demo, density_kg_m3))
        except DataError:
            if strict:
                raise
            out.append(None)
    return out


SPILL_INPUTS = ("start_ml", "lost_ml")


class SpillModel:
    """What a pour spilled beside the glass, learned from labelled trials: the wrist weighs
    what left the container (:func:`weight_change_ml`), not where it went, so the volume in
    the glass is ``lost_ml - spill_ml`` with the spill regressed on what the force does show,
    how full the container was and how much left it (:data:`SPILL_INPUTS`).  A Gaussian
    process (scikit-learn's ``GaussianProcessRegressor``; ``C * RBF`` with a length scale per
    standardised input plus a ``WhiteKernel``, ``normalize_y``; hyperparameters by its
    marginal likelihood, the optimiser's default start).  The file keeps the training points
    and the fitted kernel, so a loaded model predicts as the fitted one (no refit of the
    kernel).  docs/success-models.md, "The volume in the glass"."""

    def __init__(self, density_kg_m3: float, label: str = "spilled_ml"):
        self.density_kg_m3 = check_number(density_kg_m3, "the density", unit="kg/m^3")
        self.label = str(label)
        self._gp = None

    @staticmethod
    def _kernel(theta=None):
        from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

        k = ConstantKernel(1.0) * RBF(np.ones(len(SPILL_INPUTS))) + WhiteKernel(1e-2)
        return k if theta is None else k.clone_with_theta(np.asarray(theta, dtype=float))

    def _inputs(self, volumes) -> np.ndarray:
        return np.array([[float(v[k]) for k in SPILL_INPUTS] for v in volumes], dtype=float).reshape(-1, len(SPILL_INPUTS))

    def fit(self, volumes, spilled_ml, seed: int = 0) -> "SpillModel":
        """``volumes``: :func:`weight_change_ml` dicts; ``spilled_ml`` (N,) their spill (truth)."""
        from sklearn.gaussian_process import GaussianProcessRegressor

        X, y = self._inputs(volumes), np.asarray(spilled_ml, dtype=float)
        if len(X) != len(y) or len(X) < 3:
            raise DataError(f"a spill model needs at least 3 trials with a {self.label!r} label, got {len(y)}")
        if not (np.isfinite(X).all() and np.isfinite(y).all()):
            raise DataError("a spill model's volumes and labels must be finite")
        Z = self._keep_training(X, y)
        with warnings.catch_warnings(record=True) as caught:  # a length scale at its bound: kept, not printed
            warnings.simplefilter("always", ConvergenceWarning)
            self._gp = GaussianProcessRegressor(self._kernel(), normalize_y=True, random_state=seed).fit(Z, y)
        self.fit_warnings_ = [str(w.message) for w in caught if issubclass(w.category, ConvergenceWarning)]
        self.theta_ = self._gp.kernel_.theta.copy()
        return self

    def _keep_training(self, X: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Keep the training points and their scaler; returns them standardised."""
        self.X_, self.y_ = X, y
        self.mean_, self.scale_ = X.mean(axis=0), X.std(axis=0)
        self.scale_[self.scale_ == 0] = 1.0
        return (X - self.mean_) / self.scale_

    def predict(self, volumes) -> tuple[np.ndarray, np.ndarray]:
        """(spill_ml, spill_sd_ml), each (N,)."""
        if self._gp is None:
            raise NotFittedError("the spill model is not fitted")
        m, s = self._gp.predict((self._inputs(volumes) - self.mean_) / self.scale_, return_std=True)
        return np.asarray(m, dtype=float), np.asarray(s, dtype=float)

    def glass(self, volumes) -> list[dict]:
        """Each trial's ``spill_ml``, ``spill_sd_ml`` and ``glass_ml`` (= lost - spill)."""
        m, s = self.predict(volumes)
        return [{"spill_ml": float(a), "spill_sd_ml": float(b), "glass_ml": float(v["lost_ml"]) - float(a)}
                for v, a, b in zip(volumes, m, s)]

    @property
    def kernel(self) -> str:
        """The fitted kernel, as scikit-learn prints it."""
        if self._gp is None:
            raise NotFittedError("the spill model is not fitted")
        return str(self._gp.kernel_)

    def to_dict(self) -> dict:
        if self._gp is None:
            raise NotFittedError("the spill model is not fitted")
        return {"density_kg_m3": self.density_kg_m3, "label": self.label, "inputs": list(SPILL_INPUTS),
                "X": self.X_.tolist(), "y": self.y_.tolist(), "theta": self.theta_.tolist(),
                "kernel": self.kernel, "fit_warnings": list(getattr(self, "fit_warnings_", []))}

    @classmethod
    def from_dict(cls, d: dict) -> "SpillModel":
        from sklearn.gaussian_process import GaussianProcessRegressor

        if list(d.get("inputs", ())) != list(SPILL_INPUTS):
            raise DataError(f"a spill model on inputs {d.get('inputs')!r}; this forcelfd reads {list(SPILL_INPUTS)}")
        m = cls(float(d["density_kg_m3"]), str(d["label"]))
        X, y = np.asarray(d["X"], dtype=float).reshape(-1, len(SPILL_INPUTS)), np.asarray(d["y"], dtype=float)
        if len(X) != len(y) or len(X) < 3:
            raise DataError("a spill model's training points do not match its labels")
        Z = m._keep_training(X, y)
        m.theta_ = np.asarray(d["theta"], dtype=float)
        m.fit_warnings_ = list(d.get("fit_warnings", []))
        m._gp = GaussianProcessRegressor(cls._kernel(m.theta_), optimizer=None, normalize_y=True).fit(Z, y)
        return m


def cross_validate_glass(volumes, spilled_ml, truth_ml, density_kg_m3: float, tolerance_ml: float = 10.0,
                         folds: int = 5, seed: int = 0, groups=None) -> dict:
    """Out-of-fold glass estimates of :class:`SpillModel` against ``truth_ml`` (the glass):
    k-fold (shuffled, ``seed``) or, with ``groups``, leave-one-group-out (each group, e.g. a
    fill level, predicted by a model that never saw it).  Errors and the count within the
    tolerance, with the exact interval."""
    from sklearn.model_selection import KFold, LeaveOneGroupOut

    volumes, spilled, truth = list(volumes), np.asarray(spilled_ml, dtype=float), np.asarray(truth_ml, dtype=float)
    n = len(volumes)
    if groups is None:
        if folds < 2 or folds > n:
            raise ConfigError(f"{folds} folds for {n} trials: need 2 to {n}")
        splits, how = KFold(folds, shuffle=True, random_state=seed).split(np.zeros(n)), f"{folds}-fold"
    else:
        groups = np.asarray([str(g) for g in groups])
        if len(set(groups)) < 2:
            raise ConfigError("leave-one-group-out needs at least 2 groups")
        splits, how = LeaveOneGroupOut().split(np.zeros(n), groups=groups), "leave-one-group-out"
    glass = np.full(n, np.nan)
    for train, test in splits:
        model = SpillModel(density_kg_m3).fit([volumes[i] for i in train], spilled[train], seed)
        glass[test] = [g["glass_ml"] for g in model.glass([volumes[i] for i in test])]
    return {"split": how, **within_tolerance(glass - truth, tolerance_ml), "glass_ml": glass.tolist()}


def within_tolerance(err_ml, tolerance_ml: float = 10.0) -> dict:
    """Volume errors (ml) against the truth: how many lie within the tolerance (with the exact
    interval), their mean, spread and largest; {} without errors."""
    from .stats import interval

    err = np.asarray(err_ml, dtype=float)
    if not len(err):
        return {}
    k = int((np.abs(err) <= tolerance_ml).sum())
    return {"n": int(len(err)), "tolerance_ml": float(tolerance_ml), "within": k, "within_rate": k / len(err),
            "within_ci95": interval(k, len(err)), "mean_error_ml": float(err.mean()),
            "sd_error_ml": float(err.std(ddof=1)) if len(err) > 1 else None,
            "max_abs_error_ml": float(np.abs(err).max())}


# --------------------------------------------------------------------------- the model file


@dataclass
class SuccessModel:
    """A trained success model: the features, the label rule, SAIL's Gaussian model and the
    logistic classifier (its scaler and coefficients), the cross-validation figures and the
    sessions trained on.  ``save`` / ``load``: JSON with a checksum."""

    features: Features
    rule: LabelRule
    gaussian: TimeGaussianModel
    logistic: dict
    evaluation: dict = field(default_factory=dict)
    task: str | None = None
    trained_on: list = field(default_factory=list)
    spill: SpillModel | None = None

    @classmethod
    def train(cls, segs: Segments, features: Features, rule: LabelRule, score: str = "two-sided",
              folds: int = 5, seed: int = 0, task: str | None = None, trained_on=()) -> "SuccessModel":
        S, y = segs.X[segs.labelled], segs.labels()
        evaluation = cross_validate(S, y, folds, seed, "logistic", score)
        for name in ("gaussian", "logistic"):
            evaluation[name].pop("scores")
        g = TimeGaussianModel(features.n_samples, score).fit(S, y)
        clf = make_classifier("logistic", seed).fit(S.reshape(len(S), -1), y)
        scaler, lr = clf[0], clf[-1]
        logistic = {"mean": scaler.mean_.tolist(), "scale": scaler.scale_.tolist(), "coef": lr.coef_[0].tolist(),
                    "intercept": float(lr.intercept_[0])}
        return cls(features, rule, g, logistic, evaluation, task, list(trained_on))

    def logistic_scores(self, S) -> np.ndarray:
        """(N,) the logistic classifier's log-odds of success."""
        L = self.logistic
        flat = np.asarray(S, dtype=float).reshape(len(S), -1)
        if flat.shape[1] != len(L["coef"]):
            raise ConfigError(f"the model reads {len(L['coef'])} values a segment, these have {flat.shape[1]}")
        return ((flat - np.array(L["mean"])) / np.array(L["scale"])) @ np.array(L["coef"]) + L["intercept"]

    def apply(self, segs: Segments, by: str = "gaussian", volumes: list | None = None) -> list[dict]:
        """One score per segment: ``success`` (the model's, ``source`` "model", decided by
        ``by``: "gaussian" or "logistic"), both models' scores and, when the trial carries
        the label, the simulation's truth (``truth``, source "simulation").  ``volumes``: the
        trials' :func:`trial_volumes` at the spill model's density when the caller has already
        weighed them (None: weighed here)."""
        if by not in ("gaussian", "logistic"):
            raise ConfigError(f"decide by gaussian or logistic, got {by!r}")
        glass = self._glass(segs, volumes)
        p = self.gaussian.class_probabilities(segs.X)
        lo = self.logistic_scores(segs.X)
        rows = []
        for i, tr in enumerate(segs.trials):
            d = p[i, 1] - p[i, 0]
            ok = bool(d > 0) if by == "gaussian" else bool(lo[i] > 0)
            row = {"session": tr["session"], "demo": tr["demo"], "success": ok, "source": "model", "by": by,
                   "p_success": float(p[i, 1]), "p_failure": float(p[i, 0]), "gaussian_score": float(d),
                   "logistic_p": float(1.0 / (1.0 + math.exp(-float(np.clip(lo[i], -700, 700)))))}
            truth = self.rule.of(tr["labels"])
            if truth is not None:
                row["truth"] = {"success": truth, "source": "simulation", "label": str(self.rule)}
            if glass is not None:
                row["volume"] = glass[i]
            rows.append(row)
        return rows

    def _glass(self, segs: Segments, volumes: list | None = None) -> list | None:
        """With a spill model, each trial's volumes (source "model"): what left the container
        by weight and what of it reached the glass; None for a trial too short to weigh."""
        if self.spill is None:
            return None
        if volumes is None:
            volumes = trial_volumes(segs.trials, self.spill.density_kg_m3, strict=False)
        elif len(volumes) != len(segs.trials):
            raise DataError(f"{len(volumes)} weighed volumes for {len(segs.trials)} trials")
        weighed = [v for v in volumes if v is not None]
        glass = iter(self.spill.glass(weighed) if weighed else [])  # one prediction for all the trials
        return [None if v is None else {**v, **next(glass), "source": "model"} for v in volumes]

    # -- file ------------------------------------------------------------------------
    def to_dict(self) -> dict:
        body = {"format": FORMAT, "version": VERSION, "task": self.task,
                "features": {"signals": list(self.features.signals), "n_samples": self.features.n_samples,
                             **({} if self.features.window_s is None else {"window_s": self.features.window_s}),
                             **({} if self.features.tare_s is None else {"tare_s": list(self.features.tare_s)}),
                             **({} if self.features.axes is None else {"axes": list(self.features.axes)})},
                "label": {"key": self.rule.key, "within": None if self.rule.within is None else list(self.rule.within)},
                "gaussian": self.gaussian.to_dict(), "logistic": self.logistic, "evaluation": self.evaluation,
                "trained_on": self.trained_on}
        if self.spill is not None:
            body["spill"] = self.spill.to_dict()
        return body | {"checksum": _checksum(body)}

    def save(self, path) -> None:
        from .jsonio import json_default

        Path(path).write_text(json.dumps(self.to_dict(), default=json_default) + "\n")

    @classmethod
    def load(cls, path) -> "SuccessModel":
        try:
            text = Path(path).read_text()
        except OSError as err:
            raise DataError(f"cannot read success model {path}: {err.strerror}") from err
        except UnicodeDecodeError:
            raise DataError(f"{path} is not a forcelfd success model (not text)") from None
        return cls.from_text(text, str(path))

    @classmethod
    def from_text(cls, text: str, source: str = "success model") -> "SuccessModel":
        from .jsonio import parse_document

        d = parse_document(text)
        if not isinstance(d, dict) or d.get("format") != FORMAT:
            raise DataError(f"{source} is not a forcelfd success model")
        if d.get("version") != VERSION:
            raise DataError(f"{source}: success model version {d.get('version')!r}; this forcelfd reads {VERSION}")
        body = {k: v for k, v in d.items() if k != "checksum"}
        if d.get("checksum") != _checksum(body):
            raise DataError(f"{source}: checksum mismatch (the file was changed or damaged)")
        try:
            window, tare, axes = (d["features"].get(k) for k in ("window_s", "tare_s", "axes"))
            feats = Features(tuple(d["features"]["signals"]), int(d["features"]["n_samples"]),
                             None if window is None else float(window), None if tare is None else tuple(tare),
                             None if axes is None else tuple(axes))
            lab = d["label"]
            rule = LabelRule(str(lab["key"]), None if lab["within"] is None else tuple(map(float, lab["within"])))
            g = TimeGaussianModel.from_dict(d["gaussian"])
            L = d["logistic"]
            n = len(L["coef"])
            if g.n_features_ != len(feats.names) or g.n_samples != feats.n_samples \
                    or n != feats.n_samples * len(feats.names) or len(L["mean"]) != n or len(L["scale"]) != n:
                raise DataError(f"{source}: the models' shapes do not match its features")
            spill = None if d.get("spill") is None else SpillModel.from_dict(d["spill"])
        except (KeyError, TypeError, ValueError) as err:
            raise DataError(f"{source}: bad success model field ({err})") from err
        return cls(feats, rule, g, L, d.get("evaluation", {}), d.get("task"), d.get("trained_on", []), spill)


def load_for_task(path, task: str) -> SuccessModel:
    """:meth:`SuccessModel.load` of ``path`` for trials of ``task`` (ConfigError when the model
    is another task's)."""
    model = SuccessModel.load(path)
    if model.task and model.task != task:
        raise ConfigError(f"{path} is a {model.task} success model, not {task}")
    return model


SCORE_FIELDS = ("success", "source", "by", "p_success", "p_failure", "logistic_p")


def score_trials(model: SuccessModel, results: list[dict], session_of) -> None:
    """Each trial result (in place) gains ``success_source`` "simulation" (its own ``success``
    is the simulation's truth) and, where its recording can be read, ``model_score``: the
    model's verdict from the recorded force (:data:`SCORE_FIELDS`, source "model").
    ``session_of(i, result)`` gives ``(session path, demo index)`` of trial i (index None: the
    session's one trial), or None."""
    cache: dict = {}
    for i, r in enumerate(results):
        r["success_source"] = "simulation"
        where = session_of(i, r)
        if where is None:
            continue
        path, demo = where
        if path not in cache:
            segs = read_segments([path], model.features, model.rule)
            cache[path] = {row["demo"]: row for row in model.apply(segs)}
        rows = cache[path]
        row = rows.get(demo) if demo is not None else next(iter(rows.values()), None)
        if row is not None:
            r["model_score"] = {k: row[k] for k in SCORE_FIELDS}
            if row.get("volume") is not None:
                r["model_score"]["volume"] = row["volume"]


def _checksum(body: dict) -> str:
    from .jsonio import json_default

    return hashlib.sha256(json.dumps(body, sort_keys=True, default=json_default).encode()).hexdigest()


# --------------------------------------------------------------------------- figures


def plot_roc(ax, evaluation: dict, title: str = "") -> None:
    """The out-of-fold ROC of each model in ``evaluation`` (:func:`cross_validate`)."""
    for name, v in evaluation.items():
        if isinstance(v, dict) and "roc" in v:
            ax.plot(v["roc"]["fpr"], v["roc"]["tpr"], drawstyle="steps-post",
                    label=f"{name}: AUC {v['auc']:.3f}")
    ax.plot([0, 1], [0, 1], color="0.7", lw=0.8, ls="--")
    ax.set_xlabel("false positive rate")
    ax.set_ylabel("true positive rate")
    ax.set_title(title or f"success model, {evaluation.get('folds', '?')}-fold cross-validation")
    ax.legend(loc="lower right", fontsize=8)


def plot_separation(ax, model: TimeGaussianModel, names: list[str]) -> None:
    """Where the classes differ: :meth:`TimeGaussianModel.separation` per feature over
    normalised time."""
    sep = model.separation()
    t = (np.arange(model.n_samples) + 0.5) / model.n_samples
    for j, name in enumerate(names):
        ax.plot(t, sep[:, j], label=name)
    ax.set_xlabel("normalised time")
    ax.set_ylabel("class separation (d')")
    ax.legend(fontsize=7, ncol=2)


__all__ = ["CLASSIFIERS", "Features", "LabelRule", "N_SAMPLES", "SCORES", "SIGNALS", "STRATEGIES", "Segments",
           "SuccessModel", "TimeGaussianModel", "auc_interval", "cross_validate", "demo_weight_change_ml",
           "label_curve", "label_curves", "make_classifier", "plot_label_curves", "plot_roc", "plot_separation",
           "read_segments", "roc_figures", "time_normalise", "weight_change_ml"]
