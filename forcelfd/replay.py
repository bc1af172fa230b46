"""Reproduce: a policy (or a baseline) in the teacher's place, in the teleoperation loop.

The trial runs the same 1 kHz :class:`forcelfd.loop.Loop` as ``forcelfd teleop``, built by
:class:`forcelfd.sim.TeachSession`: simulated CAN nodes, F/T driver, payload compensation,
CLS FIR, force rendering, safety supervisor and session writer.  Only the command source
changes: :class:`PolicySource` takes the place of the ``TeleopMapping`` (``pipeline.teleop``),
and the haptic handle rests untouched (nobody holds it; its clutch stays released).

Per cycle the loop calls ``PolicySource.step(handle, q)``.  The controller ticks at its own
rate (a policy: its ``rate_hz``, 50 Hz by default; every ``1000 / rate`` cycles) on the newest
loop signals (``wrench_ext``, the compensated and filtered wrench of the previous cycle, and
``q``), exactly what the training set sampled.  Between ticks its command is interpolated at
1 kHz: a joint velocity (ball-in-box) is integrated each cycle; a next joint target (pouring)
is reached linearly at the next tick.  Velocities are scaled down as a whole vector to the
teleop mapping's bound (``velocity_limit_fraction`` of the URDF limits), targets are clamped
to the joint limits less the teleop margin and to ``workspace_rad`` around the start.

Confidence hold (the self-protecting default box of the confidence-based arbitration in
``../shared/papers/000_faf3ab19d9548af3.txt``): a policy's confidence at a tick is
:class:`InputNovelty`, the chi-square tail probability of the input's smallest Mahalanobis
distance to the HMM states' input marginals (unit free, 1 inside a state's core, towards 0
far from every state).  When it stays below ``confidence_threshold`` for ``hold_after_s`` the
arm holds (zero velocity) and the trial counts a hold; it resumes at the first confident
tick, and a trial held for ``give_up_s`` ends with outcome ``held``.

Scoring (ball-in-box): ``success`` when the ball's centre leaves the container, ``time_s``
from the trial's start to that instant (world time), ``outcome`` one of ``success``,
``timeout``, ``held``, ``stalled``.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from .errors import ConfigError, DataError
from .gmr import valid_transition_floor
from .sim import TeachConfig, TeachSession

CONTROLLERS = ("policy", "teacher", "hand-coded", "random")
WORKSPACE_RAD = {"ball-in-box": 0.5, "pouring": 3.2}  # the teacher tilts the bottle up to 2.9 rad
STALL_Q_RAD, STALL_BALL_M = 0.02, 0.002
_ZERO3, _EYE3 = np.zeros(3), np.eye(3)


@dataclass(frozen=True)
class ReplayConfig:
    """One trial's settings (SI units).

    ``max_trial_s``: a trial that has not succeeded by then is a ``timeout``; ``tail_s``: how
    long a successful trial goes on after the ball is out (the session keeps recording).
    ``confidence_threshold``: in [0, 1); 0 disables the hold.  ``hold_after_s``: how long the
    confidence must stay below it before the arm holds.  ``give_up_s``: a hold this long ends
    the trial (outcome ``held``).  ``workspace_rad``: every joint stays this close to its
    start (a cell's software limit; None: the task's, :data:`WORKSPACE_RAD`: the ball-in-box
    demonstrations stay within 0.2 rad, the pouring teacher tilts up to 2.9 rad).
    ``push_world_n`` (3,) N and ``push_s`` (start, end): an external force on the container
    in world axes during that window (someone pushes the box: an input no demonstration had).
    ``stall_s``: a trial in which the ball moved less than 2 mm and no commanded joint more
    than 0.02 rad (about a degree) for this long ends as ``stalled``: the demonstrations take
    the ball out in 1.5 to 5 s, and a policy creeping this slowly while the ball rests is
    not going to (0: never).  ``payload``: the container's payload file (``forcelfd
    identify``, or :func:`identify_payload_file`); None: every session identifies it first
    in the simulated world (about 5 s of simulation).
    """

    task: str = "ball-in-box"
    max_trial_s: float = 20.0
    tail_s: float = 0.0
    confidence_threshold: float = 1e-3
    hold_after_s: float = 0.3
    give_up_s: float = 2.0
    workspace_rad: float | None = None
    push_world_n: tuple = (0.0, 0.0, 0.0)
    push_s: tuple = (0.0, 0.0)
    stall_s: float = 5.0
    payload: str | None = None

    def __post_init__(self):
        if self.task not in WORKSPACE_RAD:
            raise ConfigError(f"unknown task {self.task!r}; choose {' or '.join(WORKSPACE_RAD)}")
        if self.workspace_rad is None:
            object.__setattr__(self, "workspace_rad", WORKSPACE_RAD[self.task])
        for name in ("max_trial_s", "hold_after_s", "give_up_s", "workspace_rad"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ConfigError(f"ReplayConfig.{name} must be a finite number > 0, got {v!r}")
        if not (isinstance(self.stall_s, (int, float)) and 0 <= self.stall_s < math.inf):
            raise ConfigError(f"ReplayConfig.stall_s must be >= 0, got {self.stall_s!r}")
        if not (0 <= self.confidence_threshold < 1):
            raise ConfigError(f"confidence_threshold must be in [0, 1), got {self.confidence_threshold!r}")
        push = np.asarray(self.push_world_n, dtype=float)
        window = np.asarray(self.push_s, dtype=float)
        if push.shape != (3,) or window.shape != (2,) or not np.all(np.isfinite(np.r_[push, window])):
            raise ConfigError("push_world_n must be 3 finite numbers and push_s (start, end) 2")
        if self.task == "pouring" and window[1] > window[0]:
            raise ConfigError("the push disturbance is for ball-in-box (it pushes the box)")


# --------------------------------------------------------------------------- confidence


class InputNovelty:
    """Unit-free confidence of an input under a policy's HMM states.

    ``confidence(x) = P(chi2_Dx >= min_i d_i(x)^2)`` with ``d_i`` the Mahalanobis distance of
    ``x`` (Dx,) to state i's input marginal (physical units).  The whitening is the policy's
    own regression's (:meth:`forcelfd.gmr.GMR.log_emissions`): ``d_i^2 = 2 (log N_i(mu_i) -
    log N_i(x))``.
    """

    def __init__(self, policy):
        from scipy.special import gammaincc

        from .gmr import GMR

        self._sf = gammaincc
        dx = len(policy.input_names)
        s = np.concatenate([policy.input_scale, policy.output_scale])
        m = np.concatenate([policy.input_mean, policy.output_mean])
        means, covars = policy.means * s + m, policy.covars * np.outer(s, s)
        n_states, d = means.shape
        self._gmr = GMR(np.full(n_states, 1.0 / n_states), means, covars, np.arange(dx), np.arange(dx, d))
        self._peak = np.diag(self._gmr.log_emissions(means[:, :dx]))
        self.n_inputs = dx

    def distance2(self, x) -> np.ndarray:
        """(N,) squared Mahalanobis distances of ``x`` (Dx,) to every state."""
        return 2.0 * (self._peak - self._gmr.log_emissions(np.reshape(x, (1, -1)))[0])

    def __call__(self, x) -> float:
        d2 = max(float(self.distance2(x).min()), 0.0)
        return float(self._sf(0.5 * self.n_inputs, 0.5 * d2))


# --------------------------------------------------------------------------- controllers


class PolicyController:
    """A policy file behind the controller interface: ``reset()``, ``step(wrench_ext, q,
    R_world_sensor) -> (y, confidence)``; ``rate_hz``; ``output`` "velocity" or "target"."""

    def __init__(self, policy):
        self.policy = policy
        self.rate_hz = float(policy.rate_hz)
        self.output = "velocity" if policy.output_signal == "dq_cmd" else "target"
        self.novelty = InputNovelty(policy)

    def reset(self) -> None:
        self.policy.reset()

    def step(self, wrench_ext, q, R_world_sensor):
        x = self.policy.inputs_from(wrench_ext=wrench_ext, q=q, R_world_sensor=R_world_sensor)
        return self.policy.step(x), self.novelty(x)


class BaselineController:
    """A ``tasks.controllers`` baseline: it sees the compensated wrench in base axes."""

    output = "velocity"

    def __init__(self, controller, rate_hz: float):
        from .robot import wrench_in_base

        self.controller = controller
        self.rate_hz = float(rate_hz)
        self._to_base = wrench_in_base

    def reset(self) -> None:
        self.controller.reset()

    def step(self, wrench_ext, q, R_world_sensor):
        return self.controller.step(self._to_base(wrench_ext, R_world_sensor)), None


@dataclass(frozen=True)
class ControllerSpec:
    """What takes the teacher's place (picklable: built in the worker that runs the trial).

    ``kind``: "policy" (``policy``: path of a policy file; ``regression``: override the file's
    ``gmra``/``gmr``; ``transition_floor``: override the file's, :class:`forcelfd.gmr.GMRa`), "teacher" (the scripted teacher through the teleop mapping),
    "hand-coded" or "random" (``rate_hz``: their tick rate).  ``name``: label in tables.
    """

    kind: str = "policy"
    policy: str | None = None
    regression: str | None = None
    rate_hz: float = 50.0
    name: str = ""
    transition_floor: float | None = None

    def __post_init__(self):
        if self.kind not in CONTROLLERS:
            raise ConfigError(f"controller must be one of {', '.join(CONTROLLERS)}, got {self.kind!r}")
        if (self.kind == "policy") != (self.policy is not None):
            raise ConfigError("a policy controller needs a policy file, and only it takes one")
        if self.regression not in (None, "gmra", "gmr"):
            raise ConfigError(f"regression must be gmra or gmr, got {self.regression!r}")
        if self.transition_floor is not None:
            if self.kind != "policy":
                raise ConfigError("a transition floor applies to a policy only")
            if not valid_transition_floor(self.transition_floor):
                raise ConfigError(f"transition_floor must be in [0, 1), got {self.transition_floor!r}")
        if not (0 < self.rate_hz <= 1000 and (1000.0 / self.rate_hz).is_integer()):
            raise ConfigError(f"rate_hz must divide 1000 Hz (e.g. 50, 100), got {self.rate_hz!r}")

    @property
    def label(self) -> str:
        return self.name or (f"{self.kind}:{self.regression}" if self.regression else self.kind)

    def build(self, session):
        """The controller for ``session`` (a :class:`ReplaySession`), None for the teacher."""
        if self.kind == "teacher":
            return None
        if self.kind == "policy":
            from .policy import Policy

            policy = Policy.load(self.policy)
            if policy.task != session.replay.task:
                raise ConfigError(f"{self.policy} is a {policy.task} policy, not {session.replay.task}")
            if self.regression and self.regression != policy.regression:
                policy = replace(policy, regression=self.regression)
            if self.transition_floor is not None and self.transition_floor != policy.transition_floor:
                policy = replace(policy, transition_floor=float(self.transition_floor))
            return PolicyController(policy)
        from .tasks import controllers as tc

        if session.replay.task != "ball-in-box":
            raise ConfigError(f"the {self.kind} controller is a ball-in-box baseline")
        dt = 1.0 / self.rate_hz
        if self.kind == "hand-coded":
            ctrl = tc.HandCodedController(tc.HandCodedConfig.for_task(session.world, session.task), dt_s=dt)
        else:
            ctrl = tc.RandomController(tc.RandomConfig(seed=session.seed), dt_s=dt)
        return BaselineController(ctrl, self.rate_hz)

    def describe(self) -> dict:
        return {k: v for k, v in asdict(self).items() if v not in (None, "")}


# --------------------------------------------------------------------------- the command source


@dataclass(slots=True)
class SourceCommand:
    """What the loop reads from its command source each cycle: ``q_target`` (nq,) rad,
    ``dq_cmd`` (nq,) rad/s, ``engaged`` (the controller is acting: force is rendered)."""

    q_target: np.ndarray
    dq_cmd: np.ndarray
    engaged: bool


@dataclass
class TrialStats:
    """Per trial: ``ticks`` of the controller, ``low`` ticks below the threshold, ``holds``
    (times the arm was held), ``first_hold_s``, ``held_s`` in total, ``min_confidence``."""

    ticks: int = 0
    low: int = 0
    holds: int = 0
    first_hold_s: float | None = None
    held_s: float = 0.0
    min_confidence: float | None = None


class PolicySource:
    """The controller as the loop's command source (``pipeline.teleop``).

    ``controller``: see :class:`PolicyController`; ``arm``: the ArmModel (limits);
    ``teleop``: the TeleopConfig in use (the loop reads ``R_world_device`` and ``clutch_bit``
    from :attr:`config`; the velocity bound and joint margin are the mapping's);
    ``R_world_sensor(q)``: forward kinematics (the baselines' base-axes wrench).
    Call :meth:`observe` after every cycle with that cycle's record.
    """

    def __init__(self, controller, arm, teleop, replay: ReplayConfig, R_world_sensor):
        self.config = teleop
        self.controller = controller
        self.replay = replay
        self._R = R_world_sensor
        self._dt = teleop.dt_s
        self._every = int(round(1.0 / (controller.rate_hz * teleop.dt_s)))
        self._tick_s = self._every * teleop.dt_s
        self._hold_ticks = max(1, int(math.ceil(replay.hold_after_s / self._tick_s - 1e-9)))
        self._dq_max = teleop.velocity_limit_fraction * np.asarray(arm.dq_max, dtype=float)
        self._lo = np.asarray(arm.q_lower, dtype=float) + teleop.joint_limit_margin_rad
        self._hi = np.asarray(arm.q_upper, dtype=float) - teleop.joint_limit_margin_rad
        self._q = np.clip(np.zeros(len(self._lo)), self._lo, self._hi)
        self.new_trial()

    def reset(self, q) -> None:
        """Hold at ``q`` (nq,) rad: the loop calls it when a trial starts (the workspace is
        then centred on ``q``) and after a safety fault."""
        self._q = np.array(q, dtype=float)
        self._dq = np.zeros_like(self._q)
        if self._centre:
            w = self.replay.workspace_rad
            self._lo_t, self._hi_t = np.maximum(self._lo, self._q - w), np.minimum(self._hi, self._q + w)
            self._centre = False

    def new_trial(self) -> None:
        """Forget the last trial: controller, observations, statistics; the next
        :meth:`reset` centres the workspace."""
        self._centre = True
        self.reset(self._q)
        self._centre = True
        self._obs = None
        self._k = self._next = 0
        self._low_run = self._held_run = 0
        self.holding = self.gave_up = False
        self.stats = TrialStats()
        self.controller.reset()

    @property
    def q_target(self) -> np.ndarray:
        """(nq,) the current joint target, rad (a view: copy to keep it)."""
        return self._q

    def observe(self, wrench_ext, q) -> None:
        """The newest loop signals (copied: the loop reuses its record)."""
        self._obs = (np.array(wrench_ext, dtype=float), np.array(q, dtype=float))

    def step(self, handle, q) -> SourceCommand:
        if self._obs is not None and self._k >= self._next:
            self._tick()
            self._next = self._k + self._every
        self._k += 1
        q0 = self._q
        q1 = q0 if self.holding else np.minimum(np.maximum(q0 + self._dq * self._dt, self._lo_t), self._hi_t)
        self._q = q1
        return SourceCommand(q1.copy(), (q1 - q0) / self._dt, not self.holding)

    def _tick(self) -> None:
        wrench, q = self._obs
        y, conf = self.controller.step(wrench, q, self._R(q))
        y = np.asarray(y, dtype=float)
        if y.shape != self._q.shape or not np.all(np.isfinite(y)):
            raise DataError(f"the controller returned {y!r}; expected {self._q.size} finite numbers")
        dq = y if self.controller.output == "velocity" else (y - self._q) / self._tick_s
        ratio = float(np.max(np.abs(dq) / self._dq_max))
        self._dq = dq / ratio if ratio > 1.0 else dq
        self._confidence(conf)

    def _confidence(self, conf) -> None:
        s = self.stats
        s.ticks += 1
        if conf is None:
            return
        s.min_confidence = conf if s.min_confidence is None else min(s.min_confidence, conf)
        low = conf < self.replay.confidence_threshold
        s.low += low
        self._low_run = self._low_run + 1 if low else 0
        if self.holding and not low:
            self.holding = False
        elif not self.holding and self._low_run >= self._hold_ticks:
            self.holding = True
            s.holds += 1
            if s.first_hold_s is None:
                s.first_hold_s = round(self._k * self._dt, 3)
        self._held_run = self._held_run + 1 if self.holding else 0
        s.held_s += self._tick_s if self.holding else 0.0
        self.gave_up = self._held_run * self._tick_s >= self.replay.give_up_s


# --------------------------------------------------------------------------- the session


class TrialRunner:
    """The task's runner (the contract of :class:`forcelfd.sim.TeachSession`: ``world``,
    ``schedule``, ``start``, ``teacher_step``, ``check``, ``metadata``) with our trials' order
    and, when a controller acts, a resting handle instead of the teacher.  A trial also ends
    when the controller gave up (held ``give_up_s``) or stalled; its end labels gain
    ``outcome``, ``time_s`` and the hold statistics.  Task specifics: :class:`BallTrials`,
    :class:`PourTrials`."""

    STALL_CHECK_NS = 100_000_000  # look for a stall every 100 ms of world time

    def __init__(self, inner, source: PolicySource | None, labels: list[dict], stall_s: float = 0.0):
        from .tasks.teacher import HandleCommand

        self.inner, self.source, self.labels = inner, source, labels
        self.world = inner.world
        self.stall_s = stall_s
        self._snaps: list = []
        self._still = HandleCommand(0, np.zeros(3), np.eye(3), 0)  # nobody holds the handle

    def __getattr__(self, name):  # task, teacher, ...: the inner runner's
        return getattr(self.inner, name)

    def schedule(self, n_demos: int) -> list[dict]:
        return self.labels[:n_demos]

    def start(self, labels: dict) -> None:
        self.inner.start(labels)
        self._snaps = []
        if self.source is not None:
            self.source.new_trial()

    def teacher_step(self):
        return self.inner.teacher_step() if self.source is None else self._still

    def check(self, max_s: float, tail_s: float) -> dict | None:
        end = self.task_check(max_s, tail_s)
        why = None
        if end is None and self.source is not None:
            why = "held" if self.source.gave_up else ("stalled" if self._stalled() else None)
            if why:
                end = self.give_up()
        if end is None:
            return None
        ok = bool(end["success"])
        end = end | {"outcome": "success" if ok else (why or end.pop("why", "timeout")),
                     "time_s": end["duration_s"] if ok else None} | self.end_labels()
        return end | (asdict(self.source.stats) if self.source is not None else {})

    def metadata(self) -> dict:
        return self.inner.metadata()

    def _stalled(self) -> bool:
        """Neither the command (``STALL_Q_RAD``) nor the scene (``STALL_SCENE``) moved over
        the last ``stall_s``."""
        t = self.world.time_ns
        if self.stall_s <= 0 or t % self.STALL_CHECK_NS:
            return False
        scene = self.scene()
        snap = np.concatenate([self.source.q_target, scene])
        self._snaps.append((t, snap))
        while self._snaps and self._snaps[0][0] < t - self.stall_s * 1e9 - 1:
            self._snaps.pop(0)
        if self._snaps[0][0] > t - self.stall_s * 1e9 + 1:
            return False
        dev = np.abs(np.array([v for _, v in self._snaps]) - snap).max(axis=0)
        return bool(dev[:-len(scene)].max() < STALL_Q_RAD and dev[-len(scene):].max() < self.STALL_SCENE)

    # -- task specifics (subclasses) ---------------------------------------------------
    def task_check(self, max_s: float, tail_s: float) -> dict | None:
        return self.inner.check(max_s, tail_s)

    def give_up(self) -> dict:
        return {"success": False, "duration_s": round(self.world.time_ns * 1e-9, 4)}

    def end_labels(self) -> dict:
        return {}

    def scene(self) -> np.ndarray:
        raise NotImplementedError


class BallTrials(TrialRunner):
    """Ball-in-box: starts 1..10 or "random"; the end labels carry ``start_xy`` (box frame, m);
    the scene is the ball's position (a stall: it moved less than 2 mm)."""

    STALL_SCENE = STALL_BALL_M

    def end_labels(self) -> dict:
        return {"start_xy": [round(float(v), 5) for v in self.inner.task.start_xy]}

    def scene(self) -> np.ndarray:
        return self.inner.task.ball_position_box(self.world)


class PourTrials(TrialRunner):
    """Pouring, one drink per trial from a given ``fill_ml`` (label; a bottle filled to it
    from ``bottle_seed``).  With a controller acting, the drink ends once the bottle has
    tilted past ``POUR_TILT_RAD`` and is back within ``HOME_TILT_RAD`` of upright with no
    fluid in the air for 0.6 s (``returned``), or at the time limit.  ``success``: returned
    with ``poured_ml`` within 100 +/- ``TOLERANCE_ML``; otherwise outcome ``missed``.  The
    scene of the stall rule is the fluid (in the bottle, in the glass; 2 ml)."""

    STALL_SCENE = 2e-3  # litres
    POUR_TILT_RAD, HOME_TILT_RAD, SETTLE_NS, TOLERANCE_ML = 0.3, 0.05, 600_000_000, 15.0
    CHECK_NS = 10_000_000

    @classmethod
    def volume_ok(cls, poured_ml: float) -> bool:
        """A drink's volume is right: within 100 +/- ``TOLERANCE_ML`` (whether or not the bottle
        came back; ``success`` needs both)."""
        return abs(float(poured_ml) - 100.0) <= cls.TOLERANCE_ML

    def start(self, labels: dict) -> None:
        fill = float(labels["fill_ml"])
        labels["fill_level"] = 0  # a bottle of its own, then filled to the trial's level
        self.inner.start(labels)
        self.inner.task.reset(fill_ml=fill, seed=labels["bottle_seed"])
        labels["fill_ml"] = round(self.inner.task.fill_ml, 2)
        self._t0, self._tilted, self._t_back = self.world.time_ns, False, None
        self._snaps = []
        if self.source is not None:
            self.source.new_trial()

    def task_check(self, max_s: float, tail_s: float) -> dict | None:
        if self.source is None:
            return self.inner.check(max_s, tail_s)
        t = self.world.time_ns - self._t0
        late = t >= max_s * 1e9
        if t % self.CHECK_NS and not late:
            return None
        tilt = self.inner.task.view().tilt_rad
        self._tilted |= tilt > self.POUR_TILT_RAD
        back = self._tilted and tilt < self.HOME_TILT_RAD
        self._t_back = (self._t_back if self._t_back is not None else t) if back else None
        lv = self.inner.task.levels()
        returned = back and t - self._t_back >= self.SETTLE_NS and lv.in_flight_ml == 0
        if not (returned or late):
            return None
        ok = returned and self.volume_ok(lv.poured_ml)
        return self._levels(lv) | {"success": bool(ok), "duration_s": round(t * 1e-9, 4), "returned": bool(returned),
                                   "why": "missed" if returned else "timeout"}

    def give_up(self) -> dict:
        t = self.world.time_ns - self._t0
        return self._levels(self.inner.task.levels()) | {"success": False, "duration_s": round(t * 1e-9, 4),
                                                          "returned": False}

    @staticmethod
    def _levels(lv) -> dict:
        return {"poured_ml": round(lv.poured_ml, 2), "spilled_ml": round(lv.spilled_ml, 2)}

    def scene(self) -> np.ndarray:
        lv = self.inner.task.levels()
        return np.array([lv.fill_ml, lv.poured_ml]) * 1e-3


TRIALS = {"ball-in-box": BallTrials, "pouring": PourTrials}


class ReplaySession:
    """Trials of ``spec``'s controller in a :class:`forcelfd.sim.TeachSession` (the teleop
    loop, devices and recorder, unchanged): the controller's :class:`PolicySource` becomes
    the pipeline's command source and the runner is wrapped in a :class:`TrialRunner`.

    ``seed`` seeds the world resets, the sensor model and the controller; ``out``: the
    session file of the trials (None: not recorded).  Use as a context manager.
    """

    def __init__(self, spec: ControllerSpec, config: ReplayConfig = ReplayConfig(), seed: int = 0,
                 out: Path | None = None):
        self.spec, self.replay, self.seed = spec, config, seed
        self.session = s = TeachSession(TeachConfig(task=config.task, seed=seed, max_demo_s=config.max_trial_s,
                                                    tail_s=config.tail_s, payload=config.payload), out)
        self.world, self.task = s.world, s.runner.task
        controller = spec.build(self)
        self.source = None
        if controller is not None:
            self.source = PolicySource(controller, s.arm_model, s.teleop_config, config, s.pipeline.R_world_sensor)
            s.pipeline.teleop = self.source  # the policy takes the teacher's place
            teach_on_cycle = s.loop.on_cycle
            s.loop.on_cycle = lambda loop, rec: (self.source.observe(rec["wrench_ext"], rec["q"]),
                                                 teach_on_cycle(loop, rec))
        s.recorder.add_metadata("replay", {"controller": spec.describe(), **_jsonable(asdict(config))})
        if config.push_s[1] > config.push_s[0]:
            s.clock.add_stepper(self._push)

    def _push(self, t_ns: int) -> None:
        """The external force on the container for the next world step (world time)."""
        lo, hi = self.replay.push_s
        on = lo * 1e9 <= self.world.time_ns < hi * 1e9
        self.world.data.xfrc_applied[self.task.box_body_id, :3] = self.replay.push_world_n if on else 0.0

    def trials(self, starts, seeds) -> list[dict]:
        """Run one trial per ``(start, seed)``.  Ball-in-box: start 1..10 or "random" (drawn
        from the seed); pouring: the fill level in ml (a bottle packed from the seed)."""
        key = "initial_position" if self.replay.task == "ball-in-box" else "fill_ml"
        labels = [{"task": self.replay.task, key: s, "teacher_seed": int(k), "bottle_seed": int(k), "trial": i,
                   "controller": self.spec.label} for i, (s, k) in enumerate(zip(starts, seeds))]
        if key == "initial_position":
            for lb in labels:
                lb.pop("bottle_seed")
        runner = TRIALS[self.replay.task]
        self.session.runner = runner(self.session.runner, self.source, labels, self.replay.stall_s)
        self.session.record(len(labels))
        return self.session.results

    def close(self) -> dict:
        return self.session.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def identify_payload_file(path, task: str = "ball-in-box", seed: int = 0) -> Path:
    """Identify the empty container once in the simulated world (through the F/T node and
    driver, as :class:`forcelfd.sim.TeachSession` does) and write its payload file, so that
    a run's trials share one identification as a lab's would."""
    with TeachSession(TeachConfig(task=task, seed=seed)) as session:
        return session.identified.save(path)


def _jsonable(d: dict) -> dict:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}


# --------------------------------------------------------------------------- one trial


@dataclass(frozen=True)
class TrialSpec:
    """One trial, self-contained (what a worker process receives).

    ``start``: 1..10 or "random"; ``seed``: the trial's own seed (world, sensor, controller);
    ``out``: its session file or None; ``keep``: "all", or "failures" (the file of a
    successful trial is removed); ``labels``: carried into the result (experiment, ...).
    """

    controller: ControllerSpec
    start: object
    seed: int
    config: ReplayConfig = field(default_factory=ReplayConfig)
    out: str | None = None
    keep: str = "all"
    labels: dict = field(default_factory=dict)


def run_trial(spec: TrialSpec) -> dict:
    """Run one trial in a fresh session; the result dict has the labels, ``success``,
    ``time_s``, ``outcome``, the hold statistics, ``session`` and ``wall_s``."""
    t0 = time.perf_counter()
    out = None if spec.out is None else Path(spec.out)
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
    with ReplaySession(spec.controller, spec.config, seed=spec.seed, out=out) as session:
        result = session.trials([spec.start], [spec.seed])[0]
    kept = out is not None and not (spec.keep == "failures" and result["success"])
    if out is not None and not kept:
        out.unlink(missing_ok=True)
    result = {**result, **spec.labels, "seed": spec.seed, "session": spec.out if kept else None,
              "wall_s": round(time.perf_counter() - t0, 2)}
    result.pop("teacher_seed", None)
    result.pop("demo", None)
    return result


__all__ = ["CONTROLLERS", "ControllerSpec", "InputNovelty", "PolicySource", "ReplayConfig", "ReplaySession",
           "TrialSpec", "identify_payload_file", "run_trial"]
