"""Training sets from session files: per demonstration, the task's inputs and outputs at the
learning rate (paper sections 3 and 4).

- ball-in-box: candidate inputs are the external wrench (compensated, filtered) ``Fx .. Tz``;
  outputs are the commanded joint velocities ``dq1 .. dq6`` (the teacher's action). By default
  (``velocity_target="tick-mean"``) the velocity of a tick is the mean commanded velocity over
  that tick, ``(q_cmd(t + 1 tick) - q_cmd(t)) / tick``: the policy's velocity is held over the
  whole tick, and the instantaneous 1 kHz ``dq_cmd`` carries tremor and IK jitter (35-65 % of
  its variance above 5 Hz on the recorded sessions) that subsampling would alias into the
  target. ``"instant"`` keeps the subsampled ``dq_cmd``.
- pouring: candidate inputs are the same wrench; the current joint positions ``q(t)`` are
  always inputs too (paper footnote 5: they are left out of the MI analysis); outputs are the
  commanded joint positions of the next tick, ``q_cmd(t + 1)``. By default
  (``next_target="increment"``) they are learned as the increment over the current position,
  ``q_cmd(t + 1) - q(t)`` (:meth:`Dataset.targets`), and a policy adds ``q(t)`` back: an
  absolute target is nearly the identity of ``q(t)``, and the HMM's covariance floor then
  limits its precision to about the teacher's step per tick (``docs/learning.md``).

Wrench frame (``wrench_frame``; default per task, ``Task.wrench_frame``): the paper's inputs
are "the sensed forces and torques in the robot's frame", so that Fz is the vertical force (the
ball's weight) and Tx, Ty the torques it makes about horizontal axes; that is pouring's default.
Ball-in-box defaults to the sensor frame: there the ball's weight keeps its direction in base
axes, so the base-frame wrench shows where the ball is but not how the box is tilted, while in
sensor axes the weight's direction shows the tilt too, which the teacher's action depends on
(measured in ``docs/learning.md``: random-start success 35 % base, 65-80 % sensor). The loop records ``wrench_ext`` in the sensor frame;
the dataset re-expresses it in base axes about the sensor origin with ``R_world_sensor`` from
the recorded ``q`` (Pinocchio forward kinematics), signal name ``wrench_base``. A policy computes
the same online (``Policy.inputs_from``). ``"sensor"`` keeps the sensor frame (``wrench_ext``).

Learning rate (``rate_hz``, default 50 Hz, also the policy's tick rate): the recorded wrench
already went through the 7.5 Hz CLS low-pass, whose stopband (-40 dB) starts near 22 Hz; at
50 Hz what folds back onto the task band 0-7.5 Hz comes from 42.5-57.5 Hz, attenuated by 67 dB
or more, so plain subsampling loses nothing the task uses. Plain subsampling (the latest record
at or before each tick of a 50 Hz grid, like a policy reading the loop's signals) is used
rather than ``scipy.signal.decimate``: decimate's extra zero-phase filter would make the
training data differ from what the policy sees online, where only the causal stream exists.
Twenty times fewer samples make the BIC sweep twenty times cheaper (``docs/benchmarks.md``).
"""

from __future__ import annotations

import hashlib
import math
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .errors import ConfigError, DataError, SessionError
from .registry import get_task

WRENCH_NAMES = ("Fx", "Fy", "Fz", "Tx", "Ty", "Tz")
JOINTS = 6
WRENCH_SIGNALS = {"base": "wrench_base", "sensor": "wrench_ext"}
VELOCITY_TARGETS = ("tick-mean", "instant")
NEXT_TARGETS = ("increment", "absolute")


def step_names(output_names) -> list[str]:
    """The names of next targets learned as increments over the state (``q1_next`` ->
    ``q1_step``): :attr:`Dataset.target_names`, a policy's HMM output columns with an offset."""
    return [n.replace("_next", "_step") for n in output_names]


@dataclass(frozen=True)
class DatasetConfig:
    """``task``: a registered task's name (:mod:`forcelfd.registry`); its action kind
    (``Task.action``) says what the outputs are: ``dq_cmd`` tasks (ball-in-box) learn a joint
    velocity, ``q_cmd`` tasks (pouring) the next joint target. ``rate_hz``: learning rate (> 0, at most the
    recording rate). ``skip_failed``: leave out demonstrations labelled ``success: false``.
    ``min_samples``: shortest usable demonstration at the learning rate. ``wrench_frame``:
    ``"base"`` (the paper's robot frame) or ``"sensor"``; None (default): the task's,
    ``Task.wrench_frame`` (``"base"`` for both tasks). ``velocity_target``
    (``dq_cmd`` tasks): ``"tick-mean"`` (default) or ``"instant"``. ``next_target`` (``q_cmd``
    tasks): ``"increment"`` (default) or ``"absolute"``. ``start_inputs`` (``q_cmd`` tasks, default
    ``("Fz",)``): these wrench components as they were at the demonstration's first tick are
    inputs too (``Fz@start``: how full the bottle was; :meth:`Dataset.inputs`); ``()``: none.
    ``joint_inputs`` (``dq_cmd`` tasks, default ``()``): these joints' measured positions
    (numbers 1-6, e.g. ``(4, 6)``: the box's pitch and roll) are inputs too, always on, after
    the wrench (``q_cmd`` tasks always have all six). ``action_lag_s``: the input at tick t is paired with
    the action the teacher took ``action_lag_s`` later (rounded to ticks; each demonstration
    loses its last ticks): ball-in-box the velocity at t + lag, pouring the next target
    ``q(t) + (q_cmd(t + lag + 1) - q(t + lag))``, the step taken then, from here.
    ``end_at_success``: each demonstration labelled ``success: true`` ends at its labelled
    ``duration_s`` from its first record (ball-in-box: the moment the ball left the box),
    without what was recorded after it (``forcelfd teleop`` keeps 0.2 s: the empty box, the
    teacher still); ``None`` (default): the task's ``demo_ends_at_success`` (ball-in-box on,
    pouring off: a drink goes on after its target, the bottle returned)."""

    task: str
    rate_hz: float = 50.0
    skip_failed: bool = True
    min_samples: int = 5
    wrench_frame: str | None = None
    velocity_target: str = "tick-mean"
    next_target: str = "increment"
    start_inputs: tuple = ("Fz",)
    action_lag_s: float = 0.0
    joint_inputs: tuple = ()
    end_at_success: bool | None = None

    def __post_init__(self):
        task = get_task(self.task)
        if not (isinstance(self.rate_hz, (int, float)) and 0 < self.rate_hz <= 1000):
            raise ConfigError(f"rate_hz must be in (0, 1000], got {self.rate_hz!r}")
        if self.end_at_success is None:
            object.__setattr__(self, "end_at_success", bool(task.demo_ends_at_success))
        if not isinstance(self.end_at_success, bool):
            raise ConfigError(f"end_at_success must be True or False, got {self.end_at_success!r}")
        if not isinstance(self.min_samples, int) or self.min_samples < 2:
            raise ConfigError(f"min_samples must be an integer >= 2, got {self.min_samples!r}")
        if self.wrench_frame is None:
            object.__setattr__(self, "wrench_frame", task.wrench_frame)
        if self.wrench_frame not in WRENCH_SIGNALS:
            raise ConfigError(f"wrench_frame must be {' or '.join(WRENCH_SIGNALS)}, got {self.wrench_frame!r}")
        if self.velocity_target not in VELOCITY_TARGETS:
            raise ConfigError(f"velocity_target must be {' or '.join(VELOCITY_TARGETS)}, got {self.velocity_target!r}")
        if not (isinstance(self.start_inputs, (tuple, list)) and all(n in WRENCH_NAMES for n in self.start_inputs)
                and len(set(self.start_inputs)) == len(self.start_inputs)):
            raise ConfigError(f"start_inputs must be distinct wrench names of {WRENCH_NAMES}, got {self.start_inputs!r}")
        if self.next_target not in NEXT_TARGETS:
            raise ConfigError(f"next_target must be {' or '.join(NEXT_TARGETS)}, got {self.next_target!r}")
        if not (isinstance(self.joint_inputs, (tuple, list)) and all(isinstance(j, int) and 1 <= j <= JOINTS for j in self.joint_inputs)
                and len(set(self.joint_inputs)) == len(self.joint_inputs)):
            raise ConfigError(f"joint_inputs must be distinct joint numbers 1-{JOINTS}, got {self.joint_inputs!r}")
        if self.joint_inputs and task.action != "dq_cmd":
            raise ConfigError(f"joint_inputs is for joint-velocity tasks; {self.task} takes every joint position "
                              "already")
        object.__setattr__(self, "joint_inputs", tuple(self.joint_inputs))
        if not (isinstance(self.action_lag_s, (int, float)) and 0 <= self.action_lag_s <= 2.0):
            raise ConfigError(f"action_lag_s must be in [0, 2] s, got {self.action_lag_s!r}")

    @property
    def next_target_task(self) -> bool:
        """The task's action is the next joint target (``q_cmd``), not a joint velocity."""
        return get_task(self.task).action == "q_cmd"

    @property
    def lag_ticks(self) -> int:
        """:attr:`action_lag_s` in learning ticks (rounded)."""
        return int(round(self.action_lag_s * self.rate_hz))

    @property
    def wrench_signal(self) -> str:
        """The loop signal the candidate inputs come from (``Policy.inputs_from`` keyword)."""
        return WRENCH_SIGNALS[self.wrench_frame]


@dataclass
class DemoData:
    """One demonstration at the learning rate. ``wrench``: (T, 6) candidate inputs;
    ``state``: (T, 6) always-on inputs (pouring: q(t)) or (T, 0); ``outputs``: (T, 6).
    ``wrench_signal``: which loop signal ``wrench`` is (``wrench_base`` or ``wrench_ext``).
    ``start_wrench``: (6,) the wrench at the first tick of the execution it belongs to, when
    that is not its own first tick (a teacher's correction within a trial: its ``@start``
    inputs are the trial's, as the policy latched them); None: ``wrench[0]``."""

    session: str
    index: int
    labels: dict
    t_ns: np.ndarray
    wrench: np.ndarray
    state: np.ndarray
    outputs: np.ndarray
    wrench_signal: str = "wrench_base"
    start_wrench: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.t_ns)


@dataclass
class Scaler:
    """Standardisation ``(v - mean) / scale`` per column; (D,) each."""

    mean: np.ndarray
    scale: np.ndarray

    @classmethod
    def fit(cls, A: np.ndarray, min_scale=None) -> "Scaler":
        """Mean and standard deviation of the columns of ``A`` (T, D). ``min_scale`` (D,) or
        None: no column is scaled by less than this (its units); 0 leaves a column alone."""
        mean = A.mean(axis=0)
        scale = A.std(axis=0)
        if min_scale is not None:
            scale = np.maximum(scale, np.broadcast_to(np.asarray(min_scale, dtype=float), scale.shape))
        # a column that never moves (a joint the teacher never used) keeps its units
        scale = np.where(scale > 1e-12 * np.maximum(1.0, np.abs(mean)), scale, 1.0)
        return cls(mean, scale)

    def transform(self, A):
        return (A - self.mean) / self.scale

    def inverse(self, A):
        return A * self.scale + self.mean


@dataclass
class Dataset:
    """Demonstrations of one task. ``candidate_names`` are the MIFS-U candidates (the wrench),
    ``state_names`` the always-on inputs, ``output_names`` the outputs; ``sessions`` holds
    ``{"path", "sha256", "demos"}`` per source file; ``skipped`` what was left out and why.
    ``relative``: the outputs are learned as increments over the state inputs (pouring,
    ``next_target="increment"``: output j minus state j; see :meth:`targets`). ``start_inputs``:
    candidate indices whose values at each demonstration's first tick are inputs too. ``settings``:
    the :class:`DatasetConfig` it was made with, as a dict (recorded in the policy)."""

    task: str
    rate_hz: float
    demos: list[DemoData]
    candidate_names: list[str]
    state_names: list[str]
    output_names: list[str]
    sessions: list[dict] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    wrench_signal: str = "wrench_base"
    relative: bool = False
    settings: dict = field(default_factory=dict)
    start_inputs: list = field(default_factory=list)

    @property
    def lengths(self) -> np.ndarray:
        return np.array([len(d) for d in self.demos])

    @property
    def n_samples(self) -> int:
        return int(self.lengths.sum())

    def candidates(self) -> np.ndarray:
        """(T, 6) stacked candidate inputs of all demonstrations."""
        return np.vstack([d.wrench for d in self.demos])

    def outputs(self) -> np.ndarray:
        """(T, n_out) stacked outputs (what a policy returns: pouring's absolute next targets)."""
        return np.vstack([d.outputs for d in self.demos])

    def targets(self) -> np.ndarray:
        """(T, n_out) what the model learns: the outputs, or with :attr:`relative` the
        increments ``output - state`` (pouring: ``q_cmd(t + 1) - q(t)``, rad per tick)."""
        Y = self.outputs()
        return Y - np.vstack([d.state for d in self.demos]) if self.relative else Y

    @property
    def target_names(self) -> list[str]:
        """Names of the :meth:`targets` columns (``q1_step`` .. for increments)."""
        return step_names(self.output_names) if self.relative else list(self.output_names)

    def inputs(self, selected) -> tuple[np.ndarray, list[str]]:
        """(T, Dx) inputs: the selected candidates (in the given order), the
        :attr:`start_inputs` candidates at the demonstration's first tick (``Fz@start``),
        then the state inputs."""
        selected = list(selected)
        X = np.vstack([self.demo_inputs(d, selected) for d in self.demos])
        names = [self.candidate_names[i] for i in selected] + [f"{self.candidate_names[i]}@start" for i in self.start_inputs]
        return X, names + list(self.state_names)

    def demo_inputs(self, demo, selected) -> np.ndarray:
        """(T, Dx) the inputs of one demonstration (see :meth:`inputs`)."""
        first = demo.wrench[:1] if demo.start_wrench is None else np.asarray(demo.start_wrench, dtype=float)[None]
        start = np.broadcast_to(first[:, list(self.start_inputs)], (len(demo), len(self.start_inputs)))
        return np.hstack([demo.wrench[:, list(selected)], start, demo.state])


def file_sha256(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def load_sessions(paths, config: DatasetConfig) -> Dataset:
    """Read session files (or folders of ``*.mcap``) into a Dataset for ``config.task``.

    Every readable demonstration of every file is used.  Left out, and listed in ``skipped``:
    files that cannot be read (not a session, corrupt beyond recovery) and what the reader
    skipped in the others (damaged chunks), demonstrations of another task, incomplete ones
    (the recording stopped inside them), ones that lost records in a damaged chunk, failed
    ones (when ``skip_failed``), ones shorter than ``min_samples`` and ones whose signals are
    unusable (NaN, times not increasing).  Raises SessionError for a path that does not
    exist or a folder without sessions, DataError when no usable demonstration remains.
    """
    from .session import SessionReader

    files, skipped = session_files(paths)
    demos, sessions, digests = [], [], {}
    for path in files:
        try:
            reader = SessionReader(path)
        except SessionError as err:
            skipped.append(f"{path.name}: {err}")
            continue
        skipped.extend(f"{path.name}: {what}" for what in reader.skipped)
        digest = file_sha256(path)
        if digest in digests:  # a copy of a recording already read would count its demonstrations twice
            skipped.append(f"{path.name}: the same recording as {digests[digest]}, left out")
            continue
        digests[digest] = path.name
        if not reader.demos:
            skipped.append(f"{path.name}: no demonstration" + (" (truncated before its first chunk closed)"
                                                               if reader.truncated and not len(reader.records) else ""))
        used = 0
        for demo in reader.demos:
            why = _skip_reason(demo, config)
            if why is None:
                try:
                    dd = _resample(path, demo, config)
                except (DataError, SessionError) as err:
                    why = str(err).removeprefix(f"{path.name} demo {demo.index}: ")
                else:
                    if len(dd) < config.min_samples:
                        why = f"only {len(dd)} samples at {config.rate_hz:g} Hz"
                    else:
                        demos.append(dd)
                        used += 1
            if why is not None:
                skipped.append(f"{path.name} demo {demo.index}: {why}")
        sessions.append({"path": str(path), "sha256": digest, "demos": used})
    if not demos:
        detail = f" ({'; '.join(skipped[:3])})" if skipped else ""
        raise DataError(f"no usable {config.task} demonstrations in {len(files)} session file(s){detail}")
    return make_dataset(demos, config, sessions, skipped)


def make_dataset(demos: list[DemoData], config: DatasetConfig, sessions=(), skipped=()) -> Dataset:
    """A Dataset of already resampled demonstrations (see :func:`resample`)."""
    if not demos:
        raise DataError("a dataset needs at least one demonstration")
    target = config.next_target_task
    outputs = [f"q{j + 1}_next" for j in range(JOINTS)] if target else [f"dq{j + 1}" for j in range(JOINTS)]
    state = [f"q{j + 1}" for j in range(JOINTS)] if target else [f"q{j}" for j in config.joint_inputs]
    relative = target and config.next_target == "increment"
    return Dataset(config.task, float(config.rate_hz), list(demos), list(WRENCH_NAMES), state, outputs,
                   list(sessions), list(skipped), config.wrench_signal, relative, asdict(config),
                   [WRENCH_NAMES.index(n) for n in config.start_inputs] if target else [])


def session_files(paths) -> tuple[list[Path], list[str]]:
    """The session files named by ``paths`` (files, or folders of ``*.mcap``) and notes on
    what was left out.  A recording killed before it closed left ``NAME.mcap.part``: it is
    renamed to ``NAME.mcap`` first (:func:`forcelfd.session.recover_part`), or read under its
    own name when ``NAME.mcap`` exists; one still being recorded is left out with a note.
    Raises SessionError for a path that does not exist or a folder without sessions."""
    from .session import PART_SUFFIX, is_locked, recover_part

    if isinstance(paths, (str, Path)):
        paths = [paths]
    files, notes = [], []
    for p in map(Path, paths):
        if p.is_dir():
            kept = []
            for part in sorted(p.glob("*.mcap" + PART_SUFFIX)):
                final = part.with_name(part.name.removesuffix(PART_SUFFIX))
                if is_locked(part):
                    notes.append(f"{part.name}: still being recorded, left out")
                elif not recover_part(final) and final.exists():
                    kept.append(part)  # a killed recording of a name that exists: read as it is
            found = sorted(p.glob("*.mcap")) + kept
            if not found:
                raise SessionError(f"folder {p} holds no .mcap session files" + (f" ({'; '.join(notes)})" if notes else ""))
            files.extend(found)
        elif p.exists() or recover_part(p):
            files.append(p)
        else:
            raise SessionError(f"session file {p} does not exist")
    if not files:
        raise ConfigError("give at least one session file or folder")
    seen, once = set(), []
    for f in files:  # a file named twice (or by its folder too) is read once
        key = os.path.realpath(f)
        if key in seen:
            notes.append(f"{f.name}: named twice, read once")
        else:
            seen.add(key)
            once.append(f)
    return once, notes


def _skip_reason(demo, config: DatasetConfig) -> str | None:
    task = demo.labels.get("task")
    if task is not None and task != config.task:
        return f"task {task}"
    if demo.damaged:
        return "records lost in a damaged chunk"
    if not demo.complete:
        return "incomplete (no demo_end)"
    if config.skip_failed and demo.labels.get("success") is False:
        return "labelled success: false"
    if len(demo) < 2:
        return "fewer than 2 records"
    return None


def _resample(path: Path, demo, config: DatasetConfig) -> DemoData:
    """The latest record at or before each tick of a ``rate_hz`` grid from the first record."""
    return resample(path.name, demo.index, demo.labels, demo.t_ns, demo.records, config,
                    names=demo.records.dtype.names)


def resample(source: str, index: int, labels: dict, t_ns, signals, config: DatasetConfig, names=None) -> DemoData:
    """One demonstration at the learning rate from 1 kHz signals.

    ``t_ns`` (T,) increasing record times; ``signals`` maps ``wrench_ext`` and ``q_cmd``
    (ball-in-box with tick-mean velocities, pouring) or ``dq_cmd`` (instant velocities) to
    (T, 6) arrays (a session's record array works as is), plus ``q`` (pouring, base frame).
    Takes the latest record at or before each tick of the ``rate_hz`` grid; a target that
    needs the next tick (tick-mean velocities, next targets) drops the last tick.
    """
    t = np.asarray(t_ns, dtype=np.int64)
    if t.ndim != 1 or len(t) < 2 or np.any(np.diff(t) <= 0):
        raise DataError(f"{source} demo {index}: record times are not increasing")
    source_hz = 1e9 / np.median(np.diff(t))
    if config.rate_hz > source_hz * 1.001:
        raise ConfigError(f"rate_hz {config.rate_hz:g} is above the recording rate ({source_hz:.0f} Hz)")
    need = _needed_signals(config)
    names = list(signals.keys()) if names is None else list(names)
    missing = [n for n in need if n not in names]
    if missing:
        raise SessionError(f"{source} has no field(s) {', '.join(missing)}; it cannot train {config.task}")
    period_ns = int(round(1e9 / config.rate_hz))
    t_end = t[-1]
    if config.end_at_success and labels.get("success") is True:
        duration = labels.get("duration_s")
        if not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0):
            raise DataError(f"{source} demo {index}: ending it at its success needs its duration_s label, got "
                            f"{duration!r}; label it, or train on all it recorded with --no-end-at-success")
        t_end = min(t_end, t[0] + int(round(duration * 1e9)))
    grid = np.arange(t[0], t_end + 1, period_ns)
    idx = np.searchsorted(t, grid, side="right") - 1
    take = {n: np.asarray(signals[n], dtype=float)[idx] for n in need}
    wrench = take["wrench_ext"]
    if config.wrench_frame == "base":
        from .robot import load_arm, sensor_rotations, wrench_in_base

        wrench = wrench_in_base(wrench, sensor_rotations(load_arm(), take["q"]))
    target = config.next_target_task
    if target:  # inputs at t, target q_cmd at t + 1 tick
        wrench, state, out, grid = wrench[:-1], take["q"][:-1], take["q_cmd"][1:], grid[:-1]
    elif config.velocity_target == "instant":
        state, out = _joints(take, config, len(idx)), take["dq_cmd"]
    else:  # the mean commanded velocity over each tick (the actual records' times: a skipped cycle)
        dt_s = np.diff(t[idx]).astype(float)[:, None] * 1e-9
        if np.any(dt_s <= 0):
            raise DataError(f"{source} demo {index}: no record for more than one {period_ns / 1e6:g} ms tick; "
                            "the tick-mean velocity is undefined there (velocity_target='instant' subsamples)")
        out = np.diff(take["q_cmd"], axis=0) / dt_s
        wrench, grid, state = wrench[:-1], grid[:-1], _joints(take, config, len(idx))[:-1]
    lag = config.lag_ticks
    if lag and target:  # from q(t), the step the teacher took at t + lag
        out = state[:-lag] + (out[lag:] - state[lag:])
        wrench, state, grid = wrench[:-lag], state[:-lag], grid[:-lag]
    elif lag:  # inputs at t, the action taken at t + lag (the teacher's reaction to what it saw)
        wrench, state, grid, out = wrench[:-lag], state[:-lag], grid[:-lag], out[lag:]
    n_state = JOINTS if target else len(config.joint_inputs)
    for name, a, width in (("wrench_ext", wrench, JOINTS), ("q", state, n_state), ("outputs", out, JOINTS)):
        if a.ndim != 2 or a.shape[1] != width:
            raise DataError(f"{source} demo {index}: {name} must be (T, {width}), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise DataError(f"{source} demo {index}: {name} holds NaN or inf")
    return DemoData(source, int(index), dict(labels), grid, wrench, state, out, config.wrench_signal)


def _joints(take: dict, config: DatasetConfig, n: int) -> np.ndarray:
    """(n, len(joint_inputs)) the joint-position inputs of a joint-velocity task (none: (n, 0))."""
    if not config.joint_inputs:
        return np.zeros((n, 0))
    return take["q"][:, [j - 1 for j in config.joint_inputs]]


def _needed_signals(config: DatasetConfig) -> tuple:
    """The record fields ``resample`` reads for ``config``."""
    if config.next_target_task:
        return "wrench_ext", "q", "q_cmd"
    action = "dq_cmd" if config.velocity_target == "instant" else "q_cmd"
    return ("wrench_ext", action) + (("q",) if config.wrench_frame == "base" or config.joint_inputs else ())
