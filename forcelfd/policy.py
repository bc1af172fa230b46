"""Policy files: a trained skill as one self-describing JSON file (no pickle, no code).

The file holds the format name and version, the task, the regression (``gmra`` or ``gmr``),
the tick rate, input and output names with where each input comes from (a signal of the loop
and an index into it), the output's ``offset`` (format 2: for each output the input added to
the model's prediction, e.g. pouring learns ``q_cmd(t + 1) - q(t)`` and returns ``q(t)`` plus
it; null when the model predicts the output itself), the scalers, the HMM (``startprob``, ``transmat``, ``means``, ``covars``
in standardised units, inputs first, and the state ``priors`` GMR uses), the feature
selection, the training settings and figures, library versions, the sha256 of every session it
was trained on, and a sha256 ``checksum`` of all of that. Loading parses JSON only, checks
every field's type and shape, the checksum, that the covariances are positive definite and the
probabilities sum to 1, and raises :class:`~forcelfd.errors.PolicyError` with one line saying
what is wrong. Format 1 files (no ``offset``: every model predicted its outputs directly) load
as they always did. Loading imports numpy and :mod:`forcelfd.gmr` only (never hmmlearn).

Format 4 adds the multimap regressions (``docs/multimap.md``): ``switch`` (seed 002's
choice of one HMM state per tick, :class:`forcelfd.multimap.StateSwitch`, on the same
``hmm`` block) and ``roger`` (seed 000's experts, :class:`forcelfd.multimap.RogerPredictor`:
an ``experts`` block with every expert's SOGP and input region; the ``hmm`` block then holds
one Gaussian per expert over the points it was given, which GMR, GMRa and the confidence
read). Format 5 adds the switch's per-state SOGP experts (seed 002's regressor,
:class:`forcelfd.multimap.SOGPSwitch`: an ``experts`` block of kind ``sogp`` with one SOGP per
HMM state and the inputs' training range). A file is written with the lowest version that
holds what it uses, so GMRa and GMR files stay format 3 and the linear switch's format 4.

At load the standardisation is folded into the model (means ``m * s + mu``, covariances
``S C S``): conditioning commutes with affine maps, so the regression is the same and a step
needs no scaling. :attr:`Policy.confidence` is therefore the log density of the input in its
physical units.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import DataError, PolicyError
from .gmr import GMR, GMRa, valid_transition_floor
from .jsonio import json_default, parse_document, read_file, write_file
from .multimap import (STATE_SOGP_KIND, RogerPredictor, SOGPSwitch, StateSwitch, check_roger_block,
                       check_state_sogp_block)

# A policy with SOGP experts keeps each expert's basis vectors and its C matrix: seed 002's
# HDP-HMM on the pouring drinks (20 states, up to 333 basis vectors each) writes 19.5 MB.
MAX_POLICY_BYTES = 64 << 20
_MCAP_MAGIC = b"\x89MCAP"  # a session file given where a policy belongs

FORMAT = "forcelfd.policy"
FORMAT_VERSION = 5  # 2: outputs.offset (learned increments over inputs); 3: hmm.transition_floor;
# 4: the multimap regressions switch and roger, and roger's experts block; 5: the switch's SOGP experts
REGRESSIONS = ("gmra", "gmr", "switch", "roger")
MULTIMAP = ("switch", "roger")  # need format 4
SIGNALS = ("wrench_ext", "wrench_base", "q", "wrench_ext@start", "wrench_base@start")
# The outputs are joint commands: a velocity (``dq_cmd``, rad/s), a target (``q_cmd(t+1)``, rad)
# or one tick's increment of either.  No joint of the arms this drives goes further or faster
# than 2 pi (the UR5's joints turn +/-360 degrees at up to 180 degrees/s, UR5 technical
# specifications); twice that bounds what a trained policy can output, and a file beyond it
# (corrupt or crafted: 1.7e308 is clamped to the joint limits and looks like motion) is refused.
OUTPUT_BOUND = 4.0 * math.pi


@dataclass(eq=False)
class Policy:
    """A trained policy. Arrays: ``input_mean``/``input_scale`` (Dx,), ``output_mean``/
    ``output_scale`` (Dy,), ``startprob`` (N,), ``transmat`` (N, N), ``means`` (N, D),
    ``covars`` (N, D, D), ``priors`` (N,) with D = Dx + Dy, model in standardised units.
    ``input_sources``: one ``[signal, index]`` per input, signal in ``wrench_ext`` (sensor frame),
    ``wrench_base`` (the same wrench in base axes, the paper's robot frame) or ``q``, or
    ``wrench_ext@start`` / ``wrench_base@start``: that wrench as it was at the first
    :meth:`inputs_from` after :meth:`reset` (format 2).
    ``output_offset``: None (the model predicts the outputs) or one input index per output,
    whose value is added to the model's prediction (the model learned ``y - x[offset]``;
    ``output_mean``/``output_scale`` and the HMM's output columns are then that increment's).
    ``output_range``: None or ``[low, high]`` (two lists of Dy): every output is clipped to it
    (pouring: the joint targets the teacher commanded, so that a regression extrapolating past
    the demonstrations cannot command a joint where no demonstration went).
    ``transition_floor``: GMRa's filter runs on ``(1 - eps) A + eps / N`` (and pi likewise),
    see :class:`forcelfd.gmr.GMRa`; 0 (files before format 3) is the HMM as fitted.
    ``experts``: None, or (regression ``roger``, format 4) ROGER's experts in standardised units
    (:func:`forcelfd.multimap.check_roger_block` gives the fields), or (regression ``switch``,
    format 5) one SOGP per HMM state, kind ``sogp``
    (:func:`forcelfd.multimap.check_state_sogp_block`).

    Use: ``p = Policy.load(path); p.reset(); y = p.step(x)`` once per tick at ``rate_hz``,
    ``x`` (Dx,) in physical units in the order of ``input_names`` (see :meth:`inputs_from`).
    """

    task: str
    regression: str
    rate_hz: float
    input_names: list[str]
    input_sources: list[list]
    output_names: list[str]
    output_signal: str
    input_mean: np.ndarray
    input_scale: np.ndarray
    output_mean: np.ndarray
    output_scale: np.ndarray
    startprob: np.ndarray
    transmat: np.ndarray
    means: np.ndarray
    covars: np.ndarray
    priors: np.ndarray
    features: dict = field(default_factory=dict)
    training: dict = field(default_factory=dict)
    sessions: list = field(default_factory=list)
    versions: dict = field(default_factory=dict)
    output_offset: list | None = None
    output_range: list | None = None
    transition_floor: float = 0.0
    experts: dict | None = None

    def __post_init__(self):
        self._regressor = None
        self._build()

    # -- running -----------------------------------------------------------------------
    def reset(self) -> None:
        """Start an execution (GMRa: alpha back to pi; ``@start`` inputs are taken afresh)."""
        self._regressor.reset()
        self._start = None

    def step(self, x) -> np.ndarray:
        """Output (Dy,) in physical units for the input ``x`` (Dx,) in physical units."""
        y = self._regressor.step(x)
        if self._offset is not None:
            y += np.asarray(x, dtype=float)[self._offset]
        if self._range is not None:
            np.clip(y, self._range[0], self._range[1], out=y)
        return y

    @property
    def confidence(self) -> float:
        """log p(x_t | x_1..t-1) (GMRa) or log p(x_t) (GMR) of the last input, physical units."""
        return self._regressor.confidence

    @property
    def regressor(self):
        """The run-time regressor (:class:`forcelfd.gmr.GMRa`, ``GMR``,
        :class:`forcelfd.multimap.StateSwitch`, ``SOGPSwitch``, ``RogerPredictor``), to read
        its state (e.g. ``chosen``) after a step."""
        return self._regressor

    @property
    def state_weights(self) -> np.ndarray:
        """(N,) weights of the HMM states at the last step (GMRa: the forward variable)."""
        return self._regressor.weights

    def inputs_from(self, **signals) -> np.ndarray:
        """The input vector from the loop's signals, e.g. ``inputs_from(wrench_ext=w, q=q)``.

        ``wrench_base``, when the policy needs it and it is not given, is computed from
        ``wrench_ext`` and ``R_world_sensor`` (3, 3), or from ``wrench_ext`` and ``q`` by forward
        kinematics, as the dataset did for training. An ``@start`` source (``wrench_base@start``)
        reads the same signal but keeps the value of the first call after :meth:`reset`: the
        wrench at the start of the execution (how full the bottle was).
        """
        if "wrench_base" not in signals and "wrench_ext" in signals and self._needs_base:
            signals["wrench_base"] = self._to_base(signals["wrench_ext"], signals.get("R_world_sensor"), signals.get("q"))
        try:
            x = np.array([float(signals[s.removesuffix("@start")][i]) for s, i in self.input_sources])
        except KeyError as err:
            raise DataError(f"this policy needs the signal {err.args[0]!r} "
                            f"(inputs: {', '.join(self.input_names)})") from None
        if self._start_idx.size:  # the first call after reset() fixes the @start inputs
            if self._start is None:
                self._start = x[self._start_idx].copy()
            x[self._start_idx] = self._start
        return x

    @property
    def _needs_base(self) -> bool:
        return any(s.removesuffix("@start") == "wrench_base" for s, _ in self.input_sources)

    @staticmethod
    def _to_base(wrench_ext, R_world_sensor, q):
        from .robot import load_arm, sensor_rotations, wrench_in_base

        if R_world_sensor is None:
            if q is None:
                raise DataError("this policy reads the wrench in base axes: give R_world_sensor or q with wrench_ext")
            R_world_sensor = sensor_rotations(load_arm(), q)[0]
        return wrench_in_base(wrench_ext, R_world_sensor)

    @property
    def n_states(self) -> int:
        return len(self.startprob)

    # -- files -------------------------------------------------------------------------
    def to_dict(self) -> dict:
        body = {
            "format": FORMAT,
            "format_version": 5 if self._state_sogp_block() else 4 if self.regression in MULTIMAP else 3,
            "task": self.task, "regression": self.regression, "rate_hz": self.rate_hz,
            "inputs": {"names": self.input_names, "sources": self.input_sources,
                       "mean": self.input_mean.tolist(), "scale": self.input_scale.tolist()},
            "outputs": {"names": self.output_names, "signal": self.output_signal, "offset": self.output_offset,
                        "range": self.output_range,
                        "mean": self.output_mean.tolist(), "scale": self.output_scale.tolist()},
            "hmm": {"startprob": self.startprob.tolist(), "transmat": self.transmat.tolist(),
                    "means": self.means.tolist(), "covars": self.covars.tolist(), "priors": self.priors.tolist(),
                    "transition_floor": self.transition_floor},
            "features": self.features, "training": self.training, "sessions": self.sessions,
            "versions": self.versions,
        }
        if self.experts is not None:
            body["experts"] = self.experts
        body = json.loads(json.dumps(body, default=json_default, allow_nan=False))
        body["checksum"] = _checksum(body)
        return body

    def save(self, path) -> Path:
        """Write the policy (atomically: a temporary file renamed over ``path``; on a write error
        it is removed and ``path`` is left as it was, :func:`forcelfd.jsonio.write_file`)."""
        path = Path(path)
        # one top-level field per line, each value compact: readable and diffable, not huge
        doc = self.to_dict()
        text = "{\n" + ",\n".join(f" {json.dumps(k)}: {json.dumps(v, allow_nan=False)}" for k, v in doc.items()) + "\n}"
        size = len(text.encode("utf-8")) + 1
        if size > MAX_POLICY_BYTES:
            raise PolicyError(f"the policy would be {size} bytes, more than the {MAX_POLICY_BYTES} a policy file may "
                              f"have; train fewer states or smaller experts")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            write_file(path, text + "\n")
        except OSError as err:
            raise PolicyError(f"cannot write policy file {path}: {err.strerror or err}") from err
        return path

    @classmethod
    def load(cls, path, task: str | None = None) -> "Policy":
        """Read and check a policy file; PolicyError (one line) when it is unusable, or when
        ``task`` is given and the policy is another task's."""
        path = Path(path)
        try:
            raw = read_file(path, MAX_POLICY_BYTES)
        except DataError as err:
            raise PolicyError(f"{path} {err}; give a policy file written by forcelfd train") from None
        except OSError as err:
            raise PolicyError(f"cannot read policy file {path}: {err.strerror or err}") from err
        if raw.startswith(_MCAP_MAGIC):
            raise PolicyError(f"{path} is a session file (MCAP), not a policy; train one from it with "
                              f"forcelfd train {path} --out POLICY.json")
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError:
            raise PolicyError(f"{path} is not a policy file (not text); give a policy file written by "
                              "forcelfd train") from None
        policy = cls.from_text(text, str(path))
        if task is not None and policy.task != task:
            raise PolicyError(f"{path} is a {policy.task} policy, not {task}; pass --task {policy.task} "
                              f"or a {task} policy")
        return policy

    @classmethod
    def from_text(cls, text: str, source: str = "policy") -> "Policy":
        """:meth:`load` of the file's text; ``source`` names it in the messages."""
        try:
            doc = parse_document(text)
        except DataError as err:
            raise PolicyError(f"{source}: {err} (truncated or corrupt); retrain or restore the file") from err
        try:
            return cls.from_dict(doc)
        except PolicyError as err:
            raise PolicyError(f"{source}: {err}") from err

    @classmethod
    def from_dict(cls, doc) -> "Policy":
        if not isinstance(doc, dict) or doc.get("format") != FORMAT:
            raise PolicyError("not a forcelfd policy file (no 'format': 'forcelfd.policy')")
        version = doc.get("format_version")
        if not isinstance(version, int) or version < 1:
            raise PolicyError(f"bad format_version {version!r}")
        if version > FORMAT_VERSION:
            raise PolicyError(f"policy format {version} is newer than this forcelfd reads ({FORMAT_VERSION}); "
                              "upgrade forcelfd")
        try:
            expected = _checksum({k: v for k, v in doc.items() if k != "checksum"})
        except (ValueError, TypeError, RecursionError):  # NaN, inf, a non-JSON value or deep nesting in a dict
            raise PolicyError("the policy holds values JSON cannot (NaN, Infinity or nesting too deep); "
                              "retrain or restore it") from None
        if doc.get("checksum") != expected:
            raise PolicyError("checksum mismatch: the file was modified or corrupted; retrain or restore it")
        task = _typed(doc, "task", str)
        regression = _typed(doc, "regression", str)
        if regression not in REGRESSIONS:
            raise PolicyError(f"unknown regression {regression!r}; this forcelfd knows {', '.join(REGRESSIONS)}")
        if regression in MULTIMAP and version < 4:
            raise PolicyError(f"regression {regression!r} needs format_version 4, the file says {version}")
        rate = _typed(doc, "rate_hz", (int, float))
        if not (0 < rate <= 1000):
            raise PolicyError(f"rate_hz {rate} is out of range (0, 1000]")
        inp, out, hmm = (_typed(doc, k, dict) for k in ("inputs", "outputs", "hmm"))
        in_names, out_names = _names(inp, "inputs"), _names(out, "outputs")
        dx, dy = len(in_names), len(out_names)
        sources = _sources(inp, dx)
        n = len(_typed(hmm, "startprob", list, "hmm.startprob"))
        d = dx + dy
        experts = _optional(doc, "experts", dict) if version >= 4 and "experts" in doc else None
        if experts is not None and experts.get("kind") == STATE_SOGP_KIND and version < 5:
            raise PolicyError(f"per-state SOGP experts need format_version 5, the file says {version}")
        return cls(
            task, regression, float(rate), in_names, sources, out_names, _typed(out, "signal", str, "outputs.signal"),
            _array(inp, "mean", (dx,), "inputs"), _array(inp, "scale", (dx,), "inputs"),
            _array(out, "mean", (dy,), "outputs"), _array(out, "scale", (dy,), "outputs"),
            _array(hmm, "startprob", (n,), "hmm"), _array(hmm, "transmat", (n, n), "hmm"),
            _array(hmm, "means", (n, d), "hmm"), _array(hmm, "covars", (n, d, d), "hmm"),
            _array(hmm, "priors", (n,), "hmm"),
            _optional(doc, "features", dict), _optional(doc, "training", dict), _optional(doc, "sessions", list),
            _optional(doc, "versions", dict),
            _offset(out, version, dx, dy), _range(out, dy), _transition_floor(hmm, version),
            experts,
        )

    # -- internals ---------------------------------------------------------------------
    def _build(self) -> None:
        if np.any(self.input_scale <= 0) or np.any(self.output_scale <= 0):
            raise PolicyError("scaler scales must be positive")
        self._offset, self._start, self._range = None, None, None
        if self.output_range is not None:
            r = np.asarray(self.output_range, dtype=float)
            if r.shape != (2, len(self.output_names)) or not np.all(np.isfinite(r)) or np.any(r[0] > r[1]):
                raise PolicyError(f"output_range must be [low, high] of {len(self.output_names)} finite numbers, low <= high")
            self.output_range, self._range = r.tolist(), r
        self._start_idx = np.array([k for k, (s, _) in enumerate(self.input_sources) if s.endswith("@start")], dtype=int)
        if self.output_offset is not None:
            off = [int(i) for i in self.output_offset]
            if len(off) != len(self.output_names) or not all(0 <= i < len(self.input_names) for i in off):
                raise PolicyError(f"output_offset must give one input index per output, below {len(self.input_names)}")
            self.output_offset, self._offset = off, np.array(off)
        self._check_covariances()
        s = np.concatenate([self.input_scale, self.output_scale])
        m = np.concatenate([self.input_mean, self.output_mean])
        with np.errstate(over="ignore", invalid="ignore"):  # overflow gives inf: the regressor refuses it
            means = self.means * s + m
            covars = self.covars * np.outer(s, s)
        dx = len(self.input_names)
        self._check_outputs(means[:, dx:], np.sqrt(np.abs(np.diagonal(covars, axis1=1, axis2=2)[:, dx:])))
        in_idx, out_idx = np.arange(dx), np.arange(dx, dx + len(self.output_names))
        try:
            if self.regression == "gmra":
                self._regressor = GMRa(self.startprob, self.transmat, means, covars, in_idx, out_idx,
                                       transition_floor=self.transition_floor)
            elif self.regression == "switch" and self._state_sogp_block():
                self._regressor = self._sogp_switch(means, covars, in_idx, out_idx)
            elif self.regression == "switch":
                self._regressor = StateSwitch(self.startprob, self.transmat, means, covars, in_idx, out_idx)
            else:
                self._regressor = GMR(self.priors, means, covars, in_idx, out_idx)
        except DataError as err:
            raise PolicyError(f"the HMM in this policy is unusable: {err}") from err
        if self.regression == "roger":
            self._regressor = self._roger()

    def _state_sogp_block(self) -> bool:
        """The ``experts`` block is per-state SOGPs (kind ``sogp``), not ROGER's."""
        return isinstance(self.experts, dict) and self.experts.get("kind") == STATE_SOGP_KIND

    def _sogp_switch(self, means, covars, in_idx, out_idx) -> SOGPSwitch:
        """The switch with one SOGP per state from the ``experts`` block, checked (shapes,
        finite values, symmetric C, one expert per state, every state's outputs at its own
        basis vectors within :data:`OUTPUT_BOUND` in physical units)."""
        try:
            b = check_state_sogp_block(self.experts, self.n_states, len(self.input_names), len(self.output_names))
        except DataError as err:
            raise PolicyError(f"field 'experts': {err}") from err
        lo, hi = (b[k] * self.input_scale + self.input_mean for k in ("input_low", "input_high"))
        pred = SOGPSwitch(self.startprob, self.transmat, means, covars, in_idx, out_idx, b["states"], b["width"],
                          b["signal_var"], b["noise_var"], lo, hi, self.output_mean, self.output_scale)
        worst = pred.largest_output_at_basis()
        if not worst <= OUTPUT_BOUND:
            raise PolicyError(f"field 'experts' gives an output of {worst:.3g} at a state's own basis vector, "
                              f"beyond any joint's range (|y| <= {OUTPUT_BOUND:.2f} rad or rad/s)")
        return pred

    def _roger(self) -> RogerPredictor:
        """ROGER's regressor from the ``experts`` block, checked (shapes, finite values,
        positive definite gates, sizes bounded, every expert's outputs at its own basis
        vectors within :data:`OUTPUT_BOUND` in physical units)."""
        if self.experts is None or self._state_sogp_block():
            raise PolicyError("regression 'roger' needs the policy's 'experts' block (a ROGER policy)")
        dx, dy = len(self.input_names), len(self.output_names)
        try:
            block = check_roger_block(self.experts, dx, dy)
            pred = RogerPredictor(block["experts"], block["length_scales"], block["signal_var"], block["noise_var"],
                                  block["alpha"], block["context"], self.input_mean, self.input_scale,
                                  self.output_mean, self.output_scale)
            worst = pred.largest_output_at_basis()
        except DataError as err:
            raise PolicyError(f"field 'experts': {err}") from err
        except np.linalg.LinAlgError:
            raise PolicyError("field 'experts': an expert's gate_scale is not positive definite") from None
        if not worst <= OUTPUT_BOUND:
            raise PolicyError(f"field 'experts' gives an output of {worst:.3g} at an expert's own basis vector, "
                              f"beyond any joint's range (|y| <= {OUTPUT_BOUND:.2f} rad or rad/s)")
        return pred


    def _check_covariances(self) -> None:
        """Every state's covariance symmetric and positive definite (what a Gaussian's is);
        the regressor itself only factors the input block."""
        names = self.input_names + self.output_names
        for i, c in enumerate(self.covars):
            if np.max(np.abs(c - c.T)) > 1e-9 * np.max(np.abs(c)):
                raise PolicyError(f"field 'hmm.covars': state {i} is not symmetric")
            var = np.diagonal(c)
            if np.any(var <= 0):
                k = int(np.argmin(var))
                raise PolicyError(f"field 'hmm.covars': state {i} has a variance of {var[k]:.3g} "
                                  f"for {names[k]!r} (a variance is positive)")
            try:
                np.linalg.cholesky(c)
            except np.linalg.LinAlgError:
                raise PolicyError(f"field 'hmm.covars': state {i} is not positive definite") from None

    def _check_outputs(self, means_out, std_out) -> None:
        """The outputs in physical units within :data:`OUTPUT_BOUND` (rad, rad/s)."""
        checks = [("outputs.mean", self.output_mean[None, :]), ("outputs.scale", self.output_scale[None, :]),
                  ("hmm.means", means_out), ("hmm.covars", std_out)]
        if self._range is not None:
            checks.append(("outputs.range", self._range))
        for field_name, a in checks:
            bad = ~(np.abs(a) <= OUTPUT_BOUND)
            if np.any(bad):
                row, k = np.argwhere(bad)[0]
                what = "a standard deviation" if field_name == "hmm.covars" else "a value"
                raise PolicyError(f"field {field_name!r} gives output {self.output_names[k]!r} {what} of "
                                  f"{a[row, k]:.3g}, beyond any joint's range (|y| <= {OUTPUT_BOUND:.2f} rad or rad/s)")


def library_versions() -> dict:
    """Versions of the libraries a policy depends on (read from metadata, nothing imported)."""
    from .provenance import LEARNING, installed_versions

    return installed_versions(LEARNING)


READER_FIELDS = ("features", "training", "sessions", "versions", "checksum")  # the record, not the behaviour


def behaviour_digest(path) -> str:
    """The sha256 of what a policy file makes a controller do: its document less the fields
    for readers only (:data:`READER_FIELDS`: the training record, the sessions' checksums,
    library versions, its own checksum).  Two files with the same digest act the same in
    every trial (the model-size experiment's HMM of the size BIC chose is the main policy's,
    with another training record).  PolicyError when the file is not a policy."""
    body = Policy.load(path).to_dict()
    return _checksum({k: v for k, v in body.items() if k not in READER_FIELDS})


def _checksum(body: dict) -> str:
    canon = json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(canon.encode()).hexdigest()


def _typed(d: dict, key: str, types, where: str | None = None):
    where = where or key
    if key not in d:
        raise PolicyError(f"field {where!r} is missing")
    v = d[key]
    if not isinstance(v, types) or isinstance(v, bool):
        raise PolicyError(f"field {where!r} has the wrong type ({type(v).__name__})")
    return v


def _optional(d: dict, key: str, kind: type):
    """A field for readers only (the training record): absent is empty, present has its type."""
    v = d.get(key, kind())
    if not isinstance(v, kind):
        raise PolicyError(f"field {key!r} has the wrong type ({type(v).__name__}, expected {kind.__name__})")
    return v


def _names(d: dict, where: str) -> list[str]:
    names = _typed(d, "names", list, f"{where}.names")
    if not names or not all(isinstance(n, str) for n in names):
        raise PolicyError(f"field '{where}.names' must be a non-empty list of strings")
    return names


def _sources(d: dict, dx: int) -> list[list]:
    src = _typed(d, "sources", list, "inputs.sources")
    ok = len(src) == dx and all(isinstance(s, list) and len(s) == 2 and s[0] in SIGNALS
                                and _index(s[1]) and 0 <= s[1] < 6 for s in src)
    if not ok:
        raise PolicyError(f"field 'inputs.sources' must list one [signal, index] per input, signal in {SIGNALS}")
    return src


def _index(i) -> bool:
    """An index in a file: an int, not a bool (JSON's true is no index, Python's is 1)."""
    return isinstance(i, int) and not isinstance(i, bool)


def _offset(d: dict, version: int, dx: int, dy: int) -> list | None:
    """``outputs.offset``: absent in format 1 (no offset), required (list or null) from 2."""
    if version < 2:
        return None
    if "offset" not in d:
        raise PolicyError("field 'outputs.offset' is missing")
    off = d["offset"]
    if off is None:
        return None
    ok = isinstance(off, list) and len(off) == dy and all(_index(i) and 0 <= i < dx for i in off)
    if not ok:
        raise PolicyError(f"field 'outputs.offset' must be null or a list of one input index (0..{dx - 1}) per output")
    return off


def _transition_floor(hmm: dict, version: int) -> float:
    if version < 3:
        return 0.0
    eps = _typed(hmm, "transition_floor", (int, float), "hmm.transition_floor")
    if not valid_transition_floor(eps):
        raise PolicyError(f"hmm.transition_floor must be in [0, 1), got {eps!r}")
    return float(eps)


def _range(d: dict, dy: int) -> list | None:
    """``outputs.range``: absent or null (no clipping), or [low, high] with ``dy`` numbers each."""
    r = d.get("range")
    if r is None:
        return None
    ok = (isinstance(r, list) and len(r) == 2 and all(isinstance(v, list) and len(v) == dy for v in r)
          and all(isinstance(x, float) or _index(x) and abs(x) < 2**53 for v in r for x in v))
    if not ok:
        raise PolicyError(f"field 'outputs.range' must be null or [low, high] with {dy} numbers each")
    return r


def _array(d: dict, key: str, shape: tuple, where: str) -> np.ndarray:
    name = f"{where}.{key}"
    if key not in d:
        raise PolicyError(f"field {name!r} is missing")
    try:
        a = np.array(d[key])
    except (TypeError, ValueError):  # ragged
        a = None
    if a is None or a.dtype.kind not in "iuf":  # no strings, booleans or objects (ints past int64)
        raise PolicyError(f"field {name!r} is not a numeric array")
    a = a.astype(float)
    if a.shape != shape:
        raise PolicyError(f"field {name!r} has shape {a.shape}, expected {shape}")
    if not np.all(np.isfinite(a)):
        raise PolicyError(f"field {name!r} holds NaN or inf")
    return a


__all__ = ["Policy", "FORMAT", "FORMAT_VERSION", "library_versions"]
